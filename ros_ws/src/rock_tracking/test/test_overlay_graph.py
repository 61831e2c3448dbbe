"""overlay_renderer as its own process over DDS: latched map layer + camera_info + images + stamp-matched
poses in, overlays with the same stamps out (and plain frames with a banner when no pose comes).

Own ROS_DOMAIN_ID and localhost discovery (conftest ``ros_env``); waits for matching instead of
sleeping; the child is stopped with SIGINT (``spawn`` kills it at teardown if it hangs).
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from rock_msgs_py.camera_msgs import camera_to_info

pytestmark = pytest.mark.graph

W, H = 160, 120


def test_overlay_node_process_matches_stamps(ros_env, spawn) -> None:
    """Uses the shared fixtures of the repository conftest: ``ros_env`` (own domain, localhost) and ``spawn``."""
    import rclpy
    import rclpy.executors
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from sensor_msgs.msg import CameraInfo, Image, PointCloud2

    from rock_geometry.camera import PinholeCamera
    from rock_msgs_py import contract as C
    from rock_msgs_py.image import array_to_image, image_to_array
    from rock_msgs_py.node_base import to_qos
    from rock_msgs_py.pointcloud import map_cloud_to_msg
    from rock_msgs_py.pose_msgs import matrix_to_pose_cov_stamped, stamp_to_ns

    cmd = [
        sys.executable,
        "-m",
        "rock_tracking.nodes.overlay_renderer",
        "--ros-args",
        "-p",
        "max_wait_s:=0.3",
        "-p",
        "threshold:=0.0",
    ]
    proc = spawn(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(ros_env["ROS_DOMAIN_ID"]))
    node = rclpy.create_node("overlay_graph_test", context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        cam = PinholeCamera(W, H, [[150.0, 0, 79.5], [0, 150.0, 59.5], [0, 0, 1]])
        u, v = np.meshgrid(np.linspace(-1.5, 1.5, 120), np.linspace(-1.0, 1.0, 80))
        xyz = np.column_stack([u.ravel(), v.ravel(), np.full(u.size, 5.0)]).astype(np.float32)
        layer = map_cloud_to_msg(xyz, None, "slope", 0, susceptibility=np.linspace(0, 1, len(xyz), dtype=np.float32))
        pub_layer = node.create_publisher(PointCloud2, C.TOPIC_MAP_PLANAR, to_qos(C.QOS_LATCHED))
        pub_layer.publish(layer)  # latched: the node gets it whenever it starts
        pub_img = node.create_publisher(Image, C.TOPIC_IMAGE, to_qos(C.QOS_SENSOR))
        pub_info = node.create_publisher(CameraInfo, C.TOPIC_CAMERA_INFO, to_qos(C.QOS_SENSOR))
        pub_pose = node.create_publisher(PoseWithCovarianceStamped, C.TOPIC_CAMERA_POSE, to_qos(C.QOS_RELIABLE))
        got: dict[int, np.ndarray] = {}

        def on_overlay(m: Image) -> None:
            got[stamp_to_ns(m.header.stamp)] = image_to_array(m, copy=True)

        node.create_subscription(Image, C.TOPIC_OVERLAY, on_overlay, to_qos(C.QOS_SENSOR))
        deadline = time.monotonic() + 40
        while time.monotonic() < deadline and not (
            pub_img.get_subscription_count()
            and pub_pose.get_subscription_count()
            and pub_layer.get_subscription_count()
        ):
            executor.spin_once(timeout_sec=0.1)
            assert proc.poll() is None, proc.communicate()
        assert pub_img.get_subscription_count(), "overlay_renderer did not subscribe in time"
        sent = []
        k = 0

        def n_drawn() -> int:
            return sum(not np.all(img[72:88, 60:100] == 90) for img in list(got.values()))

        while time.monotonic() < deadline and (len(got) < 8 or n_drawn() < 2):
            s = 1_000_000_000 + k * 33_333_333
            pub_info.publish(camera_to_info(cam, s))
            pub_img.publish(array_to_image(np.full((H, W, 3), 90, np.uint8), "rgb8", stamp=s))
            if k % 5 != 4:  # every fifth frame gets no pose
                pub_pose.publish(matrix_to_pose_cov_stamped(np.eye(4), np.eye(6) * 1e-4, s, "slope"))
            sent.append(s)
            k += 1
            end = time.monotonic() + 0.05
            while time.monotonic() < end:
                executor.spin_once(timeout_sec=0.01)
        for _ in range(20):
            executor.spin_once(timeout_sec=0.05)
        assert set(got) <= set(sent)  # every overlay carries the stamp of a frame that was sent
        drawn = [s for s in got if not np.all(got[s][72:88, 60:100] == 90)]  # the wall below the banner rows
        if not drawn:
            proc.send_signal(signal.SIGINT)
            err = proc.communicate(timeout=15)[1]
            raise AssertionError(f"no overlay with the map arrived ({len(got)} of {len(sent)} frames): {err[-3000:]}")
        assert all((s - 1_000_000_000) // 33_333_333 % 5 != 4 for s in drawn)  # no map on frames without a pose
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.communicate(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.communicate()
    assert proc.returncode in (0, -signal.SIGINT), proc.returncode
