"""The ``rockar`` command: one entry point for launch, prepare, record, play, eval, bench, demo.

Subcommands are listed in :data:`COMMANDS` with their help text and the module
that implements them, so ``rockar --help`` documents everything without
importing heavy libraries.  A leaf module provides::

    def add_arguments(parser: argparse.ArgumentParser) -> None: ...
    def run(args: argparse.Namespace) -> int: ...

Every command runs with the ROS environment the wheels need
(:func:`rock_msgs_py.rosenv.apply`): ``AMENT_PREFIX_PATH`` and the Fast DDS
profile.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import Union

Leaf = tuple[str, str]  # (module, help)
Tree = dict[str, Union["Tree", Leaf]]

COMMANDS: Tree = {
    "launch": ("rock_tracking.launcher", "start the nodes of a graph file, each as its own process"),
    "prepare": {
        "discontinuities": (
            "rockar_tools.cli_discontinuities",
            "joint sets and structural planes from a point cloud (paper §2.2)",
        ),
        "susceptibility": (
            "rockar_tools.cli_susceptibility",
            "kinematic planar / wedge / toppling susceptibility maps (paper §2.5)",
        ),
        "template": ("rockar_tools.cli_template", "VGSI search and Pro-SP / CENTER / ALL template (paper §2.4)"),
        "all": ("rockar_tools.cli_prepare_all", "discontinuities → susceptibility → template from one config"),
    },
    "sim": (
        "rock_sim.cli",
        "synthetic sites (site, dfn), UAV surveys of them (survey) and recorded field sessions (session)",
    ),
    "record": ("rockar_tools.cli_bag_record", "record topics to a rosbag2-compatible MCAP bag"),
    "play": ("rockar_tools.cli_bag_play", "replay a bag with its recorded timing and QoS"),
    "bag": {
        "info": ("rockar_tools.cli_bag_info", "summarise a bag: topics, types, counts, duration"),
        "repair": ("rockar_tools.cli_bag_repair", "make a bag cut short (SIGKILL, power loss) readable again"),
    },
    "template": {
        "export-cao": ("rockar_tools.cli_cao", "export a template to ViSP's .cao format"),
        "import-cao": ("rockar_tools.cli_cao_import", "import a ViSP .cao model as a template"),
    },
    "eval": {
        "tracker": ("rockar_tools.eval_tracker", "run the edge tracker on a bag against ground truth"),
        "vio": ("rockar_tools.eval_vio", "evaluate the VIO fallback on look-away bags"),
    },
    "calibrate": {
        "camera": ("rockar_tools.cli_calib_camera", "camera intrinsics (plumb_bob) from ChArUco / checkerboard views"),
        "board": ("rockar_tools.cli_calib_board", "print the calibration board as a PDF at its true size"),
        "camera-imu": ("rockar_tools.cli_calib_camera_imu", "camera-IMU rotation, time offset, lever arm from a bag"),
        "imu-noise": ("rockar_tools.cli_calib_imu_noise", "IMU noise densities (Allan variance) from a static bag"),
    },
    "overlay-video": ("rockar_tools.overlay_video", "render a recorded session's AR overlay to MP4"),
    "bench": {
        "msgs": ("rockar_tools.bench_msgs", "message conversions and DDS image transport"),
        "sensors": ("rockar_tools.bench_sensors", "renderer, recorder throughput, replay timing"),
        "discontinuities": ("rockar_tools.bench_discontinuities", "DSE pipeline at 1 M / 5 M points"),
        "kinematics": ("rockar_tools.bench_kinematics", "kinematic tests at 1 M / 5 M points"),
        "template": ("rockar_tools.bench_template", "VGSI sweep and Pro-SP build"),
        "tracker": ("rockar_tools.bench_tracker", "edge tracker time per frame and accuracy"),
        "vio": ("rockar_tools.bench_vio", "VIO fallback time per frame and drift"),
        "overlay": ("rockar_tools.bench_overlay", "overlay rendering time for 1 M / 5 M point layers"),
        "system": ("rockar_tools.bench_system", "the full graph on replay: latency, drops, CPU, RSS"),
        "view": ("rockar_tools.bench_view", "the field view in headless Chromium on replay: fps, latency, CPU"),
        "calibration": ("rockar_tools.bench_calib", "calibration accuracy on synthetic data with known truth"),
        "soak": ("rockar_tools.bench_soak", "the full graph for N minutes with nodes killed: recovery, RSS, bag loss"),
        "fuzz": ("rockar_tools.bench_fuzz", "malformed messages over DDS into every subscribing node: crash, RSS"),
        "chain": (
            "rockar_tools.bench_chain",
            "survey -> prepare all -> tracking -> overlay on the DFN truth (issue 29)",
        ),
        "table": ("rockar_tools.bench_table", "regenerate docs/bench/*.md and the index from the bench JSONs"),
    },
    "notes": {
        "export": (
            "rockar_tools.cli_notes",
            "field notes as GeoJSON (WGS84, with the survey CRS) or CSV (slope frame)",
        ),
    },
    "view": ("rockar_tools.cli_view", "open the field view (the tablet's AR screen) or print its URL"),
    "demo": ("rockar_tools.demo", "the whole field session on the committed sample data, with a report"),
    "params": ("rock_msgs_py.params", "check / regenerate the node parameter YAMLs and docs/PARAMETERS.md"),
    "security": ("rock_tracking.security", "DDS exposure: the effective Fast DDS profile and a graph's real sockets"),
    "test": ("rockar_tools.testcmd", "run lint, type checks and the test suite"),
}


def _build(parser: argparse.ArgumentParser, tree: Tree, argv: list[str], depth: int) -> None:
    sub = parser.add_subparsers(dest=f"cmd{depth}", metavar="COMMAND")
    sub.required = True
    chosen = argv[depth] if len(argv) > depth else None
    for name, node in tree.items():
        if isinstance(node, dict):
            helps = ", ".join(node)
            p = sub.add_parser(name, help=f"{{{helps}}}", description=f"rockar {name}: {helps}")
            if name == chosen:
                _build(p, node, argv, depth + 1)
        else:
            module, helptext = node
            p = sub.add_parser(name, help=helptext, description=helptext)
            if name == chosen:
                try:
                    mod = importlib.import_module(module)
                except ModuleNotFoundError as exc:
                    if exc.name and module.startswith(exc.name):
                        p.set_defaults(_missing=module)
                        continue
                    raise
                mod.add_arguments(p)
                p.set_defaults(_run=mod.run)


def make_parser(argv: list[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rockar",
        description="RockAR: live field AR of rock discontinuities and rockfall susceptibility (ROS 2 Jazzy).",
    )
    _build(parser, COMMANDS, [a for a in argv if not a.startswith("-")], 0)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    from rock_msgs_py import rosenv

    rosenv.apply()
    parser = make_parser(argv)
    args = parser.parse_args(argv)
    missing = getattr(args, "_missing", None)
    if missing:
        print(f"rockar: this subcommand is not part of this build yet (module {missing} is missing)", file=sys.stderr)
        return 2
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
