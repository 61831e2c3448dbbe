"""Handheld camera trajectories for synthetic field sessions (issue 3 §1).

A trajectory is a continuous-time camera pose ``T_slope_camera(t)`` with
*analytic* first and second derivatives, so that the IMU synthesised from it
(:mod:`rock_sim.imu`) is exactly consistent with the poses rendered
into the camera frames.

Model
-----
The pose is expressed relative to the predefined initial pose ``T_init``
(``T_slope_camera`` in front of the Tracking Initialization Rectangle, see
the paper §2.3–2.4 and figure 8):

- position ``p(t) = p_init + d(t)`` with the offset ``d(t)`` in the slope frame [m];
- orientation ``R(t) = Rz(yaw(t)) · R_init · Rx(tilt(t)) · Rz(roll(t))``, where
  ``Rz(yaw)`` turns about the slope frame's vertical (yaw > 0 turns left,
  counter-clockwise seen from above; ``pan = -yaw`` turns right), ``Rx(tilt)``
  tilts about the camera's x axis (optical frame: x right, y down, z forward;
  tilt > 0 looks up) and ``Rz(roll)`` rolls about the optical axis.

Each of the six channels (dx, dy, dz, yaw, tilt, roll) is a sum of

1. minimum-jerk segments between keyframes (``10s³ − 15s⁴ + 6s⁵``: zero
   velocity and acceleration at each keyframe, C² everywhere);
2. slow sway (0.15–0.6 Hz sinusoids, ~0.1–0.2° and a few mm: a person never
   holds still);
3. physiological tremor (6–11 Hz sinusoids, ~0.02° and ~0.1 mm).

Sinusoids enter as ``A·(sin(ωt + φ) − sin φ)`` so the pose at ``t = 0`` is
exactly ``T_init``.  All amplitudes, frequencies and phases come from one
seeded generator: the same seed gives the same trajectory.

Scenario presets (:data:`SCENARIOS`)
------------------------------------
``front``      init hold, then looking around the target (it stays in view).
``look_away``  init hold, look around, turn ~110° away for ≥ 4 s (target out
               of view), turn back and track again.
``low_light``  like ``front`` with slower, smaller motion, rendered at ~150 lux.

Conventions: times in seconds from the start of the session; ``T_slope_camera``
maps camera coordinates into the slope frame (x east, y north, z up);
velocities and accelerations of the camera origin are in the slope frame;
angular velocity / acceleration are in the *camera* frame (body rates, what a
gyro rigidly attached to the camera measures).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rock_geometry.errors import ConfigError

__all__ = [
    "SCENARIOS",
    "HandheldTrajectory",
    "Keyframe",
    "Phase",
    "Scenario",
    "make_trajectory",
]

F64 = NDArray[np.float64]


# --------------------------------------------------------------------------- channels
@dataclass(frozen=True)
class _MinJerk:
    """Piecewise minimum-jerk interpolation through (t_i, y_i); constant outside [t_0, t_n]."""

    t: F64  # (n,) strictly increasing [s]
    y: F64  # (n,)

    def eval(self, t: F64) -> tuple[F64, F64, F64]:
        """Value, first and second time derivative at times ``t``."""
        tk, yk = self.t, self.y
        if len(tk) == 1:
            z = np.zeros_like(t)
            return np.full_like(t, yk[0]), z, z.copy()
        i = np.clip(np.searchsorted(tk, t, side="right") - 1, 0, len(tk) - 2)
        T = tk[i + 1] - tk[i]
        s = np.clip((t - tk[i]) / T, 0.0, 1.0)
        d = yk[i + 1] - yk[i]
        inside = (t >= tk[0]) & (t <= tk[-1])
        s2, s3 = s * s, s * s * s
        y = yk[i] + d * (10 * s3 - 15 * s3 * s + 6 * s3 * s2)
        dy = np.where(inside, d / T * (30 * s2 - 60 * s3 + 30 * s2 * s2), 0.0)
        ddy = np.where(inside, d / T**2 * (60 * s - 180 * s2 + 120 * s3), 0.0)
        return y, dy, ddy


@dataclass(frozen=True)
class _Sines:
    """Sum of ``A·(sin(2πft + φ) − sin φ)`` terms (zero at t = 0)."""

    amp: F64  # (m,)
    freq: F64  # (m,) [Hz]
    phase: F64  # (m,) [rad]

    def eval(self, t: F64) -> tuple[F64, F64, F64]:
        w = 2 * np.pi * self.freq
        arg = np.outer(t, w) + self.phase
        s, c = np.sin(arg), np.cos(arg)
        y = (s - np.sin(self.phase)) @ self.amp
        dy = c @ (self.amp * w)
        ddy = -(s @ (self.amp * w * w))
        return y, dy, ddy


@dataclass(frozen=True)
class _Channel:
    keys: _MinJerk
    sway: _Sines
    tremor: _Sines

    def eval(self, t: F64) -> tuple[F64, F64, F64]:
        parts = [self.keys.eval(t), self.sway.eval(t), self.tremor.eval(t)]
        return tuple(sum(p[k] for p in parts) for k in range(3))  # type: ignore[return-value]


# --------------------------------------------------------------------------- rotations
def _rz(a: F64) -> F64:
    """(N,3,3) rotations about z by angles a [rad]."""
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((len(a), 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
    return R


def _rx(a: F64) -> F64:
    """(N,3,3) rotations about x by angles a [rad]."""
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((len(a), 3, 3))
    R[:, 0, 0], R[:, 1, 1], R[:, 1, 2], R[:, 2, 1], R[:, 2, 2] = 1.0, c, -s, s, c
    return R


# --------------------------------------------------------------------------- keyframes
@dataclass(frozen=True)
class Keyframe:
    """A pose the hand passes through (at rest), relative to the init pose.

    t: time [s]; offset: camera position minus init position, slope frame [m];
    pan_deg: turn to the right about the vertical [deg]; tilt_deg: look up
    about the camera x axis [deg]; roll_deg: about the optical axis [deg].
    """

    t: float
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pan_deg: float = 0.0
    tilt_deg: float = 0.0
    roll_deg: float = 0.0


@dataclass(frozen=True)
class Phase:
    """A labelled time span of a scenario [s] (for timelines and tests)."""

    t0: float
    t1: float
    label: str


@dataclass(frozen=True)
class Scenario:
    """A scenario preset: default duration [s], illuminance [lux] and motion scale."""

    name: str
    default_seconds: float
    min_seconds: float
    lux: float
    motion_scale: float
    description: str


SCENARIOS: dict[str, Scenario] = {
    "front": Scenario(
        "front", 6.0, 3.0, 6650.0, 1.0, "init at the predefined pose, then tracking in front of the target"
    ),
    "look_away": Scenario(
        "look_away", 13.5, 12.5, 6650.0, 1.0, "init, look around, >= 4 s with the target out of view, return, track"
    ),
    "low_light": Scenario(
        "low_light", 4.0, 3.0, 150.0, 0.6, "init and slow tracking in front of the target at ~150 lux"
    ),
}


# --------------------------------------------------------------------------- trajectory
@dataclass
class HandheldTrajectory:
    """Continuous-time handheld camera pose with analytic derivatives.

    Build it with :func:`make_trajectory`.  All methods take an array of times
    ``t`` [s] (or a scalar) and return arrays with a leading time axis.
    """

    T_init: F64  # (4,4) T_slope_camera at t = 0
    channels: dict[str, _Channel]
    duration: float  # [s]
    phases: list[Phase] = field(default_factory=list)
    scenario: str = ""
    seed: int = 0

    # -- raw channel values
    def _ch(self, t: F64) -> dict[str, tuple[F64, F64, F64]]:
        return {k: c.eval(t) for k, c in self.channels.items()}

    @staticmethod
    def _t(t: ArrayLike) -> F64:
        arr = np.atleast_1d(np.asarray(t, dtype=np.float64))
        if arr.ndim != 1 or not np.all(np.isfinite(arr)):
            raise ConfigError(f"trajectory times must be a finite 1-D array [s], got {arr!r}")
        return arr

    def kinematics(self, t: ArrayLike) -> dict[str, F64]:
        """Everything at once at times ``t`` [s].

        Returns a dict with
        ``T_slope_camera`` (N,4,4); ``position`` (N,3) [m], ``velocity`` (N,3) [m/s],
        ``acceleration`` (N,3) [m/s²] of the camera origin in the slope frame;
        ``R`` (N,3,3) = R_slope_camera; ``omega`` (N,3) [rad/s] and ``alpha`` (N,3)
        [rad/s²]: angular velocity / acceleration of the camera in the camera frame.
        """
        tt = self._t(t)
        ch = self._ch(tt)
        n = len(tt)
        R0 = self.T_init[:3, :3]
        p = self.T_init[:3, 3] + np.stack([ch[k][0] for k in ("dx", "dy", "dz")], axis=1)
        v = np.stack([ch[k][1] for k in ("dx", "dy", "dz")], axis=1)
        a = np.stack([ch[k][2] for k in ("dx", "dy", "dz")], axis=1)
        yaw, dyaw, ddyaw = ch["yaw"]
        tilt, dtilt, ddtilt = ch["tilt"]
        roll, droll, ddroll = ch["roll"]
        Rz_yaw = _rz(yaw)
        Rx_tilt = _rx(tilt)
        Rz_roll = _rz(roll)
        R = Rz_yaw @ R0 @ Rx_tilt @ Rz_roll
        ex = np.array([1.0, 0.0, 0.0])
        ez = np.array([0.0, 0.0, 1.0])
        # camera z axis after the tilt, in the init camera frame
        rxz = Rx_tilt @ ez  # (N,3)
        # u: angular velocity of the tilt/roll part, in the init camera frame
        u = dtilt[:, None] * ex + droll[:, None] * rxz
        du = ddtilt[:, None] * ex + ddroll[:, None] * rxz + (dtilt * droll)[:, None] * np.cross(ex, rxz)
        M = Rz_yaw @ R0  # (N,3,3)
        Mu = np.einsum("nij,nj->ni", M, u)
        Mdu = np.einsum("nij,nj->ni", M, du)
        w_s = dyaw[:, None] * ez + Mu  # slope frame
        a_s = ddyaw[:, None] * ez + Mdu + dyaw[:, None] * np.cross(ez, Mu)
        RT = np.transpose(R, (0, 2, 1))
        omega = np.einsum("nij,nj->ni", RT, w_s)
        alpha = np.einsum("nij,nj->ni", RT, a_s)
        T = np.tile(np.eye(4), (n, 1, 1))
        T[:, :3, :3] = R
        T[:, :3, 3] = p
        return {
            "T_slope_camera": T,
            "R": R,
            "position": p,
            "velocity": v,
            "acceleration": a,
            "omega": omega,
            "alpha": alpha,
        }

    def pose(self, t: ArrayLike) -> F64:
        """``T_slope_camera`` (N,4,4) at times ``t`` [s]."""
        return self.kinematics(t)["T_slope_camera"]

    def velocity(self, t: ArrayLike) -> F64:
        """Camera velocity in the slope frame (N,3) [m/s]."""
        return self.kinematics(t)["velocity"]

    def acceleration(self, t: ArrayLike) -> F64:
        """Camera acceleration in the slope frame (N,3) [m/s²] (gravity not included)."""
        return self.kinematics(t)["acceleration"]

    def angular_velocity(self, t: ArrayLike) -> F64:
        """Body angular velocity in the camera frame (N,3) [rad/s]."""
        return self.kinematics(t)["omega"]

    def angular_acceleration(self, t: ArrayLike) -> F64:
        """Body angular acceleration in the camera frame (N,3) [rad/s²]."""
        return self.kinematics(t)["alpha"]

    def phase_at(self, t: float) -> str:
        """Label of the phase containing ``t`` ('' outside all phases)."""
        for ph in self.phases:
            if ph.t0 <= t < ph.t1:
                return ph.label
        return ""


# --------------------------------------------------------------------------- scenario builders
def _look_around(
    rng: np.random.Generator, t0: float, t1: float, scale: float, step: tuple[float, float] = (1.0, 1.6)
) -> list[Keyframe]:
    """Random keyframes in (t0, t1]: small pans/tilts and steps that keep the target in view."""
    keys: list[Keyframe] = []
    t = t0
    while True:
        t += float(rng.uniform(*step))
        if t > t1 - 0.5:
            break
        keys.append(
            Keyframe(
                t,
                offset=(
                    float(rng.uniform(-0.20, 0.20) * scale),
                    float(rng.uniform(-0.15, 0.10) * scale),
                    float(rng.uniform(-0.06, 0.06) * scale),
                ),
                pan_deg=float(rng.uniform(-8.0, 8.0) * scale),
                tilt_deg=float(rng.uniform(-5.0, 5.0) * scale),
                roll_deg=float(rng.uniform(-3.0, 3.0) * scale),
            )
        )
    return keys


def _scenario_keys(sc: Scenario, seconds: float, rng: np.random.Generator) -> tuple[list[Keyframe], list[Phase]]:
    hold = 1.5  # [s] user holds the device at the predefined pose: initialisation window
    keys = [Keyframe(0.0), Keyframe(hold)]
    phases = [Phase(0.0, hold, "init")]
    if sc.name in ("front", "low_light"):
        step = (1.0, 1.6) if sc.name == "front" else (1.4, 2.0)
        keys += _look_around(rng, hold, seconds, sc.motion_scale, step)
        keys.append(Keyframe(seconds))  # come back near the init pose at the end
        phases.append(Phase(hold, seconds, "track"))
        return keys, phases
    if sc.name == "look_away":
        turn = 1.5  # [s] to turn away / back
        away = 4.8 + 0.5 * max(0.0, seconds - 13.5)  # dwell with the target out of view [s]
        t_turn0 = 2.8
        keys += _look_around(rng, hold, t_turn0, 1.0, (0.7, 0.8))
        keys.append(Keyframe(t_turn0, offset=(0.0, 0.0, 0.0)))
        sign = 1.0 if rng.uniform() < 0.5 else -1.0
        pan_away = sign * float(rng.uniform(105.0, 120.0))
        t_away0 = t_turn0 + turn
        t_away1 = t_away0 + away
        # while away: stroll a little and glance around (e.g. at the path or the scree)
        keys.append(Keyframe(t_away0, offset=(0.1 * sign, -0.2, 0.0), pan_deg=pan_away, tilt_deg=-12.0))
        keys.append(
            Keyframe(
                0.5 * (t_away0 + t_away1),
                offset=(0.3 * sign, -0.4, 0.0),
                pan_deg=pan_away + sign * 15.0,
                tilt_deg=-20.0,
                roll_deg=2.0,
            )
        )
        keys.append(Keyframe(t_away1, offset=(0.25 * sign, -0.3, 0.0), pan_deg=pan_away, tilt_deg=-8.0))
        t_back = t_away1 + turn
        # back in front of the target, a bit off the init pose (no user returns exactly)
        back = Keyframe(
            t_back,
            offset=(float(rng.uniform(-0.15, 0.15)), float(rng.uniform(-0.15, 0.05)), 0.0),
            pan_deg=float(rng.uniform(-3.0, 3.0)),
            tilt_deg=float(rng.uniform(-2.0, 2.0)),
        )
        keys.append(back)
        keys += _look_around(rng, t_back, seconds, 0.8)
        keys.append(Keyframe(seconds, offset=back.offset, pan_deg=back.pan_deg, tilt_deg=back.tilt_deg))
        phases += [
            Phase(hold, t_turn0, "track"),
            Phase(t_turn0, t_away0, "turn_away"),
            Phase(t_away0, t_away1, "away"),
            Phase(t_away1, t_back, "turn_back"),
            Phase(t_back, seconds, "track"),
        ]
        return keys, phases
    raise ConfigError(f"unknown scenario {sc.name!r}; choose one of {sorted(SCENARIOS)}")


def _channel(
    rng: np.random.Generator,
    tk: F64,
    yk: F64,
    sway_amp: float,
    tremor_amp: float,
) -> _Channel:
    n_sway, n_trem = 3, 3
    sway = _Sines(
        amp=sway_amp * rng.uniform(0.4, 1.0, n_sway) / n_sway,
        freq=rng.uniform(0.15, 0.6, n_sway),
        phase=rng.uniform(0, 2 * np.pi, n_sway),
    )
    tremor = _Sines(
        amp=tremor_amp * rng.uniform(0.4, 1.0, n_trem) / n_trem,
        freq=rng.uniform(6.0, 11.0, n_trem),
        phase=rng.uniform(0, 2 * np.pi, n_trem),
    )
    return _Channel(_MinJerk(tk, yk), sway, tremor)


def trajectory_from_keyframes(
    T_init: ArrayLike,
    keys: Sequence[Keyframe],
    *,
    seed: int = 0,
    sway_deg: float = 0.15,
    sway_m: float = 0.004,
    tremor_deg: float = 0.02,
    tremor_m: float = 1.0e-4,
    phases: Sequence[Phase] = (),
    scenario: str = "",
) -> HandheldTrajectory:
    """A trajectory through ``keys`` from ``T_init`` (4x4 T_slope_camera) with sway and tremor.

    sway_deg / sway_m: total amplitude of the slow sway per channel [deg] / [m];
    tremor_deg / tremor_m: total amplitude of the 6–11 Hz tremor [deg] / [m].
    Set all four to 0 for a pure keyframe trajectory.
    """
    T0 = np.asarray(T_init, dtype=np.float64)
    if T0.shape != (4, 4) or not np.all(np.isfinite(T0)):
        raise ConfigError(f"T_init must be a finite 4x4 T_slope_camera, got shape {T0.shape}")
    R0 = T0[:3, :3]
    if np.max(np.abs(R0.T @ R0 - np.eye(3))) > 1e-6 or np.linalg.det(R0) < 0:
        raise ConfigError("T_init rotation is not orthonormal; pass a rigid T_slope_camera")
    if len(keys) < 1:
        raise ConfigError("a trajectory needs at least one keyframe")
    tk = np.array([k.t for k in keys], dtype=np.float64)
    if np.any(np.diff(tk) <= 0):
        raise ConfigError(f"keyframe times must be strictly increasing, got {tk.tolist()}")
    rng = np.random.default_rng(seed)
    deg = np.pi / 180.0
    vals = {
        "dx": np.array([k.offset[0] for k in keys]),
        "dy": np.array([k.offset[1] for k in keys]),
        "dz": np.array([k.offset[2] for k in keys]),
        "yaw": -np.array([k.pan_deg for k in keys]) * deg,
        "tilt": np.array([k.tilt_deg for k in keys]) * deg,
        "roll": np.array([k.roll_deg for k in keys]) * deg,
    }
    channels = {}
    for name in ("dx", "dy", "dz", "yaw", "tilt", "roll"):
        rot = name in ("yaw", "tilt", "roll")
        channels[name] = _channel(
            rng,
            tk,
            vals[name],
            sway_deg * deg if rot else sway_m,
            tremor_deg * deg if rot else tremor_m,
        )
    return HandheldTrajectory(
        T_init=T0.copy(),
        channels=channels,
        duration=float(tk[-1]),
        phases=list(phases),
        scenario=scenario,
        seed=seed,
    )


def make_trajectory(
    scenario: str,
    T_init: ArrayLike,
    *,
    seconds: float | None = None,
    seed: int = 0,
    tremor: bool = True,
) -> HandheldTrajectory:
    """The handheld trajectory of a scenario preset, starting exactly at ``T_init``.

    scenario: a key of :data:`SCENARIOS`; T_init: the predefined initial
    ``T_slope_camera`` (4x4); seconds: duration [s] (default: the preset's;
    at least ``min_seconds``); seed: RNG seed (keyframes, sway, tremor);
    tremor=False removes sway and tremor (smooth keyframe motion only).
    """
    if scenario not in SCENARIOS:
        raise ConfigError(f"unknown scenario {scenario!r}; choose one of {sorted(SCENARIOS)}")
    sc = SCENARIOS[scenario]
    T = sc.default_seconds if seconds is None else float(seconds)
    if not np.isfinite(T) or sc.min_seconds > T:
        raise ConfigError(
            f"scenario {scenario!r} needs --seconds >= {sc.min_seconds:g} (got {T!r}); "
            f"its default is {sc.default_seconds:g} s"
        )
    rng = np.random.default_rng([seed, 7919])
    keys, phases = _scenario_keys(sc, T, rng)
    s = sc.motion_scale if tremor else 0.0
    return trajectory_from_keyframes(
        T_init,
        keys,
        seed=int(rng.integers(2**31)),
        sway_deg=0.15 * s,
        sway_m=0.004 * s,
        tremor_deg=0.02 * (1.0 if tremor else 0.0),
        tremor_m=1.0e-4 * (1.0 if tremor else 0.0),
        phases=phases,
        scenario=scenario,
    )
