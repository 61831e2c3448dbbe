"""Pure ingest sources (issue 3 §2): image folder, video file, V4L2 unplug/replug, fake IIO tree, synthetic pacing."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from rock_geometry.camera import PinholeCamera
from rock_geometry.errors import ConfigError
from rock_tracking.ingest.camera import (
    CameraUnavailable,
    ImageFolderSource,
    MonotonicStamper,
    V4l2CameraSource,
    VideoFileSource,
)
from rock_tracking.ingest.config import DEFAULT_CALIBRATION, IngestConfig, build_sources, check_calibration
from rock_tracking.ingest.iio import IioError, IioImuSource, parse_mount_matrix


# ------------------------------------------------------------------------------ image folder
def test_image_folder_in_name_order_rgb_and_skips_broken(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    imgs = [rng.integers(0, 256, (48, 64, 3), dtype=np.uint8) for _ in range(4)]
    for i, im in enumerate(imgs):
        cv2.imwrite(str(tmp_path / f"frame_{i:03d}.png"), im)  # BGR on disk
    (tmp_path / "frame_001b.jpg").write_bytes(b"not a jpeg")  # sorts between 001 and 002
    (tmp_path / "notes.txt").write_text("ignored")
    src = ImageFolderSource(tmp_path, fps=15.0)
    assert (src.width, src.height, src.fps) == (64, 48, 15.0)
    got = []
    while (f := src.read()) is not None:
        got.append(f)
    assert src.finished and src.skipped == 1
    assert [f.index for f in got] == [0, 1, 2, 3]
    for f, im in zip(got, imgs):
        np.testing.assert_array_equal(f.image, im[..., ::-1])  # delivered as RGB, lossless PNG
        assert f.stamp_ns is None and f.T_slope_camera is None


def test_image_folder_loop_and_gray(tmp_path: Path) -> None:
    cv2.imwrite(str(tmp_path / "a.png"), np.full((10, 12), 77, np.uint8))
    src = ImageFolderSource(tmp_path, loop=True)
    frames = [src.read() for _ in range(3)]
    assert all(f is not None and f.image.shape == (10, 12, 3) and (f.image == 77).all() for f in frames)
    assert [f.index for f in frames] == [0, 1, 2] and not src.finished


def test_image_folder_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        ImageFolderSource(tmp_path / "missing")
    with pytest.raises(ConfigError, match="no images"):
        ImageFolderSource(tmp_path)


# ------------------------------------------------------------------------------ video file
def test_video_file_frames_and_rate(tmp_path: Path) -> None:
    path = tmp_path / "clip.avi"
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 12.0, (64, 48))
    assert wr.isOpened()
    levels = [20 * (i + 1) for i in range(8)]
    for lv in levels:
        frame = np.zeros((48, 64, 3), np.uint8)
        frame[..., 2] = lv  # red channel in BGR order
        wr.write(frame)
    wr.release()
    src = VideoFileSource(path)
    assert (src.width, src.height) == (64, 48) and src.fps == pytest.approx(12.0)
    got = []
    while (f := src.read()) is not None:
        got.append(f)
    assert src.finished and len(got) == len(levels)
    red = [float(f.image[..., 0].mean()) for f in got]
    np.testing.assert_allclose(red, levels, atol=4)  # MJPEG is lossy; RGB order: red first
    assert all(float(f.image[..., 2].mean()) < 5 for f in got)
    looped = VideoFileSource(path, loop=True, fps=30.0)
    assert looped.fps == 30.0 and sum(looped.read() is not None for _ in range(20)) == 20


def test_video_file_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        VideoFileSource(tmp_path / "none.mp4")
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"\x00" * 100)
    with pytest.raises(CameraUnavailable, match="cannot open"):
        VideoFileSource(bad)


# ------------------------------------------------------------------------------ V4L2 with a fake capture
class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class FakeDevice:
    """A USB camera that can be unplugged: captures opened while plugged deliver frames until unplug."""

    def __init__(self) -> None:
        self.plugged = True
        self.generation = 0
        self.frames = 0
        self.opened: list[tuple[Any, int]] = []
        self.props: dict[int, float] = {}

    def factory(self, device: Any, api: int) -> FakeCapture:
        self.opened.append((device, api))
        return FakeCapture(self)


class FakeCapture:
    def __init__(self, dev: FakeDevice) -> None:
        self.dev = dev
        self.gen = dev.generation
        self.ok = dev.plugged
        self.released = False

    def isOpened(self) -> bool:
        return self.ok

    def set(self, prop: int, value: float) -> bool:
        if prop == cv2.CAP_PROP_EXPOSURE:
            return False  # this driver has no manual exposure
        self.dev.props[prop] = value
        return True

    def get(self, prop: int) -> float:
        return self.dev.props.get(prop, 0.0)

    def read(self) -> tuple[bool, np.ndarray | None]:
        if not self.dev.plugged or self.gen != self.dev.generation or self.released:
            return False, None
        self.dev.frames += 1
        img = np.zeros((480, 640, 3), np.uint8)
        img[..., 0] = self.dev.frames % 256  # blue in BGR
        return True, img

    def release(self) -> None:
        self.released = True


def test_v4l2_unplug_and_replug_reconnects_without_restart() -> None:
    dev = FakeDevice()
    clock = FakeClock()
    src = V4l2CameraSource(
        "/dev/video2",
        640,
        480,
        30.0,
        "MJPG",
        exposure=50.0,
        reconnect_interval_s=0.5,
        capture_factory=dev.factory,
        clock=clock,
    )
    f0 = src.read()
    assert f0 is not None and f0.image.shape == (480, 640, 3) and f0.image[0, 0, 2] == 1  # BGR -> RGB
    assert dev.opened == [("/dev/video2", cv2.CAP_V4L2)]
    assert dev.props[cv2.CAP_PROP_FOURCC] == cv2.VideoWriter.fourcc(*"MJPG")
    assert src.settings_applied["width"] == 640 and "exposure" not in src.settings_applied
    assert src.read() is not None
    # unplug: the grab fails, the capture is released, reads return None without blocking
    dev.plugged = False
    dev.generation += 1
    assert src.read() is None
    assert not src.connected and src.disconnects == 1 and "unplugged" in src.last_error
    assert src.read() is None and len(dev.opened) == 1  # no re-open before the interval
    clock.t = 0.6
    assert src.read() is None and len(dev.opened) == 2 and src.failed_opens == 1  # still unplugged
    # replug: the next attempt after the interval opens it again and frames flow
    dev.plugged = True
    clock.t = 0.8
    assert src.read() is None  # interval since the last attempt not over yet
    clock.t = 1.2
    f = src.read()
    assert f is not None and src.connected and src.connects == 2 and not src.finished
    assert f.index == 2  # the frame counter continues across the reconnect
    src.close()


def test_v4l2_device_index_and_validation() -> None:
    dev = FakeDevice()
    src = V4l2CameraSource("1", capture_factory=dev.factory, clock=FakeClock())
    assert src.device == 1 and src.read() is not None
    with pytest.raises(ConfigError, match="fourcc"):
        V4l2CameraSource(0, fourcc="MJPEG")
    with pytest.raises(ConfigError, match="fps"):
        V4l2CameraSource(0, fps=0.0)


def test_monotonic_stamper() -> None:
    st = MonotonicStamper()
    assert [st.stamp(t) for t in (10, 20, 20, 15, 30)] == [10, 20, 21, 22, 30]
    assert st.corrections == 2


# ------------------------------------------------------------------------------ IIO
def make_iio(root: Path, *, combined: bool = False) -> tuple[Path, Path]:
    """A fake /sys/bus/iio/devices tree: a BMI160-like accel (+ mount matrix) and gyro."""
    acc = root / "iio:device0"
    gyr = acc if combined else root / "iio:device1"
    names = ((acc, "bmi160"),) if combined else ((acc, "bmi160_accel"), (gyr, "bmi160_gyro"))
    for d, name in names:
        d.mkdir(parents=True, exist_ok=True)
        (d / "name").write_text(name + "\n")
    (root / "iio:device9").mkdir()  # an unrelated ADC
    (root / "iio:device9" / "name").write_text("ads1015\n")
    (root / "iio:device9" / "in_voltage0_raw").write_text("12\n")
    (acc / "in_accel_scale").write_text("0.000598550\n")  # m/s² per LSB (±2 g, 16 bit)
    for ax, raw in zip("xyz", (100, 16384, -50)):
        (acc / f"in_accel_{ax}_raw").write_text(f"{raw}\n")
    (acc / "in_accel_mount_matrix").write_text("1, 0, 0; 0, -1, 0; 0, 0, -1\n")
    (gyr / "in_anglvel_x_scale").write_text("0.001065264\n")  # rad/s per LSB (±2000 dps)
    (gyr / "in_anglvel_y_scale").write_text("0.001065264\n")
    (gyr / "in_anglvel_z_scale").write_text("0.001065264\n")
    (gyr / "in_anglvel_offset").write_text("2\n")
    for ax, raw in zip("xyz", (10, -20, 0)):
        (gyr / f"in_anglvel_{ax}_raw").write_text(f"{raw}\n")
    return acc, gyr


def test_iio_fake_tree_values_updates_and_device_loss(tmp_path: Path) -> None:
    acc, gyr = make_iio(tmp_path)
    clock = FakeClock()
    src = IioImuSource(tmp_path, rate_hz=200.0, retry_interval_s=1.0, clock=clock)
    assert src.name == "iio:iio:device0+iio:device1"
    s = src.read()
    assert s is not None and s.stamp_ns is None
    np.testing.assert_allclose(s.accel, [100 * 0.00059855, -16384 * 0.00059855, 50 * 0.00059855], rtol=1e-9)
    np.testing.assert_allclose(s.gyro, np.array([12, -18, 2]) * 0.001065264, rtol=1e-9)
    # the driver updates the values: the next poll sees them
    (acc / "in_accel_z_raw").write_text("16000\n")
    assert src.read().accel[2] == pytest.approx(-16000 * 0.00059855)
    # the gyro value becomes unreadable (device gone): None, counted, then recovery after the interval
    (gyr / "in_anglvel_y_raw").write_text("garbage\n")
    assert src.read() is None and src.failures == 1 and not src.connected
    (gyr / "in_anglvel_y_raw").write_text("-20\n")
    assert src.read() is None  # waits for the retry interval
    clock.t = 1.5
    s = src.read()
    assert s is not None and src.reopens == 1 and s.gyro[1] == pytest.approx(-18 * 0.001065264)
    src.close()


def test_iio_combined_device_and_named_selection(tmp_path: Path) -> None:
    make_iio(tmp_path, combined=True)
    src = IioImuSource(tmp_path, accel_device="bmi160", gyro_device="iio:device0")
    assert src.name == "iio:iio:device0" and src.read() is not None


def test_iio_errors_name_the_fix(tmp_path: Path) -> None:
    with pytest.raises(IioError, match=r"imu.iio_root"):
        IioImuSource(tmp_path / "nope")
    make_iio(tmp_path)
    with pytest.raises(IioError, match=r"no IIO 'lsm6dso' device with in_anglvel_x_raw .*bmi160_gyro"):
        IioImuSource(tmp_path, gyro_device="lsm6dso")
    (tmp_path / "iio:device0" / "in_accel_scale").unlink()
    with pytest.raises(IioError, match="in_accel_scale"):
        IioImuSource(tmp_path)
    with pytest.raises(IioError, match="3x3"):
        parse_mount_matrix("1, 0; 0, 1")
    with pytest.raises(ConfigError, match="rate_hz"):
        IioImuSource(tmp_path, rate_hz=0)


# ------------------------------------------------------------------------------ config / calibration
def test_calibration_size_mismatch_is_a_clear_error(tmp_path: Path) -> None:
    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((240, 320, 3), np.uint8))
    cfg = IngestConfig(camera_source="folder", camera_path=str(tmp_path), imu_source="none")
    with pytest.raises(ConfigError, match=r"is for 640x480 but folder:.* delivers 320x240 .*camera.calibration_yaml"):
        build_sources(cfg, 0)
    small = tmp_path / "cam320.yaml"
    PinholeCamera(320, 240, np.array([[260.0, 0, 160], [0, 260.0, 120], [0, 0, 1]])).to_yaml(small)
    cfg.camera_calibration_yaml = str(small)
    src = build_sources(cfg, 0)
    assert src.calibration.width == 320 and src.imu is None and src.camera.width == 320
    assert DEFAULT_CALIBRATION.is_file()
    check_calibration(src.calibration, 320, 240, "x", "y")
    with pytest.raises(ConfigError, match=r"camera.source"):
        IngestConfig(camera_source="webcam")


# ------------------------------------------------------------------------------ synthetic pacing
def test_synthetic_sources_pace_skip_and_stamp() -> None:
    from rock_sim.session import SessionConfig, SyntheticSession
    from rock_tracking.ingest.synthetic import SessionClock, SyntheticCameraSource, SyntheticImuSource

    T0 = np.eye(4)
    T0[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]
    cam = PinholeCamera(32, 24, np.array([[30.0, 0, 16], [0, 30.0, 12], [0, 0, 1]]))

    def render(K, w, h, T, **kw):
        return np.full((h, w, 3), int(128 + 100 * T[0, 3]) % 256, np.uint8)

    ses = SyntheticSession(render, cam, T0, SessionConfig("front", 3.0, seed=2))
    wall = FakeClock()
    clock = SessionClock(base_ns=5_000_000_000, duration=ses.traj.duration, clock=wall)
    cs, imu = SyntheticCameraSource(ses, clock), SyntheticImuSource(ses, clock)
    f0 = cs.read()
    assert f0 is not None and f0.index == 0 and f0.T_slope_camera is not None
    assert f0.stamp_ns == 5_000_000_000 + 12_000_000  # camera offset kept
    assert cs.read() is None and cs.next_due_s() == pytest.approx(1 / 30)
    wall.t = 0.5  # rendering stalled for half a second: jump to the newest due frame
    f = cs.read()
    assert f.index == 15 and cs.skipped == 14
    np.testing.assert_allclose(f.T_slope_camera, ses.pose(15))
    samples = imu.read_due()
    assert len(samples) == 101 and samples[0].stamp_ns == 5_000_000_000
    assert np.all(np.diff([s.stamp_ns for s in samples]) == 5_000_000)
    np.testing.assert_array_equal(samples[7].gyro, ses.imu().gyro[7])
    wall.t = 10.0
    last = cs.read()
    assert last.index == ses.n_frames - 1 and cs.read() is None and cs.finished
    assert len(imu.read_due()) == 601 - 101 and imu.finished


def test_synthetic_loop_keeps_stamps_increasing() -> None:
    from rock_sim.session import SessionConfig, SyntheticSession
    from rock_tracking.ingest.synthetic import SessionClock, SyntheticCameraSource, SyntheticImuSource

    T0 = np.eye(4)
    T0[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]
    cam = PinholeCamera(16, 12, np.array([[15.0, 0, 8], [0, 15.0, 6], [0, 0, 1]]))
    ses = SyntheticSession(
        lambda K, w, h, T, **kw: np.zeros((h, w, 3), np.uint8), cam, T0, SessionConfig("front", 3.0, motion_blur=False)
    )
    wall = FakeClock()
    clock = SessionClock(base_ns=0, duration=ses.traj.duration, loop=True, clock=wall)
    cs, imu = SyntheticCameraSource(ses, clock), SyntheticImuSource(ses, clock)
    stamps, imu_stamps = [], []
    for k in range(300):  # 10 s of wall time: three laps of the 3 s session plus the pauses
        wall.t = k / 30
        if (f := cs.read()) is not None:
            stamps.append(f.stamp_ns)
        imu_stamps += [s.stamp_ns for s in imu.read_due()]
    assert len(stamps) > 2 * ses.n_frames and not cs.finished
    assert np.all(np.diff(stamps) > 0) and np.all(np.diff(imu_stamps) > 0)
    assert ses.blur_px(45) == 0.0
