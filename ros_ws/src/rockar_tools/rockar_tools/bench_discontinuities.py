"""``rockar bench discontinuities --json PATH``: the DSE pipeline on synthetic sites of ~1 M and ~5 M points.

Each size runs in two fresh child processes (spawned): one generates the site with
:func:`rock_sim.dfn.generate_dfn_site` (the default DFN site of the seed) at a point spacing calibrated for
the target count (from a quick generation at 6 cm) and saves
the cloud, the other times the pipeline stages (``run_pipeline``; no figures) and reports its own peak
RSS (``resource.getrusage(RUSAGE_SELF).ru_maxrss``), so generation memory is not counted.

JSON keys (issue 4): ``total_1m_s``, ``total_5m_s``, ``peak_rss_5m_mb``, ``max_orientation_error_deg``
(largest angle between a true set's normal and its matched detected set, over both sizes), ``sets_found``
(true sets matched within 15°, the smaller of the two runs) and ``sets_true``.  The per-stage times, the
invented (unmatched) sets and the dip / dip-direction errors are printed.

Tiled cases (issue 28 §3, :mod:`rockar_tools.bench_discontinuities_tiled`): on the last size's site, the tiled
stage against the untiled run (``tiled_vs_untiled_max_deg``, the dominant plane counts of both), then corridors
of copies of that cliff (``--corridor-sizes``, default 20 M and 100 M: ``total_20m_s``, ``total_100m_s``,
``peak_rss_100m_mb`` of the whole process tree with the Dask workers).  ``--corridor-sizes none`` skips the
corridors, ``--no-tiled`` every tiled case (a quick run: ``--sizes 1000000 --no-tiled``).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from rockar_tools import bench_discontinuities_tiled as bench_tiled
from rockar_tools import benchutil

DEFAULT_SUBSAMPLE = "default (min-distance 0.02 m, only if denser)"
CALIBRATION_SPACING_M = 0.06  # a quick generation at this spacing calibrates the spacing for a target count


def _generate(seed: int, n_sets: int, target: int, out: str) -> dict[str, Any]:
    # imports in the spawned child (see _in_child): its peak RSS counts only what this stage loads
    import numpy as np

    from rock_sim.dfn import default_dfn_spec, generate_dfn_site
    from rock_sim.site import realised_set_orientations

    calib = default_dfn_spec(seed, n_sets=n_sets, point_spacing_m=CALIBRATION_SPACING_M)
    n0 = len(generate_dfn_site(calib).cloud_xyz)
    spacing = CALIBRATION_SPACING_M * (n0 / target) ** 0.5
    t0 = time.perf_counter()
    site = generate_dfn_site(default_dfn_spec(seed, n_sets=n_sets, point_spacing_m=spacing))
    np.save(Path(out) / "xyz.npy", site.cloud_xyz)
    truth = realised_set_orientations(site.ground_truth)
    (Path(out) / "truth.json").write_text(json.dumps(truth))
    return {"points": int(len(site.cloud_xyz)), "spacing_m": spacing, "generate_s": time.perf_counter() - t0}


def _analyse(out: str) -> dict[str, Any]:
    # imports in the spawned child (see _in_child): its peak RSS counts only what the pipeline loads
    import resource

    import numpy as np

    from rock_susceptibility.cloud_io import PointCloudData
    from rock_susceptibility.discontinuities.evaluate import match_sets
    from rock_susceptibility.discontinuities.pipeline import DiscontinuityConfig, run_pipeline

    xyz = np.load(Path(out) / "xyz.npy")
    truth = [tuple(t) for t in json.loads((Path(out) / "truth.json").read_text())]
    t0 = time.perf_counter()
    result = run_pipeline(PointCloudData(xyz), DiscontinuityConfig())
    total = time.perf_counter() - t0
    det = [(s.dip_deg, s.dip_direction_deg) for s in result.joint_sets]
    m = match_sets(det, truth)
    return {
        "total_s": total,
        "stages_s": result.timings_s,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "max_angle_deg": m.max_angle_deg,
        "max_dip_err_deg": float(m.dip_err_deg.max()) if len(m.dip_err_deg) else float("nan"),
        "max_dipdir_err_deg": float(m.dipdir_err_deg.max()) if len(m.dipdir_err_deg) else float("nan"),
        "found": len(m.pairs),
        "true": len(truth),
        "invented": [det[i] for i in m.invented],
        "planes": len(result.planes),
        "analysed_points": len(result.cloud),
        "sets": det,
        "dominant_planes": sum(p.dominant for p in result.planes),
    }


def _in_child(fn: Any, *args: Any) -> dict[str, Any]:
    """Run ``fn(*args)`` in a fresh spawned process (its own peak RSS, no memory carried over)."""
    with ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("spawn")) as pool:
        out: dict[str, Any] = pool.submit(fn, *args).result()
        return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    benchutil.add_json_argument(parser)
    parser.add_argument("--seed", type=int, default=0, help="site seed")
    parser.add_argument("--n-sets", type=int, default=4, help="joint sets of the DFN site (4 or 5)")
    parser.add_argument("--sizes", default="1000000,5000000", help="target point counts (comma-separated)")
    bench_tiled.add_arguments(parser)


def run(args: argparse.Namespace) -> int:
    sizes = [int(s) for s in args.sizes.split(",")]
    runs: dict[int, dict[str, Any]] = {}
    tiled: dict[str, Any] = {}
    for target in sizes:
        with tempfile.TemporaryDirectory(prefix="rockar_bench_disc_") as tmp:
            gen = _in_child(_generate, args.seed, args.n_sets, target, tmp)
            print(
                f"site for {target:,} points: {gen['points']:,} points at {gen['spacing_m']:.4f} m "
                f"(generated in {gen['generate_s']:.1f} s)",
                flush=True,
            )
            res = _in_child(_analyse, tmp)
            res.update(gen)
            runs[target] = res
            if target == sizes[-1] and not args.no_tiled:  # the tiled cases reuse the last site as their cliff
                tiled = bench_tiled.tiled_cases(args, tmp, res, _in_child)
            stages = ", ".join(f"{k} {v:.1f}" for k, v in res["stages_s"].items())
            print(
                f"  analysed {res['analysed_points']:,} points after the {DEFAULT_SUBSAMPLE} subsample; "
                f"total {res['total_s']:.1f} s ({stages}); peak RSS {res['peak_rss_mb']:.0f} MB; "
                f"sets {res['found']}/{res['true']} found, max error {res['max_angle_deg']:.2f}° "
                f"(dip {res['max_dip_err_deg']:.2f}°, dip dir {res['max_dipdir_err_deg']:.2f}°), "
                f"unmatched detected sets {[(round(a, 1), round(b, 1)) for a, b in res['invented']]}",
                flush=True,
            )
    # the keys name their size: a run of other --sizes leaves them NaN rather than mislabel another size
    one = runs.get(1_000_000, {})
    five = runs.get(5_000_000, {})
    results = {
        "total_1m_s": one.get("total_s", float("nan")),
        "total_5m_s": five.get("total_s", float("nan")),
        "peak_rss_5m_mb": five.get("peak_rss_mb", float("nan")),
        "max_orientation_error_deg": max(r["max_angle_deg"] for r in runs.values()),
        "sets_found": min(r["found"] for r in runs.values()),
        "sets_true": max(r["true"] for r in runs.values()),
        **tiled,
    }
    aims = {
        "total_1m_s": "≤ 60",
        "total_5m_s": "≤ 300",
        "peak_rss_5m_mb": "≤ 6000",
        "max_orientation_error_deg": "≤ 2",
        "sets_found": "= sets_true",
        **{k: v for k, v in bench_tiled.AIMS.items() if k in results},  # the tiled cases that ran
    }
    benchutil.report(results, args.json, "rockar bench discontinuities", aims)
    return 0
