"""Stamp matching: late and out-of-order poses, skipped frames, timeouts; a pose is never drawn on another frame."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rock_tracking.overlay import OverlayError, StampMatcher

MS = 1_000_000
PERIOD = 33 * MS


def test_late_poses_are_matched_to_their_own_frames() -> None:
    m: StampMatcher[str] = StampMatcher(max_frames=10, max_wait_ns=500 * MS, reorder_wait_ns=100 * MS)
    now = 0
    out = []
    for k in range(5):  # five frames, no pose yet (tracker latency)
        m.add_frame(k * PERIOD, f"frame{k}", now)
        now += PERIOD
        out += m.pop_ready(now)
    assert out == []
    for k in (1, 0, 3, 2):  # poses late and out of order
        m.add_pose(k * PERIOD, f"pose{k}")
    ready = m.pop_ready(now)
    assert [(x.frame, x.pose, x.reason) for x in ready] == [
        ("frame0", "pose0", "matched"),
        ("frame1", "pose1", "matched"),
        ("frame2", "pose2", "matched"),
        ("frame3", "pose3", "matched"),
    ]
    assert [x.stamp_ns for x in ready] == [0, PERIOD, 2 * PERIOD, 3 * PERIOD]
    # frame4's pose comes after frame3 was emitted: still its own frame
    m.add_pose(4 * PERIOD, "pose4")
    (x,) = m.pop_ready(now)
    assert (x.frame, x.pose) == ("frame4", "pose4")


def test_order_is_kept_while_an_older_pose_is_still_coming() -> None:
    m: StampMatcher[int] = StampMatcher(max_frames=10, max_wait_ns=500 * MS, reorder_wait_ns=100 * MS)
    m.add_frame(0, 0, now_ns=0)
    m.add_frame(PERIOD, 1, now_ns=PERIOD)
    m.add_pose(PERIOD, "p1")  # newer pose first
    assert m.pop_ready(now_ns=PERIOD + 10 * MS) == []  # frame 0 may still get its pose
    m.add_pose(0, "p0")
    assert [(x.frame, x.pose) for x in m.pop_ready(now_ns=PERIOD + 20 * MS)] == [(0, "p0"), (1, "p1")]


def test_frames_waiting_at_a_clock_jump_keep_their_poses_and_their_order() -> None:
    """A bag replayed in a loop (or a clock stepped back): the last frames of the old timeline are still waiting
    for their poses when the first frame of the new one arrives. They get them, and leave first; a frame of
    the old timeline whose pose never comes leaves without it once newer frames are matched."""
    m: StampMatcher[str] = StampMatcher(max_frames=10, max_wait_ns=500 * MS, reorder_wait_ns=30 * MS)
    t_end = 6_000 * MS  # the old timeline's last stamps
    m.add_frame(t_end - 2 * PERIOD, "old0", now_ns=0)
    m.add_pose(t_end - 2 * PERIOD, "p-old0")
    assert [x.frame for x in m.pop_ready(now_ns=1 * MS)] == ["old0"]
    m.add_frame(t_end - PERIOD, "old1", now_ns=100 * MS)
    m.add_frame(t_end, "old2", now_ns=110 * MS)
    m.add_frame(0, "new0", now_ns=115 * MS)  # 6 s back: a new timeline
    m.add_frame(PERIOD, "new1", now_ns=120 * MS)
    assert m.counts["clock_jumps"] == 1 and m.pop_ready(now_ns=121 * MS) == []
    m.add_pose(0, "p-new0")  # the new timeline's first pose comes first: the old frames still go first
    m.add_pose(t_end, "p-old2")
    assert m.pop_ready(now_ns=125 * MS) == []  # old1 may still get its pose (30 ms reorder wait)
    ready = m.pop_ready(now_ns=131 * MS)
    assert [(x.frame, x.pose, x.reason) for x in ready] == [
        ("old1", None, "skipped"),  # its pose never came; newer frames are matched
        ("old2", "p-old2", "matched"),
        ("new0", "p-new0", "matched"),
    ]
    m.add_pose(PERIOD, "p-new1")
    assert [(x.frame, x.pose) for x in m.pop_ready(now_ns=140 * MS)] == [("new1", "p-new1")]
    assert m.counts["late_poses"] == 0 and m.counts["early_poses"] == 0


def test_frames_the_tracker_skipped_are_released_without_a_pose() -> None:
    m: StampMatcher[int] = StampMatcher(max_frames=10, max_wait_ns=500 * MS, reorder_wait_ns=100 * MS)
    m.add_frame(0, 0, now_ns=0)
    m.add_frame(PERIOD, 1, now_ns=PERIOD)
    m.add_pose(PERIOD, "p1")
    ready = m.pop_ready(now_ns=150 * MS)  # frame 0 waited > reorder_wait and a newer frame is matched
    assert [(x.frame, x.pose, x.reason) for x in ready] == [(0, None, "skipped"), (1, "p1", "matched")]
    m.add_pose(0, "p0")  # too late: never drawn on anything
    assert m.pop_ready(now_ns=200 * MS) == []
    assert m.counts["late_poses"] == 1


def test_no_poses_at_all_time_out_in_order() -> None:
    m: StampMatcher[int] = StampMatcher(max_frames=100, max_wait_ns=200 * MS, reorder_wait_ns=100 * MS)
    for k in range(10):
        m.add_frame(k * PERIOD, k, now_ns=k * PERIOD)
    ready = m.pop_ready(now_ns=9 * PERIOD)
    # frames more than 200 ms older than the newest one (or waiting > 200 ms) are released plain
    assert [x.frame for x in ready] == [0, 1, 2]
    assert all(x.pose is None and x.reason == "timeout" for x in ready)
    rest = m.flush()
    assert [x.frame for x in rest] == list(range(3, 10))


def test_overflow_duplicates_and_stale_frames() -> None:
    m: StampMatcher[int] = StampMatcher(max_frames=3, max_wait_ns=10**12, reorder_wait_ns=10**12)
    for k in range(5):
        m.add_frame(k * PERIOD, k, now_ns=0)
    m.add_frame(4 * PERIOD, 99, now_ns=0)
    assert m.counts["duplicate_frames"] == 1
    ready = m.pop_ready(now_ns=0)
    assert [(x.frame, x.reason) for x in ready] == [(0, "overflow"), (1, "overflow")]
    m.add_frame(0, 7, now_ns=0)  # older than what was already published
    assert m.counts["stale_frames"] == 1
    with pytest.raises(OverlayError, match="max_frames"):
        StampMatcher(max_frames=0)


def test_pose_before_its_frame_waits_for_it() -> None:
    m: StampMatcher[str] = StampMatcher()
    m.add_pose(5 * PERIOD, "p5")
    assert m.counts["early_poses"] == 1
    m.add_frame(5 * PERIOD, "f5", now_ns=0)
    (x,) = m.pop_ready(now_ns=0)
    assert (x.frame, x.pose) == ("f5", "p5")


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(2, 25),
    seed=st.integers(0, 2**31 - 1),
    drop=st.floats(0.0, 0.5),
)
def test_random_arrival_never_mismatches(n: int, seed: int, drop: float) -> None:
    """Frames and poses interleaved at random (poses late, shuffled, some missing): every released frame
    carries its own pose or none; frames come out in stamp order, each at most once."""
    rng = np.random.default_rng(seed)
    events = []  # (arrival time [ns], kind, stamp)
    for k in range(n):
        t = k * PERIOD
        events.append((t, "frame", t))
        if rng.random() >= drop:
            events.append((t + int(rng.integers(1, 400)) * MS, "pose", t))
    events.sort()
    m: StampMatcher[int] = StampMatcher(max_frames=8, max_wait_ns=300 * MS, reorder_wait_ns=100 * MS)
    out = []
    for t, kind, stamp in events:
        if kind == "frame":
            m.add_frame(stamp, stamp, now_ns=t)
        else:
            m.add_pose(stamp, ("pose", stamp))
        out += m.pop_ready(now_ns=t)
    out += m.flush()
    stamps = [x.stamp_ns for x in out]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps) == n
    for x in out:
        assert x.frame == x.stamp_ns
        assert x.pose is None or x.pose == ("pose", x.stamp_ns)
        assert (x.pose is None) == (x.reason != "matched")
