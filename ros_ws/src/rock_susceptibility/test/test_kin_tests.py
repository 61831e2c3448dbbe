"""Kinematic tests (paper eqs. 3–11): hand-worked blocks for every table row and a loop-per-point oracle.

Conventions (see rock_susceptibility.kinematics): slope frame x east, y north,
z up; outward normals; an overhang (n_z < 0) is flipped to the upward normal
before α_p, β_p are computed, so for an overhang that looks east α_p = 270°.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rock_geometry.errors import ConfigError
from rock_susceptibility.kinematics import (
    JointSet,
    KinematicParams,
    planar_feasible,
    set_geometry,
    slope_orientation,
    toppling_feasible,
    wedge_feasible,
)
from rock_susceptibility.susceptibility import SusceptibilityParams, analyse


def face_normal(facing_deg: float, slope_deg: float) -> np.ndarray:
    """Outward normal of a face looking towards azimuth ``facing_deg`` with slope angle ``slope_deg``.

    ``slope_deg`` is measured through the rock from the horizontal: < 90 a normal
    slope, 90 vertical, > 90 an overhang (the normal then points down).
    """
    f, s = math.radians(facing_deg), math.radians(slope_deg)
    return np.array([math.sin(s) * math.sin(f), math.sin(s) * math.cos(f), math.cos(s)])


def flags(normal: np.ndarray, sets: list[JointSet], params: KinematicParams | None = None):
    dip, dd, oh = slope_orientation(normal[None, :])
    g = set_geometry(sets, params)
    return (
        planar_feasible(dip, dd, oh, g, params)[0],
        wedge_feasible(dip, dd, oh, g, params)[0],
        toppling_feasible(dip, dd, oh, g, params)[0],
    )


# ---------------------------------------------------------------------------------------------
# Hand-worked blocks.  Section through an east-facing cliff (east to the right):
#
#   normal slope, β_p = 70°            overhang, slope 110° (20° past vertical)
#
#          air                                   rock  ____
#      rock  /                                   ____/    |  air
#           / ← face dips 70° E                 |    \ ← face looks E and DOWN:
#          /  J (40° E) daylights               |     \   outward n = (0.94, 0, −0.34)
#         /__________                           rock   \  flipped: α_p = 270°, β_p = 70°
# ---------------------------------------------------------------------------------------------


def test_orientation_of_normal_and_overhanging_faces():
    dip, dd, oh = slope_orientation(np.stack([face_normal(90, 70), face_normal(90, 110)]))
    np.testing.assert_allclose(dip, [70, 70], atol=1e-9)
    np.testing.assert_allclose(dd, [90, 270], atol=1e-9)
    assert oh.tolist() == [False, True]
    # a vertical face is dz = 0 → normal slope, α_p = facing direction
    dip, dd, oh = slope_orientation(face_normal(90, 90)[None])
    assert not oh[0] and abs(dip[0] - 90) < 1e-9 and abs(dd[0] - 90) < 1e-9


@pytest.mark.parametrize(
    ("set_dip", "set_dd", "expected"),
    [
        (40, 90, True),  # dips out of the face, flatter than 70°: daylights (eqs. 3, 4)
        (75, 90, False),  # steeper than the face: does not daylight (eq. 4 fails)
        (40, 105, True),  # 15° off the face direction, inside t = 20°
        (40, 115, False),  # 25° off: outside the lateral limit (eq. 3 fails)
        (40, 270, False),  # dips into the slope
    ],
)
def test_planar_normal_slope(set_dip, set_dd, expected):
    p, _, _ = flags(face_normal(90, 70), [JointSet("J1", set_dip, set_dd)])
    assert bool(p[0]) is expected


@pytest.mark.parametrize(
    ("set_dip", "set_dd", "expected"),
    [
        (40, 90, True),  # dips out of the overhang: any steepness slides out (eq. 5)
        (85, 90, True),  # even steeper than the flipped β_p = 70°
        (40, 270, False),  # dips into the rock
        (40, 65, False),  # 25° off laterally
    ],
)
def test_planar_overhang(set_dip, set_dd, expected):
    p, _, _ = flags(face_normal(90, 110), [JointSet("J1", set_dip, set_dd)])
    assert bool(p[0]) is expected


@pytest.mark.parametrize(
    ("set_dip", "set_dd", "expected"),
    [
        (60, 270, True),  # steep set dipping into the face: 90 − 60 = 30 < 70 (eqs. 9, 10)
        (15, 270, False),  # 90 − 15 = 75 > 70: the columns lean too little
        (60, 90, False),  # dips out of the face: that is planar, not toppling
        (60, 245, False),  # 25° off laterally
    ],
)
def test_toppling_normal_slope(set_dip, set_dd, expected):
    _, _, t = flags(face_normal(90, 70), [JointSet("J1", set_dip, set_dd)])
    assert bool(t[0]) is expected


@pytest.mark.parametrize(
    ("set_dip", "set_dd", "expected"),
    [
        (15, 270, True),  # under an overhang any set dipping into the face topples (eq. 11)
        (60, 270, True),
        (60, 90, False),
    ],
)
def test_toppling_overhang(set_dip, set_dd, expected):
    _, _, t = flags(face_normal(90, 110), [JointSet("J1", set_dip, set_dd)])
    assert bool(t[0]) is expected


def symmetric_wedge(axis_trend: float, half_angle_dd: float, dip: float) -> list[JointSet]:
    """Two sets of equal dip whose dip directions straddle ``axis_trend``: the axis trends there."""
    return [JointSet("A", dip, axis_trend - half_angle_dd), JointSet("B", dip, axis_trend + half_angle_dd)]


def test_wedge_axis_of_symmetric_pair():
    g = set_geometry(symmetric_wedge(90, 30, 50))
    # plunge of the axis: tan(plunge) = tan(50°)·cos(30°)
    assert abs(g.pair_trend[0] - 90) < 1e-9
    assert (
        abs(g.pair_plunge[0] - math.degrees(math.atan(math.tan(math.radians(50)) * math.cos(math.radians(30))))) < 1e-9
    )


@pytest.mark.parametrize(
    ("slope", "trend", "dip", "expected"),
    [
        (70, 90, 50, True),  # axis plunges ~45.9° E < 70°: daylights (eqs. 6, 7)
        (70, 90, 80, False),  # axis plunges ~78.5° > 70°
        (70, 115, 50, False),  # axis 25° off the face direction
        (110, 90, 80, True),  # overhang: the steep axis daylights too (eq. 8)
        (110, 270, 50, False),  # overhang, axis plunging into the rock
    ],
)
def test_wedge_rows(slope, trend, dip, expected):
    _, w, _ = flags(face_normal(90, slope), symmetric_wedge(trend, 30, dip))
    assert bool(w[0]) is expected


def test_wrap_around_0_360():
    # normal face looking at 355°, set dipping to 10°: 15° apart across north → planar feasible
    p, _, _ = flags(face_normal(355, 70), [JointSet("J", 40, 10), JointSet("K", 40, 20)])
    assert p.tolist() == [True, False]  # 15° → in, 25° → out
    # overhang looking at 5°: α_p = 185°; set dipping to 355° → 355 + 180 = 175° → 10° apart
    p, _, t = flags(face_normal(5, 110), [JointSet("J", 40, 355), JointSet("K", 40, 175)])
    assert p.tolist() == [True, False]
    assert t.tolist() == [False, True]  # toppling under the overhang: set dips into the face (175 ≈ 185)
    # toppling on a normal face looking at 350°: α_i + 180 = 355 for a set dipping to 175°
    _, _, t = flags(face_normal(350, 70), [JointSet("J", 60, 175), JointSet("K", 60, 145)])
    assert t.tolist() == [True, False]
    # wedge with the axis trending 358°
    _, w, _ = flags(face_normal(8, 70), symmetric_wedge(358, 30, 50))
    assert w.tolist() == [True]


def test_strict_inequalities_at_the_tolerance():
    g = set_geometry([JointSet("J", 40, 90)])
    dip = np.array([70.0, 70.0, 70.0, 40.0])
    dd = np.array([110.0, 109.999, 70.0 + 1e-3, 90.0])
    ok = planar_feasible(dip, dd, np.zeros(4, bool), g)[:, 0]
    assert ok.tolist() == [False, True, True, False]  # Δ = 20 excluded; β_i = β_p excluded


def test_friction_and_lateral_limits_options():
    face = face_normal(90, 70)
    sets = [JointSet("J1", 25, 90), JointSet("J2", 45, 90)]
    p, _, _ = flags(face, sets)
    assert p.tolist() == [True, True]
    p, _, _ = flags(face, sets, KinematicParams(friction_deg=30))
    assert p.tolist() == [False, True]  # J1 dips 25° < φ = 30°: no sliding
    # Goodman–Bray toppling: (90 − 60) + 30 = 60 < 70 feasible; (90 − 45) + 30 = 75 > 70 not
    _, _, t = flags(face, [JointSet("T1", 60, 270), JointSet("T2", 45, 270)], KinematicParams(friction_deg=30))
    assert t.tolist() == [True, False]
    # lateral limit per mechanism
    p, _, _ = flags(face_normal(90, 70), [JointSet("J", 40, 115)], KinematicParams(planar_tolerance_deg=30))
    assert p.tolist() == [True]


def test_horizontal_sliding_plane_and_wedge_axis_are_not_flagged():
    """Issue 29 §5: a horizontal set (dip 0) or wedge axis (plunge 0) has an arbitrary azimuth and cannot slide."""
    flat = [JointSet("H", 0.0, 0.0), JointSet("G", 4.0, 0.0), JointSet("S", 5.0, 0.0)]
    north = face_normal(0, 70)  # faces the flat set's conventional dip direction
    assert flags(north, flat, KinematicParams(min_sliding_plunge_deg=0.0))[0].tolist() == [True, True, True]
    assert flags(north, flat)[0].tolist() == [False, False, True]  # default minimum 5°
    assert flags(face_normal(0, 110), flat)[0].tolist() == [False, False, True]  # overhang row too
    assert flags(north, flat, KinematicParams(friction_deg=3.0))[0].tolist() == [False, True, True]  # φ instead
    # two sets 60/090 and 60/270: their intersection line is horizontal
    pair = [JointSet("J1", 60.0, 90.0), JointSet("J2", 60.0, 270.0)]
    g = set_geometry(pair)
    assert g.pair_plunge[0] == pytest.approx(0.0, abs=1e-6)
    face = face_normal(float(g.pair_trend[0]), 70)  # faces the arbitrary trend
    assert flags(face, pair, KinematicParams(min_sliding_plunge_deg=0.0))[1].tolist() == [True]
    assert flags(face, pair)[1].tolist() == [False]
    with pytest.raises(ConfigError, match="min_sliding_plunge_deg"):
        KinematicParams(min_sliding_plunge_deg=-1.0)


def test_parallel_sets_have_no_wedge_and_bad_input_raises():
    g = set_geometry([JointSet("A", 50, 90), JointSet("B", 50, 90), JointSet("C", 54, 90), JointSet("D", 56, 90)])
    assert g.pair_valid.tolist() == [False, False, True, False, True, False]  # 4° apart: no wedge; 6°: wedge
    dip, dd, oh = slope_orientation(face_normal(90, 89)[None])
    assert not wedge_feasible(dip, dd, oh, g)[0, 0]
    with pytest.raises(ConfigError, match="dip_deg"):
        JointSet("X", 95, 0)
    with pytest.raises(ConfigError, match="tolerance"):
        KinematicParams(tolerance_deg=0)
    with pytest.raises(ConfigError, match="normals"):
        analyse(np.zeros((3, 3)), g)


# ---------------------------------------------------------------------------------------------
# Loop-per-point, loop-per-set reference (the oracle).  Plain math, no numpy broadcasting.
# ---------------------------------------------------------------------------------------------


def ref_dip_dipdir(n):
    nx, ny, nz = n
    norm = math.sqrt(nx * nx + ny * ny + nz * nz)
    nx, ny, nz = nx / norm, ny / norm, nz / norm
    overhang = nz < 0
    if overhang:
        nx, ny, nz = -nx, -ny, -nz
    dip = math.degrees(math.acos(max(-1.0, min(1.0, nz))))
    dd = math.degrees(math.atan2(nx, ny)) % 360.0 if math.hypot(nx, ny) > 1e-12 else 0.0
    return dip, dd, overhang


def ref_diff(a, b):
    d = (a - b) % 360.0
    return min(d, 360.0 - d)


def ref_up_normal(dip, dd):
    d, a = math.radians(dip), math.radians(dd)
    return (math.sin(d) * math.sin(a), math.sin(d) * math.cos(a), math.cos(d))


def ref_line(trend, plunge):
    t, p = math.radians(trend), math.radians(plunge)
    return (math.cos(p) * math.sin(t), math.cos(p) * math.cos(t), -math.sin(p))


def ref_intersection(s1, s2):
    a = ref_up_normal(s1.dip_deg, s1.dip_direction_deg)
    b = ref_up_normal(s2.dip_deg, s2.dip_direction_deg)
    c = (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])
    norm = math.sqrt(sum(x * x for x in c))
    c = tuple(x / norm for x in c)
    if c[2] > 0:
        c = tuple(-x for x in c)
    plunge = math.degrees(math.asin(-c[2]))
    trend = math.degrees(math.atan2(c[0], c[1])) % 360.0 if math.hypot(c[0], c[1]) > 1e-12 else 0.0
    angle = math.degrees(math.acos(min(1.0, abs(sum(x * y for x, y in zip(a, b))))))
    return trend, plunge, angle


def ref_analyse(normals, sets, kp: KinematicParams, sp: SusceptibilityParams):
    """Per point: (planar feasible list, wedge list, toppling list, planar S, wedge S, toppling S)."""
    out = []
    w = sp.weights
    for n in normals:
        norm = math.sqrt(sum(x * x for x in n))
        nu = [x / norm for x in n]
        dip, dd, oh = ref_dip_dipdir(n)
        res = {}
        for mech in ("planar", "wedge", "toppling"):
            t = kp.tolerance(mech)
            flags_, scores = [], []
            combos: list[tuple[int, ...]] = (
                [(i, j) for i in range(len(sets)) for j in range(i + 1, len(sets))]
                if mech == "wedge"
                else [(i,) for i in range(len(sets))]
            )
            for combo in combos:
                if mech == "wedge":
                    s1, s2 = sets[combo[0]], sets[combo[1]]
                    trend, plunge, angle = ref_intersection(s1, s2)
                    if angle < kp.min_wedge_angle_deg:
                        flags_.append(False)
                        scores.append(0.0)
                        continue
                    if oh:
                        ok = ref_diff(dd, trend + 180.0) < t
                    else:
                        ok = ref_diff(dd, trend) < t and plunge < dip
                    if kp.friction_deg is not None:
                        ok = ok and plunge > kp.friction_deg
                    else:
                        ok = ok and plunge >= kp.min_sliding_plunge_deg
                    line = ref_line(trend, plunge)
                    fs = math.sqrt(
                        (sp.spacing_ref_m / (sp.spacing_ref_m + s1.spacing_m))
                        * (sp.spacing_ref_m / (sp.spacing_ref_m + s2.spacing_m))
                    )
                    fp = math.sqrt(
                        (s1.persistence_m / (s1.persistence_m + sp.persistence_ref_m))
                        * (s2.persistence_m / (s2.persistence_m + sp.persistence_ref_m))
                    )
                    fb = math.sin(math.radians(plunge))
                    factors = {"spacing": fs, "persistence": fp, "slope_angle": fb}
                    factors["wedge_angle"] = math.sin(math.radians(angle))
                else:
                    s1 = sets[combo[0]]
                    a, b = s1.dip_direction_deg % 360.0, s1.dip_deg
                    if mech == "planar":
                        ok = ref_diff(dd, a + 180.0) < t if oh else (ref_diff(dd, a) < t and b < dip)
                        if kp.friction_deg is not None:
                            ok = ok and b > kp.friction_deg
                        else:
                            ok = ok and b >= kp.min_sliding_plunge_deg
                        line = ref_line(a, b)
                    else:
                        phi = kp.friction_deg or 0.0
                        ok = ref_diff(dd, a) < t if oh else (ref_diff(dd, a + 180.0) < t and 90.0 - b + phi < dip)
                        up = ref_up_normal(b, a)
                        line = (-up[0], -up[1], -up[2])
                    factors = {
                        "spacing": sp.spacing_ref_m / (sp.spacing_ref_m + s1.spacing_m),
                        "persistence": s1.persistence_m / (s1.persistence_m + sp.persistence_ref_m),
                        "slope_angle": math.sin(math.radians(b)),
                    }
                factors["incidence"] = max(0.0, min(1.0, sum(x * y for x, y in zip(line, nu))))
                wsum = sum(w[k] for k in factors)
                s = 1.0
                for k, v in factors.items():
                    s *= max(v, 0.0) ** (w[k] / wsum)
                flags_.append(bool(ok))
                scores.append(s if ok else 0.0)
            if sp.combine == "max":
                total = max(scores) if scores else 0.0
            else:
                prod = 1.0
                for s in scores:
                    prod *= 1.0 - s
                total = 1.0 - prod
            res[mech] = (flags_, total)
        out.append((dip, dd, oh, res))
    return out


def random_sets(rng, k):
    return [
        JointSet(
            f"J{i + 1}",
            float(rng.uniform(5, 88)),
            float(rng.uniform(0, 360)),
            float(rng.uniform(0.1, 3.0)),
            float(rng.uniform(0.5, 10.0)),
        )
        for i in range(k)
    ]


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("combine", ["prob_or", "max"])
def test_vectorised_matches_loop_reference(seed, combine):
    rng = np.random.default_rng(seed)
    sets = random_sets(rng, 4)
    kp = KinematicParams(tolerance_deg=25.0, friction_deg=[None, 20.0, 10.0][seed])
    sp = SusceptibilityParams(
        weights={"spacing": 1.0, "persistence": 2.0, "incidence": 1.5, "slope_angle": 0.5, "wedge_angle": 1.0},
        combine=combine,
    )
    normals = rng.normal(size=(600, 3))
    normals[:5] = [[0, 0, 1], [0, 0, -1], [1, 0, 0], [0, -1, 0], [0.3, 0.2, -0.01]]
    g = set_geometry(sets, kp)
    res = analyse(normals, g, kp, sp, chunk=97)
    ref = ref_analyse(normals, sets, kp, sp)
    bitpos = np.uint64(1) << np.arange(6, dtype=np.uint64)
    for p, (dip, dd, oh, rr) in enumerate(ref):
        assert abs(res.slope_dip[p] - dip) < 1e-9 and ref_diff(res.slope_dipdir[p], dd) < 1e-9
        assert bool(res.overhang[p]) == oh
        for mech, (flags_, total) in rr.items():
            m = res.mechanisms[mech]
            got = [(int(m.bits[p]) & int(bitpos[k])) != 0 for k in range(len(flags_))]
            assert got == flags_, (p, mech)
            assert bool(m.feasible[p]) == any(flags_)
            assert abs(m.index[p] - total) < 1e-9, (p, mech, m.index[p], total)
    # every mechanism is exercised (no vacuous comparison)
    for mech in ("planar", "wedge", "toppling"):
        assert 20 < res.mechanisms[mech].feasible.sum() < 580


def test_chunking_and_determinism():
    rng = np.random.default_rng(7)
    g = set_geometry(random_sets(rng, 5))
    normals = rng.normal(size=(5000, 3))
    a = analyse(normals, g, chunk=1000)
    b = analyse(normals, g, chunk=333)
    c = analyse(normals, g, chunk=1000)
    for m in ("planar", "wedge", "toppling"):
        np.testing.assert_allclose(a.mechanisms[m].index, b.mechanisms[m].index, rtol=0, atol=1e-15)
        np.testing.assert_array_equal(a.mechanisms[m].bits, b.mechanisms[m].bits)
        np.testing.assert_array_equal(a.mechanisms[m].count, b.mechanisms[m].count)
        np.testing.assert_array_equal(a.mechanisms[m].index, c.mechanisms[m].index)
        assert a.mechanisms[m].count.sum() >= a.mechanisms[m].feasible.sum()
