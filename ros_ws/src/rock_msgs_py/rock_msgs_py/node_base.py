"""The one way RockAR nodes are written: parameters, diagnostics, throttled logs, main().

Every node subclasses :class:`RockNode` and ends its module with::

    def main(args=None):
        return run_node(MyNode, args)

:func:`run_node` is the Jazzy skeleton from CONVENTIONS.md: init, spin, exit
cleanly on SIGINT / SIGTERM (between callbacks, never inside one), always destroy
the node and ``try_shutdown`` the context.  It spins on rclpy's EventsExecutor
unless ``ROCKAR_EXECUTOR=single``.

Parameters are declared with :meth:`RockNode.declare`, which builds the
``ParameterDescriptor`` (description with units, numeric ranges, read-only
start-up values, allowed choices) and registers validation for runtime
changes: a rejected ``ros2 param set`` gets the reason back.

Diagnostics: :meth:`RockNode.count` increments a named counter and
:meth:`RockNode.set_status` sets a key/value; both are published once a second
as a ``diagnostic_msgs/DiagnosticArray`` on ``diagnostics`` (one status named
after the node).  :meth:`RockNode.problem` logs a bad-input problem at most
once per ``period`` seconds *per key*, counts it, and marks the status WARN.

This module imports rclpy: it is for nodes only, never for algorithm modules.
"""

from __future__ import annotations

import contextlib
import ctypes
import inspect
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from rock_geometry.threads import set_native_name
from rock_msgs_py import contract, rosenv
from rock_msgs_py.contract import QosSpec
from rock_msgs_py.paramspec import NodeSchema, ParamSpec

Validator = Callable[[Any], str | None]


def _schema_check(spec: ParamSpec, more: Validator | None) -> Validator:
    """``spec``'s own check (type, range, choices), then ``more``."""

    def check(v: Any) -> str | None:
        return spec.check(v) or (more(v) if more is not None else None)

    return check


def to_qos(spec: QosSpec) -> QoSProfile:
    """The ``rclpy`` QoS profile for a contract :class:`~rock_msgs_py.contract.QosSpec`."""
    reliability = {
        "reliable": ReliabilityPolicy.RELIABLE,
        "best_effort": ReliabilityPolicy.BEST_EFFORT,
    }[spec.reliability]
    durability = {
        "volatile": DurabilityPolicy.VOLATILE,
        "transient_local": DurabilityPolicy.TRANSIENT_LOCAL,
    }[spec.durability]
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=spec.depth, reliability=reliability, durability=durability)


def _in_range(lo: float, hi: float) -> Validator:
    return lambda v: None if lo <= v <= hi else f"{v} is outside [{lo}, {hi}]"


def _one_of(allowed: list[Any]) -> Validator:
    return lambda v: None if v in allowed else f"{v!r} is not one of {allowed}"


#: the shared-memory segment of a node whose largest message is a few kB (:attr:`RockNode.SHM_SEGMENT_BYTES`):
#: Fast DDS keeps it all resident (1.1 MB of RSS and of ``/dev/shm`` with 1 MiB, 4.2 MB with 4 MiB;
#: ``rockar bench system``'s ``rss_total_mb`` 1014-1025 -> 995-1002 MB with the four small nodes at 1 MiB), and a
#: larger message still arrives in fragments (docs/PERFORMANCE.md)
SMALL_SHM_SEGMENT_BYTES = 1 * 2**20
#: the segment of a node whose largest message is up to ~2 MB (the field view's notes markers)
MEDIUM_SHM_SEGMENT_BYTES = 4 * 2**20
#: the segment of a node publishing camera-sized frames (player, overlay renderer): ~6 of the largest (a 1280x720
#: rgb8 frame, 2.7 MB) or ~1 s of 640x480 mono + JPEG frames at 30 Hz, in flight to the slowest reader at once
FRAME_SHM_SEGMENT_BYTES = 16 * 2**20
#: how often a new node checks whether a diagnostics reader has matched, to publish its first status then [s]
ANNOUNCE_POLL_S = 0.05


class RockNode(Node):
    """Base node: declared + validated parameters, counters, status, throttled problem logs."""

    #: seconds between diagnostics messages
    DIAGNOSTICS_PERIOD_S = 1.0
    #: this process's Fast DDS shared-memory segment [bytes] (:func:`rock_msgs_py.rosenv.apply`, read by
    #: :func:`run_node`); None = the field profile's 32 MiB, which images, overlays and map layers need.
    #: Fast DDS keeps the whole segment resident, so a node publishing only small messages (poses, status,
    #: diagnostics) sets :data:`SMALL_SHM_SEGMENT_BYTES`
    SHM_SEGMENT_BYTES: int | None = None
    #: every this many diagnostics periods the node hands its free heap pages back (:func:`release_free_heap`);
    #: 0 = never
    HEAP_TRIM_EVERY = 10

    def __init__(self, node_name: str, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self._validators: dict[str, list[Validator]] = {}
        self._read_only: set[str] = set()
        self._counters: dict[str, int] = {}
        self._status: dict[str, str] = {}
        self._level = DiagnosticStatus.OK
        self._message = "ok"
        self._last_problem: dict[str, float] = {}
        self._diag_pub = self.create_publisher(DiagnosticArray, contract.TOPIC_DIAGNOSTICS, 10)
        self._diag_timer = self.create_timer(self.DIAGNOSTICS_PERIOD_S, self.publish_diagnostics)
        self._diag_sent = 0
        # the first diagnostics go out as soon as a reader has matched (a restarted node is seen alive then,
        # not a whole period later); the periodic timer takes over after its first period
        self._t_built = time.monotonic()
        self._announce_timer: Any = self.create_timer(ANNOUNCE_POLL_S, self._announce)
        self.add_on_set_parameters_callback(self._on_set_parameters)

    # --- parameters ------------------------------------------------------------------
    def declare(
        self,
        name: str,
        default: Any,
        description: str,
        *,
        read_only: bool = False,
        range: tuple[float, float] | None = None,
        step: float = 0.0,
        choices: Sequence[str] | None = None,
        validator: Validator | None = None,
    ) -> Any:
        """Declare parameter ``name`` and return its value (from the params file or ``default``).

        ``range`` becomes a ``floating_point_range`` / ``integer_range`` on the
        descriptor (inclusive); ``choices`` restricts a string parameter;
        ``validator(value) -> reason | None`` adds a custom check. Values from the
        params file are validated too: an invalid start-up value raises
        ``ValueError`` naming the parameter, value and the allowed range.
        """
        desc = ParameterDescriptor(description=description, read_only=read_only)
        checks: list[Validator] = []
        if range is not None:
            lo, hi = range
            if isinstance(default, bool) or not isinstance(default, (int, float)):
                raise TypeError(f"parameter {name!r}: range given for a non-numeric default {default!r}")
            if isinstance(default, int):
                desc.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=int(step))]
            else:
                desc.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=step)]
            checks.append(_in_range(lo, hi))
        if choices is not None:
            allowed = list(choices)
            desc.additional_constraints = "one of: " + ", ".join(allowed)
            checks.append(_one_of(allowed))
        if validator is not None:
            checks.append(validator)
        self._validators[name] = checks
        if read_only:
            self._read_only.add(name)
        value = self.declare_parameter(name, default, desc).value
        for check in checks:
            reason = check(value)
            if reason:
                raise ValueError(f"{self.get_name()}: parameter {name!r} = {value!r} is invalid: {reason}")
        return value

    def declare_schema(self, schema: NodeSchema, validators: Mapping[str, Validator] | None = None) -> dict[str, Any]:
        """Declare every parameter of ``schema`` (descriptor with description, unit, range or choices,
        read-only) and return ROS name -> value; an invalid start-up value raises ``ValueError``.

        ``validators`` adds a check beyond the schema's to some parameters (ROS name -> ``fn(value) -> reason``).
        """
        values: dict[str, Any] = {}
        extra = dict(validators or {})
        for spec in schema.params:
            info = spec.info
            rng: tuple[float, float] | None = None
            if info.range is not None:
                lo, hi = info.range
                rng = (int(lo), int(hi)) if spec.type == "int" else (float(lo), float(hi))
            values[spec.name] = self.declare(
                spec.name,
                spec.default,
                spec.doc(),
                read_only=info.read_only,
                range=rng,
                choices=info.choices,
                validator=_schema_check(spec, extra.get(spec.name)),
            )
        return values

    def add_validator(self, name: str, validator: Validator) -> None:
        """Also check runtime changes of declared parameter ``name`` with ``validator(value) -> reason | None``
        (e.g. a check against the other parameters, which the start-up values pass as a whole)."""
        self._validators.setdefault(name, []).append(validator)

    def get_logger(self) -> Any:
        """rclpy's logger of this node (typed here: rclpy's own method is not annotated)."""
        return super().get_logger()

    def destroy_node(self) -> None:
        """rclpy's ``destroy_node`` (typed here for the subclasses' overrides)."""
        super().destroy_node()

    def param(self, name: str) -> Any:
        """Current value of a declared parameter."""
        return self.get_parameter(name).value

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        for p in params:
            for check in self._validators.get(p.name, []):
                reason = check(p.value)
                if reason:
                    return SetParametersResult(successful=False, reason=f"{p.name}: {reason}")
        return SetParametersResult(successful=True)

    def shutting_down(self) -> bool:
        """True once the ROS context is shut down (SIGINT / SIGTERM): worker threads then
        stop quietly instead of reporting the failed publish that races the shutdown."""
        return not self.context.ok()

    # --- diagnostics -------------------------------------------------------------------
    def count(self, key: str, n: int = 1) -> None:
        """Add ``n`` to diagnostics counter ``key`` (e.g. ``frames_in``, ``bad_encoding``)."""
        self._counters[key] = self._counters.get(key, 0) + n

    def counter(self, key: str) -> int:
        return self._counters.get(key, 0)

    def set_status(self, key: str, value: Any) -> None:
        """Set a diagnostics key/value (stringified), e.g. ``state = TRACKING``."""
        self._status[key] = value if isinstance(value, str) else repr(value) if isinstance(value, float) else str(value)

    def set_level(self, level: int, message: str) -> None:
        """Set the diagnostics level (``DiagnosticStatus.OK / WARN / ERROR / STALE``) and message."""
        self._level = level
        self._message = message

    def problem(self, key: str, message: str, period: float = 5.0, level: int = DiagnosticStatus.WARN) -> None:
        """Report a bad-input problem: counted every time, logged at most once per ``period`` s per key."""
        self.count(key)
        now = time.monotonic()
        if now - self._last_problem.get(key, -1e9) >= period:
            self._last_problem[key] = now
            self.get_logger().warning(f"{message} [{key}: {self._counters[key]} so far]")
        if level > self._level:
            self._level = level
            self._message = message

    def create_image_subscription(
        self,
        topic: str,
        callback: Callable[..., None],
        qos: QoSProfile,
        bad_key: str = "bad_image",
        with_info: bool = False,
    ) -> Any:
        """Subscribe to a ``sensor_msgs/Image`` topic without rclpy's message conversion: the callback gets
        an :class:`rock_msgs_py.image.ImageView` whose pixels are a zero-copy slice of the received bytes
        (rclpy would copy a 1280x720 frame twice more, 1-2 ms each).  Bytes that are no Image are counted
        under ``bad_key`` and reported in diagnostics; the callback is not called for them.  ``with_info``:
        the callback is ``callback(view, info)`` with rmw's MessageInfo (:class:`WithMessageInfo`)."""
        from sensor_msgs.msg import Image

        from rock_geometry.errors import ConversionError
        from rock_msgs_py.image import cdr_to_image

        name = self.resolve_topic_name(topic)  # after remapping: the errors name the topic really received

        def on_raw(data: bytes, info: dict[str, Any] | None = None) -> None:
            try:
                view = cdr_to_image(data, topic=name)
            except ConversionError as exc:
                self.problem(bad_key, str(exc))
                return
            if with_info:
                callback(view, info)
            else:
                callback(view)

        return self.create_subscription(Image, topic, WithMessageInfo(on_raw) if with_info else on_raw, qos, raw=True)

    def warm_up_then(self, warm: Callable[[], None], then: Callable[[], None], poll_s: float = 0.05) -> threading.Event:
        """Run ``warm`` (the node's warm-up: loads its numba kernels, OpenCV's lazy state) in a background thread
        while the node already spins and publishes diagnostics (``warm_up``: ``running``, then ``done``); then
        call ``then`` from the executor, e.g. to subscribe to the camera frames, so a matched frame subscription
        still means the node is ready for frames. A restarted node is thus seen alive at once; ``warm`` must
        catch its own errors (a failed warm-up only costs speed on the first frames). Returns the event set
        when ``warm`` has returned."""
        done = threading.Event()

        def run() -> None:
            try:
                warm()
            finally:
                done.set()

        self.set_status("warm_up", "running")
        threading.Thread(target=run, name="warm_up", daemon=True).start()
        timer: Any = None

        def check() -> None:
            if not done.is_set() or timer is None or timer.is_canceled():
                return
            timer.cancel()
            self.destroy_timer(timer)
            self.set_status("warm_up", "done")
            then()

        timer = self.create_timer(poll_s, check)
        return done

    def warn_throttled(self, message: str, period: float = 5.0) -> None:
        """A warning logged at most once per ``period`` seconds (rclpy throttling)."""
        self.get_logger().warning(message, throttle_duration_sec=period)

    def diagnostics_message(self) -> DiagnosticArray:
        """The current diagnostics as a ``DiagnosticArray`` (one status for this node)."""
        status = DiagnosticStatus(
            level=self._level,
            name=self.get_fully_qualified_name(),
            message=self._message,
            hardware_id=os.uname().nodename,
        )
        # list() and sorted() copy in one step under the GIL (worker threads set statuses and counters meanwhile)
        status.values = [KeyValue(key=k, value=v) for k, v in list(self._status.items())]
        status.values += [KeyValue(key=k, value=str(v)) for k, v in sorted(self._counters.items())]
        arr = DiagnosticArray(status=[status])
        arr.header.stamp = self.get_clock().now().to_msg()
        return arr

    def publish_diagnostics(self) -> None:
        self._diag_pub.publish(self.diagnostics_message())
        self._diag_sent += 1
        if self.HEAP_TRIM_EVERY and self._diag_sent % self.HEAP_TRIM_EVERY == 0:
            t0 = time.perf_counter()
            release_free_heap()
            self.set_status("heap_trim_ms", round((time.perf_counter() - t0) * 1e3, 2))
        if self._diag_sent == 1:
            print(rosenv.startup_mark("first diagnostics"), flush=True)

    def _announce(self) -> None:
        """Publish the first diagnostics once some reader has matched (or stop trying after one period)."""
        if self._announce_timer is None:
            return
        matched = self._diag_pub.get_subscription_count() > 0
        if matched and self._diag_sent == 0:
            self.publish_diagnostics()
        if matched or time.monotonic() - self._t_built >= self.DIAGNOSTICS_PERIOD_S:
            self._announce_timer.cancel()
            self.destroy_timer(self._announce_timer)
            self._announce_timer = None


def set_thread_nice(nice: int) -> str | None:
    """Make the calling thread ``nice`` (0..19) nicer than it is; None on success, else the reason it failed.

    Linux keeps a nice value per thread (``setpriority`` on the thread id), so a node can run work off
    its camera -> pose -> overlay path (a front end, a decoder) behind the path; raising the value needs
    no privilege.  The step is relative (capped at 19): a node started under ``nice 10`` puts a thread
    asked to be 5 nicer at 15, where an absolute 5 would need the privilege to lower it.  0 leaves the
    thread as it is."""
    if nice <= 0:
        return None
    tid = threading.get_native_id()
    try:
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + int(nice)))
    except (AttributeError, OSError) as exc:
        return str(exc)
    return None


class WorkerThread:
    """A node's worker thread for heavy per-frame work, outside the executor.

    ``cond`` guards what the node hands to the worker (the worker waits on it); ``stop_requested``
    turns True in :meth:`stop` (the worker's loop checks it under ``cond`` and returns), which the
    node calls from ``destroy_node``.  ``name`` is also its OS thread name (``top -H``; 15 bytes)."""

    def __init__(self, target: Callable[[], None], name: str) -> None:
        self.cond = threading.Condition()
        self.stop_requested = False
        self._target = target
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def _run(self) -> None:
        set_native_name()
        self._target()

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        """Ask the worker to end, wake it, and wait up to ``timeout`` [s] for it."""
        with self.cond:
            self.stop_requested = True
            self.cond.notify_all()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=timeout)


#: environment variable choosing the executor of :func:`run_node`: ``events`` (default) or ``single``
EXECUTOR_ENV = "ROCKAR_EXECUTOR"
EXECUTORS = ("events", "single")


class WithMessageInfo:
    """A subscription callback ``fn(msg, info)`` that receives rmw's MessageInfo (``source_timestamp``,
    ``received_timestamp`` [ns, system time], sequence numbers) under either executor.

    rclpy calls a callback that takes two arguments with (message, info), but Jazzy's EventsExecutor
    (rclpy 7.1, ``events_executor.cpp``) passes the (message, info) tuple as one argument instead; this
    wrapper has the two-parameter signature rclpy looks for and unpacks either form.
    """

    __signature__ = inspect.Signature(
        [
            inspect.Parameter("msg", inspect.Parameter.POSITIONAL_ONLY),
            inspect.Parameter("info", inspect.Parameter.POSITIONAL_ONLY),
        ]
    )

    def __init__(self, fn: Callable[[Any, dict[str, Any]], None]) -> None:
        self.fn = fn

    def __call__(self, *args: Any) -> None:
        if len(args) == 1:  # EventsExecutor: one (message, info) tuple
            (args,) = args
        msg, info = args
        self.fn(msg, info)


def executor_kind() -> str:
    """The executor :func:`run_node` uses (``$ROCKAR_EXECUTOR``; a bad value is an error naming the choices)."""
    kind = os.environ.get(EXECUTOR_ENV, "events").strip().lower() or "events"
    if kind not in EXECUTORS:
        raise ValueError(f"{EXECUTOR_ENV}={kind!r} is not an executor; use one of {list(EXECUTORS)}")
    return kind


def make_executor(kind: str, context: Any) -> Any:
    """The rclpy executor of ``kind`` (one of :data:`EXECUTORS`) on ``context``."""
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    from rclpy.executors import SingleThreadedExecutor

    return SingleThreadedExecutor(context=context)


def _spin(node: Node, kind: str, stop: threading.Event) -> None:
    """Spin ``node`` in 0.2 s slices until ``stop`` is set (SIGINT / SIGTERM) or its context shuts down."""
    executor = make_executor(kind, node.context)
    executor.add_node(node)
    while node.context.ok() and not stop.is_set():
        executor.spin_once(timeout_sec=0.2)


def _stop_on_signals(stop: threading.Event) -> None:
    """SIGINT / SIGTERM set ``stop``; the spin loop ends after the running callback, the node is destroyed
    and the context shut down.  rclpy's own handlers would shut the context down, and Python's raise
    KeyboardInterrupt, in the middle of a callback (logged as FATAL, publishers already invalid).  A
    second signal stops at once."""

    def on_signal(signum: int, frame: Any) -> None:
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)


def release_free_heap() -> None:
    """Hand the heap memory freed so far back to the system (glibc ``malloc_trim``; nothing elsewhere).

    rosenv's ``GLIBC_TUNABLES`` keep freed memory in the heap so frame buffers are reused; what a node's
    start-up freed (parsing its map layers, warm-up frames) would then stay resident for the whole run
    (measured: 18 MB in the map server)."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None).malloc_trim(0)


def run_node(node_cls: Callable[..., Node], args: Sequence[str] | None = None, **kwargs: Any) -> int:
    """Jazzy main() skeleton: init, build the node, spin, shut down cleanly. Returns the exit code.

    SIGINT and SIGTERM end the spin between callbacks (:func:`_stop_on_signals`); the
    node is destroyed (workers stopped, files closed), then the context shut down. A
    node whose constructor raises (bad parameter, missing file) logs the reason and
    exits 2 without leaving the ROS context alive.

    Executor (``$ROCKAR_EXECUTOR``): ``events`` (default) is rclpy's EventsExecutor,
    about 3x less CPU per callback than the wait-set executor (the recorder and
    the VIO take 200 IMU messages a second); ``single`` is rclpy's
    ``SingleThreadedExecutor``.  Both spin in 0.2 s slices: the EventsExecutor's C++
    ``spin`` never returns to Python, so it would never see the stop.
    """
    kind = executor_kind()
    stop = threading.Event()
    if threading.current_thread() is threading.main_thread():
        _stop_on_signals(stop)
        options = SignalHandlerOptions.NO
    else:  # only the main thread may install signal handlers (a node run in a test's thread): rclpy's own
        options = None
    # the profile and discovery range of rosenv.network_mode also for a node started from its console script
    # (not only under rockar / the launcher): Fast DDS reads them from the environment when rclpy creates the
    # node's participant, so os.environ must hold them before that
    rosenv.apply(shm_segment_bytes=getattr(node_cls, "SHM_SEGMENT_BYTES", None))
    t0 = time.perf_counter()
    rclpy.init(args=list(args) if args is not None else None, signal_handler_options=options)
    t_init = time.perf_counter()
    node = None
    code = 0
    try:
        node = node_cls(**kwargs)
        release_free_heap()
        # the soak bench splits a restart with it (docs/startup.md): rclpy.init = the ROS context and its DDS
        # participant, node = the constructor (parameters, publishers, subscriptions; a warm-up runs after it)
        t_node = time.perf_counter()
        print(
            rosenv.startup_mark("node ready", f"rclpy.init {t_init - t0:.2f} s, node {t_node - t_init:.2f} s"),
            flush=True,
        )
        _spin(node, kind, stop)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:  # a start-up error: say what and exit non-zero
        from rock_geometry.errors import RockARError

        if not rclpy.ok():
            pass  # SIGINT / SIGTERM arrived while the node was being built, or a callback raced the shutdown
        elif node is None and isinstance(exc, (RockARError, ValueError, FileNotFoundError, ParameterException)):
            print(f"[{getattr(node_cls, '__name__', 'node')}] start-up failed: {exc}", file=sys.stderr)
            code = 2
        else:
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code
