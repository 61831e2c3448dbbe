"""Dynamic resolution of the map raster: the live renderer keeps up with the camera when the CPU is short.

On a busy two-core tablet the wall time of drawing one overlay varies several-fold (the same frame
took 9 to 50 ms in one replay of the full graph), and a renderer slower than the camera does not
lose frames: it falls behind, and every later overlay comes later (up to the depth of its image
queue, ~1 s).  Splatting is most of a frame's work and grows with the raster's area, so
:class:`DetailController` halves the raster's width while the renderer is over its budget and
returns to full detail once it has room again — what game engines call dynamic resolution.

Per drawn frame the node reports the CPU time the frame cost its thread (decoding, drawing, encoding,
publishing: the renderer's own work), optionally the wall time it took, and the frame's stamp.  The
controller keeps exponential averages of those costs and of the stamp interval (the camera period)
and switches:

- to ``low_detail`` when the CPU cost averaged over ~``1 / slow_smoothing`` frames (a second at 30 Hz)
  exceeds ``budget`` x the period (the work does not fit the renderer's share of a core: a few costly
  frames do not), or the short average (``smoothing``) exceeds a whole period (the renderer could not keep
  up even with a core of its own), or the renderer has fallen behind the camera: its average wall time
  exceeds ``behind`` x the period (it waits for a busy CPU) *and*, when the node gives each frame's
  arrival time, a backlog has built up — every one of the last ``lag_frames`` frames came to the
  renderer more than ``lag_periods`` periods later after its stamp than the promptest frame since the
  stamps last jumped (a replayed bag starting over);
- back to full detail when, after at least ``hold_frames`` frames at low detail, both are below
  ``recover`` x their limits (drawing at 0.5 costs about half as much as at 1: with ``recover`` 0.45
  full detail would fit again, so it does not flip straight back), or the wall time is and the full-detail
  frames' long-run CPU cost (over ~``1 / long_smoothing`` frames, ten seconds at 30 Hz; kept while at low
  detail) was under ``fits`` x the budget: the raster went down for a costly stretch, not because full
  detail does not fit.  (Decoding, encoding and blending do not shrink with the raster: at 640x480 a
  half-detail frame costs ~70 % of a full one, so the first rule alone kept a renderer at half detail for
  the rest of a run after one burst.)

The CPU time, not the wall time, is held against the budget (issue 28): on a shared two-core machine
the wall time of the same frame varies several-fold with what the other processes do, and a budget
of half a period in wall time halved the raster for 99 % of the frames while the renderer had CPU
time to spare; halving the raster only helps when the renderer's own work is what is too much, or
when it really falls behind.  The wall time alone does not say that: in `rockar bench system` on the
loaded machine, overlays costing 12 ms of CPU took 34 ms of wall time on average (the renderer ran a
third of the time it was runnable), one period, and the wall criterion halved the raster for 94 % of
the frames, while the frames that a slow spell had delayed were caught up a few frames later.  With
the arrival times, only a backlog that lasts ``lag_frames`` frames counts as falling behind: a stall
that the renderer catches up, or a camera (a bag player) that itself sends its frames later than their
stamps, does not halve the raster; a renderer that cannot keep up, whose every frame comes later than
the one before, does.

After every switch the average restarts (it measured the other level); a low level is kept for at
least ``hold_frames`` frames, full detail for ``settle_frames`` (enough for a fresh average: a
renderer over budget at full detail falls further behind with every frame).  When full detail,
tried again, is over budget within ``4 x`` the hold, the next hold at low detail is twice as long
(up to ``max_hold_frames``): a machine where half detail just fits and full detail just does not
would otherwise flip the resolution every second or two.  A full-detail stretch that lasts resets
the hold.  Pure Python, no rclpy.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

from rock_tracking.overlay.config import OverlayError

#: stamp intervals outside (0, MAX_PERIOD_NS] are gaps or clock jumps, not the camera period
MAX_PERIOD_NS = 1_000_000_000


@dataclass
class DetailController:
    """Chooses the map raster scale frame by frame (see the module docstring).

    Args:
        budget: share of the camera period one frame's CPU time may be (0..1].
        behind: share of the camera period one frame's wall time may be (> 0; 1 = the renderer keeps up).
        low_detail: raster scale while over budget (0..1).
        recover: back to full detail below ``recover`` x ``budget`` x period (0..1).
        hold_frames: frames low detail is kept before full detail is tried again (doubled after each
            failed try, up to ``max_hold_frames``).
        max_hold_frames: the longest hold.
        settle_frames: frames full detail is kept (after a switch and at the start) before a decision.
        warm_up_frames: the first frames' costs are not counted (a new camera size's first frame allocates
            its rasters, the first JPEG encodes set up the encoder).
        smoothing: weight of the newest frame in the averages (0..1].
        lag_periods: a frame this many periods later than the promptest one is in a backlog (> 0).
        lag_frames: frames in a row in a backlog before the renderer counts as behind (>= 1).
        fits: back to full detail when the long-run full-detail cost was under this x the budget (0..1].
        slow_smoothing: weight of the newest frame in the CPU average held against the budget (0..1].
        long_smoothing: weight of the newest full-detail frame in the long-run full-detail average (0..1].
    """

    budget: float = 0.5
    behind: float = 1.0
    low_detail: float = 0.5
    recover: float = 0.45
    hold_frames: int = 30
    max_hold_frames: int = 900
    settle_frames: int = 5
    warm_up_frames: int = 3
    smoothing: float = 0.2
    lag_periods: float = 3.0
    lag_frames: int = 15
    fits: float = 1.0
    slow_smoothing: float = 1.0 / 30.0
    long_smoothing: float = 1.0 / 300.0
    full_cost_ms: float | None = None  # the long-run CPU cost of full-detail frames [ms]
    slow_cost_ms: float | None = None  # the CPU cost at the current level over ~1 / slow_smoothing frames [ms]
    detail: float = 1.0
    cost_ms: float | None = None
    wall_ms: float | None = None
    period_ms: float | None = None
    switches: int = 0
    last_cost_ms: float = 0.0
    last_wall_ms: float = 0.0
    last_reason: str = ""  # why the last switch: cpu / wall (over budget / behind), recovered
    _held: int = 0
    _hold: int = 0  # the current hold at low detail (hold_frames, doubled after failed tries)
    _tried: bool = False  # full detail came back after a hold
    _seen: int = 0
    _last_stamp: int | None = None
    _prompt_ns: int | None = None  # the smallest arrival - stamp since the stamps last jumped [ns]
    _lags: deque[float] = field(default_factory=deque)  # the last lag_frames frames' lateness over it [ms]
    lag_ms: float = 0.0  # the smallest of those (the backlog that lasted) [ms]

    def __post_init__(self) -> None:
        if not 0.0 < self.budget <= 1.0:
            raise OverlayError(f"render budget = {self.budget!r} is invalid; use a share of the frame period in (0, 1]")
        if not self.behind > 0.0:
            raise OverlayError(f"behind = {self.behind!r} is invalid; use a share of the frame period > 0")
        if not 0.0 < self.low_detail < 1.0:
            raise OverlayError(f"low detail = {self.low_detail!r} is invalid; use a raster scale in (0, 1)")
        frames_ok = min(self.hold_frames, self.settle_frames) >= 1 and self.warm_up_frames >= 0
        frames_ok = frames_ok and self.max_hold_frames >= self.hold_frames
        self._hold = self.hold_frames
        frames_ok = frames_ok and self.lag_frames >= 1 and self.lag_periods > 0.0
        frames_ok = frames_ok and 0.0 < self.fits <= 1.0 and 0.0 < self.slow_smoothing <= 1.0
        frames_ok = frames_ok and 0.0 < self.long_smoothing <= 1.0
        if not 0.0 < self.recover < 1.0 or not 0.0 < self.smoothing <= 1.0 or not frames_ok:
            raise OverlayError(
                "detail controller: need 0 < recover < 1, 0 < smoothing <= 1, hold_frames >= 1, settle_frames >= 1, "
                "warm_up_frames >= 0, max_hold_frames >= hold_frames, lag_frames >= 1, lag_periods > 0, 0 < fits <= 1, "
                "0 < slow_smoothing <= 1, 0 < long_smoothing <= 1"
            )

    def _average(self, old: float | None, new: float) -> float:
        return new if old is None else old + self.smoothing * (new - old)

    def update(
        self, stamp_ns: int, cost_ms: float, wall_ms: float | None = None, arrival_ns: int | None = None
    ) -> float:
        """A frame stamped ``stamp_ns`` cost the renderer ``cost_ms`` of CPU time and ``wall_ms`` of wall time
        (None: not measured) and came to it at ``arrival_ns`` (a clock that runs with the stamps', any offset;
        None: unknown, the wall time alone then says whether it falls behind); returns the raster scale for
        the next frame (1.0 or ``low_detail``)."""
        steady = self._last_stamp is not None and 0 < stamp_ns - self._last_stamp <= MAX_PERIOD_NS
        if steady and self._last_stamp is not None:
            self.period_ms = self._average(self.period_ms, (stamp_ns - self._last_stamp) * 1e-6)
        self._last_stamp = int(stamp_ns)
        backlog = self._backlog(int(stamp_ns), arrival_ns, steady)
        self._seen += 1
        if self._seen <= self.warm_up_frames:
            return self.detail
        c = max(float(cost_ms), 0.0)
        self.cost_ms = self._average(self.cost_ms, c)
        sc = self.slow_cost_ms
        self.slow_cost_ms = c if sc is None else sc + self.slow_smoothing * (c - sc)
        if self.detail == 1.0:
            f = self.full_cost_ms
            self.full_cost_ms = c if f is None else f + self.long_smoothing * (c - f)
        if wall_ms is not None:
            self.wall_ms = self._average(self.wall_ms, max(float(wall_ms), 0.0))
        self._held += 1
        if self.period_ms is None or self._held < (self._hold if self.detail < 1.0 else self.settle_frames):
            return self.detail
        limit = self.budget * self.period_ms
        wall_limit = self.behind * self.period_ms
        wall = self.wall_ms if self.wall_ms is not None else 0.0
        behind = wall > wall_limit and (backlog is None or backlog > self.lag_periods * self.period_ms)
        over = self.slow_cost_ms > limit or self.cost_ms > 2.0 * limit
        if self.detail == 1.0 and (over or behind):
            self.last_reason = "cpu" if over else "wall"
            if self._tried:  # full detail was tried again and did not fit: wait longer next time, unless it lasted
                failed = self._held < 4 * self._hold
                self._hold = min(2 * self._hold, self.max_hold_frames) if failed else self.hold_frames
            self._switch(self.low_detail)
        elif (
            self.detail < 1.0
            and wall < self.recover * wall_limit
            and (self.cost_ms < self.recover * limit or (self.full_cost_ms or math.inf) < self.fits * limit)
        ):
            self.last_reason = "recovered"
            self._switch(1.0)
            self._tried = True
        return self.detail

    def _backlog(self, stamp_ns: int, arrival_ns: int | None, steady: bool) -> float | None:
        """The lateness [ms] every one of the last ``lag_frames`` frames had at least, over the promptest frame
        since the stamps last jumped (0 before ``lag_frames`` frames); None without arrival times."""
        if arrival_ns is None:
            return None
        late = int(arrival_ns) - stamp_ns
        if not steady or self._prompt_ns is None:
            self._prompt_ns = late
            self._lags.clear()
        self._prompt_ns = min(self._prompt_ns, late)
        self._lags.append((late - self._prompt_ns) * 1e-6)
        while len(self._lags) > self.lag_frames:
            self._lags.popleft()
        if len(self._lags) < self.lag_frames:
            return 0.0
        self.lag_ms = min(self._lags)
        return self.lag_ms

    def _switch(self, detail: float) -> None:
        self.detail = detail
        self.switches += 1
        self.last_cost_ms = self.cost_ms or 0.0  # the averages that made the switch (for the log)
        self.last_wall_ms = self.wall_ms or 0.0
        self.cost_ms = None
        self.slow_cost_ms = None
        self.wall_ms = None
        self._held = 0
