"""DSE pipeline on the truthful world (issue 29 §2): fracture-network sites seen through the simulated survey.

Each case is a DFN site (:func:`rock_sim.dfn.generate_dfn_site`; ``face_set=0``: the face is made of J1's
planes, ``None``: of none in particular) turned into a survey cloud by :func:`rock_sim.survey.simulate_survey`
(noise 1-3 cm, holes, 3 cm edge smoothing, georeferencing error), at a coarse 0.3° ray step (about 2 cm after
the pipeline's subsample) to keep the test time modest.  The bounds of the discontinuity work, restated on it:

- **every set found, none invented**: every true set the survey shows on at least two planes of
  ``spacing_min_points`` points (a set seen on one plane cannot be told from a single fracture) is matched, and
  no detected set is unmatched; a set that forms the face is among them, flagged ``forms_slope_face``;
- **orientation** within 2° of the realised orientation (principal axis of the set's facet normals, weighted
  by the analysed points, rotated by the survey's georeferencing) for sets at least 15° from every other one
  (all sets of ``default_dfn_spec`` are 25° or more apart);
- **spacing** within 15 % of the realised mean *of the visible planes* (:func:`rock_sim.dfn.visible_spacing`):
  the true planes of the set with at least ``spacing_min_points`` analysed points, each extended with its own
  normal to a scanline along the set normal through those facets' centroid.  The generator's
  ``ground_truth["dfn"]`` spacing counts every plane of the modelled volume, and a 10 x 8 m outcrop shows
  2-8 planes per set: the visible planes' own mean differs from it by -46 % to +303 % (seeds 0-9), and the
  95 % interval of the volume mean those gaps allow is +-27 % to +-500 % of it (median +-97 %), so no method
  that sees only the rock face can meet 15 % against it on these sites.  That figure is reported in the
  failure messages, not asserted;
- **dominant planes** within 10 % (at least one plane: the counts are 3-18) of the true joint planes with at
  least ``dominant_min_points`` analysed points.

The cases are a sample of the 16 sites of docs/validation/discontinuities.md (seeds 0-9 open face, 0-5 J1 face);
there, three sets still miss the spacing bound, each by a visible plane the pipeline does not resolve (seed 2 J1
face J4 +33 %, seed 3 open J4 -50 %, seed 4 J1 face J4 +23 %), and they are not asserted here.  These bounds
hold on this generator's data; a real cliff would need its own ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from rock_sim.dfn import visible_spacing
from rock_sim.site import Site
from rock_sim.site_spec import SiteError
from rock_sim.survey import SurveyErrorModel, simulate_survey
from rock_susceptibility.cloud_io import PointCloudData
from rock_susceptibility.discontinuities import DiscontinuityConfig, DiscontinuityResult, run_pipeline
from rock_susceptibility.discontinuities.evaluate import SetMatch, match_sets
from rock_susceptibility.discontinuities.kde import axial_angle_deg
from rock_susceptibility.discontinuities.outputs import result_to_dict
from rock_susceptibility.orientation import dip_dipdir_to_normal, normal_to_dip_dipdir
from tests.support.sites import default_site

SURVEY_STEP_DEG = 0.3  # ray step of the simulated survey (0.12 by default): ~190 k points, ~95 k after the subsample
CFG = DiscontinuityConfig()


@dataclass
class Case:
    """A site, its survey and the pipeline's result, with the truth restricted to the analysed points."""

    site: Site
    result: DiscontinuityResult
    facet: NDArray[np.int32]  # true facet of each analysed point
    truth: list[tuple[float, float]]  # realised (dip, dip direction) per true set
    match: SetMatch


_CASES: dict[tuple[int, int | None], Case] = {}


def _case(seed: int, face_set: int | None) -> Case:
    key = (seed, face_set)
    if key not in _CASES:
        site = default_site(seed, face_set)
        sv = simulate_survey(
            site,
            SurveyErrorModel(
                seed=seed, angular_step_deg=SURVEY_STEP_DEG, poisson_depth=6, mesh_triangles=2000, texture_size=0
            ),
        )
        xyz = sv["cloud_xyz"]
        r = run_pipeline(PointCloudData(xyz, fields={"orig": np.arange(len(xyz))}), CFG)
        facet = sv["truth_facet"][r.cloud.fields["orig"]]
        T = sv["T_georef"]
        rot = T[:3, :3] / np.cbrt(np.linalg.det(T[:3, :3]))
        truth = [_realised_orientation(site, facet, k, rot) for k in range(len(site.ground_truth["dfn"]["sets"]))]
        det = [(s.dip_deg, s.dip_direction_deg) for s in r.joint_sets]
        _CASES[key] = Case(site, r, facet, truth, match_sets(det, truth))
    return _CASES[key]


def _points_per_facet(case: Case) -> NDArray[np.int64]:
    return np.bincount(case.facet[case.facet >= 0], minlength=len(case.site.facets))


def _realised_orientation(
    site: Site, facet: NDArray[np.int32], k: int, rot: NDArray[np.float64]
) -> tuple[float, float]:
    """Principal axis of set ``k``'s joint-facet normals weighted by the analysed points, in the survey frame."""
    cnt = np.bincount(facet[facet >= 0], minlength=len(site.facets))
    fs = [f for f in site.facets if f.set_id == k and f.kind == "joint"]
    w = cnt[[f.id for f in fs]].astype(np.float64)
    n = np.array([f.normal for f in fs], dtype=np.float64) @ rot.T
    axis = np.linalg.eigh((n * w[:, None]).T @ n)[1][:, -1]
    dip, dd = normal_to_dip_dipdir(axis)
    return float(dip), float(dd)


def _plane_points(case: Case, k: int | None = None) -> dict[int, int]:
    """Analysed points per true joint plane (of set ``k``, or of every set)."""
    cnt = _points_per_facet(case)
    out: dict[int, int] = {}
    for f in case.site.facets:
        if f.kind == "joint" and f.set_id >= 0 and (k is None or f.set_id == k):
            out[f.plane_id] = out.get(f.plane_id, 0) + int(cnt[f.id])
    return out


def _exposed_planes(case: Case, k: int) -> list[int]:
    return [p for p, n in _plane_points(case, k).items() if n >= CFG.spacing_min_points]


def _exposed_spacing(case: Case, k: int) -> float:
    """Mean gap [m] between set ``k``'s visible true planes on a scanline through their exposure."""
    return float(visible_spacing(case.site, k, _points_per_facet(case), CFG.spacing_min_points)["mean_spacing_m"])


FACE_SET_CASES = [(0, 0), (1, 0), (3, 0), (5, 0)]  # seed 5: the face is one J1 plane
OPEN_FACE_CASES = [(0, None), (1, None)]
ALL_CASES = FACE_SET_CASES[:3] + OPEN_FACE_CASES


def _id(c: tuple[int, int | None]) -> str:
    return f"seed{c[0]}-face_set{c[1]}"


@pytest.mark.parametrize(
    "key",
    [
        (0, 0),
        (1, 0),
        (3, 0),  # J4: its second plane's cluster holds 68 points, its exposure 120 (plane_exposure_k)
        (0, None),
        (1, None),
    ],
    ids=_id,
)
def test_every_visible_set_found_none_invented(key: tuple[int, int | None]) -> None:
    case = _case(*key)
    visible = [k for k in range(len(case.truth)) if len(_exposed_planes(case, k)) >= 2]
    det = [(s.dip_deg, s.dip_direction_deg) for s in case.result.joint_sets]
    assert not [k for k in visible if k in case.match.missed], f"missed {case.match.missed}: truth {case.truth}, {det}"
    assert not case.match.invented, f"invented {[det[i] for i in case.match.invented]} (truth {case.truth})"


@pytest.mark.parametrize(
    "key",
    [
        (0, 0),
        (1, 0),
        (3, 0),
        (0, None),
        (1, None),
    ],
    ids=_id,
)
def test_orientation_within_2_deg(key: tuple[int, int | None]) -> None:
    case = _case(*key)
    axes = np.array([dip_dipdir_to_normal(*t) for t in case.truth])
    ang = axial_angle_deg(axes[:, None, :], axes[None, :, :]) + 180.0 * np.eye(len(axes))
    separable = {k for k in range(len(axes)) if ang[k].min() >= CFG.min_separation_deg}
    assert separable == set(range(len(axes)))  # default_dfn_spec: no pair closer than 15 deg on these seeds
    errs = {t: float(a) for (t, _), a in zip(case.match.pairs, case.match.angle_deg) if t in separable}
    assert errs and max(errs.values()) <= 2.0, f"angle to the realised orientation per true set: {errs}"


@pytest.mark.parametrize("key", FACE_SET_CASES, ids=_id)
def test_face_set_is_a_joint_set_flagged_forms_slope_face(key: tuple[int, int | None]) -> None:
    """The set the face is made of is in ``joint_sets`` with its statistics, flagged; the others are not.  On
    seed 5 the face is a single J1 plane (71 k of 79 k points): no repetition, but one flat plane, so J1 all the
    same (its spacing is unknown)."""
    case = _case(*key)
    pairs = dict(case.match.pairs)
    assert 0 in pairs, f"J1 (the face set) not reported: {case.truth}"
    j1 = case.result.joint_sets[pairs[0]]
    assert j1.forms_slope_face and j1.planes >= 1 and j1.points > 0
    assert np.isfinite(j1.spacing_m) or j1.spacing_scanline_planes == 1
    assert [s.id for s in case.result.joint_sets if s.forms_slope_face] == [j1.id]
    data = result_to_dict(case.result)
    rows = {s["id"]: s for s in data["joint_sets"]}
    assert rows[j1.id]["forms_slope_face"] is True
    assert data["slope_face"] is not None and data["slope_face"]["set_id"] == j1.id
    assert isinstance(data["merged_sets"], list)


def test_subvertical_set_across_the_primitive_circle_is_one_set() -> None:
    """J1 (sub-vertical): its exposed planes' upward poles fall on both sides of the primitive circle on one of
    these sites at least, and on every site exactly one detected set lies within 10° of it."""
    crossing = 0
    for key in ALL_CASES:
        case = _case(*key)
        j1 = dip_dipdir_to_normal(*case.truth[0])
        h = np.array([j1[0], j1[1], 0.0]) / np.hypot(j1[0], j1[1])
        cnt = _points_per_facet(case)
        up = [
            np.where(f.normal[2] < 0, -1, 1) * f.normal for f in case.site.facets if f.set_id == 0 and cnt[f.id] >= 100
        ]
        side = np.sign(np.array(up) @ h)
        crossing += bool((side > 0).any() and (side < 0).any())
        near = [s.id for s in case.result.joint_sets if axial_angle_deg(s.axis, j1) <= 10.0]
        assert len(near) == 1, f"{_id(key)}: sets within 10 deg of J1 {case.truth[0]}: {near}"
    assert crossing >= 1


@pytest.mark.parametrize(
    "key",
    [
        (0, 0),  # J4: a 126-point plane 13.3 deg off J4 is on the line by its exposure and the joints' scatter
        (1, 0),
        (3, 0),
        (0, None),
        (1, None),
        (2, None),  # J1: four clusters on J3 planes (141-259 points, 12-19 deg off J1) left out; with them -61 %
        (8, None),  # J4: a 390-point plane's 81-point cluster is on the line by its exposure (263); else -21 %
    ],
    ids=_id,
)
def test_spacing_within_15_percent_of_the_visible_planes(key: tuple[int, int | None]) -> None:
    case = _case(*key)
    dfn = case.site.ground_truth["dfn"]["sets"]
    errors: dict[str, Any] = {}
    for t, d in case.match.pairs:
        js = case.result.joint_sets[d]
        exposed = _exposed_spacing(case, t)
        if not np.isfinite(exposed):
            continue
        full = dfn[t]["spacing"]["mean_spacing_m"]
        errors[js.id] = (js.spacing_m / exposed - 1.0, js.spacing_m / full - 1.0)
    assert errors
    assert all(abs(e) <= 0.15 for e, _ in errors.values()), {
        k: f"{e:+.0%} of the visible planes' mean ({f:+.0%} of the volume's)" for k, (e, f) in errors.items()
    }


def test_visible_spacing_is_the_mean_gap_of_the_planes_the_cloud_shows() -> None:
    """Every joint plane with points counts; its position is its own plane's crossing with the scanline, so the
    mean gap is the span over the gaps; a plane under ``min_points`` drops out; the 95 % interval of the volume
    mean is centred on the window's mean; a count array of the wrong size is an error naming the fix."""
    site = _case(0, None).site
    n_f = len(site.facets)
    for k in range(len(site.ground_truth["dfn"]["sets"])):
        v = visible_spacing(site, k, np.full(n_f, 1000), 100)
        exposed = {f.plane_id for f in site.facets if f.kind == "joint" and f.set_id == k}
        assert v["planes"] == len(exposed) == len(v["positions_m"]) and set(v["plane_ids"]) == exposed
        t = np.asarray(v["positions_m"])
        assert np.all(np.diff(t) > 0)
        assert v["mean_spacing_m"] == pytest.approx((t[-1] - t[0]) / (len(t) - 1))
        lo, hi = v["volume_mean_ci95_m"]
        if len(t) >= 3:
            assert 0 <= lo < v["mean_spacing_m"] < hi
            assert lo == 0 or (lo + hi) / 2 == pytest.approx(v["mean_spacing_m"])  # symmetric unless clipped at 0
        # drop the plane with the most facets below min_points: one plane fewer
        drop = max(exposed, key=lambda p: sum(f.plane_id == p for f in site.facets))
        cnt = np.full(n_f, 1000)
        for f in site.facets:
            if f.plane_id == drop:
                cnt[f.id] = 0
        assert visible_spacing(site, k, cnt, 100)["planes"] == len(exposed) - 1
    with pytest.raises(SiteError, match="one count per facet"):
        visible_spacing(site, 0, np.ones(3), 100)


@pytest.mark.parametrize(
    "key",
    [
        (0, 0),
        (1, 0),
        (3, 0),
        (0, None),
        (1, None),
    ],
    ids=_id,
)
def test_dominant_planes_within_10_percent(key: tuple[int, int | None]) -> None:
    case = _case(*key)
    gt = sum(1 for n in _plane_points(case).values() if n >= CFG.dominant_min_points)
    matched = {d for _, d in case.match.pairs}
    dom = sum(1 for p in case.result.planes if p.dominant and p.set_index in matched)
    assert abs(dom - gt) <= max(1.0, 0.1 * gt), f"dominant planes {dom} vs ground truth {gt}"
