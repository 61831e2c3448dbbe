"""``rockar test``: ruff (check, format), import contracts (lint-imports), mypy, then pytest.

This is the README's test command and what CI runs. Extra arguments go to
pytest (``rockar test -- -k launcher``); ``--runslow`` includes tests marked slow.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
import tomllib
from pathlib import Path

from rock_msgs_py import rosenv

REPO = Path(__file__).resolve().parents[4]

#: Modules that must type-check (with the repository's default, lax settings), besides the strict packages.
MYPY_TARGETS = [
    "ros_ws/src/rock_msgs_py/rock_msgs_py/contract.py",
    "ros_ws/src/rock_geometry/rock_geometry/errors.py",
    "ros_ws/src/rock_msgs_py/rock_msgs_py/rosenv.py",
    "ros_ws/src/rock_geometry/rock_geometry/camera.py",
    "ros_ws/src/rock_geometry/rock_geometry/pose.py",
    "ros_ws/src/rock_msgs_py/rock_msgs_py/image.py",
    "ros_ws/src/rock_msgs_py/rock_msgs_py/pointcloud.py",
    "ros_ws/src/rock_geometry/rock_geometry/threads.py",
    "ros_ws/src/rock_susceptibility/rock_susceptibility/orientation.py",
    "ros_ws/src/rock_tracking/rock_tracking/launcher.py",
    "ros_ws/src/rock_susceptibility/rock_susceptibility/geo_export.py",
    "ros_ws/src/rock_tracking/rock_tracking/video.py",
    "ros_ws/src/rock_tracking/rock_tracking/foxglove",
    "ros_ws/src/rock_tracking/rock_tracking/tf_frames.py",
    "ros_ws/src/rock_tracking/rock_tracking/launch_yaml.py",
    "ros_ws/src/rock_tracking/rock_tracking/ingest/camera_info_url.py",
    "ros_ws/src/rock_msgs_py/rock_msgs_py/view_msgs.py",
    "ros_ws/src/rock_tracking/rock_tracking/view/query.py",
    "ros_ws/src/rock_tracking/rock_tracking/view/notes.py",
    "ros_ws/src/rock_tracking/rock_tracking/view/guide.py",
    "ros_ws/src/rockar_tools/rockar_tools/cli_notes.py",
    "ros_ws/src/rock_tracking/rock_tracking/view/server.py",
    "ros_ws/src/rock_tracking/rock_tracking/view/protocol.py",
    "ros_ws/src/rock_tracking/rock_tracking/overlay/annotations.py",
    "ros_ws/src/rock_tracking/rock_tracking/vio/calibration.py",
    "ros_ws/src/rock_tracking/rock_tracking/calib/camera.py",
    "ros_ws/src/rock_tracking/rock_tracking/calib/camera_imu.py",
    "ros_ws/src/rock_tracking/rock_tracking/calib/imu_noise.py",
    "ros_ws/src/rock_tracking/rock_tracking/bag/mcapscan.py",
    "ros_ws/src/rock_tracking/rock_tracking/security.py",
    "ros_ws/src/rockar_tools/rockar_tools/cli_checks.py",
]


def strict_packages(pyproject: Path = REPO / "pyproject.toml") -> list[str]:
    """Source directories of the packages pyproject.toml makes mypy-strict (``module = ["pkg.area.*"]``).

    A strict override is one with ``disallow_untyped_defs = true`` (it lists all the ``--strict`` flags).
    """
    cfg = tomllib.loads(pyproject.read_text())
    dirs = []
    for block in cfg.get("tool", {}).get("mypy", {}).get("overrides", []):
        if not block.get("disallow_untyped_defs"):
            continue
        modules = block["module"] if isinstance(block["module"], list) else [block["module"]]
        for module in modules:
            parts = module.removesuffix(".*").split(".")
            dirs.append("/".join(["ros_ws/src", parts[0], *parts]))
    return dirs


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--no-lint", action="store_true", help="skip ruff and mypy")
    parser.add_argument("--runslow", action="store_true", help="also run tests marked slow")
    parser.add_argument("pytest_args", nargs=argparse.REMAINDER, help="arguments passed to pytest (after --)")


def _step(name: str, cmd: list[str]) -> int:
    print(f"\n== {name}: {' '.join(cmd)}", flush=True)
    t0 = time.monotonic()
    code = subprocess.call(cmd, cwd=REPO)
    print(f"== {name}: {'ok' if code == 0 else f'FAILED (exit {code})'} in {time.monotonic() - t0:.1f} s", flush=True)
    return code


def run(args: argparse.Namespace) -> int:
    py = sys.executable
    if not args.no_lint:
        if _step("ruff", [py, "-m", "ruff", "check", "."]):
            return 1
        if _step("ruff format", [py, "-m", "ruff", "format", "--check", "."]):
            return 1
        if _step("import contracts", [str(Path(py).with_name("lint-imports")), "--no-cache"]):
            return 1
        strict = strict_packages()
        targets = [t for t in MYPY_TARGETS if (REPO / t).exists() and not any(t.startswith(d) for d in strict)]
        if _step("mypy", [py, "-m", "mypy", "--no-error-summary", *strict, *targets]):
            return 1
    extra = [a for a in args.pytest_args if a != "--"]
    # the 25 slowest tests go to the log: the suite has a 20-minute budget on 2 cores
    cmd = [py, "-m", "pytest", "-p", "no:dash", "--durations=25", *(["--runslow"] if args.runslow else []), *extra]
    shm_before = rosenv.shm_names()
    code = _step("pytest", cmd)
    # the test process maps the Fast DDS port files of its probes until it exits: remove those it left
    # (not the files of the last seconds: another ROS 2 program on this machine may be creating them)
    left = rosenv.remove_orphans_since(shm_before, min_age_s=5.0)
    if left:
        print(f"removed {len(left)} unused Fast DDS file(s) the test run left in /dev/shm", flush=True)
    if code == 5:
        print("pytest collected no tests: that is a failure here", file=sys.stderr)
    return code
