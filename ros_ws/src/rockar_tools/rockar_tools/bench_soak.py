"""``rockar bench soak``: the whole graph for ``--minutes``, nodes SIGKILL-ed now and then, malformed bursts.

The graph of ``rockar bench system`` (:func:`rockar_tools.demo.build_graph`, the player looping the
look-away recording ``bags/look_away``) runs under :class:`rock_tracking.launcher.Launcher` with every
node restarted on failure (first back-off ``--backoff`` s). Every ``--kill-every`` seconds a node other
than the recorder, drawn by a seeded RNG, gets SIGKILL; once per run, half-way, the recorder does. Every
``--burst-every`` seconds a burst of malformed messages goes to the camera and IMU topics (a JPEG of
random bytes, a mono image claiming 100000x100000 pixels with 1 KB of data, a 0x0 image, an IMU sample
of NaNs). A probe node in this process watches every node's output.

Keys:

- ``soak_minutes``: the time the graph ran after its first overlay [min];
- ``kills`` / ``recovered``: nodes killed / killed nodes that published again within ``--recovery-timeout``;
- ``recovery_s_max``: the longest time from a kill until the killed node's new process published
  (its data topic or its diagnostics) [s];
- ``overlay_gap_max_s``: the longest time without an overlay frame at the probe [s];
- ``rss_growth_mb_per_h``: the worst node's slope of private resident memory (``RssAnon`` of
  ``/proc/<pid>/status``: the heap, where a leak grows; least squares over its longest-lived process,
  from ``--rss-warmup`` s after it started) [MB/h]. ``rss_total_growth_mb_per_h`` is the same for all
  resident pages (``VmRSS``), which also counts the pages of the Fast DDS shared-memory segments (32 MiB
  each, every writer's segment mapped by its readers) and of libraries as they are first touched: growth
  that stops at the segments' and files' sizes. ``mem_growth_mb_per_h_per_field`` has every node's slope
  of each field, ``rss_mb_span_per_node`` the MB at the start and end of the fit;
- ``recorded_lost``: messages the recorder had received (its ``received`` diagnostics counter, as
  reported at least ``chunk_interval_s`` + 0.5 s before its kill — what the writer promises to have
  on disk by then — and at its clean stop) that no bag of the run holds after ``rockar bag repair``;
  ``recorded_lost_open_chunk`` counts against the last report before the kill instead (what the
  open chunk took with it);
- ``recorder_gap_s``: from the recorder's kill to the first message in its new bag [s].

``kill_log`` splits each recovery: ``restart_s`` (kill to the launcher's new process), ``import_s`` (that
process's imports, from the ``[startup]`` line the launcher's wrapper prints), ``ready_s`` and
``first_diag_s`` (its age when its constructor had returned and when its first diagnostics went out, from
the ``[startup]`` lines of ``run_node``), ``import_cpu_s`` / ``ready_cpu_s`` (its CPU time then),
``from_standby`` / ``takeover_s`` (a standby took over, its age then), ``warm_up_s`` (its kernel warm-up,
from its diagnostics), ``recovery_s`` (kill to its first output: data topic
or diagnostics) and ``data_recovery_s`` (kill to its first message on its data topic); for the renderer,
``first_map_overlay_s`` (the new process's age at its first overlay with a map layer: the first frames of a
restart are shown plain until its layers are indexed). ``rss_per_process`` has every process of every node
(each restart is a new one): its life, its own ``RssAnon`` slope after ``--rss-warmup``, its ``RssAnon`` every
30 s. docs/startup.md has the breakdown.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
import shutil
import signal
import tempfile
import threading
import time
from collections.abc import Callable, Collection
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.utilities import try_shutdown
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, Imu, PointCloud2

from rock_msgs_py import contract as C
from rock_msgs_py.node_base import to_qos
from rock_tracking.bag import BagError, open_bag, repair_bag
from rock_tracking.launcher import STARTUP_MARK, Launcher, load_graph
from rockar_tools import benchutil
from rockar_tools.cli_prepare_all import load_prepare_config, run_chain
from rockar_tools.demo import BAGS, REPO, build_graph

AIMS = {
    "soak_minutes": "≥ 30",
    "recovered": "= kills",
    "recovery_s_max": "≤ 5",
    "overlay_gap_max_s": "≤ 5",
    "rss_growth_mb_per_h": "< 20",
    "recorded_lost": "= 0",
}

RECORDER = "bag_recorder"
#: per node, the topics whose messages show it is working (besides its diagnostics)
NODE_TOPICS = {
    "bag_player": C.TOPIC_CAMERA_INFO,
    "edge_tracker": C.TOPIC_EDGE_STATUS,
    "vio_fallback": C.TOPIC_CAMERA_POSE_STATUS,
    "overlay_renderer": C.TOPIC_OVERLAY_COMPRESSED,
    "map_server": C.TOPIC_MAP_PLANAR,
}


@dataclass
class Kill:
    node: str
    t_kill: float  # monotonic [s]
    wall_kill: float  # time.time() [s]
    pid: int
    new_pid: int = 0
    t_started: float = 0.0  # when the launcher's new process was first seen
    t_recovered: float = 0.0  # first output of the new process

    @property
    def recovery_s(self) -> float:
        return self.t_recovered - self.t_kill if self.t_recovered else math.nan


@dataclass
class Probe:
    """What the bench's own ROS node saw (times are ``time.monotonic()``)."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    overlays: list[float] = field(default_factory=list)
    last_seen: dict[str, float] = field(default_factory=dict)  # node -> last output time
    outputs: dict[str, list[float]] = field(default_factory=dict)  # node -> output times (for recovery)
    data_outputs: dict[str, list[float]] = field(default_factory=dict)  # node -> times of its data topic only
    warm_ups: dict[str, list[tuple[float, float]]] = field(default_factory=dict)  # node -> (time, warm_up_ms)
    #: the renderer's first_map_overlay_s reports: (time, its process's age at its first overlay with the map [s])
    map_overlays: list[tuple[float, float]] = field(default_factory=list)
    recorder_received: list[tuple[float, int]] = field(default_factory=list)  # (time, received counter)

    def saw(self, node: str, data: bool = False) -> None:
        """An output of ``node``: its data topic (``data``) or its diagnostics."""
        now = time.monotonic()
        with self.lock:
            self.last_seen[node] = now
            self.outputs.setdefault(node, []).append(now)
            if data:
                self.data_outputs.setdefault(node, []).append(now)
            if node == "overlay_renderer":
                self.overlays.append(now)

    def output_after(self, node: str, t: float, data: bool = False) -> float:
        """The first output (``data``: on its data topic) of ``node`` at or after ``t``; 0.0 if none yet."""
        with self.lock:
            return next((x for x in (self.data_outputs if data else self.outputs).get(node, []) if x >= t), 0.0)

    def map_overlay_after(self, t: float) -> float:
        """The renderer's ``first_map_overlay_s`` first reported at or after ``t`` [s]; NaN if none."""
        with self.lock:
            return next((age for x, age in self.map_overlays if x >= t), math.nan)

    def warm_up_after(self, node: str, t: float) -> float:
        """The ``warm_up_ms`` the node's diagnostics first reported at or after ``t`` [ms]; NaN if none."""
        with self.lock:
            return next((ms for x, ms in self.warm_ups.get(node, []) if x >= t), math.nan)


#: the /proc/<pid>/status fields sampled [kB]: all resident pages, and their split into private memory (the heap,
#: where a leak grows), file pages (libraries, numba's cache) and shared memory (Fast DDS's segments)
MEM_FIELDS = ("VmRSS", "RssAnon", "RssFile", "RssShmem")


def read_mem_mb(pid: int, proc_dir: Path = Path("/proc")) -> dict[str, float]:
    """:data:`MEM_FIELDS` of process ``pid`` [MB] (empty when it is gone or a zombie: no ``VmRSS`` line)."""
    out: dict[str, float] = {}
    try:
        text = (proc_dir / str(pid) / "status").read_text()
    except OSError:
        return out
    for line in text.splitlines():
        key, _, rest = line.partition(":")
        if key in MEM_FIELDS:
            out[key] = float(rest.split()[0]) / 1024.0
    return out if "VmRSS" in out else {}


class _RssSeries:
    """Memory of every node process every ``period`` s: ``{name: {pid: [(t, {field: MB}), ...]}}``."""

    def __init__(self, launcher: Launcher, period: float = 2.0) -> None:
        self.launcher = launcher
        self.period = period
        self.series: dict[str, dict[int, list[tuple[float, dict[str, float]]]]] = {}
        self.standby_max: dict[str, dict[str, float]] = {}  # node -> the most memory its standby held [MB]
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.wait(self.period):
            for name, pid in self.launcher.pids().items():
                mem = read_mem_mb(pid)  # a killed process not yet reaped (a zombie) has no VmRSS: left out
                if mem.get("VmRSS", 0.0) > 0:
                    self.series.setdefault(name, {}).setdefault(pid, []).append((time.monotonic(), mem))
            for name, pid in self.launcher.standby_pids().items():
                peak = self.standby_max.setdefault(name, {})
                for key, mb in read_mem_mb(pid).items():
                    peak[key] = max(peak.get(key, 0.0), round(mb, 1))


MemSeries = dict[str, dict[int, list[tuple[float, dict[str, float]]]]]


def _fit_points(per_pid: dict[int, list[tuple[float, dict[str, float]]]], warmup_s: float) -> list[Any]:
    """The samples of the longest-lived process, from ``warmup_s`` after its first sample on."""
    best = max(per_pid.values(), key=lambda s: s[-1][0] - s[0][0] if s else 0.0)
    if not best:
        return []
    return [(t, m) for t, m in best if t - best[0][0] >= warmup_s]


def rss_slopes(series: MemSeries, warmup_s: float, key: str = "RssAnon") -> dict[str, float]:
    """Per node, the least-squares slope [MB/h] of memory ``key`` (:data:`MEM_FIELDS`) of its longest-lived
    process, samples from ``warmup_s`` after that process's first sample on (a node without 5 such samples
    is left out)."""
    out: dict[str, float] = {}
    for name, per_pid in series.items():
        pts = [(t, m[key]) for t, m in _fit_points(per_pid, warmup_s) if key in m]
        if len(pts) < 5 or pts[-1][0] - pts[0][0] <= 0:
            continue
        t = np.array([p[0] for p in pts])
        r = np.array([p[1] for p in pts])
        out[name] = float(np.polyfit((t - t[0]) / 3600.0, r, 1)[0])
    return out


def rss_per_process(
    series: MemSeries, warmup_s: float, t0: float, every_s: float = 30.0, key: str = "RssAnon"
) -> dict[str, list[dict[str, Any]]]:
    """Per node, each of its processes (incarnations) in start order: its pid, when it was first and last sampled
    [s after ``t0``], its least-squares slope of ``key`` from ``warmup_s`` after its first sample [MB/h] (None
    with fewer than 5 such samples) and ``key`` every ``every_s`` s of its life [MB] (what a step or a slope
    looks like)."""
    out: dict[str, list[dict[str, Any]]] = {}
    for name, per_pid in series.items():
        rows = []
        for pid, samples in sorted(per_pid.items(), key=lambda kv: kv[1][0][0] if kv[1] else 0.0):
            pts = [(t, m[key]) for t, m in samples if key in m]
            if not pts:
                continue
            fit = [(t, v) for t, v in pts if t - pts[0][0] >= warmup_s]
            slope = None
            if len(fit) >= 5 and fit[-1][0] > fit[0][0]:
                ft = np.array([p[0] for p in fit])
                slope = round(float(np.polyfit((ft - ft[0]) / 3600.0, [p[1] for p in fit], 1)[0]), 2)
            trace, next_t = [], pts[0][0]
            for t, v in pts:
                if t >= next_t:
                    trace.append(round(v, 1))
                    next_t += every_s
            rows.append(
                {
                    "pid": pid,
                    "start_s": round(pts[0][0] - t0, 1),
                    "end_s": round(pts[-1][0] - t0, 1),
                    "slope_mb_per_h": slope,
                    f"{key}_mb_every_{every_s:g}s": trace,
                }
            )
        out[name] = rows
    return out


def rss_spans(series: MemSeries, warmup_s: float) -> dict[str, dict[str, list[float]]]:
    """Per node and memory field, [MB at the first sample after ``warmup_s``, MB at the last sample, minutes
    between] of its longest-lived process (the samples :func:`rss_slopes` fits)."""
    out: dict[str, dict[str, list[float]]] = {}
    for name, per_pid in series.items():
        pts = _fit_points(per_pid, warmup_s)
        if pts:
            minutes = round((pts[-1][0] - pts[0][0]) / 60.0, 1)
            out[name] = {
                k: [round(pts[0][1][k], 1), round(pts[-1][1][k], 1), minutes]
                for k in MEM_FIELDS
                if k in pts[0][1] and k in pts[-1][1]
            }
    return out


def _saw(probe: Probe, name: str) -> Callable[[object], None]:
    """A subscription callback noting an output of node ``name``."""
    return lambda _msg: probe.saw(name, data=True)


def _probe_node(
    probe: Probe, nodes: list[str], rng: np.random.Generator
) -> tuple[Node, SingleThreadedExecutor, Callable[[], int]]:
    """The bench's rclpy node: subscriptions to every node's output and the malformed-burst publishers."""
    rclpy.init(args=[])
    node = rclpy.create_node("soak_probe")
    sensor, latched, reliable = to_qos(C.QOS_SENSOR), to_qos(C.QOS_LATCHED), to_qos(C.QOS_RELIABLE)
    types = {
        C.TOPIC_CAMERA_INFO: CameraInfo,
        C.TOPIC_EDGE_STATUS: DiagnosticArray,
        C.TOPIC_CAMERA_POSE_STATUS: DiagnosticArray,
        C.TOPIC_OVERLAY_COMPRESSED: CompressedImage,
        C.TOPIC_MAP_PLANAR: PointCloud2,
    }
    for name, topic in NODE_TOPICS.items():
        if name in nodes:
            qos = latched if topic == C.TOPIC_MAP_PLANAR else sensor
            node.create_subscription(types[topic], topic, _saw(probe, name), qos)

    def on_diag(msg: DiagnosticArray) -> None:
        for st in msg.status:
            name = st.name.lstrip("/").split("/")[-1]
            if name in nodes:
                probe.saw(name)
                warm = next((kv.value for kv in st.values if kv.key == "warm_up_ms"), None)
                if warm is not None:
                    with contextlib.suppress(ValueError), probe.lock:
                        probe.warm_ups.setdefault(name, []).append((time.monotonic(), float(warm)))
                shown = next((kv.value for kv in st.values if kv.key == "first_map_overlay_s"), None)
                if shown is not None and name == "overlay_renderer":
                    with contextlib.suppress(ValueError), probe.lock:
                        probe.map_overlays.append((time.monotonic(), float(shown)))
            if name == RECORDER:
                received = next((kv.value for kv in st.values if kv.key == "received"), None)
                if received is not None and received.isdigit():
                    with probe.lock:
                        probe.recorder_received.append((time.monotonic(), int(received)))

    node.create_subscription(DiagnosticArray, C.TOPIC_DIAGNOSTICS, on_diag, to_qos(C.QOS_RELIABLE))
    pubs = {
        "jpeg": node.create_publisher(CompressedImage, C.TOPIC_IMAGE_COMPRESSED, reliable),
        "mono": node.create_publisher(Image, C.TOPIC_IMAGE_MONO, reliable),
        "imu": node.create_publisher(Imu, C.TOPIC_IMU, reliable),
    }

    def burst(n: int = 10) -> int:
        sent = 0
        for _ in range(n):
            stamp = node.get_clock().now().to_msg()
            jpeg = CompressedImage(format="jpeg", data=rng.integers(0, 256, 2048, dtype=np.uint8).tobytes())
            jpeg.header.stamp = stamp
            huge = Image(height=100000, width=100000, encoding="mono8", step=100000, data=bytes(1024))
            huge.header.stamp = stamp
            empty = Image(height=0, width=0, encoding="mono8", step=0)
            empty.header.stamp = stamp
            imu = Imu()
            imu.header.stamp = stamp
            imu.linear_acceleration.x = imu.angular_velocity.z = math.nan
            imu.orientation.w = math.nan
            for key, msg in (("jpeg", jpeg), ("mono", huge), ("mono", empty), ("imu", imu)):
                pubs[key].publish(msg)
                sent += 1
        return sent

    ex = SingleThreadedExecutor()
    ex.add_node(node)
    return node, ex, burst


_STARTED = re.compile(r"^\[launch\] started (\S+) \(pid (\d+)\)")
_MARK = re.compile(
    r"^\[(\S+)\] "
    + re.escape(STARTUP_MARK)
    + r" (imports done|standby taken over|node ready|first diagnostics) ([0-9.]+) s after exec(?:, ([0-9.]+) s CPU)?"
)
#: start-up stage of a ``[startup]`` line -> its key in :func:`startup_stages` (age [s]; the CPU time is ``*_cpu_s``)
STAGES = {
    "imports done": "import_s",
    "standby taken over": "takeover_s",
    "node ready": "ready_s",
    "first diagnostics": "first_diag_s",
}


def startup_stages(log_lines: list[str]) -> dict[int, dict[str, float]]:
    """Per node process (pid), its start-up stages from the launcher's log (:data:`STAGES`: the process's age
    [s] at each, and its CPU time then as ``<key minus _s>_cpu_s``): each ``[NAME] [startup] STAGE X s after
    exec[, Y s CPU]`` line belongs to the last ``started NAME (pid N)``."""
    current: dict[str, int] = {}
    out: dict[int, dict[str, float]] = {}
    for line in log_lines:
        if m := _STARTED.match(line):
            current[m[1]] = int(m[2])
        elif (m := _MARK.match(line)) and m[1] in current:
            key = STAGES[m[2]]
            row = out.setdefault(current[m[1]], {})
            row[key] = float(m[3])
            if m[4] is not None:
                row[key[:-2] + "_cpu_s"] = float(m[4])
    return out


_TAKEN_OVER = re.compile(r"^\[launch\] started (\S+) \(pid (\d+)\) from its standby")


def taken_over(log_lines: list[str]) -> set[int]:
    """The pids of the node processes that were standbys taking over (the launcher's log)."""
    return {int(m[2]) for line in log_lines if (m := _TAKEN_OVER.match(line))}


def import_times(log_lines: list[str]) -> dict[int, float]:
    """Per node process (pid), how long its imports took [s] (the ``imports done`` stage of
    :func:`startup_stages`)."""
    return {pid: row["import_s"] for pid, row in startup_stages(log_lines).items() if "import_s" in row}


def _imports_per_node(log_lines: list[str], imports: dict[int, float]) -> dict[str, list[float]]:
    """Per node, the import times of its processes in start order [s] (:func:`import_times`)."""
    out: dict[str, list[float]] = {}
    for line in log_lines:
        if (m := _STARTED.match(line)) and int(m[2]) in imports:
            out.setdefault(m[1], []).append(imports[int(m[2])])
    return out


def _bag_dirs(session_bag: Path) -> list[Path]:
    """The recorder's bag and the ones its restarts opened (``<bag>_1``, ``<bag>_2``…), in order."""
    out = [session_bag] if session_bag.exists() else []
    n = 1
    while Path(f"{session_bag}_{n}").exists():
        out.append(Path(f"{session_bag}_{n}"))
        n += 1
    return out


def _bag_messages(bag: Path) -> tuple[int, int]:
    """Repair ``bag`` (originals kept) and return (messages it holds, first log time [ns])."""
    try:
        repair_bag(bag)
        reader = open_bag(bag)
    except BagError as exc:
        print(f"soak: {exc}", flush=True)
        return 0, 0
    return reader.message_count, reader.start_ns


def add_arguments(parser: argparse.ArgumentParser) -> None:
    benchutil.add_json_argument(parser)
    parser.add_argument("--minutes", type=float, default=30.0, help="soak time after the first overlay [min]")
    parser.add_argument("--bag", default=str(BAGS / "look_away"), help="recording replayed in a loop")
    parser.add_argument("--kill-every", type=float, default=180.0, metavar="S", help="SIGKILL a node every S s")
    parser.add_argument(
        "--first-kill", type=float, default=None, metavar="S", help="the first node kill S s in (default: --kill-every)"
    )
    parser.add_argument(
        "--victims",
        default="",
        metavar="NODES",
        help="comma-separated nodes the kills choose from (default: every node but the recorder, killed once anyway)",
    )
    parser.add_argument(
        "--first-victim",
        default="",
        metavar="NODE",
        help="the first kill's node (default: drawn like the others), e.g. overlay_renderer to watch a restarted"
        " renderer's memory for the rest of the run with --victims leaving it out",
    )
    parser.add_argument("--burst-every", type=float, default=60.0, metavar="S", help="malformed burst every S s")
    parser.add_argument("--backoff", type=float, default=0.5, help="the launcher's first restart back-off [s]")
    parser.add_argument("--seed", type=int, default=0, help="seed of the node choice and the malformed bytes")
    parser.add_argument("--recovery-timeout", type=float, default=60.0, help="a killed node not back by then [s]")
    parser.add_argument(
        "--rss-warmup", type=float, default=120.0, help="RSS samples of a process's first S seconds are left out [s]"
    )
    parser.add_argument("--prepared", default=None, help="prepared site directory (default: runs/demo/prepared)")
    parser.add_argument("--domain", type=int, default=79)
    parser.add_argument("--start-timeout", type=float, default=180.0, help="wait this long for the first overlay")
    parser.add_argument("--keep", action="store_true", help="keep the work directory (bags, graph, launch log)")
    parser.add_argument(
        "--standby",
        default="",
        metavar="NODES",
        help="comma-separated nodes that keep a pre-started standby (docs/startup.md), e.g. overlay_renderer",
    )


def soak_graph(
    bag: Path, prepared: Path, session_bag: Path, domain: int, backoff: float, standby: Collection[str] = ()
) -> dict[str, Any]:
    """:func:`rockar_tools.demo.build_graph` with the player looping and every node (recorder included)
    restarted on failure: many restarts allowed, first back-off ``backoff`` s; the nodes named in ``standby``
    keep a pre-started standby (the launcher's ``standby: true``)."""
    graph = build_graph(bag, prepared, session_bag, domain, 1.0)
    graph["restart"] = {"policy": "on-failure", "max_restarts": 100, "window_s": 60, "backoff_s": backoff}
    names = {n["name"] for n in graph["nodes"]}
    unknown = sorted(set(standby) - names)
    if unknown:
        raise ValueError(f"--standby {','.join(unknown)}: no such node in the soak graph; nodes: {sorted(names)}")
    for node in graph["nodes"]:
        node.pop("restart", None)
        if node["name"] in standby:
            node["standby"] = True
        if node["name"] == "bag_player":
            node["parameters"]["loop"] = True
            node["required"] = False
    return graph


def _chunk_interval_s() -> float:
    from rockar_tools.demo import REPO

    cfg = yaml.safe_load((REPO / "ros_ws/src/rock_tracking/config/bag_recorder.yaml").read_text())
    return float(cfg["bag_recorder"]["ros__parameters"]["chunk_interval_s"])


@dataclass
class _SoakRun:
    """What the kill loop leaves for the results: its kills, bursts and time span (monotonic [s])."""

    kills: list[Kill] = field(default_factory=list)
    sent: int = 0
    recorder_kill: Kill | None = None
    t_start: float = 0.0
    t_end: float = 0.0


def _kill_events(
    t_start: float, t_end: float, kill_every: float, first_kill: float | None = None
) -> list[tuple[float, str]]:
    """Times of the node kills (the first ``first_kill`` s after the start, default ``kill_every``, then every
    ``kill_every`` s, none in the last 20 s) and the recorder's, half-way."""
    first = kill_every if first_kill is None else first_kill
    span = t_end - t_start - 20
    schedule = [t_start + first + k * kill_every for k in range(10**6) if first + k * kill_every < span]
    t_rec = t_start + 0.5 * (t_end - t_start)
    if any(abs(t - t_rec) < 15 for t in schedule):
        t_rec += min(0.5 * kill_every, 15.0)
    return sorted([(t, "node") for t in schedule] + [(t_rec, "recorder")])


def _kill(launcher: Launcher, victim: str, t_start: float) -> Kill | None:
    """SIGKILL the running process of ``victim`` (None if it has none right now)."""
    pid = launcher.pids().get(victim)
    if pid is None:
        return None
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        return None
    print(f"soak: {time.monotonic() - t_start:7.1f} s  SIGKILL {victim} (pid {pid})", flush=True)
    return Kill(victim, time.monotonic(), time.time(), pid)


def _check_recovery(pending: list[Kill], launcher: Launcher, probe: Probe, timeout_s: float) -> None:
    """Note the new process and first output of each pending kill; drop those back or past ``timeout_s``."""
    for k in list(pending):
        if not k.new_pid:
            new = launcher.pids().get(k.node)
            if new is not None and new != k.pid:
                k.new_pid, k.t_started = new, time.monotonic()
        if k.new_pid:
            t = probe.output_after(k.node, k.t_started)
            if t:
                k.t_recovered = t
                pending.remove(k)
                print(f"soak: {k.node} back after {k.recovery_s:.2f} s", flush=True)
        if k in pending and time.monotonic() - k.t_kill > timeout_s:
            pending.remove(k)
            print(f"soak: {k.node} not back after {timeout_s:.0f} s", flush=True)


def _kill_loop(
    args: argparse.Namespace,
    launcher: Launcher,
    probe: Probe,
    burst: Callable[[], int],
    victims: list[str],
    rng: np.random.Generator,
) -> _SoakRun:
    """Run the soak: kills on schedule, malformed bursts, recovery watched, until ``--minutes`` are over."""
    out = _SoakRun(t_start=time.monotonic())
    out.t_end = out.t_start + 60.0 * args.minutes
    events = _kill_events(out.t_start, out.t_end, args.kill_every, args.first_kill)
    next_burst = out.t_start + args.burst_every
    pending: list[Kill] = []
    first = args.first_victim or None
    while time.monotonic() < out.t_end:
        now = time.monotonic()
        if events and now >= events[0][0]:
            _, kind = events.pop(0)
            victim = RECORDER if kind == "recorder" else first or str(rng.choice(victims))
            first = None if kind == "node" else first
            k = _kill(launcher, victim, out.t_start)
            if k is not None:
                out.kills.append(k)
                pending.append(k)
                out.recorder_kill = k if victim == RECORDER else out.recorder_kill
        if now >= next_burst:
            out.sent += burst()
            next_burst += args.burst_every
        _check_recovery(pending, launcher, probe, args.recovery_timeout)
        time.sleep(0.05)
    out.t_end = time.monotonic()
    return out


def recorded_loss(
    received: list[tuple[float, int]], counts: list[tuple[int, int]], recorder_kill: Kill | None, chunk_s: float
) -> tuple[int, int, float]:
    """(``recorded_lost``, ``recorded_lost_open_chunk``, ``recorder_gap_s``) from the recorder's reports.

    Args:
        received: (monotonic time [s], ``received`` counter) of every recorder diagnostics report.
        counts: (messages held, first log time [ns]) of each bag of the run, in order.
        recorder_kill: the recorder's kill, if there was one.
        chunk_s: the recorder's chunk interval [s].
    """
    lost = lost_open = 0
    gap = math.nan
    if recorder_kill is not None and counts:
        before = [n for t, n in received if t <= recorder_kill.t_kill - chunk_s - 0.5]
        last = [n for t, n in received if t <= recorder_kill.t_kill]
        lost += max(0, (max(before) if before else 0) - counts[0][0])
        lost_open += max(0, (max(last) if last else 0) - counts[0][0])
        after = [n for t, n in received if t > recorder_kill.t_kill]
        held_after = sum(c for c, _ in counts[1:])
        lost += max(0, (after[-1] if after else 0) - held_after)
        lost_open += max(0, (after[-1] if after else 0) - held_after)
        if len(counts) > 1 and counts[1][1]:
            gap = counts[1][1] / 1e9 - recorder_kill.wall_kill
    elif counts:
        final = received[-1][1] if received else 0
        lost = lost_open = max(0, final - sum(c for c, _ in counts))
    return int(lost), int(lost_open), gap


def _kill_entry(
    k: Kill, t_start: float, probe: Probe, stages: dict[int, dict[str, float]], standby_pids: set[int]
) -> dict[str, Any]:
    """One row of ``kill_log``: the times of a kill's recovery [s] (None when it did not happen)."""
    t_data = probe.output_after(k.node, k.t_started, data=True) if k.t_started else 0.0
    warm = probe.warm_up_after(k.node, k.t_started) if k.t_started else math.nan
    st = stages.get(k.new_pid, {})
    return {
        "node": k.node,
        "at_s": round(k.t_kill - t_start, 1),
        # kill -> the launcher's new process seen; its imports (exec -> the node's module imported);
        # kill -> that process's first output (data topic or diagnostics); kill -> its first data message
        "restart_s": round(k.t_started - k.t_kill, 2) if k.t_started else None,
        "import_s": st.get("import_s"),
        "warm_up_s": round(warm / 1e3, 2) if math.isfinite(warm) else None,
        "recovery_s": round(k.recovery_s, 2),
        "data_recovery_s": round(t_data - k.t_kill, 2) if t_data else None,
        # the new process's age [s] when its constructor had returned / its first diagnostics went out, and its
        # CPU time [s] at its imports' end and when ready (the CPU time does not stretch with the machine's load)
        "ready_s": st.get("ready_s"),
        "takeover_s": st.get("takeover_s"),  # a standby's age when it took over (its ready_s counts from before)
        "first_diag_s": st.get("first_diag_s"),
        "import_cpu_s": st.get("import_cpu_s"),
        "ready_cpu_s": st.get("ready_cpu_s"),
        "from_standby": k.new_pid in standby_pids,
        # the renderer: its new process's age when its first overlay with a map layer went out (the first frames of
        # a restart are shown plain until the layers are indexed; they count as overlays above)
        "first_map_overlay_s": (
            _finite_or_none(probe.map_overlay_after(k.t_started))
            if k.node == "overlay_renderer" and k.t_started
            else None
        ),
    }


def _finite_or_none(x: float) -> float | None:
    return round(x, 2) if math.isfinite(x) else None


def _results(
    args: argparse.Namespace, soak: _SoakRun, probe: Probe, rss: _RssSeries, session_bag: Path, log_lines: list[str]
) -> dict[str, object]:
    """The bench's keys (module docstring) from what the run saw."""
    stages = startup_stages(log_lines)
    imports = {pid: row["import_s"] for pid, row in stages.items() if "import_s" in row}
    chunk_s = _chunk_interval_s()
    bags = _bag_dirs(session_bag)
    counts = [_bag_messages(b) for b in bags]
    lost, lost_open, gap = recorded_loss(list(probe.recorder_received), counts, soak.recorder_kill, chunk_s)
    t_start, t_end, kills = soak.t_start, soak.t_end, soak.kills
    ovl = [t for t in probe.overlays if t >= t_start] or [t_start]
    gaps = np.diff([*ovl, t_end]) if probe.overlays else np.array([t_end - t_start])
    slopes = rss_slopes(rss.series, args.rss_warmup)  # private memory (RssAnon)
    per_field = {k: rss_slopes(rss.series, args.rss_warmup, k) for k in MEM_FIELDS}
    recovered = [k for k in kills if k.t_recovered]
    return {
        "soak_minutes": (t_end - t_start) / 60.0,
        "kills": len(kills),
        "recovered": len(recovered),
        "recovery_s_max": max((k.recovery_s for k in recovered), default=math.nan)
        if len(recovered) == len(kills)
        else math.inf,
        "overlay_gap_max_s": float(gaps.max()) if gaps.size else math.nan,
        "rss_growth_mb_per_h": max(slopes.values()) if slopes else math.nan,
        # the same over all resident pages (VmRSS: also the Fast DDS segments' and libraries' pages as they are
        # first touched, which stop at the segments' and files' sizes)
        "rss_total_growth_mb_per_h": max(per_field["VmRSS"].values()) if per_field["VmRSS"] else math.nan,
        "recorded_lost": lost,
        "recorder_gap_s": gap,
        "recorded_lost_open_chunk": lost_open,
        "kill_log": [_kill_entry(k, t_start, probe, stages, taken_over(log_lines)) for k in kills],
        # per node, every process's imports [s] (the first start and each restart)
        "import_s_per_node": _imports_per_node(log_lines, imports),
        "rss_growth_mb_per_h_per_node": slopes,
        # per memory field (MEM_FIELDS) and node, the slope [MB/h]
        "mem_growth_mb_per_h_per_field": per_field,
        # per node and field, its longest-lived process: MB when the slope's samples start (after the warm-up),
        # MB at the end, minutes between
        "rss_mb_span_per_node": rss_spans(rss.series, args.rss_warmup),
        # per node, every process (each restart is a new one): its life, its own RssAnon slope after --rss-warmup,
        # and its RssAnon every 30 s (a warm-up step and a slope look different here)
        "rss_per_process": rss_per_process(rss.series, args.rss_warmup, t_start),
        "rss_fit": f"per node: least squares over its longest-lived process, from {args.rss_warmup:g} s after that"
        " process's first sample (never across a restart); rss_per_process fits every process the same way",
        "malformed_sent": soak.sent,
        "bags": [{"path": b.name, "messages": c} for b, (c, _) in zip(bags, counts, strict=True)],
        "overlay_frames": len(probe.overlays),
        "first_restart_backoff_s": args.backoff,
        # the nodes with a standby, and the most memory each standby process held (MEM_FIELDS [MB]): what the
        # standby costs on top of the graph
        "standby_nodes": [n for n in args.standby.split(",") if n],
        "standby_mem_mb": rss.standby_max,
        "chunk_interval_s": chunk_s,
        "seed": args.seed,
        "kill_victims": args.victims or "every node but the recorder",
        "first_kill_s": args.first_kill if args.first_kill is not None else args.kill_every,
        "first_victim": args.first_victim or "drawn",
        "bag": str(args.bag),
        "machine": "2 cores shared with other jobs running at the same time",
    }


def run(args: argparse.Namespace) -> int:
    """Prepare the site, run the soak graph with kills and bursts, and report the keys."""
    if not (math.isfinite(args.minutes) and args.minutes > 0):
        print(f"rockar bench soak: --minutes {args.minutes} must be a positive number", flush=True)
        return 2
    prepared = Path(args.prepared) if args.prepared else REPO / "runs" / "demo" / "prepared"
    cfg, base = load_prepare_config(None)
    run_chain(cfg, base, prepared, log=lambda s: None)
    rng = np.random.default_rng(args.seed)
    work = Path(tempfile.mkdtemp(prefix="rockar_bench_soak_"))
    session_bag = work / "session_bag"
    standby = [n for n in args.standby.split(",") if n]
    try:
        graph = soak_graph(Path(args.bag).resolve(), prepared, session_bag, args.domain, args.backoff, standby)
    except ValueError as exc:
        print(f"rockar bench soak: {exc}", flush=True)
        return 2
    asked = {n for n in args.victims.split(",") if n} | ({args.first_victim} if args.first_victim else set())
    unknown = sorted(asked - {n["name"] for n in graph["nodes"]})
    if unknown:
        print(f"rockar bench soak: --victims / --first-victim {','.join(unknown)}: no such node in the soak graph")
        return 2
    graph_file = work / "graph.yaml"
    graph_file.write_text(yaml.safe_dump(graph))
    os.environ["ROS_DOMAIN_ID"] = str(args.domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    names = [n["name"] for n in graph["nodes"]]
    probe = Probe()
    node, ex, burst = _probe_node(probe, names, rng)
    spin = threading.Thread(target=ex.spin, daemon=True)
    spin.start()
    log = (work / "launch.log").open("w")
    launcher = Launcher(load_graph(graph_file), out=log)
    rss = _RssSeries(launcher)
    threads = [threading.Thread(target=launcher.run, daemon=True), threading.Thread(target=rss.run, daemon=True)]
    for th in threads:
        th.start()
    print(f"soak: {args.minutes:g} min of {args.bag} through {names} (logs: {work / 'launch.log'})", flush=True)
    deadline = time.monotonic() + args.start_timeout
    while not probe.overlays and time.monotonic() < deadline:
        time.sleep(0.2)
    victims = [n for n in args.victims.split(",") if n] or [n for n in names if n != RECORDER]
    if probe.overlays:
        soak = _kill_loop(args, launcher, probe, burst, victims, rng)
    else:
        print(f"soak: no overlay within {args.start_timeout:.0f} s; see {work / 'launch.log'}", flush=True)
        soak = _SoakRun(t_start=time.monotonic())
        soak.t_end = soak.t_start
    rss.stop.set()
    launcher.request_stop()
    threads[0].join(timeout=90)
    log.close()
    ex.shutdown()
    node.destroy_node()
    try_shutdown()
    log_lines = (work / "launch.log").read_text(errors="replace").splitlines()
    benchutil.report(_results(args, soak, probe, rss, session_bag, log_lines), args.json, "rockar bench soak", AIMS)
    if args.keep:
        print(f"work directory kept: {work}", flush=True)
    else:
        shutil.rmtree(work, ignore_errors=True)
    return 0
