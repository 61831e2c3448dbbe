"""``rockar bench overlay --json PATH``: overlay rendering time per 640x480 frame for 1 M / 5 M point layers.

Keys (issue 9):

``overlay_1m_ms_median`` / ``overlay_1m_ms_p95``
    time [ms] of :meth:`OverlayRenderer.render` (culling, splatting, blending, legend, status line)
    per 640x480 frame with one susceptibility layer of 1 M points, measured as the CPU time of the
    rendering thread (``time.thread_time``): the work on one core, robust to other processes sharing
    the machine.  The wall times are printed too (equal on an idle core);
``overlay_5m_ms_median``
    the same with 5 M points;
``gt_reproj_max_px``
    with the ground-truth pose, the largest distance [px] between the position at which the
    overlay draws a map point (the sub-pixel centre of its splat) and its true projection computed
    independently with ``cv2.projectPoints`` (plumb_bob distortion), over the points that win a
    pixel of the z-buffer.  (Rasterising a splat on the pixel grid adds at most 0.5 px per axis.)

Scene: a 20 x 18 m DFN site (seed ``--seed``, 6 cm cloud) with ``N`` points drawn uniformly
on its mesh, values in [0, 1]; the camera walks a seeded path of ``--frames`` poses around the
site's initial pose (6 m from the face, so a part of the map is in view and the rest is culled).
Runs on one core: the process is pinned to one CPU (the numba kernels are serial).
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any

import numpy as np

from rockar_tools import benchutil

AIMS = {"overlay_1m_ms_median": "aim <= 20 ms", "gt_reproj_max_px": "aim <= 0.5 px"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    benchutil.add_json_argument(parser)
    parser.add_argument("--frames", type=int, default=40, help="frames timed per case (default 40)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the site, the points and the path")
    parser.add_argument("--skip-5m", action="store_true", help="only the 1 M case")


def _pin_one_core() -> None:
    try:
        cpus = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpus[-1]})
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        pass


def camera_path(T0: np.ndarray, n: int, seed: int) -> list[np.ndarray]:
    """``n`` poses near ``T0``: up to +-1.5 m sideways / +-0.5 m up / +-1 m closer, +-10 deg yaw / pitch."""
    from rock_geometry.pose import so3_exp

    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        T = T0.copy()
        T[:3, 3] += T0[:3, :3] @ np.array([rng.uniform(-1.5, 1.5), rng.uniform(-0.5, 0.5), rng.uniform(-1.0, 1.0)])
        T[:3, :3] = T0[:3, :3] @ so3_exp(np.radians(rng.uniform(-10, 10, 3)) * np.array([1.0, 1.0, 0.3]))
        out.append(T)
    return out


def time_case(site: Any, cam: Any, image: np.ndarray, n_points: int, poses: list[np.ndarray], seed: int) -> list[float]:
    """Per-frame render times [ms] of one ``n_points`` planar layer along ``poses``."""
    from rock_sim.overlay_scene import sample_surface
    from rock_tracking.overlay import OverlayConfig, OverlayRenderer, PoseStatus

    xyz, _facet = sample_surface(site, n_points, seed)
    values = np.random.default_rng(seed + 1).random(n_points).astype(np.float32)
    r = OverlayRenderer(cam, OverlayConfig(layers=["planar"], threshold=0.0))
    t0 = time.perf_counter()
    r.set_layer("planar", xyz, values=values)
    index = r.layers["planar"].index
    n_chunks = index.n_chunks if index is not None else 0
    print(f"  {n_points:,} points indexed in {time.perf_counter() - t0:.2f} s ({n_chunks} chunks)")
    status = PoseStatus("EDGE", 0.8, 2.0)
    for T in poses[:3]:  # warm-up: numba compile / caches
        r.render(image, T, status)
    ms = []
    wall = []
    vis = []
    for T in poses:
        t, c = time.perf_counter(), time.thread_time()
        r.render(image, T, status)
        ms.append((time.thread_time() - c) * 1e3)
        wall.append((time.perf_counter() - t) * 1e3)
        vis.append(r.info.points_in_view.get("planar", 0))
    print(
        f"  CPU median {np.median(ms):.1f} ms, p95 {np.percentile(ms, 95):.1f} ms; "
        f"wall median {np.median(wall):.1f} ms, p95 {np.percentile(wall, 95):.1f} ms; "
        f"~{int(np.median(vis)):,} points in view"
    )
    return ms


def gt_reprojection(site: Any, cam: Any, T: np.ndarray) -> float:
    """Max distance [px] between the overlay's splat centres and cv2.projectPoints for the drawn points."""
    import cv2

    from rock_geometry.pose import invert
    from rock_sim.overlay_scene import site_layers
    from rock_tracking.overlay import OverlayConfig, OverlayRenderer

    layer = site_layers(site)["joint_sets"]
    r = OverlayRenderer(cam, OverlayConfig(layers=["joint_sets"]))
    r.set_layer("joint_sets", layer["xyz"], values=layer["values"])
    _, idx = r.splat_layer("joint_sets", T)
    drawn = np.unique(idx[idx >= 0])
    uv = r.project_layer("joint_sets", T)[drawn]
    Tcs = invert(T)
    rvec, _ = cv2.Rodrigues(Tcs[:3, :3])
    ref, _ = cv2.projectPoints(layer["xyz"][drawn].astype(np.float64), rvec, Tcs[:3, 3], cam.K, cam.D)
    return float(np.max(np.linalg.norm(uv - ref.reshape(-1, 2), axis=1)))


def run(args: argparse.Namespace) -> int:
    from rock_sim.dfn import default_dfn_spec, generate_dfn_site
    from rock_sim.overlay_scene import site_camera
    from rock_susceptibility.template.render import SiteRenderer

    _pin_one_core()
    print("synthetic site ...", flush=True)
    # a cliff larger than the view (as the retired generator's default), so part of the map is culled
    site = generate_dfn_site(default_dfn_spec(args.seed, width_m=20.0, height_m=18.0, point_spacing_m=0.06))
    cam = site_camera(site)
    T0 = np.asarray(site.T_slope_camera_init, np.float64)
    image = SiteRenderer.from_site(site).render(cam.K, cam.width, cam.height, T0, dist=cam.D, noise=False).rgb
    poses = camera_path(T0, int(args.frames), args.seed)
    print("1 M points ...", flush=True)
    ms1 = time_case(site, cam, image, 1_000_000, poses, args.seed)
    results: dict[str, Any] = {
        "overlay_1m_ms_median": float(np.median(ms1)),
        "overlay_1m_ms_p95": benchutil.percentile(ms1, 95),
        "overlay_5m_ms_median": float("nan"),
        "gt_reproj_max_px": float("nan"),
    }
    if not args.skip_5m:
        print("5 M points ...", flush=True)
        ms5 = time_case(site, cam, image, 5_000_000, poses[: max(10, len(poses) // 2)], args.seed)
        results["overlay_5m_ms_median"] = float(np.median(ms5))
    results["gt_reproj_max_px"] = max(gt_reprojection(site, cam, T) for T in [T0, *poses[:4]])
    benchutil.report(results, args.json, "rockar bench overlay", AIMS)
    return 0
