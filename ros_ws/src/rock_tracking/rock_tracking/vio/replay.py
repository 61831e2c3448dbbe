"""Run :class:`~rock_tracking.vio.pipeline.VioFallback` over a recorded or synthetic session.

Used by ``rockar eval vio``, ``rockar bench vio`` and the tests.  The edge tracker side
is an :class:`EdgeSource`: either the real :class:`~rock_tracking.tracker.EdgeTracker`
(:class:`TrackerEdgeSource`, re-acquiring from the VIO's predicted pose: the hand-back)
or :class:`OracleEdgeSource`, which reports the ground truth plus noise while the target
is in view and re-locks ``relock_frames`` frames after it is back (for runs without a
template; its re-lock time is a model, not a measurement).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from rock_geometry.camera import PinholeCamera
from rock_geometry.pose import so3_exp
from rock_msgs_py.contract import POSE_SOURCE_EDGE, TrackerState
from rock_tracking.vio.arbiter import EdgeObservation
from rock_tracking.vio.config import VioConfig
from rock_tracking.vio.pipeline import FrontEndRate, VioFallback

__all__ = [
    "EdgeSource",
    "FrameRecord",
    "OracleEdgeSource",
    "ReplayFrame",
    "TrackerEdgeSource",
    "add_imu_noise",
    "render_session",
    "replay",
]

F64 = NDArray[np.float64]


@dataclass
class ReplayFrame:
    """One camera frame: header ``stamp_ns``, ``image`` (grey or RGB), ground truth ``T_gt`` (or None)
    and ``in_view``: the target is (at least half) in view (None = unknown)."""

    stamp_ns: int
    image: NDArray[Any]
    T_gt: F64 | None = None
    in_view: bool | None = None


@dataclass
class FrameRecord:
    """What the fallback said on one frame (for the metrics)."""

    stamp_ns: int
    source: str
    T_out: F64
    cov_out: F64
    T_vio: F64
    cov_vio: F64
    T_gt: F64 | None
    in_view: bool | None
    edge_state: str
    relock: bool
    jump_m: float
    jump_deg: float
    flags: list[str]
    ms: float
    cpu_ms: float
    landmarks_in_view: int = 0
    pnp_inliers: int = 0
    odom: F64 | None = None
    edge_ms: float = float("nan")
    pose_ms: float = float("nan")


class EdgeSource(Protocol):
    """``__call__(frame, gray, predicted_T_slope_camera or None) -> EdgeObservation``."""

    def __call__(self, frame: ReplayFrame, gray: NDArray[np.uint8], predicted: F64 | None) -> EdgeObservation: ...


class TrackerEdgeSource:
    """The real edge tracker, fed the VIO prediction while it is not tracking (hand-back)."""

    def __init__(self, tracker: Any) -> None:
        self.tracker = tracker
        self.last_ms = float("nan")

    def __call__(self, frame: ReplayFrame, gray: NDArray[np.uint8], predicted: F64 | None) -> EdgeObservation:
        res = self.tracker.process(gray, frame.stamp_ns, predicted)
        self.last_ms = float(res.ms)
        return EdgeObservation(str(res.state.value), res.T_slope_camera, res.covariance, float(res.inlier_ratio))


class OracleEdgeSource:
    """Ground truth + noise while the target is in view (``in_view``), after an init / re-lock delay.

    ``noise_m`` / ``noise_deg``: 1-σ of the reported pose [m] / [deg]; ``relock_frames``:
    consecutive in-view frames before (re-)locking; ``seed``: RNG seed.
    """

    def __init__(self, noise_m: float = 0.003, noise_deg: float = 0.05, relock_frames: int = 5, seed: int = 0) -> None:
        self.noise_m = float(noise_m)
        self.noise_rad = float(np.deg2rad(noise_deg))
        self.relock_frames = int(relock_frames)
        self.rng = np.random.default_rng([seed, 8])
        self._run = 0
        self.last_ms = float("nan")

    def __call__(self, frame: ReplayFrame, gray: NDArray[np.uint8], predicted: F64 | None) -> EdgeObservation:
        if frame.T_gt is None or not frame.in_view:
            self._run = 0
            return EdgeObservation(TrackerState.LOST)
        self._run += 1
        if self._run < self.relock_frames:
            return EdgeObservation(TrackerState.LOST)
        T = np.asarray(frame.T_gt, dtype=np.float64).copy()
        T[:3, :3] = so3_exp(self.rng.normal(0.0, self.noise_rad, 3)) @ T[:3, :3]
        T[:3, 3] += self.rng.normal(0.0, self.noise_m, 3)
        cov = np.diag([self.noise_m**2] * 3 + [self.noise_rad**2] * 3)
        return EdgeObservation(TrackerState.TRACKING, T, cov, 0.8)


def add_imu_noise(
    stamps_ns: NDArray[np.int64], gyro: F64, accel: F64, noise: dict[str, float], factor: float, seed: int = 0
) -> tuple[F64, F64]:
    """Raise the IMU noise of recorded samples to ``factor`` × the recorded model.

    ``noise``: the recorded densities (``rock_sim.imu.ImuNoise`` field names); independent
    white noise, bias random walk and initial bias with ``sqrt(factor² − 1)`` × those densities
    are added, so the total is ``factor`` × the original (variances add).
    """
    if factor <= 1.0:
        return gyro, accel
    k = float(np.sqrt(factor**2 - 1.0))
    rng = np.random.default_rng([seed, 4242, int(factor * 100)])
    t = np.asarray(stamps_ns, dtype=np.float64) * 1e-9
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.005
    sq = np.sqrt(dt)

    def walk(init: float, rw: float) -> F64:
        steps = rng.standard_normal((len(t), 3)) * rw * sq
        steps[0] = rng.standard_normal(3) * init
        return np.cumsum(steps, axis=0)

    g = gyro + k * (
        walk(noise["gyro_bias_init"], noise["gyro_bias_random_walk"])
        + rng.standard_normal(gyro.shape) * noise["gyro_noise_density"] / sq
    )
    a = accel + k * (
        walk(noise["accel_bias_init"], noise["accel_bias_random_walk"])
        + rng.standard_normal(accel.shape) * noise["accel_noise_density"] / sq
    )
    return g, a


def replay(
    camera: PinholeCamera,
    frames: Iterable[ReplayFrame],
    imu_stamps_ns: NDArray[np.int64],
    gyro: F64,
    accel: F64,
    edge: EdgeSource,
    config: VioConfig | None = None,
    on_frame: Callable[[FrameRecord], None] | None = None,
    imu_mask: NDArray[np.bool_] | None = None,
    geometry: Any = None,
    front_end_first: bool = False,
    edge_frontend_max_hz: float = 0.0,
    loss_hook: Callable[[Any, int], None] | None = None,
) -> list[FrameRecord]:
    """Feed IMU samples (up to each frame's stamp) and frames through a fresh :class:`VioFallback`.

    ``imu_mask``: keep only these IMU samples (simulated dropouts); ``geometry``: a
    :class:`~rock_tracking.vio.geometry.SiteGeometry` for ray-cast landmarks (None = triangulation only);
    ``front_end_first``: the reference order of :meth:`VioFallback.process` (KLT before the arbitration);
    ``edge_frontend_max_hz``: the node's rule (:class:`~rock_tracking.vio.pipeline.FrontEndRate`, its
    ``edge_frontend_max_hz`` parameter): while the edge tracker holds the lock, the front end runs on at most
    this many frames per second (0 = every frame; not with ``front_end_first``); ``loss_hook``: the
    fallback's :attr:`~rock_tracking.vio.pipeline.VioFallback.loss_hook` (evaluations only).
    """
    from rock_tracking.tracker.tracker import to_gray

    fb = VioFallback(camera, config, geometry)
    fb.loss_hook = loss_hook
    rate = FrontEndRate(0.0 if front_end_first else edge_frontend_max_hz)
    stamps = np.asarray(imu_stamps_ns, dtype=np.int64)
    keep = np.ones(len(stamps), bool) if imu_mask is None else np.asarray(imu_mask, bool)
    k = 0
    out: list[FrameRecord] = []
    for fr in frames:
        while k < len(stamps) and stamps[k] <= fr.stamp_ns:
            if keep[k]:
                fb.add_imu(int(stamps[k]), gyro[k], accel[k])
            k += 1
        gray = to_gray(fr.image)
        pred = fb.predict(fr.stamp_ns)
        obs = edge(fr, gray, None if pred is None else pred[0])
        if front_end_first:
            res = fb.process(gray, fr.stamp_ns, obs, front_end_first=True)
        else:
            was_edge = fb.arbiter.source == POSE_SOURCE_EDGE
            early = fb.begin(fr.stamp_ns, obs)
            if early is not None and rate.skip(fr.stamp_ns, was_edge):
                fb.skip_front_end()
                res = early
            else:
                rate.ran(fr.stamp_ns)
                res = fb.finish(gray)
        p = res.pose
        rec = FrameRecord(
            fr.stamp_ns,
            p.source,
            p.T_slope_camera.copy(),
            p.covariance.copy(),
            res.vio.T_slope_camera,
            res.vio.covariance,
            fr.T_gt,
            fr.in_view,
            obs.state,
            p.relock,
            p.jump_m,
            p.jump_deg,
            list(res.stats.flags),
            res.ms,
            res.cpu_ms,
            res.stats.landmarks_in_view,
            res.stats.pnp_inliers,
            None if res.odom is None else res.odom.copy(),
            getattr(edge, "last_ms", float("nan")),
            res.pose_ms,
        )
        out.append(rec)
        if on_frame is not None:
            on_frame(rec)
    return out


def render_session(
    session: Any, *, until_s: float | None = None, progress: bool = False, desc: str = "render"
) -> list[ReplayFrame]:
    """Render a :class:`~rock_sim.session.SyntheticSession` (up to ``until_s`` [s]) into frames
    with ground truth and the target-in-view flag (>= half of the init view's target in the image)."""
    from tqdm import tqdm

    times = session.frame_times
    n = len(times) if until_s is None else int(np.searchsorted(times, until_s, side="right"))
    vis = session.target_visible_fraction(times[:n])
    out = []
    for i in tqdm(range(n), desc=desc, unit="frame", disable=not progress):
        fr = session.render(i)
        v = vis[i]
        out.append(ReplayFrame(fr.stamp_ns, fr.image, fr.T_slope_camera, bool(v >= 0.5) if np.isfinite(v) else None))
    return out
