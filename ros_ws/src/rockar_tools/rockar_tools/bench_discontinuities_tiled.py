"""The tiled cases of ``rockar bench discontinuities`` (issue 28 §3): a synthetic multi-cliff corridor of 20 M and
100 M points, and the tiled vs untiled comparison on the 5 M site.

The corridor is ``k`` copies of one DFN cliff (:func:`rock_sim.dfn.generate_dfn_site`, the bench's 5 M-point site
of the seed), set ``CLIFF_GAP_M`` apart along x (the cliff's strike), written cliff by cliff to an uncompressed LAS
file (1 mm scale): the survey never exists as one array.  Every cliff carries the same joint sets, so the
detected sets are scored against that site's realised set orientations.

Each tiled run is a fresh ``python -m rockar_tools.bench_discontinuities_tiled run ...`` process (its own local
Dask cluster); the bench samples the resident memory of that process and all its children (the Dask workers)
every ``RSS_PERIOD_S`` with psutil and reports the peak of the sum.

The tiled kinematic stage (``--kinematics-sizes``, default the 100 M corridor): after the corridor's discontinuity
run, ``python -m rockar_tools.bench_discontinuities_tiled kin ...`` runs ``rockar prepare susceptibility``'s tiled
mode (:func:`rockar_tools.cli_susceptibility_tiled.run_tiled_susceptibility`) on the same LAS with the joint sets
that run found, same tiles and workers, at the ``--kinematics-subsample-m`` min-distance subsample (default 2 cm,
the discontinuity stage's own; every point of a 0.43 cm corridor would take about 30 CPU-minutes per 100 M):
``kinematics_100m_s`` (wall time, writing every output included), ``peak_rss_kinematics_100m_mb`` (process tree)
and ``kinematics_points_100m`` (points analysed) and ``kinematics_tile_cpu_100m_s`` (CPU time of the per-tile tasks,
summed: it survives the machine's load).  ``--no-compare`` skips the tiled vs untiled check on the site,
``--keep-from JSON`` carries the tiled keys this run did not measure over from an earlier run (listed in
``tiled_keys_kept_from``), so the corridor cases alone can be re-measured within a locked run.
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


def run_case(
    las_path: str,
    out_json: str,
    tile_m: float,
    workers: int | None,
    untiled_json: str | None,
    out_dir: str | None = None,
) -> None:
    """One tiled run (in this process, with its own local cluster); writes its figures to ``out_json`` and, with
    ``out_dir``, the stage's outputs (``joint_sets.json``, ...) there."""
    from rock_susceptibility.discontinuities.evaluate import match_sets
    from rock_susceptibility.discontinuities.pipeline import DiscontinuityConfig
    from rock_susceptibility.discontinuities.tiled import close_client, make_client, run_tiled, write_tiled_outputs

    t0 = time.perf_counter()
    client = make_client(workers=workers)
    try:
        res = run_tiled(las_path, DiscontinuityConfig(), tile_m=tile_m, client=client, progress=False)
    finally:
        close_client(client)
    total = time.perf_counter() - t0
    if out_dir:
        write_tiled_outputs(res, out_dir)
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


def run_kin_case(
    las_path: str, joint_sets: str, out_json: str, tile_m: float, workers: int | None, subsample_m: float | None
) -> None:
    """One tiled kinematic run (in this process, its own local cluster, outputs in a temporary directory removed
    afterwards); writes its figures to ``out_json``."""
    import copy
    import tempfile

    from rock_susceptibility.discontinuities.tiled import close_client, make_client
    from rockar_tools.cli_susceptibility import DEFAULTS
    from rockar_tools.cli_susceptibility_tiled import run_tiled_susceptibility

    t0 = time.perf_counter()
    client = make_client(workers=workers)
    try:
        with tempfile.TemporaryDirectory(prefix="rockar_bench_kin_") as out:
            summary = run_tiled_susceptibility(
                las_path,
                joint_sets,
                out,
                copy.deepcopy(DEFAULTS),
                tile_m=tile_m,
                client=client,
                subsample_m=subsample_m,
                progress=False,
            )
            sizes = {f.name: f.stat().st_size for f in Path(out).iterdir() if f.is_file()}
    finally:
        close_client(client)
    st = summary["stats"]
    Path(out_json).write_text(
        json.dumps(
            {
                "total_s": time.perf_counter() - t0,
                "tiled": summary["tiled"],
                "n_points": st["n_points"],
                "feasible_area_share": {m: v["feasible_area_share"] for m, v in st["mechanisms"].items()},
                "output_mb": sum(sizes.values()) / 2**20,
            }
        )
    )


def measured_run(args: list[str], out_json: str, sub_cmd: str = "run") -> dict[str, Any]:
    """Run ``python -m rockar_tools.bench_discontinuities_tiled SUB_CMD ARGS``; its figures and the peak RSS [MB] of
    the process tree (the run and its Dask workers, sampled every ``RSS_PERIOD_S``)."""
    proc = subprocess.Popen([sys.executable, "-m", "rockar_tools.bench_discontinuities_tiled", sub_cmd, *args])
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
    "kinematics_100m_s": "reported: wall time, tiled kinematic stage on the 100 M corridor (2 cm subsample)",
    "peak_rss_kinematics_100m_mb": "reported: its peak RSS, process tree with the Dask workers; bounded by the tile",
}
#: the keys :func:`tiled_cases` writes (``--keep-from`` carries these over when a run does not measure them)
TILED_KEY_PREFIXES = (
    "tiled_",
    "dominant_planes_5m_",
    "total_",
    "peak_rss_",
    "max_orientation_error_",
    "sets_found_",
    "s_per_mpoint_",
    "kinematics_",
)
UNTILED_KEYS = ("total_1m_s", "total_5m_s", "peak_rss_5m_mb", "max_orientation_error_deg", "sets_found", "sets_true")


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
    parser.add_argument("--no-compare", action="store_true", help="skip the tiled vs untiled check on the site")
    parser.add_argument(
        "--kinematics-sizes",
        default="100000000",
        help="corridor sizes that also run the tiled kinematic stage (comma-separated; 'none' to skip)",
    )
    parser.add_argument(
        "--kinematics-subsample-m",
        type=float,
        default=0.02,
        help="min-distance subsample [m] of the kinematic corridor runs (0: every point)",
    )
    parser.add_argument(
        "--kinematics-only",
        action="store_true",
        help="corridors: only the tiled kinematic stage, with the site's untiled set orientations (timing and memory "
        "do not depend on the set values); skips the corridors' discontinuity runs",
    )
    parser.add_argument(
        "--keep-from",
        metavar="JSON",
        help="carry the tiled keys this run does not measure over from this earlier bench JSON",
    )


def _sizes(text: str) -> list[int]:
    if text.strip().lower() in ("", "none", "0"):
        return []
    return [int(float(v)) for v in text.split(",")]


def tiled_cases(args: argparse.Namespace, site_dir: str, untiled: dict[str, Any], in_child: Any) -> dict[str, Any]:
    """The tiled vs untiled check on the site of ``site_dir`` (its untiled figures ``untiled``), then the corridor
    cases built from that site as their cliff; returns the JSON keys."""
    d = Path(site_dir)
    (d / "untiled.json").write_text(json.dumps({"sets": untiled["sets"]}))
    truth = [tuple(t) for t in json.loads((d / "truth.json").read_text())]
    wk = ["--workers", str(args.workers)] if args.workers else []
    out: dict[str, Any] = {}
    n_site = untiled["points"]
    per_m = {"untiled_5m": untiled["total_s"] / (n_site / 1e6)}
    if not args.no_compare:
        out.update(_compare(d, untiled, wk, in_child))
        per_m["tiled_5m"] = out["tiled_5m_s"] / (n_site / 1e6)
    kin_sizes = _sizes(args.kinematics_sizes)
    for target in _sizes(args.corridor_sizes):
        las = str(d / "corridor.las")
        gen = in_child(write_corridor, str(d / "xyz.npy"), las, target)
        print(
            f"corridor for {target:,} points: {gen['cliffs']} cliffs, {gen['points']:,} points "
            f"(written in {gen['write_s']:.1f} s)",
            flush=True,
        )
        key = f"{round(target / 1e6)}m"
        if key in ("1m", "5m"):  # the untiled keys of those sizes stay the untiled runs'
            key = f"corridor_{key}"
        try:
            if args.kinematics_only:
                sets = [
                    {"id": f"J{k + 1}", "dip_deg": a, "dip_direction_deg": b}
                    for k, (a, b) in enumerate(untiled["sets"])
                ]
                (d / "c_out").mkdir(exist_ok=True)
                (d / "c_out" / "joint_sets.json").write_text(json.dumps({"joint_sets": sets}))
            else:
                c_args = [las, str(d / "c.json"), "--tile-m", str(CORRIDOR_TILE_M), "--out-dir", str(d / "c_out"), *wk]
                res = measured_run(c_args, str(d / "c.json"))
                out.update(_corridor_keys(res, key, gen, truth, per_m))
            if target in kin_sizes or args.kinematics_only:
                out.update(_kinematics(args, d, las, key, gen, wk, per_m))
        finally:
            Path(las).unlink(missing_ok=True)
    out.update({f"s_per_mpoint_{k}": v for k, v in per_m.items()})
    print("  s per million points: " + ", ".join(f"{k} {v:.2f}" for k, v in per_m.items()), flush=True)
    if args.kinematics_only:
        out["kinematics_joint_sets"] = "the untiled 5 M site's set orientations, default spacing / persistence"
    if args.keep_from:
        out.update(_kept(args.keep_from, out, single_size=len(args.sizes.split(",")) == 1))
    return out


def _kept(path: str, measured: dict[str, Any], single_size: bool) -> dict[str, Any]:
    """The tiled keys of an earlier bench JSON that this run did not measure, and which they are.  With a single
    ``--sizes`` entry the untiled ``total_1m_s`` (which the bench then fills with that size's run) is kept too."""
    old = json.loads(Path(path).read_text())
    untiled = tuple(k for k in UNTILED_KEYS if not (single_size and k == "total_1m_s"))
    keep = {
        k: v
        for k, v in old.items()
        if k not in measured
        and k not in untiled
        and (k.startswith(TILED_KEY_PREFIXES) or k == "total_1m_s")
        and k not in ("tiled_keys_kept_from", "kinematics_joint_sets")
    }
    if keep:
        date = old.get("_meta", {}).get("date", "?")
        origin = kept_dates(old.get("tiled_keys_kept_from", ""))  # keys the earlier run had itself kept
        by_date: dict[str, list[str]] = {}
        for k in sorted(keep):
            by_date.setdefault(origin.get(k, date), []).append(k)
        keep["tiled_keys_kept_from"] = "; ".join(f"{d}: {', '.join(ks)}" for d, ks in sorted(by_date.items()))
        print(f"  kept: {keep['tiled_keys_kept_from']}", flush=True)
    return keep


def kept_dates(text: str) -> dict[str, str]:
    """{key: date of the run that measured it} from a ``tiled_keys_kept_from`` value (``DATE: k1, k2; DATE: ...``)."""
    out: dict[str, str] = {}
    for part in filter(None, (p.strip() for p in str(text).split(";"))):
        date, _, keys = part.partition(": ")
        out.update({k.strip(): date for k in keys.split(",") if k.strip()})
    return out


def _compare(d: Path, untiled: dict[str, Any], wk: list[str], in_child: Any) -> dict[str, Any]:
    """The tiled vs untiled check of the discontinuity stage on the site."""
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
    return out


def _corridor_keys(
    res: dict[str, Any], key: str, gen: dict[str, Any], truth: list[Any], per_m: dict[str, float]
) -> dict[str, Any]:
    """The keys of one corridor's discontinuity run."""
    from rock_susceptibility.discontinuities.evaluate import match_sets

    m = match_sets(res["sets"], truth)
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
    return {
        f"total_{key}_s": res["total_s"],
        f"peak_rss_{key}_mb": res["peak_rss_tree_mb"],
        f"max_orientation_error_{key}_deg": m.max_angle_deg,
        f"sets_found_{key}": len(m.pairs),
    }


def _kinematics(
    args: argparse.Namespace,
    d: Path,
    las: str,
    key: str,
    gen: dict[str, Any],
    wk: list[str],
    per_m: dict[str, float],
) -> dict[str, Any]:
    """The tiled kinematic stage on a corridor, with the joint sets of its discontinuity run."""
    sub = ["--subsample-m", str(args.kinematics_subsample_m)] if args.kinematics_subsample_m else []
    res = measured_run(
        [las, str(d / "c_out" / "joint_sets.json"), str(d / "k.json"), "--tile-m", str(CORRIDOR_TILE_M)] + sub + wk,
        str(d / "k.json"),
        sub_cmd="kin",
    )
    tl = res["tiled"]
    per_m[f"kinematics_{key}"] = res["total_s"] / (gen["points"] / 1e6)
    shares = ", ".join(f"{m} {100 * v:.1f} %" for m, v in res["feasible_area_share"].items())
    print(
        f"  tiled kinematics {res['total_s']:.1f} s ({', '.join(f'{k} {v:.1f}' for k, v in tl['timings_s'].items())}); "
        f"{tl['tiles']} tiles, {res['n_points']:,} points analysed (subsample {tl['subsample_m']} m) of "
        f"{tl['points']:,}; CPU of the tile tasks {tl['tile_cpu_s']:.1f} s; peak RSS (tree) "
        f"{res['peak_rss_tree_mb']:.0f} MB; outputs {res['output_mb']:.0f} MB; "
        f"feasible area {shares}",
        flush=True,
    )
    return {
        f"kinematics_{key}_s": res["total_s"],
        f"peak_rss_kinematics_{key}_mb": res["peak_rss_tree_mb"],
        f"kinematics_points_{key}": res["n_points"],
        f"kinematics_tile_cpu_{key}_s": tl["tile_cpu_s"],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rockar_tools.bench_discontinuities_tiled")
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="one tiled run (used by the bench)")
    r.add_argument("las")
    r.add_argument("out_json")
    r.add_argument("--tile-m", type=float, required=True)
    r.add_argument("--workers", type=int)
    r.add_argument("--untiled-json")
    r.add_argument("--out-dir")
    k = sub.add_parser("kin", help="one tiled kinematic run (used by the bench)")
    k.add_argument("las")
    k.add_argument("joint_sets")
    k.add_argument("out_json")
    k.add_argument("--tile-m", type=float, required=True)
    k.add_argument("--workers", type=int)
    k.add_argument("--subsample-m", type=float)
    a = ap.parse_args(argv)
    if a.cmd == "kin":
        run_kin_case(a.las, a.joint_sets, a.out_json, a.tile_m, a.workers, a.subsample_m)
    else:
        run_case(a.las, a.out_json, a.tile_m, a.workers, a.untiled_json, a.out_dir)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
