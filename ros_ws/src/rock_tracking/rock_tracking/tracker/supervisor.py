"""The tracker's state machine (init / tracking / lost), pure: it consumes one :class:`Measurement` per frame.

Paper §2.3 and fig. 9.  WAITING_FOR_INIT starts each measurement from an anchor pose (the predefined
initial pose, a VIO prediction or the last tracked pose) and follows the estimate while it stays near
the anchor; ``init_frames`` consecutive frames with an inlier ratio ``>= init_inlier_ratio`` make it
TRACKING.  TRACKING starts from the last pose (or a constant-velocity prediction) and is LOST after
``lost_frames`` low-ratio frames or at once on an implausible jump.  LOST re-acquires like
WAITING_FOR_INIT, anchored at the last tracked pose.  No image, no camera here: the tests drive it with
scripted measurements.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rock_geometry.pose import invert, so3_log
from rock_msgs_py.contract import TrackerState
from rock_tracking.tracker.config import TrackerConfig

F64 = NDArray[np.float64]


def pose_delta(T_a: F64, T_b: F64) -> tuple[float, float]:
    """(translation [m], rotation [deg]) between two poses of the same kind (e.g. T_slope_camera)."""
    D = invert(T_a) @ T_b
    return float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])), float(np.rad2deg(np.linalg.norm(so3_log(D[:3, :3]))))


def _camera_delta(A_cs: F64, B_cs: F64) -> tuple[float, float]:
    """:func:`pose_delta` of ``invert(A_cs)`` and ``invert(B_cs)`` (camera centres [m], rotation [deg]) without
    validating or inverting: the per-frame jump and deviation tests (rotation from the trace, ~1e-6 deg)."""
    a, b = A_cs.tolist(), B_cs.tolist()  # 4x4: plain floats are faster than NumPy at this size
    dc = [sum(a[k][i] * a[k][3] - b[k][i] * b[k][3] for k in range(3)) for i in range(3)]
    cos = 0.5 * (sum(a[i][j] * b[i][j] for i in range(3) for j in range(3)) - 1.0)
    return math.sqrt(sum(d * d for d in dc)), math.degrees(math.acos(min(1.0, max(-1.0, cos))))


def _rigid_inverse(T: F64) -> F64:
    """Inverse of a rigid 4x4 transform without validation: the tracker's own poses, whose rotations drift
    from orthonormal by ~1e-5 over a long track (more than :func:`invert`'s check allows)."""
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


@dataclass
class Measurement:
    """One frame's coarse-to-fine search and fit, before any state logic.

    ``T_camera_slope`` (4, 4): the refined pose (the start pose where no fit succeeded);
    ``covariance`` (6, 6): of the camera-frame left increment [m², rad²] (NaN without a fit);
    ``inlier_ratio`` in [0, 1] (0 with fewer than ``min_sites`` visible sites); ``n_visible`` the
    visible sites (its denominator); ``n_ok`` the inliers; ``iterations`` Gauss–Newton iterations
    over all stages; ``site_states`` (N,) ``SiteState`` codes and ``site_uv`` (N, 2) [px] of the
    last stage; ``residual_px`` RMS residual of the inliers; ``fit_ok`` whether the last fit held.
    """

    T_camera_slope: F64
    covariance: F64
    inlier_ratio: float
    n_visible: int
    n_ok: int
    iterations: int
    site_states: NDArray[np.int8]
    site_uv: F64
    residual_px: float
    fit_ok: bool


@dataclass(frozen=True)
class FramePlan:
    """What to measure on the next frame: ``tracking`` selects the tracking stages (else the
    acquisition stages); ``T_start`` (4, 4) the ``T_camera_slope`` to start the search from."""

    tracking: bool
    T_start: F64


@dataclass(frozen=True)
class Verdict:
    """The supervisor's answer to a measurement: the new ``state``, the pose to report
    (``T_camera_slope``; the start pose after an implausible jump) and ``reason`` for a change (or "")."""

    state: TrackerState
    T_camera_slope: F64
    reason: str


class TrackerSupervisor:
    """Init / tracking / lost over :class:`Measurement` s (see the module docstring).

    ``T_camera_slope_init`` (4, 4): the template's predefined initial pose, inverted.
    """

    def __init__(self, config: TrackerConfig, T_camera_slope_init: F64) -> None:
        self.config = config
        self.T_cs_init = np.asarray(T_camera_slope_init, dtype=np.float64).copy()
        self.reset()

    def reset(self, T_slope_camera: F64 | None = None) -> None:
        """Back to WAITING_FOR_INIT at the predefined pose (or at ``T_slope_camera``)."""
        self.state = TrackerState.WAITING_FOR_INIT
        self._anchor = self.T_cs_init.copy() if T_slope_camera is None else invert(T_slope_camera)
        self._cand = self._anchor.copy()
        self._good = 0
        self._bad = 0
        self._since_reset = 0
        self._prev: F64 | None = None
        self._prev2: F64 | None = None

    def track_from(self, T_slope_camera: F64) -> None:
        """TRACKING from ``T_slope_camera`` at once (no velocity), e.g. to time a tracking frame at a chosen pose."""
        self.reset(T_slope_camera)
        self.state = TrackerState.TRACKING
        self._prev = self._anchor.copy()

    def plan(self, predicted_T_camera_slope: F64 | None = None) -> FramePlan:
        """The next frame's start pose; ``predicted_T_camera_slope`` (a VIO prediction, inverted) re-anchors
        an acquisition that has no promising candidate (alternating with the predefined pose)."""
        cfg = self.config
        if self.state == TrackerState.TRACKING and self._prev is not None:
            start = self._prev
            if cfg.motion_model == "constant_velocity" and self._prev2 is not None:
                start = (self._prev @ _rigid_inverse(self._prev2)) @ self._prev
            return FramePlan(True, start)
        pred = predicted_T_camera_slope
        if pred is not None and self._good == 0:
            if self._since_reset % 2 == 1:
                # every other attempt starts from the predefined pose, so a drifted prediction
                # (VIO after a long look-away) cannot keep the tracker from re-locking there
                self._anchor = self.T_cs_init.copy()
                self._cand = self._anchor.copy()
            else:
                pd = pose_delta(invert(pred), invert(self._anchor))
                if pd[0] > 1e-6 or pd[1] > 1e-6:  # a new prediction re-anchors
                    self._anchor = pred
                    self._cand = pred.copy()
        return FramePlan(False, self._cand)

    def update(self, plan: FramePlan, m: Measurement) -> Verdict:
        """Consume the measurement of the frame planned by ``plan``; returns the new state."""
        cfg = self.config
        T, ratio = m.T_camera_slope, m.inlier_ratio
        reported = T
        reason = ""
        if plan.tracking:
            dt, dr = _camera_delta(plan.T_start, T)
            if dt > cfg.max_jump_m or dr > cfg.max_jump_deg:
                reason = f"pose jump {dt:.2f} m / {dr:.1f} deg"
                reported = plan.T_start  # the implausible estimate is not reported
                self._lose()
            elif ratio < cfg.tracking_inlier_ratio or not m.fit_ok:
                self._bad += 1
                self._prev2, self._prev = None, T  # keep following, but no velocity
                if self._bad >= cfg.lost_frames:
                    reason = f"inlier ratio {ratio:.2f} < {cfg.tracking_inlier_ratio} for {self._bad} frames"
                    self._lose()
            else:
                self._bad = 0
                self._prev2, self._prev = self._prev, T
            return Verdict(self.state, reported, reason)
        self._since_reset += 1
        dt, dr = _camera_delta(self._anchor, T)
        if m.fit_ok and dt <= cfg.init_max_deviation_m and dr <= cfg.init_max_deviation_deg:
            self._cand = T
        else:
            self._cand = self._anchor.copy()
            self._good = 0
        if m.fit_ok and ratio >= cfg.init_inlier_ratio:
            self._good += 1
        else:
            self._good = 0
        if self._good >= cfg.init_frames:
            reason = f"initialised: inlier ratio >= {cfg.init_inlier_ratio} for {self._good} frames"
            self.state = TrackerState.TRACKING
            self._prev, self._prev2, self._bad = T, None, 0
        elif self._since_reset >= cfg.reset_after_frames:
            # give up on this estimate: back to the predefined pose
            self._anchor = self.T_cs_init.copy()
            self._cand = self._anchor.copy()
            self._since_reset = 0
            self._good = 0
        return Verdict(self.state, reported, reason)

    def _lose(self) -> None:
        self.state = TrackerState.LOST
        last = self._prev if self._prev is not None else self.T_cs_init
        self._anchor = last.copy()
        self._cand = last.copy()
        self._good = 0
        self._bad = 0
        self._since_reset = 0
        self._prev = self._prev2 = None
