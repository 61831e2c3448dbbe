"""Tests of rock_geometry.camera against OpenCV, finite differences and round trips."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from rock_geometry.camera import PinholeCamera
from rock_geometry.errors import ConfigError, ConversionError
from rock_geometry.pose import invert, se3_exp
from rock_msgs_py.camera_msgs import camera_info_from_yaml, camera_to_info

K = np.array([[612.5, 0.0, 321.7], [0.0, 610.2, 238.4], [0.0, 0.0, 1.0]])
# a realistic wide-angle tablet camera: barrel distortion plus some tangential
D = np.array([-0.28, 0.09, 0.0012, -0.0008, -0.012])


def _cam(skew: float = 0.0) -> PinholeCamera:
    Ks = K.copy()
    Ks[0, 1] = skew
    return PinholeCamera(640, 480, Ks, D)


def _points(rng: np.random.Generator, n: int = 500) -> np.ndarray:
    # points inside a ~90 deg field of view, 0.5..30 m ahead
    z = rng.uniform(0.5, 30.0, n)
    x = rng.uniform(-0.55, 0.55, n) * z
    y = rng.uniform(-0.42, 0.42, n) * z
    return np.stack([x, y, z], axis=1)


def test_project_matches_cv2_project_points() -> None:
    rng = np.random.default_rng(10)
    cam = _cam()
    P = _points(rng)
    ref, _ = cv2.projectPoints(P, np.zeros(3), np.zeros(3), cam.K, cam.D)
    np.testing.assert_allclose(cam.project(P), ref.reshape(-1, 2), atol=1e-8)


def test_project_with_skew_against_slow_reference() -> None:
    # cv2.projectPoints ignores K[0, 1]; check the skew term against the formula, point by point
    rng = np.random.default_rng(15)
    cam = _cam(skew=1.5)
    P = _points(rng, 30)
    k1, k2, p1, p2, k3 = cam.D
    for row, (X, Y, Z) in zip(cam.project(P), P):
        x, y = X / Z, Y / Z
        r2 = x * x + y * y
        rad = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
        xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        u, v, w = cam.K @ np.array([xd, yd, 1.0])
        np.testing.assert_allclose(row, [u / w, v / w], atol=1e-9)


def test_project_behind_camera_is_nan() -> None:
    cam = _cam()
    uv = cam.project([[0.0, 0.0, 1.0], [0.1, 0.2, -1.0], [1.0, 1.0, 0.0]])
    assert np.all(np.isfinite(uv[0]))
    assert np.all(np.isnan(uv[1:]))
    np.testing.assert_allclose(uv[0], [K[0, 2], K[1, 2]])
    assert cam.in_image(uv).tolist() == [True, False, False]


def test_project_world_uses_T_camera_world() -> None:
    rng = np.random.default_rng(11)
    cam = _cam()
    T_world_camera = se3_exp([1.0, -2.0, 0.5, 0.1, -0.2, 0.3])
    Pc = _points(rng, 50)
    Pw = Pc @ T_world_camera[:3, :3].T + T_world_camera[:3, 3]
    np.testing.assert_allclose(cam.project_world(Pw, invert(T_world_camera)), cam.project(Pc), atol=1e-9)
    rvec, _ = cv2.Rodrigues(invert(T_world_camera)[:3, :3])
    ref, _ = cv2.projectPoints(Pw, rvec, invert(T_world_camera)[:3, 3], cam.K, cam.D)
    np.testing.assert_allclose(cam.project_world(Pw, invert(T_world_camera)), ref.reshape(-1, 2), atol=1e-7)


def test_undistort_matches_cv2_undistort_points() -> None:
    rng = np.random.default_rng(12)
    cam = _cam()
    px = np.stack([rng.uniform(0, 640, 400), rng.uniform(0, 480, 400)], axis=1)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-14)
    ref = cv2.undistortPoints(px.reshape(-1, 1, 2), cam.K, cam.D, criteria=crit).reshape(-1, 2)
    ours = cam.undistort_points(px)
    np.testing.assert_allclose(ours, ref, atol=1e-7)
    ref_px = cv2.undistortPoints(px.reshape(-1, 1, 2), cam.K, cam.D, P=cam.K, criteria=crit).reshape(-1, 2)
    np.testing.assert_allclose(cam.undistort_points(px, to_pixels=True), ref_px, atol=1e-4)


def test_distort_undistort_round_trip_and_unproject() -> None:
    rng = np.random.default_rng(13)
    cam = _cam()
    P = _points(rng)
    uv = cam.project(P)
    back = cam.unproject(uv, P[:, 2])
    np.testing.assert_allclose(back, P, atol=1e-8 * 30)
    xy = P[:, :2] / P[:, 2:]
    np.testing.assert_allclose(cam.undistort_normalized(cam.distort_normalized(xy)), xy, atol=1e-10)


def test_jacobian_vs_finite_differences() -> None:
    rng = np.random.default_rng(14)
    cam = _cam(skew=0.7)
    P = _points(rng, 100)
    uv, J = cam.project_with_jacobian(P)
    np.testing.assert_allclose(uv, cam.project(P), atol=1e-12)
    h = 1e-6
    Jfd = np.empty_like(J)
    for k in range(3):
        dP = np.zeros(3)
        dP[k] = h
        Jfd[:, :, k] = (cam.project(P + dP) - cam.project(P - dP)) / (2 * h)
    np.testing.assert_allclose(J, Jfd, rtol=1e-5, atol=1e-4)
    _, Jb = cam.project_with_jacobian([[0.0, 0.0, -1.0]])
    assert np.all(np.isnan(Jb))


def test_camera_info_round_trip() -> None:
    cam = _cam()
    msg = camera_to_info(cam, 1_000_000_123, "camera_optical")
    assert msg.header.stamp.sec == 1 and msg.header.stamp.nanosec == 123
    assert msg.distortion_model == "plumb_bob" and len(msg.d) == 5
    back = PinholeCamera.from_camera_info(msg)
    np.testing.assert_array_equal(back.K, cam.K)
    np.testing.assert_array_equal(back.D, cam.D)
    assert back.size == (640, 480)
    np.testing.assert_array_equal(back.projection, np.hstack([K, np.zeros((3, 1))]))


def test_yaml_round_trip_and_layout(tmp_path: Path) -> None:
    cam = _cam()
    cam.camera_name = "tablet_rear"
    path = tmp_path / "cam.yaml"
    cam.to_yaml(path)
    data = yaml.safe_load(path.read_text())
    assert list(data) == [
        "image_width",
        "image_height",
        "camera_name",
        "camera_matrix",
        "distortion_model",
        "distortion_coefficients",
        "rectification_matrix",
        "projection_matrix",
    ]
    assert data["camera_matrix"]["rows"] == 3 and data["camera_matrix"]["cols"] == 3
    assert data["distortion_coefficients"]["cols"] == 5
    back = PinholeCamera.from_yaml(path)
    np.testing.assert_array_equal(back.K, cam.K)
    np.testing.assert_array_equal(back.D, cam.D)
    assert back.camera_name == "tablet_rear" and back.size == cam.size
    info = camera_info_from_yaml(path, None, "camera_optical")
    np.testing.assert_array_equal(np.asarray(info.k).reshape(3, 3), cam.K)


def test_yaml_as_written_by_ros_camera_calibration(tmp_path: Path) -> None:
    # the layout the ROS camera_calibration tool writes (ost.yaml)
    text = """image_width: 640
image_height: 480
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [430.215550, 0.000000, 306.691343, 0.000000, 430.531693, 227.224800, 0.000000, 0.000000, 1.000000]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.337586, 0.111612, -0.000218, -0.000030, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.000000, 0.000000, 0.000000, 0.000000, 1.000000, 0.000000, 0.000000, 0.000000, 1.000000]
projection_matrix:
  rows: 3
  cols: 4
  data: [356.7, 0.000000, 312.1, 0.000000, 0.000000, 388.2, 226.3, 0.000000, 0.000000, 0.000000, 1.000000, 0.000000]
"""
    p = tmp_path / "ost.yaml"
    p.write_text(text)
    cam = PinholeCamera.from_yaml(p)
    assert cam.fx == pytest.approx(430.21555) and cam.D[0] == pytest.approx(-0.337586)
    assert cam.projection[0, 0] == pytest.approx(356.7)


def test_yaml_errors_name_the_file(tmp_path: Path) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text("image_width: 640\nimage_height: 480\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml.*camera_matrix"):
        PinholeCamera.from_yaml(p)
    p.write_text("image_width: 640\nimage_height: 480\ncamera_matrix: {rows: 3, cols: 3, data: [1, 2]}\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml.*camera_matrix"):
        PinholeCamera.from_yaml(p)
    with pytest.raises(ConfigError, match=r"missing.yaml"):
        PinholeCamera.from_yaml(tmp_path / "missing.yaml")
    p.write_text("a: [1, 2\n")
    with pytest.raises(ConfigError, match="YAML"):
        PinholeCamera.from_yaml(p)


def test_scaled_matches_pyrdown_geometry() -> None:
    cam = _cam()
    half = cam.scaled(0.5)
    assert half.size == (320, 240)
    # a 3D point projects to (u + 0.5) / 2 - 0.5 in the half image
    P = np.array([[0.3, -0.2, 2.0], [-1.0, 0.7, 5.0]])
    np.testing.assert_allclose(half.project(P), (cam.project(P) + 0.5) * 0.5 - 0.5, atol=1e-9)
    odd = PinholeCamera(641, 481, K, D).scaled(0.5)
    img = np.zeros((481, 641), np.uint8)
    assert odd.size == (cv2.pyrDown(img).shape[1], cv2.pyrDown(img).shape[0])


def test_check_image_size_and_validation() -> None:
    cam = _cam()
    cam.check_image_size(640, 480, "camera/image_raw")
    with pytest.raises(ConfigError, match=r"camera/image_raw.*1280x720.*640x480"):
        cam.check_image_size(1280, 720, "camera/image_raw")
    with pytest.raises(ConversionError, match="not supported"):
        PinholeCamera(640, 480, K, D, distortion_model="equidistant")
    with pytest.raises(ConversionError, match="fx, fy > 0"):
        PinholeCamera(640, 480, np.zeros((3, 3)), D)
    with pytest.raises(ConversionError, match=r"\(N, 3\)"):
        cam.project(np.zeros((4, 2)))
    with pytest.raises(ConversionError, match="NaN"):
        PinholeCamera(640, 480, K, [np.nan, 0, 0, 0, 0])


def test_float32_and_strided_input_match_float64() -> None:
    rng = np.random.default_rng(16)
    cam = _cam()
    P = _points(rng, 200)
    ref = cam.project(P)
    np.testing.assert_allclose(cam.project(P.astype(np.float32)), ref, atol=2e-3)  # float32 rounding of P
    P4 = np.c_[P, np.ones(len(P))]
    np.testing.assert_array_equal(cam.project(P4[:, :3]), ref)  # non-contiguous view
    uv32, J32 = cam.project_with_jacobian(P.astype(np.float32))
    uv64, J64 = cam.project_with_jacobian(P)
    np.testing.assert_allclose(uv32, uv64, atol=2e-3)
    np.testing.assert_allclose(J32, J64, rtol=1e-4, atol=1e-3)


def test_project_world_behind_camera_and_bad_pose() -> None:
    cam = _cam()
    T = np.eye(4)
    T[2, 3] = -10.0  # world origin 10 m behind the camera
    uv = cam.project_world([[0.0, 0.0, 0.0], [0.0, 0.0, 12.0]], T)
    assert np.all(np.isnan(uv[0])) and np.all(np.isfinite(uv[1]))
    T[0, 0] = np.nan
    with pytest.raises(ConversionError, match="finite 4x4"):
        cam.project_world([[0.0, 0.0, 1.0]], T)


def test_equality() -> None:
    assert _cam() == _cam()
    assert _cam() != _cam(skew=0.5)
    assert _cam() != _cam().scaled(0.5)
    assert PinholeCamera.from_camera_info(camera_to_info(_cam())) == _cam()
