"""Parameters of the VIO fallback and the pose arbiter (one dataclass, validated).

Every field is also a parameter of the ``vio_fallback`` node with the same name
(``config/vio_fallback.yaml`` and ``docs/PARAMETERS.md`` are generated from these fields).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from rock_geometry.errors import ConfigError
from rock_msgs_py.paramspec import GROUP_CALIBRATION, check_fields, param
from rock_tracking.vio.calibration import (
    DEFAULT_MOUNTING,
    CameraImuCalibration,
    describe_mounting,
    nominal_T_camera_imu,
)

__all__ = ["VioConfig"]


def _default_T_camera_imu() -> list[float]:
    # No calibration: the named nominal mounting (rock_tracking.vio.calibration.NOMINAL_MOUNTINGS), row-major 4x4.
    return [float(v) for v in nominal_T_camera_imu(DEFAULT_MOUNTING).ravel()]


@dataclass
class VioConfig:
    """VIO + arbiter settings: the schema of the ``vio_fallback`` node's VIO section.

    The fields in group ``calibration`` are calibration values: a calibration file overrides them
    (:meth:`with_calibration`).
    """

    T_camera_imu: list[float] = param(
        _default_T_camera_imu(),
        "IMU -> camera_optical extrinsic, row-major 4x4; default the nominal mounting rear_camera_imu_as_screen"
        " (calibration value: calibration_file overrides it)",
        unit="m",
        read_only=True,
        group=GROUP_CALIBRATION,
    )
    camera_time_offset_s: float = param(
        0.0,
        "image stamp minus exposure time on the IMU clock (calibration value; 0 = unknown)",
        unit="s",
        range=(-0.5, 0.5),
        group=GROUP_CALIBRATION,
    )
    calibrated: bool = param(
        False,
        "T_camera_imu / camera_time_offset_s come from a calibration (set by calibration_file); false = the nominal"
        " mounting, reported in diagnostics and warned at start-up",
        read_only=True,
        group=GROUP_CALIBRATION,
    )
    online_calibration: bool = param(
        False,
        "refine the camera-IMU rotation, time offset and lever arm in the filter from the edge poses"
        " (OpenVINS-style states); priors: the online_* sigmas without a calibration, 0.5 deg / 2 ms / 5 mm with one",
    )
    online_rotation_sigma_deg: float = param(
        10.0,
        "online calibration without a calibration: prior 1-sigma of the nominal mounting's rotation",
        unit="deg",
        range=(0.01, 30.0),
    )
    online_time_offset_sigma_s: float = param(
        0.05,
        "online calibration without a calibration: prior 1-sigma of the time offset",
        unit="s",
        range=(0.0001, 0.2),
    )
    online_lever_arm_sigma_m: float = param(
        0.08,
        "online calibration without a calibration: prior 1-sigma of the lever arm (IMU origin in the camera frame;"
        " the nominal mounting has none)",
        unit="m",
        range=(0.001, 0.5),
    )
    calib_lever_arm_converged_sigma_m: float = param(
        0.035,
        "online calibration: calib_converged also needs the lever arm's 1-sigma at or below this (0 = the rotation and"
        " time offset only); past calib_converged_max_lock_s of lock the lever arm is reported not observed instead",
        unit="m",
        range=(0.0, 0.5),
    )
    calib_converged_max_lock_s: float = param(
        45.0,
        "online calibration: lock time after which calib_converged no longer waits for the lever arm (the rotation and"
        " time offset must still have converged); the status then says the lever arm was not observed",
        unit="s",
        range=(1.0, 3600.0),
    )
    imu_gap_s: float = param(
        0.05,
        "an IMU gap longer than this is a dropout: constant-rate prediction, inflated noise",
        unit="s",
        range=(0.005, 1.0),
    )
    frame_gap_factor: float = param(
        1.8, "a frame interval above this x the nominal one is a frame drop", range=(1.1, 10.0)
    )
    camera_rate_hz: float = param(30.0, "nominal camera rate", unit="Hz", range=(1.0, 240.0))
    gyro_noise_density: float = param(
        0.00018,
        "gyro white noise density; default consumer-MEMS datasheet class x1.5 (rockar calibrate imu-noise)",
        unit="rad/s/sqrt(Hz)",
        range=(0.0, 0.1),
        group=GROUP_CALIBRATION,
    )
    gyro_bias_random_walk: float = param(
        2e-05, "gyro bias random walk", unit="rad/s^2/sqrt(Hz)", range=(0.0, 0.1), group=GROUP_CALIBRATION
    )
    gyro_bias_init_sigma: float = param(0.003, "prior 1-sigma of the gyro bias", unit="rad/s", range=(1e-06, 1.0))
    use_accelerometer: bool = param(True, "integrate the accelerometer (else a damped constant-velocity model)")
    gravity: float = param(9.81, "gravity magnitude", unit="m/s^2", range=(9.7, 9.9))
    accel_noise_density: float = param(
        0.0027,
        "accelerometer white noise density; default consumer-MEMS datasheet class x1.5 (rockar calibrate imu-noise)",
        unit="m/s^2/sqrt(Hz)",
        range=(0.0, 1.0),
        group=GROUP_CALIBRATION,
    )
    accel_bias_random_walk: float = param(
        0.0003, "accelerometer bias random walk", unit="m/s^3/sqrt(Hz)", range=(0.0, 1.0), group=GROUP_CALIBRATION
    )
    accel_bias_init_sigma: float = param(
        0.05, "prior 1-sigma of the accelerometer bias", unit="m/s^2", range=(1e-05, 5.0)
    )
    max_features: int = param(160, "KLT features kept", range=(10, 2000))
    min_features: int = param(90, "re-detect features below this count", range=(5, 2000))
    feature_quality: float = param(0.005, "goodFeaturesToTrack qualityLevel", range=(1e-05, 0.5))
    feature_min_distance_px: float = param(
        14.0, "min distance between features (at full resolution)", unit="px", range=(1.0, 200.0)
    )
    klt_window_px: int = param(21, "KLT window size (at processing resolution)", unit="px", range=(5, 61))
    klt_levels: int = param(3, "KLT pyramid levels", range=(0, 6))
    fb_max_px: float = param(
        1.0, "forward-backward KLT consistency limit (at processing resolution)", unit="px", range=(0.05, 10.0)
    )
    process_scale: float = param(
        0.5, "front end runs on the image scaled by this, when process_width_px is 0", range=(0.2, 1.0)
    )
    process_width_px: int = param(
        320,
        "front end runs on the image scaled to this width (never enlarged; 0 = use process_scale)",
        unit="px",
        range=(0, 8192),
    )
    klt_reference: bool = param(
        True, "refine each KLT track against the frame it was detected in (no frame-to-frame drift)"
    )
    klt_reference_max_px: float = param(
        3.0,
        "largest correction of that refinement; beyond it the chained position is kept (at full resolution)",
        unit="px",
        range=(0.1, 20.0),
    )
    klt_reference_width_px: int = param(
        640,
        "the refinement runs on the image scaled to at most this width (never enlarged; 0 = full size)",
        unit="px",
        range=(0, 8192),
    )
    klt_locked_reference_every: int = param(
        1,
        "while the edge tracker holds the lock (the landmarks come from its pose), run the reference refinement on"
        " one front-end run in this many (1 = every run; VIO / NONE frames always run it)",
        range=(1, 100),
    )
    klt_locked_backward_every: int = param(
        2,
        "while the edge tracker holds the lock, run the backward (forward-backward outlier) KLT on one front-end run"
        " in this many (1 = every run; VIO / NONE frames always run it); 2: no worse on the look-away A/B, ~10 %"
        " less CPU per locked frame (docs/bench/vio_profile.md)",
        range=(1, 100),
    )
    dark_mean_threshold: float = param(
        20.0, "mean grey below this flags a DARK frame", unit="grey levels", range=(0.0, 255.0)
    )
    low_texture_features: int = param(25, "fewer tracked features than this flags LOW_TEXTURE", range=(0, 2000))
    fast_motion_rad_s: float = param(2.0, "gyro rate above this flags FAST_MOTION", unit="rad/s", range=(0.1, 50.0))
    min_parallax_deg: float = param(
        1.5, "triangulate a track once its rays differ by this", unit="deg", range=(0.1, 30.0)
    )
    max_landmarks: int = param(400, "landmarks kept", range=(10, 20000))
    pnp_min_landmarks: int = param(12, "PnP needs this many landmarks in view", range=(6, 1000))
    pnp_reprojection_px: float = param(
        2.5, "PnP RANSAC inlier threshold (at full resolution)", unit="px", range=(0.2, 50.0)
    )
    pnp_iterations: int = param(60, "PnP RANSAC iterations", range=(10, 10000))
    pixel_sigma_px: float = param(1.0, "feature position 1-sigma (at full resolution)", unit="px", range=(0.05, 20.0))
    cast_max_sigma_m: float = param(
        0.1,
        "with a site mesh: ray cast new features from the VIO pose while its position 1-sigma is below this",
        unit="m",
        range=(0.0, 10.0),
    )
    window_size: int = param(
        10,
        "with a site mesh, out of view: camera clones in the sliding window that new landmarks are anchored to "
        "(0 = off: ray-cast landmarks are fixed points; the look-away sessions of the benches use at most five)",
        range=(0, 20),
    )
    window_keyframe_fraction: float = param(
        0.6,
        "sliding window: a new clone (and new ray-cast landmarks) when fewer than this fraction of the tracked "
        "features have a landmark",
        range=(0.0, 1.0),
    )
    window_pixel_sigma_px: float = param(
        15.0,
        "sliding window: a feature's 1-sigma in its reprojection update (in the camera's pixels; far above "
        "pixel_sigma_px since a KLT track's error is much the same from frame to frame and the frames are not "
        "independent)",
        unit="px",
        range=(0.05, 50.0),
    )
    window_refine_calibration: bool = param(
        False,
        "sliding window: with online calibration, its updates also refine the camera-IMU extrinsic and time offset "
        "(else they only consider them)",
    )
    window_recast: bool = param(
        True,
        "sliding window: a marginalised clone's landmarks are dropped (and cast again from a newer clone) "
        "instead of kept as fixed points",
    )
    window_keyframe_min_frames: int = param(
        5, "sliding window: at least this many frames between clones", range=(1, 1000)
    )
    velocity_random_walk: float = param(
        0.02, "extra velocity process noise (unmodelled motion)", unit="m/s^2/sqrt(Hz)", range=(0.0, 100.0)
    )
    velocity_damping_s: float = param(
        1.0, "without the accelerometer, velocity decays with this time constant", unit="s", range=(0.01, 100.0)
    )
    rotation_meas_floor_deg: float = param(
        0.05, "floor of a PnP rotation measurement 1-sigma", unit="deg", range=(0.0, 10.0)
    )
    position_meas_floor_m: float = param(
        0.005, "floor of a PnP position measurement 1-sigma", unit="m", range=(0.0, 10.0)
    )
    edge_position_sigma_m: float = param(
        0.03, "floor of an edge pose's position 1-sigma", unit="m", range=(0.0001, 10.0)
    )
    edge_rotation_sigma_deg: float = param(
        0.3, "floor of an edge pose's rotation 1-sigma", unit="deg", range=(0.001, 30.0)
    )
    edge_gate_chi2: float = param(
        22.5, "edge poses farther than this (Mahalanobis², 6 dof) from the VIO are rejected", range=(1.0, 1000000.0)
    )
    edge_reject_max_frames: int = param(
        15, "after this many rejected edge frames in a row the edge pose is accepted", range=(0, 10000)
    )
    relock_max_sigma_m: float = param(
        0.025,
        "a re-lock needs the edge tracker's own position 1-sigma below this (else the pose is not used)",
        unit="m",
        range=(0.0001, 100.0),
    )
    loss_rollback_frames: int = param(
        2,
        "at a loss the VIO undoes the last this many edge-pose updates (the target leaving the view), 0 = off",
        range=(0, 30),
    )
    relock_max_sigma_deg: float = param(
        0.25,
        "a re-lock needs the edge tracker's own rotation 1-sigma below this (else the pose is not used)",
        unit="deg",
        range=(0.001, 180.0),
    )
    offset_decay_s: float = param(
        0.5,
        "after a loss the output glides from the last edge pose onto the VIO estimate",
        unit="s",
        range=(0.01, 100.0),
    )
    none_after_s: float = param(
        12.0, "source becomes NONE this long after the last edge lock", unit="s", range=(0.1, 3600.0)
    )
    max_position_sigma_m: float = param(
        0.5, "source becomes NONE above this VIO position 1-sigma", unit="m", range=(0.001, 100.0)
    )
    max_rotation_sigma_deg: float = param(
        5.0, "source becomes NONE above this VIO rotation 1-sigma", unit="deg", range=(0.01, 180.0)
    )
    seed: int = param(0, "RNG seed (PnP RANSAC)", range=(0, 2147483647))

    def validate(self, source: str = "VioConfig") -> None:
        """Raise :class:`ConfigError` naming ``source``, the field, its value and the allowed range."""
        check_fields(self, source, "fix it in vio_fallback.yaml")
        T = np.asarray(self.T_camera_imu, dtype=np.float64)
        if T.size != 16 or not np.all(np.isfinite(T)):
            raise ConfigError(f"{source}: T_camera_imu must be 16 finite numbers (row-major 4x4), got {T.size}")
        R = T.reshape(4, 4)[:3, :3]
        if np.max(np.abs(R.T @ R - np.eye(3))) > 1e-5 or np.linalg.det(R) < 0:
            raise ConfigError(f"{source}: T_camera_imu rotation is not orthonormal; give a rigid transform")
        if self.min_features > self.max_features:
            raise ConfigError(f"{source}: min_features {self.min_features} > max_features {self.max_features}")

    def __post_init__(self) -> None:
        self.validate()

    @property
    def T_camera_imu_matrix(self) -> np.ndarray:
        """``T_camera_imu`` as a 4x4 array (IMU coords -> camera_optical)."""
        return np.asarray(self.T_camera_imu, dtype=np.float64).reshape(4, 4)

    @property
    def calibration_label(self) -> str:
        """``calibrated`` or ``uncalibrated: nominal mounting PRESET`` (for diagnostics and warnings)."""
        if self.calibrated:
            return "calibrated"
        return f"uncalibrated: nominal mounting {describe_mounting(self.T_camera_imu)}"

    def with_calibration(self, cal: CameraImuCalibration) -> VioConfig:
        """A copy with the calibration's values (those it gives) and ``calibrated`` set."""
        out = dataclasses.replace(self)
        if cal.T_camera_imu is not None:
            out.T_camera_imu = [float(v) for v in np.asarray(cal.T_camera_imu).ravel()]
        if cal.camera_time_offset_s is not None:
            out.camera_time_offset_s = float(cal.camera_time_offset_s)
        for key in ("gyro_noise_density", "accel_noise_density", "gyro_bias_random_walk", "accel_bias_random_walk"):
            if getattr(cal, key) is not None:
                setattr(out, key, float(getattr(cal, key)))
        out.calibrated = True
        out.validate(f"calibration {cal.source or '(in memory)'}")
        return out

    @classmethod
    def from_dict(cls, values: dict[str, Any], source: str = "VioConfig") -> VioConfig:
        """Build from a dict (unknown keys raise ConfigError naming them)."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ConfigError(f"{source}: unknown VIO parameters {unknown}; known: {sorted(names)}")
        cfg = cls(**values)
        cfg.validate(source)
        return cfg
