"""Synthetic session → rosbag2 MCAP (issue 3 §1, §4) with a tiny stand-in renderer.

The real site renderer is tested by its owner; here a ray–plane renderer of a
checkerboard cliff keeps the test fast while exercising stamps, ground truth,
IMU, determinism and both image encodings.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from rock_msgs_py import rosenv

rosenv.apply()

from rock_geometry.camera import PinholeCamera  # noqa: E402
from rock_geometry.errors import ConfigError  # noqa: E402
from rock_msgs_py import contract as C  # noqa: E402
from rock_msgs_py.image import compressed_to_array, image_to_array  # noqa: E402
from rock_msgs_py.pose_msgs import pose_stamped_to_matrix, stamp_to_ns  # noqa: E402
from rock_sim.session import SessionConfig, SyntheticSession, exposure_time_s, write_session_bag  # noqa: E402
from rock_tracking.bag import decode, open_bag  # noqa: E402

T_INIT = np.eye(4)
T_INIT[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
T_INIT[:3, 3] = (0.0, -8.0, 1.6)
TIR = np.array([[-2.0, 0.0, 0.3], [2.0, 0.0, 0.3], [2.0, 0.0, 2.9], [-2.0, 0.0, 2.9]])
CAM = PinholeCamera(160, 120, np.array([[130.0, 0, 80], [0, 130.0, 60], [0, 0, 1]]))


def plane_render(K: np.ndarray, width: int, height: int, T_slope_camera: np.ndarray, **kw: Any) -> np.ndarray:
    """Checkerboard (0.5 m squares) on the plane y = 0, grey sky elsewhere, optional seeded noise."""
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1) @ T_slope_camera[:3, :3].T
    o = T_slope_camera[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = -o[1] / rays[..., 1]
    hit = np.isfinite(s) & (s > 0)
    p = o + np.where(hit, s, 0)[..., None] * rays
    board = ((np.floor(p[..., 0] / 0.5) + np.floor(p[..., 2] / 0.5)) % 2).astype(np.float64)
    img = np.where(hit, 40 + 170 * board, 200.0) * min(1.0, kw.get("illuminance_lux", 6650) / 1000)
    if kw.get("noise") and kw.get("rng") is not None:
        img = img + kw["rng"].normal(0, 3, img.shape)
    return np.repeat(np.clip(img, 0, 255).astype(np.uint8)[..., None], 3, axis=2)


def make(scenario: str = "front", seconds: float | None = 3.0, seed: int = 1, **kw: Any) -> SyntheticSession:
    return SyntheticSession(plane_render, CAM, T_INIT, SessionConfig(scenario, seconds, seed, **kw), tir_corners=TIR)


def test_session_bag_contents(tmp_path) -> None:
    ses = make()
    summary = write_session_bag(ses, tmp_path / "bag", compressed=True, jpeg_quality=85, progress=False)
    assert ses.n_frames == 91  # 3 s at 30 Hz incl. t = 0
    bag = open_bag(tmp_path / "bag")
    by_topic: dict[str, list[Any]] = {}
    log_times: dict[str, list[int]] = {}
    for m in bag.messages():
        by_topic.setdefault(m.topic.lstrip("/"), []).append(decode(m))
        log_times.setdefault(m.topic.lstrip("/"), []).append(m.log_time_ns)
    assert len(by_topic[C.TOPIC_IMAGE_COMPRESSED]) == 91
    assert len(by_topic[C.TOPIC_CAMERA_INFO]) == 91
    assert len(by_topic[C.TOPIC_GT_POSE]) == 91
    assert len(by_topic[C.TOPIC_IMU]) == 601  # 3 s at 200 Hz incl. t = 0
    assert summary["counts"][C.TOPIC_IMU] == 601
    for topic, msgs in by_topic.items():
        st = np.array([stamp_to_ns(m.header.stamp) for m in msgs])
        assert np.all(np.diff(st) > 0), f"{topic} stamps not strictly increasing"
        np.testing.assert_array_equal(st, log_times[topic])
    img_st = [stamp_to_ns(m.header.stamp) for m in by_topic[C.TOPIC_IMAGE_COMPRESSED]]
    gt_st = [stamp_to_ns(m.header.stamp) for m in by_topic[C.TOPIC_GT_POSE]]
    info_st = [stamp_to_ns(m.header.stamp) for m in by_topic[C.TOPIC_CAMERA_INFO]]
    assert img_st == gt_st == info_st
    # camera stamps lag the IMU clock by the configured offset: frame 0 exposes at IMU sample 0
    imu_st = [stamp_to_ns(m.header.stamp) for m in by_topic[C.TOPIC_IMU]]
    assert img_st[0] - imu_st[0] == round(ses.config.camera_time_offset_s * 1e9)
    assert np.allclose(np.diff(img_st), 1e9 / 30, atol=1)
    assert np.all(np.diff(imu_st) == 5_000_000)
    # frames and ground truth
    for i in (0, 45, 90):
        gt = by_topic[C.TOPIC_GT_POSE][i]
        assert gt.header.frame_id == C.FRAME_SLOPE
        np.testing.assert_allclose(pose_stamped_to_matrix(gt), ses.traj.pose(i / 30)[0], atol=1e-9)
        img = compressed_to_array(by_topic[C.TOPIC_IMAGE_COMPRESSED][i])
        assert img.shape == (120, 160, 3)
        ref = ses.render(i).image
        assert np.abs(img.astype(int) - ref.astype(int)).mean() < 6  # JPEG q85
        assert by_topic[C.TOPIC_IMAGE_COMPRESSED][i].header.frame_id == C.FRAME_CAMERA
    assert by_topic[C.TOPIC_GT_POSE][0].pose.position.y == pytest.approx(-8.0, abs=1e-12)  # starts at T_INIT
    info = by_topic[C.TOPIC_CAMERA_INFO][0]
    assert (info.width, info.height) == (160, 120) and np.allclose(np.asarray(info.k).reshape(3, 3), CAM.K)
    imu0 = by_topic[C.TOPIC_IMU][0]
    assert imu0.header.frame_id == C.FRAME_IMU and imu0.orientation_covariance[0] == -1.0
    acc = np.array(
        [[m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z] for m in by_topic[C.TOPIC_IMU]]
    )
    assert np.linalg.norm(acc.mean(axis=0)) == pytest.approx(9.81, abs=0.3)
    # metadata
    meta = summary["timeline"]
    assert meta["phases"][0]["label"] == "init"
    assert (tmp_path / "bag" / "session.json").is_file()


def test_session_raw_images_and_determinism(tmp_path) -> None:
    a = write_session_bag(make(seconds=3.0, seed=4), tmp_path / "a", compressed=False, progress=False)
    b = write_session_bag(make(seconds=3.0, seed=4), tmp_path / "b", compressed=False, progress=False)
    assert a["counts"] == b["counts"]
    ma = list(open_bag(tmp_path / "a").messages())
    mb = list(open_bag(tmp_path / "b").messages())
    # same messages in the same order; compare decoded messages, since rclpy's CDR serializer leaves
    # alignment padding bytes uninitialised (the raw bytes can differ in padding only)
    assert [(m.topic, m.log_time_ns) for m in ma] == [(m.topic, m.log_time_ns) for m in mb]
    assert all(decode(x) == decode(y) for x, y in zip(ma, mb))
    img = decode(next(m for m in ma if m.topic.lstrip("/") == C.TOPIC_IMAGE))
    assert img.encoding == "rgb8" and image_to_array(img).shape == (120, 160, 3)
    c = write_session_bag(make(seconds=3.0, seed=5), tmp_path / "c", compressed=False, progress=False)
    mc = list(open_bag(tmp_path / "c").messages())
    assert not all(decode(x) == decode(y) for x, y in zip(ma, mc))
    assert c["counts"] == a["counts"]


def test_look_away_timeline_has_target_out_of_view_4s() -> None:
    ses = make("look_away", seconds=None, seed=2)
    tl = ses.timeline()
    out = tl["target_out_of_view"]
    assert out and max(t1 - t0 for t0, t1 in out) >= 4.0
    assert tl["target_in_view"][0][0] == 0.0 and tl["target_in_view"][0][1] >= 1.5
    assert tl["target_in_view"][-1][1] == pytest.approx(tl["duration_s"] + 1 / 30, abs=1e-3)
    assert tl["init_hold_max_deviation"]["deg"] < 0.5


def test_low_light_and_blur_and_errors() -> None:
    ses = make("low_light", seconds=None)
    assert ses.config.illuminance_lux == 150.0
    assert exposure_time_s(150.0) == pytest.approx(1 / 30)
    assert exposure_time_s(6650.0) == pytest.approx(0.004)
    # blur follows the angular rate: a fast frame of the look-away turn blurs more than the init hold
    la = make("look_away", seconds=None)
    turn = next(p for p in la.traj.phases if p.label == "turn_away")
    i_turn = int(0.5 * (turn.t0 + turn.t1) * 30)
    assert la.blur_px(i_turn) > 5 * la.blur_px(10)
    with pytest.raises(ConfigError, match="scenario"):
        SessionConfig("nowhere")
    with pytest.raises(ConfigError, match="lux"):
        SessionConfig("front", lux=-3.0)
    with pytest.raises(ConfigError, match="frame index"):
        make().render(10_000)


def test_target_is_the_init_view_patch_and_stays_in_view_in_front() -> None:
    ses = make("front", seconds=None, seed=3)
    pts = ses.target_points()
    assert pts is not None and len(pts) == 63 and np.allclose(pts[:, 1], 0.0)  # on the TIR plane y = 0
    assert ses.target_visible_fraction(np.array([0.0]))[0] == 1.0
    tl = ses.timeline()
    assert tl["target_out_of_view"] == [] and tl["target_visible_fraction_min_in_track"] > 0.5


def test_other_camera_size_and_rate_keep_the_view() -> None:
    """`rockar sim session --size 1280x720 --fps 15`: intrinsics scale with the width, the image stays
    centred, and a world point seen at the site camera's centre is at the new camera's centre."""
    from rock_sim.cli import parse_size
    from rock_sim.session import resized_intrinsics

    K = np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]])
    K2 = resized_intrinsics(K, (640, 480), (1280, 720))
    np.testing.assert_allclose(K2, [[1050.0, 0, 639.5], [0, 1050.0, 359.5], [0, 0, 1]])
    off = np.array([[400.0, 0, 170.0], [0, 410.0, 130.0], [0, 0, 1]])  # principal point 10 px off the centre
    K3 = resized_intrinsics(off, (320, 240), (640, 360))
    assert K3[0, 2] - 319.5 == pytest.approx(2 * (170.0 - 159.5)) and K3[1, 1] == 820.0
    with pytest.raises(ConfigError):
        resized_intrinsics(K, (640, 480), (0, 720))
    assert parse_size("1280x720") == (1280, 720)
    import argparse

    for bad in ("1280", "axb", "4x4"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_size(bad)
    s = make(seconds=3.0, camera_rate_hz=15.0)
    assert s.n_frames == 46 and np.allclose(np.diff(s.frame_times), 1 / 15)
