"""``VioFallback``: the VIO and the pose arbiter wired together (what the node and the evaluation run).

Per frame::

    fb.add_imu(stamp_ns, gyro, accel)            # every IMU sample, in stamp order
    T_pred, cov_pred = fb.predict(stamp_ns)      # before the edge tracker sees the frame
    edge = EdgeObservation(state, T, cov)         # the tracker's result (re-acquired from T_pred)
    out = fb.process(gray, stamp_ns, edge)        # -> FallbackOutput

or, to publish the pose before the KLT front end runs when the edge pose decides it (EDGE mode)::

    early = fb.begin(stamp_ns, edge)              # FallbackOutput (EDGE) or None (needs the visual update)
    if early is not None: publish(early)          # pose / odom final; front-end stats not yet filled
    out = fb.finish(gray)                         # KLT, ray casting, landmarks (+ visual update, arbitration)

``process(..., front_end_first=True)`` runs the KLT before the arbitration instead; the results are
the same (the EDGE-mode pose, the gate and the EKF update with the edge pose use no features; the
landmark work from the edge pose is deferred until the features exist, in the same order).

``FallbackOutput.pose`` is the authoritative ``rock/camera_pose``; ``odom`` is the continuous
``T_odom_camera`` for ``rock/vio/odom``: the VIO filter's own estimate, with the re-lock
correction absorbed into ``T_odom_slope`` so it never jumps; ``predicted`` is the pose for
``rock/vio/predicted_pose`` (None while the edge tracker is locked).

No jump at the loss: the VIO filter fuses the edge poses (it is never forced onto them, which
would corrupt its bias estimates, and it smooths the tracker's frame-to-frame noise), so on the
last EDGE frame it differs from the edge pose by about the tracker's noise.  The output is
``T_vio · D`` with the camera-frame offset ``D = T_vio⁻¹ · T_edge`` of the last EDGE frame,
which then decays to identity with time constant ``offset_decay_s``: the pose continues from
the last edge pose without a jump and glides onto the (better) filtered estimate.  On that first
frame the filter also undoes its last ``loss_rollback_frames`` edge updates (the tracker's poses
degrade as the target leaves the view) and ``D`` is re-expressed so the output is unchanged.

Re-lock: an edge pose whose own 1-σ exceeds ``relock_max_sigma_m`` / ``relock_max_sigma_deg`` is
not used to re-lock (flagged EDGE_INCONSISTENT): the tracker's false locks on the wrong edges as
the target comes back carry such covariances, and re-anchoring on one would drag the VIO with it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rock_geometry.camera import PinholeCamera
from rock_geometry.pose import RIGID_TOL, invert
from rock_msgs_py.contract import POSE_SOURCE_EDGE, POSE_SOURCE_NONE, POSE_SOURCE_VIO, TrackerState
from rock_tracking.vio.arbiter import ArbiterOutput, EdgeObservation, PoseArbiter, VioEstimate, pose_is_valid
from rock_tracking.vio.config import VioConfig
from rock_tracking.vio.estimator import FrameStats, VisualInertialOdometry
from rock_tracking.vio.geometry import SiteGeometry
from rock_tracking.vio.kernels import is_rigid_pose, so3_exp, so3_log

__all__ = ["EDGE_FRONTEND_MAX_HZ", "FallbackOutput", "FrontEndRate", "VioFallback"]

F64 = NDArray[np.float64]

#: the vio_fallback node's default ``edge_frontend_max_hz`` (:class:`FrontEndRate`) [Hz]
EDGE_FRONTEND_MAX_HZ = 10.0


@dataclass
class FallbackOutput:
    """One frame: the arbitrated ``pose``; ``odom`` T_odom_camera (4,4) with ``odom_covariance``;
    ``predicted`` (T, cov) for the edge tracker or None; ``stats`` of the VIO; ``ms`` core time
    [ms] (wall) and ``cpu_ms`` (this thread's CPU time); ``vio``: the VIO's own estimate of the
    frame, before any re-anchoring (what the re-lock jump is measured against); ``pose_ms``: core
    time [ms] until ``pose`` was known (less than ``ms`` in EDGE mode, where the front end runs after
    the arbitration); ``frontend_done``: False for the early output of :meth:`VioFallback.begin`
    (``stats`` not filled yet, flags of the front end still missing)."""

    pose: ArbiterOutput
    vio: VioEstimate
    odom: F64 | None
    odom_covariance: F64
    predicted: tuple[F64, F64] | None
    stats: FrameStats
    ms: float
    cpu_ms: float
    pose_ms: float = 0.0
    frontend_done: bool = False


@dataclass
class _Pending:
    """A frame between :meth:`VioFallback.begin` and :meth:`VioFallback.finish`: the (gated) edge
    observation, whether the tracker said TRACKING (before the gates: the front end's locked mode), the output
    if it is already known (EDGE mode), the landmark work left for the front end (edge pose, fused covariance,
    re-lock) and the time spent so far [ms]."""

    stamp_ns: int
    edge: EdgeObservation | None
    inconsistent: bool
    edge_tracking: bool = False
    out: FallbackOutput | None = None
    anchor: tuple[F64, F64, bool] | None = None
    n_flags: int = 0
    ms: float = 0.0
    cpu_ms: float = 0.0


def _invert(T: F64) -> F64:
    """:func:`rock_geometry.pose.invert` (the same arithmetic) with its rigidity check compiled; a transform that
    fails it goes through ``invert`` itself, which raises naming the problem."""
    if not is_rigid_pose(T, tol=RIGID_TOL):
        return invert(T)
    R = T[:3, :3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


def _rotate_cov(cov6: F64, R: F64) -> F64:
    """A (position, rotation) covariance expressed in a frame rotated by ``R``."""
    M = np.zeros((6, 6))
    M[:3, :3] = R
    M[3:, 3:] = R
    return M @ cov6 @ M.T


def _mahalanobis2(T_a: F64, T_b: F64, cov6: F64) -> float:
    """Squared Mahalanobis distance between two poses with a (position, rotation) covariance (ROS order)."""
    z = np.concatenate([T_a[:3, 3] - T_b[:3, 3], so3_log(T_a[:3, :3] @ T_b[:3, :3].T)])
    try:
        return float(z @ np.linalg.solve(cov6, z))
    except np.linalg.LinAlgError:
        return float("inf")


def _edge_tracking(edge: EdgeObservation | None) -> bool:
    """The edge tracker said TRACKING with a usable pose (before the consistency gates)."""
    return edge is not None and edge.state == TrackerState.TRACKING and pose_is_valid(edge.T_slope_camera)


def _gray(image: NDArray[np.generic]) -> NDArray[np.uint8]:
    if image.ndim == 2 and image.dtype == np.uint8 and image.size:
        mono: NDArray[np.uint8] = image.view(np.uint8)  # as to_gray returns it, without importing the tracker (numba)
        return mono
    from rock_tracking.tracker.tracker import to_gray

    return to_gray(image)


class FrontEndRate:
    """While the edge tracker holds the lock, the front end (KLT, landmarks) runs on at most ``max_hz`` frames
    per second; every other frame gets its pose only (:meth:`VioFallback.skip_front_end`) and the features
    track across it.  A frame after a VIO / NONE one always gets it (the re-lock), and so does every VIO /
    NONE frame (its visual update needs the features).  ``max_hz`` 0: every frame.  The node and
    :func:`~rock_tracking.vio.replay.replay` share this rule."""

    def __init__(self, max_hz: float) -> None:
        self.max_hz = float(max_hz)
        self.last_ns: int | None = None  # stamp of the last frame the front end ran on

    def skip(self, stamp_ns: int, was_edge: bool) -> bool:
        """True when an EDGE-mode frame stamped ``stamp_ns`` should skip the front end (``was_edge``: the
        previous frame was EDGE too).  Call :meth:`ran` for the frames that run it."""
        hz = self.max_hz
        return bool(hz > 0 and was_edge and self.last_ns is not None and int(stamp_ns) - self.last_ns < 0.9e9 / hz)

    def ran(self, stamp_ns: int) -> None:
        """The front end ran on the frame stamped ``stamp_ns``."""
        self.last_ns = int(stamp_ns)

    def reset(self) -> None:
        """Forget the last run (a restart of the VIO)."""
        self.last_ns = None


class VioFallback:
    """VIO + arbiter (see the module docstring). ``camera``: the intrinsics of the frames."""

    def __init__(
        self, camera: PinholeCamera, config: VioConfig | None = None, geometry: SiteGeometry | None = None
    ) -> None:
        """``geometry``: the site model for ray-cast (absolute) landmarks, or None (triangulation only)."""
        self.config = cfg = config or VioConfig()
        self.camera = camera
        self.vio = VisualInertialOdometry(camera, cfg, geometry)
        front = self.vio.front  # the reduced front-end work while the edge tracker holds the lock (KltFrontEnd)
        front.locked_reference_every = int(cfg.klt_locked_reference_every)
        front.locked_backward_every = int(cfg.klt_locked_backward_every)
        floor = (cfg.edge_position_sigma_m,) * 3 + (float(np.deg2rad(cfg.edge_rotation_sigma_deg)),) * 3
        self.arbiter = PoseArbiter(cfg.none_after_s, cfg.max_position_sigma_m, cfg.max_rotation_sigma_deg, floor)
        self._edge_rejects = 0
        self.edge_rejected = 0
        self.T_odom_slope: F64 | None = None
        self.D = np.eye(4)  # output = VIO pose · D (camera-frame offset), decays to I while not EDGE
        self._last_ns: int | None = None
        self._predicted_for: int | None = None
        self._pred: tuple[F64, F64] | None = None
        self._pred_ms = 0.0
        self._pred_cpu = 0.0
        self._pending: _Pending | None = None
        self._tracked_for: int | None = None  # stamp of the frame the front end has run on
        #: evaluation hook (None in production): called on the first frame after each loss, after the rollback and
        #: before the visual update, with the VIO and the frame's stamp [ns]; ``rockar bench vio --true-handover``
        #: swaps the simulator's true states in there to measure what the hand-over costs.  The output offset is
        #: re-expressed around it (no jump of the output).
        self.loss_hook: Callable[[VisualInertialOdometry, int], None] | None = None

    def add_imu(self, stamp_ns: int, gyro: F64, accel: F64) -> bool:
        """One IMU sample (see :meth:`VisualInertialOdometry.add_imu`)."""
        return self.vio.add_imu(stamp_ns, gyro, accel)

    def add_imu_many(self, stamps_ns: NDArray[np.int64], gyro: F64, accel: F64) -> int:
        """IMU samples in stamp order (see :meth:`VisualInertialOdometry.add_imu_many`); returns how many were
        rejected."""
        return self.vio.add_imu_many(stamps_ns, gyro, accel)

    def predict(self, stamp_ns: int) -> tuple[F64, F64] | None:
        """IMU-only prediction for the frame stamped ``stamp_ns``: (T_slope_camera, cov), or None before the
        first lock and while the source is NONE (an untrustworthy prediction would keep the edge tracker
        from falling back to its own re-initialisation at the predefined pose)."""
        t0, c0 = time.perf_counter(), time.thread_time()
        T, C = self.vio.predict(stamp_ns)
        self._predicted_for = int(stamp_ns)
        usable = self.vio.initialised and self.arbiter.source != POSE_SOURCE_NONE
        self._pred = (T @ self._decayed(stamp_ns), C) if usable else None
        self._pred_ms = (time.perf_counter() - t0) * 1e3
        self._pred_cpu = (time.thread_time() - c0) * 1e3
        return self._pred

    def _decayed(self, stamp_ns: int) -> F64:
        """The output offset D decayed from the last frame to ``stamp_ns`` (identity after a long time)."""
        if self._last_ns is None:
            return self.D
        dt = max(0.0, (int(stamp_ns) - self._last_ns) * 1e-9)
        f = float(np.exp(-dt / self.config.offset_decay_s))
        D = np.eye(4)
        D[:3, :3] = so3_exp(f * so3_log(self.D[:3, :3]))
        D[:3, 3] = f * self.D[:3, 3]
        return D

    # --- per frame: arbitration first when the edge pose decides, front end afterwards ----------------------
    def process(
        self, gray: NDArray[np.generic], stamp_ns: int, edge: EdgeObservation | None, *, front_end_first: bool = False
    ) -> FallbackOutput:
        """The whole frame: :meth:`begin` then :meth:`finish` (see the module docstring).

        ``front_end_first``: run the KLT front end before the arbitration, as a single-step pipeline
        would; the result is the same, only the pose is known later in EDGE mode (kept as the reference
        order for the equivalence test)."""
        if front_end_first:
            if self._predicted_for != int(stamp_ns):
                self.predict(stamp_ns)
            t0, c0 = time.perf_counter(), time.thread_time()
            self._track(gray, int(stamp_ns), _edge_tracking(edge))
            self._pred_ms += (time.perf_counter() - t0) * 1e3  # counted like the prediction: before begin()
            self._pred_cpu += (time.thread_time() - c0) * 1e3
        self.begin(stamp_ns, edge)
        return self.finish(gray)

    def begin(self, stamp_ns: int, edge: EdgeObservation | None) -> FallbackOutput | None:
        """Everything that needs only the edge observation: the consistency gate and, when the edge pose
        is used (EDGE mode), the arbitration, the filter update with the edge pose and the odometry.

        Returns the frame's output then (``pose`` and ``odom`` final, ``frontend_done`` False: publish it
        at once) and leaves the front end (KLT, ray casting, landmark bookkeeping) to :meth:`finish`;
        returns None when the frame needs the visual update first (edge not locked or rejected by the
        gate: VIO / NONE).  Call :meth:`finish` with the frame's image in both cases."""
        if self._predicted_for != int(stamp_ns):
            self.predict(stamp_ns)
        t0, c0 = time.perf_counter(), time.thread_time()
        self._predicted_for = None
        vio = self.vio
        tracking = _edge_tracking(edge)  # what the tracker said, before the gates (the front end's mode)
        edge_locked = tracking
        inconsistent = False
        if edge_locked and edge is not None and vio.initialised and self.arbiter.source != POSE_SOURCE_EDGE:
            # a re-lock on a pose the tracker itself calls uncertain (a false lock on the wrong edges as the
            # target comes back) would re-anchor the VIO on it: wait for a confident lock
            if not self._confident(edge.covariance):
                inconsistent = True
                self.edge_rejected += 1
                edge = EdgeObservation(TrackerState.LOST, None, None, edge.inlier_ratio)
                edge_locked = False
        if edge_locked and edge is not None and vio.initialised:
            # an edge pose the VIO cannot explain (tracker locked onto the wrong edges, e.g. as the target
            # leaves the view) is not used, unless the tracker insists for edge_reject_max_frames frames
            C_edge = self.arbiter.edge_covariance(edge.covariance)
            T_pred = vio.filter.T @ self.D
            C_pred = vio.filter.pose_covariance
            d2 = _mahalanobis2(edge.T_slope_camera, T_pred, C_pred + C_edge)  # type: ignore[arg-type]
            if d2 > self.config.edge_gate_chi2 and self._edge_rejects < self.config.edge_reject_max_frames:
                inconsistent = True
                self._edge_rejects += 1
                self.edge_rejected += 1
                edge = EdgeObservation(TrackerState.LOST, None, None, edge.inlier_ratio)
                edge_locked = False
            else:
                self._edge_rejects = 0
        else:
            self._edge_rejects = 0
        pend = self._pending = _Pending(int(stamp_ns), edge, inconsistent, tracking)
        if edge_locked:
            pend.out = self._arbitrate(pend)
        pend.ms = (time.perf_counter() - t0) * 1e3 + self._pred_ms
        pend.cpu_ms = (time.thread_time() - c0) * 1e3 + self._pred_cpu
        if pend.out is None:
            return None
        pend.out.ms = pend.out.pose_ms = pend.ms
        pend.out.cpu_ms = pend.cpu_ms
        return pend.out

    def _confident(self, cov: F64 | None) -> bool:
        """The edge tracker's own covariance (NaN / missing: unknown, accepted) is within the re-lock limits."""
        if cov is None:
            return True
        C = np.asarray(cov, dtype=np.float64)
        if C.shape != (6, 6) or not np.all(np.isfinite(C)):
            return True
        d = np.sqrt(np.maximum(np.diag(C), 0.0))
        cfg = self.config
        return bool(np.max(d[:3]) <= cfg.relock_max_sigma_m and np.max(d[3:]) <= np.deg2rad(cfg.relock_max_sigma_deg))

    def pose_only(self, stamp_ns: int, edge: EdgeObservation | None) -> FallbackOutput | None:
        """A frame that gets no front end (the node is behind): in EDGE mode its arbitrated pose, from
        :meth:`begin`, with the filter updated by the edge pose; the features simply skip this frame (KLT
        tracks across the gap like across a dropped frame). None when the frame would need the visual
        update (VIO / NONE): its pose is dropped then."""
        if not (edge is not None and edge.state == TrackerState.TRACKING and pose_is_valid(edge.T_slope_camera)):
            return None
        if not self.vio.initialised:
            return None
        out = self.begin(stamp_ns, edge)
        if out is None:
            self._pending = None
            return None
        self.skip_front_end()
        return out

    def skip_front_end(self) -> None:
        """End an EDGE-mode frame after :meth:`begin` returned its pose, without the front end (a node that
        is behind, or one that runs the front end at a lower rate while the edge tracker holds the lock):
        the filter already has the edge pose; no landmarks come from this frame, and the features skip it
        (KLT tracks across the gap like across a dropped frame).  Raises when the last :meth:`begin` gave
        no pose (VIO / NONE: that frame needs :meth:`finish`)."""
        pend = self._pending
        if pend is None or pend.out is None:
            raise RuntimeError("VioFallback.skip_front_end(): only after begin() returned an EDGE-mode pose")
        self._pending = None
        pend.out.frontend_done = True  # nothing more will come for this frame

    def finish(self, gray: NDArray[np.generic]) -> FallbackOutput:
        """The rest of the frame after :meth:`begin`: the front end, then either the landmark bookkeeping
        for the edge pose (EDGE mode) or the visual update and the arbitration (VIO / NONE)."""
        pend = self._pending
        if pend is None:
            raise RuntimeError("VioFallback.finish() called without begin() for this frame: call begin() first")
        self._pending = None
        t0, c0 = time.perf_counter(), time.thread_time()
        vio = self.vio
        if self._tracked_for != pend.stamp_ns:
            self._track(gray, pend.stamp_ns, pend.edge_tracking)
        if pend.out is None:  # VIO / NONE: the visual update needs this frame's features
            if self.arbiter.source == POSE_SOURCE_EDGE and vio.initialised:
                self._rollback(pend.stamp_ns)
            vio.visual_update()
            out = self._arbitrate(pend)
        else:
            out = pend.out
            # the front end's flags (DARK, LOW_TEXTURE) where the front-end-first order has them
            new = vio.stats.flags[pend.n_flags :]
            if new:
                out.vio.flags[pend.n_flags : pend.n_flags] = new
                out.pose.flags[pend.n_flags : pend.n_flags] = new
            if pend.anchor is not None:
                T_edge, C_fuse, relock = pend.anchor
                vio.add_landmarks(T_edge, C_fuse)
                if relock:
                    vio.map.drop_non_metric()
        out.ms = pend.ms + (time.perf_counter() - t0) * 1e3
        out.cpu_ms = pend.cpu_ms + (time.thread_time() - c0) * 1e3
        if pend.out is None:
            out.pose_ms = out.ms
        self._tracked_for = None
        out.frontend_done = True
        out.stats = vio.stats
        out.stats.flags = out.pose.flags
        out.stats.ms = out.ms
        return out

    def _rollback(self, stamp_ns: int) -> None:
        """First frame after a loss: undo the last edge updates in the VIO (:meth:`~.estimator.
        VisualInertialOdometry.rollback_edge`), then call :attr:`loss_hook` (if set), with the output offset ``D``
        re-expressed, so the output still continues from the last edge pose (no jump) and glides onto the
        rolled-back estimate."""
        vio = self.vio
        D = self._decayed(stamp_ns)
        T_old = vio.filter.T
        changed = vio.rollback_edge()
        if self.loss_hook is not None:
            self.loss_hook(vio, int(stamp_ns))
            changed = True
        if changed:
            self.D = _invert(vio.filter.T) @ T_old @ D
            self._last_ns = int(stamp_ns)

    def _track(self, gray: NDArray[np.generic], stamp_ns: int, edge_tracking: bool) -> None:
        """The KLT front end on the frame stamped ``stamp_ns`` (once per frame); ``edge_tracking``: the edge
        tracker said TRACKING for it (the front end's locked mode, ``klt_locked_*_every``)."""
        self.vio.front.locked = edge_tracking
        self.vio.track(_gray(gray))
        self._tracked_for = int(stamp_ns)

    def _arbitrate(self, pend: _Pending) -> FallbackOutput:
        """Arbitration, the filter update with the edge pose (re-anchoring) and the odometry of one frame.
        The landmarks from the edge pose need the frame's features: added now if the front end already ran,
        else recorded in ``pend.anchor`` for :meth:`finish`."""
        vio = self.vio
        stamp_ns = pend.stamp_ns
        pend.n_flags = len(vio.stats.flags)
        raw = vio.estimate()
        if pend.inconsistent:
            raw.flags.append("EDGE_INCONSISTENT")
        T_before = raw.T_slope_camera.copy()
        # what the arbiter sees: the VIO continued from the last edge pose
        self.D = self._decayed(stamp_ns)
        self._last_ns = int(stamp_ns)
        est = VioEstimate(T_before @ self.D, raw.covariance, raw.ok, raw.flags)
        out = self.arbiter.update(int(stamp_ns), pend.edge, est)
        if out.reanchor:
            was_init = vio.initialised
            C_fuse = out.covariance.copy()
            vio.fuse_edge(out.T_slope_camera, C_fuse)
            T_after = vio.filter.T
            if self._tracked_for == stamp_ns:  # the front end already ran on this frame
                vio.add_landmarks(out.T_slope_camera, C_fuse)
                if out.relock:
                    vio.map.drop_non_metric()
            else:
                pend.anchor = (out.T_slope_camera, C_fuse, bool(out.relock))
            if self.T_odom_slope is None or not was_init:
                self.T_odom_slope = _invert(T_after)  # odom starts at the first anchored pose
            elif out.relock:
                # absorb the re-lock correction: T_odom_camera stays continuous
                self.T_odom_slope = self.T_odom_slope @ T_before @ _invert(T_after)
            self.D = _invert(T_after) @ out.T_slope_camera
        odom = None
        odom_cov = vio.filter.pose_covariance
        if self.T_odom_slope is not None and vio.initialised:
            odom = self.T_odom_slope @ vio.filter.T
            odom_cov = _rotate_cov(odom_cov, self.T_odom_slope[:3, :3])
        predicted = (
            None
            if out.source != POSE_SOURCE_VIO or not vio.initialised
            else (vio.filter.T @ self.D, vio.filter.pose_covariance)
        )
        return FallbackOutput(out, est, odom, odom_cov, predicted, vio.stats, 0.0, 0.0)
