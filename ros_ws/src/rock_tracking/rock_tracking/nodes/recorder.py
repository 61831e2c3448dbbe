"""``bag_recorder``: record topics from raw subscriptions into a rosbag2 MCAP bag.

Subscriptions are raw (``raw=True``: the callback gets the CDR bytes), so the
recorder never deserializes; a background thread writes
(:class:`rock_tracking.bag.recording.ThreadedRecorder`).  Each message's log time
is its DDS reception time and its publish time the publisher's send time (the
middleware's ``received_timestamp`` / ``source_timestamp``, as rosbag2 records
them), not the time the recorder's callback ran: a recorder waiting for a CPU
does not skew the bag's timing.  Topics are
discovered every ``discovery_period_s`` with ``get_topic_names_and_types``.

QoS per topic: the recorder looks at the publishers' offered QoS
(``get_publishers_info_by_topic``) and subscribes so that it matches all of
them (best effort if any publisher is best effort; transient local if every
publisher is transient local, so latched maps and templates are recorded even
when they were published before the recorder started).  Without publisher
info it uses the contract defaults: sensor QoS for ``camera/*`` / ``imu/*``,
latched for ``rock/map/*`` and ``rock/template/*``.  The offered QoS is
stored in the bag for the player.

Parameters: :data:`SCHEMA` (``docs/PARAMETERS.md``; defaults in ``config/bag_recorder.yaml``, generated).
Diagnostics: ``messages_per_s``, ``mb_per_s``,
``received``, ``written``, ``dropped``, per-topic counts ``count:/topic``; ``recording`` (true / false),
``bag`` (the bag directory being written, or the last one), ``bag_size_bytes`` (its files on disk),
``free_disk_bytes`` (on the bag's file system).

Service ``rock/recorder/record`` (``std_srvs/SetBool``, :data:`rock_msgs_py.contract.SRV_RECORDER_RECORD`):
``data: true`` starts writing a *new* bag (``output``, then ``output_1``, ``output_2``…, or a new
``rockar_<date>-<time>``), ``false`` finishes the current one (metadata, summaries); the response's
``message`` names the bag.  Topics stay subscribed in between (nothing is written); the latched ones are
subscribed afresh for each new bag, so every bag holds the maps, the template and the field notes.

No message goes through the executor (issue 28 §2): the subscriptions belong to a private node
(``bag_recorder_inputs``, in no executor) and one thread (``bag-take``, :class:`BatchInbox`) waits on them with an
rcl wait set, takes everything there, hands it to the writer in reception order, then sleeps ``take_period_s``
before the next wait, so one wake-up takes a batch of messages (~10 at 0.02 s in the replay graph) instead of one
executor callback each (docs/PERFORMANCE.md, "The recorder takes its messages in batches").  The bag's times are the
middleware's, so the batching moves no recorded time.

Without a built ``tf2_msgs`` (docs/tf.md, "Fallback"), ``/tf`` and ``/tf_static`` are synthesised into the
bag (:mod:`rock_tracking.nodes.tf_fallback`) when they would be recorded: /tf from each recorded
``rock/camera_pose``, /tf_static from the parameters of ``tf_fallback_source``.  Its diagnostics
then also count ``tf_synthesised`` / ``tf_static_synthesised``.
"""

from __future__ import annotations

import re
import shutil
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_srvs.srv import SetBool

from rock_msgs_py import contract as C
from rock_msgs_py.contract import QOS_LATCHED, QOS_RELIABLE, QOS_SENSOR, SRV_RECORDER_RECORD, QosSpec
from rock_msgs_py.node_base import SMALL_SHM_SEGMENT_BYTES, RockNode, run_node
from rock_msgs_py.paramspec import NodeSchema, param
from rock_tracking.bag.errors import BagError
from rock_tracking.bag.reader import raw_endpoint_type
from rock_tracking.bag.recording import ThreadedRecorder
from rock_tracking.bag.writer import topic_key
from rock_tracking.nodes.inputs import inputs_node, wait_and_take

if TYPE_CHECKING:  # the fallback (geometry_msgs' Python classes, numpy's pose maths) only where tf2_msgs is missing
    from rock_tracking.nodes.tf_fallback import TfRecordingFallback

#: subscriber history depth for best-effort / reliable volatile topics [messages]
SUB_DEPTH_SENSOR = 200
SUB_DEPTH_RELIABLE = 1000
#: :class:`BatchInbox`'s longest wait for a message before it looks at its subscriptions again [s]
TAKE_WAIT_S = 0.2


def _no_callback(_msg: Any) -> None:
    """The callback of the inbox's subscriptions and guard: never called (their node is in no executor)."""


class BatchInbox:
    """Raw subscriptions on a node in no executor, taken in batches by one thread.

    The thread waits (one rcl wait set over the subscriptions and a guard condition) until a message is there,
    takes everything every ready subscription holds (at most ``max_take`` each), hands the batch to
    ``on_message(name, data, info)`` sorted by the middleware's reception time (``info`` is rmw's message info:
    ``received_timestamp``, ``source_timestamp``), then sleeps ``period_s`` before it waits again: messages
    arriving meanwhile wait in their subscription's history (its depth must hold ``period_s`` of them) and come
    with the next batch.  An executor would wake and run one callback per message (issue 28 §2).
    :meth:`subscribe` / :meth:`unsubscribe` may be called from any thread.
    """

    def __init__(
        self,
        node: Node,
        on_message: Any,
        period_s: float,
        max_take: int = 1000,
        on_error: Any = None,
    ) -> None:
        self.node = node
        self.on_message = on_message
        self.on_error = on_error
        self.period_s = max(0.0, float(period_s))
        self.max_take = int(max_take)
        self.taken = 0  # messages handed on so far
        self.batches = 0  # batches (non-empty takes) so far
        self._lock = threading.Lock()
        self._subs: dict[str, Any] = {}
        self._stop = threading.Event()
        self._guard = node.create_guard_condition(_no_callback)
        self._wait_set: Any = None
        self._wait_size = -1
        self._thread = threading.Thread(target=self._run, name="bag-take", daemon=True)
        self._thread.start()

    def subscribe(self, name: str, msg_type: Any, qos: QoSProfile) -> None:
        """Subscribe to ``name`` (raw bytes), replacing an earlier subscription of it."""
        sub = self.node.create_subscription(msg_type, name, _no_callback, qos, raw=True)
        with self._lock:
            old, self._subs[name] = self._subs.get(name), sub
        if old is not None:
            self.node.destroy_subscription(old)  # deferred by rcl while the thread still holds its handle
        self._guard.trigger()  # the thread's wait includes the new subscription from its next round on

    def unsubscribe(self, name: str) -> None:
        with self._lock:
            sub = self._subs.pop(name, None)
        if sub is not None:
            self.node.destroy_subscription(sub)
            self._guard.trigger()

    def names(self) -> list[str]:
        with self._lock:
            return list(self._subs)

    def stop(self, timeout: float = 2.0) -> None:
        """End the thread (after the batch it is handing on) and destroy the subscriptions."""
        self._stop.set()
        self._guard.trigger()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        for name in self.names():
            self.unsubscribe(name)

    def take(self, timeout_s: float) -> int:
        """One round: wait up to ``timeout_s`` [s], take what is there and hand it on; returns how many."""
        with self._lock:
            subs = list(self._subs.items())
        if len(subs) != self._wait_size:
            self._wait_set = _rclpy.WaitSet(len(subs), 1, 0, 0, 0, 0, self.node.context.handle)
            self._wait_size = len(subs)
        name_of = {id(sub): name for name, sub in subs}
        got = [
            (int(info.get("received_timestamp") or 0), i, name_of[id(sub)], data, info)
            for i, (sub, data, info) in enumerate(
                wait_and_take(self._wait_set, self._guard, [sub for _n, sub in subs], timeout_s, self.max_take)
            )
        ]
        got.sort()  # reception order across the topics (the index keeps each topic's own order on equal times)
        for _t, _i, name, data, info in got:
            try:
                self.on_message(name, data, info)
            except Exception as exc:  # one bad message costs itself only, not the rest of the batch
                if self.on_error is None:
                    raise
                self.on_error(exc)
        self.taken += len(got)
        self.batches += bool(got)
        return len(got)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.take(TAKE_WAIT_S)
            except Exception as exc:  # the context shut down under the wait, or a callback failed
                if self._stop.is_set() or not self.node.context.ok():
                    return
                if self.on_error is not None:
                    self.on_error(exc)
                self._stop.wait(TAKE_WAIT_S)
                continue
            if self.period_s > 0:
                self._stop.wait(self.period_s)


def tf2_msgs_missing() -> bool:
    """True when ``tf2_msgs`` (the workspace build) is not installed: no type support for ``/tf`` to subscribe
    with (checked without importing its Python message modules)."""
    try:
        raw_endpoint_type("tf2_msgs/msg/TFMessage")
    except BagError:
        return True
    return False


def default_qos(topic: str) -> QosSpec:
    """Contract default QoS of a topic name (absolute or relative)."""
    t = topic.lstrip("/")
    parts = t.split("/")
    if "camera" in parts or "imu" in parts or t.startswith(("camera/", "imu/")):
        return QOS_SENSOR
    if t.startswith(("rock/map/", "rock/template/")) or "/rock/map/" in topic or "/rock/template/" in topic:
        return QOS_LATCHED
    return QOS_RELIABLE


def offered_qos(infos: list[Any]) -> QosSpec | None:
    """One QoS that matches every publisher in ``infos`` (rclpy ``TopicEndpointInfo``), or None if none."""
    if not infos:
        return None
    best_effort = any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos)
    latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
    depth = max((int(i.qos_profile.depth) for i in infos), default=0) or 10
    return QosSpec("best_effort" if best_effort else "reliable", "transient_local" if latched else "volatile", depth)


def subscription_qos(spec: QosSpec) -> QoSProfile:
    """The recorder's subscription QoS for an offered profile: deep keep-last history."""
    reliable = spec.reliability == "reliable"
    depth = max(spec.depth, SUB_DEPTH_RELIABLE if reliable else SUB_DEPTH_SENSOR)
    if spec.durability == "transient_local":
        depth = max(spec.depth, 10)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL
        if spec.durability == "transient_local"
        else DurabilityPolicy.VOLATILE,
    )


@dataclass(frozen=True)
class BagRecorderParams:
    """Every ``bag_recorder`` parameter."""

    output: str = param("", "bag directory to create (empty: rockar_<date>_<time>)", read_only=True)
    topics: list[str] = param(
        [""], "topics to record (relative names resolve in the node namespace); [''] = none", read_only=True
    )
    all: bool = param(False, "record every topic discovered (minus exclude_regex)")
    exclude_regex: str = param(
        "^/(rosout|parameter_events)$", "topics (absolute names) matching this regex are not recorded with all:=true"
    )
    discovery_period_s: float = param(
        0.5, "how often to look for new topics", unit="s", range=(0.05, 60.0), read_only=True
    )
    split_size_mb: float = param(
        0.0, "start a new .mcap file at this size (0 = never)", unit="MB", range=(0.0, 1e6), read_only=True
    )
    split_duration_s: float = param(
        0.0, "start a new .mcap file after (0 = never)", unit="s", range=(0.0, 1e7), read_only=True
    )
    compression: str = param("none", "MCAP chunk compression", choices=["none", "zstd"], read_only=True)
    chunk_interval_s: float = param(
        1.0,
        "close an MCAP chunk after this long: what a crash can lose",
        unit="s",
        range=(0.01, 3600.0),
        read_only=True,
    )
    take_period_s: float = param(
        0.02,
        "the thread taking the messages sleeps this long after each batch (messages wait in their subscription's"
        " history meanwhile; the bag's times are the middleware's reception times either way); 0 = wake for each",
        unit="s",
        range=(0.0, 0.5),
        read_only=True,
    )
    max_queue_mb: float = param(
        1024.0, "memory bound of the write queue", unit="MB", range=(1.0, 65536.0), read_only=True
    )
    max_duration_s: float = param(0.0, "stop after this long (0 = until signalled)", unit="s", range=(0.0, 1e9))
    max_messages: int = param(0, "stop after this many messages (0 = no limit)", range=(0, 2**62))
    record_at_start: bool = param(
        True, "write a bag from start-up; false = wait for a call of the rock/recorder/record service", read_only=True
    )
    tf_fallback_source: str = param(
        "tf_publisher",
        "without a built tf2_msgs: synthesise /tf from rock/camera_pose and /tf_static from this tf_publisher"
        " node's parameters into the bag ('' = never; docs/tf.md)",
        read_only=True,
    )


SCHEMA = NodeSchema(
    node="bag_recorder",
    package="rock_tracking",
    summary="Bag recorder: records topics into MCAP bags (rosbag2 layout).",
    sections=(("parameters", BagRecorderParams),),
    module=__name__,
)


class BagRecorder(RockNode):
    """Record chosen (or all) topics to a rosbag2 MCAP bag."""

    # A participant's segment carries what it *publishes* (its readers take the samples from each writer's
    # segment): the recorder publishes diagnostics, /rosout and service replies only.
    SHM_SEGMENT_BYTES = SMALL_SHM_SEGMENT_BYTES

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("bag_recorder", **kwargs)
        p = self._params = SCHEMA.build(BagRecorderParams, self.declare_schema(SCHEMA, {"exclude_regex": _regex_ok}))
        output = p.output
        topics = p.topics
        self.record_all = p.all
        exclude = p.exclude_regex
        self.discovery_period = p.discovery_period_s
        split_size = p.split_size_mb
        split_duration = p.split_duration_s
        compression = p.compression
        chunk_interval = p.chunk_interval_s
        max_queue_mb = p.max_queue_mb
        self.max_duration = p.max_duration_s
        self.max_messages = p.max_messages
        record_at_start = p.record_at_start
        self.exclude = re.compile(exclude) if exclude else None
        self.wanted = {self._absolute(t) for t in topics if t}
        if not self.wanted and not self.record_all:
            raise ValueError("bag_recorder: no topics given; set topics:=[...] or all:=true")
        tf_source = str(p.tf_fallback_source)
        self._pose_topic = self._absolute(C.TOPIC_CAMERA_POSE)
        self.tf_fallback: TfRecordingFallback | None = None
        if tf_source and tf2_msgs_missing():
            from rock_tracking.nodes.tf_fallback import TfRecordingFallback

            self.tf_fallback = TfRecordingFallback(self, None, tf_source, self._records)
        self._output = output
        self._writer_opts: dict[str, Any] = {
            "max_queue_mb": max_queue_mb,
            "split_size_mb": split_size or None,
            "split_duration_s": split_duration or None,
            "compression": "zstd" if compression == "zstd" else None,
            "chunk_interval_s": chunk_interval,
        }
        self.core: ThreadedRecorder | None = None
        self._last_bag: Path | None = None
        self._topic_specs: dict[str, tuple[str, Any, QosSpec]] = {}  # name -> (msgtype, class, spec)
        if record_at_start:
            self._start_bag()
        self.create_service(SetBool, SRV_RECORDER_RECORD, self._on_record)
        self._inputs = inputs_node(self)
        self._callbacks: dict[str, Any] = {}
        self._inbox = BatchInbox(self._inputs, self._on_message, p.take_period_s, on_error=self._on_take_error)
        self._failed: set[str] = set()
        self._t0 = time.monotonic()
        self._stopping = False
        self._discover()
        self.create_timer(self.discovery_period, self._discover)
        self.create_timer(1.0, self._update_status)
        where = self.core.directory if self.core is not None else f"nothing until {SRV_RECORDER_RECORD} is called"
        self.get_logger().info(f"recording {'all topics' if self.record_all else sorted(self.wanted)} to {where}")

    def _fresh_directory(self, output: str) -> str:
        """``output``, or ``output_1``, ``output_2``… when a bag is already there.

        A recorder restarted after a crash (same parameters) must keep recording instead of
        failing on the previous bag, which stays as it was (``rockar bag repair`` reads it).
        """
        path = Path(output)
        if not path.exists() or (path.is_dir() and not any(path.iterdir())):
            return output
        n = 1
        while Path(f"{output}_{n}").exists():
            n += 1
        fresh = f"{output}_{n}"
        self.get_logger().warning(f"{output} already holds a bag (a previous run or a crash): recording to {fresh}")
        self.count("output_renamed")
        return fresh

    def _absolute(self, topic: str) -> str:
        try:
            return self.resolve_topic_name(topic)
        except Exception:
            return topic_key(topic)

    def _records(self, name: str) -> bool:
        """Whether topic ``name`` (absolute) is recorded: listed, or all minus the excluded."""
        if name in self.wanted:
            return True
        return bool(self.record_all) and not (self.exclude is not None and self.exclude.search(name))

    def _discover(self) -> None:
        for name, types in self.get_topic_names_and_types():
            if name in self._callbacks or name in self._failed or not types:
                continue
            if name not in self.wanted:
                if not self.record_all or (self.exclude is not None and self.exclude.search(name)):
                    continue
            infos = self.get_publishers_info_by_topic(name)
            infos = [i for i in infos if i.node_name != self.get_name() or i.node_namespace != self.get_namespace()]
            if not infos:
                continue  # wait for a publisher so its QoS can be matched
            spec = offered_qos(infos) or default_qos(name)
            msgtype = types[0]
            try:
                cls = raw_endpoint_type(msgtype)
            except Exception as exc:
                self._failed.add(name)
                self.problem("unknown_type", f"cannot record {name}: {exc}")
                continue
            self._topic_specs[name] = (msgtype, cls, spec)
            if self.core is not None:
                self.core.add_topic(name, msgtype, spec)
            self._callbacks[name] = self._callback_for(name)
            self._inbox.subscribe(name, cls, subscription_qos(spec))
            self.get_logger().info(f"recording {name} [{msgtype}] {spec.reliability}/{spec.durability}")

    def _on_message(self, name: str, data: bytes, info: dict[str, Any]) -> None:
        callback = self._callbacks.get(name)
        if callback is not None:
            callback(data, info)

    def _on_take_error(self, exc: Exception) -> None:
        self.problem("take_error", f"taking the recorded messages failed: {exc!r}", period=1.0)

    def _callback_for(self, name: str) -> Any:
        clock = self.get_clock()
        # Log time = when DDS received the message (the middleware's reception timestamp, taken in its own
        # thread), publish time = when the publisher sent it, as rosbag2 records them (ros2/rosbag2#1531):
        # the time this callback runs adds the recorder's own wait for a CPU, which on a busy machine is
        # ms to tens of ms and would skew every latency read from the bag.  Both are system time; with
        # use_sim_time the bag keeps the node's (simulated) clock instead.
        middleware_time = not self.get_parameter("use_sim_time").value
        tf_hook = self.tf_fallback.on_pose if self.tf_fallback is not None and name == self._pose_topic else None

        def callback(data: bytes, info: dict[str, Any]) -> None:
            core = self.core
            if core is None:  # not recording (rock/recorder/record false)
                return
            submit = core.submit
            recv = int(info.get("received_timestamp") or 0) if middleware_time else 0
            if recv > 0:
                ok = submit(name, data, recv, int(info.get("source_timestamp") or 0) or recv)
            else:  # an rmw without reception timestamps, or simulated time
                ok = submit(name, data, clock.now().nanoseconds)
            if not ok:
                self.problem("dropped", f"write queue full ({core.max_queue_bytes / 1e6:.0f} MB); dropping {name}")
            elif tf_hook is not None:
                tf_hook(data, recv if recv > 0 else clock.now().nanoseconds)
            if self.max_messages and core.stats.received >= self.max_messages:
                self._stop("max_messages reached")

        return callback

    def _stop(self, why: str) -> None:
        if not self._stopping:
            self._stopping = True
            self.get_logger().info(f"stopping: {why}")
            self.context.try_shutdown()

    def _update_status(self) -> None:
        self._update_bag_status()
        if self.core is None:
            return
        s = self.core.stats
        mps, mbs = self.core.rates()
        self.set_status("messages_per_s", f"{mps:.1f}")
        self.set_status("mb_per_s", f"{mbs:.2f}")
        self.set_status("received", str(s.received))
        self.set_status("written", str(s.written))
        self.set_status("dropped", str(s.dropped))
        self.set_status("queued_mb", f"{s.queued_bytes / 1e6:.1f}")
        self.set_status("write_errors", str(s.errors))
        for topic, n in s.per_topic.items():
            self.set_status(f"count:{topic}", str(n))
        if s.errors:
            self.problem("write_error", f"bag write failed: {s.last_error}", period=10.0)
        if self.max_duration and time.monotonic() - self._t0 >= self.max_duration:
            self._stop("max_duration_s reached")

    # --- rock/recorder/record (issue 22) ----------------------------------------------------
    def _start_bag(self) -> Path:
        """Open a new bag (a fresh directory) and declare every topic already subscribed."""
        output = self._output or time.strftime("rockar_%Y_%m_%d-%H_%M_%S")
        core = ThreadedRecorder(self._fresh_directory(output), **self._writer_opts)
        for name, (msgtype, _cls, spec) in self._topic_specs.items():
            core.add_topic(name, msgtype, spec)
        self.core = core
        if self.tf_fallback is not None:
            self.tf_fallback.set_core(core)
        self._last_bag = Path(core.directory)
        self.set_status("output", str(core.directory))
        self.set_status("recording", "true")
        self._update_bag_status()
        return self._last_bag

    def _stop_bag(self) -> Path | None:
        """Finish the bag being written (everything queued is written first)."""
        core, self.core = self.core, None
        if self.tf_fallback is not None:
            self.tf_fallback.set_core(None)
        if core is None:
            return None
        core.close()
        s = core.stats
        self.get_logger().info(
            f"bag {core.directory} closed: {s.written} messages written, {s.dropped} dropped, "
            f"{s.bytes_written / 1e6:.1f} MB"
        )
        self.set_status("recording", "false")
        self._update_bag_status()
        return Path(core.directory)

    def _resubscribe_latched(self) -> None:
        """Subscribe the latched topics afresh, so the new bag gets their (last) message again."""
        for name, (_msgtype, cls, spec) in self._topic_specs.items():
            if spec.durability == "transient_local" and name in self._callbacks:
                self._inbox.subscribe(name, cls, subscription_qos(spec))

    def _on_record(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        try:
            if request.data:
                if self.core is not None:
                    response.success, response.message = True, f"already recording to {self.core.directory}"
                else:
                    bag: Path | None = self._start_bag()
                    self._resubscribe_latched()
                    response.success, response.message = True, f"recording to {bag}"
            else:
                bag = self._stop_bag()
                response.success = True
                response.message = f"stopped; bag {bag} closed" if bag else "was not recording"
        except Exception as exc:  # a full disk or a read-only directory must not end the node
            self.problem("record_service", f"{SRV_RECORDER_RECORD}: {exc}")
            response.success, response.message = False, f"cannot {'start' if request.data else 'stop'}: {exc}"
        return response

    def _update_bag_status(self) -> None:
        """Diagnostics of the bag: ``bag``, ``bag_size_bytes``, ``free_disk_bytes``, ``recording``."""
        bag = self._last_bag
        self.set_status("recording", "true" if self.core is not None else "false")
        if bag is None:
            self.set_status("bag", "")
            return
        self.set_status("bag", str(bag))
        try:
            size = sum(f.stat().st_size for f in bag.iterdir() if f.is_file()) if bag.is_dir() else 0
            free = shutil.disk_usage(bag if bag.exists() else bag.parent).free
        except OSError as exc:
            self.problem("disk_status", f"cannot read the size of {bag}: {exc}", period=30.0)
            return
        self.set_status("bag_size_bytes", str(size))
        self.set_status("free_disk_bytes", str(free))

    def destroy_node(self) -> None:
        self._inbox.stop()
        self._callbacks.clear()
        self._stop_bag()
        self._inputs.destroy_node()
        super().destroy_node()


def _regex_ok(value: str) -> str | None:
    try:
        re.compile(value)
    except re.error as exc:
        return f"not a valid regular expression: {exc}"
    return None


def main(args: list[str] | None = None) -> int:
    return run_node(BagRecorder, args)


if __name__ == "__main__":
    raise SystemExit(main())
