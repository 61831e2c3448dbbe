"""DSE pipeline on synthetic fractured cliffs from rock_sim.site (issue 4 accuracy bounds).

Bounds: every generated set found and none invented, dip and dip-direction errors ≤ 2°, dominant-plane count
within 10 % of the truth (joint planes with ≥ 1500 points), spacing within 15 % of the realised spacing.
Strict xfails mark the seeds that miss a bound; the measured figures are in docs/validation/discontinuities.md.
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
from rock_susceptibility.discontinuities.pipeline import ExperimentalConfig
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
    """The demo's site (bags/site): its sub-vertical J1 makes two density peaks across the primitive circle,
    which must end as one set (the separation is enforced again after the mixture fit)."""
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
    reason="median spacing -37 % to +54 % of the realised one on 12 of 31 sets (seed 0 at 4 cm: J1 +20 %, J4 +37 %)",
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
            marks=_xfail("sub-vertical J1 dip error 3.15°; dominant planes 61 vs 84"),
        ),
        pytest.param(
            2,
            6,
            marks=_xfail("face-parallel J1 missed (merged with the slope face); dominant planes 36 vs 57"),
        ),
        pytest.param(
            3,
            3,
            marks=_xfail("face-parallel J1 missed (merged with the slope face); dominant planes 15 vs 28"),
        ),
        pytest.param(
            4,
            4,
            marks=_xfail("dominant planes 37 vs 47"),
        ),
        pytest.param(
            5,
            5,
            marks=_xfail("J5 dip-direction error 2.01°"),
        ),
        pytest.param(6, 6),
    ],
)
def test_site_other_seeds(seed: int, n_sets: int) -> None:
    _check_accuracy(seed, n_sets, 0.03)


@pytest.mark.slow
def test_site_seed4_with_plane_refinement() -> None:
    """The experimental plane split / own-plane merge / border completion: seed 4 at 3 cm meets every bound."""
    site = site_mod.generate_site(site_mod.default_spec(4, 4, point_spacing_m=0.03))
    cloud = PointCloudData(site.cloud_xyz, fields={"orig": np.arange(len(site.cloud_xyz))})
    cfg = DiscontinuityConfig(
        experimental=ExperimentalConfig(split_rms_ratio=2.0, merge_rms_ratio=1.5, absorb_iterations=1)
    )
    _check_result(site, run_pipeline(cloud, cfg))
