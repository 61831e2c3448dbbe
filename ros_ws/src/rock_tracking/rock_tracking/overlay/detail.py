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

- to ``low_detail`` when the average CPU cost exceeds ``budget`` x the period (the work does not fit
  the renderer's share of a core), or the average wall time exceeds ``behind`` x the period (the
  renderer, waiting for a busy CPU, falls behind the camera);
- back to full detail when, after at least ``hold_frames`` frames at low detail, both are below
  ``recover`` x their limits (drawing at 0.5 costs about half as much as at 1: with ``recover`` 0.45
  full detail would fit again, so it does not flip straight back).

The CPU time, not the wall time, is held against the budget (issue 28): on a shared two-core machine
the wall time of the same frame varies several-fold with what the other processes do, and a budget
of half a period in wall time halved the raster for 99 % of the frames while the renderer had CPU
time to spare; halving the raster only helps when the renderer's own work is what is too much, or
when it really falls behind.

After every switch the average restarts (it measured the other level); a low level is kept for at
least ``hold_frames`` frames, full detail for ``settle_frames`` (enough for a fresh average: a
renderer over budget at full detail falls further behind with every frame).  When full detail,
tried again, is over budget within ``4 x`` the hold, the next hold at low detail is twice as long
(up to ``max_hold_frames``): a machine where half detail just fits and full detail just does not
would otherwise flip the resolution every second or two.  A full-detail stretch that lasts resets
the hold.  Pure Python, no rclpy.
"""

from __future__ import annotations

from dataclasses import dataclass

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
    detail: float = 1.0
    cost_ms: float | None = None
    wall_ms: float | None = None
    period_ms: float | None = None
    switches: int = 0
    last_cost_ms: float = 0.0
    last_wall_ms: float = 0.0
    _held: int = 0
    _hold: int = 0  # the current hold at low detail (hold_frames, doubled after failed tries)
    _tried: bool = False  # full detail came back after a hold
    _seen: int = 0
    _last_stamp: int | None = None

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
        if not 0.0 < self.recover < 1.0 or not 0.0 < self.smoothing <= 1.0 or not frames_ok:
            raise OverlayError(
                "detail controller: need 0 < recover < 1, 0 < smoothing <= 1, hold_frames >= 1, settle_frames >= 1, "
                "warm_up_frames >= 0, max_hold_frames >= hold_frames"
            )

    def _average(self, old: float | None, new: float) -> float:
        return new if old is None else old + self.smoothing * (new - old)

    def update(self, stamp_ns: int, cost_ms: float, wall_ms: float | None = None) -> float:
        """A frame stamped ``stamp_ns`` cost the renderer ``cost_ms`` of CPU time and ``wall_ms`` of wall time
        (None: not measured); returns the raster scale for the next frame (1.0 or ``low_detail``)."""
        if self._last_stamp is not None and 0 < stamp_ns - self._last_stamp <= MAX_PERIOD_NS:
            self.period_ms = self._average(self.period_ms, (stamp_ns - self._last_stamp) * 1e-6)
        self._last_stamp = int(stamp_ns)
        self._seen += 1
        if self._seen <= self.warm_up_frames:
            return self.detail
        self.cost_ms = self._average(self.cost_ms, max(float(cost_ms), 0.0))
        if wall_ms is not None:
            self.wall_ms = self._average(self.wall_ms, max(float(wall_ms), 0.0))
        self._held += 1
        if self.period_ms is None or self._held < (self._hold if self.detail < 1.0 else self.settle_frames):
            return self.detail
        limit = self.budget * self.period_ms
        wall_limit = self.behind * self.period_ms
        wall = self.wall_ms if self.wall_ms is not None else 0.0
        if self.detail == 1.0 and (self.cost_ms > limit or wall > wall_limit):
            if self._tried:  # full detail was tried again and did not fit: wait longer next time, unless it lasted
                failed = self._held < 4 * self._hold
                self._hold = min(2 * self._hold, self.max_hold_frames) if failed else self.hold_frames
            self._switch(self.low_detail)
        elif self.detail < 1.0 and self.cost_ms < self.recover * limit and wall < self.recover * wall_limit:
            self._switch(1.0)
            self._tried = True
        return self.detail

    def _switch(self, detail: float) -> None:
        self.detail = detail
        self.switches += 1
        self.last_cost_ms = self.cost_ms or 0.0  # the averages that made the switch (for the log)
        self.last_wall_ms = self.wall_ms or 0.0
        self.cost_ms = None
        self.wall_ms = None
        self._held = 0
