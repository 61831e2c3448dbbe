"""pyproject.toml's direct dependencies, requirements.lock, package.xml and setup.py agree (issue 26 part 6)."""

from __future__ import annotations

import ast
import importlib.util
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parent.parent
SRC = ROOT / "ros_ws" / "src"
PACKAGES = ("rock_geometry", "rock_msgs_py", "rock_susceptibility", "rock_tracking", "rock_sim", "rockar_tools")
OWN = set(PACKAGES)

#: import name -> (package.xml key, pip requirement name or None for a ROS package).  The keys are rosdep keys
#: where rosdistro's rosdep/python.yaml has one; otherwise the pip name itself (docs/packaging.md says which).
DEPS: dict[str, tuple[str, str | None]] = {
    "numpy": ("python3-numpy", "numpy"),
    "scipy": ("python3-scipy", "scipy"),
    "cv2": ("python3-opencv", "opencv-python-headless"),
    "yaml": ("python3-yaml", "PyYAML"),
    "numba": ("python3-numba", "numba"),
    "threadpoolctl": ("python3-threadpoolctl", "threadpoolctl"),
    "simplejpeg": ("python3-simplejpeg-pip", "simplejpeg"),
    "matplotlib": ("python3-matplotlib", "matplotlib"),
    "mplstereonet": ("mplstereonet", "mplstereonet"),
    "laspy": ("laspy", "laspy"),
    "open3d": ("python3-open3d-pip", "open3d"),
    "trimesh": ("python3-trimesh-pip", "trimesh"),
    "embreex": ("embreex", "embreex"),  # no rosdep key
    "xatlas": ("xatlas", "xatlas"),  # no rosdep key
    "tqdm": ("python3-tqdm", "tqdm"),
    "psutil": ("python3-psutil", "psutil"),
    "imageio": ("python3-imageio", "imageio"),
    "imageio_ffmpeg": ("imageio-ffmpeg", "imageio-ffmpeg"),
    "mcap": ("mcap", "mcap"),
    "mcap_ros2": ("mcap-ros2-support", "mcap-ros2-support"),
    "rosbags": ("python3-rosbags-pip", "rosbags"),
    "foxglove": ("foxglove-sdk", "foxglove-sdk"),
    "websockets": ("python3-websockets", "websockets"),
    "aiohttp": ("python3-aiohttp", "aiohttp"),
    "pyproj": ("python3-pyproj", "pyproj"),
    "playwright": ("playwright", "playwright"),  # the demo's view screenshot and `bench view` (no rosdep key)
    "PIL": ("python3-pil", "pillow"),
}
#: runtime dependencies that are loaded without an import statement of their own
INDIRECT = {"rock_susceptibility": [("lazrs", "lazrs")]}  # laspy's LAZ backend


def _imports(package: str) -> set[str]:
    """Top-level names of every module the package's code imports (tests excluded)."""
    names: set[str] = set()
    for path in (SRC / package / package).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    return {n for n in names if n not in sys.stdlib_module_names and n not in OWN and n != "__future__"}


def _exec_depends(package: str) -> set[str]:
    root = ET.parse(SRC / package / "package.xml").getroot()
    return {e.text.strip() for e in root if e.tag in ("depend", "exec_depend") and e.text}


def _install_requires(package: str) -> set[str]:
    tree = ast.parse((SRC / package / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == "install_requires":
            return {canonicalize_name(Requirement(ast.literal_eval(e)).name) for e in node.value.elts}  # type: ignore[attr-defined]
    raise AssertionError(f"{package}/setup.py has no install_requires")


def _direct() -> dict[str, Requirement]:
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import freeze_lock
    finally:
        sys.path.pop(0)
    return {canonicalize_name(r.name): r for r in freeze_lock.direct_requirements()}


def _lock() -> dict[str, str]:
    pins = {}
    for line in (ROOT / "requirements.lock").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            name, _, version = line.partition("==")
            assert version, f"requirements.lock: {line!r} is not pinned with =="
            pins[canonicalize_name(name)] = version.strip()
    return pins


def test_every_direct_dependency_is_pinned_within_its_range() -> None:
    lock = _lock()
    for name, req in _direct().items():
        assert name in lock, f"{req} (pyproject.toml [tool.rockar]) is not pinned in requirements.lock"
        assert req.specifier.contains(lock[name], prereleases=True), (
            f"requirements.lock pins {name}=={lock[name]}, outside pyproject.toml's {req}"
        )


def test_lock_is_what_pyproject_generates() -> None:
    """The lock is the closure of the direct list (scripts/freeze_lock.py --check against this venv)."""
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import freeze_lock
    finally:
        sys.path.pop(0)
    want = freeze_lock.render(freeze_lock.closure(freeze_lock.direct_requirements()))
    have = (ROOT / "requirements.lock").read_text()
    extra = set(have.splitlines()) - set(want.splitlines())
    missing = set(want.splitlines()) - set(have.splitlines())
    assert not extra and not missing, (
        f"requirements.lock differs from the closure of pyproject.toml's [tool.rockar] lists: "
        f"pinned but not needed {sorted(extra)}, needed but not pinned {sorted(missing)}; "
        "add direct dependencies to pyproject.toml and run .venv/bin/python scripts/freeze_lock.py"
    )


@pytest.mark.parametrize("package", PACKAGES)
def test_package_declares_what_it_imports(package: str) -> None:
    """package.xml (rosdep) and setup.py (pip) name every third-party module the package's code imports."""
    declared = _exec_depends(package)
    requires = _install_requires(package)
    direct = _direct()
    for name in sorted(_imports(package)):
        if name in DEPS:
            key, pip = DEPS[name]
        else:  # a ROS package (message package, rclpy, ament_index_python, rosidl_adapter)
            assert importlib.util.find_spec(name) is not None, f"{package} imports {name}, which is not installed"
            key, pip = name, None
        assert key in declared, f"{package} imports {name}; declare <exec_depend>{key}</exec_depend> in package.xml"
        if pip is not None:
            assert canonicalize_name(pip) in requires, f"{package} imports {name}; add {pip!r} to install_requires"
            assert canonicalize_name(pip) in direct, f"{package} imports {name}; list {pip} in pyproject.toml"
    for key, pip in INDIRECT.get(package, []):
        assert key in declared, f"{package} needs {pip}: declare <exec_depend>{key}</exec_depend> in package.xml"
