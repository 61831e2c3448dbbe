"""The layout of docs/ARCHITECTURE.md holds: the algorithm cores load no ROS package, the import contracts pass."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

#: the algorithm cores (issue 27 §1): package or module -> they and everything below them must import no ROS
CORES = {
    "geometry": ["rock_geometry"],
    "tracker": ["rock_tracking.tracker"],
    "vio": ["rock_tracking.vio"],
    "overlay": ["rock_tracking.overlay"],
    "discontinuities": ["rock_susceptibility.discontinuities", "rock_susceptibility.cloud_io"],
    "kinematics": [
        "rock_susceptibility.orientation",
        "rock_susceptibility.kinematics",
        "rock_susceptibility.susceptibility",
        "rock_susceptibility.kin_outputs",
    ],
    "template": ["rock_susceptibility.template"],
}

# Imports every module of the given packages one at a time and reports, per module, the ROS modules that
# appeared in sys.modules with it (so the first importer is named, not only the area).
_PROBE = r"""
import importlib, json, pkgutil, sys

def ros(name):
    top = name.split(".")[0]
    return top in {"rclpy", "rpyutils", "rosidl_runtime_py", "rosidl_parser", "ament_index_python"} or top.endswith(
        ("_msgs", "_srvs", "_interfaces")
    )

found = {}

def probe(name):
    before = set(sys.modules)
    mod = importlib.import_module(name)
    new = sorted(m for m in set(sys.modules) - before if ros(m))
    if new:
        found[name] = new[:5]
    return mod

for root in sys.argv[1:]:
    mod = probe(root)
    for info in pkgutil.walk_packages(getattr(mod, "__path__", []), root + "."):
        probe(info.name)
print(json.dumps(found))
"""


@pytest.mark.parametrize("area", sorted(CORES))
def test_core_imports_no_ros(area: str) -> None:
    """Each core module, imported in a fresh interpreter, loads neither rclpy nor a ROS message package."""
    out = subprocess.run(
        [sys.executable, "-c", _PROBE, *CORES[area]], capture_output=True, text=True, timeout=300, cwd=ROOT
    )
    assert out.returncode == 0, out.stderr[-2000:]
    found = json.loads(out.stdout.strip().splitlines()[-1])
    assert not found, f"the {area} core loads ROS packages (module -> first ROS modules it pulled in): {found}"


def test_import_contracts() -> None:
    """The import-linter contracts of pyproject.toml (layers, no cycles, cores apart) are kept."""
    exe = Path(sys.executable).with_name("lint-imports")
    out = subprocess.run([str(exe), "--no-cache"], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]
