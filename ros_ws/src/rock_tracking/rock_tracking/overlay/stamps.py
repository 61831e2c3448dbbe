"""Stamp-matching buffer: every overlay is drawn on the exact frame whose pose was computed.

Frames and poses are keyed by their header stamp [ns].  Poses arrive after their frame
(the tracker needs the image), late and possibly out of order.  :class:`StampMatcher`
keeps a short buffer of frames; a frame leaves the buffer, in stamp order, when

- a pose with **exactly** its stamp has arrived (``matched``), or
- a newer frame has been matched and this one has waited ``reorder_wait_ns`` of wall time
  (``skipped``: the tracker did not process it, e.g. it runs at half the camera rate; the node
  drops such frames so the overlay runs at the tracker's rate without flicker), or
- it waited too long: a frame ``max_wait_ns`` newer has arrived, or it has been in the buffer
  ``max_wait_ns`` of wall time (``timeout``: no poses at all, drawn as the plain image with a
  banner), or the buffer holds more than ``max_frames`` frames (``overflow``).

A pose is never attached to another frame.  Poses for frames already gone are counted
(``late_poses``); poses that arrive before their frame wait in a pose buffer of the same length.

A frame much older than the last one published (``clock_jump_ns``: a clock stepped back, a bag
replayed in a loop) starts a new timeline.  The frames of the old one still waiting for their
poses are not lost: they leave first, by the same rules (their poses are usually on the way), and
the new timeline's frames follow.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

from rock_tracking.overlay.config import OverlayError

F = TypeVar("F")


@dataclass
class Matched(Generic[F]):
    """A frame leaving the buffer: its stamp [ns], payload, the pose payload (None = timed out)."""

    stamp_ns: int
    frame: F
    pose: Any | None
    reason: str  # "matched" | "skipped" | "timeout" | "overflow"


@dataclass
class StampMatcher(Generic[F]):
    """Pairs frames and poses by identical header stamps (see module docstring).

    ``max_frames``: frames kept waiting for their pose; ``max_wait_ns``: how long (in stamp time
    and in wall time) a frame may wait [ns]; ``reorder_wait_ns``: how long an unmatched frame
    waits once a newer frame is matched (poses out of order) [ns]; ``tolerance_ns``: stamps closer
    than this are the same (0 = identical; keep it far below the frame period);
    ``clock_jump_ns``: a frame this much older than the last one published means the clock
    was stepped back (NTP, a GPS time fix), not a late frame: the matcher starts afresh.
    """

    max_frames: int = 30
    max_wait_ns: int = 500_000_000
    reorder_wait_ns: int = 100_000_000
    tolerance_ns: int = 0
    clock_jump_ns: int = 1_000_000_000
    frames: OrderedDict[int, tuple[F, int]] = field(default_factory=OrderedDict)
    previous: OrderedDict[int, tuple[F, int]] = field(default_factory=OrderedDict)  # before a clock jump
    poses: dict[int, Any] = field(default_factory=dict)
    emitted_upto_ns: int = -1
    newest_frame_ns: int = -1
    counts: dict[str, int] = field(
        default_factory=lambda: {
            "matched": 0,
            "skipped": 0,
            "timeout": 0,
            "overflow": 0,
            "late_poses": 0,
            "early_poses": 0,
            "duplicate_frames": 0,
            "stale_frames": 0,
            "clock_jumps": 0,
        }
    )

    def __post_init__(self) -> None:
        if self.max_frames < 1:
            raise OverlayError(f"StampMatcher: max_frames = {self.max_frames} must be >= 1")
        if min(self.max_wait_ns, self.reorder_wait_ns, self.tolerance_ns) < 0:
            raise OverlayError("StampMatcher: max_wait_ns, reorder_wait_ns and tolerance_ns must be >= 0")

    def _find_frame(self, stamp_ns: int) -> int | None:
        if stamp_ns in self.frames or stamp_ns in self.previous:
            return stamp_ns
        if self.tolerance_ns:
            for s in (*self.previous, *self.frames):
                if abs(s - stamp_ns) <= self.tolerance_ns:
                    return s
        return None

    def _find_pose(self, stamp_ns: int) -> int | None:
        if stamp_ns in self.poses:
            return stamp_ns
        if self.tolerance_ns:
            for s in self.poses:
                if abs(s - stamp_ns) <= self.tolerance_ns:
                    return s
        return None

    def add_frame(self, stamp_ns: int, frame: F, now_ns: int) -> None:
        """A new camera frame with header stamp ``stamp_ns``; ``now_ns`` is a monotonic wall clock [ns]."""
        stamp_ns = int(stamp_ns)
        if self.emitted_upto_ns - stamp_ns > self.clock_jump_ns:
            # the clock went back: a new timeline; the old one's waiting frames leave first (pop_ready)
            self.counts["clock_jumps"] += 1
            self.previous.update(self.frames)
            self.frames.clear()
            self.emitted_upto_ns = -1
            self.newest_frame_ns = -1
        if stamp_ns <= self.emitted_upto_ns:
            self.counts["stale_frames"] += 1  # older than what was already published: keep order
            return
        if stamp_ns in self.frames:
            self.counts["duplicate_frames"] += 1
            return
        # keep the buffer sorted by stamp (frames may also arrive out of order)
        self.frames[stamp_ns] = (frame, int(now_ns))
        if self.frames and stamp_ns < next(reversed(self.frames)):
            self.frames = OrderedDict(sorted(self.frames.items()))
        self.newest_frame_ns = max(self.newest_frame_ns, stamp_ns)

    def add_pose(self, stamp_ns: int, pose: Any) -> None:
        """A pose computed for the frame with header stamp ``stamp_ns`` (may be late / out of order)."""
        stamp_ns = int(stamp_ns)
        behind = self.emitted_upto_ns - stamp_ns
        if self._find_frame(stamp_ns) is None and 0 <= behind <= self.clock_jump_ns:
            self.counts["late_poses"] += 1
            return
        if self._find_frame(stamp_ns) is None:
            self.counts["early_poses"] += 1
        self.poses[stamp_ns] = pose
        # bound the pose buffer: drop the oldest
        while len(self.poses) > 4 * self.max_frames:
            del self.poses[min(self.poses)]

    def _pop_previous(self, now_ns: int, out: list[Matched[F]]) -> bool:
        """Release the frames of the timeline before a clock jump that are ready; True when none is left."""
        while self.previous:
            stamp, (frame, arrived) = next(iter(self.previous.items()))
            key = self._find_pose(stamp)
            if key is not None:
                reason = "matched"
            elif int(now_ns) - arrived > self.max_wait_ns:
                reason = "timeout"
            elif int(now_ns) - arrived >= self.reorder_wait_ns and any(
                self._find_pose(s) is not None for s in (*self.previous, *self.frames) if s != stamp
            ):
                reason = "skipped"
            else:
                return False
            out.append(self._release(self.previous, stamp, frame, key, reason))
        return True

    def _release(
        self, buffer: OrderedDict[int, tuple[F, int]], stamp: int, frame: F, key: int | None, reason: str
    ) -> Matched[F]:
        """Take frame ``stamp`` out of ``buffer`` with its pose (``key``; None = none), counted under ``reason``."""
        del buffer[stamp]
        pose = self.poses.pop(key) if key is not None else None
        self.counts[reason] += 1
        return Matched(stamp, frame, pose, reason)

    def pop_ready(self, now_ns: int) -> list[Matched[F]]:
        """Frames ready to draw, oldest first (see module docstring)."""
        out: list[Matched[F]] = []
        if not self._pop_previous(now_ns, out):
            return out  # the new timeline's frames wait behind the old one's
        while self.frames:
            stamp, (frame, arrived) = next(iter(self.frames.items()))
            key = self._find_pose(stamp)
            if key is not None:
                reason = "matched"
            elif self.newest_frame_ns - stamp > self.max_wait_ns or int(now_ns) - arrived > self.max_wait_ns:
                reason = "timeout"
            elif len(self.frames) > self.max_frames:
                reason = "overflow"
            elif int(now_ns) - arrived >= self.reorder_wait_ns and any(
                self._find_pose(s) is not None for s in self.frames if s > stamp
            ):
                reason = "skipped"
            else:
                break
            self.emitted_upto_ns = stamp
            out.append(self._release(self.frames, stamp, frame, key, reason))
        # forget poses for frames that can no longer come
        for s in [s for s in self.poses if s <= self.emitted_upto_ns]:
            del self.poses[s]
            self.counts["late_poses"] += 1
        return out

    def flush(self) -> list[Matched[F]]:
        """Everything still buffered (end of a recording), oldest first."""
        return self.pop_ready(now_ns=2**62)
