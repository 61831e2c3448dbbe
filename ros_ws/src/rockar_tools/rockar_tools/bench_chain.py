"""``rockar bench chain --json PATH``: the whole chain across the model–reality gap, scored against the truth.

Per seed (issue 29 §1):

1. **truth** — a DFN rock mass, :func:`rock_sim.dfn.generate_dfn_site` (``default_dfn_spec(seed)``), saved as
   a site directory (its camera: 640x480);
2. **survey** — :func:`rock_sim.survey.simulate_survey` of the truth (seeded, the default error model), saved
   with :func:`~rock_sim.survey.save_survey`; its exact georeferencing ``T`` (``p_survey = T p_true``) maps the
   truth into the model frame (PLAN23 convention: a true camera pose ``[Rc, c]`` is ``[R Rc, s R c + t]`` in
   the model frame);
3. **prepare** — ``rockar prepare all`` (:func:`rockar_tools.cli_prepare_all.run_chain`) with the default
   prepare config, pointed at the survey's cloud and mesh, the truth site's camera, no predefined pose
   (VGSI chooses it) and the config's default template kind;
4. **recordings** — a slow hand-held path starting at the template's predefined pose (mapped back into the
   truth frame: the geologist stands where the app says), rendered from the TRUE mesh with the field-camera
   effects (:func:`rock_sim.camera_effects.render_field_frame`: rolling shutter, motion blur, plumb_bob,
   vignetting, auto-exposure, sensor noise, JPEG) at each light level of
   :data:`~rock_sim.camera_effects.LIGHT_LEVELS`;
5. **tracking** — :func:`rockar_tools.eval_tracker.evaluate_frames` (the tracker core, no ROS) from the
   predefined pose, against the true pose in the model frame.

Scores:

- ``chain_init_success_rate``: share of recordings in which the tracker reached TRACKING;
  ``chain_t_err_median_pct`` (of the camera-to-template distance) and ``chain_r_err_median_deg`` over all
  tracked frames of the default template;
- ``overlay_reg_err_px_p95``: for map points (the prepared susceptibility map's points, model frame) whose
  true rock point is visible in the true frame (its projection at the true pose lies within
  ``--visibility-tol-m`` of the truth's depth), the distance [px] between where the overlay draws the map
  point (the tracked pose, the camera model the overlay uses) and where its true rock point projects at the
  true pose (both with the calibrated plumb_bob model);
- ``chain_sets_found`` / ``chain_sets_true`` (exposed true sets matched within 15°),
  ``chain_max_orientation_error_deg`` (matched sets whose axis is >= 15° from every other true set's axis),
  ``chain_spacing_err_max_pct`` (matched sets: the reported mean spacing against the realised mean of the planes
  the survey shows, :func:`rock_sim.dfn.visible_spacing`; the volume figure is ``_spacing_volume_err_max_pct``);
  the truth orientations are rotated into the model frame;
- §3: Pro-SP / CENTER / ALL built on the same survey and VGSI view (:func:`~rock_susceptibility.template.
  pipeline.build_template_full` with the chosen pose) and tracked on the same recordings:
  ``chain_inlier_{prosp,center,all}_mean`` (the mean over EVERY frame of the tracker's inlier ratio, also while
  initialising: defined for a kind that never initialises; the tracking frames' mean is in ``_per_kind``) and
  their pose errors; which has the lowest median pose error; CENTER / ALL of the TRUE mesh as their control;
- §4: every VGSI candidate position gets its Pro-SP template and ``--vgsi-replicates`` short recordings from
  there (replicate r of every candidate has the same recording seed: the candidates differ only by their view);
  ``vgsi_rank_corr`` is Spearman's rho between the VGSI score and the tracked inlier ratio (and, in ``_vgsi``,
  against the negated pose error, the pick's rank, the replicate ceiling, the paper-only score's figures and
  each ``ViewScore.features`` diagnostic's rho), and whether VGSI's pick is among the best third.

``--templates-only SEEDS`` runs §3 alone on a kept ``--work`` directory (its surveys and prepared products reused,
prepare not run; no sets, overlay or VGSI sweep).

Cheaper modes for the VGSI score: ``--vgsi-only SEEDS`` runs only §4 on those seeds (a kept ``--work`` reuses the
surveys; ``prepare all`` caches); with ``--vgsi-join FILE`` it does not track but joins the current VGSI scores
and features to FILE's saved recordings (same seeded survey, so the same views); ``--vgsi-rescore FILES``
re-scores saved sweeps from their features with the current score.

Everything is seeded.  The work directories go to ``--work`` (kept) or a temporary directory.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from rock_geometry.errors import ConfigError, RockARError
from rock_tracking.tracker import TrackerConfig
from rockar_tools import benchutil
from rockar_tools.bench_chain_sets import (
    SET_AIMS,
    ChainBenchError,
    run_sets_only,
    spacing_summary,
)
from rockar_tools.bench_chain_vgsi import (
    _stat,
    rescore_sweeps,
    vgsi_summary,
)
from rockar_tools.bench_chain_world import (
    FALLBACK_DISC,
    FPS,
    Scenario,
    build_kind,
    field_config,
    overlay_reg_errors,
    record,
    truth_template,
    vgsi_views,
)
from rockar_tools.eval_tracker import evaluate_frames

F64 = NDArray[np.float64]
KINDS = ("PRO_SP", "CENTER", "ALL")
KEYS = (
    "chain_sets_found",
    "chain_sets_true",
    "chain_max_orientation_error_deg",
    "chain_spacing_err_max_pct",
    "chain_init_success_rate",
    "chain_t_err_median_pct",
    "chain_r_err_median_deg",
    "overlay_reg_err_px_p95",
    "chain_inlier_prosp_mean",
    "chain_inlier_center_mean",
    "chain_inlier_all_mean",
    "vgsi_rank_corr",
)
AIMS = {
    **SET_AIMS,
    "chain_init_success_rate": ">= 0.9",
    "chain_t_err_median_pct": "<= 0.5",
    "chain_r_err_median_deg": "<= 0.3",
    "overlay_reg_err_px_p95": "<= 4",
    "chain_inlier_prosp_mean": "reported",
    "chain_inlier_center_mean": "reported",
    "chain_inlier_all_mean": "reported",
    "vgsi_rank_corr": "reported",
}


# --------------------------------------------------------------------------- the bench


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seeds", type=int, default=5, help="DFN sites (seeds 0..n-1; >= 3 for the issue's scale)")
    parser.add_argument(
        "--lights",
        default=",".join(_light_names()),
        help="comma-separated light levels of rock_sim.camera_effects.LIGHT_LEVELS (default: all three)",
    )
    parser.add_argument("--frames", type=int, default=30, help="frames per recording (30 fps)")
    parser.add_argument("--vgsi-seeds", type=int, default=3, help="seeds whose VGSI candidates are all tracked (§4)")
    parser.add_argument("--vgsi-frames", type=int, default=10, help="frames per VGSI candidate recording")
    parser.add_argument("--vgsi-light", default="overcast", help="light level of the VGSI candidate recordings")
    parser.add_argument(
        "--vgsi-replicates", type=int, default=2, help="recordings per VGSI candidate (>= 2 measures the noise ceiling)"
    )
    parser.add_argument(
        "--vgsi-only",
        default=None,
        metavar="SEEDS",
        help="only the §4 sweep, on these comma-separated seeds (e.g. 0,1): truth, survey (reused from a kept "
        "--work directory when present), prepare (cached) and the candidates; writes the _vgsi section only",
    )
    parser.add_argument(
        "--vgsi-rescore",
        default=None,
        metavar="FILES",
        help="no new run: re-score saved §4 sweeps (comma-separated JSON files: a --vgsi-only run's JSON or its "
        ".partial, or a full bench JSON) with the current VGSI score (config/template.yaml vgsi) and summarise them",
    )
    parser.add_argument(
        "--vgsi-join",
        default=None,
        metavar="FILE",
        help="with --vgsi-only: do not track; take each candidate's tracked outcome from FILE's saved §4 sweep (a "
        "bench JSON, matched by seed and position) and compute only the current VGSI scores and features",
    )
    parser.add_argument(
        "--sets-only",
        default=None,
        metavar="SEEDS",
        help="only the joint sets (§2) on these comma-separated seeds (e.g. 5,6,7): truth, survey (reused from a kept "
        "--work directory when present) and the discontinuity stage; writes the set keys and _sets_per_seed",
    )
    parser.add_argument(
        "--templates-only",
        default=None,
        metavar="SEEDS",
        help="only §3 on these comma-separated seeds: the three templates at the prepared view of a kept --work "
        "directory (its survey and prepared products are reused, prepare does not run), tracked on new recordings; "
        "no sets, overlay or VGSI sweep; writes the tracking and inlier keys, _per_kind and the truth controls",
    )
    parser.add_argument("--map-points", type=int, default=20000, help="map points scored per seed (overlay error)")
    parser.add_argument("--visibility-tol-m", type=float, default=0.05, help="depth tolerance of a visible point [m]")
    parser.add_argument(
        "--survey-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a SurveyErrorModel field (repeatable), e.g. angular_step_deg=0.4 poisson_depth=7 for a "
        "quick run; default: the error model's defaults",
    )
    parser.add_argument("--work", default=None, help="keep the sites, surveys and prepared products here")
    benchutil.add_json_argument(parser)


def _light_names() -> list[str]:
    from rock_sim.camera_effects import LIGHT_LEVELS

    return list(LIGHT_LEVELS)


def survey_overrides(items: Sequence[str]) -> dict[str, Any]:
    """``--survey-set KEY=VALUE`` items as SurveyErrorModel field values (numbers; KEY must be a field)."""
    from rock_sim.survey import SurveyErrorModel

    fields = set(SurveyErrorModel.__dataclass_fields__)
    out: dict[str, Any] = {}
    for item in items:
        key, sep, val = str(item).partition("=")
        if not sep or key not in fields or key == "seed":
            raise ConfigError(
                f"--survey-set {item!r}: expected KEY=VALUE with KEY a SurveyErrorModel field other than seed "
                f"({', '.join(sorted(fields - {'seed'}))})"
            )
        try:
            num = float(val)
        except ValueError:
            raise ConfigError(f"--survey-set {item!r}: {val!r} is not a number") from None
        out[key] = int(num) if isinstance(getattr(SurveyErrorModel(), key), int) else num
    return out


def _check_args(args: argparse.Namespace) -> list[tuple[str, float]]:
    from rock_sim.camera_effects import LIGHT_LEVELS

    if args.seeds < 1:
        raise ConfigError(f"--seeds {args.seeds}: need at least 1 (the issue's scale is >= 3, §3 wants >= 5)")
    if args.frames < 2 or args.vgsi_frames < 2:
        raise ConfigError(f"--frames {args.frames} / --vgsi-frames {args.vgsi_frames}: need at least 2")
    names = [s.strip() for s in str(args.lights).split(",") if s.strip()]
    bad = [s for s in names if s not in LIGHT_LEVELS]
    if bad or not names:
        raise ConfigError(f"--lights {args.lights!r}: unknown {bad}; choose from {', '.join(LIGHT_LEVELS)}")
    if args.vgsi_light not in LIGHT_LEVELS:
        raise ConfigError(f"--vgsi-light {args.vgsi_light!r}: choose from {', '.join(LIGHT_LEVELS)}")
    return [(s, float(LIGHT_LEVELS[s])) for s in names]


def median_counting_failures(values: Sequence[float]) -> float:
    """Median of per-frame errors where a NaN (no tracked pose on that frame) counts as a failure, worse than any
    error: +inf when over half the frames fail, NaN when there are no frames."""
    a = np.asarray(list(values), float)
    if not a.size:
        return float("nan")
    return float(np.median(np.where(np.isnan(a), np.inf, a)))


def _seed_run(
    sc: Scenario,
    lights: list[tuple[str, float]],
    args: argparse.Namespace,
    cfg: TrackerConfig,
    bar: Any,
    overlay: bool = True,
) -> dict[str, Any]:
    """Recordings, tracking (all kinds) and (``overlay``) the overlay error of one seed."""
    out: dict[str, Any] = {"seed": sc.seed, "times": sc.times, "kinds": {k: [] for k in KINDS}}
    rng = np.random.default_rng([sc.seed, 2929])
    T_init = np.asarray(sc.template.T_slope_camera_init, np.float64)
    # §3: CENTER and ALL at the chain's chosen view (Pro-SP is the chain's own template)
    t0 = time.perf_counter()
    templates: dict[str, Any] = {}
    for kind in KINDS:
        if kind == sc.kind:
            templates[kind] = sc.template
            continue
        try:
            templates[kind] = build_kind(sc, kind, T_init).template
        except RockARError as exc:
            out.setdefault("template_errors", {})[kind] = str(exc)
    try:
        control = truth_template(sc, T_init)
    except RockARError as exc:
        control = None
        out.setdefault("template_errors", {})["PRO_SP_TRUTH"] = str(exc)
    out["control"] = []
    # the baselines' own control: CENTER / ALL of the TRUE mesh at the same view (is a miss the survey mesh's?)
    control_kinds: dict[str, Any] = {}
    for kind in KINDS[1:]:
        try:
            control_kinds[kind] = truth_template(sc, T_init, kind.lower())
        except RockARError as exc:
            out.setdefault("template_errors", {})[f"{kind}_TRUTH"] = str(exc)
    out["control_kinds"] = {k: [] for k in control_kinds}
    sc.times["templates_s"] = time.perf_counter() - t0
    map_xyz, true_xyz = sc.map_points(args.map_points, rng) if overlay else (np.zeros((0, 3)), np.zeros((0, 3)))
    reg: list[F64] = []
    reg_control: list[F64] = []
    render_s = track_s = 0.0
    for name, lux in lights:
        t0 = time.perf_counter()
        frames, depths, poses = record(sc, T_init, args.frames, lux, sc.seed)
        render_s += time.perf_counter() - t0
        bar.update(1)
        cam = sc.camera(field_config(lux).dist)
        t0 = time.perf_counter()
        for kind, tpl in templates.items():
            m = evaluate_frames(tpl, cam, frames, cfg, fps=FPS)
            rec = {k: v for k, v in m.items() if not isinstance(v, list)}
            rec.update({"light": name, "inlier": m["inlier"], "t_pct": m["t_pct"], "r_err": m["r_err"]})
            rec["inlier_all"] = m["inlier_all_frames"]
            out["kinds"][kind].append(rec)
            if kind == sc.kind and overlay:
                for T_est, depth, T_true in zip(m["T_est"], depths, poses):
                    if T_est is not None:
                        reg.append(
                            overlay_reg_errors(
                                cam, sc.K, map_xyz, true_xyz, depth, T_true, T_est, args.visibility_tol_m
                            )
                        )
        for kind, tpl in control_kinds.items():
            m = evaluate_frames(tpl, cam, frames, cfg, fps=FPS)
            rec = {k: v for k, v in m.items() if not isinstance(v, list)}
            rec.update({"light": name, "inlier": m["inlier"], "t_pct": m["t_pct"], "r_err": m["r_err"]})
            rec["inlier_all"] = m["inlier_all_frames"]
            out["control_kinds"][kind].append(rec)
        if control is not None:
            m = evaluate_frames(control, cam, frames, cfg, fps=FPS)
            rec = {k: v for k, v in m.items() if not isinstance(v, list)}
            rec.update({"light": name, "inlier": m["inlier"], "t_pct": m["t_pct"], "r_err": m["r_err"]})
            out["control"].append(rec)
            for T_est, depth, T_true in zip(m["T_est"], depths, poses):
                if T_est is not None and overlay:
                    reg_control.append(
                        overlay_reg_errors(cam, sc.K, map_xyz, true_xyz, depth, T_true, T_est, args.visibility_tol_m)
                    )
        track_s += time.perf_counter() - t0
        bar.update(1)
    sc.times["render_s"] = render_s
    sc.times["track_s"] = track_s
    out["reg_px"] = np.concatenate(reg) if reg else np.zeros(0)
    out["reg_px_control"] = np.concatenate(reg_control) if reg_control else np.zeros(0)
    return out


def _vgsi_join(sc: Scenario, saved: dict[str, Any]) -> dict[str, Any]:
    """§4 without tracking: the current VGSI sweep's scores and features joined to a saved sweep's tracked
    outcomes of the same seed (candidates matched by position within 1 cm; the survey is seeded, so the views
    are the same)."""
    t0 = time.perf_counter()
    vg = vgsi_views(sc)
    old = {round(float(r["position_m"]), 2): r for r in saved["candidates"]}
    rows = []
    for j, view in enumerate(vg.views):
        r = old.get(round(float(view.position_m), 2))
        if r is None:
            raise ChainBenchError(f"seed {sc.seed}: the saved sweep has no candidate at {view.position_m:+.2f} m")
        row = {k: v for k, v in r.items() if k not in ("score", "chosen", "features")}
        row.update({"score": float(view.score), "chosen": j == vg.best})
        row["features"] = {k: float(v) for k, v in view.features.items()}
        if row.get("t_err_median_pct") is None:  # a saved JSON writes inf (never tracked) as null
            row["t_err_median_pct"] = float("inf")
        rows.append(row)
    sc.times["vgsi_sweep_s"] = time.perf_counter() - t0
    return {"seed": sc.seed, "replicates": 1, "joined_from": "saved recordings", "candidates": rows}


def template_observability(tpl: Any, K: F64, step_px: float = 2.0) -> dict[str, float]:
    """The pose's observability from a template's own segments at its initial pose (diagnostic of §4).

    Samples every segment each ``step_px`` in the image; the sample's normal is the projected segment's
    perpendicular; :func:`~rock_susceptibility.template.vgsi.edge_information` of the samples inside the
    640x480 image (no occlusion test: Pro-SP keeps the segments with support in that view).
    """
    from rock_susceptibility.template.vgsi import edge_information
    from rock_susceptibility.template.views import project_points

    seg = np.asarray(tpl.segments, np.float64).reshape(-1, 2, 3)
    T = np.asarray(tpl.T_slope_camera_init, np.float64)
    uv0, z0 = project_points(seg[:, 0], T, K)
    uv1, z1 = project_points(seg[:, 1], T, K)
    ok = (z0 > 0.1) & (z1 > 0.1)
    uvs, nrms, zs = [], [], []
    for p0, p1, za, zb in zip(uv0[ok], uv1[ok], z0[ok], z1[ok]):
        d = p1 - p0
        L = float(np.hypot(*d))
        if L < 1.0:
            continue
        k = max(2, int(L / step_px))
        s = np.linspace(0.0, 1.0, k)
        uvs.append(p0 + s[:, None] * d)
        nrms.append(np.repeat([[-d[1] / L, d[0] / L]], k, axis=0))
        zs.append(za + s * (zb - za))
    if not uvs:
        return {"tpl_obs_lambda_min": 0.0, "tpl_edge_px": 0.0}
    uv, nrm, z = np.concatenate(uvs), np.concatenate(nrms), np.concatenate(zs)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] <= 639) & (uv[:, 1] >= 0) & (uv[:, 1] <= 479)
    H = edge_information(uv[inside], nrm[inside], z[inside], K)
    ev = np.linalg.eigvalsh(H) if inside.sum() >= 6 else np.zeros(6)
    return {
        "tpl_obs_lambda_min": max(float(ev[0]), 0.0),
        "tpl_obs_logdet": float(np.sum(np.log(np.maximum(ev, 1e-30)))),
        "tpl_edge_px": float(inside.sum() * step_px),
    }


def _vgsi_sweep(sc: Scenario, args: argparse.Namespace, cfg: TrackerConfig, bar: Any) -> dict[str, Any]:
    """§4: each VGSI candidate's template, tracked on short recordings from that candidate.

    Common random numbers: replicate ``r`` of every candidate uses the same recording seed (the same hand-held
    motion relative to the start and the same sensor noise), so candidates differ only by their view; with
    ``--vgsi-replicates`` >= 2 the Spearman rho between replicates 0 and 1 over the candidates measures how much
    of the ranking is the recording's chance (the ceiling any score can reach).
    """
    from rock_sim.camera_effects import LIGHT_LEVELS

    t0 = time.perf_counter()
    vg = vgsi_views(sc)
    bar.total += len(vg.views)
    bar.refresh()
    lux = float(LIGHT_LEVELS[args.vgsi_light])
    cam = sc.camera(field_config(lux).dist)
    n_rep = max(1, int(args.vgsi_replicates))
    rows = []
    for j, view in enumerate(vg.views):
        row: dict[str, Any] = {"position_m": float(view.position_m), "score": float(view.score), "chosen": j == vg.best}
        row["features"] = {k: float(v) for k, v in view.features.items()}
        try:
            tpl = build_kind(sc, "PRO_SP", np.asarray(view.T_slope_camera)).template
        except RockARError as exc:
            row.update(
                {
                    "error": str(exc).split(";")[0],
                    "inlier_mean": 0.0,
                    "inlier_all_frames_mean": 0.0,
                    "inlier_all_frames_per_replicate": [0.0] * n_rep,
                    "t_err_median_pct": float("inf"),
                }
            )
            rows.append(row)
            bar.update(1)
            continue
        row["features"].update(template_observability(tpl, sc.K))
        inl_all: list[float] = []
        inl: list[float] = []
        t_med: list[float] = []
        r_med: list[float] = []
        n_tr: list[int] = []
        ctl_inl: list[float] = []
        ctl_t: list[float] = []
        try:
            control = truth_template(sc, np.asarray(tpl.T_slope_camera_init))
        except RockARError as exc:
            control = None
            row["control_error"] = str(exc).split(";")[0]
        for rep in range(n_rep):
            seed = 1000 + sc.seed + 100 * rep
            frames, _, _ = record(sc, np.asarray(tpl.T_slope_camera_init), args.vgsi_frames, lux, seed)
            m = evaluate_frames(tpl, cam, frames, cfg, fps=FPS)
            tracked = m["frames_tracked"] > 0
            inl_all.append(float(np.mean(m["inlier_all_frames"])))
            inl.extend(float(x) for x in m["inlier"])
            if tracked:
                t_med.extend(float(x) for x in m["t_pct"] if math.isfinite(x))
                r_med.extend(float(x) for x in m["r_err"] if math.isfinite(x))
            n_tr.append(int(m["frames_tracked"]))
            if control is not None:
                mc = evaluate_frames(control, cam, frames, cfg, fps=FPS)
                ctl_inl.append(float(np.mean(mc["inlier_all_frames"])))
                ctl_t.extend(float(x) for x in mc["t_pct"] if math.isfinite(x))
        if ctl_inl:
            row["control_inlier_all_frames_mean"] = float(np.mean(ctl_inl))
            row["control_t_err_median_pct"] = float(np.median(ctl_t)) if ctl_t else float("inf")
        row.update(
            {
                "inlier_all_frames_mean": float(np.mean(inl_all)),
                "inlier_all_frames_per_replicate": inl_all,
                "inlier_mean": float(np.mean(inl)) if inl else 0.0,
                "t_err_median_pct": float(np.median(t_med)) if t_med else float("inf"),
                "r_err_median_deg": float(np.median(r_med)) if r_med else float("inf"),
                "frames_tracked": int(sum(n_tr)),
                "segments": len(tpl.segments),
            }
        )
        rows.append(row)
        bar.update(1)
    sc.times["vgsi_sweep_s"] = time.perf_counter() - t0
    return {"seed": sc.seed, "replicates": n_rep, "candidates": rows}


def run(args: argparse.Namespace) -> int:
    import cv2

    try:
        lights = _check_args(args)
        survey = survey_overrides(args.survey_set)
    except ConfigError as exc:
        print(f"rockar bench chain: {exc}", file=sys.stderr)
        return 2
    cv2.setNumThreads(1)
    if args.vgsi_rescore:
        return run_vgsi_rescore(args, [Path(p) for p in str(args.vgsi_rescore).split(",") if p.strip()])
    if args.sets_only is not None:
        try:
            seeds = [int(x) for x in str(args.sets_only).split(",") if x.strip()]
        except ValueError:
            seeds = []
        if not seeds or min(seeds) < 0:
            print(f"rockar bench chain: --sets-only {args.sets_only!r}: expected seeds like 5,6,7", file=sys.stderr)
            return 2
        return run_sets_only(args, seeds, survey)
    if args.templates_only is not None:
        try:
            tseeds = [int(x) for x in str(args.templates_only).split(",") if x.strip()]
        except ValueError:
            tseeds = []
        if not tseeds or min(tseeds) < 0 or not args.work:
            print(
                f"rockar bench chain: --templates-only {args.templates_only!r}: expected seeds like 0,1 and --work "
                "(a kept work directory of a full run)",
                file=sys.stderr,
            )
            return 2
        return run_templates_only(args, tseeds, survey, lights)
    if args.vgsi_only is not None:
        try:
            only = [int(x) for x in str(args.vgsi_only).split(",") if x.strip()]
        except ValueError:
            only = []
        if not only or min(only) < 0:
            print(f"rockar bench chain: --vgsi-only {args.vgsi_only!r}: expected seeds like 0,1", file=sys.stderr)
            return 2
        return run_vgsi_only(args, only, survey)
    t_start = time.perf_counter()
    load_start = os.getloadavg()
    cfg = TrackerConfig()
    n_vgsi = min(args.vgsi_seeds, args.seeds)
    seeds_out: list[dict[str, Any]] = []
    sets_out: list[dict[str, Any]] = []
    vgsi_out: list[dict[str, Any]] = []
    failed: dict[str, str] = {}
    with contextlib.ExitStack() as stack:
        work = Path(args.work) if args.work else Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="chain_")))
        steps = args.seeds * (2 + 2 * len(lights))
        bar = stack.enter_context(tqdm(total=steps, desc="bench chain", unit="step", file=sys.stderr))
        for seed in range(args.seeds):
            try:
                bar.set_postfix_str(f"seed {seed}: truth + survey")
                sc = Scenario(seed, work, tqdm.write, survey)
                bar.update(1)
                bar.set_postfix_str(f"seed {seed}: prepare all")
                sc.prepare()
                bar.update(1)
                sets = sc.score_joint_sets(sc.prepared / "discontinuities" / "joint_sets.json", sc.disc_config)
                # the default chain's own sets when it found none and the fallback ran (see Scenario.prepare)
                sets_out.append({"seed": seed, **sets, "fallback": sc.fallback, "default_chain_sets": sc.sets_auto})
                bar.set_postfix_str(f"seed {seed}: recordings + tracking")
                seeds_out.append(_seed_run(sc, lights, args, cfg, bar))
                if seed < n_vgsi:
                    bar.set_postfix_str(f"seed {seed}: VGSI candidates")
                    vgsi_out.append(_vgsi_sweep(sc, args, cfg, bar))
            except (RockARError, OSError) as exc:  # one failed seed is reported, the others still run
                tqdm.write(f"rockar bench chain: seed {seed}: {exc}", file=sys.stderr)
                failed[str(seed)] = str(exc)
                continue
            tqdm.write(
                f"seed {seed}: sets {sets['found']}/{sets['true']} (max sep err {sets['max_sep_err_deg']:.2f} deg, "
                f"spacing {sets['spacing_err_max_pct']:.1f} %); times "
                + ", ".join(f"{k} {v:.0f}" for k, v in sc.times.items())
            )
    if not seeds_out:
        print(f"rockar bench chain: every seed failed ({failed}); nothing to report", file=sys.stderr)
        return 1
    results, extra = summarise(seeds_out, sets_out, vgsi_out, lights, args)
    extra["_failed_seeds"] = failed
    extra["_prepare_fallback_seeds"] = {str(s["seed"]): s["fallback"] for s in sets_out if s.get("fallback")}
    extra["_prepare_fallback_what"] = (
        f"seeds where the default `prepare all` found no joint set and stopped; the rest of the chain ran with "
        f"{FALLBACK_DISC}; chain_sets_* score the default chain (no set found: 0), _sets_per_seed both runs"
    )
    extra["_bench_s"] = time.perf_counter() - t_start
    extra["_load_average_1m_start_end"] = [round(load_start[0], 2), round(os.getloadavg()[0], 2)]
    benchutil.report({**results, **extra}, args.json, "rockar bench chain", AIMS)
    return 0


TEMPLATE_KEYS = (
    "chain_init_success_rate",
    "chain_t_err_median_pct",
    "chain_r_err_median_deg",
    "chain_inlier_prosp_mean",
    "chain_inlier_center_mean",
    "chain_inlier_all_mean",
)


def run_templates_only(
    args: argparse.Namespace, seeds: list[int], survey: dict[str, Any], lights: list[tuple[str, float]]
) -> int:
    """§3 alone on a kept ``--work`` directory (see ``--templates-only``): the tracking keys and the kinds."""
    t_start = time.perf_counter()
    load_start = os.getloadavg()
    cfg = TrackerConfig()
    seeds_out: list[dict[str, Any]] = []
    failed: dict[str, str] = {}
    work = Path(args.work)
    with tqdm(total=len(seeds) * (1 + 2 * len(lights)), desc="bench chain §3", unit="step", file=sys.stderr) as bar:
        for seed in seeds:
            try:
                if not (work / f"seed{seed}" / "survey" / "survey.json").is_file():  # before simulating one
                    raise ChainBenchError(f"seed {seed}: no kept survey under {work / f'seed{seed}'}")
                sc = Scenario(seed, work, tqdm.write, survey, reuse_survey=True)
                sc.load_prepared()
                bar.update(1)
                seeds_out.append(_seed_run(sc, lights, args, cfg, bar, overlay=False))
                tqdm.write(f"seed {seed}: " + ", ".join(f"{k} {v:.0f}" for k, v in sc.times.items()))
            except (RockARError, OSError) as exc:
                tqdm.write(f"rockar bench chain: seed {seed}: {exc}", file=sys.stderr)
                failed[str(seed)] = str(exc)
    if not seeds_out:
        print(f"rockar bench chain: every seed failed ({failed}); nothing to report", file=sys.stderr)
        return 1
    res, ext = summarise(seeds_out, [], [], lights, args)
    keep = (
        "_scale",
        "_stage_times_s",
        "_per_kind",
        "_control_truth_template",
        "_control_truth_baselines",
        "_lowest_median_pose_error_kind",
        "_lowest_median_pose_error_kind_all_frames",
        "_pose_error_keys",
        "_default_kind",
        "_per_light",
        "_inlier_keys",
        "_chain_frames_tracked_share",
        "_template_errors",
        "_field_camera",
    )
    extra = {
        "_mode": f"--templates-only {','.join(map(str, seeds))}: §3 alone on the kept work directory {work} (its "
        "surveys and prepared products reused; prepare did not run): Pro-SP is that run's template, CENTER and ALL "
        "are built at its view by the current code; new recordings; no sets, overlay or VGSI sweep",
        **{k: ext[k] for k in keep if k in ext},
        "_failed_seeds": failed,
        "_bench_s": time.perf_counter() - t_start,
        "_load_average_1m_start_end": [round(load_start[0], 2), round(os.getloadavg()[0], 2)],
        "_machine_note": benchutil.machine_note(),
    }
    aims = {k: AIMS[k] for k in TEMPLATE_KEYS}
    results = {k: res[k] for k in TEMPLATE_KEYS}
    benchutil.report({**results, **extra}, args.json, "rockar bench chain --templates-only", aims)
    return 0


def run_vgsi_rescore(args: argparse.Namespace, files: list[Path]) -> int:
    """``--vgsi-rescore``: summarise saved sweeps under the current score (see :func:`rescore_sweeps`)."""
    from rock_susceptibility.template.pipeline import load_config
    from rock_susceptibility.template.vgsi import VgsiParams
    from rockar_tools.cli_template import default_config_path

    per_seed: list[dict[str, Any]] = []
    try:
        for f in files:
            d = json.loads(f.read_text())
            per_seed.extend(d if isinstance(d, list) else d["_vgsi"]["per_seed"])
        params = VgsiParams.from_dict(load_config(str(default_config_path()))["vgsi"])
        rescored = rescore_sweeps(per_seed, params)
    except (OSError, KeyError, TypeError, ValueError, ConfigError) as exc:
        print(f"rockar bench chain: --vgsi-rescore {args.vgsi_rescore}: {exc}", file=sys.stderr)
        return 2
    if len({v["seed"] for v in rescored}) != len(rescored):
        print(f"rockar bench chain: --vgsi-rescore: a seed appears twice in {args.vgsi_rescore}", file=sys.stderr)
        return 2
    vg = vgsi_summary(sorted(rescored, key=lambda v: int(v["seed"])), args)
    extra = {
        "_mode": f"--vgsi-rescore: the saved §4 sweeps of {', '.join(f.name for f in files)} re-scored with the "
        f"current VGSI score (obs_exponent {params.obs_exponent}); the recordings and tracking are those runs'",
        "_vgsi": vg,
        "_machine_note": benchutil.machine_note(),
    }
    benchutil.report(
        {"vgsi_rank_corr": vg["rank_corr_inlier_mean"], **extra},
        args.json,
        "rockar bench chain --vgsi-rescore",
        {"vgsi_rank_corr": "reported"},
    )
    return 0


def run_vgsi_only(args: argparse.Namespace, seeds: list[int], survey: dict[str, Any]) -> int:
    """The §4 sweep alone on ``seeds`` (to iterate on the VGSI score): writes the ``_vgsi`` section."""
    t_start = time.perf_counter()
    load_start = os.getloadavg()
    cfg = TrackerConfig()
    out: list[dict[str, Any]] = []
    failed: dict[str, str] = {}
    joined: dict[int, dict[str, Any]] | None = None
    if args.vgsi_join:
        try:
            saved = json.loads(Path(args.vgsi_join).read_text())["_vgsi"]["per_seed"]
            joined = {int(v["seed"]): v for v in saved}
        except (OSError, KeyError, TypeError, ValueError) as exc:
            print(f"rockar bench chain: --vgsi-join {args.vgsi_join}: no saved §4 sweep ({exc})", file=sys.stderr)
            return 2
        missing = [s for s in seeds if s not in joined]
        if missing:
            print(f"rockar bench chain: --vgsi-join {args.vgsi_join} has no sweep of seeds {missing}", file=sys.stderr)
            return 2
    with contextlib.ExitStack() as stack:
        work = Path(args.work) if args.work else Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="chain_")))
        bar = stack.enter_context(tqdm(total=2 * len(seeds), desc="bench chain §4", unit="step", file=sys.stderr))
        for seed in seeds:
            try:
                sc = Scenario(seed, work, tqdm.write, survey, reuse_survey=True)
                bar.update(1)
                sc.prepare()
                bar.update(1)
                out.append(_vgsi_sweep(sc, args, cfg, bar) if joined is None else _vgsi_join(sc, joined[seed]))
                tqdm.write(f"seed {seed}: " + ", ".join(f"{k} {v:.0f}" for k, v in sc.times.items()))
                if args.json:  # partial results after each seed (a long run can be read while it goes)
                    Path(str(args.json) + ".partial").write_text(json.dumps(out, default=float))
            except (RockARError, OSError) as exc:
                tqdm.write(f"rockar bench chain: seed {seed}: {exc}", file=sys.stderr)
                failed[str(seed)] = str(exc)
    if not out:
        print(f"rockar bench chain: every seed failed ({failed}); nothing to report", file=sys.stderr)
        return 1
    vg = vgsi_summary(out, args)
    results = {"vgsi_rank_corr": vg["rank_corr_inlier_mean"]}
    extra = {
        "_mode": f"--vgsi-only {','.join(map(str, seeds))}: the §4 sweep only (no sets, tracking or overlay)",
        "_vgsi": vg,
        "_failed_seeds": failed,
        "_bench_s": time.perf_counter() - t_start,
        "_load_average_1m_start_end": [round(load_start[0], 2), round(os.getloadavg()[0], 2)],
        "_machine_note": benchutil.machine_note(),
    }
    benchutil.report({**results, **extra}, args.json, "rockar bench chain --vgsi-only", {"vgsi_rank_corr": "reported"})
    return 0


def summarise(
    seeds_out: list[dict[str, Any]],
    sets_out: list[dict[str, Any]],
    vgsi_out: list[dict[str, Any]],
    lights: list[tuple[str, float]],
    args: argparse.Namespace,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The issue's keys and the underscore-prefixed details."""
    default = "PRO_SP"

    def cat(kind: str, key: str) -> list[float]:
        return [float(v) for s in seeds_out for r in s["kinds"][kind] for v in r[key]]

    recs = [r for s in seeds_out for r in s["kinds"][default]]
    reg = np.concatenate([s["reg_px"] for s in seeds_out]) if seeds_out else np.zeros(0)
    per_kind = {
        k: {
            # every frame's inlier ratio, also while initialising: defined for a kind that never initialises
            # (the paper's violins of §3.1 are per frame, whatever the state); the TRACKING frames' mean beside it
            "inlier_mean": _stat(np.mean, cat(k, "inlier_all")),
            "inlier_tracking_mean": _stat(np.mean, cat(k, "inlier")),
            "frames_tracked_share": _stat(
                np.mean, [r["frames_tracked"] / r["frames"] for s in seeds_out for r in s["kinds"][k]]
            ),
            "t_err_median_pct": _stat(np.median, cat(k, "t_pct")),
            "r_err_median_deg": _stat(np.median, cat(k, "r_err")),
            "t_err_median_all_frames_pct": median_counting_failures(cat(k, "t_pct")),
            "r_err_median_all_frames_deg": median_counting_failures(cat(k, "r_err")),
            "init_success_rate": _stat(np.mean, [float(r["init_success"]) for s in seeds_out for r in s["kinds"][k]]),
            "recordings": sum(len(s["kinds"][k]) for s in seeds_out),
        }
        for k in KINDS
    }
    measured = [k for k in KINDS if math.isfinite(per_kind[k]["t_err_median_pct"])]
    best_kind = min(measured, key=lambda k: per_kind[k]["t_err_median_pct"]) if measured else None
    counted = [k for k in KINDS if not math.isnan(per_kind[k]["t_err_median_all_frames_pct"])]
    best_all = min(counted, key=lambda k: per_kind[k]["t_err_median_all_frames_pct"]) if counted else None
    vg = vgsi_summary(vgsi_out, args)
    # the sets of the DEFAULT chain (where it found none, that zero counts, not the fallback run's sets)
    eff = [s["default_chain_sets"] or s for s in sets_out]
    results: dict[str, Any] = {
        "chain_sets_found": int(sum(s["found"] for s in eff)),
        "chain_sets_true": int(sum(s["true"] for s in eff)),
        "chain_max_orientation_error_deg": _stat(np.max, [s["max_sep_err_deg"] for s in eff]),
        "chain_spacing_err_max_pct": _stat(np.max, [s["spacing_err_max_pct"] for s in eff]),
        "chain_init_success_rate": _stat(np.mean, [float(r["init_success"]) for r in recs]),
        "chain_t_err_median_pct": per_kind[default]["t_err_median_pct"],
        "chain_r_err_median_deg": per_kind[default]["r_err_median_deg"],
        "overlay_reg_err_px_p95": float(np.percentile(reg, 95)) if reg.size else float("nan"),
        "chain_inlier_prosp_mean": per_kind["PRO_SP"]["inlier_mean"],
        "chain_inlier_center_mean": per_kind["CENTER"]["inlier_mean"],
        "chain_inlier_all_mean": per_kind["ALL"]["inlier_mean"],
        "vgsi_rank_corr": vg["rank_corr_inlier_mean"],
    }
    per_light = {
        name: {
            "init_success_rate": _stat(np.mean, [float(r["init_success"]) for r in recs if r["light"] == name]),
            "t_err_median_pct": _stat(np.median, [v for r in recs if r["light"] == name for v in r["t_pct"]]),
            "inlier_mean": _stat(np.mean, [v for r in recs if r["light"] == name for v in r["inlier"]]),
        }
        for name, _ in lights
    }
    control_kinds = {}
    for k in KINDS[1:]:
        rs = [r for s in seeds_out for r in s.get("control_kinds", {}).get(k, [])]
        control_kinds[k] = {
            "inlier_mean": _stat(np.mean, [v for r in rs for v in r["inlier_all"]]),
            "inlier_tracking_mean": _stat(np.mean, [v for r in rs for v in r["inlier"]]),
            "init_success_rate": _stat(np.mean, [float(r["init_success"]) for r in rs]),
            "frames_tracked_share": _stat(np.mean, [r["frames_tracked"] / r["frames"] for r in rs]),
            "t_err_median_pct": _stat(np.median, [v for r in rs for v in r["t_pct"]]),
            "r_err_median_deg": _stat(np.median, [v for r in rs for v in r["r_err"]]),
            "recordings": len(rs),
        }
    ctl = [r for s in seeds_out for r in s.get("control", [])]
    reg_c = np.concatenate([s["reg_px_control"] for s in seeds_out]) if seeds_out else np.zeros(0)
    control = {
        "what": "Pro-SP built from the TRUE mesh and its exact planes at the chain's VGSI view, mapped into the "
        "model frame, tracked on the same recordings (no survey gap in the template; the map points are still "
        "the survey's)",
        "init_success_rate": _stat(np.mean, [float(r["init_success"]) for r in ctl]),
        "t_err_median_pct": _stat(np.median, [v for r in ctl for v in r["t_pct"]]),
        "r_err_median_deg": _stat(np.median, [v for r in ctl for v in r["r_err"]]),
        "inlier_mean": _stat(np.mean, [v for r in ctl for v in r["inlier"]]),
        "overlay_reg_err_px_p95": float(np.percentile(reg_c, 95)) if reg_c.size else float("nan"),
        "overlay_reg_err_px_median": float(np.median(reg_c)) if reg_c.size else float("nan"),
        "recordings": len(ctl),
    }
    stage_names = sorted({k for s in seeds_out for k in s["times"]})
    extra: dict[str, Any] = {
        "_scale": {
            "seeds": len(seeds_out),
            "lights": [n for n, _ in lights],
            "frames_per_recording": args.frames,
            "recordings": len(recs),
            "resolution": "640x480",
        },
        "_stage_times_s": {k: _stat(np.sum, [s["times"].get(k, float("nan")) for s in seeds_out]) for k in stage_names},
        "_stage_times_s_per_seed": [{"seed": s["seed"], **s["times"]} for s in seeds_out],
        "_per_kind": per_kind,
        "_control_truth_template": control,
        "_control_truth_baselines": {
            "what": "CENTER and ALL built from the TRUE mesh at the chain's VGSI view (the same extraction and "
            "thresholds), mapped into the model frame, tracked on the same recordings: whether a baseline's miss is "
            "the survey mesh's",
            **control_kinds,
        },
        "_inlier_keys": "chain_inlier_*_mean and _per_kind.*.inlier_mean: the mean over EVERY frame of the tracker's "
        "inlier ratio (also while initialising, at the pose it holds), the same definition for the three kinds; "
        "inlier_tracking_mean: over the TRACKING frames only (null when a kind never initialised)",
        "_lowest_median_pose_error_kind": best_kind,
        "_lowest_median_pose_error_kind_all_frames": best_all,
        "_pose_error_keys": "_per_kind.*.t_err_median_pct / r_err_median_deg: over the frames the kind TRACKS (a kind "
        "that initialises on fewer recordings is scored on fewer, easier frames); *_all_frames_*: over EVERY frame of "
        "every recording, a frame without a tracked pose counting as a failure (null when over half the frames fail); "
        "_lowest_median_pose_error_kind and *_all_frames: the kind with the lowest of each",
        "_default_kind": default,
        "_per_light": per_light,
        "_overlay_reg_err_px_median": float(np.median(reg)) if reg.size else float("nan"),
        "_overlay_reg_points": int(reg.size),
        "_chain_frames_tracked_share": _stat(np.mean, [r["frames_tracked"] / r["frames"] for r in recs]),
        "_chain_t_err_p95_pct": _stat(np.median, [r["t_err_p95_pct"] for r in recs]),
        "_sets_per_seed": sets_out,
        **spacing_summary(eff),
        "_vgsi": vg,
        "_template_errors": {str(s["seed"]): s["template_errors"] for s in seeds_out if s.get("template_errors")},
        "_field_camera": "camera_effects.tablet_field_camera (rolling shutter 20 ms in 12 bands, plumb_bob "
        "(-0.05, 0.01), vignetting 0.2, auto-exposure tau 0.4 s, read noise 1.5 DN, shot gain 0.3) + motion blur "
        "over the light's exposure time (3 samples) + JPEG 65",
        "_not_measured": "VIO is not replayed (tracker only); the overlay position is the camera model's projection "
        "(the overlay draws there within 0.5 px, bench overlay gt_reproj_max_px)",
        "_machine_note": benchutil.machine_note(),
    }
    return results, extra
