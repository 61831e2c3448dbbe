"""Configuration of ``camera_imu_ingest`` and the factory that builds its sources — pure Python, no rclpy.

The node maps its parameters onto :class:`IngestConfig` (same names, dots
become underscores: ``camera.source`` → ``camera_source``) and calls
:func:`build_sources`.  Keeping this here lets tests build exactly what the
node builds without a ROS graph.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rock_geometry.camera import PinholeCamera
from rock_geometry.errors import ConfigError
from rock_tracking.ingest.camera import ImageFolderSource, V4l2CameraSource, VideoFileSource
from rock_tracking.ingest.camera_info_url import resolve_camera_info_url
from rock_tracking.ingest.iio import DEFAULT_IIO_ROOT, IioImuSource

__all__ = [
    "CAMERA_SOURCES",
    "DEFAULT_CALIBRATION",
    "IMU_SOURCES",
    "IngestConfig",
    "Sources",
    "build_sources",
    "check_calibration",
]

CAMERA_SOURCES = ("v4l2", "video", "folder", "synthetic", "none")
IMU_SOURCES = ("iio", "synthetic", "none")

#: The packaged calibration used when ``camera.calibration_yaml`` is empty (640x480, see config/).
DEFAULT_CALIBRATION = Path(__file__).resolve().parents[2] / "config" / "camera_640x480.yaml"


@dataclass
class IngestConfig:
    """Everything ``camera_imu_ingest`` can be told (units in brackets).

    camera_source: one of :data:`CAMERA_SOURCES`; camera_device: ``/dev/videoN`` or
    index; camera_width / camera_height [px]; camera_fps [Hz] (for video / folder
    sources: pacing, 0 = the file's rate); camera_fourcc ('' = driver default);
    camera_exposure: manual exposure in driver units, < 0 = auto;
    camera_path: video file or image folder; camera_loop; camera_calibration_yaml
    ('' = the site camera for synthetic runs, else :data:`DEFAULT_CALIBRATION`); camera_info_url
    (``file://`` / ``package://``, usb_cam's parameter: takes precedence over camera_calibration_yaml; a
    missing file means "not calibrated yet": no camera_info until ``set_camera_info`` writes it);
    imu_source: one of :data:`IMU_SOURCES`; imu_iio_root; imu_accel_device /
    imu_gyro_device (IIO name or iio:deviceN, '' = auto); imu_rate_hz [Hz];
    synthetic_*: site directory, scenario, duration [s] (0 = default), seed,
    illuminance [lux] (0 = scenario's), playback rate factor, loop.
    """

    camera_source: str = "v4l2"
    camera_device: str = "/dev/video0"
    camera_width: int = 640
    camera_height: int = 480
    camera_fps: float = 30.0
    camera_fourcc: str = "MJPG"
    camera_exposure: float = -1.0
    camera_reconnect_interval_s: float = 1.0
    camera_path: str = ""
    camera_loop: bool = False
    camera_calibration_yaml: str = ""
    camera_info_url: str = ""
    imu_source: str = "iio"
    imu_iio_root: str = DEFAULT_IIO_ROOT
    imu_accel_device: str = ""
    imu_gyro_device: str = ""
    imu_rate_hz: float = 200.0
    synthetic_site_dir: str = ""
    synthetic_scenario: str = "front"
    synthetic_seconds: float = 0.0
    synthetic_seed: int = 0
    synthetic_lux: float = 0.0
    synthetic_rate: float = 1.0
    synthetic_loop: bool = False

    def __post_init__(self) -> None:
        if self.camera_source not in CAMERA_SOURCES:
            raise ConfigError(f"camera.source {self.camera_source!r} is not one of {CAMERA_SOURCES}")
        if self.imu_source not in IMU_SOURCES:
            raise ConfigError(f"imu.source {self.imu_source!r} is not one of {IMU_SOURCES}")


@dataclass
class Sources:
    """What :func:`build_sources` returns: camera / IMU source (None if disabled), calibration, session clock."""

    camera: Any
    imu: Any
    calibration: PinholeCamera | None
    calibration_source: str
    session: Any = None
    clock: Any = None


def check_calibration(cam: PinholeCamera, width: int, height: int, calib_source: str, image_source: str) -> None:
    """Raise ConfigError if the calibration size is not the image size."""
    if (cam.width, cam.height) != (int(width), int(height)):
        raise ConfigError(
            f"camera calibration {calib_source} is for {cam.width}x{cam.height} but {image_source} delivers "
            f"{int(width)}x{int(height)} images; set camera.calibration_yaml to a calibration of this size "
            f"(or camera.width / camera.height to {cam.width}x{cam.height})"
        )


def build_sources(cfg: IngestConfig, base_ns: int) -> Sources:
    """Open the configured sources.  ``base_ns``: node-clock stamp of synthetic time 0 [ns].

    Raises ConfigError (bad path / size mismatch) or the sources' own errors.
    """
    session: Any = None
    clock: Any = None
    if "synthetic" in (cfg.camera_source, cfg.imu_source):
        from rock_sim.session import SessionConfig, SyntheticSession
        from rock_tracking.ingest.synthetic import SessionClock

        if not cfg.synthetic_site_dir:
            raise ConfigError("synthetic sources need synthetic.site_dir (a directory from `rockar sim site`)")
        scfg = SessionConfig(
            scenario=cfg.synthetic_scenario,
            seconds=cfg.synthetic_seconds or None,
            seed=int(cfg.synthetic_seed),
            lux=cfg.synthetic_lux or None,
        )
        session = SyntheticSession.from_site_dir(cfg.synthetic_site_dir, scfg)
        clock = SessionClock(base_ns, session.traj.duration, rate=cfg.synthetic_rate, loop=cfg.synthetic_loop)

    camera: Any = None
    if cfg.camera_source == "v4l2":
        camera = V4l2CameraSource(
            cfg.camera_device,
            cfg.camera_width,
            cfg.camera_height,
            cfg.camera_fps,
            cfg.camera_fourcc,
            None if cfg.camera_exposure < 0 else cfg.camera_exposure,
            cfg.camera_reconnect_interval_s,
        )
    elif cfg.camera_source == "video":
        camera = VideoFileSource(cfg.camera_path, loop=cfg.camera_loop, fps=cfg.camera_fps or None)
    elif cfg.camera_source == "folder":
        camera = ImageFolderSource(cfg.camera_path, fps=cfg.camera_fps or 30.0, loop=cfg.camera_loop)
    elif cfg.camera_source == "synthetic":
        from rock_tracking.ingest.synthetic import SyntheticCameraSource

        camera = SyntheticCameraSource(session, clock)

    calib: PinholeCamera | None = None
    calib_src = ""
    if camera is not None and cfg.camera_info_url:
        path = resolve_camera_info_url(cfg.camera_info_url)
        if path.is_file():
            calib, calib_src = PinholeCamera.from_yaml(path), cfg.camera_info_url
            check_calibration(calib, camera.width, camera.height, calib_src, camera.name)
        else:
            calib_src = f"none: {cfg.camera_info_url} ({path}) does not exist yet; set_camera_info writes it"
    elif camera is not None:
        if cfg.camera_calibration_yaml:
            calib_src = cfg.camera_calibration_yaml
            calib = PinholeCamera.from_yaml(calib_src)
        elif cfg.camera_source == "synthetic":
            calib, calib_src = session.camera, f"site {cfg.synthetic_site_dir}"
        else:
            calib_src = str(DEFAULT_CALIBRATION)
            calib = PinholeCamera.from_yaml(DEFAULT_CALIBRATION)
        check_calibration(calib, camera.width, camera.height, calib_src, camera.name)

    imu: Any = None
    if cfg.imu_source == "iio":
        imu = IioImuSource(
            cfg.imu_iio_root,
            accel_device=cfg.imu_accel_device,
            gyro_device=cfg.imu_gyro_device,
            rate_hz=cfg.imu_rate_hz,
        )
    elif cfg.imu_source == "synthetic":
        from rock_tracking.ingest.synthetic import SyntheticImuSource

        imu = SyntheticImuSource(session, clock)
    return Sources(camera, imu, calib, calib_src, session, clock)
