"""``rockar bench tracker --json PATH``: edge tracker time per frame (640x480, one core) and accuracy.

Scenario (all seeded): synthetic sites from ``rock_sim`` (seeds 0..n-1),
their Pro-SP / CENTER / ALL templates from the template builder
(``rock_susceptibility.template.pipeline.build`` on the ground-truth joint facets),
frames rendered by ``SiteRenderer`` at 640x480 with the site's camera along a slow
hand-held trajectory around the template's predefined pose.  When those modules are
not importable the bench falls back to the tracker's own block scene
(:mod:`rock_sim.tracker_scene`) and says so in ``_template_kind``.

Reported: per-frame core time while TRACKING (median, p95; process pinned to one CPU),
translation error (% of camera–target distance) and rotation error medians, p95
template reprojection error, mean inlier ratio per template kind, init success rate
from poses perturbed by up to 0.3 m / 5°, frames to LOST after looking away; violin
plots of the template kinds (fig. 16) and of an illuminance sweep (fig. 17) next to the JSON.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rock_geometry.camera import PinholeCamera
from rock_geometry.pose import so3_exp
from rock_tracking.tracker import EdgeTracker, TrackerConfig, TrackerState
from rockar_tools import benchutil
from rockar_tools.eval_tracker import Frame, evaluate_frames, violin_plot

F64 = NDArray[np.float64]
KEYS = (
    "track_ms_median",
    "track_ms_p95",
    "track_ms_fixed",
    "track_us_per_site",
    "t_err_median_pct",
    "r_err_median_deg",
    "reproj_p95_px",
    "inlier_prosp_mean",
    "inlier_center_mean",
    "inlier_all_mean",
    "init_success_rate",
)
AIMS = {
    "track_ms_median": "<= 1.5 ms (issue 28)",
    "track_ms_p95": "<= 2.5 ms",
    "track_ms_fixed": "<= 0.3 ms (a tracking frame with no visible edge)",
    "t_err_median_pct": "<= 0.4 %",
    "r_err_median_deg": "<= 0.2 deg",
    "reproj_p95_px": "<= 2 px",
    "inlier_prosp_mean": ">= 0.65, > CENTER, ALL",
    "init_success_rate": ">= 0.95 (0.3 m / 5 deg, 30 frames)",
}

Renderer = Callable[[F64, float, np.random.Generator], NDArray[np.uint8]]  # (T_slope_camera, lux, rng) -> image


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seeds", type=int, default=3, help="number of synthetic sites (seeds 0..n-1)")
    parser.add_argument("--frames", type=int, default=40, help="frames per tracking sequence")
    parser.add_argument("--init-trials", type=int, default=20, help="perturbed-start initialisation trials")
    parser.add_argument("--fallback", action="store_true", help="use the tracker's block scene even if the site exists")
    parser.add_argument("--plots", default=None, help="directory for the violin plots (default: next to --json)")
    benchutil.add_json_argument(parser)


def trajectory(T0: F64, n: int, rng: np.random.Generator, amp_m: float = 0.15, amp_deg: float = 2.0) -> list[F64]:
    """A slow hand-held path around T0: smooth sinusoids in translation and rotation (camera frame)."""
    ph = rng.uniform(0, 2 * np.pi, 6)
    fr = rng.uniform(0.5, 1.0, 6)
    out = []
    for i in range(n):
        s = i / max(n - 1, 1)
        d = np.sin(2 * np.pi * fr * s + ph) - np.sin(ph)  # starts exactly at T0
        T = T0.copy()
        T[:3, 3] = T0[:3, 3] + T0[:3, :3] @ (amp_m * d[:3])
        T[:3, :3] = T0[:3, :3] @ so3_exp(np.deg2rad(amp_deg) * d[3:])
        out.append(T)
    return out


def perturb(T: F64, rng: np.random.Generator, t_max: float = 0.3, deg_max: float = 5.0) -> F64:
    """T with a random translation (|dt| <= t_max [m]) and rotation (<= deg_max) about the camera centre."""
    dt = rng.normal(size=3)
    dt *= rng.uniform(0.0, t_max) / np.linalg.norm(dt)
    dw = rng.normal(size=3)
    dw *= np.deg2rad(rng.uniform(0.0, deg_max)) / np.linalg.norm(dw)
    out = T.copy()
    out[:3, :3] = T[:3, :3] @ so3_exp(dw)
    out[:3, 3] = T[:3, 3] + dt
    return out


def _site_scenario(seed: int) -> tuple[dict[str, Any], PinholeCamera, Renderer, str]:
    from rock_sim.dfn import default_dfn_spec, generate_dfn_site
    from rock_susceptibility.template.pipeline import build
    from rock_susceptibility.template.planes import planes_from_site
    from rock_susceptibility.template.render import SiteRenderer

    site = generate_dfn_site(default_dfn_spec(seed))
    planes = planes_from_site(site)
    w, h = site.camera_size
    cfg = {
        "camera": {"width": int(w), "height": int(h), "K": np.asarray(site.camera_K).tolist()},
        "tir": {
            "corners": np.asarray(site.tir_corners).tolist(),
            "observer_distance_m": float(site.spec.camera_distance_m),
        },
        "vgsi": {"positions": 7},
        "report": {"enabled": False},
    }
    templates = {}
    for kind in ("PRO_SP", "CENTER", "ALL"):
        res = build(
            site.vertices, site.faces, planes, cfg, kind.lower(), texture=site.texture, uv=site.uv, progress=False
        )
        templates[kind] = res.template
    D = np.asarray(site.camera_D, dtype=np.float64)
    cam = PinholeCamera(int(w), int(h), np.asarray(site.camera_K), D)
    ren = SiteRenderer.from_site(site)

    def render(T: F64, lux: float, rng: np.random.Generator) -> NDArray[np.uint8]:
        rgb = ren.render(cam.K, cam.width, cam.height, T, dist=D, illuminance_lux=lux, rng=rng).rgb
        return np.asarray(rgb, dtype=np.uint8)

    return templates, cam, render, "site PRO_SP (rock_susceptibility.template.pipeline.build, ground-truth facets)"


def _block_scenario(seed: int) -> tuple[dict[str, Any], PinholeCamera, Renderer, str]:
    from rock_sim.tracker_scene import BlockRenderer, block_scene, edge_contrast

    sc = block_scene(seed)
    cam = PinholeCamera(
        640, 480, np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]]), np.array([-0.1, 0.02, 0, 0, 0])
    )
    contrast = edge_contrast(sc)
    mid = sc.segments.mean(axis=1)
    center = (np.abs(mid[:, 0]) < 1.6) & (np.abs(mid[:, 2]) < 1.2)
    templates = {
        "PRO_SP": sc.template(cam, "PRO_SP", edges=contrast >= 15.0),
        "CENTER": sc.template(cam, "CENTER", edges=center, with_patches=False),
        "ALL": sc.template(cam, "ALL", with_patches=False),
    }
    ren = BlockRenderer(sc)

    def render(T: F64, lux: float, rng: np.random.Generator) -> NDArray[np.uint8]:
        return ren.render(cam, T, illuminance_lux=lux, rng=rng)

    return templates, cam, render, "FALLBACK block scene (rock_sim not available): prominent-edge PRO_SP"


def _init_trials(
    templates: list[tuple[Any, PinholeCamera, Renderer]], n: int, rng: np.random.Generator, cfg: TrackerConfig
) -> tuple[float, list[int]]:
    """Share of trials that reach TRACKING within 30 frames from a perturbed pose (camera held still).

    Four noisy renders per trial are cycled to keep the bench short.
    """
    ok, frames = 0, []
    for k in range(n):
        tpl, cam, render = templates[k % len(templates)]
        trk = EdgeTracker(tpl, cam, cfg)
        T = perturb(
            np.asarray(tpl.T_slope_camera_init if hasattr(tpl, "T_slope_camera_init") else tpl["T_slope_camera_init"]),
            rng,
        )
        imgs = [render(T, 6650.0, rng) for _ in range(4)]
        for i in range(30):
            if trk.process(imgs[i % 4], i * 33_333_333).state == TrackerState.TRACKING:
                ok += 1
                frames.append(i)
                break
    return ok / max(n, 1), frames


def _look_away(tpl: Any, cam: PinholeCamera, render: Renderer, rng: np.random.Generator, cfg: TrackerConfig) -> int:
    """Frames from the first frame with the target out of view until LOST (-1: never lost in 15 frames)."""
    T0 = np.asarray(tpl.T_slope_camera_init if hasattr(tpl, "T_slope_camera_init") else tpl["T_slope_camera_init"])
    trk = EdgeTracker(tpl, cam, cfg)
    img = render(T0, 6650.0, rng)
    for i in range(4):
        trk.process(img, i)
    if trk.state != TrackerState.TRACKING:
        return -2
    for i in range(15):  # pan 90 deg away at once (a quick look to the side), then keep still
        T = T0.copy()
        T[:3, :3] = T0[:3, :3] @ so3_exp([0.0, np.deg2rad(90.0), 0.0])
        if trk.process(render(T, 6650.0, rng), 10 + i).state == TrackerState.LOST:
            return i + 1
    return -1


def _off_target(tpl: Any, cam: PinholeCamera, render: Renderer, rng: np.random.Generator, cfg: TrackerConfig) -> float:
    """Share of 30 frames reported TRACKING while the camera looks at another part of the rock.

    The camera is moved 2.5 m sideways (and 0.5 m up) from the predefined pose, still facing the
    slope: other rock edges fill the image, the template's region is (mostly) out of view.
    """
    T0 = np.asarray(tpl.T_slope_camera_init if hasattr(tpl, "T_slope_camera_init") else tpl["T_slope_camera_init"])
    T = T0.copy()
    T[:3, 3] = T0[:3, 3] + T0[:3, :3] @ np.array([2.5, -0.5, 0.0])
    trk = EdgeTracker(tpl, cam, cfg)
    imgs = [render(T, 6650.0, rng) for _ in range(3)]
    n = sum(trk.process(imgs[i % 3], i).state == TrackerState.TRACKING for i in range(30))
    return float(n) / 30.0


def _init_pose(tpl: Any) -> F64:
    """The template's predefined T_slope_camera (an EdgeTemplate or a template dict)."""
    return np.asarray(tpl.T_slope_camera_init if hasattr(tpl, "T_slope_camera_init") else tpl["T_slope_camera_init"])


def _fixed_ms(
    tpl: Any, cam: PinholeCamera, image: NDArray[np.uint8], cfg: TrackerConfig, frames: int = 60
) -> tuple[float, int]:
    """Median core time [ms] of a TRACKING frame whose pose sees no model edge (camera turned 180 deg away).

    The tracker is put back into TRACKING at that pose before every frame, so each one runs the tracking
    stages (pyramid, per-level kernels, state logic) with zero sites.  Returns (ms, max sites seen).
    """
    T0 = _init_pose(tpl)
    T = T0.copy()
    T[:3, :3] = T0[:3, :3] @ so3_exp([0.0, np.pi, 0.0])
    trk = EdgeTracker(tpl, cam, cfg)
    ms, sites = [], 0
    for i in range(frames):
        trk.supervisor.track_from(T)
        res = trk.process(image, i)
        sites = max(sites, res.site_states.shape[0])
        if i >= 5:  # the first frames warm the caches
            ms.append(res.ms)
    return float(np.median(ms)), sites


def run(args: argparse.Namespace) -> int:
    import cv2

    with contextlib.suppress(AttributeError, OSError):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[-1]})  # one core
    cv2.setNumThreads(1)
    cfg = TrackerConfig()
    make = _block_scenario
    if not args.fallback:
        try:
            import rock_susceptibility.template.pipeline
            import rock_susceptibility.template.render  # noqa: F401

            make = _site_scenario
        except ImportError:
            make = _block_scenario
    t_start = time.perf_counter()
    load_start = os.getloadavg()
    per_kind: dict[str, list[dict[str, Any]]] = {"PRO_SP": [], "CENTER": [], "ALL": []}
    scen = []
    label = ""
    sweep: dict[str, list[float]] = {}
    for seed in range(args.seeds):
        print(f"seed {seed}: building the scenario ...", flush=True)
        templates, cam, render, label = make(seed)
        scen.append((templates, cam, render))
        rng = np.random.default_rng(1000 + seed)
        T0 = np.asarray(
            templates["PRO_SP"].T_slope_camera_init
            if hasattr(templates["PRO_SP"], "T_slope_camera_init")
            else templates["PRO_SP"]["T_slope_camera_init"]
        )
        path = trajectory(T0, args.frames, rng)
        frames = [Frame(int(i * 33_333_333), render(T, 6650.0, rng), T) for i, T in enumerate(path)]
        for kind, tpl in templates.items():
            m = evaluate_frames(tpl, cam, frames, cfg, fps=30.0)
            per_kind[kind].append(m)
            print(
                f"  {kind:<7} tracked {m['frames_tracked']}/{m['frames']}  inlier {m['inlier_mean']:.3f}"
                f"  t {m['t_err_median_pct']:.3f} %  r {m['r_err_median_deg']:.3f} deg"
                f"  reproj p95 {m['reproj_p95_px']:.2f} px  {m['track_ms_median']:.1f} ms",
                flush=True,
            )
        if seed == 0:  # illuminance sweep (fig. 17) on the first site, Pro-SP
            for lux in (141.0, 790.0, 850.0, 6650.0):
                fr = [
                    Frame(int(i * 33_333_333), render(T, lux, rng), T) for i, T in enumerate(path[: args.frames // 2])
                ]
                m = evaluate_frames(templates["PRO_SP"], cam, fr, cfg, fps=30.0)
                sweep[f"{lux:.0f} lux"] = m["inlier"]
                print(
                    f"  sweep {lux:>6.0f} lux: tracked {m['frames_tracked']}/{m['frames']} "
                    f"inlier {m['inlier_mean']:.3f}",
                    flush=True,
                )
    rng = np.random.default_rng(7)
    print("init trials ...", flush=True)
    rate, init_frames = _init_trials([(s[0]["PRO_SP"], s[1], s[2]) for s in scen], args.init_trials, rng, cfg)
    lost_after = _look_away(scen[0][0]["PRO_SP"], scen[0][1], scen[0][2], rng, cfg)
    off_target = [_off_target(s[0]["PRO_SP"], s[1], s[2], rng, cfg) for s in scen]
    tpl0 = scen[0][0]["PRO_SP"]
    fixed_ms, fixed_sites = _fixed_ms(tpl0, scen[0][1], scen[0][2](_init_pose(tpl0), 6650.0, rng), cfg)

    def cat(kind: str, key: str) -> list[float]:
        return [v for m in per_kind[kind] for v in m[key]]

    def stat(fn: Callable[[NDArray[np.float64]], Any], v: Sequence[float]) -> float:
        a = np.asarray(v, float)
        a = a[np.isfinite(a)]
        return float(fn(a)) if a.size else float("nan")

    pro = per_kind["PRO_SP"]
    # accuracy over all tracked frames of all Pro-SP sequences (errors pooled, not per-sequence medians)
    t_pct = [m["t_err_median_pct"] for m in pro]  # per-sequence medians, for the spread
    results: dict[str, Any] = {
        "track_ms_median": stat(np.median, cat("PRO_SP", "ms")),
        "track_ms_p95": stat(lambda a: np.percentile(a, 95), cat("PRO_SP", "ms")),
        "track_ms_fixed": fixed_ms,
        # the per-site slope: (median frame - empty frame) over the median visible sites of a frame
        "track_us_per_site": 1e3
        * (stat(np.median, cat("PRO_SP", "ms")) - fixed_ms)
        / max(stat(np.median, cat("PRO_SP", "sites")), 1.0),
        "t_err_median_pct": stat(np.median, cat("PRO_SP", "t_pct")),
        "r_err_median_deg": stat(np.median, cat("PRO_SP", "r_err")),
        "reproj_p95_px": stat(lambda a: np.percentile(a, 95), cat("PRO_SP", "reproj")),
        "inlier_prosp_mean": stat(np.mean, cat("PRO_SP", "inlier")),
        "inlier_center_mean": stat(np.mean, cat("CENTER", "inlier")),
        "inlier_all_mean": stat(np.mean, cat("ALL", "inlier")),
        "init_success_rate": rate,
    }
    extra = {
        "_template_kind": label,
        "_seeds": args.seeds,
        "_frames_per_sequence": args.frames,
        "_t_err_median_pct_per_seed": t_pct,
        "_track_cpu_ms_median": stat(np.median, cat("PRO_SP", "cpu_ms")),
        "_track_cpu_ms_p95": stat(lambda a: np.percentile(a, 95), cat("PRO_SP", "cpu_ms")),
        "_inlier_std": {k: stat(np.std, cat(k, "inlier")) for k in per_kind},
        "_frames_tracked_share": {
            k: float(np.mean([m["frames_tracked"] / m["frames"] for m in v])) for k, v in per_kind.items()
        },
        "_init_frames_median": stat(np.median, init_frames),
        "_frames_to_lost_after_look_away": lost_after,
        "_tracking_share_off_target_per_seed": off_target,
        "_illuminance_sweep_inlier_mean": {k: stat(np.mean, v) for k, v in sweep.items()},
        "_bench_s": time.perf_counter() - t_start,
        "_track_fixed_max_sites": fixed_sites,
        "_median_sites_per_frame": stat(np.median, cat("PRO_SP", "sites")),
        "_load_average_1m_start_end": [round(load_start[0], 2), round(os.getloadavg()[0], 2)],
        "_machine_note": benchutil.machine_note(
            "track_ms_* are wall clock (other load on the machine adds to them), _track_cpu_ms_* this thread's CPU time"
        ),
    }
    plot_dir = Path(args.plots) if args.plots else (Path(args.json).parent if args.json else None)
    if plot_dir is not None:
        groups = {k: cat(k, "inlier") for k in ("ALL", "CENTER", "PRO_SP")}
        violin_plot(
            groups,
            plot_dir / "tracker_fig16_templates.png",
            f"inlier ratio by template ({args.seeds} sites)",
            "template",
        )
        violin_plot(
            sweep, plot_dir / "tracker_fig17_illuminance.png", "Pro-SP inlier ratio vs illuminance", "illuminance"
        )
    benchutil.report({**results, **extra}, args.json, "rockar bench tracker", AIMS)
    return 0
