"""The tiled mode of ``rockar prepare discontinuities`` (``--tile-m SIZE``): a LAS/LAZ survey streamed in tiles
on a Dask cluster (:mod:`rock_susceptibility.discontinuities.tiled`, docs/corridor.md).

Writes ``joint_sets.json``, ``joint_sets.csv`` and ``planes.csv`` to ``--out`` (no per-point outputs or figures).
"""

from __future__ import annotations

import argparse
import math
import sys

from rock_geometry.errors import ConfigError, RockARError
from rock_susceptibility.discontinuities.outputs import summary_table
from rock_susceptibility.discontinuities.pipeline import DiscontinuityConfig
from rock_susceptibility.discontinuities.tiled import (
    DEFAULT_CHUNK_POINTS,
    DEFAULT_OVERLAP_M,
    check_tiling,
    close_client,
    make_client,
    run_tiled,
    write_tiled_outputs,
)

_TILED_ONLY = ("overlap_m", "scheduler", "workers", "work_dir", "chunk_points")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("tiled mode (corridor-scale LAS/LAZ surveys, docs/corridor.md)")
    g.add_argument("--tile-m", type=float, metavar="SIZE", help="tile the survey in SIZE x SIZE m XY tiles on Dask")
    g.add_argument("--overlap-m", type=float, metavar="M", help=f"tile margin [m] (default {DEFAULT_OVERLAP_M:g})")
    g.add_argument("--scheduler", metavar="ADDR", help="a running Dask scheduler, e.g. tcp://10.0.0.5:8786")
    g.add_argument("--workers", type=int, metavar="N", help="local Dask workers (default: all cores)")
    g.add_argument("--memory-limit", default="auto", help="memory per local worker, e.g. 2GB (default: RAM / N)")
    g.add_argument(
        "--work-dir", metavar="DIR", help="spill the tiles here (shared by every worker; default a temporary dir)"
    )
    g.add_argument(
        "--chunk-points", type=int, metavar="N", help=f"points read per chunk (default {DEFAULT_CHUNK_POINTS})"
    )


def wants_tiled(args: argparse.Namespace) -> bool:
    """Tiled mode asked for; tiled-only options without ``--tile-m`` are an error naming them."""
    if args.tile_m is not None:
        return True
    given = [f"--{k.replace('_', '-')}" for k in _TILED_ONLY if getattr(args, k, None) is not None]
    if given:
        raise ConfigError(f"{', '.join(given)} only apply to the tiled mode; add --tile-m SIZE (e.g. --tile-m 25)")
    return False


def run_tiled_cli(args: argparse.Namespace, cfg: DiscontinuityConfig) -> int:
    """Run the tiled stage and print its summary; exit code 2 on bad input."""
    try:
        overlap = DEFAULT_OVERLAP_M if args.overlap_m is None else args.overlap_m
        check_tiling(args.tile_m, overlap)
        if args.workers is not None and args.scheduler:
            raise ConfigError("--workers applies to the local cluster; size a remote one with its dask-worker hosts")
        if args.chunk_points is not None and args.chunk_points < 1:
            raise ConfigError(f"--chunk-points {args.chunk_points}: must be >= 1")
        if args.columns:
            raise ConfigError("--columns is for text clouds; the tiled mode reads LAS/LAZ")
        client = make_client(args.scheduler, args.workers, args.memory_limit)
        try:
            res = run_tiled(
                args.cloud,
                cfg,
                tile_m=args.tile_m,
                overlap_m=overlap,
                client=client,
                work_dir=args.work_dir,
                chunk_points=args.chunk_points or DEFAULT_CHUNK_POINTS,
            )
        finally:
            close_client(client, close_cluster=not args.scheduler)
        paths = write_tiled_outputs(res, args.out)
    except RockARError as exc:
        print(f"rockar prepare discontinuities: {exc}", file=sys.stderr)
        return 2
    info = res.info
    r = res.result
    print(
        f"\n{info['points']} points in {info['tiles']} tiles of {info['tile_m']:g} m "
        f"({info['overlap_m']:g} m overlap), "
        f"{info['analysed_points']} analysed, {len(r.joint_sets)} joint sets, {len(r.planes)} planes "
        f"({sum(p.dominant for p in r.planes)} dominant, {info['planes_cut_by_border']} merged across tile borders)"
    )
    if info["tiles_skipped"]:
        print(f"{len(info['tiles_skipped'])} tile(s) skipped (see tiled.tiles_skipped in joint_sets.json)")
    print(f"stages [s]: {', '.join(f'{k} {v:.1f}' for k, v in r.timings_s.items() if math.isfinite(v))}\n")
    print(summary_table(r))
    print()
    for name, p in paths.items():
        print(f"  {name:<16} {p}")
    return 0
