"""``rockar eval tracker BAG --template T``: the edge tracker against ground truth (paper §3.1, figs. 16–17).

Runs :class:`~rock_tracking.tracker.EdgeTracker` from the template's predefined pose
over a recorded bag (``camera/image_raw`` Image or ``camera/image_raw/compressed``,
``camera/camera_info``, ground truth ``rock/ground_truth/camera_pose`` = T_slope_camera)
and reports per-frame translation / rotation errors (also as % of the camera–target
distance), the template reprojection error [px], init success and time-to-init,
frames tracked / lost and the inlier-ratio distribution; optional other templates
(ALL / CENTER / Pro-SP) are run on the same frames and drawn as violin plots.

:func:`evaluate_frames` does the same on an in-memory frame sequence (benches, tests).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rock_geometry.camera import PinholeCamera
from rock_geometry.errors import ConfigError
from rock_tracking.tracker import EdgeTracker, TrackerConfig, TrackerModel, TrackerState, load_tracker_model, pose_delta
from rock_tracking.tracker.projection import front_facing_edges

F64 = NDArray[np.float64]


@dataclass
class Frame:
    """One evaluation frame: stamp [ns], image (grey or RGB), ground truth T_slope_camera (or None)."""

    stamp_ns: int
    image: NDArray[Any]
    T_gt: F64 | None = None
    predicted: F64 | None = None


def _template_points(model: TrackerModel, T_slope_camera: F64, step_m: float = 0.05) -> F64:
    """Points every ``step_m`` along the front-facing template edges at a pose (for reprojection errors)."""
    vis = front_facing_edges(model, np.asarray(np.linalg.inv(T_slope_camera), dtype=np.float64))
    pts = []
    for a, b in model.segments[vis]:
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / step_m)) + 1)
        s = np.linspace(0, 1, n)[:, None]
        pts.append(a + s * (b - a))
    return np.concatenate(pts) if pts else np.zeros((0, 3))


def reprojection_errors(model: TrackerModel, camera: PinholeCamera, T_est: F64, T_gt: F64) -> F64:
    """Pixel distances between template edge points projected at the estimate and at the ground truth.

    Only points inside the image at the ground-truth pose count.
    """
    P = _template_points(model, T_gt)
    if P.shape[0] == 0:
        return np.zeros(0)
    uv_gt = camera.project_world(P, np.linalg.inv(T_gt))
    inside = camera.in_image(uv_gt)
    uv_est = camera.project_world(P[inside], np.linalg.inv(T_est))
    return np.asarray(np.linalg.norm(uv_est - uv_gt[inside], axis=1), dtype=np.float64)


def target_distance(model: TrackerModel, T_slope_camera: F64) -> float:
    """Camera–target distance [m]: camera centre to the centroid of the template edges."""
    return float(np.linalg.norm(model.segments.reshape(-1, 3).mean(axis=0) - T_slope_camera[:3, 3]))


def evaluate_frames(
    template: Any,
    camera: PinholeCamera,
    frames: Iterable[Frame],
    config: TrackerConfig | None = None,
    fps: float | None = None,
) -> dict[str, Any]:
    """Track ``frames`` from the template's initial pose; return metrics and per-frame series.

    Keys: ``frames``, ``frames_tracked``, ``frames_lost``, ``init_success``,
    ``time_to_init_s`` (from the first frame's stamp; NaN if never), ``frames_to_init``,
    ``t_err_median_m``, ``t_err_p95_m``, ``t_err_median_pct``, ``t_err_p95_pct``,
    ``r_err_median_deg``, ``r_err_p95_deg``, ``reproj_p95_px``, ``reproj_median_px``,
    ``inlier_mean``, ``inlier_std`` (while TRACKING), ``track_ms_median``, ``track_ms_p95``
    (TRACKING frames), and the series ``inlier`` (tracking frames), ``states``, ``t_err``,
    ``t_pct``, ``r_err`` (NaN when not tracking or without ground truth), ``reproj`` (all
    reprojection distances [px]), ``ms``, ``cpu_ms``, ``sites`` (visible sites; TRACKING frames) and ``T_est``
    (the tracked T_slope_camera per frame, None when not tracking), ``inlier_all_frames`` (every frame's
    inlier ratio, also while initialising).
    """
    trk = EdgeTracker(template, camera, config)
    model = trk.model
    states: list[str] = []
    inl: list[float] = []
    t_err: list[float] = []
    t_pct: list[float] = []
    r_err: list[float] = []
    reproj: list[F64] = []  # per tracked frame with ground truth
    ms: list[float] = []
    cpu_ms: list[float] = []
    sites: list[int] = []
    stamps: list[int] = []
    T_est: list[F64 | None] = []  # tracked pose per frame (None when not tracking)
    ratio_all: list[float] = []  # the inlier ratio of every frame, whatever the state
    init_idx = None
    for i, fr in enumerate(frames):
        res = trk.process(fr.image, fr.stamp_ns, fr.predicted)
        stamps.append(fr.stamp_ns)
        states.append(res.state.value)
        tracking = res.state == TrackerState.TRACKING
        if tracking and init_idx is None:
            init_idx = i
        T_est.append(np.array(res.T_slope_camera, dtype=np.float64) if tracking else None)
        ratio_all.append(float(res.inlier_ratio))
        if tracking:
            inl.append(res.inlier_ratio)
            ms.append(res.ms)
            cpu_ms.append(res.cpu_ms)
            sites.append(res.n_sites)
        if tracking and fr.T_gt is not None:
            dt, dr = pose_delta(res.T_slope_camera, fr.T_gt)
            t_err.append(dt)
            t_pct.append(100.0 * dt / max(target_distance(model, fr.T_gt), 1e-9))
            r_err.append(dr)
            reproj.append(reprojection_errors(model, trk.camera, res.T_slope_camera, fr.T_gt))
        else:
            t_err.append(np.nan)
            t_pct.append(np.nan)
            r_err.append(np.nan)
    n = len(states)
    if n == 0:
        raise ConfigError("evaluate_frames: no frames to evaluate")

    def q(a: Any, p: float) -> float:
        v = np.asarray(a, dtype=float)
        v = v[np.isfinite(v)]
        return float(np.percentile(v, p)) if v.size else float("nan")

    rp = np.concatenate(reproj) if reproj else np.zeros(0)
    if init_idx is None:
        tti = float("nan")
    elif fps:
        tti = init_idx / fps
    else:
        tti = (stamps[init_idx] - stamps[0]) * 1e-9
    return {
        "frames": n,
        "frames_tracked": int(sum(s == TrackerState.TRACKING for s in states)),
        "frames_lost": int(sum(s == TrackerState.LOST for s in states)),
        "init_success": init_idx is not None,
        "frames_to_init": -1 if init_idx is None else int(init_idx),
        "time_to_init_s": tti,
        "t_err_median_m": q(t_err, 50),
        "t_err_p95_m": q(t_err, 95),
        "t_err_median_pct": q(t_pct, 50),
        "t_err_p95_pct": q(t_pct, 95),
        "r_err_median_deg": q(r_err, 50),
        "r_err_p95_deg": q(r_err, 95),
        "reproj_median_px": q(rp, 50),
        "reproj_p95_px": q(rp, 95),
        "inlier_mean": float(np.mean(inl)) if inl else float("nan"),
        "inlier_std": float(np.std(inl)) if inl else float("nan"),
        "track_ms_median": q(ms, 50),
        "track_ms_p95": q(ms, 95),
        "track_cpu_ms_median": q(cpu_ms, 50),
        "inlier": inl,
        "states": states,
        "t_err": t_err,
        "t_pct": t_pct,
        "r_err": r_err,
        "reproj": rp.tolist(),
        "ms": ms,
        "cpu_ms": cpu_ms,
        "sites": sites,
        "T_est": T_est,
        "inlier_all_frames": ratio_all,
    }


def violin_plot(groups: Mapping[str, Sequence[float]], path: str | Path, title: str, xlabel: str) -> Path:
    """Violin plot of inlier ratios per group (paper figs. 16–17 style), written as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [k for k, v in groups.items() if len(v) > 1]
    fig, ax = plt.subplots(figsize=(1.8 + 1.4 * max(len(names), 1), 3.6), dpi=120)
    if names:
        ax.violinplot([np.asarray(groups[k], float) for k in names], showmeans=True, showextrema=True)
        ax.set_xticks(range(1, len(names) + 1), names)
    ax.axhline(0.6, color="tab:red", lw=0.8, ls="--", label="init threshold 0.6")
    ax.set_ylim(0, 1)
    ax.set_ylabel("inlier ratio")
    ax.set_xlabel(xlabel)
    ax.set_title(title, fontsize=9)
    ax.legend(loc="lower right", fontsize=7)
    fig.tight_layout()
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p)
    plt.close(fig)
    return p


# --- bags ------------------------------------------------------------------------------------------
def bag_frames(path: str | Path, max_frames: int | None = None) -> tuple[list[Frame], PinholeCamera | None]:
    """Frames of a bag with ground truth matched by stamp (nearest within 5 ms), and the camera."""
    from rock_msgs_py import rosenv

    rosenv.apply()
    from rock_msgs_py.contract import TOPIC_GT_POSE
    from rock_msgs_py.pose_msgs import pose_stamped_to_matrix
    from rock_tracking.bag import decode, open_bag, read_camera_frames, stamp_ns

    bag = open_bag(path)
    gt: dict[int, F64] = {}
    if any(t.endswith(TOPIC_GT_POSE) for t in bag.topics):
        for m in bag.messages([TOPIC_GT_POSE]):
            msg = decode(m)
            gt[stamp_ns(msg.header)] = pose_stamped_to_matrix(msg)
    keys = np.array(sorted(gt), dtype=np.int64)
    frames: list[Frame] = []
    camera = None
    for s, img, info in read_camera_frames(bag):
        if camera is None and info is not None:
            camera = PinholeCamera.from_camera_info(info)
        T = None
        if keys.size:
            j = int(np.argmin(np.abs(keys - s)))
            if abs(int(keys[j]) - s) <= 5_000_000:
                T = gt[int(keys[j])]
        frames.append(Frame(s, img, T))
        if max_frames and len(frames) >= max_frames:
            break
    return frames, camera


def _summary(metrics: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in metrics.items() if not isinstance(v, list)}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="rosbag2 directory or .mcap with camera frames, camera_info and ground truth")
    parser.add_argument("--template", required=True, help="template.json (or its directory) to track with")
    parser.add_argument(
        "--compare",
        nargs="*",
        default=[],
        metavar="KIND=PATH",
        help="more templates on the same frames, e.g. ALL=all/template.json CENTER=center/",
    )
    parser.add_argument(
        "--sweep",
        nargs="*",
        default=[],
        metavar="LABEL=BAG",
        help="more bags of the same site under other conditions, e.g. 141lux=dusk_bag: the main "
        "template runs on each and the inlier ratios are drawn like the paper's fig. 17",
    )
    parser.add_argument("--config", help="edge_tracker.yaml with tracker parameters")
    parser.add_argument("--max-frames", type=int, default=None, help="evaluate only the first N frames")
    parser.add_argument("--plots", default=None, help="directory for the PNG plots (default: next to --json)")
    parser.add_argument("--json", metavar="PATH", help="write the metrics as JSON to PATH")


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    cfg = TrackerConfig.from_yaml(args.config) if args.config else TrackerConfig()
    frames, camera = bag_frames(args.bag, args.max_frames)
    if not frames:
        raise ConfigError(f"{args.bag}: no camera frames")
    templates: dict[str, TrackerModel] = {}
    main = load_tracker_model(args.template)
    templates[main.kind or "TEMPLATE"] = main
    for spec in args.compare:
        if "=" not in spec:
            raise ConfigError(f"--compare {spec!r}: expected KIND=PATH, e.g. ALL=all/template.json")
        kind, p = spec.split("=", 1)
        templates[kind] = load_tracker_model(p)
    cam = camera or main.camera
    if cam is None:
        raise ConfigError(f"{args.bag}: no camera/camera_info in the bag and the template has no camera")
    results: dict[str, dict[str, Any]] = {}
    for kind, model in tqdm(list(templates.items()), desc="templates", unit="template"):
        results[kind] = evaluate_frames(model, cam, frames, cfg)
    first = next(iter(results))
    out: dict[str, Any] = {"_template_kind": first, **_summary(results[first])}
    for kind, r in results.items():
        out[f"inlier_{kind.lower()}_mean"] = r["inlier_mean"]
        out[f"inlier_{kind.lower()}_std"] = r["inlier_std"]
        v = np.asarray(r["inlier"], dtype=float)
        out[f"inlier_{kind.lower()}_percentiles"] = (
            {f"p{q}": float(np.percentile(v, q)) for q in (5, 25, 50, 75, 95)} if v.size else {}
        )
    print(f"\nrockar eval tracker {args.bag}  ({len(frames)} frames)")
    print(
        f"{'template':<10} {'tracked':>8} {'lost':>5} {'init s':>7} {'t med %':>8} {'r med deg':>9} "
        f"{'reproj p95':>10} {'inlier mean':>11} {'std':>6}"
    )
    for kind, r in results.items():
        print(
            f"{kind:<10} {r['frames_tracked']:>8} {r['frames_lost']:>5} {r['time_to_init_s']:>7.2f} "
            f"{r['t_err_median_pct']:>8.3f} {r['r_err_median_deg']:>9.3f} {r['reproj_p95_px']:>10.2f} "
            f"{r['inlier_mean']:>11.3f} {r['inlier_std']:>6.3f}"
        )
    sweep: dict[str, list[float]] = {}
    for spec in args.sweep:
        if "=" not in spec:
            raise ConfigError(f"--sweep {spec!r}: expected LABEL=BAG, e.g. 141lux=bags/dusk")
        label, bag = spec.split("=", 1)
        fr, cam2 = bag_frames(bag, args.max_frames)
        r = evaluate_frames(main, cam2 or cam, fr, cfg)
        sweep[label] = r["inlier"]
        out[f"sweep_{label}_inlier_mean"] = r["inlier_mean"]
        out[f"sweep_{label}_frames_tracked"] = r["frames_tracked"]
        print(f"sweep {label:<10} tracked {r['frames_tracked']}/{r['frames']}  inlier mean {r['inlier_mean']:.3f}")
    plot_dir = Path(args.plots) if args.plots else (Path(args.json).parent if args.json else None)
    if plot_dir is not None and sweep:
        p = violin_plot(
            {first: results[first]["inlier"], **sweep},
            plot_dir / "tracker_inlier_sweep.png",
            f"{first} inlier ratio by condition",
            "condition",
        )
        print(f"wrote {p}")
    if plot_dir is not None:
        p = violin_plot(
            {k: r["inlier"] for k, r in results.items()},
            plot_dir / "tracker_inlier_templates.png",
            f"inlier ratio while tracking: {Path(args.bag).name}",
            "template",
        )
        print(f"wrote {p}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=2, default=float) + "\n")
        print(f"wrote {args.json}")
    return 0 if results[first]["init_success"] else 1
