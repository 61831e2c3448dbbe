"""The edge tracker's results joined per frame stamp, and the clock-jump policy of the VIO (no rclpy).

The edge tracker publishes the pose and the status of a frame on two topics, which arrive in any order.
:class:`EdgeResultSync` keeps both per image stamp (bounded), says whether a frame's result is still worth
waiting for, and turns what it holds into the :class:`~rock_tracking.vio.arbiter.EdgeObservation` of the frame.
It has no threads and no clock: :class:`EdgeResultWaiter` is the thin blocking wrapper the node uses (a
condition shared with the node's callbacks, a deadline on an injectable monotonic clock).

:class:`ClockJumpPolicy` decides when the image stamps went back far enough (a bag replayed in a loop, a clock
step) that the filter, the IMU buffer and the edge results belong to an old timeline: the VIO starts over and
keeps only what is stamped around the new frame.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rock_msgs_py.contract import EDGE_STATE_SKIPPED
from rock_tracking.vio.arbiter import TRACKING, EdgeObservation

F64 = NDArray[np.float64]

#: edge results kept per topic (the oldest received go first); a second at 30 Hz with margin [frames]
EDGE_RESULTS_KEPT = 60
#: image stamps this much older than the previous frame's mean the clock went back: the VIO starts over [ns]
CLOCK_JUMP_NS = 1_000_000_000
#: after a clock jump, edge results and IMU samples stamped this far before / after the new frame are kept [ns]
NEW_TIMELINE_BEFORE_NS = 500_000_000
NEW_TIMELINE_AFTER_NS = 200_000_000


@dataclass(frozen=True)
class EdgeLookup:
    """What the synchroniser holds for one frame.

    ``observation`` is None when no status came for it (``status_missing``); ``skipped``: the tracker
    dropped the frame unprocessed (state SKIPPED).
    """

    observation: EdgeObservation | None
    status_missing: bool
    skipped: bool


class EdgeResultSync:
    """Edge poses and statuses joined per image stamp [ns]; each book holds at most ``capacity`` entries."""

    def __init__(self, capacity: int = EDGE_RESULTS_KEPT) -> None:
        if capacity < 1:
            raise ValueError(f"EdgeResultSync capacity {capacity} must be >= 1")
        self.capacity = capacity
        self._status: OrderedDict[int, tuple[str, float]] = OrderedDict()  # stamp -> (state, inlier ratio)
        self._pose: OrderedDict[int, tuple[F64, F64]] = OrderedDict()  # stamp -> (T_slope_camera, covariance)

    def add_pose(self, stamp_ns: int, T_slope_camera: F64, covariance: F64) -> None:
        """The tracker's pose (4,4) and covariance (6,6) for the frame stamped ``stamp_ns``."""
        self._pose[stamp_ns] = (T_slope_camera, covariance)
        _bound(self._pose, self.capacity)

    def add_status(self, stamp_ns: int, state: str, inlier_ratio: float = float("nan")) -> None:
        """The tracker's ``state`` (WAITING_FOR_INIT / TRACKING / LOST / SKIPPED) and inlier ratio for a frame."""
        self._status[stamp_ns] = (state, inlier_ratio)
        _bound(self._status, self.capacity)

    def pending(self, stamp_ns: int) -> bool:
        """Whether the frame's result is still worth waiting for.

        True while a tracker is talking and has not reached this frame yet (no status for it, and none newer),
        or while its status says TRACKING and its pose (the other topic) has not come.
        """
        status = self._status.get(stamp_ns)
        if status is None:
            return bool(self._status) and max(self._status) < stamp_ns
        return status[0] == TRACKING and stamp_ns not in self._pose

    def lookup(self, stamp_ns: int) -> EdgeLookup:
        """The frame's observation from what has come: TRACKING without its pose counts as LOST."""
        status = self._status.get(stamp_ns)
        if status is None:
            return EdgeLookup(None, status_missing=True, skipped=False)
        state, inliers = status
        pose = self._pose.get(stamp_ns)
        if state == TRACKING and pose is not None:
            obs = EdgeObservation(state, pose[0], pose[1], inliers)
        else:
            obs = EdgeObservation("LOST" if state == TRACKING else state, inlier_ratio=inliers)
        return EdgeLookup(obs, status_missing=False, skipped=state == EDGE_STATE_SKIPPED)

    def keep_window(self, lo_ns: int, hi_ns: int) -> None:
        """Drop every result stamped outside [lo_ns, hi_ns] (an old timeline after a clock jump)."""
        for book in (self._status, self._pose):
            for k in [k for k in book if not lo_ns <= k <= hi_ns]:
                del book[k]

    @property
    def sizes(self) -> tuple[int, int]:
        """(statuses, poses) held."""
        return len(self._status), len(self._pose)


def _bound(book: OrderedDict[int, tuple[str, float]] | OrderedDict[int, tuple[F64, F64]], capacity: int) -> None:
    while len(book) > capacity:
        book.popitem(last=False)


class EdgeResultWaiter:
    """The blocking side of :class:`EdgeResultSync`: the node's callbacks add results, its worker waits.

    ``cond`` is the condition the node's other callbacks share (its lock); ``clock`` a monotonic clock [s].
    """

    def __init__(
        self, sync: EdgeResultSync, cond: threading.Condition, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.sync = sync
        self.cond = cond
        self._clock = clock

    def add_pose(self, stamp_ns: int, T_slope_camera: F64, covariance: F64) -> None:
        with self.cond:
            self.sync.add_pose(stamp_ns, T_slope_camera, covariance)
            self.cond.notify_all()

    def add_status(self, stamp_ns: int, state: str, inlier_ratio: float) -> None:
        with self.cond:
            self.sync.add_status(stamp_ns, state, inlier_ratio)
            self.cond.notify_all()

    def wait(
        self,
        stamp_ns: int,
        timeout_s: float,
        stop: Callable[[], bool] = lambda: False,
        take: Callable[[float], object] | None = None,
    ) -> EdgeLookup:
        """The frame's result, waiting up to ``timeout_s`` [s] while it is pending and ``stop()`` is false.

        ``take(remaining_s)``: for a caller that receives the results itself (a wait set in the worker, no
        executor): it blocks up to that long for messages and hands them to :meth:`add_pose` /
        :meth:`add_status`; it is called without ``cond`` held. None: another thread adds them (wait on
        ``cond``)."""
        deadline = self._clock() + timeout_s
        if take is not None:
            while True:
                with self.cond:
                    if not self.sync.pending(stamp_ns) or stop():
                        return self.sync.lookup(stamp_ns)
                remaining = deadline - self._clock()
                if remaining <= 0:
                    break
                take(remaining)
            with self.cond:
                return self.sync.lookup(stamp_ns)
        with self.cond:
            while self.sync.pending(stamp_ns) and not stop():
                remaining = deadline - self._clock()
                if remaining <= 0:
                    break
                self.cond.wait(timeout=remaining)
            return self.sync.lookup(stamp_ns)

    def keep_window(self, lo_ns: int, hi_ns: int) -> None:
        with self.cond:
            self.sync.keep_window(lo_ns, hi_ns)


@dataclass(frozen=True)
class ClockJump:
    """Stamps went back ``back_s`` [s]: keep only what is stamped in [keep_from_ns, keep_to_ns]."""

    back_s: float
    keep_from_ns: int
    keep_to_ns: int

    def keeps(self, stamp_ns: int) -> bool:
        return self.keep_from_ns <= stamp_ns <= self.keep_to_ns


class ClockJumpPolicy:
    """Watches the image stamps [ns] and says when the VIO must start over.

    Only a step back of more than ``back_ns`` restarts: a step forward is a gap, which the core already
    treats as a dropped frame / IMU dropout (flagged, covariance inflated) and the next edge lock corrects.
    """

    def __init__(
        self,
        back_ns: int = CLOCK_JUMP_NS,
        keep_before_ns: int = NEW_TIMELINE_BEFORE_NS,
        keep_after_ns: int = NEW_TIMELINE_AFTER_NS,
    ) -> None:
        self.back_ns = back_ns
        self.keep_before_ns = keep_before_ns
        self.keep_after_ns = keep_after_ns
        self.last_frame_ns: int | None = None

    def frame(self, stamp_ns: int) -> ClockJump | None:
        """The next frame's stamp: a :class:`ClockJump` when the VIO must restart on it, else None."""
        last, self.last_frame_ns = self.last_frame_ns, stamp_ns
        if last is None or stamp_ns >= last - self.back_ns:
            return None
        return ClockJump((last - stamp_ns) * 1e-9, stamp_ns - self.keep_before_ns, stamp_ns + self.keep_after_ns)
