"""Synthetic IMU consistent with a handheld trajectory (issue 3 §1, REP 145).

The IMU is rigidly attached to the camera through the extrinsic
``T_camera_imu`` (maps IMU coordinates into the camera optical frame).  At
IMU time ``t`` the true readings are

- gyro  ``ω_imu = R_camera_imuᵀ · ω_cam(t)``  [rad/s] (body rate, IMU frame);
- accel ``f = R_slope_imuᵀ · (a_imu(t) − g)``  [m/s²], the specific force, with
  ``g = (0, 0, −GRAVITY)`` in the slope frame, so a device at rest reads
  ``+GRAVITY`` on the axis that points up (REP 145);
  ``a_imu = a_cam + R_slope_camera · (α × r + ω × (ω × r))`` with the lever arm
  ``r = t_camera_imu`` and ω, α the camera body rates.

Noise model (continuous-time densities, Kalibr / OpenVINS convention) at
tablet grade — numbers of the order of a Bosch BMI160 / ST LSM6DS3 class
consumer MEMS IMU as found in rugged tablets, rounded up a little for
vibration and temperature:

==========================  ============  ==========================
gyro white noise density    1.7e-4        rad/s/√Hz  (≈ 0.010 °/s/√Hz)
gyro bias random walk       2.0e-5        rad/s²/√Hz
gyro initial bias (1σ)      3.0e-3        rad/s      (≈ 0.17 °/s)
accel white noise density   2.0e-3        m/s²/√Hz   (≈ 200 µg/√Hz)
accel bias random walk      3.0e-4        m/s³/√Hz
accel initial bias (1σ)     0.03          m/s²
==========================  ============  ==========================

A sample ``k`` gets white noise ``σ_c·√rate·n`` and the bias steps by
``σ_b·√Δt·n`` (n ~ N(0, 1)).

Default extrinsic (:data:`DEFAULT_T_CAMERA_IMU`): an Android-style IMU frame
(x right, y up along the screen, z out of the screen towards the user) next to
the rear camera, whose optical frame is x right, y down, z out of the back:
``R_camera_imu ≈ diag(1, −1, −1)`` times a 0.4° assembly misalignment, and
the IMU origin at ``t_camera_imu = (−0.045, 0.020, 0.004)`` m in the camera
frame (4.5 cm left of and 2 cm below the lens).

Time offset (:data:`DEFAULT_CAMERA_TIME_OFFSET_S` = +0.012 s): image header
stamps are 12 ms *later* than the exposure instant they show, on the IMU's
clock (driver and ISP latency).  In Kalibr's convention
``timeshift_cam_imu = t_imu − t_cam = −0.012 s``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from rock_geometry.errors import ConfigError
from rock_sim.trajectory import HandheldTrajectory
from rock_tracking.vio.calibration import CameraImuCalibration

__all__ = [
    "DEFAULT_CAMERA_TIME_OFFSET_S",
    "DEFAULT_T_CAMERA_IMU",
    "GRAVITY",
    "ImuData",
    "ImuModel",
    "ImuNoise",
    "integrate_gyro",
    "sim_calibration",
    "synthesize_imu",
]

F64 = NDArray[np.float64]

#: Magnitude of gravity used by the simulator [m/s²].
GRAVITY = 9.81


def _default_T_camera_imu() -> F64:
    R_flip = np.diag([1.0, -1.0, -1.0])
    R_mis = Rotation.from_rotvec(np.deg2rad([0.25, -0.2, 0.25])).as_matrix()  # ~0.4° assembly error
    T = np.eye(4)
    T[:3, :3] = R_mis @ R_flip
    T[:3, 3] = (-0.045, 0.020, 0.004)
    return T


#: IMU frame → camera optical frame (4x4): see the module docstring.
DEFAULT_T_CAMERA_IMU: F64 = _default_T_camera_imu()
#: Image stamp minus true exposure time, on the IMU clock [s].
DEFAULT_CAMERA_TIME_OFFSET_S = 0.012


@dataclass(frozen=True)
class ImuNoise:
    """Continuous-time IMU noise densities (tablet-grade defaults, see module docstring)."""

    gyro_noise_density: float = 1.7e-4  # rad/s/√Hz
    gyro_bias_random_walk: float = 2.0e-5  # rad/s²/√Hz
    gyro_bias_init: float = 3.0e-3  # rad/s, 1σ per axis
    accel_noise_density: float = 2.0e-3  # m/s²/√Hz
    accel_bias_random_walk: float = 3.0e-4  # m/s³/√Hz
    accel_bias_init: float = 0.03  # m/s², 1σ per axis

    @classmethod
    def none(cls) -> ImuNoise:
        """No noise and no bias: the exact kinematics."""
        return cls(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


@dataclass(frozen=True)
class ImuModel:
    """The simulated IMU: rate [Hz], extrinsic ``T_camera_imu`` (4x4), noise, gravity [m/s²]."""

    rate_hz: float = 200.0
    T_camera_imu: F64 = field(default_factory=lambda: DEFAULT_T_CAMERA_IMU.copy())
    noise: ImuNoise = field(default_factory=ImuNoise)
    gravity: float = GRAVITY

    def __post_init__(self) -> None:
        if not (np.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ConfigError(f"IMU rate_hz must be > 0, got {self.rate_hz!r}")
        T = np.asarray(self.T_camera_imu, dtype=np.float64)
        if T.shape != (4, 4) or np.max(np.abs(T[:3, :3].T @ T[:3, :3] - np.eye(3))) > 1e-6:
            raise ConfigError(f"T_camera_imu must be a rigid 4x4 transform, got {T!r}")


@dataclass
class ImuData:
    """IMU samples: true times ``t`` (N,) [s]; ``gyro`` (N,3) [rad/s] and ``accel`` (N,3) [m/s²]
    in the IMU frame; the biases that were added (N,3) each."""

    t: F64
    gyro: F64
    accel: F64
    gyro_bias: F64
    accel_bias: F64


def imu_kinematics(traj: HandheldTrajectory, t: ArrayLike, model: ImuModel) -> tuple[F64, F64]:
    """Noise-free gyro (N,3) [rad/s] and accelerometer specific force (N,3) [m/s²] at times ``t`` [s]."""
    k = traj.kinematics(t)
    T_ci = np.asarray(model.T_camera_imu, dtype=np.float64)
    R_ci, r = T_ci[:3, :3], T_ci[:3, 3]
    w, al = k["omega"], k["alpha"]
    # lever-arm acceleration in the camera frame
    a_lever_c = np.cross(al, r) + np.cross(w, np.cross(w, r))
    a_imu = k["acceleration"] + np.einsum("nij,nj->ni", k["R"], a_lever_c)
    g = np.array([0.0, 0.0, -model.gravity])
    R_si = k["R"] @ R_ci
    f = np.einsum("nji,nj->ni", R_si, a_imu - g)
    gyro = w @ R_ci  # R_ciᵀ ω  (row vectors)
    return gyro, f


def synthesize_imu(
    traj: HandheldTrajectory,
    model: ImuModel | None = None,
    *,
    t0: float = 0.0,
    t1: float | None = None,
    seed: int = 0,
) -> ImuData:
    """IMU samples at ``model.rate_hz`` on [t0, t1] (true times, IMU clock) with noise and bias walk.

    Deterministic for a seed.  ``t1`` defaults to the trajectory duration.
    """
    model = model or ImuModel()
    t1 = traj.duration if t1 is None else float(t1)
    if t1 <= t0:
        raise ConfigError(f"IMU interval must have t1 > t0, got [{t0}, {t1}] s")
    dt = 1.0 / model.rate_hz
    n = int(np.floor((t1 - t0) / dt + 1e-9)) + 1
    t = (t0 + dt * np.arange(n)).astype(np.float64)
    gyro, accel = imu_kinematics(traj, t, model)
    nz = model.noise
    rng = np.random.default_rng([seed, 200])
    sq = np.sqrt(dt)

    def walk(init_sigma: float, rw: float) -> F64:
        steps = rng.standard_normal((n, 3)) * rw * sq
        steps[0] = rng.standard_normal(3) * init_sigma
        return np.cumsum(steps, axis=0)

    bg = walk(nz.gyro_bias_init, nz.gyro_bias_random_walk)
    ba = walk(nz.accel_bias_init, nz.accel_bias_random_walk)
    gyro_n = gyro + bg + rng.standard_normal((n, 3)) * nz.gyro_noise_density / sq
    accel_n = accel + ba + rng.standard_normal((n, 3)) * nz.accel_noise_density / sq
    return ImuData(t=t, gyro=gyro_n, accel=accel_n, gyro_bias=bg, accel_bias=ba)


def integrate_gyro(t: ArrayLike, gyro: ArrayLike, R0: ArrayLike) -> F64:
    """Integrate body rates into orientations (N,3,3): ``R_k+1 = R_k · exp(½(ω_k + ω_k+1)·Δt)``.

    t: (N,) [s]; gyro: (N,3) [rad/s] body rates; R0: (3,3) orientation at t[0].
    """
    tt = np.asarray(t, dtype=np.float64)
    w = np.asarray(gyro, dtype=np.float64)
    R = np.empty((len(tt), 3, 3))
    R[0] = np.asarray(R0, dtype=np.float64)
    steps = Rotation.from_rotvec(0.5 * (w[1:] + w[:-1]) * np.diff(tt)[:, None]).as_matrix()
    for i in range(1, len(tt)):
        R[i] = R[i - 1] @ steps[i - 1]
    return R


def sim_calibration(
    model: ImuModel | None = None, camera_time_offset_s: float = DEFAULT_CAMERA_TIME_OFFSET_S
) -> CameraImuCalibration:
    """The simulated tablet's camera–IMU calibration (what its VIO must be given *explicitly*).

    ``config/calibration_sim.yaml`` holds the same values for the sim graphs (demo, replays).
    """
    model = model or ImuModel()
    nz = model.noise
    return CameraImuCalibration(
        T_camera_imu=np.asarray(model.T_camera_imu, dtype=np.float64).copy(),
        camera_time_offset_s=float(camera_time_offset_s),
        gyro_noise_density=nz.gyro_noise_density or None,
        accel_noise_density=nz.accel_noise_density or None,
        gyro_bias_random_walk=nz.gyro_bias_random_walk or None,
        accel_bias_random_walk=nz.accel_bias_random_walk or None,
        estimated={"rotation": True, "time_offset": True, "lever_arm": True, "noise": True},
        source="simulator (rock_sim.imu)",
    )
