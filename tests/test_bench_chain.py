"""``rockar bench chain`` (issue 29 §1): it runs end to end on one small seed, and its scores react to known errors.

One quick bench run (seed 0, a coarse survey, one light level, four frames, no VGSI sweep) is the module
fixture; the other tests reuse its truth site, survey and prepared joint sets.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rock_geometry.camera import PinholeCamera
from rock_geometry.errors import ConfigError
from rock_geometry.pose import so3_exp
from rock_sim.site_io import load_site
from rockar_tools import bench_chain as bc
from rockar_tools import bench_chain_sets as chain_sets
from rockar_tools import bench_chain_world as world


@pytest.fixture(scope="module")
def quick(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One quick bench run: its JSON and its work directory."""
    tmp = tmp_path_factory.mktemp("chain")
    parser = argparse.ArgumentParser()
    bc.add_arguments(parser)
    args = parser.parse_args(
        [
            "--seeds=1",
            "--lights=sun",
            "--frames=6",
            "--vgsi-seeds=0",
            "--survey-set=angular_step_deg=0.4",
            "--survey-set=poisson_depth=7",
            "--map-points=3000",
            f"--work={tmp / 'work'}",
            f"--json={tmp / 'chain.json'}",
        ]
    )
    assert bc.run(args) == 0
    return {"json": json.loads((tmp / "chain.json").read_text()), "work": tmp / "work" / "seed0"}


def test_bench_writes_every_key(quick: dict[str, Any]) -> None:
    out = quick["json"]
    for key in bc.KEYS:
        assert key in out, key
    assert out["chain_sets_true"] >= 3  # the default DFN spec exposes its sets
    assert 0 <= out["chain_sets_found"] <= out["chain_sets_true"]
    assert 0.0 <= out["chain_init_success_rate"] <= 1.0
    assert out["_scale"]["recordings"] == 1
    for stage in ("truth_s", "survey_s", "prepare_discontinuities_s", "prepare_template_s", "render_s", "track_s"):
        assert out["_stage_times_s"][stage] > 0, stage
    # the control (the truth mesh's own template) tracks the truth-rendered frames: the harness is sound
    assert out["_control_truth_template"]["init_success_rate"] == 1.0
    assert out["_control_truth_template"]["t_err_median_pct"] < 5.0
    # §3: every kind's inlier ratio is reported, also for a kind that never initialises (it was null then)
    for key in ("chain_inlier_prosp_mean", "chain_inlier_center_mean", "chain_inlier_all_mean"):
        assert isinstance(out[key], float) and 0.0 <= out[key] <= 1.0, key
    for kind in ("CENTER", "ALL"):
        assert out["_control_truth_baselines"][kind]["recordings"] == 1, kind
    assert out["_lowest_median_pose_error_kind_all_frames"] in (*bc.KINDS, None)
    for kind in bc.KINDS:
        assert "t_err_median_all_frames_pct" in out["_per_kind"][kind], kind


def test_pose_error_counting_failures() -> None:
    """A frame without a tracked pose counts as a failure, worse than any error: a kind that tracks half its frames
    well does not beat one that tracks every frame a little worse."""
    nan = float("nan")
    assert bc.median_counting_failures([0.4, 0.5, 0.6]) == 0.5
    assert bc.median_counting_failures([0.3, 0.3, 0.4, nan, nan]) == 0.4  # the tracked-only median: 0.3
    assert bc.median_counting_failures([0.3, nan, nan]) == float("inf")
    assert np.isnan(bc.median_counting_failures([]))


def test_templates_only_reuses_the_kept_work_directory(quick: dict[str, Any], tmp_path: Path) -> None:
    """``--templates-only``: §3 on the quick run's kept products, prepare not run again."""
    parser = argparse.ArgumentParser()
    bc.add_arguments(parser)
    work = quick["work"].parent
    args = [
        "--lights=sun",
        "--frames=4",
        "--survey-set=angular_step_deg=0.4",
        "--survey-set=poisson_depth=7",
        f"--work={work}",
        f"--json={tmp_path / 't.json'}",
    ]
    assert bc.run(parser.parse_args(["--templates-only=0", *args])) == 0
    out = json.loads((tmp_path / "t.json").read_text())
    assert set(bc.TEMPLATE_KEYS) <= set(out)
    assert out["_per_kind"]["CENTER"]["recordings"] == 1
    assert "prepare_template_s" not in out["_stage_times_s"]  # nothing was prepared
    assert bc.run(parser.parse_args(["--templates-only=7", *args])) == 1  # no kept products of seed 7
    assert bc.run(parser.parse_args(["--templates-only=0", "--lights=sun"])) == 2  # needs --work


def test_bad_options_are_named() -> None:
    parser = argparse.ArgumentParser()
    bc.add_arguments(parser)
    assert bc.run(parser.parse_args(["--lights=noon"])) == 2
    with pytest.raises(ConfigError, match="poisson"):
        bc.survey_overrides(["poisson=7"])
    with pytest.raises(ConfigError, match="not a number"):
        bc.survey_overrides(["poisson_depth=deep"])


def test_similarity_convention() -> None:
    """A true pose and points mapped into the model frame project to the same pixels (PLAN23 convention)."""
    rng = np.random.default_rng(3)
    T = np.eye(4)
    T[:3, :3] = 1.002 * so3_exp(rng.normal(size=3) * 0.01)
    T[:3, 3] = [0.03, -0.02, 0.04]
    Tc = np.eye(4)
    Tc[:3, :3] = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]) @ so3_exp([0.05, 0.1, 0.0])  # looks north (+y)
    Tc[:3, 3] = [0.5, -6.0, 1.7]
    cam = PinholeCamera(640, 480, np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]]), np.array(world.LENS))
    p = np.array([0.5, 0.0, 1.7]) + rng.uniform(-1, 1, size=(50, 3)) * [2.0, 0.3, 1.0]
    uv_true = cam.project_world(p, np.linalg.inv(Tc))
    Tm = world.pose_to_model(T, Tc)
    uv_model = cam.project_world(world.points_to_model(T, p), np.linalg.inv(Tm))
    assert np.isfinite(uv_true).all()
    assert np.max(np.abs(uv_true - uv_model)) < 1e-6
    assert np.allclose(world.pose_to_true(T, Tm), Tc)


def test_overlay_error_reacts_to_a_shifted_pose(quick: dict[str, Any]) -> None:
    """Exact pose: the survey's own error only; 5 cm sideways: the points move by about f * 5 cm / range."""
    from rock_susceptibility.template.render import SiteRenderer

    work = quick["work"]
    site = load_site(work / "site")
    truth = np.load(work / "survey" / "survey_truth.npz")
    T_model_true = np.asarray(json.loads((work / "survey" / "survey.json").read_text())["georef"]["T"])
    from rock_susceptibility.cloud_io import read_cloud

    map_xyz = np.asarray(read_cloud(work / "survey" / "cloud.ply").xyz, np.float64)
    true_xyz = np.asarray(truth["truth_xyz"], np.float64)
    K = np.asarray(site.camera_K)
    cam = PinholeCamera(640, 480, K, np.array(world.LENS))
    T_true = np.asarray(site.T_slope_camera_init)
    depth = SiteRenderer.from_site(site).render(K, 640, 480, T_true).depth
    exact = world.overlay_reg_errors(
        cam, K, map_xyz, true_xyz, depth, T_true, world.pose_to_model(T_model_true, T_true), 0.05
    )
    shifted_pose = T_true.copy()
    shifted_pose[:3, 3] += T_true[:3, 0] * 0.05  # 5 cm along the camera's x axis
    shifted = world.overlay_reg_errors(
        cam, K, map_xyz, true_xyz, depth, T_true, world.pose_to_model(T_model_true, shifted_pose), 0.05
    )
    assert exact.size > 1000 and exact.size == shifted.size
    assert np.percentile(exact, 95) < 4.0  # survey noise 1-3 cm at ~6 m: about 1-3 px
    assert np.median(shifted) - np.median(exact) > 0.5 * 525.0 * 0.05 / 8.0
    # occlusion: points hidden in this view are not scored (fewer than all points in front of the camera)
    pc = (true_xyz - T_true[:3, 3]) @ T_true[:3, :3]
    uv = cam.project(pc)
    assert exact.size < int(cam.in_image(uv).sum())


def test_set_scores_react(quick: dict[str, Any], tmp_path: Path) -> None:
    """The truth itself scores perfectly; a set turned by 5 deg, a dropped set and a wrong spacing show.  The
    spacing truth is the planes the survey shows (:func:`rock_sim.dfn.visible_spacing`), the volume mean is
    reported beside it."""
    from rock_sim.dfn import visible_spacing
    from rock_sim.site import realised_set_orientations
    from rock_susceptibility.orientation import dip_dipdir_to_normal, normal_to_dip_dipdir

    work = quick["work"]
    site = load_site(work / "site")
    gt = site.ground_truth
    T = np.asarray(json.loads((work / "survey" / "survey.json").read_text())["georef"]["T"])
    scale, R, _ = chain_sets.similarity_parts(T)
    counts = chain_sets.analysed_points_per_facet(work / "survey", len(site.facets), None)
    assert 1000 < counts.sum() < len(np.load(work / "survey" / "survey_truth.npz")["truth_facet"])
    sets = []
    for k, (dip, dd) in enumerate(realised_set_orientations(gt)):
        n = R @ dip_dipdir_to_normal(dip, dd)
        d, a = (float(x) for x in normal_to_dip_dipdir(n))
        vis = visible_spacing(site, k, counts, 100)["mean_spacing_m"]
        sets.append({"dip_deg": d, "dip_direction_deg": a, "spacing_m": scale * vis if np.isfinite(vis) else 1.0})

    def score(js: list[dict[str, float]]) -> dict[str, Any]:
        p = tmp_path / "joint_sets.json"
        p.write_text(json.dumps({"joint_sets": js}))
        return chain_sets.score_sets(p, site, T, counts, 100)

    exact = score(sets)
    n_exposed = sum(1 for s in gt["dfn"]["sets"] if s["exposed_facets"] > 0)
    assert exact["found"] == exact["true"] == n_exposed
    assert exact["max_err_deg"] < 0.01 and exact["spacing_err_max_pct"] < 0.01
    scored = [r for r in exact["spacing"] if r["visible_planes"] >= 2]
    assert len(scored) >= 2 and exact["spacing_unscored"] == [r["set"] for r in exact["spacing"] if r not in scored]
    for r in scored:  # the volume figure is the generator's, beside its 95 % interval from the visible gaps
        k = int(r["set"][1:]) - 1
        assert r["volume_mean_m"] == pytest.approx(scale * gt["dfn"]["sets"][k]["spacing"]["mean_spacing_m"])
        assert r["volume_err_pct"] == pytest.approx(100 * abs(r["true_mean_m"] / r["volume_mean_m"] - 1))
    turned = [dict(s) for s in sets]
    turned[1]["dip_deg"] += 5.0
    k2 = int(scored[0]["set"][1:]) - 1
    turned[k2]["spacing_m"] *= 1.3
    bad = score(turned)
    assert 4.9 < bad["max_err_deg"] < 5.1
    assert 29.9 < bad["spacing_err_max_pct"] < 30.1
    assert score(sets[1:])["found"] == n_exposed - 1


def test_sets_only_scores_the_discontinuity_stage_on_the_chain_survey(quick: dict[str, Any], tmp_path: Path) -> None:
    """``--sets-only 0`` reuses the quick run's survey (same error model) and writes the chain's set keys; its
    joint sets are the chain's own (same stage, same config); bad seeds are named."""
    parser = argparse.ArgumentParser()
    bc.add_arguments(parser)
    args = parser.parse_args(
        [
            "--sets-only=0",
            "--survey-set=angular_step_deg=0.4",
            "--survey-set=poisson_depth=7",
            f"--work={quick['work'].parent}",
            f"--json={tmp_path / 'sets.json'}",
        ]
    )
    assert bc.run(args) == 0
    out = json.loads((tmp_path / "sets.json").read_text())
    chain = quick["json"]
    for key in ("chain_sets_found", "chain_sets_true", "chain_max_orientation_error_deg", "chain_spacing_err_max_pct"):
        assert out[key] == pytest.approx(chain[key], nan_ok=True), key
    assert out["_sets_per_seed"][0]["times"]["survey_s"] < chain["_stage_times_s"]["survey_s"]  # reused
    assert out["_spacing_truth"] == chain["_spacing_truth"]
    assert bc.run(parser.parse_args(["--sets-only=x"])) == 2


def _sweep(seed: int, paper: list[float], spread: list[float], inlier: list[float]) -> dict[str, Any]:
    rows = [
        {
            "position_m": float(i - len(paper) // 2),
            "score": p,
            "chosen": False,
            "features": {"paper_score": p, "dir_spread": s, "obs_lambda_min_img": 0.1 * s, "obs_lambda_iso": 0.1},
            "inlier_all_frames_mean": y,
            "inlier_all_frames_per_replicate": [y, y + 0.01 * ((i * 7) % 3)],
            "t_err_median_pct": 1.0 / max(y, 1e-3),
        }
        for i, (p, s, y) in enumerate(zip(paper, spread, inlier))
    ]
    return {"seed": seed, "replicates": 2, "candidates": rows}


def test_vgsi_rescore_and_summary_rank_the_pick() -> None:
    """§4 summary on synthetic sweeps: the paper score prefers a view of parallel edges that tracks badly; the
    re-scored (observability) pick is the best tracked view, and both are reported on the same recordings."""
    from rock_susceptibility.template.vgsi import VgsiParams

    paper = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    spread = [0.5, 0.6, 0.7, 0.9, 0.5, 0.02]  # observability per pixel; the highest paper score: all parallel
    inlier = [0.3, 0.4, 0.5, 0.7, 0.6, 0.2]
    rescored = bc.rescore_sweeps([_sweep(0, paper, spread, inlier)], VgsiParams(obs_exponent=0.5))
    rows = rescored[0]["candidates"]
    assert [r["chosen"] for r in rows].index(True) == 3
    parser = argparse.ArgumentParser()
    bc.add_arguments(parser)
    vg = bc.vgsi_summary(rescored, parser.parse_args([]))
    assert vg["pick_rank_by_inlier"] == [1]
    assert vg["paper_score_pick_rank_by_inlier"] == [6]
    assert vg["pick_in_best_third_by_inlier"] == [True]
    assert vg["paper_score_pick_in_best_third_by_inlier"] == [False]
    assert vg["rank_corr_inlier_per_seed"][0] > vg["paper_score_rank_corr_inlier_per_seed"][0]
    assert vg["rank_corr_replicate_ceiling_per_seed"][0] > 0.9
    assert vg["feature_rank_corr_per_seed"]["obs_lambda_min_img"][0] > 0.5
    # a sweep without features cannot be re-scored: the error says so
    bare = _sweep(1, paper, spread, inlier)
    for r in bare["candidates"]:
        r.pop("features")
    with pytest.raises(ConfigError, match="paper_score"):
        bc.rescore_sweeps([bare], VgsiParams())


def test_vgsi_only_bad_seeds_are_named() -> None:
    parser = argparse.ArgumentParser()
    bc.add_arguments(parser)
    assert bc.run(parser.parse_args(["--vgsi-only=a,b"])) == 2
    assert bc.run(parser.parse_args(["--vgsi-rescore=/nonexistent/sweep.json"])) == 2
