"""scripts/dev/rewrite_imports.py brings code written against the old module paths onto issue 27's layout."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("rewrite_imports", ROOT / "scripts" / "dev" / "rewrite_imports.py")
assert _spec is not None and _spec.loader is not None
rw = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(rw)

OLD = '''"""Uses :mod:`rock_tracking.sim.imu` (ros_ws/src/rock_tracking/rock_tracking/bench_vio.py)."""

from rock_msgs_py.errors import ConfigError
from rock_msgs_py.pose import invert, matrix_to_pose, se3_exp
from rock_susceptibility.sim import site as site_mod
from rock_susceptibility.sim.render import SiteRenderer
from rock_susceptibility.sim.site import default_spec, load_site
from rock_tracking import cli
from rock_tracking.sim import imu


def f(cam, stamp):
    """``python -m rock_tracking.testcmd``; patch("rock_msgs_py.camera.PinholeCamera")."""
    return cam.to_camera_info(stamp, "camera_optical"), cam.to_camera_info()
'''

NEW = '''"""Uses :mod:`rock_sim.imu` (ros_ws/src/rockar_tools/rockar_tools/bench_vio.py)."""

from rock_geometry.errors import ConfigError
from rock_geometry.pose import invert, se3_exp
from rock_msgs_py.pose_msgs import matrix_to_pose
from rock_sim import site as site_mod
from rock_susceptibility.template.render import SiteRenderer
from rock_sim.site_spec import default_spec
from rock_sim.site_io import load_site
from rockar_tools import cli
from rock_sim import imu
from rock_msgs_py.camera_msgs import camera_to_info


def f(cam, stamp):
    """``python -m rockar_tools.testcmd``; patch("rock_geometry.camera.PinholeCamera")."""
    return camera_to_info(cam, stamp, "camera_optical"), camera_to_info(cam)
'''


def test_rewrite_moves_splits_calls_and_paths() -> None:
    assert rw.rewrite(OLD, ".py") == NEW


def test_rewrite_is_idempotent() -> None:
    assert rw.rewrite(NEW, ".py") == NEW


def test_no_new_name_is_an_old_one() -> None:
    for new in rw.MOVES.values():
        assert rw.new_module(new) is None, f"{new} would be rewritten again"


def test_relative_import_of_a_moved_module_resolves_against_its_old_package(tmp_path: Path) -> None:
    path = ROOT / "ros_ws" / "src" / "rockar_tools" / "rockar_tools" / "cli_discontinuities.py"
    text = "from .cloud_io import read_cloud\nfrom .discontinuities.pipeline import run_pipeline\n"
    assert rw.rewrite(text, ".py", path) == (
        "from rock_susceptibility.cloud_io import read_cloud\n"
        "from rock_susceptibility.discontinuities.pipeline import run_pipeline\n"
    )
