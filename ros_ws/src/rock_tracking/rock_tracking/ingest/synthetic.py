"""Live synthetic camera + IMU sources for ``camera_imu_ingest`` — pure Python, no rclpy.

Both play one :class:`~rock_sim.session.SyntheticSession` against a
shared :class:`SessionClock`, paced in real time (times a ``rate`` factor):
at wall time ``w`` after the start, session time is ``(w − w0) · rate``.

- :class:`SyntheticCameraSource` renders the newest frame whose exposure is
  due; if rendering is slower than the frame rate it skips frames (counted
  in ``skipped``) rather than falling behind.
- :class:`SyntheticImuSource` returns all IMU samples that are due.

Stamps are the session stamps moved onto the node's clock:
``stamp = base_ns + (session_stamp − session.start_time_ns)``, so the
camera–IMU time offset of the session is kept, and the ground-truth pose
carries its image's stamp.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from rock_geometry.errors import ConfigError
from rock_sim.session import SyntheticSession
from rock_tracking.ingest.camera import CameraFrame
from rock_tracking.ingest.iio import ImuSample

__all__ = ["SessionClock", "SyntheticCameraSource", "SyntheticImuSource"]


@dataclass
class SessionClock:
    """Maps wall time to session time: ``t = (clock() − start) · rate``; ``base_ns`` is the node stamp of t = 0.

    loop: after ``duration`` [s] start over (``lap`` counts the restarts, and the
    stamps keep increasing).
    """

    base_ns: int
    duration: float
    rate: float = 1.0
    loop: bool = False
    clock: Callable[[], float] = time.monotonic
    start: float = field(default=float("nan"))

    def __post_init__(self) -> None:
        if not self.rate > 0:
            raise ConfigError(f"synthetic.rate must be > 0, got {self.rate}")
        if np.isnan(self.start):
            self.start = self.clock()

    def now(self) -> float:
        """Session time elapsed since the start [s] (not wrapped)."""
        return (self.clock() - self.start) * self.rate

    def lap_period(self) -> float:
        return self.duration + 1.0  # one second of pause between laps keeps stamps apart


class SyntheticCameraSource:
    """Rendered frames of a session, paced by a :class:`SessionClock`.

    ``read()`` returns the newest due frame (with ``T_slope_camera`` and a stamp
    on the node clock) or None if none is due yet; ``next_due_s()`` is the wall
    time to wait [s].
    """

    def __init__(self, session: SyntheticSession, clock: SessionClock) -> None:
        self.session = session
        self.clock = clock
        self.fps = session.config.camera_rate_hz
        self.width, self.height = session.camera.width, session.camera.height
        self.name = f"synthetic:{session.config.scenario}"
        self.skipped = 0
        self._next = 0  # next frame number (over laps)
        self._finished = False

    @property
    def finished(self) -> bool:
        return self._finished

    def _lap_and_index(self, k: int) -> tuple[int, int]:
        n = self.session.n_frames
        return divmod(k, n)

    def _time_of(self, k: int) -> float:
        lap, i = self._lap_and_index(k)
        return lap * self.clock.lap_period() + float(self.session.frame_times[i])

    def next_due_s(self) -> float:
        """Wall seconds until the next frame is due (≤ 0: due now)."""
        return (self._time_of(self._next) - self.clock.now()) / self.clock.rate

    def read(self) -> CameraFrame | None:
        if self._finished:
            return None
        now = self.clock.now()
        n = self.session.n_frames
        if not self.clock.loop and self._next >= n:
            self._finished = True
            return None
        if self._time_of(self._next) > now:
            return None
        # newest due frame
        k = self._next
        while (self.clock.loop or k + 1 < n) and self._time_of(k + 1) <= now:
            k += 1
        self.skipped += k - self._next
        self._next = k + 1
        lap, i = self._lap_and_index(k)
        fr = self.session.render(i)
        offset = lap * int(round(self.clock.lap_period() * 1e9))
        stamp = self.clock.base_ns + offset + (fr.stamp_ns - self.session.config.start_time_ns)
        return CameraFrame(fr.image, int(stamp), k, fr.T_slope_camera, self.name)

    def close(self) -> None:
        self._finished = True


class SyntheticImuSource:
    """The session's IMU samples (noise and bias included) as they fall due on a :class:`SessionClock`."""

    def __init__(self, session: SyntheticSession, clock: SessionClock) -> None:
        self.session = session
        self.clock = clock
        self.rate_hz = session.config.imu.rate_hz
        self.name = "synthetic_imu"
        data = session.imu()
        self._t = data.t
        self._gyro = data.gyro
        self._accel = data.accel
        self._rel_ns = session.imu_stamps_ns() - session.config.start_time_ns
        self._next = 0

    @property
    def finished(self) -> bool:
        return not self.clock.loop and self._next >= len(self._t)

    def read_due(self) -> list[ImuSample]:
        """All samples with session time ≤ now, stamped on the node clock."""
        now = self.clock.now()
        n = len(self._t)
        out: list[ImuSample] = []
        while True:
            if not self.clock.loop and self._next >= n:
                break
            lap, i = divmod(self._next, n)
            if lap * self.clock.lap_period() + self._t[i] > now:
                break
            stamp = self.clock.base_ns + lap * int(round(self.clock.lap_period() * 1e9)) + int(self._rel_ns[i])
            out.append(ImuSample(int(stamp), self._gyro[i].copy(), self._accel[i].copy()))
            self._next += 1
        return out

    def close(self) -> None:
        self._next = len(self._t)
        self.clock.loop = False
