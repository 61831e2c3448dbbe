"""camera_info_url (file://, package://) and the set_camera_info service of camera_imu_ingest, like usb_cam's
camera_info_manager (issue 26 part 7)."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from rock_geometry.camera import PinholeCamera
from rock_geometry.errors import ConfigError
from rock_msgs_py import contract as C
from rock_tracking.ingest.camera_info_url import resolve_camera_info_url, save_calibration

CONFIG = Path(__file__).resolve().parents[1] / "config"


def test_resolve_file_and_package_urls(tmp_path: Path) -> None:
    assert resolve_camera_info_url(f"file://{tmp_path}/cam.yaml") == tmp_path / "cam.yaml"
    assert resolve_camera_info_url("file:///calib/${NAME}.yaml", "tablet_cam") == Path("/calib/tablet_cam.yaml")
    p = resolve_camera_info_url("package://rock_tracking/config/camera_640x480.yaml")
    assert p.resolve() == (CONFIG / "camera_640x480.yaml").resolve() and p.is_file()
    for bad in ("http://example.invalid/cam.yaml", "file://relative/cam.yaml", "/plain/path.yaml", "package://x"):
        with pytest.raises(ConfigError, match="camera_info_url"):
            resolve_camera_info_url(bad)


def test_save_calibration_round_trips(tmp_path: Path) -> None:
    cam = PinholeCamera(64, 48, np.array([[50.0, 0, 32], [0, 51.0, 24], [0, 0, 1]]), np.array([0.1, -0.2, 0, 0, 0.01]))
    path = tmp_path / "deep" / "cam.yaml"
    save_calibration(cam, path)
    back = PinholeCamera.from_yaml(path)
    assert (back.width, back.height) == (64, 48)
    np.testing.assert_array_equal(back.K, cam.K)
    np.testing.assert_array_equal(back.D, cam.D)
    assert [p.name for p in path.parent.iterdir()] == ["cam.yaml"]  # no temporary file left


@pytest.mark.graph
def test_ingest_loads_url_and_set_camera_info_saves_it(spawn, ros_probe, tmp_path: Path) -> None:
    from sensor_msgs.msg import CameraInfo, Image
    from sensor_msgs.srv import SetCameraInfo

    from rock_msgs_py.node_base import to_qos

    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"{i}.png"), np.full((48, 64, 3), 40 * (i + 1), np.uint8))
    calib = tmp_path / "calib" / "tablet.yaml"  # does not exist yet: not calibrated
    images = ros_probe.subscribe(C.TOPIC_IMAGE, Image, to_qos(C.QOS_SENSOR))
    infos = ros_probe.subscribe(C.TOPIC_CAMERA_INFO, CameraInfo, to_qos(C.QOS_SENSOR))
    client = ros_probe.node.create_client(SetCameraInfo, C.SERVICE_SET_CAMERA_INFO)
    cmd = [sys.executable, "-m", "rock_tracking.nodes.ingest", "--ros-args"]
    for p in (
        "camera.source:=folder",
        f"camera.path:={folder}",
        "camera.fps:=30.0",
        "camera.loop:=true",
        f"camera_info_url:=file://{calib}",
        "imu.source:=none",
    ):
        cmd += ["-p", p]
    proc = spawn(cmd)
    ros_probe.wait_for(lambda: len(images) >= 10 or proc.poll() is not None, timeout=60)
    assert proc.poll() is None, proc.communicate()
    assert not infos  # no calibration yet: no camera_info with made-up intrinsics
    assert client.wait_for_service(timeout_sec=20)

    def call(width: int, height: int) -> SetCameraInfo.Response:
        req = SetCameraInfo.Request()
        req.camera_info.width, req.camera_info.height = width, height
        req.camera_info.distortion_model = "plumb_bob"
        req.camera_info.d = [0.1, -0.2, 0.0, 0.0, 0.01]
        req.camera_info.k = [50.0, 0.0, 32.0, 0.0, 51.0, 24.0, 0.0, 0.0, 1.0]
        req.camera_info.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        req.camera_info.p = [50.0, 0.0, 32.0, 0.0, 0.0, 51.0, 24.0, 0.0, 0.0, 0.0, 1.0, 0.0]
        future = client.call_async(req)
        return ros_probe.wait_for(lambda: future.done() and future.result(), timeout=20)

    bad = call(32, 24)
    assert not bad.success and "32x24" in bad.status_message and "64x48" in bad.status_message
    assert not calib.exists()
    ok = call(64, 48)
    assert ok.success, ok.status_message
    saved = PinholeCamera.from_yaml(calib)
    np.testing.assert_array_equal(saved.K, [[50.0, 0, 32], [0, 51.0, 24], [0, 0, 1]])
    np.testing.assert_array_equal(saved.D, [0.1, -0.2, 0.0, 0.0, 0.01])
    ros_probe.wait_for(lambda: infos, timeout=20)
    assert list(infos[-1].k) == [50.0, 0.0, 32.0, 0.0, 51.0, 24.0, 0.0, 0.0, 1.0]
    assert (infos[-1].width, infos[-1].height) == (64, 48)
