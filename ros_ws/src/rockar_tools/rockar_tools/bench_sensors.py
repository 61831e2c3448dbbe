"""``rockar bench sensors``: renderer speed, recorder throughput across processes, replay timing.

Keys (issue 3, Bench):

``render_640_ms``
    median wall time of ``SiteRenderer.render`` with cast shadows for a 640x480 frame of the
    default fracture-network site (``rock_sim.dfn``, seed 0) at its predefined initial pose, over
    ``--frames`` frames after one warm-up frame (issue 23: aim <= 150 ms).  Also printed:
    ``render_640_cpu_ms`` (process CPU time per frame: the machine may be shared) and
    ``render_field_640_ms``, a whole field frame (``camera_effects.tablet_field_camera``: rolling
    shutter in bands, two motion-blur samples, distortion, vignetting, auto-exposure, noise).
``record_lost``, ``record_mb_s``
    a publisher process sends ``camera/image_raw`` (640x480 rgb8, 30 Hz) and
    ``imu/data_raw`` (200 Hz) for ``--duration`` s to a ``bag_recorder``
    process; lost = numbered messages published − numbered messages in the
    bag (warm-up messages sent until the recorder reports both topics are
    excluded); MB/s = payload bytes recorded / recorded log-time span.
``play_interval_p95_ms``
    the recorded bag is replayed by a ``bag_player`` process; this process
    subscribes and takes the DDS receive timestamp of every message; the key
    is the p95 over all topics of |received interval − recorded interval|
    between consecutive messages of a topic.

The publisher serializes each message once and patches the header stamp and
the fixed-width sequence number in the CDR bytes, so it publishes at rate
without Python-side serialization cost.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import signal
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.serialization import serialize_message
from rclpy.utilities import try_shutdown
from sensor_msgs.msg import Image, Imu
from tqdm import tqdm

from rock_msgs_py import rosenv
from rock_msgs_py.contract import QOS_IMU, QOS_SENSOR
from rock_msgs_py.node_base import to_qos
from rock_sim.camera_effects import AutoExposure, render_field_frame, tablet_field_camera
from rock_sim.dfn import default_dfn_spec, generate_dfn_site
from rock_susceptibility.template.render import SiteRenderer
from rock_tracking.bag import open_bag
from rock_tracking.bag.playback import set_process_realtime, sleep_until
from rockar_tools import benchutil

AIMS = {
    "render_640_ms": "<= 150",
    "record_lost": "= 0",
    "record_mb_s": "(30 Hz 640x480 rgb8 + 200 Hz IMU ≈ 27.7)",
    "play_interval_p95_ms": "<= 2",
}
IMAGE_TOPIC = "camera/image_raw"
IMU_TOPIC = "imu/data_raw"
ID_WIDTH = 10  # fixed-width decimal sequence number in header.frame_id


def add_arguments(parser: argparse.ArgumentParser) -> None:
    benchutil.add_json_argument(parser)
    parser.add_argument("--duration", type=float, default=20.0, help="recording length [s]")
    parser.add_argument("--frames", type=int, default=20, help="frames for render_640_ms")
    parser.add_argument("--skip-render", action="store_true", help="do not run the renderer part")
    parser.add_argument(
        "--realtime",
        type=int,
        default=10,
        metavar="PRIO",
        help="SCHED_FIFO priority for the player's timing thread and the probe's DDS threads (0 = normal scheduling)",
    )
    parser.add_argument("--keep", default=None, metavar="DIR", help="keep the recorded bag in DIR")


# ----------------------------------------------------------------------------- render
def bench_render(frames: int) -> dict[str, float]:
    """Median wall / mean CPU ms per 640x480 shadowed frame of the renderer, and per full field frame."""
    site = generate_dfn_site(default_dfn_spec(0, make_cloud=False))
    renderer = SiteRenderer.from_site(site)
    K = np.array(site.camera_K, dtype=np.float64)
    w0, h0 = site.camera_size
    if (w0, h0) != (640, 480):
        K = K.copy()
        K[0] *= 640.0 / w0
        K[1] *= 480.0 / h0
    rng = np.random.default_rng(0)
    T = np.array(site.T_slope_camera_init, dtype=np.float64)
    renderer.render(K, 640, 480, T, rng=rng, shadows=True)  # warm-up (BVH build, caches)
    times, cpu = [], []
    for _ in tqdm(range(frames), desc="render 640x480", unit="frame", leave=False):
        t0, c0 = time.perf_counter(), time.process_time()
        renderer.render(K, 640, 480, T, rng=rng, shadows=True)
        times.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
    field = replace(tablet_field_camera(), exposure_s=0.01, blur_samples=2)
    ae = AutoExposure(target=field.ae_target, tau_s=field.ae_tau_s)
    field_ms = []
    for i in tqdm(range(max(3, frames // 4)), desc="field frame 640x480", unit="frame", leave=False):
        t0 = time.perf_counter()
        render_field_frame(renderer, K, 640, 480, lambda _t: T, i / 30.0, field, rng=rng, auto_exposure=ae)
        field_ms.append((time.perf_counter() - t0) * 1e3)
    return {
        "render_640_ms": float(np.median(times)),
        "render_640_cpu_ms": float(np.mean(cpu)),
        "render_field_640_ms": float(np.median(field_ms)),
    }


# ----------------------------------------------------------------------------- CDR templates
def _template(msg: Any) -> tuple[bytearray, int]:
    """Serialize ``msg`` (header.frame_id = ID_WIDTH zeros); returns the bytes and the id offset."""
    msg.header.frame_id = "0" * ID_WIDTH
    data = bytearray(serialize_message(msg))
    # CDR: 4-byte encapsulation, stamp (int32 sec, uint32 nanosec), frame_id (uint32 length incl. NUL, chars)
    (length,) = struct.unpack_from("<I", data, 12)
    if length != ID_WIDTH + 1 or data[16 : 16 + ID_WIDTH] != b"0" * ID_WIDTH:
        raise RuntimeError("unexpected CDR layout of the header")
    return data, 16


def _patch(data: bytearray, offset: int, seq: int, stamp_ns: int) -> bytes:
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    struct.pack_into("<iI", data, 4, sec, nsec)
    data[offset : offset + ID_WIDTH] = b"%0*d" % (ID_WIDTH, seq)
    return bytes(data)


def seq_of(cdr: bytes) -> int | None:
    """The sequence number a bench publisher put in ``header.frame_id`` (None for warm-up messages)."""
    (length,) = struct.unpack_from("<I", cdr, 12)
    text = bytes(cdr[16 : 16 + length - 1])
    return int(text) if text.isdigit() else None


# ----------------------------------------------------------------------------- publisher process
def publisher_main(duration: float) -> int:
    """Child process: warm up until the recorder sees both topics, publish for ``duration`` s, print counts."""
    rosenv.apply()

    rclpy.init()
    node = rclpy.create_node("bench_sensor_publisher")
    img_pub = node.create_publisher(Image, IMAGE_TOPIC, to_qos(QOS_SENSOR))
    imu_pub = node.create_publisher(Imu, IMU_TOPIC, to_qos(QOS_IMU))
    counts: dict[str, list[int]] = {}

    def on_diag(msg: Any) -> None:
        for st in msg.status:
            if st.name.endswith("bag_recorder"):
                for kv in st.values:
                    if kv.key.startswith("count:"):
                        counts.setdefault(kv.key[6:], []).append(int(kv.value))

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)

    def latest(topic: str) -> int:
        v = counts.get("/" + topic)
        return v[-1] if v else -1

    rng = np.random.default_rng(0)
    img = Image(height=480, width=640, encoding="rgb8", step=640 * 3)
    img.data = rng.integers(0, 256, 640 * 480 * 3, dtype=np.uint8).tobytes()
    img.header.frame_id = "camera_optical"
    img_cdr, img_off = _template(img)
    imu = Imu()
    imu.linear_acceleration.z = 9.81
    imu_cdr, imu_off = _template(imu)
    warm_img = Image(height=2, width=2, encoding="rgb8", step=6, data=bytes(12))
    warm_img.header.frame_id = "warmup"
    warm_imu = Imu()
    warm_imu.header.frame_id = "warmup"
    deadline = time.monotonic() + 60.0
    while img_pub.get_subscription_count() < 1 or imu_pub.get_subscription_count() < 1:
        rclpy.spin_once(node, timeout_sec=0.02)
        if time.monotonic() > deadline:
            print(json.dumps({"error": "recorder did not subscribe within 60 s"}), flush=True)
            return 1
    while latest(IMAGE_TOPIC) < 1 or latest(IMU_TOPIC) < 1:
        img_pub.publish(warm_img)
        imu_pub.publish(warm_imu)
        rclpy.spin_once(node, timeout_sec=0.05)
        if time.monotonic() > deadline:
            print(json.dumps({"error": "recorder did not report the warm-up messages"}), flush=True)
            return 1
    n_img = n_imu = 0
    t0 = time.monotonic()
    wall0 = time.time_ns()
    k = 0
    while True:
        t = k * 0.005  # 200 Hz grid; every 1/30 s an image at the grid point that passes it
        if t >= duration:
            break
        sleep_until(t0 + t)
        stamp = wall0 + int(t * 1e9)
        imu_pub.publish(_patch(imu_cdr, imu_off, n_imu, stamp))
        n_imu += 1
        if n_img <= t * 30.0:
            img_pub.publish(_patch(img_cdr, img_off, n_img, stamp))
            n_img += 1
        k += 1
    # wait until the recorder has taken everything (its counts stop changing)
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.1)
        ci, cm = counts.get("/" + IMAGE_TOPIC, []), counts.get("/" + IMU_TOPIC, [])
        if len(ci) >= 2 and len(cm) >= 2 and ci[-1] == ci[-2] and cm[-1] == cm[-2] and ci[-1] >= n_img // 2:
            break
    print(json.dumps({"published_image": n_img, "published_imu": n_imu}), flush=True)
    node.destroy_node()
    try_shutdown()
    return 0


# ----------------------------------------------------------------------------- helpers
def _env(domain: int) -> dict[str, str]:
    env = rosenv.ros_environment()
    env["ROS_DOMAIN_ID"] = str(domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return env


def _stop(proc: subprocess.Popen[Any], timeout: float = 30.0) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
    return int(proc.returncode)


def bench_record(duration: float, bag_dir: Path, domain: int) -> dict[str, float]:
    """Publisher process → recorder process; published vs recorded counts and MB/s."""
    env = _env(domain)
    rec = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "rock_tracking.nodes.recorder",
            "--ros-args",
            "-p",
            f"output:={bag_dir}",
            "-p",
            f"topics:=['{IMAGE_TOPIC}', '{IMU_TOPIC}']",
        ],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        pub = subprocess.run(
            [sys.executable, "-m", "rockar_tools.bench_sensors", "--publisher", str(duration)],
            env=env,
            capture_output=True,
            text=True,
            timeout=duration + 180,
        )
    finally:
        rc = _stop(rec)
    lines = [ln for ln in pub.stdout.splitlines() if ln.startswith("{")]
    if pub.returncode != 0 or not lines:
        raise RuntimeError(f"publisher failed ({pub.returncode}): {pub.stdout[-2000:]} {pub.stderr[-2000:]}")
    published = json.loads(lines[-1])
    if "error" in published:
        raise RuntimeError(f"publisher: {published['error']}")
    if rc != 0:
        raise RuntimeError(f"recorder exited {rc}: {rec.stderr.read()[-2000:] if rec.stderr else ''}")
    bag = open_bag(bag_dir)
    got: dict[str, set[int]] = {IMAGE_TOPIC: set(), IMU_TOPIC: set()}
    nbytes = 0
    t_first = t_last = None
    for m in bag.messages():
        s = seq_of(m.data)
        if s is None:
            continue
        got[m.topic.lstrip("/")].add(s)
        nbytes += len(m.data)
        t_first = m.log_time_ns if t_first is None else t_first
        t_last = m.log_time_ns
    lost = (published["published_image"] - len(got[IMAGE_TOPIC])) + (published["published_imu"] - len(got[IMU_TOPIC]))
    span = max(1e-9, ((t_last or 0) - (t_first or 0)) / 1e9)
    return {
        "record_lost": int(lost),
        "record_mb_s": nbytes / span / 1e6,
        "published": published["published_image"] + published["published_imu"],
        "recorded": len(got[IMAGE_TOPIC]) + len(got[IMU_TOPIC]),
        "messages_per_s": (len(got[IMAGE_TOPIC]) + len(got[IMU_TOPIC])) / span,
    }


def bench_play(bag_dir: Path, domain: int, realtime_priority: int = 0) -> dict[str, Any]:
    """Replay ``bag_dir`` in a player process; p95 interval error of DDS receive times here."""
    rosenv.apply()

    bag = open_bag(bag_dir)
    recorded: dict[str, list[tuple[int, int]]] = {}
    for m in bag.messages():
        s = seq_of(m.data)
        if s is not None:
            recorded.setdefault(m.topic, []).append((s, m.log_time_ns))
    received: dict[str, dict[int, int]] = {"/" + IMAGE_TOPIC: {}, "/" + IMU_TOPIC: {}}
    sent: dict[str, dict[int, int]] = {"/" + IMAGE_TOPIC: {}, "/" + IMU_TOPIC: {}}
    # The probe is the measuring instrument: with realtime_priority its DDS threads (created with the
    # participant, inheriting the creating thread's policy) stamp arrivals under SCHED_FIFO, so the
    # key measures the player and the transport rather than this process's wait for a CPU.
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("bench_play_probe", context=ctx)
    # (the executor thread too: it holds the reader's history lock while taking a sample, and
    # preempted there it would delay the DDS thread that stamps the next arrival)
    rt_failed = set_process_realtime(realtime_priority) if realtime_priority else None
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)

    def cb_for(topic: str) -> Callable[[bytes, Any], None]:
        box = received[topic]
        box_sent = sent[topic]

        def cb(data: bytes, info: Any) -> None:
            s = seq_of(data)
            if s is not None:
                box[s] = int(info["received_timestamp"])
                box_sent[s] = int(info["source_timestamp"])

        return cb

    # rclpy passes the MessageInfo to a two-argument callback; its annotation knows one argument only
    image_cb, imu_cb = cb_for("/" + IMAGE_TOPIC), cb_for("/" + IMU_TOPIC)
    node.create_subscription(Image, IMAGE_TOPIC, image_cb, to_qos(QOS_SENSOR.with_depth(100)), raw=True)  # type: ignore[arg-type]
    node.create_subscription(Imu, IMU_TOPIC, imu_cb, to_qos(QOS_IMU.with_depth(500)), raw=True)  # type: ignore[arg-type]
    player = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "rock_tracking.nodes.player",
            "--ros-args",
            "-p",
            f"bag:={bag_dir}",
            "-p",
            "wait_for_subscribers:=2",
            "-p",
            f"realtime_priority:={realtime_priority}",
        ],
        env=_env(domain),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + bag.duration_ns / 1e9 + 120.0
        while player.poll() is None and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.01)
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.01)
    finally:
        rc = _stop(player)
        ex.shutdown()
        node.destroy_node()
        ctx.try_shutdown()
    if rc != 0:
        raise RuntimeError(f"player exited {rc}: {player.stderr.read()[-2000:] if player.stderr else ''}")
    return {
        **_interval_errors(recorded, received, sent),
        "realtime": "off" if not realtime_priority else ("SCHED_FIFO" if rt_failed is None else rt_failed),
    }


def _interval_errors(
    recorded: dict[str, list[tuple[int, int]]], received: dict[str, dict[int, int]], sent: dict[str, dict[int, int]]
) -> dict[str, Any]:
    """p95 / median of |received interval - recorded interval| [ms] over consecutive messages, per topic and
    over all; per topic also with the publisher's source stamps.

    Args:
        recorded: per topic, (sequence number, log time [ns]) as the bag holds them.
        received: per topic, sequence number -> DDS reception time [ns] at the probe.
        sent: per topic, sequence number -> DDS source time [ns].
    """
    errs: list[float] = []
    per_topic: dict[str, float] = {}
    n_rx = n_rec = 0
    for topic, items in recorded.items():
        rx = received.get(topic, {})
        n_rec += len(items)
        n_rx += sum(1 for s, _ in items if s in rx)
        topic_errs = [
            abs((rx[s1] - rx[s0]) - (t1 - t0)) / 1e6
            for (s0, t0), (s1, t1) in itertools.pairwise(items)
            if s0 in rx and s1 in rx
        ]
        if topic_errs:
            per_topic[topic] = float(np.percentile(topic_errs, 95))
        tx = sent.get(topic, {})
        src_errs = [
            abs((tx[s1] - tx[s0]) - (t1 - t0)) / 1e6
            for (s0, t0), (s1, t1) in itertools.pairwise(items)
            if s0 in tx and s1 in tx
        ]
        if src_errs:
            per_topic[topic + " (source stamps)"] = float(np.percentile(src_errs, 95))
        errs += topic_errs
    return {
        "per_topic_p95_ms": per_topic,
        "play_interval_p95_ms": float(np.percentile(errs, 95)) if errs else float("nan"),
        "play_interval_median_ms": float(np.median(errs)) if errs else float("nan"),
        "play_received": n_rx,
        "play_recorded": n_rec,
    }


def run(args: argparse.Namespace) -> int:
    results: dict[str, Any] = {}
    if not args.skip_render:
        results.update(bench_render(args.frames))
    domain = 100 + (os.getpid() % 131)
    with tempfile.TemporaryDirectory(prefix="rockar_bench_sensors_") as tmp:
        bag_dir = Path(args.keep) if args.keep else Path(tmp) / "bench_bag"
        rec = bench_record(args.duration, bag_dir, domain)
        play = bench_play(bag_dir, domain, args.realtime)
    results.update({"record_lost": rec["record_lost"], "record_mb_s": rec["record_mb_s"]})
    results["play_interval_p95_ms"] = play["play_interval_p95_ms"]
    benchutil.report(results, args.json, "rockar bench sensors", AIMS)
    print(
        f"details: published {rec['published']}, recorded {rec['recorded']} ({rec['messages_per_s']:.1f} msg/s); "
        f"replay (realtime {play['realtime']}) received {play['play_received']}/{play['play_recorded']}, "
        f"interval error median {play['play_interval_median_ms']:.3f} ms, p95 per topic "
        + ", ".join(f"{k} {v:.3f} ms" for k, v in play["per_topic_p95_ms"].items())
    )
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--publisher":
        raise SystemExit(publisher_main(float(sys.argv[2])))
    print("usage: rockar bench sensors [--json PATH]  (this module's --publisher mode is internal)")
    raise SystemExit(2)
