"""The VIO's edge-result synchroniser and clock-jump policy, with explicit stamps (no DDS, no node)."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from rock_tracking.vio.sync import (
    CLOCK_JUMP_NS,
    NEW_TIMELINE_AFTER_NS,
    NEW_TIMELINE_BEFORE_NS,
    ClockJumpPolicy,
    EdgeResultSync,
    EdgeResultWaiter,
)

MS = 1_000_000
PERIOD = 33 * MS
T0 = 1_000 * 10**9


def pose(k: int) -> tuple[np.ndarray, np.ndarray]:
    T = np.eye(4)
    T[0, 3] = float(k)
    return T, np.eye(6) * 1e-4


def test_in_order_pose_then_status_joins_into_a_tracking_observation() -> None:
    s = EdgeResultSync()
    for k in range(3):
        s.add_pose(T0 + k * PERIOD, *pose(k))
        s.add_status(T0 + k * PERIOD, "TRACKING", 0.5 + 0.1 * k)
    for k in range(3):
        assert not s.pending(T0 + k * PERIOD)
        found = s.lookup(T0 + k * PERIOD)
        assert not found.status_missing and not found.skipped
        obs = found.observation
        assert obs is not None and obs.state == "TRACKING" and obs.inlier_ratio == pytest.approx(0.5 + 0.1 * k)
        assert obs.T_slope_camera is not None and obs.T_slope_camera[0, 3] == k
        assert obs.covariance is not None and obs.covariance.shape == (6, 6)


def test_out_of_order_results_join_by_stamp_not_by_arrival() -> None:
    s = EdgeResultSync()
    s.add_status(T0 + 2 * PERIOD, "TRACKING", 0.9)  # a newer status first
    s.add_pose(T0 + 1 * PERIOD, *pose(1))
    s.add_pose(T0 + 2 * PERIOD, *pose(2))
    assert not s.pending(T0 + PERIOD)  # the tracker is past this frame and sent no status for it
    assert s.lookup(T0 + PERIOD).status_missing
    s.add_status(T0 + 1 * PERIOD, "TRACKING", 0.7)  # the older status, late
    for k, ratio in ((1, 0.7), (2, 0.9)):
        obs = s.lookup(T0 + k * PERIOD).observation
        assert obs is not None and obs.state == "TRACKING" and obs.inlier_ratio == ratio
        assert obs.T_slope_camera is not None and obs.T_slope_camera[0, 3] == k


def test_tracking_status_without_its_pose_is_pending_then_lost() -> None:
    s = EdgeResultSync()
    s.add_status(T0, "TRACKING", 0.8)
    assert s.pending(T0)  # the pose travels on the other topic: worth waiting for
    found = s.lookup(T0)  # the wait timed out: not trusted
    assert found.observation is not None and found.observation.state == "LOST"
    assert found.observation.T_slope_camera is None and found.observation.inlier_ratio == 0.8
    s.add_pose(T0, *pose(0))
    assert not s.pending(T0) and s.lookup(T0).observation.state == "TRACKING"  # type: ignore[union-attr]


def test_pose_without_status_is_pending_until_a_newer_status_then_missing() -> None:
    s = EdgeResultSync()
    s.add_pose(T0 + PERIOD, *pose(1))
    assert not s.pending(T0 + PERIOD)  # no tracker talking yet: nothing to wait for
    s.add_status(T0, "TRACKING", 0.5)
    assert s.pending(T0 + PERIOD)  # the tracker is talking and has not reached this frame yet
    assert s.lookup(T0 + PERIOD).status_missing and s.lookup(T0 + PERIOD).observation is None
    s.add_status(T0 + 2 * PERIOD, "LOST", 0.1)
    assert not s.pending(T0 + PERIOD)  # it went past this frame: its status will not come


@pytest.mark.parametrize("state", ["LOST", "WAITING_FOR_INIT", "SKIPPED"])
def test_a_status_that_is_not_tracking_needs_no_pose(state: str) -> None:
    s = EdgeResultSync()
    s.add_status(T0, state, 0.2)
    assert not s.pending(T0)
    found = s.lookup(T0)
    assert found.observation is not None and found.observation.state == state
    assert found.skipped == (state == "SKIPPED")


def test_stale_entries_are_evicted_oldest_received_first_with_bounded_memory() -> None:
    s = EdgeResultSync(capacity=5)
    for k in range(100):
        s.add_pose(T0 + k * PERIOD, *pose(k))
        s.add_status(T0 + k * PERIOD, "TRACKING", 0.5)
        assert max(s.sizes) <= 5
    assert s.sizes == (5, 5)
    assert s.lookup(T0 + 94 * PERIOD).status_missing
    assert s.lookup(T0 + 95 * PERIOD).observation.state == "TRACKING"  # type: ignore[union-attr]
    with pytest.raises(ValueError, match="capacity 0"):
        EdgeResultSync(capacity=0)


def test_keep_window_drops_the_old_timeline() -> None:
    s = EdgeResultSync()
    for stamp in (T0 - 600 * MS, T0 - 400 * MS, T0, T0 + 200 * MS, T0 + 300 * MS):
        s.add_pose(stamp, *pose(0))
        s.add_status(stamp, "TRACKING", 0.5)
    s.keep_window(T0 - 500 * MS, T0 + 200 * MS)
    assert s.sizes == (3, 3)
    assert s.lookup(T0 - 600 * MS).status_missing and s.lookup(T0 + 300 * MS).status_missing
    assert not s.lookup(T0 - 400 * MS).status_missing


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_waiter_returns_at_once_when_nothing_is_pending_or_the_deadline_passed() -> None:
    clock = FakeClock()
    w = EdgeResultWaiter(EdgeResultSync(), threading.Condition(), clock)
    assert w.wait(T0, timeout_s=10.0).status_missing  # no tracker talking: no wait
    w.add_status(T0, "TRACKING", 0.5)
    assert w.wait(T0, timeout_s=0.0).observation.state == "LOST"  # type: ignore[union-attr]
    assert w.wait(T0, timeout_s=10.0, stop=lambda: True).observation.state == "LOST"  # type: ignore[union-attr]


def test_waiter_wakes_when_the_missing_pose_arrives() -> None:
    w = EdgeResultWaiter(EdgeResultSync(), threading.Condition())
    w.add_status(T0, "TRACKING", 0.5)
    sender = threading.Thread(target=lambda: w.add_pose(T0, *pose(3)))
    with w.cond:  # the sender can only add the pose once the worker waits (releases the condition)
        sender.start()
        found = w.wait(T0, timeout_s=60.0)
    sender.join()
    assert found.observation is not None and found.observation.state == "TRACKING"


def test_clock_jump_backwards_restarts_and_keeps_the_new_timeline() -> None:
    p = ClockJumpPolicy()
    assert p.frame(T0) is None  # the first frame
    assert p.frame(T0 + PERIOD) is None
    assert p.frame(T0 + PERIOD - CLOCK_JUMP_NS) is None  # back by exactly the limit: reordered, not a jump
    new = T0 - 5 * 10**9
    jump = p.frame(new)
    assert jump is not None and jump.back_s == pytest.approx((T0 + PERIOD - CLOCK_JUMP_NS - new) * 1e-9)
    assert (jump.keep_from_ns, jump.keep_to_ns) == (new - NEW_TIMELINE_BEFORE_NS, new + NEW_TIMELINE_AFTER_NS)
    assert jump.keeps(new) and jump.keeps(new - NEW_TIMELINE_BEFORE_NS) and not jump.keeps(T0)
    assert p.frame(new + PERIOD) is None  # the new timeline goes on


def test_clock_jump_forwards_is_a_gap_not_a_restart() -> None:
    p = ClockJumpPolicy()
    p.frame(T0)
    assert p.frame(T0 + 3600 * 10**9) is None  # the core flags the gap (FRAME_DROP, IMU_DROPOUT)
    assert p.frame(T0 + 3600 * 10**9 - 10**9 - 1) is not None  # then back past the limit: a restart
