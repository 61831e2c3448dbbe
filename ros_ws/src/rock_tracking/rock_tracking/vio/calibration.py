"""Camera–IMU calibration values of the VIO, kept apart from its tuning (issue 24), no rclpy.

A *calibration file* (YAML, written by ``rockar calibrate camera-imu`` / ``imu-noise``, read by the
``vio_fallback`` node's ``calibration_file`` parameter) holds what belongs to one tablet::

    rockar_calibration: 1
    T_camera_imu: [16 numbers]       # IMU -> camera_optical, row-major 4x4 [m]
    camera_time_offset_s: 0.012      # image stamp minus exposure time, IMU clock [s]
    gyro_noise_density: 1.7e-4       # optional, from the Allan variance [rad/s/sqrt(Hz)]
    accel_noise_density: 2.0e-3      # optional [m/s^2/sqrt(Hz)]
    gyro_bias_random_walk: 2.0e-5    # optional [rad/s^2/sqrt(Hz)]
    accel_bias_random_walk: 3.0e-4   # optional [m/s^3/sqrt(Hz)]
    estimated: {rotation: true, time_offset: true, lever_arm: false, noise: false}
    source: "rockar calibrate camera-imu session.mcap"

Any key left out keeps the VIO's value.  Without a calibration the VIO runs on a *nominal mounting*
(:data:`NOMINAL_MOUNTINGS`) with a zero time offset and says so (``calibration`` in its diagnostics).
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from rock_geometry.errors import ConfigError

__all__ = [
    "DEFAULT_MOUNTING",
    "NOMINAL_MOUNTINGS",
    "CameraImuCalibration",
    "describe_mounting",
    "describe_online_calibration",
    "load_calibration",
    "nominal_T_camera_imu",
    "resolve_path",
]

F64 = NDArray[np.float64]
FORMAT_VERSION = 1
NOISE_KEYS = ("gyro_noise_density", "accel_noise_density", "gyro_bias_random_walk", "accel_bias_random_walk")
ESTIMATED_KEYS = ("rotation", "time_offset", "lever_arm", "noise")


def _mounting(R: list[list[float]]) -> F64:
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=np.float64)
    return T


#: Named nominal mountings (IMU -> camera_optical, no lever arm) for a tablet without a calibration:
#:
#: - ``rear_camera_imu_as_screen``: Android / iOS sensor axes (x right, y up along the screen, z out of the
#:   screen towards the user) and the rear camera, whose optical frame is x right, y down, z out of the back;
#: - ``front_camera_imu_as_screen``: the same sensor axes and the front (selfie) camera, optical z towards
#:   the user, x to the user's left as seen in the un-mirrored image;
#: - ``identity``: IMU axes already given in the camera optical frame (a driver that rotates them).
NOMINAL_MOUNTINGS: dict[str, F64] = {
    "rear_camera_imu_as_screen": _mounting([[1, 0, 0], [0, -1, 0], [0, 0, -1]]),
    "front_camera_imu_as_screen": _mounting([[-1, 0, 0], [0, -1, 0], [0, 0, 1]]),
    "identity": np.eye(4),
}
DEFAULT_MOUNTING = "rear_camera_imu_as_screen"


def nominal_T_camera_imu(name: str = DEFAULT_MOUNTING) -> F64:
    """The 4x4 ``T_camera_imu`` of a named nominal mounting (ConfigError listing the names)."""
    if name not in NOMINAL_MOUNTINGS:
        raise ConfigError(f"unknown nominal mounting {name!r}; known: {sorted(NOMINAL_MOUNTINGS)}")
    return NOMINAL_MOUNTINGS[name].copy()


def describe_mounting(T_camera_imu: Any, tol: float = 1e-9) -> str:
    """The preset name of an extrinsic (4x4 or 16 numbers), or ``"custom"`` if it is none of them."""
    T = np.asarray(T_camera_imu, dtype=np.float64).reshape(4, 4)
    for name, M in NOMINAL_MOUNTINGS.items():
        if np.max(np.abs(T - M)) <= tol:
            return name
    return "custom"


def resolve_path(value: str) -> Path:
    """A file path, or ``pkg://PACKAGE/REL`` (next to the Python package, or in ``share/PACKAGE``)."""
    if not value.startswith("pkg://"):
        return Path(value).expanduser()
    package, _, rel = value[len("pkg://") :].partition("/")
    try:
        mod = importlib.import_module(package)
    except ImportError:
        raise ConfigError(f"{value}: package {package!r} is not importable") from None
    pkg_dir = Path(mod.__file__ or "").resolve().parent
    candidates = [pkg_dir.parent / rel, Path(sys.prefix) / "share" / package / rel]
    for cand in candidates:
        if cand.is_file():
            return cand
    raise ConfigError(f"{value} not found (looked in {', '.join(map(str, candidates))})")


@dataclass
class CameraImuCalibration:
    """One tablet's camera–IMU calibration; ``None`` = not given (the VIO keeps its value).

    ``T_camera_imu`` (4,4) IMU -> camera_optical [m]; ``camera_time_offset_s`` image stamp minus exposure
    time [s]; noise densities in the Kalibr / OpenVINS continuous-time convention; ``estimated``: which
    quantities the recording observed (the others are defaults); ``extra``: informative values (biases,
    excitation) written to the file and not applied.
    """

    T_camera_imu: F64 | None = None
    camera_time_offset_s: float | None = None
    gyro_noise_density: float | None = None
    accel_noise_density: float | None = None
    gyro_bias_random_walk: float | None = None
    accel_bias_random_walk: float | None = None
    estimated: dict[str, bool] = field(default_factory=dict)
    source: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.validate("calibration")

    def validate(self, where: str) -> None:
        """ConfigError naming ``where``, the key, its value and the fix."""
        if self.T_camera_imu is not None:
            T = np.asarray(self.T_camera_imu, dtype=np.float64)
            if T.size != 16 or not np.all(np.isfinite(T)):
                raise ConfigError(f"{where}: T_camera_imu must be 16 finite numbers (row-major 4x4), got {T.size}")
            T = T.reshape(4, 4)
            R = T[:3, :3]
            if np.max(np.abs(R.T @ R - np.eye(3))) > 1e-5 or np.linalg.det(R) < 0:
                raise ConfigError(f"{where}: T_camera_imu rotation is not orthonormal; give a rigid transform")
            if np.max(np.abs(T[3] - [0, 0, 0, 1])) > 1e-9:
                raise ConfigError(f"{where}: T_camera_imu last row must be 0 0 0 1, got {T[3].tolist()}")
            if np.linalg.norm(T[:3, 3]) > 0.5:
                raise ConfigError(
                    f"{where}: T_camera_imu lever arm {np.linalg.norm(T[:3, 3]):.3f} m > 0.5 m; "
                    "the translation is in metres"
                )
            self.T_camera_imu = T
        if self.camera_time_offset_s is not None:
            v = float(self.camera_time_offset_s)
            if not np.isfinite(v) or abs(v) > 0.5:
                raise ConfigError(f"{where}: camera_time_offset_s = {v!r} is outside [-0.5, 0.5] s")
            self.camera_time_offset_s = v
        for key in NOISE_KEYS:
            v = getattr(self, key)
            if v is not None and (not np.isfinite(float(v)) or not 0.0 < float(v) < 1.0):
                raise ConfigError(f"{where}: {key} = {v!r} must be in (0, 1) (continuous-time density)")
        unknown = sorted(set(self.estimated) - set(ESTIMATED_KEYS))
        if unknown:
            raise ConfigError(f"{where}: unknown 'estimated' keys {unknown}; known: {list(ESTIMATED_KEYS)}")

    def to_dict(self) -> dict[str, Any]:
        """The file content (only the given keys)."""
        out: dict[str, Any] = {"rockar_calibration": FORMAT_VERSION}
        if self.T_camera_imu is not None:
            out["T_camera_imu"] = [float(v) for v in np.asarray(self.T_camera_imu).ravel()]
        if self.camera_time_offset_s is not None:
            out["camera_time_offset_s"] = float(self.camera_time_offset_s)
        for key in NOISE_KEYS:
            if getattr(self, key) is not None:
                out[key] = float(getattr(self, key))
        if self.estimated:
            out["estimated"] = {k: bool(v) for k, v in self.estimated.items()}
        if self.source:
            out["source"] = self.source
        if self.extra:
            out["extra"] = self.extra
        return out

    def save(self, path: str | Path) -> None:
        """Write the YAML file (with a header comment on how to use it)."""
        head = (
            "# RockAR camera-IMU calibration (rock_tracking.vio.calibration); use it with the vio_fallback\n"
            "# node's calibration_file parameter (see docs/CALIBRATION.md)\n"
        )
        Path(path).write_text(head + yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=None))

    @classmethod
    def from_dict(cls, data: Any, where: str = "<dict>") -> CameraImuCalibration:
        """Parse a file's content (ConfigError naming ``where`` on a bad or unknown key)."""
        if not isinstance(data, dict):
            raise ConfigError(f"{where}: a calibration file is a YAML mapping, got {type(data).__name__}")
        version = data.get("rockar_calibration")
        if version != FORMAT_VERSION:
            raise ConfigError(
                f"{where}: rockar_calibration: {version!r}; expected {FORMAT_VERSION} "
                "(write it with rockar calibrate camera-imu)"
            )
        known = {
            "rockar_calibration",
            "T_camera_imu",
            "camera_time_offset_s",
            "estimated",
            "source",
            "extra",
            *NOISE_KEYS,
        }
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"{where}: unknown keys {unknown}; known: {sorted(known)}")
        kw = {k: data[k] for k in ("camera_time_offset_s", *NOISE_KEYS) if data.get(k) is not None}
        T = data.get("T_camera_imu")
        try:
            cal = cls(
                T_camera_imu=None if T is None else np.asarray(T, dtype=np.float64),
                **kw,
                estimated=dict(data.get("estimated") or {}),
                source=str(data.get("source", "")),
                extra=dict(data.get("extra") or {}),
            )
        except ConfigError as exc:
            raise ConfigError(f"{where}: {exc}") from None
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{where}: {exc}") from None
        return cal


def load_calibration(path: str | Path) -> CameraImuCalibration:
    """Read a calibration file (``pkg://`` allowed); ConfigError naming the file on any problem."""
    p = resolve_path(str(path))
    if not p.is_file():
        raise ConfigError(f"calibration file {p} does not exist; write it with rockar calibrate camera-imu")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"calibration file {p}: not valid YAML ({exc})") from None
    return CameraImuCalibration.from_dict(data, where=f"calibration file {p}")


#: the motion that makes the camera–IMU rotation and the lever arm observable (and the time offset)
EXCITING_MOTION = "turn the tablet about varied axes (tilt, pan and roll, a few tens of degrees each)"


def describe_online_calibration(state: Mapping[str, object]) -> str:
    """The VIO's online calibration in words from its state (``VisualInertialOdometry.calibration_state()``, or the
    same keys as strings from the ``vio_fallback`` diagnostics): converged or not, which quantity is still
    unobserved with its 1-sigma, and the motion that excites it.  Empty when the state has no ``calib_converged``
    (refinement off)."""

    def num(key: str) -> float:
        try:
            return float(str(state[key]))
        except (KeyError, ValueError):
            return float("nan")

    if "calib_converged" not in state:
        return ""
    lock = num("calib_lock_s")
    lever = f"lever arm (1-sigma {num('calib_lever_arm_sigma_cm'):.1f} cm)"
    todo = []
    if num("calib_rotation_converged") != 1.0:
        todo.append(f"rotation (1-sigma {num('calib_rotation_sigma_deg'):.2f} deg)")
    if num("calib_time_offset_converged") != 1.0:
        todo.append(f"time offset (1-sigma {num('calib_time_offset_sigma_ms'):.1f} ms)")
    unobserved = num("calib_lever_arm_unobserved") == 1.0
    if num("calib_lever_arm_converged") != 1.0 and not unobserved:
        todo.append(lever)
    if todo:
        return (
            f"calibrating after {lock:.0f} s of lock: {', '.join(todo)} not yet observed; keep the rock tracked and "
            + EXCITING_MOTION
        )
    if unobserved:
        return (
            f"converged (rotation, time offset) after {lock:.0f} s of lock; {lever} not observed: the motion did not"
            f" excite it; {EXCITING_MOTION} while tracked, or give a calibration file"
        )
    return f"converged after {lock:.0f} s of lock (rotation, time offset, lever arm)"
