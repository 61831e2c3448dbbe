"""camera_imu_ingest as its own process: image folder + fake IIO tree → image_raw, camera_info, imu/data_raw.

Uses the repository fixtures (conftest.py): ``spawn`` (the child runs on the test's own
ROS_DOMAIN_ID in 100–230 with localhost discovery and is always stopped: SIGINT, then SIGKILL)
and ``ros_probe`` (waits for the messages, no fixed sleeps).
"""

from __future__ import annotations

import signal
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

pytestmark = pytest.mark.graph

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_ingest_sources import make_iio  # noqa: E402


def node_cmd(*params: str) -> list[str]:
    cmd = [sys.executable, "-m", "rock_tracking.nodes.ingest", "--ros-args"]
    for p in params:
        cmd += ["-p", p]
    return cmd


def test_ingest_node_publishes_folder_images_and_iio(spawn, ros_probe, tmp_path: Path) -> None:
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"{i}.png"), np.full((48, 64, 3), 40 * (i + 1), np.uint8))
    from rock_geometry.camera import PinholeCamera

    calib = tmp_path / "cam64.yaml"
    PinholeCamera(64, 48, np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]])).to_yaml(calib)
    iio = tmp_path / "iio"
    make_iio(iio)

    from sensor_msgs.msg import CameraInfo, Image, Imu

    from rock_msgs_py import contract as C
    from rock_msgs_py.node_base import to_qos
    from rock_msgs_py.pose_msgs import stamp_to_ns

    got = {
        "img": ros_probe.subscribe(C.TOPIC_IMAGE, Image, to_qos(C.QOS_SENSOR)),
        "mono": ros_probe.subscribe(C.TOPIC_IMAGE_MONO, Image, to_qos(C.QOS_SENSOR)),
        "info": ros_probe.subscribe(C.TOPIC_CAMERA_INFO, CameraInfo, to_qos(C.QOS_SENSOR)),
        "imu": ros_probe.subscribe(C.TOPIC_IMU, Imu, to_qos(C.QOS_IMU)),
    }
    proc = spawn(
        node_cmd(
            "camera.source:=folder",
            f"camera.path:={folder}",
            "camera.fps:=20.0",
            "camera.loop:=true",
            f"camera.calibration_yaml:={calib}",
            "imu.source:=iio",
            f"imu.iio_root:={iio}",
            "imu.rate_hz:=100.0",
        )
    )

    def enough() -> bool:
        assert proc.poll() is None, proc.communicate()
        return len(got["img"]) >= 8 and len(got["mono"]) >= 8 and len(got["info"]) >= 8 and len(got["imu"]) >= 30

    ros_probe.wait_for(enough, timeout=60)
    proc.send_signal(signal.SIGINT)  # clean exit on SIGINT (the spawn fixture SIGKILLs only if it hangs)
    assert proc.wait(timeout=20) == 0, proc.communicate()
    imgs = got["img"]
    assert all(m.encoding == "rgb8" and (m.width, m.height) == (64, 48) for m in imgs)
    assert all(m.header.frame_id == C.FRAME_CAMERA for m in imgs)
    # the folder loops: pixel values cycle 40, 80, 120 (frames may be dropped by best effort, so check membership)
    assert {int(np.frombuffer(bytes(m.data), np.uint8)[0]) for m in imgs} <= {40, 80, 120}
    st = [stamp_to_ns(m.header.stamp) for m in imgs]
    assert np.all(np.diff(st) > 0)
    # the grey frames: mono8, same stamps, the luma of the colour frame (grey input: the same value)
    rgb_by_stamp = {stamp_to_ns(m.header.stamp): int(np.frombuffer(bytes(m.data), np.uint8)[0]) for m in imgs}
    mono = got["mono"]
    assert all(m.encoding == "mono8" and (m.width, m.height, m.step) == (64, 48, 64) for m in mono)
    same = [(rgb_by_stamp[s], m) for m in mono if (s := stamp_to_ns(m.header.stamp)) in rgb_by_stamp]
    assert len(same) >= 5 and all(np.all(np.frombuffer(bytes(m.data), np.uint8) == v) for v, m in same)
    info_st = {stamp_to_ns(m.header.stamp) for m in got["info"]}
    assert len(set(st) & info_st) >= 5  # camera_info carries its image's stamp
    assert got["info"][0].width == 64 and np.allclose(np.asarray(got["info"][0].k)[[0, 2]], [50.0, 32.0])
    imu = got["imu"]
    assert all(m.header.frame_id == C.FRAME_IMU for m in imu)
    assert np.all(np.diff([stamp_to_ns(m.header.stamp) for m in imu]) > 0)
    a = imu[-1].linear_acceleration
    np.testing.assert_allclose([a.x, a.y, a.z], [100 * 0.00059855, -16384 * 0.00059855, 50 * 0.00059855], rtol=1e-6)
    g = imu[-1].angular_velocity
    np.testing.assert_allclose([g.x, g.y, g.z], np.array([12, -18, 2]) * 0.001065264, rtol=1e-6)


def test_ingest_node_exits_2_on_calibration_size_mismatch(spawn, tmp_path: Path) -> None:
    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((48, 64, 3), np.uint8))
    proc = spawn(node_cmd("camera.source:=folder", f"camera.path:={tmp_path}", "imu.source:=none"))
    assert proc.wait(timeout=60) == 2, proc.communicate()
