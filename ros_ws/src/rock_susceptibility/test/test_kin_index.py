"""Properties of the project's susceptibility index (rock_susceptibility.susceptibility)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rock_geometry.errors import ConfigError
from rock_susceptibility.kinematics import JointSet, set_geometry
from rock_susceptibility.orientation import normal_to_dip_dipdir, trend_plunge_to_vector
from rock_susceptibility.susceptibility import SusceptibilityParams, analyse


def face_normal(facing_deg: float, slope_deg: float) -> np.ndarray:
    """Outward normal of a face looking at ``facing_deg`` with slope angle ``slope_deg`` (> 90: overhang)."""
    f, s = math.radians(facing_deg), math.radians(slope_deg)
    return np.array([math.sin(s) * math.sin(f), math.sin(s) * math.cos(f), math.cos(s)])


def index_at(normal, sets, mech, **kw):
    r = analyse(np.atleast_2d(normal), set_geometry(sets), sparams=SusceptibilityParams(**kw))
    m = r.mechanisms[mech]
    assert m.feasible.all(), "test geometry must be feasible"
    return m.index


set_st = st.builds(
    JointSet,
    id=st.just("J"),
    dip_deg=st.floats(0.0, 90.0),
    dip_direction_deg=st.floats(0.0, 360.0),
    spacing_m=st.floats(0.01, 50.0),
    persistence_m=st.floats(0.01, 100.0),
)


@settings(max_examples=40, deadline=None)
@given(
    sets=st.lists(set_st, min_size=1, max_size=5), seed=st.integers(0, 10_000), mode=st.sampled_from(["prob_or", "max"])
)
def test_index_is_bounded_and_zero_where_not_feasible(sets, seed, mode):
    sets = [JointSet(f"J{i}", s.dip_deg, s.dip_direction_deg, s.spacing_m, s.persistence_m) for i, s in enumerate(sets)]
    normals = np.random.default_rng(seed).normal(size=(300, 3))
    r = analyse(normals, set_geometry(sets), sparams=SusceptibilityParams(combine=mode))
    for m in r.mechanisms.values():
        assert np.all((m.index >= 0) & (m.index <= 1))
        assert np.all(m.index[~m.feasible] == 0)


@settings(max_examples=30, deadline=None)
@given(
    sets=st.lists(set_st, min_size=2, max_size=5), seed=st.integers(0, 10_000), mode=st.sampled_from(["prob_or", "max"])
)
def test_adding_a_set_never_lowers_the_index(sets, seed, mode):
    sets = [JointSet(f"J{i}", s.dip_deg, s.dip_direction_deg, s.spacing_m, s.persistence_m) for i, s in enumerate(sets)]
    normals = np.random.default_rng(seed).normal(size=(300, 3))
    sp = SusceptibilityParams(combine=mode)
    fewer = analyse(normals, set_geometry(sets[:-1]), sparams=sp)
    more = analyse(normals, set_geometry(sets), sparams=sp)
    for name in ("planar", "wedge", "toppling"):
        assert np.all(more.mechanisms[name].index >= fewer.mechanisms[name].index - 1e-12)
        assert np.all(more.mechanisms[name].feasible >= fewer.mechanisms[name].feasible)


FACE = face_normal(90, 70)  # normal slope looking east, 70°
OVER = face_normal(90, 110)  # overhang looking east


@pytest.mark.parametrize(("face", "planar_dd", "topple_dd"), [(FACE, 90, 270), (OVER, 90, 270)])
def test_more_persistent_and_closer_spaced_joints_are_more_susceptible(face, planar_dd, topple_dd):
    for mech, dd, dip in (("planar", planar_dd, 40), ("toppling", topple_dd, 60)):
        base = index_at(face, [JointSet("J", dip, dd, 1.0, 3.0)], mech)
        persistent = index_at(face, [JointSet("J", dip, dd, 1.0, 10.0)], mech)
        close = index_at(face, [JointSet("J", dip, dd, 0.2, 3.0)], mech)
        assert persistent > base and close > base
    w = [JointSet("A", 50, 60, 1.0, 3.0), JointSet("B", 50, 120, 1.0, 3.0)]
    wp = [JointSet("A", 50, 60, 1.0, 3.0), JointSet("B", 50, 120, 1.0, 9.0)]
    ws = [JointSet("A", 50, 60, 0.3, 3.0), JointSet("B", 50, 120, 1.0, 3.0)]
    b = index_at(face, w, "wedge")
    assert index_at(face, wp, "wedge") > b and index_at(face, ws, "wedge") > b


def test_steeper_daylighting_is_more_susceptible():
    # same set, steeper face: the down-dip line leaves the face more steeply (ψ = β_p − β_i grows)
    j = [JointSet("J", 40, 90)]
    s = [index_at(face_normal(90, slope), j, "planar")[0] for slope in (50, 60, 75, 90, 120)]
    assert all(b > a for a, b in itertools.pairwise(s))
    # steeper set with the same daylight angle (face steepened by the same amount): slope-angle factor
    s1 = index_at(face_normal(90, 60), [JointSet("J", 30, 90)], "planar")[0]
    s2 = index_at(face_normal(90, 80), [JointSet("J", 50, 90)], "planar")[0]
    assert s2 > s1
    # wedge: a steeper face over the same axis, then a steeper axis
    w = [JointSet("A", 50, 60), JointSet("B", 50, 120)]
    s = [index_at(face_normal(90, slope), w, "wedge")[0] for slope in (55, 70, 85)]
    assert all(b > a for a, b in itertools.pairwise(s))
    # toppling: columns closer to parallel with the face (pole closer to the outward normal)
    # set dipping 70° W into an east face: the pole plunges 20° E, d · n = sin(slope − 20°), largest at a
    # slope of 110° (an overhang parallel to the set) and smaller beyond it
    s = [index_at(face_normal(90, slope), [JointSet("T", 70, 270)], "toppling")[0] for slope in (100, 110, 120)]
    assert s[0] < s[1] > s[2]
    s = [index_at(face_normal(90, slope), [JointSet("T", 70, 270)], "toppling")[0] for slope in (30, 60, 90, 110)]
    assert all(b > a for a, b in itertools.pairwise(s))


def wedge_about_axis(trend, plunge, half_angle):
    """Two planes containing the line (trend, plunge), rotated ±half_angle about it: angle 2·half_angle."""
    u = trend_plunge_to_vector(trend, plunge)
    e1 = np.cross(u, [0.0, 0.0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    sets = []
    for sgn in (1, -1):
        h = math.radians(90 - half_angle)
        n = math.cos(h) * e1 * sgn + math.sin(h) * e2
        dip, dd = normal_to_dip_dipdir(n)
        sets.append(JointSet(f"S{sgn}", float(dip), float(dd)))
    return sets


def test_wider_angle_between_wedge_sets_is_more_susceptible():
    narrow = wedge_about_axis(90, 35, 20)
    wide = wedge_about_axis(90, 35, 45)
    for pair in (narrow, wide):
        g = set_geometry(pair)
        assert abs(g.pair_trend[0] - 90) < 1e-6 and abs(g.pair_plunge[0] - 35) < 1e-6
    np.testing.assert_allclose(set_geometry(narrow).pair_angle, [40], atol=1e-6)
    assert index_at(FACE, wide, "wedge")[0] > index_at(FACE, narrow, "wedge")[0]


def test_prob_or_and_max_combinations():
    sets = [JointSet("J1", 40, 90), JointSet("J2", 35, 100)]
    single = [index_at(FACE, [s], "planar")[0] for s in sets]
    both_or = index_at(FACE, sets, "planar")[0]
    both_max = index_at(FACE, sets, "planar", combine="max")[0]
    assert abs(both_or - (1 - (1 - single[0]) * (1 - single[1]))) < 1e-12
    assert abs(both_max - max(single)) < 1e-12
    r = analyse(FACE[None], set_geometry(sets))
    assert r.mechanisms["planar"].dominant[0] == int(np.argmax(single))


def test_bad_parameters_raise():
    with pytest.raises(ConfigError, match="combine"):
        SusceptibilityParams(combine="sum")
    with pytest.raises(ConfigError, match="unknown weight"):
        SusceptibilityParams(weights={"spacingg": 1.0})
    with pytest.raises(ConfigError, match="spacing_m"):
        JointSet("J", 40, 90, spacing_m=0.0)
