"""The recorder's core: a :class:`BagWriter` owned by a background thread, fed through a queue.

Subscription callbacks only call :meth:`ThreadedRecorder.submit` (never blocks:
a message that does not fit in the bounded queue is counted as dropped), so the
executor keeps taking samples from DDS while the disk is busy.  No rclpy here.
"""

from __future__ import annotations

import os
import queue
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from rock_geometry.threads import set_native_name
from rock_msgs_py.contract import QosSpec
from rock_tracking.bag.writer import BagWriter, topic_key

_STOP = object()
#: the writer thread drains the queue this often [s] (0 = wake per message)
BATCH_S = 0.05


@dataclass
class RecorderStats:
    """Counters since start (written = on its way to disk in the bag)."""

    received: int = 0
    written: int = 0
    dropped: int = 0
    bytes_received: int = 0
    bytes_written: int = 0
    errors: int = 0
    last_error: str = ""
    per_topic: dict[str, int] = field(default_factory=dict)
    queued_bytes: int = 0


class ThreadedRecorder:
    """Write messages to a bag from a background thread.

    ``max_queue_mb`` [MB] bounds the memory held by messages not yet written
    (default 1 GB: about 35 s of 640x480 rgb8 at 30 Hz when the disk stalls).
    ``batch_s`` [s]: the writer thread takes what was queued every ``batch_s`` rather than per message.
    ``writer_kwargs`` go to :class:`BagWriter` (``split_size_mb``,
    ``split_duration_s``, ``compression``, ``chunk_size``, ...).
    """

    def __init__(
        self,
        directory: str | os.PathLike[str],
        *,
        max_queue_mb: float = 1024.0,
        batch_s: float = BATCH_S,
        **writer_kwargs: Any,
    ):
        self.writer = BagWriter(directory, **writer_kwargs)
        self.batch_s = max(0.0, float(batch_s))
        self.directory = self.writer.directory
        self.max_queue_bytes = int(max_queue_mb * 1e6)
        self.stats = RecorderStats()
        self._lock = threading.Lock()
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._topics: dict[str, str] = {}
        self._closed = False
        self._rate_window: deque[tuple[float, int, int]] = deque(maxlen=64)
        self._thread = threading.Thread(target=self._run, name="bag-writer", daemon=True)
        self._thread.start()

    # -------------------------------------------------------------- producer side
    def add_topic(self, name: str, msgtype: str, qos: QosSpec | None) -> None:
        """Declare a topic (ordered with the messages; safe to call from any thread)."""
        key = topic_key(name)
        with self._lock:
            if key in self._topics:
                return
            self._topics[key] = msgtype
            self.stats.per_topic.setdefault(key, 0)
        self._queue.put(("topic", key, msgtype, qos))

    def has_topic(self, name: str) -> bool:
        return topic_key(name) in self._topics

    def submit(self, name: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> bool:
        """Queue one message received at ``log_time_ns`` and sent at ``publish_time_ns`` (None = the log time);
        False (and counted as dropped) when the queue is full or closed."""
        key = topic_key(name)
        n = len(data)
        with self._lock:
            self.stats.received += 1
            self.stats.bytes_received += n
            if self._closed or self.stats.queued_bytes + n > self.max_queue_bytes:
                self.stats.dropped += 1
                return False
            self.stats.queued_bytes += n
            self.stats.per_topic[key] = self.stats.per_topic.get(key, 0) + 1
        self._queue.put(("msg", key, data, log_time_ns, publish_time_ns))
        return True

    def close(self, timeout: float | None = None) -> None:
        """Write everything still queued, finish the bag (metadata.yaml, summaries) and stop the thread."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._queue.put(_STOP)
        self._thread.join(timeout)

    # -------------------------------------------------------------- statistics
    def rates(self) -> tuple[float, float]:
        """(messages/s, MB/s) written over the last few seconds."""
        now = time.monotonic()
        with self._lock:
            self._rate_window.append((now, self.stats.written, self.stats.bytes_written))
            first = self._rate_window[0]
            for item in self._rate_window:
                if now - item[0] <= 5.0:
                    first = item
                    break
        dt = now - first[0]
        if dt <= 0:
            return 0.0, 0.0
        return (self.stats.written - first[1]) / dt, (self.stats.bytes_written - first[2]) / dt / 1e6

    # -------------------------------------------------------------- writer thread
    def _run(self) -> None:
        set_native_name()
        try:
            poll = max(0.05, min(0.5, self.writer.chunk_interval_s / 2))
            batch = min(self.batch_s, poll)
            while True:
                try:
                    item = self._queue.get_nowait()
                except queue.Empty:
                    # Drain in batches: the thread sleeps batch_s between drains instead of waking (and taking
                    # the GIL from the executor) for every message; the submit side then never wakes a waiter.
                    # What a crash can lose stays bounded by chunk_interval_s (+ batch_s).
                    if batch > 0:
                        time.sleep(batch)
                        if not self._queue.empty():
                            continue
                    try:
                        item = self._queue.get(timeout=poll)
                    except queue.Empty:
                        self.writer.flush_if_stale()  # idle: bound what a crash can lose
                        continue
                if item is _STOP:
                    break
                kind = item[0]
                try:
                    if kind == "topic":
                        _, key, msgtype, qos = item
                        self.writer.add_topic(key, msgtype, qos)
                    else:
                        _, key, data, t, t_pub = item
                        self.writer.write(key, data, t, t_pub)
                        with self._lock:
                            self.stats.written += 1
                            self.stats.bytes_written += len(data)
                            self.stats.queued_bytes -= len(data)
                except Exception as exc:
                    with self._lock:
                        self.stats.errors += 1
                        self.stats.last_error = f"{type(exc).__name__}: {exc}"
                        if kind == "msg":
                            self.stats.queued_bytes -= len(item[2])
        finally:
            self.writer.close()
