"""Time 640x480 renders of a DFN site with cast shadows, and of a full field frame (issue 23 §3).

Usage: ``.venv/bin/python scripts/measure_dfn_render.py [--seed 0] [--frames 10]``.  Prints JSON; the
machine may be shared, so the process CPU time per frame is printed next to the wall time.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from rock_sim.camera_effects import FieldCameraConfig, render_field_frame
from rock_sim.dfn import default_dfn_spec, generate_dfn_site
from rock_susceptibility.template.render import SiteRenderer


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frames", type=int, default=10)
    args = ap.parse_args()
    t0 = time.perf_counter()
    site = generate_dfn_site(default_dfn_spec(args.seed, make_cloud=False))
    gen_s = time.perf_counter() - t0
    r = SiteRenderer.from_site(site)
    T = site.T_slope_camera_init
    K = site.camera_K.copy()  # scaled to 640x480
    K[0] *= 640 / site.camera_size[0]
    K[1] *= 480 / site.camera_size[1]
    rng = np.random.default_rng(0)
    r.render(K, 640, 480, T, rng=rng)  # warm-up (ray cache)
    walls, cpus = [], []
    for _ in range(args.frames):
        c0 = time.process_time()
        walls.append(r.render(K, 640, 480, T, rng=rng).ms)
        cpus.append((time.process_time() - c0) * 1e3)
    out = {
        "site_generate_s": gen_s,
        "render_ms_median": float(np.median(walls)),
        "render_ms_mean": float(np.mean(walls)),
        "render_cpu_ms_mean": float(np.mean(cpus)),
        "faces": int(len(site.faces)),
    }
    cfg = FieldCameraConfig(
        readout_s=0.03,
        exposure_s=0.01,
        blur_samples=3,
        dist=(-0.1, 0.02, 0, 0, 0),
        vignetting=0.2,
        read_noise=1.5,
        shot_gain=0.3,
        jpeg_quality=85,
    )
    walls, cpus = [], []
    for i in range(max(1, args.frames // 2)):
        c0, w0 = time.process_time(), time.perf_counter()
        render_field_frame(r, site.camera_K, 640, 480, lambda t: T, 0.1 * i, cfg, rng=np.random.default_rng(i))
        walls.append((time.perf_counter() - w0) * 1e3)
        cpus.append((time.process_time() - c0) * 1e3)
    out["field_frame_ms_median"] = float(np.median(walls))
    out["field_frame_cpu_ms_mean"] = float(np.mean(cpus))
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
