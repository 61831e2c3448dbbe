"""vio_fallback as its own process: IMU + frames + scripted edge tracker in -> camera_pose, status, odom,
predicted pose out (EDGE while the script says TRACKING, then VIO with the hand-back).

Unique ROS_DOMAIN_ID, localhost discovery; waits for matching (no fixed sleeps); the child is
always stopped (SIGINT, SIGKILL if it hangs).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import stop_with_output, thread_nices
from rock_msgs_py.camera_msgs import camera_to_info

pytestmark = pytest.mark.graph

CONFIG = Path(__file__).resolve().parents[1] / "config" / "vio_fallback.yaml"


def test_node_arbitrates_and_hands_back(ros_process_env) -> None:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import CameraInfo, Image, Imu

    from rock_geometry.camera import PinholeCamera
    from rock_msgs_py import contract as C
    from rock_msgs_py.image import array_to_image
    from rock_msgs_py.node_base import to_qos
    from rock_msgs_py.pose_msgs import matrix_to_pose_cov_stamped, ns_to_stamp, pose_cov_stamped_to_matrix, stamp_to_ns
    from rock_tracking.vio import VioConfig

    cam = PinholeCamera(160, 120, np.array([[130.0, 0, 79.5], [0, 130.0, 59.5], [0, 0, 1]]))
    T = np.eye(4)
    T[:3, :3] = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], float)
    T[:3, 3] = [0.0, -6.0, 1.7]
    R_si = T[:3, :3] @ VioConfig().T_camera_imu_matrix[:3, :3]
    f_rest = R_si.T @ np.array([0.0, 0.0, 9.81])  # specific force at rest, IMU frame
    img = (np.random.default_rng(0).random((120, 160)) * 255).astype(np.uint8)
    # a generous edge wait: on a loaded machine the scripted edge results must still count as in time
    cmd = [
        sys.executable,
        "-m",
        "rock_tracking.nodes.vio_fallback",
        "--ros-args",
        "--params-file",
        str(CONFIG),
        "-p",
        "edge_wait_s:=0.3",
    ]
    proc = subprocess.Popen(cmd, env=ros_process_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("vio_fallback_test_probe", context=ctx)
    ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    got: dict[str, list] = {"pose": [], "status": [], "odom": [], "pred": []}
    rel = to_qos(C.QOS_RELIABLE)
    try:
        node.create_subscription(PoseWithCovarianceStamped, C.TOPIC_CAMERA_POSE, got["pose"].append, rel)
        node.create_subscription(DiagnosticArray, C.TOPIC_CAMERA_POSE_STATUS, got["status"].append, rel)
        node.create_subscription(Odometry, C.TOPIC_VIO_ODOM, got["odom"].append, rel)
        node.create_subscription(PoseWithCovarianceStamped, C.TOPIC_PREDICTED_POSE, got["pred"].append, rel)
        pub_img = node.create_publisher(Image, C.TOPIC_IMAGE, to_qos(C.QOS_SENSOR))
        pub_info = node.create_publisher(CameraInfo, C.TOPIC_CAMERA_INFO, to_qos(C.QOS_SENSOR))
        pub_imu = node.create_publisher(Imu, C.TOPIC_IMU, to_qos(C.QOS_IMU))
        pub_edge = node.create_publisher(PoseWithCovarianceStamped, C.TOPIC_EDGE_POSE, rel)
        pub_est = node.create_publisher(DiagnosticArray, C.TOPIC_EDGE_STATUS, rel)
        pubs = [pub_img, pub_info, pub_imu, pub_edge, pub_est]
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and any(p.get_subscription_count() == 0 for p in pubs):
            assert proc.poll() is None, stop_with_output(proc)
            ex.spin_once(timeout_sec=0.1)
        n_frames = 40  # TRACKING for 20 frames, then LOST
        sent_inliers: dict[int, float] = {}  # the edge tracker's inlier ratio per frame stamp

        def feed(frames: range, t0: int, tracking: int) -> None:
            """Frames k (stamps t0 + k / 30 s) with IMU up to each; the edge tracker tracks the first ones."""
            t_imu = t0 - 50_000_000
            for k in frames:
                stamp = t0 + k * 33_333_333 + 12_000_000
                while t_imu <= stamp:
                    m = Imu()
                    m.header.stamp = ns_to_stamp(t_imu)
                    m.header.frame_id = C.FRAME_IMU
                    a = m.linear_acceleration
                    a.x, a.y, a.z = (float(v) for v in f_rest)
                    pub_imu.publish(m)
                    t_imu += 5_000_000
                pub_info.publish(camera_to_info(cam, stamp, C.FRAME_CAMERA))
                pub_img.publish(array_to_image(img, "mono8", stamp, C.FRAME_CAMERA))
                t_next = time.monotonic() + 0.01  # the edge tracker answers some ms after the frame
                while time.monotonic() < t_next:
                    ex.spin_once(timeout_sec=0.01)
                state = "TRACKING" if k < tracking else "LOST"
                if state == "TRACKING":
                    pub_edge.publish(matrix_to_pose_cov_stamped(T, np.eye(6) * 1e-6, stamp, C.FRAME_SLOPE))
                sent_inliers[stamp] = ratio = round(0.9 - k / 100, 4)
                values = [KeyValue(key="state", value=state), KeyValue(key="inlier_ratio", value=str(ratio))]
                st = DiagnosticStatus(name="edge", values=values)
                arr = DiagnosticArray(status=[st])
                arr.header.stamp = ns_to_stamp(stamp)
                pub_est.publish(arr)
                t_next = time.monotonic() + 0.05
                while time.monotonic() < t_next:
                    ex.spin_once(timeout_sec=0.01)

        def wait_status(n: int) -> None:
            t_end = time.monotonic() + 10
            while time.monotonic() < t_end and len(got["status"]) < n:
                ex.spin_once(timeout_sec=0.05)

        feed(range(n_frames), 1_000_000_000, tracking=20)
        wait_status(n_frames - 2)
        n_first = len(got["status"])
        # the clock steps back 1.3 s (stamps of the old timeline are not reused), tracked from the first frame on
        feed(range(12), 1_005_000_000, tracking=12)
        wait_status(n_first + 10)
        # the EDGE-mode front end runs in its own thread frontend_nice (5 in the shipped config) nicer than the
        # rest, which run at the nice value the suite itself runs at
        base = os.nice(0)
        nices = thread_nices(proc.pid)
        assert nices.count(min(19, base + 5)) == 1 and nices.count(base) >= 2, nices
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        _out, err = stop_with_output(proc)
    assert proc.returncode == 0, err
    kvs = [{v.key: v.value for v in s.status[0].values} for s in got["status"]]
    # the status carries the edge tracker's inlier ratio of its own frame (the overlay's status line shows
    # it): always for an EDGE frame, NaN only when that frame's edge status was not in
    stamps = [stamp_to_ns(s.header.stamp) for s in got["status"]]
    ratios = [(float(kv["inlier_ratio"]), sent_inliers[t], kv["source"]) for kv, t in zip(kvs, stamps)]
    assert all(r == sent for r, sent, src in ratios if src == "EDGE"), ratios
    assert all(r == sent for r, sent, _ in ratios if not np.isnan(r)), ratios
    # after the clock jump the VIO starts over and follows the edge tracker again (not VIO on a stale filter)
    assert [kv["source"] for kv in kvs[n_first:]][-5:] == ["EDGE"] * 5, kvs[n_first:]
    assert "clock_jumps" in err or "went back" in err
    # no calibration_file: the nominal mounting, warned at start-up and reported in every status (issue 24)
    assert "no camera-IMU calibration: running on the nominal mounting rear_camera_imu_as_screen" in err
    assert all(kv["calibration"] == "uncalibrated: nominal mounting rear_camera_imu_as_screen" for kv in kvs)
    kvs = kvs[:n_first]
    srcs = [kv["source"] for kv in kvs]
    assert "EDGE" in srcs and "VIO" in srcs, srcs
    assert srcs.index("VIO") > srcs.index("EDGE")
    # 30 Hz frames, the front end at most at edge_frontend_max_hz = 10 Hz while the lock holds: about two EDGE
    # frames in three get their pose only, never three in a row; never a VIO frame, nor the first after a VIO one
    fronts = [kv["frontend"] for kv in kvs]
    edge_fronts = [f for f, src in zip(fronts, srcs) if src == "EDGE"]
    assert edge_fronts.count("skipped") >= 2 * len(edge_fronts) // 3 - 4, edge_fronts
    assert "skipped,skipped,skipped" not in ",".join(fronts), fronts
    assert all(f != "skipped" for f, src in zip(fronts, srcs) if src != "EDGE"), list(zip(srcs, fronts))
    after_vio = [fronts[i] for i in range(1, len(srcs)) if srcs[i - 1] == "VIO" and srcs[i] == "EDGE"]
    assert "skipped" not in after_vio
    for m in got["pose"]:
        assert m.header.frame_id == C.FRAME_SLOPE
        Tm, _cov = pose_cov_stamped_to_matrix(m)
        assert np.linalg.norm(Tm[:3, 3] - T[:3, 3]) < 0.05, [
            (k["source"], k["flags"], k["sigma_position_m"]) for k in kvs
        ]
    assert got["odom"] and got["odom"][0].header.frame_id == C.FRAME_ODOM
    assert got["pred"], "no predicted pose while the edge tracker was LOST"
    first = [p for p in got["pred"] if stamp_to_ns(p.header.stamp) > 1_005_000_000 + 12 * 33_333_333 + 12_000_000]
    assert all(stamp_to_ns(p.header.stamp) >= 1_000_000_000 + 20 * 33_333_333 for p in first)
