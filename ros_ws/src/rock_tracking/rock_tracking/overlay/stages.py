"""Per-stage CPU time of the overlay, frame by frame: where a frame's work goes (issue 28 §2).

:class:`StageClock` reads this thread's CPU clock (``time.thread_time``, about a microsecond per read) at
the end of each stage of a frame and adds the time since the previous read to that stage's total.  On a
shared machine the CPU time of a stage is what it costs the renderer itself, whatever the other processes
do (its wall time also holds the time other processes ran).  The renderer times its own stages
(:attr:`rock_tracking.overlay.renderer.RenderInfo.stage_ms`), the node adds decoding, the field view's
drawings, encoding and publishing, and reports the means per frame in its diagnostics
(``cpu_ms_<stage>``), which ``rockar bench system`` collects.  Pure Python, no rclpy.
"""

from __future__ import annotations

import time


class StageClock:
    """CPU time [ms] of this thread per named stage, since :meth:`start`."""

    __slots__ = ("_t", "ms")

    def __init__(self) -> None:
        self.ms: dict[str, float] = {}
        self._t = time.thread_time()

    def start(self) -> None:
        """Start timing a new frame (forgets the previous frame's stages)."""
        self.ms = {}
        self._t = time.thread_time()

    def lap(self, stage: str) -> None:
        """The CPU time since the previous lap (or :meth:`start`) goes to ``stage``."""
        t = time.thread_time()
        self.ms[stage] = self.ms.get(stage, 0.0) + (t - self._t) * 1e3
        self._t = t


class StageTotals:
    """Sums of the per-stage CPU times of many frames; :meth:`means` gives the mean per frame [ms]."""

    __slots__ = ("frames", "sums")

    def __init__(self) -> None:
        self.sums: dict[str, float] = {}
        self.frames = 0

    def add(self, stages: dict[str, float]) -> None:
        """One frame's stages (stage -> ms)."""
        self.frames += 1
        for k, v in stages.items():
            self.sums[k] = self.sums.get(k, 0.0) + v

    def means(self) -> dict[str, float]:
        """Mean CPU time per frame of each stage [ms] (a stage a frame skipped counts 0 for it)."""
        n = max(self.frames, 1)
        return {k: v / n for k, v in self.sums.items()}
