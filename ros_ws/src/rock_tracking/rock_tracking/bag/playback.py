"""The player's core: which message goes out when (no rclpy).

Bag time ``t`` [ns, log time] maps to the monotonic clock as
``wall = wall_start + (t - bag_start - start_offset) / rate``.
:func:`sleep_until` sleeps to about 1.5 ms before the target and spin-waits
the rest, which keeps the inter-message interval error well under 2 ms on a
loaded machine (plain ``time.sleep`` overshoots by up to a scheduler tick).

:class:`Prefetcher` reads (and optionally transforms, e.g. JPEG-decodes)
messages in a background thread into a bounded queue so the timing loop only
waits and publishes.
"""

from __future__ import annotations

import collections
import ctypes
import ctypes.util
import os
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any

from rock_geometry.threads import set_native_name
from rock_tracking.bag.errors import BagError
from rock_tracking.bag.reader import BagMessage, BagReader
from rock_tracking.bag.writer import topic_key

_FAILED = object()
SPIN_WINDOW_S = 0.0015
#: with a real-time scheduling policy the wake-up latency is ~0.1 ms: spin less
SPIN_WINDOW_RT_S = 0.0003


def sleep_until(target_monotonic: float, stop: threading.Event | None = None, spin_s: float = SPIN_WINDOW_S) -> bool:
    """Wait until ``time.monotonic() >= target_monotonic`` [s]; False if ``stop`` was set meanwhile.

    Sleeps until ``spin_s`` before the target, then spin-waits (yielding the GIL).  The player uses a
    :class:`Pacer`, which spins only as long as its sleeps have been overshooting.
    """
    while True:
        remaining = target_monotonic - time.monotonic()
        if remaining <= 0:
            return True
        if stop is not None and stop.is_set():
            return False
        if remaining > spin_s:
            # never sleep more than 0.1 s at a time so a stop request is seen quickly
            time.sleep(min(remaining - spin_s, 0.1))
        elif remaining > 0.0002:
            time.sleep(0)


#: Linux prctl option that sets the calling thread's timer slack [ns] (linux/prctl.h)
_PR_SET_TIMERSLACK = 29
_libc: Any = None


def set_timer_slack(ns: int) -> bool:
    """Set the calling thread's timer slack to ``ns`` [ns] (Linux; default 50 µs): its sleeps then end within
    about ``ns`` of the time asked for instead of up to 50 µs later.  False where that is not possible."""
    global _libc
    if not sys.platform.startswith("linux"):
        return False
    try:
        if _libc is None:
            _libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        return bool(_libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(max(1, int(ns))), 0, 0, 0) == 0)
    except (OSError, AttributeError):
        return False


class Pacer:
    """:func:`sleep_until` that learns how late its sleeps wake up, and spin-waits only that long.

    A fixed spin window burns its whole width on every message when the sleeps wake early enough (at
    ~300 messages/s and 0.2 ms, 6 % of a core); the spin is there to absorb the sleep's overshoot, so the
    pacer sleeps until ``lead`` before the target, with ``lead`` the median overshoot of the recent sleeps
    (at most ``spin_s``), and spins the rest.  A median, not a mean: on a loaded machine a tenth of the sleeps
    wake 0.3 ms or more late, which would pin a mean at the window.  ``spin_s`` 0 = sleep only.
    """

    #: the overshoot estimate moves this much towards each sleep's overshoot [s] (a running median)
    STEP_S = 2e-6

    def __init__(self, spin_s: float = SPIN_WINDOW_S) -> None:
        self.spin_s = max(0.0, float(spin_s))
        self.overshoot_s = min(self.spin_s, 1e-4)  # a typical overshoot to start with, then learn

    def wait_until(self, target_monotonic: float, stop: threading.Event | None = None) -> bool:
        """Wait until ``time.monotonic() >= target_monotonic`` [s]; False if ``stop`` was set meanwhile."""
        while True:
            now = time.monotonic()
            remaining = target_monotonic - now
            if remaining <= 0:
                return True
            if stop is not None and stop.is_set():
                return False
            lead = min(self.spin_s, self.overshoot_s)
            if remaining > lead:
                ask = min(remaining - lead, 0.1)  # never more than 0.1 s: a stop request is seen quickly
                time.sleep(ask)
                late = time.monotonic() - now - ask
                step = self.STEP_S if late > self.overshoot_s else -self.STEP_S
                self.overshoot_s = min(self.spin_s, max(0.0, self.overshoot_s + step))
            # else: spin (the next time.monotonic() reads the clock again)


def set_process_realtime(priority: int) -> str | None:
    """SCHED_FIFO ``priority`` for every thread of this process that exists now (DDS threads included)
    and, by inheritance, for threads started later; None on success, else the reason it failed."""
    if priority <= 0:
        return None
    why = set_thread_realtime(priority)
    if why is not None:
        return why
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError as exc:
        return f"cannot list threads: {exc}"
    param = os.sched_param(priority)
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, param)
        except OSError:
            continue  # a thread that just ended
    return None


def set_thread_realtime(priority: int) -> str | None:
    """Give the calling thread SCHED_FIFO ``priority`` (1-99); None on success, else the reason it failed.

    Linux applies ``sched_setscheduler(0, ...)`` to the calling thread only, so
    the player's timing thread gets it and its prefetch thread does not.
    """
    if priority <= 0:
        return None
    if not hasattr(os, "sched_setscheduler"):
        return "this platform has no sched_setscheduler"
    try:
        lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(max(lo, min(hi, priority))))
    except OSError as exc:
        return f"{exc.strerror} (needs root or CAP_SYS_NICE / an rtprio limit)"
    return None


@dataclass(frozen=True)
class PlayOptions:
    """How to replay: ``rate`` (2 = twice as fast), ``start_offset_s`` [s into the bag], ``loop``,
    ``topics`` (absolute or relative names; None = all), ``remap`` {from: to} topic names."""

    rate: float = 1.0
    start_offset_s: float = 0.0
    loop: bool = False
    topics: tuple[str, ...] | None = None
    remap: tuple[tuple[str, str], ...] = ()

    def validate(self, where: str) -> None:
        if not (self.rate > 0):
            raise BagError(f"{where}: rate must be > 0, got {self.rate}")
        if self.start_offset_s < 0:
            raise BagError(f"{where}: start offset must be >= 0 s, got {self.start_offset_s}")


def parse_remaps(items: Iterable[str]) -> tuple[tuple[str, str], ...]:
    """``["a:=b", ...]`` -> ``(("/a", "/b"), ...)`` (names made absolute)."""
    out = []
    for item in items:
        if not item:
            continue
        if ":=" not in item:
            raise BagError(f"remapping {item!r} is not of the form FROM:=TO")
        a, b = item.split(":=", 1)
        out.append((topic_key(a), topic_key(b)))
    return tuple(out)


def split_playable(
    topic_types: dict[str, str], load: Callable[[str], Any], where: str
) -> tuple[dict[str, Any], dict[str, str]]:
    """Split a bag's topics ``{name: msgtype}`` into those whose message type ``load(msgtype)`` can load
    (``{name: class}``) and those it cannot (``{name: "msgtype (reason)"}``), so a bag with a type this
    machine lacks (``tf2_msgs`` without the workspace build) still plays the rest.

    Raises :class:`BagError` naming ``where`` when no topic at all can be loaded.
    """
    playable: dict[str, Any] = {}
    skipped: dict[str, str] = {}
    for name, msgtype in topic_types.items():
        try:
            playable[name] = load(msgtype)
        except BagError as exc:
            skipped[name] = f"{msgtype} ({exc})"
    if topic_types and not playable:
        raise BagError(f"{where}: none of the topics has a loadable message type: {skipped}")
    return playable, skipped


def bag_messages_from(bag: BagReader, options: PlayOptions) -> Iterator[BagMessage]:
    """The messages to play in one pass: selected topics, from ``start_offset_s`` on."""
    start = bag.start_ns + int(options.start_offset_s * 1e9)
    for m in bag.messages(options.topics):
        if m.log_time_ns >= start:
            yield m


class Prefetcher:
    """Read messages (through ``transform``) ahead of the timing loop, in a thread.

    ``transform(message) -> list of items`` lets the caller attach extra work
    (decoding a CompressedImage into an Image) off the timing path.
    ``on_start()`` runs first in the thread (e.g. :func:`set_thread_realtime`: a
    prefetch thread preempted while it holds the GIL would stall a real-time
    timing thread).
    Iterate to get the items; ``None`` marks the end of one pass.

    The thread works in bursts: it fills the buffer to ``depth`` items, then sleeps until the timing loop
    has taken it down to ``depth // 2``.  A queue refilled one item per item taken would wake the thread
    (and hand the GIL back and forth) once per message — 300 times a second in a replay with a 200 Hz IMU.
    """

    def __init__(
        self,
        source: Callable[[], Iterator[BagMessage]],
        transform: Callable[[BagMessage], Any],
        *,
        depth: int = 64,
        passes: int | None = 1,
        on_start: Callable[[], Any] | None = None,
    ) -> None:
        self._on_start = on_start
        self._source = source
        self._transform = transform
        self._depth = max(1, int(depth))
        self._low = self._depth // 2
        self._items: collections.deque[Any] = collections.deque()
        self._cond = threading.Condition()
        self._producer_waiting = False
        self._consumer_waiting = False
        self._stop = threading.Event()
        self._passes = passes
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="bag-prefetch", daemon=True)
        self._thread.start()

    def _put(self, item: Any) -> bool:
        items = self._items
        if len(items) >= self._depth:
            with self._cond:
                # set before the check: the consumer's notify after its popleft cannot be missed
                self._producer_waiting = True
                while len(items) > self._low and not self._stop.is_set():
                    self._cond.wait(0.1)
                self._producer_waiting = False
        if self._stop.is_set():
            return False
        items.append(item)
        if self._consumer_waiting:
            with self._cond:
                self._cond.notify_all()
        return True

    def _run(self) -> None:
        set_native_name()
        done = 0
        if self._on_start is not None:
            self._on_start()
        try:
            while not self._stop.is_set() and (self._passes is None or done < self._passes):
                for m in self._source():
                    if not self._put(self._transform(m)):
                        return
                done += 1
                if not self._put(None):
                    return
        except BaseException as exc:
            self.error = exc
            self._put(_FAILED)
            return
        self._put(StopIteration)

    def get(self, timeout: float = 0.1) -> Any:
        """The next item, ``None`` at the end of a pass, ``StopIteration`` when all passes are done."""
        items = self._items
        while True:
            try:
                item = items.popleft()
            except IndexError:
                if self._stop.is_set():
                    return StopIteration
                with self._cond:
                    self._consumer_waiting = True  # before the check: the producer's append then notifies
                    if not items:
                        self._cond.wait(timeout)
                    self._consumer_waiting = False
                continue
            if self._producer_waiting and len(items) <= self._low:
                with self._cond:
                    self._cond.notify_all()
            if item is _FAILED:
                raise self.error if self.error is not None else RuntimeError("prefetch failed")
            return item

    def stop(self) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        self._thread.join(timeout=2.0)


def interval_errors_ms(recorded_ns: list[int], actual_ns: list[int], rate: float = 1.0) -> list[float]:
    """|actual − recorded/rate| of consecutive inter-message intervals [ms] (pairs by index)."""
    n = min(len(recorded_ns), len(actual_ns))
    return [
        abs((actual_ns[i] - actual_ns[i - 1]) - (recorded_ns[i] - recorded_ns[i - 1]) / rate) / 1e6 for i in range(1, n)
    ]
