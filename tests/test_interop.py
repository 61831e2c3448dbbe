"""Issue 10 §5: a plain rclpy subscriber in another process — importing nothing of RockAR — receives the
camera pose, odometry, status, maps, template edges and overlay of the running graph and decodes them
with standard tools (numpy by field offset / row step, JPEG markers).

The graph runs under ``rockar launch`` (ingest from a looping folder of block-scene renderings + fake
IIO IMU, edge tracker, VIO fallback, map server, overlay renderer — each its own process); the
subscriber is ``python -I tests/support/plain_subscriber.py`` (isolated mode: no PYTHONPATH, no repo on
``sys.path``) and prints a JSON summary that is checked against what the nodes were given.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO, stop_process
from tests.support.fault_kit import LaunchRun, build_graph

pytestmark = pytest.mark.graph


def test_plain_subscriber_decodes_pose_odom_status_maps_and_overlay(
    tmp_path: Path, ros_env: dict, ros_domain: int
) -> None:
    from rock_geometry.template import load_template
    from rock_susceptibility.kin_outputs import load_layers

    graph = build_graph(
        tmp_path,
        ros_domain,
        exclude=("bag_recorder", "topic_monitor", "bag_player"),
        params={
            "susceptibility_map_server": {"layers": ["planar", "joint_sets"]},
            "overlay_renderer": {"publish_compressed": True},
        },
    )
    run = LaunchRun(graph, ros_env, cwd=tmp_path)
    env = {k: v for k, v in ros_env.items() if k != "PYTHONPATH"}
    try:
        sub = subprocess.run(
            [sys.executable, "-I", str(REPO / "tests" / "support" / "plain_subscriber.py"), "100"],
            env=env,
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=150,
        )
        assert run.proc.poll() is None, run.text()
        run.proc.send_signal(signal.SIGINT)
        assert run.proc.wait(timeout=60) == 0
    finally:
        stop_process(run.proc)
    assert sub.returncode == 0, sub.stderr
    summary = json.loads(sub.stdout.strip().splitlines()[-1])
    got = summary["received"]
    assert summary["rock_modules"] == [], "the plain subscriber must not import RockAR code"
    missing = sorted(
        {
            "rock/camera_pose",
            "rock/vio/odom",
            "rock/camera_pose/status",
            "rock/edge/status",
            "rock/edge/pose",
            "rock/map/planar",
            "rock/map/joint_sets",
            "rock/template/edges",
            "rock/overlay/image",
            "rock/overlay/image/compressed",
        }
        - set(got)
    )
    assert not missing, (missing, summary["counts"], run.text()[-3000:])

    # poses: slope frame, unit quaternion, a finite symmetric covariance
    for topic in ("rock/camera_pose", "rock/edge/pose"):
        p = got[topic]
        assert p["frame_id"] == "slope" and abs(p["quat_norm"] - 1.0) < 1e-6, p
        assert p["cov_finite"] and p["cov_symmetric"], p
    odom = got["rock/vio/odom"]
    assert (odom["frame_id"], odom["child_frame_id"]) == ("odom", "camera_optical"), odom
    assert abs(odom["quat_norm"] - 1.0) < 1e-6 and odom["cov_finite"]
    # status: the arbiter's source, the tracker's state
    (st,) = got["rock/camera_pose/status"]["statuses"]
    assert st["values"]["source"] in ("EDGE", "VIO", "NONE"), st  # which one depends on the moment sampled
    assert got["rock/edge/status"]["statuses"][0]["values"]["state"] == "TRACKING"

    # maps: decoded by offsets, they equal the prepared layers the map server loaded
    layers, _ = load_layers(tmp_path / "prepared", ["planar", "joint_sets"])
    for name, field in (("planar", "susceptibility"), ("joint_sets", "set_id")):
        cloud = got[f"rock/map/{name}"]
        ref = layers[name]
        assert cloud["frame_id"] == "slope" and cloud["finite"]
        assert cloud["fields"][:3] == [["x", 0, 7], ["y", 4, 7], ["z", 8, 7]]  # float32 x, y, z
        assert cloud["points"] == len(ref["xyz"])
        np.testing.assert_allclose(cloud["xyz_min"], ref["xyz"].min(axis=0), atol=1e-5)
        np.testing.assert_allclose(cloud["xyz_max"], ref["xyz"].max(axis=0), atol=1e-5)
        np.testing.assert_allclose(cloud[field], [ref[field].min(), ref[field].max()], atol=1e-6)
        assert cloud["rgb_distinct"] == len(np.unique(ref["rgb"], axis=0))
    edges = got["rock/template/edges"]
    n_segments = len(load_template(tmp_path / "template" / "template.json").segments)
    assert edges["type"] == 5 and edges["points"] == 2 * n_segments and edges["finite"]  # LINE_LIST

    # overlay: rows by step, 160x120 rgb8, not blank; and its JPEG
    ov = got["rock/overlay/image"]
    assert (ov["width"], ov["height"], ov["encoding"], ov["step"]) == (160, 120, "rgb8", 480), ov
    assert ov["std"] > 1.0
    jpg = got["rock/overlay/image/compressed"]
    assert jpg["jpeg"] and "jpeg" in jpg["format"] and jpg["bytes"] > 100
