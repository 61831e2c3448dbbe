"""DSE pipeline on synthetic fractured cliffs from rock_sim.site (issue 4 accuracy bounds).

Bounds (issue 4): every generated joint set found and none invented, dip and dip-direction errors ≤ 2°,
dominant-plane count within 10 % of the ground truth (joint planes with ≥ 1500 cloud points), spacing
within 15 %.

The site's non-joint surfaces make real pole clusters: the receding side wings and the crest (a few big
facets each) and the block-closing fractures (one per block, oriented individually over ±20° about four
preferred directions).  The pipeline's set validation (``set_support``: effective number of planes and
the parallel-family test on the plane normals) must reject them; "invented" is any detected set that
matches no generated set.

- default run, seed 0 (4 sets incl. the sub-vertical J1 whose planes cross the primitive circle).
- slow, seed 0 and seeds 1-6 / 3-6 sets at the generator's 3 cm spacing: the same bounds, xfail(strict=True)
  where the measured behaviour misses them (the reasons give the measured figures). At 3 cm seeds 0 and 6
  pass; no seed invents a set; seeds 1-5 miss another bound. Strict, so a seed that starts to pass fails the
  run until its mark is removed.
- the parallel-family thresholds were chosen on seeds 0-3 (3 and 4 cm) and checked on seeds 4-6.
- the plane split / own-plane merge / border completion (``split_rms_ratio``, ``merge_rms_ratio``,
  ``absorb_iterations``; off by default, see discontinuities.yaml) raise the dominant-plane counts at 3 cm
  from 54/61/36/15/37/57/57 to 54/67/36/19/43/62/57 (seeds 0-6; ground truth 53/84/57/28/47/65/56) without
  changing any set orientation, and seed 4 then meets every bound (slow test below); the remaining
  shortfall is J1 planes inside the slope-face pole cluster.
- spacing: measured against the spacing the site realises (its ground-truth planes, same estimator), because
  the generator's ``spacing_m`` is not realised by its geometry; xfail(strict=True), figures in the reason.
  The mean gap (``spacing_full_m``, ISRM's mean spacing) against the realised mean does better: 28 of the 31
  sets at 3 cm within 15 % (-19 % to +21 %), against 19 for the reported median (-37 % to +54 %); ``spacing_m``
  stays the median, because this was measured after the fact and the susceptibility maps use it.
- where the J1 shortfall comes from (default config, 3 cm; each ground-truth J1 plane with >= 1500 points
  traced to the detected plane holding most of its points): the generator tilts a third of J1's planes
  away from the vertical by 7-9.5 deg, to 77-81 deg dip, i.e. 2-6 deg from the slope face, whose own
  facets scatter as far; their points go to the slope-face cluster (seed 1: 13 of 35 planes, seed 5: 7 of
  20, seed 4: 2 of 22; seeds 2 and 3: the face mode itself is pulled to 80 / 77 deg and all 27 / 13 go).
  J1's set axis is then the mean of the other two thirds, 2-4 deg too steep (seeds 1, 5).  Of the J1
  planes that are assigned to J1, DBSCAN chains the fronts of adjacent blocks (a few degrees apart, a
  continuous fold) into one cluster: seed 1's 20 such planes end up in 13 detected planes, seed 4's 19 in 14.
- why the J1 orientation bound is out of reach by orientation (DSE's method or ours) on seeds
  1, 2, 3 and 5: by the exact facet normals (no noise), 12-27 % of J1's points lie nearer the slope-face axis
  than J1's own axis (seeds 0, 4 and 6: 0 %), the face axis is 12-15 deg from J1 there (17-18 deg on seeds
  0 and 6) and 90 % of the face's points scatter 10-17 deg about it; the axial vMF mixture started at the
  true set axes (face component at the large-scale face axis, κ 50-200) still ends 2.5-3.9 deg from J1's
  realised axis on seeds 1-3 (measured 2026-12-22).
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from rock_sim import site as site_mod
from rock_sim.site_io import load_site
from rock_susceptibility.cloud_io import PointCloudData, read_cloud
from rock_susceptibility.discontinuities import DiscontinuityConfig, run_pipeline
from rock_susceptibility.discontinuities.evaluate import match_sets
from rock_susceptibility.discontinuities.planes import spacing_full

_CACHE: dict[tuple[int, int, float], tuple] = {}
COMMITTED_SITE = Path(__file__).resolve().parents[4] / "bags" / "site"
FAST_SPACING_M = 0.04  # default run: ~350 k points instead of ~600 k at the generator default 0.03 m


def _run(seed: int, n_sets: int, spacing: float = FAST_SPACING_M):
    key = (seed, n_sets, spacing)
    if key not in _CACHE:
        site = site_mod.generate_site(site_mod.default_spec(seed, n_sets, point_spacing_m=spacing))
        cloud = PointCloudData(site.cloud_xyz, fields={"orig": np.arange(len(site.cloud_xyz))})
        result = run_pipeline(cloud, DiscontinuityConfig())
        _CACHE[key] = (site, result)
    return _CACHE[key]


def _truth(site) -> list[tuple[float, float]]:
    """The sets as realised in the site's facets (not the designed means: the sampling of a set's planes
    moves its mean by 0.1-1.8°, see ``sim.site.realised_orientation``)."""
    return site_mod.realised_set_orientations(site.ground_truth)


def _gt_dominant_joint_planes(site, min_points: int = 1500) -> int:
    cnt = np.bincount(site.cloud_facet, minlength=max(f.id for f in site.facets) + 1)
    per_plane: dict[int, int] = defaultdict(int)
    kind = {}
    for f in site.facets:
        per_plane[f.plane_id] += int(cnt[f.id])
        kind[f.plane_id] = f.kind
    return sum(1 for p, v in per_plane.items() if v >= min_points and kind[p] == "joint")


def _check_accuracy(seed: int, n_sets: int, spacing: float = FAST_SPACING_M) -> None:
    _check_result(*_run(seed, n_sets, spacing))


def _check_result(site, r) -> None:
    truth = _truth(site)
    det = [(s.dip_deg, s.dip_direction_deg) for s in r.joint_sets]
    m = match_sets(det, truth)
    assert not m.missed, f"missed true sets {[truth[i] for i in m.missed]}; detected {det}"
    assert m.dip_err_deg.max() <= 2.0, f"dip errors {m.dip_err_deg}"
    assert m.dipdir_err_deg.max() <= 2.0, f"dip direction errors {m.dipdir_err_deg}"
    orig = r.cloud.fields["orig"]
    assert len(orig) == len(site.cloud_xyz)  # no subsampling at this spacing: point thresholds are comparable
    matched = {d for _, d in m.pairs}
    dom = sum(1 for p in r.planes if p.dominant and p.set_index in matched)
    gt = _gt_dominant_joint_planes(site)
    assert abs(dom - gt) <= 0.1 * gt, f"dominant planes {dom} vs ground truth {gt}"
    assert not m.invented, f"invented sets {[det[i] for i in m.invented]} (truth {truth})"


def test_site_seed0_four_sets() -> None:
    _check_accuracy(0, 4)


@pytest.mark.slow
def test_site_seed0_full_density() -> None:
    _check_accuracy(0, 4, 0.03)


def test_site_fracture_peaks_rejected_as_no_parallel_family() -> None:
    """The block-closing fractures (one per block, each oriented on its own) make pole peaks with several
    effective planes; the parallel-family test, not the repetition test, rejects at least one of them."""
    site, r = _run(0, 4)
    truth = _truth(site)
    assert r.rejected_sets
    by_family = []
    for x in r.rejected_sets:
        assert x["reason"] and {"parallel_planes", "parallel_share", "parallel_point_share"} <= set(x)
        if "effective planes" not in x["reason"]:
            assert "parallel family" in x["reason"]
            by_family.append(x)
    assert by_family
    # none of them is a generated set
    m = match_sets([(x["dip_deg"], x["dip_direction_deg"]) for x in by_family], truth, 10)
    assert not m.pairs


def test_site_subvertical_set_is_one_set() -> None:
    site, r = _run(0, 4)
    j1 = site.ground_truth["joint_sets"][0]
    assert j1["subvertical"]
    # its facets' outward normals point both up and down (poles on both sides of the primitive circle) ...
    n = np.array([f.normal for f in site.facets if f.set_id == 0])
    assert (n[:, 2] > 0).any() and (n[:, 2] < 0).any()
    # ... and exactly one detected set lies within 10° of it
    m = match_sets(
        [(s.dip_deg, s.dip_direction_deg) for s in r.joint_sets], [(j1["dip_deg"], j1["dip_direction_deg"])], 10
    )
    assert len(m.pairs) == 1
    near = [
        s
        for s in r.joint_sets
        if match_sets([(s.dip_deg, s.dip_direction_deg)], [(j1["dip_deg"], j1["dip_direction_deg"])], 10).pairs
    ]
    assert len(near) == 1


def test_site_outward_normals() -> None:
    site, r = _run(0, 4)
    normal_true = site.cloud_normal[r.cloud.fields["orig"]]
    agree = np.sum(r.local.normal * normal_true, axis=1) > 0
    assert agree.mean() > 0.995
    over = normal_true[:, 2] < -0.05  # overhanging facets keep a downward outward normal
    assert over.any() and agree[over].mean() > 0.99


def test_committed_site_sets_and_its_subvertical_set_is_not_split() -> None:
    """The sample site of the demo (bags/site: 15 m x 12 m, 5 cm cloud, seed 7). Its sub-vertical J1 (85°)
    has planes tilted 8-9° across the vertical and as far towards the face, so its poles make two density
    peaks, one on each side of the primitive circle, which the mixture fit leaves 13° apart. Without the
    separation enforced after the fit they were two sets: 86.8/350.7 (invented) and 79.9/171.9 (4.7° off)."""
    site = load_site(COMMITTED_SITE)
    truth = [site_mod.realised_orientation(site, k) for k in range(len(site.ground_truth["joint_sets"]))]
    truth_dd = [(t["dip_deg"], t["dip_direction_deg"]) for t in truth]
    r = run_pipeline(read_cloud(COMMITTED_SITE / "cloud.ply"), DiscontinuityConfig())
    det = [(s.dip_deg, s.dip_direction_deg) for s in r.joint_sets]
    m = match_sets(det, truth_dd)
    assert not m.missed and not m.invented, f"detected {det}, truth {truth_dd}"
    assert m.dip_err_deg.max() <= 2.0 and m.dipdir_err_deg.max() <= 2.0, (m.dip_err_deg, m.dipdir_err_deg)
    shares = [s.share for s in r.joint_sets]
    assert shares == sorted(shares, reverse=True)  # J1… by decreasing share, also after the merge
    assert sorted({p.set_index for p in r.planes}) == list(range(len(r.joint_sets)))


def _realised_spacing(site, set_index: int, axis, min_points: int, coplanar_m: float) -> float:
    """The set's spacing as the site realises it, by the pipeline's own estimator (``spacing_full``, median):
    the ground-truth planes of the set with at least ``min_points`` cloud points, each at the mean offset of
    its points along ``axis``."""
    fac_plane = np.array([f.plane_id for f in site.facets])
    fac_set = np.array([f.set_id if f.kind == "joint" else -1 for f in site.facets])
    sel = fac_set[site.cloud_facet] == set_index
    _, inv, cnt = np.unique(fac_plane[site.cloud_facet[sel]], return_inverse=True, return_counts=True)
    offsets = np.bincount(inv, site.cloud_xyz[sel] @ np.asarray(axis, np.float64)) / cnt
    planes = [SimpleNamespace(d_m=float(d)) for d in offsets[cnt >= min_points]]
    return spacing_full(planes, coplanar_m)[1]


@pytest.mark.xfail(
    strict=True,
    reason="the generator's spacing_m (0.95-3.0 m) is the pitch of a family grid that < 5 % of its joint planes "
    "lie on (a block plane snaps to it only >= 0.75 spacing from the block centre), so the test measures against "
    "the realised spacing (same estimator on the ground-truth planes, 0.11-0.74 m at 3 cm). Seed 0 at 4 cm: J1 "
    "+20 %, J4 +37 % (J2 -3 %, J3 +7 %). At 3 cm on seeds 0-6, 19 of the 31 matched sets are within 15 %, the "
    "others -37 % to +54 %: the planes lie at random offsets, and the median gap of ~50 of them moves when a "
    "few planes are merged, split or missed",
)
def test_site_spacing_within_15_percent() -> None:
    site, r = _run(0, 4)
    cfg = DiscontinuityConfig()
    truth = _truth(site)
    m = match_sets([(s.dip_deg, s.dip_direction_deg) for s in r.joint_sets], truth)
    assert len(m.pairs) == len(truth)
    errors = {}
    for t, d in m.pairs:
        js = r.joint_sets[d]
        real = _realised_spacing(site, t, js.axis, cfg.spacing_min_points, cfg.spacing_coplanar_m)
        errors[js.id] = (js.spacing_m / real - 1.0, site.ground_truth["joint_sets"][t]["spacing_m"])
    assert all(abs(e) <= 0.15 for e, _ in errors.values()), {
        k: (f"{e:+.0%}", f"nominal {n:.2f} m") for k, (e, n) in errors.items()
    }


def _xfail(reason: str) -> pytest.MarkDecorator:
    return pytest.mark.xfail(strict=True, reason="measured at 3 cm, default config: " + reason)


@pytest.mark.slow
@pytest.mark.parametrize(
    "seed, n_sets",
    [
        pytest.param(
            1,
            5,
            marks=_xfail(
                "all 5 sets found, none invented; sub-vertical J1 dip error 3.15° "
                "(> 2°; 89.3/359.2 = 90.7/179.2 vs realised 87.6/179.3: "
                "its planes tilted towards the face fall in the slope-face cluster); dominant planes 61 vs 84 "
                "ground truth (-27 %)"
            ),
        ),
        pytest.param(
            2,
            6,
            marks=_xfail(
                "J1 (85.7/176.6) missed: the face-parallel J1 (11° from the face, a third of its planes 77-79° dip) "
                "merges with the slope-face cluster (127 k of its points there); the other sets within 1.3°; "
                "none invented; dominant planes 36 vs 57 (-37 %, 27 of the missing ones are J1 planes in the face)"
            ),
        ),
        pytest.param(
            3,
            3,
            marks=_xfail(
                "face-parallel J1 (85.4/187.6, 12.8° from the face) missed: 64 k of its points fall in the "
                "slope-face cluster; none invented; dominant planes 15 vs 28 (-46 %)"
            ),
        ),
        pytest.param(
            4,
            4,
            marks=_xfail(
                "all 4 sets found within 1.5°, none invented (the fracture peaks 84.8/231, 83.3/126, 71.2/231 are "
                "rejected); dominant planes 37 vs 47 (-21 %: J1 planes merged by DBSCAN / co-planar merge, and "
                "J1 planes tilted towards the face lost to the slope-face cluster)"
            ),
        ),
        pytest.param(
            5,
            5,
            marks=_xfail(
                "all sets found, none invented; J5 dip-direction error 2.01° (> 2°; J1 1.64°); "
                "dominant planes 57 vs 65 (-12 %)"
            ),
        ),
        pytest.param(6, 6),
    ],
)
def test_site_other_seeds(seed: int, n_sets: int) -> None:
    _check_accuracy(seed, n_sets, 0.03)


@pytest.mark.slow
def test_site_seed4_with_plane_refinement() -> None:
    """The optional plane split / own-plane merge / border completion (off by default) at the settings the
    config suggests: seed 4 at 3 cm then meets every bound (dominant planes 43 vs 47; 37 without)."""
    site = site_mod.generate_site(site_mod.default_spec(4, 4, point_spacing_m=0.03))
    cloud = PointCloudData(site.cloud_xyz, fields={"orig": np.arange(len(site.cloud_xyz))})
    cfg = DiscontinuityConfig(split_rms_ratio=2.0, merge_rms_ratio=1.5, absorb_iterations=1)
    _check_result(site, run_pipeline(cloud, cfg))
