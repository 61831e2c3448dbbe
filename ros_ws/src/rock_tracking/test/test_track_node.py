"""edge_tracker as its own process: camera_info + rendered frames in -> TRACKING poses and status out.

Unique ROS_DOMAIN_ID, localhost discovery; waits for matching and messages (no fixed
sleeps); the child is always stopped (SIGINT, SIGKILL if it hangs).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import stop_with_output
from rock_msgs_py.camera_msgs import camera_to_info

pytestmark = pytest.mark.graph


def _write_template(path: Path, sc, camera) -> None:
    from rock_sim.tracker_scene import edge_contrast

    keep = edge_contrast(sc) >= 15.0
    doc = {
        "format_version": 1,
        "kind": "PRO_SP",
        "segments": sc.segments[keep].tolist(),
        "face_normals": np.where(np.isnan(sc.face_normals[keep]), None, sc.face_normals[keep]).tolist(),
        "plane_ids": sc.edge_block[keep].tolist(),
        "T_slope_camera_init": sc.T_slope_camera_init.tolist(),
        "camera": {
            "width": camera.width,
            "height": camera.height,
            "K": camera.K.tolist(),
            "D": camera.D.tolist(),
            "distortion_model": "plumb_bob",
        },
        "origin": [0.0, 0.0, 0.0],
        "params": {},
        "patches": {"vertices": sc.vertices.tolist(), "faces": sc.faces.tolist()},  # surface for the occlusion test
    }
    path.write_text(json.dumps(doc))


def test_node_tracks_published_frames(ros_process_env, tmp_path: Path) -> None:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from sensor_msgs.msg import CameraInfo, Image

    from rock_geometry.camera import PinholeCamera
    from rock_msgs_py import contract as C
    from rock_msgs_py.image import array_to_image
    from rock_msgs_py.node_base import to_qos
    from rock_msgs_py.pose_msgs import pose_cov_stamped_to_matrix, stamp_to_ns
    from rock_sim.tracker_scene import BlockRenderer, block_scene

    cam = PinholeCamera(320, 240, np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]]))
    sc = block_scene(0)
    tpl = tmp_path / "template.json"
    _write_template(tpl, sc, cam)
    ren = BlockRenderer(sc)
    rng = np.random.default_rng(0)
    frames = [ren.render(cam, sc.T_slope_camera_init, rng=rng) for _ in range(3)]
    cmd = [
        sys.executable,
        "-m",
        "rock_tracking.nodes.edge_tracker",
        "--ros-args",
        "-p",
        f"template_path:={tpl}",
        "-p",
        "debug_rate_hz:=30.0",
    ]
    proc = subprocess.Popen(cmd, env=ros_process_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("edge_tracker_test_probe", context=ctx)
    ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    got: dict[str, list] = {"pose": [], "status": [], "debug": []}
    try:
        node.create_subscription(
            PoseWithCovarianceStamped, C.TOPIC_EDGE_POSE, got["pose"].append, to_qos(C.QOS_RELIABLE)
        )
        node.create_subscription(DiagnosticArray, C.TOPIC_EDGE_STATUS, got["status"].append, to_qos(C.QOS_RELIABLE))
        node.create_subscription(Image, C.TOPIC_EDGE_DEBUG, got["debug"].append, to_qos(C.QOS_SENSOR))
        pub_img = node.create_publisher(Image, C.TOPIC_IMAGE, to_qos(C.QOS_SENSOR))
        pub_info = node.create_publisher(CameraInfo, C.TOPIC_CAMERA_INFO, to_qos(C.QOS_SENSOR))
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and (
            pub_img.get_subscription_count() == 0 or pub_info.get_subscription_count() == 0
        ):
            assert proc.poll() is None, stop_with_output(proc)
            ex.spin_once(timeout_sec=0.1)
        k = 0
        sent: list[int] = []
        while time.monotonic() < deadline and len(got["pose"]) < 5:
            assert proc.poll() is None, stop_with_output(proc)
            stamp = 1_000_000_000 + k * 33_333_333
            pub_info.publish(camera_to_info(cam, stamp, C.FRAME_CAMERA))
            pub_img.publish(array_to_image(frames[k % 3], "mono8", stamp, C.FRAME_CAMERA))
            sent.append(stamp)
            k += 1
            t_next = time.monotonic() + 0.05
            while time.monotonic() < t_next:
                ex.spin_once(timeout_sec=0.01)
        assert len(got["pose"]) >= 5, ({k: len(v) for k, v in got.items()}, k)
        # a burst far faster than the tracker: it tracks the newest frame and reports the ones it dropped
        burst = [1_000_000_000 + (k + i) * 33_333_333 for i in range(8)]
        for stamp in burst:
            pub_info.publish(camera_to_info(cam, stamp, C.FRAME_CAMERA))
            pub_img.publish(array_to_image(frames[0], "mono8", stamp, C.FRAME_CAMERA))
        sent += burst
        t_end = time.monotonic() + 20
        while time.monotonic() < t_end and burst[-1] not in {stamp_to_ns(m.header.stamp) for m in got["status"]}:
            ex.spin_once(timeout_sec=0.05)
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        _out, err = stop_with_output(proc)
    assert proc.returncode == 0, err
    for m in got["pose"]:
        assert m.header.frame_id == C.FRAME_SLOPE
        assert stamp_to_ns(m.header.stamp) in sent  # stamped with its image
        T, cov = pose_cov_stamped_to_matrix(m)
        assert np.linalg.norm(T[:3, 3] - sc.T_slope_camera_init[:3, 3]) < 0.05
        assert np.all(np.linalg.eigvalsh(cov) > 0)
    states = [(stamp_to_ns(m.header.stamp), m.status[0].values[0].value) for m in got["status"]]
    processed = [m for m in got["status"] if m.status[0].values[0].value != C.EDGE_STATE_SKIPPED]
    kv = {v.key: v.value for v in processed[-1].status[0].values}
    assert kv["state"] == "TRACKING" and float(kv["inlier_ratio"]) >= 0.5 and int(kv["sites"]) > 20
    # one status per frame, in stamp order; frames dropped unprocessed say SKIPPED (the VIO need not wait
    # for them) and have no pose; the burst's newest frame is tracked
    stamps = [t for t, _ in states]
    assert stamps == sorted(set(stamps)) and set(stamps) <= set(sent), states
    skipped = {t for t, state in states if state == C.EDGE_STATE_SKIPPED}
    assert skipped and skipped < set(burst[:-1]) | set(sent[: -len(burst)]), states
    assert not skipped & {stamp_to_ns(m.header.stamp) for m in got["pose"]}
    assert dict(states)[burst[-1]] == "TRACKING", states
    assert {s.status[0].values[0].value for s in got["status"]} >= {"TRACKING"}
    assert got["debug"] and got["debug"][0].encoding == "bgr8" and got["debug"][0].width == 320


def test_node_exits_2_without_template(ros_process_env) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "rock_tracking.nodes.edge_tracker"],
        env=ros_process_env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        proc.wait(timeout=60)
    finally:
        _out, err = stop_with_output(proc)
    assert proc.returncode == 2, err
    assert "template_path" in err


_WARM_UP_PROBE = """
import sys
import numpy as np
from rock_geometry.camera import PinholeCamera
from rock_tracking.nodes.edge_tracker import _template_sketch
from rock_tracking.tracker import EdgeTracker
from rock_tracking.tracker import tracker as tracker_mod
from rock_sim.tracker_scene import block_scene, edge_contrast

fits = []
real_fit = tracker_mod.fit_stage_nb
def counted_fit(*args):
    fits.append(1)
    return real_fit(*args)
tracker_mod.fit_stage_nb = counted_fit

cam = PinholeCamera(320, 240, np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]]), [-0.1, 0.02, 0, 0, 0])
sc = block_scene(0)
trk = EdgeTracker(sc.template(cam, kind="PRO_SP", edges=edge_contrast(sc) >= 15.0), cam)
frame = _template_sketch(trk.model, cam) if sys.argv[1] == "sketch" else np.zeros((240, 320), np.uint8)
for i in range(4):
    trk.process(frame, i)
print(len(fits))
"""


@pytest.mark.parametrize("frame, compiles_irls", [("sketch", True), ("blank", False)])
def test_warm_up_sketch_reaches_the_irls_kernel(frame: str, compiles_irls: bool, ros_env) -> None:
    """The node's warm-up frame must run the robust pose update (the fit kernel; with numba, its compilation had
    to happen there rather than on the first camera frame); a blank frame, the former warm-up, never reaches it."""
    env = dict(ros_env)
    out = subprocess.run(
        [sys.executable, "-c", _WARM_UP_PROBE, frame], env=env, capture_output=True, text=True, timeout=600, check=True
    )
    assert (int(out.stdout.strip().splitlines()[-1]) > 0) is compiles_irls, out.stdout + out.stderr
