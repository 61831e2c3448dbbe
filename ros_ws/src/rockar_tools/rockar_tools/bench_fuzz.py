"""``rockar bench fuzz``: malformed messages over DDS into every node that subscribes (issue 25).

Each node that takes input — ``overlay_renderer``, ``edge_tracker``, ``vio_fallback``, ``bag_recorder``,
``topic_monitor`` — runs as its own process (its own ROS domain, localhost discovery).  A publisher for
every topic it subscribes to sends ``--messages`` malformed messages, round-robin over those topics, as raw
CDR bytes (``publisher.publish(bytes)``): images whose header lies about the size (0x0, 100000x100000 with
1 KB of data), CameraInfo claiming 100000 px, NaN / inf poses and IMU samples, clouds claiming 50 M points,
odd markers, garbage pose statuses — each sent as it is, cut short, with flipped bytes, or replaced by
random bytes (seeded).  Then good input, until each node produces its output again.

Per node (``nodes``): ``rss_before_mb`` (up and warm: after its first good output), ``rss_after_mb``
(after the burst and the good input), ``rss_growth_mb``, ``alive``, ``good_after``, ``sent``.  Overall:
``messages_per_node``, ``crashed`` (nodes that died), ``good_after_all``, ``rss_growth_mb_max``.
Aims: ``crashed`` 0, ``good_after_all`` true, ``rss_growth_mb_max`` < 50 (over 10 000 messages a node).

The template, camera and frames the edge tracker is fed are the seeded block scene of
:mod:`rock_sim.tracker_scene` (:func:`write_block_template`, :func:`block_frames`).
"""

from __future__ import annotations

import argparse
import array
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, PoseWithCovarianceStamped
from numpy.typing import NDArray
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.serialization import serialize_message
from rclpy.utilities import try_shutdown
from sensor_msgs.msg import CameraInfo, Image, Imu, PointCloud2, PointField
from visualization_msgs.msg import Marker

from rock_geometry.camera import PinholeCamera
from rock_geometry.template import camera_dict, from_segments, save_template
from rock_msgs_py import contract as C
from rock_msgs_py import rosenv
from rock_msgs_py.camera_msgs import camera_to_info
from rock_msgs_py.image import array_to_cdr
from rock_msgs_py.node_base import to_qos
from rock_msgs_py.pose_msgs import ns_to_stamp, stamp_to_ns
from rock_sim.tracker_scene import BlockRenderer, BlockScene, block_scene
from rockar_tools import benchutil

AIMS = {"crashed": "= 0", "good_after_all": "true", "rss_growth_mb_max": "< 50 (10 000 messages a node)"}
T0 = 1_700_000_000_000_000_000  # first stamp [ns]
PERIOD = 33_333_333  # [ns]


# --- the scene the tracker and the VIO are fed -----------------------------------------------------------
def small_camera(width: int = 160, height: int = 120) -> PinholeCamera:
    """A distortion-free pinhole camera, intrinsics in pixels (fx = fy = 0.95 * width)."""
    from rock_geometry.camera import PinholeCamera

    f = 0.95 * width  # ~55° horizontal field of view
    K = np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])
    return PinholeCamera(width, height, K)


def write_block_template(path: Path, camera: PinholeCamera, seed: int = 0) -> tuple[BlockScene, Path]:
    """The block scene of ``seed`` and its edge template (template.json, format_version 1) at ``path``."""
    sc = block_scene(seed)
    t = from_segments(
        sc.segments,
        sc.face_normals,
        kind="PRO_SP",
        plane_ids=sc.edge_block,
        T_slope_camera_init=sc.T_slope_camera_init,
        camera=camera_dict(camera.K, camera.width, camera.height, camera.D),
        patches={"vertices": sc.vertices, "faces": sc.faces},
    )
    return sc, save_template(t, path)


def block_frames(scene: BlockScene, camera: PinholeCamera, n: int = 3, seed: int = 0) -> list[NDArray[np.uint8]]:
    """``n`` grey (H, W) uint8 renderings of ``scene`` at its initial pose (seeded noise)."""
    ren = BlockRenderer(scene)
    rng = np.random.default_rng(seed)
    return [ren.render(camera, scene.T_slope_camera_init, rng=rng) for _ in range(n)]


# --- malformed messages ------------------------------------------------------------------------------------
def _cdr(msg: Any) -> bytes:
    return bytes(serialize_message(msg))


def _stamp(msg: Any, ns: int) -> Any:
    msg.header.stamp = ns_to_stamp(ns)
    return msg


def _hostile(kind: str, rng: np.random.Generator, stamp: int) -> Any:
    """A message of ``kind`` that deserialises but lies (size, values, layout)."""
    bad = [math.nan, math.inf, -math.inf, 1e300, 0.0]
    if kind == "image":
        w, h, n = [(0, 0, 0), (100_000, 100_000, 1000), (0, 5, 0), (64, 48, 10), (2**31 - 1, 2, 64)][rng.integers(5)]
        enc = ["rgb8", "mono8", "yuv422", "32FC1", ""][rng.integers(5)]
        msg = Image(width=w, height=h, encoding=enc, step=int(rng.integers(0, 400)), is_bigendian=int(rng.integers(2)))
        msg.data = array.array("B", bytes(n))
        return _stamp(msg, stamp)
    if kind == "camera_info":
        msg = CameraInfo(width=int(rng.choice([0, 100_000, 2**32 - 1, 160])), height=int(rng.choice([0, 100_000, 120])))
        msg.k = [float(rng.choice(bad + [100.0])) for _ in range(9)]
        return _stamp(msg, stamp)
    if kind == "pose":
        m = PoseWithCovarianceStamped()
        p = m.pose.pose
        p.position.x, p.position.y, p.position.z = (float(rng.choice(bad)) for _ in range(3))
        p.orientation.w = float(rng.choice(bad))
        m.header.frame_id = str(rng.choice(["slope", "odom", ""]))
        return _stamp(m, stamp)
    if kind == "diagnostics":
        values = [
            KeyValue(
                key=str(rng.choice(["state", "source", "inlier_ratio", ""])),
                value=str(rng.choice(["TRACKING", "NONE", "nan", "x", ""])),
            )
            for _ in range(int(rng.integers(0, 3)))
        ]
        return _stamp(DiagnosticArray(status=[DiagnosticStatus(name="x", values=values)]), stamp)
    if kind == "cloud":
        msg = PointCloud2(height=1, width=int(rng.choice([50_000_000, 0, 3])), point_step=16, row_step=16 * 3)
        msg.fields = [
            PointField(name=k, offset=int(rng.integers(0, 40)), datatype=int(rng.integers(0, 9)), count=1)
            for k in ("x", "y", "z", "susceptibility")
        ]
        msg.data = array.array("B", bytes(int(rng.integers(0, 64))))
        msg.header.frame_id = "slope"
        return msg
    if kind == "marker":
        m = Marker(type=int(rng.choice([Marker.LINE_LIST, Marker.SPHERE, 77])))
        m.points = [Point(x=float(rng.choice(bad)), y=0.0, z=1.0) for _ in range(int(rng.integers(0, 5)))]
        m.header.frame_id = "slope"
        return m
    if kind == "imu":
        m = Imu()
        m.angular_velocity.x = float(rng.choice(bad))
        m.linear_acceleration.z = float(rng.choice(bad))
        return _stamp(m, stamp - int(rng.integers(0, 10**11)))
    raise ValueError(f"no malformed {kind!r}")


def malformed_cdr(kind: str, rng: np.random.Generator, stamp: int = T0) -> bytes:
    """Raw CDR bytes for a subscription of message ``kind``: a lying message as it is, cut short, with flipped
    bytes, or random bytes."""
    data = _cdr(_hostile(kind, rng, stamp))
    how = rng.integers(4)
    if how == 1:
        return data[: int(rng.integers(0, len(data)))]
    if how == 2:
        b = bytearray(data)
        for pos in rng.integers(0, len(b), int(rng.integers(1, 8))):
            b[pos] = int(rng.integers(256))
        return bytes(b)
    if how == 3:
        return rng.integers(0, 256, int(rng.integers(0, 200)), dtype=np.uint8).tobytes()
    return data


# --- the nodes under test --------------------------------------------------------------------------------------
@dataclass
class Target:
    """One node: its command, the topics (and message kinds) it subscribes to, and how to see it work."""

    name: str
    module: str
    params: dict[str, Any]
    inputs: dict[str, tuple[Any, str, Any]]  # topic -> (msg class, kind, qos)
    proc: subprocess.Popen[bytes] | None = None
    sent: int = 0
    rss_before_mb: float = math.nan
    rss_after_mb: float = math.nan
    good_after: bool = False
    outputs: list[Any] = field(default_factory=list)


def rss_mb(pid: int | str = "self") -> float:
    """Resident memory of process ``pid`` (default: this one) [MB] (``/proc/PID/status``); NaN once it ended."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return math.nan


def _command(module: str, params: dict[str, Any]) -> list[str]:
    cmd = [sys.executable, "-m", module, "--ros-args"]
    for k, v in params.items():
        text = (
            ("true" if v else "false")
            if isinstance(v, bool)
            else "[" + ", ".join(f'"{x}"' for x in v) + "]"
            if isinstance(v, list)
            else str(v)
        )
        cmd += ["-p", f"{k}:={text}"]
    return cmd


class FuzzRun:
    """The nodes, a probe node in this process that publishes to them and listens to their outputs."""

    def __init__(self, workdir: Path, env: dict[str, str], nodes: list[str], seed: int = 0) -> None:
        self.env = env
        self.rng = np.random.default_rng(seed)
        self.cam = small_camera()
        scene, tpl = write_block_template(workdir / "template" / "template.json", self.cam)
        self.frames = block_frames(scene, self.cam, 2)
        sensor, reliable, latched = to_qos(C.QOS_SENSOR), to_qos(C.QOS_RELIABLE), to_qos(C.QOS_LATCHED)
        imu_qos = to_qos(C.QOS_IMU)
        cam_in = {C.TOPIC_IMAGE: (Image, "image", sensor), C.TOPIC_CAMERA_INFO: (CameraInfo, "camera_info", sensor)}
        all_targets = [
            Target(
                "overlay_renderer",
                "rock_tracking.nodes.overlay_renderer",
                {"max_wait_s": 0.2, "publish_compressed": False, "layer_wait_s": 0.0},
                {
                    **cam_in,
                    C.TOPIC_CAMERA_POSE: (PoseWithCovarianceStamped, "pose", reliable),
                    C.TOPIC_CAMERA_POSE_STATUS: (DiagnosticArray, "diagnostics", reliable),
                    C.TOPIC_MAP_PLANAR: (PointCloud2, "cloud", latched),
                    C.TOPIC_TEMPLATE_EDGES: (Marker, "marker", latched),
                },
            ),
            Target(
                "edge_tracker",
                "rock_tracking.nodes.edge_tracker",
                {"template_path": str(tpl), "debug_image": False},
                {**cam_in, C.TOPIC_PREDICTED_POSE: (PoseWithCovarianceStamped, "pose", reliable)},
            ),
            Target(
                "vio_fallback",
                "rock_tracking.nodes.vio_fallback",
                {"edge_wait_s": 0.01},
                {
                    **cam_in,
                    C.TOPIC_IMU: (Imu, "imu", imu_qos),
                    C.TOPIC_EDGE_POSE: (PoseWithCovarianceStamped, "pose", reliable),
                    C.TOPIC_EDGE_STATUS: (DiagnosticArray, "diagnostics", reliable),
                },
            ),
            Target(
                "bag_recorder",
                "rock_tracking.nodes.recorder",
                {"output": str(workdir / "bag"), "topics": ["/fuzz/raw"]},
                {"/fuzz/raw": (Image, "image", reliable)},
            ),
            Target(
                "topic_monitor",
                "rock_tracking.nodes.topic_monitor",
                {"topics": ["/fuzz/raw_mon"]},
                {"/fuzz/raw_mon": (Image, "image", reliable)},
            ),
        ]
        self.targets = [t for t in all_targets if t.name in nodes]
        self.context = Context()
        rclpy.init(context=self.context, domain_id=int(env["ROS_DOMAIN_ID"]))
        self.node = rclpy.create_node(f"fuzz_probe_{os.getpid()}", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.pubs: dict[str, Any] = {}
        for t in self.targets:
            for topic, (cls, _, qos) in t.inputs.items():
                if topic not in self.pubs:
                    self.pubs[topic] = self.node.create_publisher(cls, topic, qos)
        self.seen: dict[str, set[int]] = {"overlay": set(), "edge": set(), "vio": set()}
        self.diags: dict[str, dict[str, str]] = {}

        def stamps(key: str, status: str = "") -> Callable[[Any], None]:
            """Record the stamps of ``key``'s output; a status topic is also fuzzed here (it is another node's
            input), so only statuses named ``*status`` (the node's own) count."""

            def cb(m: Any) -> None:
                if not status or any(st.name.endswith(status) for st in m.status):
                    self.seen[key].add(stamp_to_ns(m.header.stamp))

            return cb

        self.node.create_subscription(Image, C.TOPIC_OVERLAY, stamps("overlay"), sensor)
        self.node.create_subscription(
            DiagnosticArray, C.TOPIC_EDGE_STATUS, stamps("edge", "edge_tracker/tracking"), reliable
        )
        self.node.create_subscription(
            DiagnosticArray, C.TOPIC_CAMERA_POSE_STATUS, stamps("vio", "vio_fallback/pose"), reliable
        )
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 50)
        self.stamp = T0

    def _on_diag(self, arr: DiagnosticArray) -> None:
        for st in arr.status:
            self.diags[st.name.rsplit("/", 1)[-1]] = {kv.key: kv.value for kv in st.values}

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.02, max(0.0, end - time.monotonic())))

    def wait(self, cond: Callable[[], bool], timeout: float, work: Callable[[], object] | None = None) -> bool:
        """Spin (calling ``work`` every 0.15 s) until ``cond()``; False after ``timeout`` [s] or when a node died."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if work is not None:
                work()
            self.spin(0.15)
            if cond():
                return True
            if any(t.proc is not None and t.proc.poll() is not None for t in self.targets):
                return False
        return False

    # --- good input and its evidence -------------------------------------------------------------------------
    def good_input(self) -> int:
        """One good camera frame (+ camera_info, IMU, edge status) on every input topic; its stamp."""
        self.stamp += PERIOD
        s = self.stamp
        frame = self.frames[(s // PERIOD) % 2]
        for k in range(4 if C.TOPIC_IMU in self.pubs else 0):
            imu = Imu()
            imu.header.stamp = ns_to_stamp(s - PERIOD + k * PERIOD // 4)
            imu.linear_acceleration.z = 9.81
            self.pubs[C.TOPIC_IMU].publish(imu)
        if C.TOPIC_CAMERA_INFO in self.pubs:
            self.pubs[C.TOPIC_CAMERA_INFO].publish(camera_to_info(self.cam, s, C.FRAME_CAMERA))
            self.pubs[C.TOPIC_IMAGE].publish(array_to_cdr(frame, "mono8", stamp=s, frame_id=C.FRAME_CAMERA))
        if C.TOPIC_EDGE_STATUS in self.pubs:
            arr = DiagnosticArray(status=[DiagnosticStatus(name="t", values=[KeyValue(key="state", value="LOST")])])
            arr.header.stamp = ns_to_stamp(s)
            self.pubs[C.TOPIC_EDGE_STATUS].publish(arr)
        for raw in ("/fuzz/raw", "/fuzz/raw_mon"):
            if raw in self.pubs:
                self.pubs[raw].publish(array_to_cdr(frame, "mono8", stamp=s, frame_id=C.FRAME_CAMERA))
        return s

    def _progress(self, t: Target) -> int:
        """A number that grows when node ``t`` processed good input."""
        key = {"overlay_renderer": "overlay", "edge_tracker": "edge", "vio_fallback": "vio"}.get(t.name)
        if key is not None:
            return len(self.seen[key])
        d = self.diags.get(t.name, {})
        try:
            return int(d.get("received" if t.name == "bag_recorder" else "/fuzz/raw_mon.count", "0"))
        except ValueError:
            return 0

    def wait_good(self, timeout: float) -> dict[str, bool]:
        """Good input until every node shows progress beyond what it had; per node whether it did."""
        start = {t.name: self._progress(t) for t in self.targets}
        done = lambda: all(self._progress(t) > start[t.name] for t in self.targets)  # noqa: E731
        self.wait(done, timeout, work=self.good_input)
        return {t.name: self._progress(t) > start[t.name] for t in self.targets}

    # --- the run ---------------------------------------------------------------------------------------------------
    def start(self, timeout: float = 90.0) -> None:
        for t in self.targets:
            t.proc = subprocess.Popen(
                _command(t.module, t.params), env=self.env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
            )
        topics = [topic for t in self.targets for topic in t.inputs]
        self.wait(lambda: all(self.pubs[x].get_subscription_count() > 0 for x in topics), timeout)
        self.wait_good(timeout)  # up and warm
        self.spin(1.0)
        for t in self.targets:
            t.rss_before_mb = rss_mb(t.proc.pid) if t.proc is not None else math.nan

    def burst(self, messages: int, rate_hz: float = 2000.0) -> None:
        """``messages`` malformed messages to each node, round-robin over its topics, at ``rate_hz`` overall."""
        plan = [(t, topic, kind) for t in self.targets for topic, (_, kind, _) in t.inputs.items()]
        per_node = {t.name: len(t.inputs) for t in self.targets}
        total = sum(messages for _ in self.targets)
        t0 = time.monotonic()
        for i in range(total):
            t, topic, kind = plan[i % len(plan)]
            if t.sent >= messages:
                continue
            self.pubs[topic].publish(malformed_cdr(kind, self.rng, self.stamp + int(self.rng.integers(0, 10**9))))
            t.sent += 1
            if i % 50 == 0:
                self.executor.spin_once(timeout_sec=0.0)
                lag = t0 + i / rate_hz - time.monotonic()
                if lag > 0:
                    time.sleep(lag)
        while any(t.sent < messages for t in self.targets):  # nodes with fewer topics got fewer turns
            for t in self.targets:
                if t.sent < messages:
                    topic = list(t.inputs)[t.sent % per_node[t.name]]
                    self.pubs[topic].publish(malformed_cdr(t.inputs[topic][1], self.rng, self.stamp))
                    t.sent += 1
            self.executor.spin_once(timeout_sec=0.0)

    def finish(self, timeout: float = 60.0) -> dict[str, Any]:
        good = self.wait_good(timeout)
        self.spin(1.5)  # the allocator settles; a diagnostics report
        nodes = {}
        for t in self.targets:
            alive = t.proc is not None and t.proc.poll() is None
            t.rss_after_mb = rss_mb(t.proc.pid) if alive and t.proc is not None else math.nan
            nodes[t.name] = {
                "sent": t.sent,
                "alive": alive,
                "good_after": bool(good[t.name]),
                "rss_before_mb": round(t.rss_before_mb, 1),
                "rss_after_mb": round(t.rss_after_mb, 1),
                "rss_growth_mb": round(t.rss_after_mb - t.rss_before_mb, 1),
                "problems_counted": _problems(self.diags.get(t.name, {})),
            }
        growth = [v["rss_growth_mb"] for v in nodes.values()]
        return {
            "messages_per_node": max((t.sent for t in self.targets), default=0),
            "crashed": sum(not v["alive"] for v in nodes.values()),
            "good_after_all": all(v["good_after"] and v["alive"] for v in nodes.values()),
            "rss_growth_mb_max": max(growth) if growth and not any(math.isnan(g) for g in growth) else math.nan,
            "nodes": nodes,
        }

    def close(self) -> None:
        for t in self.targets:
            if t.proc is not None and t.proc.poll() is None:
                t.proc.send_signal(signal.SIGINT)
        for t in self.targets:
            if t.proc is None:
                continue
            try:
                t.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                t.proc.kill()
                t.proc.wait(timeout=5)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        try_shutdown(context=self.context)


_PROBLEM_PREFIXES = ("bad_", "nan_", "wrong_", "empty_", "size_", "no_", "tracker_error", "vio_error")


def _problems(diag: dict[str, str]) -> int:
    """The bad-input counters (:meth:`RockNode.problem`) a node reported in its last diagnostics."""
    return sum(int(v) for k, v in diag.items() if v.isdigit() and k.startswith(_PROBLEM_PREFIXES))


NODES = ("overlay_renderer", "edge_tracker", "vio_fallback", "bag_recorder", "topic_monitor")


def run_fuzz(
    env: dict[str, str],
    messages: int,
    nodes: tuple[str, ...] = NODES,
    seed: int = 0,
    workdir: Path | None = None,
    verbose: bool = False,
) -> dict[str, Any]:
    """Start ``nodes``, fuzz each with ``messages`` malformed messages over DDS, then good input; the results."""
    with tempfile.TemporaryDirectory(prefix="rockar_fuzz_") as tmp:
        run = FuzzRun(Path(workdir or tmp), env, list(nodes), seed)
        t0 = time.monotonic()
        try:
            run.start()
            if verbose:
                print(f"fuzz: {len(run.targets)} node(s) up in {time.monotonic() - t0:.0f} s", flush=True)
            run.burst(messages)
            if verbose:
                print(f"fuzz: {messages} malformed messages a node sent by {time.monotonic() - t0:.0f} s", flush=True)
            res = run.finish()
            if verbose:
                print(f"fuzz: good input checked by {time.monotonic() - t0:.0f} s", flush=True)
            return res
        finally:
            run.close()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    benchutil.add_json_argument(parser)
    parser.add_argument("--messages", type=int, default=10_000, help="malformed messages sent to each node")
    parser.add_argument("--seed", type=int, default=0, help="seed of the malformed messages")
    parser.add_argument("--nodes", default=",".join(NODES), help="nodes to fuzz, comma-separated")


def run(args: argparse.Namespace) -> int:
    nodes = tuple(n.strip() for n in str(args.nodes).split(",") if n.strip())
    unknown = set(nodes) - set(NODES)
    if unknown or args.messages < 1:
        print(
            f"rockar bench fuzz: unknown node(s) {sorted(unknown)} (choose from {NODES}) or --messages < 1",
            file=sys.stderr,
        )
        return 2
    env = rosenv.ros_environment()
    env["ROS_DOMAIN_ID"] = str(150 + zlib.crc32(str(os.getpid()).encode()) % 80)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    t0 = time.monotonic()
    results = run_fuzz(env, int(args.messages), nodes, int(args.seed), verbose=True)
    results["seconds"] = round(time.monotonic() - t0, 1)
    benchutil.report(results, args.json, "malformed messages over DDS into every subscribing node", AIMS)
    return 0 if results["crashed"] == 0 and results["good_after_all"] else 1
