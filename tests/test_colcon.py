"""The workspace builds with colcon (for people who use it) and installs the ament_python layout."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ["rock_geometry", "rock_msgs_py", "rock_susceptibility", "rock_tracking", "rock_sim", "rockar_tools"]


def test_colcon_build_installs_every_package(tmp_path: Path) -> None:
    colcon = Path(sys.prefix) / "bin" / "colcon"
    if not colcon.exists():
        pytest.fail(f"colcon is missing from {sys.prefix}: it is pinned in requirements.lock")
    env = dict(os.environ, PATH=f"{Path(sys.prefix) / 'bin'}{os.pathsep}{os.environ.get('PATH', '')}")
    res = subprocess.run(
        [
            str(colcon),
            "--log-base",
            str(tmp_path / "log"),
            "build",
            "--base-paths",
            str(REPO / "ros_ws" / "src"),
            "--build-base",
            str(tmp_path / "build"),
            "--install-base",
            str(tmp_path / "install"),
            "--packages-skip",
            "tf2_msgs",  # the bootstrap builds the interface package (tests/test_tf2_msgs.py)
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
        check=False,
    )
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert f"{len(PACKAGES)} packages finished" in res.stdout
    install = tmp_path / "install"
    for pkg in PACKAGES:
        share = install / pkg / "share"
        assert (share / "ament_index" / "resource_index" / "packages" / pkg).is_file()
        assert (share / pkg / "package.xml").is_file()
    # console scripts land in lib/<pkg> as ament_python requires (setup.cfg script_dir)
    for exe in ["edge_tracker", "topic_monitor"]:
        assert (install / "rock_tracking" / "lib" / "rock_tracking" / exe).is_file()
    assert (install / "rockar_tools" / "lib" / "rockar_tools" / "rockar").is_file()
    assert (install / "rock_susceptibility" / "lib" / "rock_susceptibility" / "susceptibility_map_server").is_file()


def test_package_xml_is_format_3_with_ament_python() -> None:
    import xml.etree.ElementTree as ET

    for pkg in PACKAGES:
        root = ET.parse(REPO / "ros_ws" / "src" / pkg / "package.xml").getroot()
        assert root.get("format") == "3"
        assert root.findtext("name") == pkg
        assert root.find("export/build_type").text == "ament_python"
        assert (REPO / "ros_ws" / "src" / pkg / "resource" / pkg).is_file()
