"""Parameters of the VIO fallback and the pose arbiter (one dataclass, validated).

Every field is also a parameter of the ``vio_fallback`` node with the same name
(``config/vio_fallback.yaml``).  Units are in the field comments.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rock_geometry.errors import ConfigError
from rock_tracking.vio.calibration import (
    DEFAULT_MOUNTING,
    CameraImuCalibration,
    describe_mounting,
    nominal_T_camera_imu,
)

__all__ = ["PARAMETER_DOCS", "VioConfig"]


def _default_T_camera_imu() -> list[float]:
    # No calibration: the named nominal mounting (rock_tracking.vio.calibration.NOMINAL_MOUNTINGS), row-major 4x4.
    return [float(v) for v in nominal_T_camera_imu(DEFAULT_MOUNTING).ravel()]


@dataclass
class VioConfig:
    """VIO + arbiter settings (see :data:`PARAMETER_DOCS` for the meaning and range of each)."""

    # --- sensors (calibration values: a calibration file overrides them, see with_calibration)
    T_camera_imu: list[float] = field(default_factory=_default_T_camera_imu)
    camera_time_offset_s: float = 0.0
    calibrated: bool = False
    online_calibration: bool = False
    online_rotation_sigma_deg: float = 10.0
    online_time_offset_sigma_s: float = 0.05
    online_lever_arm_sigma_m: float = 0.08
    imu_gap_s: float = 0.05
    frame_gap_factor: float = 1.8
    camera_rate_hz: float = 30.0
    gyro_noise_density: float = 1.8e-4
    gyro_bias_random_walk: float = 2.0e-5
    gyro_bias_init_sigma: float = 3.0e-3
    use_accelerometer: bool = True
    gravity: float = 9.81
    accel_noise_density: float = 2.7e-3
    accel_bias_random_walk: float = 3.0e-4
    accel_bias_init_sigma: float = 0.05
    # --- front end
    max_features: int = 160
    min_features: int = 90
    feature_quality: float = 0.005
    feature_min_distance_px: float = 14.0
    klt_window_px: int = 21
    klt_levels: int = 3
    fb_max_px: float = 1.0
    process_scale: float = 0.5
    process_width_px: int = 320
    klt_reference: bool = True
    klt_reference_max_px: float = 3.0
    klt_reference_width_px: int = 640
    dark_mean_threshold: float = 20.0
    low_texture_features: int = 25
    fast_motion_rad_s: float = 2.0
    # --- landmarks and PnP
    min_parallax_deg: float = 1.5
    max_landmarks: int = 400
    pnp_min_landmarks: int = 12
    pnp_reprojection_px: float = 2.5
    pnp_iterations: int = 60
    pixel_sigma_px: float = 1.0
    cast_max_sigma_m: float = 0.1
    # --- filter
    velocity_random_walk: float = 0.02
    velocity_damping_s: float = 1.0
    accel_velocity_decay_s: float = 0.0
    rotation_meas_floor_deg: float = 0.05
    position_meas_floor_m: float = 0.005
    # --- arbiter
    edge_position_sigma_m: float = 0.03
    edge_rotation_sigma_deg: float = 0.3
    edge_tilt_sigma_deg: float = 0.0
    edge_gate_chi2: float = 22.5
    edge_reject_max_frames: int = 15
    relock_max_sigma_m: float = 0.025
    loss_rollback_frames: int = 2
    relock_max_sigma_deg: float = 0.25
    offset_decay_s: float = 0.5
    none_after_s: float = 12.0
    max_position_sigma_m: float = 0.5
    max_rotation_sigma_deg: float = 5.0
    seed: int = 0

    def validate(self, source: str = "VioConfig") -> None:
        """Raise :class:`ConfigError` naming ``source``, the field, its value and the allowed range."""
        for f in dataclasses.fields(self):
            if f.name not in PARAMETER_DOCS:
                continue
            _, rng = PARAMETER_DOCS[f.name]
            v = getattr(self, f.name)
            if rng is None:
                if isinstance(f.default, bool) and not isinstance(v, bool):
                    raise ConfigError(f"{source}: {f.name} must be true or false, got {v!r}")
                continue
            lo, hi = rng
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or not lo <= v <= hi:
                raise ConfigError(f"{source}: {f.name} = {v!r} is outside [{lo}, {hi}]; fix it in vio_fallback.yaml")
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


#: name -> (description with units, (min, max) or None)
PARAMETER_DOCS: dict[str, tuple[str, tuple[float, float] | None]] = {
    "T_camera_imu": (
        "IMU -> camera_optical extrinsic, row-major 4x4; default the nominal mounting rear_camera_imu_as_screen"
        " (calibration value: calibration_file overrides it) [m]",
        None,
    ),
    "camera_time_offset_s": (
        "image stamp minus exposure time on the IMU clock (calibration value; 0 = unknown) [s]",
        (-0.5, 0.5),
    ),
    "calibrated": (
        "T_camera_imu / camera_time_offset_s come from a calibration (set by calibration_file); false = the"
        " nominal mounting, reported in diagnostics and warned at start-up [-]",
        None,
    ),
    "imu_gap_s": (
        "an IMU gap longer than this is a dropout: constant-rate prediction, inflated noise [s]",
        (0.005, 1.0),
    ),
    "frame_gap_factor": ("a frame interval above this x the nominal one is a frame drop [-]", (1.1, 10.0)),
    "camera_rate_hz": ("nominal camera rate [Hz]", (1.0, 240.0)),
    "online_calibration": (
        "refine the camera-IMU rotation, time offset and lever arm in the filter from the edge poses"
        " (OpenVINS-style states); priors: the online_* sigmas without a calibration, 0.5 deg / 2 ms / 5 mm"
        " with one [-]",
        None,
    ),
    "online_rotation_sigma_deg": (
        "online calibration without a calibration: prior 1-sigma of the nominal mounting's rotation [deg]",
        (0.01, 30.0),
    ),
    "online_time_offset_sigma_s": (
        "online calibration without a calibration: prior 1-sigma of the time offset [s]",
        (0.0001, 0.2),
    ),
    "online_lever_arm_sigma_m": (
        "online calibration without a calibration: prior 1-sigma of the lever arm (IMU origin in the camera"
        " frame; the nominal mounting has none) [m]",
        (0.001, 0.5),
    ),
    "gyro_noise_density": (
        "gyro white noise density; default consumer-MEMS datasheet class x1.5 (rockar calibrate imu-noise)"
        " [rad/s/sqrt(Hz)]",
        (0.0, 0.1),
    ),
    "gyro_bias_random_walk": ("gyro bias random walk [rad/s^2/sqrt(Hz)]", (0.0, 0.1)),
    "gyro_bias_init_sigma": ("prior 1-sigma of the gyro bias [rad/s]", (1e-6, 1.0)),
    "use_accelerometer": ("integrate the accelerometer (else a damped constant-velocity model) [-]", None),
    "gravity": ("gravity magnitude [m/s^2]", (9.7, 9.9)),
    "accel_noise_density": (
        "accelerometer white noise density; default consumer-MEMS datasheet class x1.5"
        " (rockar calibrate imu-noise) [m/s^2/sqrt(Hz)]",
        (0.0, 1.0),
    ),
    "accel_bias_random_walk": ("accelerometer bias random walk [m/s^3/sqrt(Hz)]", (0.0, 1.0)),
    "accel_bias_init_sigma": ("prior 1-sigma of the accelerometer bias [m/s^2]", (1e-5, 5.0)),
    "max_features": ("KLT features kept [-]", (10, 2000)),
    "min_features": ("re-detect features below this count [-]", (5, 2000)),
    "feature_quality": ("goodFeaturesToTrack qualityLevel [-]", (1e-5, 0.5)),
    "feature_min_distance_px": ("min distance between features [px, full resolution]", (1.0, 200.0)),
    "klt_window_px": ("KLT window size [px, processing resolution]", (5, 61)),
    "klt_levels": ("KLT pyramid levels [-]", (0, 6)),
    "fb_max_px": ("forward-backward KLT consistency limit [px, processing resolution]", (0.05, 10.0)),
    "process_scale": ("front end runs on the image scaled by this, when process_width_px is 0 [-]", (0.2, 1.0)),
    "process_width_px": (
        "front end runs on the image scaled to this width (never enlarged; 0 = use process_scale) [px]",
        (0, 8192),
    ),
    "klt_reference": (
        "refine each KLT track against the frame it was detected in (no frame-to-frame drift) [-]",
        None,
    ),
    "klt_reference_max_px": (
        "largest correction of that refinement; beyond it the chained position is kept [px, full resolution]",
        (0.1, 20.0),
    ),
    "klt_reference_width_px": (
        "the refinement runs on the image scaled to at most this width (never enlarged; 0 = full size) [px]",
        (0, 8192),
    ),
    "dark_mean_threshold": ("mean grey below this flags a DARK frame [grey levels]", (0.0, 255.0)),
    "low_texture_features": ("fewer tracked features than this flags LOW_TEXTURE [-]", (0, 2000)),
    "fast_motion_rad_s": ("gyro rate above this flags FAST_MOTION [rad/s]", (0.1, 50.0)),
    "min_parallax_deg": ("triangulate a track once its rays differ by this [deg]", (0.1, 30.0)),
    "max_landmarks": ("landmarks kept [-]", (10, 20000)),
    "pnp_min_landmarks": ("PnP needs this many landmarks in view [-]", (6, 1000)),
    "pnp_reprojection_px": ("PnP RANSAC inlier threshold [px, full resolution]", (0.2, 50.0)),
    "pnp_iterations": ("PnP RANSAC iterations [-]", (10, 10000)),
    "pixel_sigma_px": ("feature position 1-sigma [px, full resolution]", (0.05, 20.0)),
    "cast_max_sigma_m": (
        "with a site mesh: ray cast new features from the VIO pose while its position 1-sigma is below this [m]",
        (0.0, 10.0),
    ),
    "velocity_random_walk": ("extra velocity process noise (unmodelled motion) [m/s^2/sqrt(Hz)]", (0.0, 100.0)),
    "velocity_damping_s": ("without the accelerometer, velocity decays with this time constant [s]", (0.01, 100.0)),
    "accel_velocity_decay_s": (
        "with the accelerometer, velocity also decays with this time constant, 0 = off [s]",
        (0.0, 1000.0),
    ),
    "rotation_meas_floor_deg": ("floor of a PnP rotation measurement 1-sigma [deg]", (0.0, 10.0)),
    "position_meas_floor_m": ("floor of a PnP position measurement 1-sigma [m]", (0.0, 10.0)),
    "edge_position_sigma_m": ("floor of an edge pose's position 1-sigma [m]", (1e-4, 10.0)),
    "edge_rotation_sigma_deg": ("floor of an edge pose's rotation 1-sigma [deg]", (1e-3, 30.0)),
    "edge_tilt_sigma_deg": (
        "VIO fusion: floor of the edge tilt (rotation about the horizontal slope axes) 1-sigma,"
        " so gravity from the accelerometer sets the tilt; 0 = edge_rotation_sigma_deg [deg]",
        (0.0, 90.0),
    ),
    "edge_gate_chi2": ("edge poses farther than this (Mahalanobis², 6 dof) from the VIO are rejected [-]", (1.0, 1e6)),
    "edge_reject_max_frames": (
        "after this many rejected edge frames in a row the edge pose is accepted [-]",
        (0, 10000),
    ),
    "loss_rollback_frames": (
        "at a loss the VIO undoes the last this many edge-pose updates (the target leaving the view), 0 = off [-]",
        (0, 30),
    ),
    "relock_max_sigma_m": (
        "a re-lock needs the edge tracker's own position 1-sigma below this (else the pose is not used) [m]",
        (1e-4, 100.0),
    ),
    "relock_max_sigma_deg": (
        "a re-lock needs the edge tracker's own rotation 1-sigma below this (else the pose is not used) [deg]",
        (1e-3, 180.0),
    ),
    "offset_decay_s": (
        "after a loss the output glides from the last edge pose onto the VIO estimate [s]",
        (0.01, 100.0),
    ),
    "none_after_s": ("source becomes NONE this long after the last edge lock [s]", (0.1, 3600.0)),
    "max_position_sigma_m": ("source becomes NONE above this VIO position 1-sigma [m]", (0.001, 100.0)),
    "max_rotation_sigma_deg": ("source becomes NONE above this VIO rotation 1-sigma [deg]", (0.01, 180.0)),
    "seed": ("RNG seed (PnP RANSAC) [-]", (0, 2**31 - 1)),
}
