"""The tiled cases of ``rockar bench discontinuities`` (issue 28 §3): a synthetic multi-cliff corridor of 20 M and
100 M points, and the tiled vs untiled comparison on the 5 M site.

The corridor is ``k`` copies of one DFN cliff (:func:`rock_sim.dfn.generate_dfn_site`, the bench's 5 M-point site
of the seed), set ``CLIFF_GAP_M`` apart along x (the cliff's strike), written cliff by cliff to an uncompressed LAS
file (1 mm scale): the survey never exists as one array.  Every cliff carries the same joint sets, so the
detected sets are scored against that site's realised set orientations.

Each tiled run is a fresh ``python -m rockar_tools.bench_discontinuities_tiled run ...`` process (its own local
Dask cluster); the bench samples the resident memory of that process and all its children (the Dask workers)
every ``RSS_PERIOD_S`` with psutil and reports the peak of the sum.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import psutil

CLIFF_GAP_M = 2.0
"""Gap [m] between two cliffs of the corridor along x."""
RSS_PERIOD_S = 0.25
"""Period [s] of the process-tree RSS sampling."""
CORRIDOR_TILE_M = 15.0
"""Tile size [m] of the corridor runs (not a multiple of the 12 m cliff period: borders cut the cliffs at varying
places)."""
COMPARE_TILE_M = 4.0
"""Tile size [m] of the tiled vs untiled comparison (the 10 m site is cut into three tiles)."""


def write_corridor(xyz_npy: str, las_path: str, target: int) -> dict[str, Any]:
    """Write ``ceil(target / cliff points)`` copies of the cliff ``xyz_npy`` along x to ``las_path``; one cliff in
    memory at a time."""
    import laspy
    import numpy as np

    cliff = np.load(xyz_npy, mmap_mode="r")
    n = len(cliff)
    copies = max(1, math.ceil(target / n))
    lo, hi = cliff.min(axis=0), cliff.max(axis=0)
    step = float(hi[0] - lo[0]) + CLIFF_GAP_M
    header = laspy.LasHeader(point_format=0, version="1.2")
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.floor(lo)
    t0 = time.perf_counter()
    with laspy.open(las_path, mode="w", header=header) as w:
        for k in range(copies):
            rec = laspy.ScaleAwarePointRecord.zeros(n, header=header)
            rec.x = cliff[:, 0] + k * step
            rec.y = cliff[:, 1]
            rec.z = cliff[:, 2]
            w.write_points(rec)
    return {"points": n * copies, "cliffs": copies, "write_s": time.perf_counter() - t0}


def run_case(las_path: str, out_json: str, tile_m: float, workers: int | None, untiled_json: str | None) -> None:
    """One tiled run (in this process, with its own local cluster); writes its figures to ``out_json``."""
    from rock_susceptibility.discontinuities.evaluate import match_sets
    from rock_susceptibility.discontinuities.pipeline import DiscontinuityConfig
    from rock_susceptibility.discontinuities.tiled import close_client, make_client, run_tiled

    t0 = time.perf_counter()
    client = make_client(workers=workers)
    try:
        res = run_tiled(las_path, DiscontinuityConfig(), tile_m=tile_m, client=client, progress=False)
    finally:
        close_client(client)
    total = time.perf_counter() - t0
    r = res.result
    out: dict[str, Any] = {
        "total_s": total,
        "stages_s": r.timings_s,
        "sets": [(s.dip_deg, s.dip_direction_deg) for s in r.joint_sets],
        "planes": len(r.planes),
        "dominant_planes": sum(p.dominant for p in r.planes),
        "info": {k: v for k, v in res.info.items() if k != "tiles_skipped"},
        "tiles_skipped": len(res.info["tiles_skipped"]),
    }
    if untiled_json:
        ref = json.loads(Path(untiled_json).read_text())
        m = match_sets(out["sets"], [tuple(t) for t in ref["sets"]])
        out["vs_untiled_max_deg"] = m.max_angle_deg
        out["vs_untiled_matched"] = len(m.pairs)
    Path(out_json).write_text(json.dumps(out))


def measured_run(args: list[str], out_json: str) -> dict[str, Any]:
    """Run ``python -m rockar_tools.bench_discontinuities_tiled run ARGS``; its figures and the peak RSS [MB] of the
    process tree (the run and its Dask workers, sampled every ``RSS_PERIOD_S``)."""
    proc = subprocess.Popen([sys.executable, "-m", "rockar_tools.bench_discontinuities_tiled", "run", *args])
    peak = [0.0]
    done = threading.Event()

    def sample() -> None:
        root = psutil.Process(proc.pid)
        while not done.is_set():
            try:
                procs = [root, *root.children(recursive=True)]
            except psutil.NoSuchProcess:
                break
            total = 0
            for p in procs:
                with contextlib.suppress(psutil.NoSuchProcess):
                    total += p.memory_info().rss
            peak[0] = max(peak[0], total / 2**20)
            done.wait(RSS_PERIOD_S)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    rc = proc.wait()
    done.set()
    th.join()
    if rc != 0:
        raise RuntimeError(f"tiled bench run {args} failed with exit code {rc}")
    res: dict[str, Any] = json.loads(Path(out_json).read_text())
    res["peak_rss_tree_mb"] = peak[0]
    return res


AIMS = {
    "total_100m_s": "≤ 600",
    "peak_rss_100m_mb": "≤ 4000",
    "tiled_vs_untiled_max_deg": "≤ 0.5",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The bench's tiled options."""
    parser.add_argument(
        "--corridor-sizes",
        default="20000000,100000000",
        help="target point counts of the tiled corridor cases (comma-separated; 'none' to skip them)",
    )
    parser.add_argument("--workers", type=int, help="Dask workers of the tiled runs (default: all cores)")
    parser.add_argument(
        "--no-tiled", action="store_true", help="skip every tiled case (the tiled vs untiled check and the corridor)"
    )


def _sizes(text: str) -> list[int]:
    if text.strip().lower() in ("", "none", "0"):
        return []
    return [int(float(v)) for v in text.split(",")]


def tiled_cases(args: argparse.Namespace, site_dir: str, untiled: dict[str, Any], in_child: Any) -> dict[str, Any]:
    """The tiled vs untiled check on the site of ``site_dir`` (its untiled figures ``untiled``), then the corridor
    cases built from that site as their cliff; returns the JSON keys."""
    from rock_susceptibility.discontinuities.evaluate import match_sets

    d = Path(site_dir)
    (d / "untiled.json").write_text(json.dumps({"sets": untiled["sets"]}))
    truth = [tuple(t) for t in json.loads((d / "truth.json").read_text())]
    wk = ["--workers", str(args.workers)] if args.workers else []
    out: dict[str, Any] = {}
    las = str(d / "site.las")
    in_child(write_corridor, str(d / "xyz.npy"), las, 1)
    res = measured_run(
        [las, str(d / "t.json"), "--tile-m", str(COMPARE_TILE_M), "--untiled-json", str(d / "untiled.json"), *wk],
        str(d / "t.json"),
    )
    Path(las).unlink()
    n_site = untiled["points"]
    print(
        f"tiled ({COMPARE_TILE_M:g} m tiles, {res['info']['tiles']} tiles) vs untiled on the {n_site:,}-point site: "
        f"max set angle {res['vs_untiled_max_deg']:.3f}° ({res['vs_untiled_matched']}/{len(untiled['sets'])} matched); "
        f"dominant planes tiled {res['dominant_planes']} / untiled {untiled['dominant_planes']}, planes "
        f"{res['planes']} / {untiled['planes']} ({res['info']['planes_cut_by_border']} merged across borders); "
        f"tiled {res['total_s']:.1f} s, peak RSS (tree) {res['peak_rss_tree_mb']:.0f} MB",
        flush=True,
    )
    out["tiled_vs_untiled_max_deg"] = res["vs_untiled_max_deg"]
    out["tiled_vs_untiled_sets_matched"] = res["vs_untiled_matched"]
    out["dominant_planes_5m_tiled"] = res["dominant_planes"]
    out["dominant_planes_5m_untiled"] = untiled["dominant_planes"]
    out["tiled_5m_s"] = res["total_s"]
    per_m = {"untiled_5m": untiled["total_s"] / (n_site / 1e6), "tiled_5m": res["total_s"] / (n_site / 1e6)}
    for target in _sizes(args.corridor_sizes):
        las = str(d / "corridor.las")
        gen = in_child(write_corridor, str(d / "xyz.npy"), las, target)
        print(
            f"corridor for {target:,} points: {gen['cliffs']} cliffs, {gen['points']:,} points "
            f"(written in {gen['write_s']:.1f} s)",
            flush=True,
        )
        try:
            res = measured_run([las, str(d / "c.json"), "--tile-m", str(CORRIDOR_TILE_M), *wk], str(d / "c.json"))
        finally:
            Path(las).unlink(missing_ok=True)
        m = match_sets(res["sets"], truth)
        key = f"{round(target / 1e6)}m"
        if key in ("1m", "5m"):  # the untiled keys of those sizes stay the untiled runs'
            key = f"corridor_{key}"
        per_m[key] = res["total_s"] / (gen["points"] / 1e6)
        stages = ", ".join(f"{k} {v:.1f}" for k, v in res["stages_s"].items())
        info = res["info"]
        print(
            f"  tiled total {res['total_s']:.1f} s ({stages}); {info['tiles']} tiles of {CORRIDOR_TILE_M:g} m, "
            f"{info['analysed_points']:,} analysed points, set sample {info['set_sample_points']:,}; peak RSS (tree) "
            f"{res['peak_rss_tree_mb']:.0f} MB; sets {len(m.pairs)}/{len(truth)} found, max error "
            f"{m.max_angle_deg:.2f}°; {res['planes']} planes ({res['dominant_planes']} dominant, "
            f"{info['planes_cut_by_border']} merged across borders)",
            flush=True,
        )
        out[f"total_{key}_s"] = res["total_s"]
        out[f"peak_rss_{key}_mb"] = res["peak_rss_tree_mb"]
        out[f"max_orientation_error_{key}_deg"] = m.max_angle_deg
        out[f"sets_found_{key}"] = len(m.pairs)
    out.update({f"s_per_mpoint_{k}": v for k, v in per_m.items()})
    print("  s per million points: " + ", ".join(f"{k} {v:.2f}" for k, v in per_m.items()), flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rockar_tools.bench_discontinuities_tiled")
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="one tiled run (used by the bench)")
    r.add_argument("las")
    r.add_argument("out_json")
    r.add_argument("--tile-m", type=float, required=True)
    r.add_argument("--workers", type=int)
    r.add_argument("--untiled-json")
    a = ap.parse_args(argv)
    run_case(a.las, a.out_json, a.tile_m, a.workers, a.untiled_json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
