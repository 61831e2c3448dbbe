"""``rockar prepare discontinuities CLOUD [--config YAML] --out DIR``: joint sets and structural planes (paper §2.2).

Reads a PLY / LAS / LAZ / XYZ cloud, runs the DSE pipeline
(:func:`rock_susceptibility.discontinuities.run_pipeline`) and writes ``joint_sets.json``,
``segmented_cloud.ply``, ``stereonet.png``, ``segmented_3d.png`` and ``report.md`` to DIR.  Defaults are in
``config/discontinuities.yaml``; command-line options override the YAML.  ``--tile-m SIZE`` streams a LAS/LAZ
survey in tiles on Dask instead (:mod:`rockar_tools.cli_discontinuities_tiled`, docs/corridor.md).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tqdm import tqdm

from rock_geometry.errors import RockARError
from rock_susceptibility.cloud_io import read_cloud
from rock_susceptibility.discontinuities.outputs import summary_table, write_outputs
from rock_susceptibility.discontinuities.pipeline import STAGES, DiscontinuityConfig, run_pipeline
from rockar_tools import cli_discontinuities_tiled as cli_tiled
from rockar_tools.cli_checks import check_out_dir, check_positive, parse_orientation

DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "config" / "discontinuities.yaml"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("cloud", help="point cloud: .ply, .las, .laz, .xyz, .txt, .csv")
    parser.add_argument("--config", metavar="YAML", help=f"parameters (default {DEFAULT_CONFIG.name} in the package)")
    parser.add_argument("--out", metavar="DIR", required=True, help="output directory")
    parser.add_argument("--columns", help="text clouds: comma-separated column names, e.g. x,y,z,red,green,blue")
    parser.add_argument("--subsample", type=float, metavar="M", help="minimum point distance [m] (overrides YAML)")
    parser.add_argument("--n-sets", type=int, help="semi-automatic: exactly this many sets")
    parser.add_argument(
        "--seed-set",
        action="append",
        metavar="DIP/DIPDIR",
        help="semi-automatic: approximate set orientation, e.g. 80/120 (repeat per set)",
    )
    parser.add_argument("--equal-angle", action="store_true", help="equal-angle stereonet instead of equal-area")
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    cli_tiled.add_arguments(parser)


def load_config(path: str | None) -> DiscontinuityConfig:
    """The config file ``path``, else the packaged defaults file, else the code defaults."""
    if path:
        return DiscontinuityConfig.from_yaml(path)
    if DEFAULT_CONFIG.is_file():
        return DiscontinuityConfig.from_yaml(DEFAULT_CONFIG)
    return DiscontinuityConfig()


def run(args: argparse.Namespace) -> int:

    try:
        cfg = load_config(args.config)
        if args.subsample is not None:
            cfg.subsample_m = args.subsample
        if args.n_sets is not None:
            cfg.n_sets = args.n_sets
        check_positive(args.subsample, "--subsample")
        if args.seed_set:
            cfg.seeds = [parse_orientation(s) for s in args.seed_set]
        cfg.validate("command line")
        check_out_dir(args.out)
        if cli_tiled.wants_tiled(args):
            return cli_tiled.run_tiled_cli(args, cfg)
        names = ["read"] + list(STAGES) + ["outputs"]
        with tqdm(total=len(names), desc="read", unit="stage", file=sys.stderr) as bar:
            columns = [c.strip() for c in args.columns.split(",")] if args.columns else None
            cloud = read_cloud(args.cloud, columns=columns)
            bar.update(1)

            def progress(stage: str) -> None:
                i = names.index(stage)
                bar.set_description(names[i + 1] if i + 1 < len(names) else stage)
                bar.update(1)

            bar.set_description(names[1])
            result = run_pipeline(cloud, cfg, progress=progress)
            paths = write_outputs(result, args.out, figures=not args.no_figures, equal_angle=args.equal_angle)
            bar.update(1)
    except RockARError as exc:
        print(f"rockar prepare discontinuities: {exc}", file=sys.stderr)
        return 2
    print(
        f"\n{len(result.cloud)} points, {int(result.local.coplanar.sum())} coplanar, "
        f"{len(result.joint_sets)} joint sets, {len(result.planes)} planes "
        f"({sum(p.dominant for p in result.planes)} dominant)\n"
    )
    print(summary_table(result))
    print()
    if result.rejected_sets:
        print(
            f"{len(result.rejected_sets)} pole density peak(s) not taken as joint sets (see rejected_sets in "
            "joint_sets.json; lower set_min_effective_planes / set_min_parallel_share to keep them):"
        )
        for x in result.rejected_sets:
            print(
                f"  {x['dip_deg']:5.1f} / {x['dip_direction_deg']:5.1f}  share {100 * x['share']:4.1f} %  {x['reason']}"
            )
        print()
    for name, p in paths.items():
        print(f"  {name:<16} {p}")
    return 0
