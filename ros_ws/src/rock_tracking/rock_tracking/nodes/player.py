"""``bag_player``: replay a rosbag2 MCAP bag with its recorded timing and QoS.

The recorded CDR bytes are published as they are (``publisher.publish(bytes)``)
with the QoS the bag recorded (``offered_qos_profiles``; contract defaults when
absent) — best-effort streams upgraded to reliable keep-last unless
``reliable_streams`` is false (a reliable publisher matches best-effort and
reliable subscribers alike; a recorder of the replay then loses nothing).  ``decode_compressed`` also republishes every
``.../compressed`` ``sensor_msgs/CompressedImage`` topic decoded as a
``sensor_msgs/Image`` on the topic without ``/compressed`` (``rgb8``), decoded
ahead of time in the prefetch thread (at ``prefetch_nice``: behind the graph's
camera -> pose -> overlay path, which needs the CPU now); with ``decode_mono``
also as ``mono8`` on ``image_mono`` in the same namespace (``camera/image_mono``,
image_proc's name), for the nodes that use grey only: a third of the bytes to
receive, and no colour conversion in each of them.  ``clock`` publishes
``rosgraph_msgs/Clock`` on ``/clock`` (bag time, ``clock_rate_hz``) for nodes
running with ``use_sim_time``.

Timing runs in a dedicated thread (:mod:`rock_tracking.bag.playback`): sleep
to just before each message's target time, then spin-wait (a :class:`~rock_tracking.bag.playback.Pacer`:
the spin lasts as long as the recent sleeps overshot, at most ``spin_window_ms``; the thread's timer
slack is 1 µs, so they overshoot little).  At the end the
player waits for reliable messages to be acknowledged, lingers ``linger_s``
and exits 0 (or starts again with ``loop``).

Parameters: :data:`SCHEMA` (``docs/PARAMETERS.md``; defaults in ``config/bag_player.yaml``, generated).
Diagnostics: ``published``, ``late_max_ms``, ``passes``, ``schedule_shifts``, ``skipped_topics``.

Topics whose message type cannot be imported here (a third-party bag's ``/tf`` where ``tf2_msgs`` was not
built, a vendor type) are left out with one warning naming them and their types, and the rest plays
(:func:`rock_tracking.bag.playback.split_playable`); only a bag with no loadable topic at all is an error.
"""

from __future__ import annotations

import dataclasses
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any

from rclpy.duration import Duration
from rclpy.qos import QoSProfile, ReliabilityPolicy

from rock_geometry.threads import set_native_name
from rock_msgs_py.contract import QOS_STREAM, QosSpec
from rock_msgs_py.node_base import FRAME_SHM_SEGMENT_BYTES, RockNode, run_node, set_thread_nice, to_qos
from rock_msgs_py.paramspec import NodeSchema, param
from rock_tracking.bag.errors import BagError
from rock_tracking.bag.playback import (
    SPIN_WINDOW_RT_S,
    SPIN_WINDOW_S,
    Pacer,
    PlayOptions,
    Prefetcher,
    bag_messages_from,
    parse_remaps,
    set_process_realtime,
    set_thread_realtime,
    set_timer_slack,
    split_playable,
)
from rock_tracking.bag.reader import BagMessage, open_bag, raw_endpoint_type
from rock_tracking.nodes.recorder import default_qos

COMPRESSED_TYPE = "sensor_msgs/msg/CompressedImage"


@dataclass(frozen=True)
class BagPlayerParams:
    """Every ``bag_player`` parameter."""

    bag: str = param("", "bag directory (with metadata.yaml) or .mcap file to play", read_only=True)
    rate: float = param(1.0, "playback speed factor (2.0 = twice as fast)", range=(0.01, 100.0), read_only=True)
    start_offset_s: float = param(0.0, "start this far into the bag", unit="s", range=(0.0, 1e9), read_only=True)
    loop: bool = param(False, "start again at the end", read_only=True)
    topics: list[str] = param([""], "topics to play (absolute or relative); [''] = all", read_only=True)
    remap: list[str] = param([""], "topic remappings FROM:=TO applied to published names", read_only=True)
    reliable_streams: bool = param(
        True,
        "publish topics recorded best effort as reliable keep-last (depth >= 30): every subscriber the recorded QoS"
        " matches still matches, and a recorder or viewer asking for reliable gets lost samples repaired (false ="
        " publish exactly the recorded QoS)",
        read_only=True,
    )
    decode_compressed: bool = param(
        True, "also publish .../compressed images decoded on the topic without /compressed", read_only=True
    )
    decode_mono: bool = param(
        False,
        "also publish .../compressed images decoded to mono8 on image_mono in their namespace"
        " (camera/image_raw/compressed -> camera/image_mono) for nodes that use grey only (with decode_compressed"
        " false only these: the JPEG is decoded straight to grey)",
        read_only=True,
    )
    clock: bool = param(False, "publish /clock (bag time) for use_sim_time nodes", read_only=True)
    clock_rate_hz: float = param(100.0, "/clock publish rate", unit="Hz", range=(1.0, 1000.0), read_only=True)
    wait_for_subscribers: int = param(
        0,
        "wait until the played topics have this many matched subscriptions in total",
        range=(0, 10000),
        read_only=True,
    )
    start_delay_s: float = param(
        0.0,
        "after the wait for subscribers, wait this long before the first message: a best-effort subscriber can"
        " complete its side of the match some ms after the player counted it, and would miss the first messages"
        " (like ros2 bag play --delay)",
        unit="s",
        range=(0.0, 60.0),
        read_only=True,
    )
    wait_timeout_s: float = param(
        30.0, "give up waiting for subscribers after", unit="s", range=(0.0, 1e6), read_only=True
    )
    realtime_priority: int = param(
        0,
        "SCHED_FIFO priority of the timing thread for precise replay on a loaded machine (0 = normal scheduling;"
        " needs root / CAP_SYS_NICE)",
        range=(0, 99),
        read_only=True,
    )
    prefetch_nice: int = param(
        10,
        "the thread that reads and JPEG-decodes ahead of the timing thread runs this much nicer (0..19; 0 ="
        " normal): the decoding has a queue of slack, the trackers and the renderer get the CPU first (ignored with"
        " realtime_priority, where the prefetch thread gets the timing thread's priority)",
        range=(0, 19),
        read_only=True,
    )
    max_lateness_ms: float = param(
        20.0,
        "when a message goes out later than this (the process was stalled), shift the rest of the schedule by the"
        " delay so later intervals stay as recorded instead of bursting to catch up (0 = always catch up)",
        range=(0.0, 1e6),
        read_only=True,
    )
    spin_window_ms: float = param(
        SPIN_WINDOW_S * 1e3,
        "spin-wait this long before each message instead of sleeping, for precise intervals; costs up to this much"
        " CPU per message (lower it in a busy graph; 0 = sleep only)",
        unit="ms",
        range=(0.0, 20.0),
        read_only=True,
    )
    linger_s: float = param(
        0.5, "stay up this long after the last message", unit="s", range=(0.0, 3600.0), read_only=True
    )


SCHEMA = NodeSchema(
    node="bag_player",
    package="rock_tracking",
    summary="Bag player: replays a recorded bag into the graph (rockar play).",
    sections=(("parameters", BagPlayerParams),),
    module=__name__,
)


class BagPlayer(RockNode):
    """Replay a bag."""

    SHM_SEGMENT_BYTES = FRAME_SHM_SEGMENT_BYTES  # camera frames (JPEG, mono8 / rgb8 decoded), IMU, poses

    #: set to 1 when playback fails after start-up (read by :func:`main`)
    exit_code = 0

    def __init__(self) -> None:
        super().__init__("bag_player")
        p = self._params = SCHEMA.build(BagPlayerParams, self.declare_schema(SCHEMA))
        path = p.bag
        rate = p.rate
        offset = p.start_offset_s
        loop = p.loop
        topics = p.topics
        remap = p.remap
        reliable_streams = p.reliable_streams
        self.decode_compressed = p.decode_compressed
        self.decode_mono = p.decode_mono
        self.publish_clock = p.clock
        self.clock_rate = p.clock_rate_hz
        self.wait_for_subs = p.wait_for_subscribers
        self.start_delay = p.start_delay_s
        self.wait_timeout = p.wait_timeout_s
        self.rt_priority = p.realtime_priority
        self.prefetch_nice = p.prefetch_nice
        self.max_late_ms = p.max_lateness_ms
        self.spin_window_s = 1e-3 * p.spin_window_ms
        self.linger = p.linger_s
        if not path:
            raise BagError("bag_player: parameter 'bag' is empty; give the bag to play (bag:=PATH)")
        self.bag = open_bag(path)
        wanted = tuple(t for t in topics if t) or None
        self.options = PlayOptions(
            rate=float(rate), start_offset_s=float(offset), loop=bool(loop), topics=wanted, remap=parse_remaps(remap)
        )
        self.options.validate(str(self.bag.path))
        remaps = dict(self.options.remap)
        selected = self.bag.resolve_topics(wanted)
        if selected is not None:
            unknown = sorted(selected - set(self.bag.topic_info))
            if unknown:
                raise BagError(
                    f"{self.bag.path}: topics {unknown} are not in the bag; it has {sorted(self.bag.topics)}"
                )
        self._pubs: dict[str, Any] = {}
        # compressed topic -> (publisher of the decoded image or None, of its image_mono or None)
        self._decoded: dict[str, tuple[Any, Any]] = {}
        self._reliable: list[Any] = []
        wanted_types = {
            name: info.msgtype for name, info in self.bag.topic_info.items() if selected is None or name in selected
        }
        classes, self.skipped = split_playable(wanted_types, raw_endpoint_type, str(self.bag.path))
        if self.skipped:
            # a third-party bag with /tf but no tf2_msgs here, say: play the rest, say what is left out
            self.get_logger().warning(
                f"{self.bag.path}: skipping {len(self.skipped)} topic(s) whose message type cannot be loaded "
                f"here: {self.skipped}; playing the other {len(classes)}"
            )
            self.set_status("skipped_topics", ", ".join(f"{k}: {v.split(' ')[0]}" for k, v in self.skipped.items()))
            self.options = dataclasses.replace(self.options, topics=tuple(sorted(classes)))
        for name, info in self.bag.topic_info.items():
            if name not in classes:
                continue
            spec = info.qos or default_qos(name)
            if reliable_streams and spec.reliability == "best_effort":
                spec = QosSpec("reliable", spec.durability, max(spec.depth, QOS_STREAM.depth))
            out_name = remaps.get(name, name)
            self._pubs[name] = self.create_publisher(classes[name], out_name, to_qos(spec))
            if spec.reliability == "reliable":
                self._reliable.append(self._pubs[name])
            decode = self.decode_compressed or self.decode_mono
            if decode and info.msgtype == COMPRESSED_TYPE and name.endswith("/compressed"):
                image_topic = name[: -len("/compressed")]
                if image_topic in self.bag.topic_info:
                    continue  # the bag has the raw images too
                Image = raw_endpoint_type("sensor_msgs/msg/Image")  # the decoded CDR is published as bytes
                out = remaps.get(image_topic, image_topic)
                mono_topic = mono_topic_of(image_topic)
                self._decoded[name] = (
                    self.create_publisher(Image, out, to_qos(spec)) if self.decode_compressed else None,
                    self.create_publisher(Image, remaps.get(mono_topic, mono_topic), to_qos(spec))
                    if self.decode_mono
                    else None,
                )
        self._clock_pub = None
        if self.publish_clock:
            from rosgraph_msgs.msg import Clock

            self._clock_pub = self.create_publisher(
                Clock,
                "/clock",
                QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE),
            )
        self._rt_error: str | None = None
        if self.rt_priority:
            # Every thread: the executor thread preempted while it holds the GIL would stall the timing
            # thread (priority inversion), and Fast DDS's delivery threads carry the data out.
            self._rt_error = set_process_realtime(self.rt_priority)
        self._stop_event = threading.Event()
        self._realtime = False
        self._late_max_ms = 0.0
        self._passes = 0
        self._published = 0
        self.set_status("bag", str(self.bag.path))
        self.create_timer(1.0, self._update_status)
        self._thread = threading.Thread(target=self._play, name="bag-player", daemon=True)
        self._thread.start()
        self.get_logger().info(
            f"playing {self.bag.path} ({len(self._pubs)} topics, {self.bag.duration_ns / 1e9:.1f} s) at rate {rate}"
        )

    # ----------------------------------------------------------------- thread
    def _transform(self, m: BagMessage) -> tuple[BagMessage, list[tuple[Any, bytes]]]:
        extra: list[tuple[Any, bytes]] = []
        dec = self._decoded.get(m.topic)
        if dec is not None:
            try:
                pubs = [p for p in dec if p is not None]
                extra.extend(zip(pubs, _decode_compressed(m.data, rgb=dec[0] is not None, mono=dec[1] is not None)))
            except Exception as exc:
                self.problem("decode_failed", f"cannot decode {m.topic} at {m.log_time_ns} ns: {exc}")
        return m, extra

    def _wait_for_subscribers(self) -> None:
        if not self.wait_for_subs:
            return
        deadline = time.monotonic() + self.wait_timeout
        pubs = list(self._pubs.values()) + [p for dec in self._decoded.values() for p in dec if p is not None]
        while not self._stop_event.is_set():
            n = sum(p.get_subscription_count() for p in pubs)
            if n >= self.wait_for_subs:
                per_topic = {p.topic_name: p.get_subscription_count() for p in pubs}
                self.get_logger().info(f"{n} subscriptions (wanted {self.wait_for_subs}): {per_topic}")
                return
            if time.monotonic() >= deadline:
                self.get_logger().warning(f"only {n} of {self.wait_for_subs} subscribers after {self.wait_timeout} s")
                return
            time.sleep(0.02)

    def _play(self) -> None:
        set_native_name()
        try:
            self._spin_s = self.spin_window_s
            if self.rt_priority:
                why = self._rt_error or set_thread_realtime(self.rt_priority)
                if why is None:
                    self._spin_s = min(SPIN_WINDOW_RT_S, self.spin_window_s)
                    self._realtime = True
                    self.set_status("scheduling", f"SCHED_FIFO {self.rt_priority}")
                else:
                    self.get_logger().warning(f"realtime_priority {self.rt_priority} not applied: {why}")
            # sleeps that end within ~1 µs of the time asked (not the default 50 µs): the pacer then spins less
            set_timer_slack(1000)
            self._wait_for_subscribers()
            if self.start_delay > 0:
                self._stop_event.wait(self.start_delay)
            self._run_passes()
            if not self._stop_event.is_set():
                for pub in self._reliable:
                    pub.wait_for_all_acked(Duration(seconds=2.0))
                self._stop_event.wait(self.linger)
        except Exception as exc:
            if self._stop_event.is_set() or self.shutting_down():
                return  # a publish raced SIGINT / SIGTERM: a normal stop, not a failure
            self.get_logger().error(f"playback failed: {exc}")
            BagPlayer.exit_code = 1
        finally:
            if not self._stop_event.is_set() and not self.shutting_down():
                self.get_logger().info(f"done: {self._published} messages in {self._passes} pass(es)")
                self.context.try_shutdown()

    def _prefetch_start(self) -> None:
        why = set_thread_nice(self.prefetch_nice)
        if why is not None:
            self.get_logger().warning(
                f"prefetch_nice {self.prefetch_nice} not applied ({why}); decoding at normal priority"
            )

    def _run_passes(self) -> None:
        opts = self.options
        prefetch = Prefetcher(
            lambda: bag_messages_from(self.bag, opts),
            self._transform,
            passes=None if opts.loop else 1,
            on_start=(lambda: set_thread_realtime(self.rt_priority)) if self._realtime else self._prefetch_start,
        )
        pacer = Pacer(self._spin_s)
        try:
            bag_t0 = self.bag.start_ns + int(opts.start_offset_s * 1e9)
            clock_period_ns = int(1e9 / self.clock_rate)
            while not self._stop_event.is_set():
                wall_start = None
                next_clock = bag_t0
                while not self._stop_event.is_set():
                    item = prefetch.get()
                    if item is None or item is StopIteration:
                        break
                    m, extra = item
                    if wall_start is None:
                        wall_start = time.monotonic() + 0.01
                    if self._clock_pub is not None:
                        while next_clock <= m.log_time_ns:
                            if not pacer.wait_until(
                                wall_start + (next_clock - bag_t0) / 1e9 / opts.rate, self._stop_event
                            ):
                                return
                            self._publish_clock(next_clock)
                            next_clock += clock_period_ns
                    target = wall_start + (m.log_time_ns - bag_t0) / 1e9 / opts.rate
                    if not pacer.wait_until(target, self._stop_event):
                        return
                    late = (time.monotonic() - target) * 1e3
                    self._late_max_ms = max(self._late_max_ms, late)
                    if self.max_late_ms and late > self.max_late_ms:
                        wall_start += late / 1e3  # keep the recorded intervals after a stall
                        self.count("schedule_shifts")
                    self._pubs[m.topic].publish(m.data)
                    for pub, data in extra:
                        pub.publish(data)
                    self._published += 1
                if item is StopIteration or (item is None and not opts.loop):
                    self._passes += 1
                    return
                self._passes += 1
        finally:
            prefetch.stop()

    def _publish_clock(self, t_ns: int) -> None:
        from rosgraph_msgs.msg import Clock

        if self._clock_pub is None:
            return
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(int(t_ns), 1_000_000_000)
        self._clock_pub.publish(msg)

    def _update_status(self) -> None:
        self.set_status("published", str(self._published))
        self.set_status("late_max_ms", f"{self._late_max_ms:.2f}")
        self.set_status("passes", str(self._passes))

    def destroy_node(self) -> None:
        self._stop_event.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=3.0)
        super().destroy_node()


def mono_topic_of(image_topic: str) -> str:
    """``image_mono`` in the namespace of ``image_topic`` (``camera/image_raw`` -> ``camera/image_mono``)."""
    ns, _, _ = image_topic.rpartition("/")
    return f"{ns}/image_mono" if ns else "image_mono"


def _decode_compressed(data: bytes, rgb: bool = True, mono: bool = False) -> list[bytes]:
    """CDR of a CompressedImage -> the CDR of the decoded ``sensor_msgs/Image`` (``rgb``: in its own encoding,
    rgb8 for colour JPEGs) and / or (``mono``) of its mono8 version, same header.  The grey frame is always
    decoded as such (a JPEG's own luma: 2.0 ms against 4.7 ms for colour at 1280x720), so it is the same
    whether the colour frame is published too or not."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import CompressedImage

    from rock_msgs_py.image import array_to_cdr, compressed_encoding, compressed_to_array

    msg = deserialize_message(data, CompressedImage)
    out = []
    if rgb:
        arr = compressed_to_array(msg)
        enc = compressed_encoding(msg)
        if not enc:  # what compressed_to_array returns by default
            depth = "16" if arr.dtype.itemsize == 2 else "8"
            channels = 1 if arr.ndim == 2 else arr.shape[2]
            enc = {1: "mono", 3: "rgb", 4: "rgba"}[channels] + depth
        out.append(array_to_cdr(arr, enc, stamp=msg.header.stamp, frame_id=msg.header.frame_id))
    if mono:
        grey = compressed_to_array(msg, encoding="mono8")
        out.append(array_to_cdr(grey, "mono8", stamp=msg.header.stamp, frame_id=msg.header.frame_id))
    return out


def main(args: list[str] | None = None) -> int:
    # The timing thread must get the GIL back quickly from the prefetch thread when its
    # sleep ends: CPython's default switch interval (5 ms) would show up as replay jitter.
    sys.setswitchinterval(0.0002)
    BagPlayer.exit_code = 0
    code = run_node(BagPlayer, args)
    return code or BagPlayer.exit_code


if __name__ == "__main__":
    raise SystemExit(main())
