"""``rockar bench msgs``: message conversion speed and two-process DDS image transport.

Measured in one run on this machine:

- ``numpy_copy_640_us``: a bare ``ndarray.copy()`` of the same 640x480x3 bytes (the yardstick);
- ``image_to_msg_640_us`` / ``msg_to_image_640_us``: :func:`rock_msgs_py.image.array_to_image`
  and :func:`~rock_msgs_py.image.image_to_array` for 640x480 rgb8 (the latter is a zero-copy
  view; ``msg_to_image_copy_640_us`` is the same with ``copy=True``), and the same for 1280x720;
- ``cloud_1m_build_ms`` / ``cloud_1m_parse_ms``: :func:`~rock_msgs_py.pointcloud.map_cloud_to_msg`
  and :func:`~rock_msgs_py.pointcloud.msg_to_map_cloud` for 1 M points with x, y, z, rgb,
  susceptibility;
- ``dds_640_received_ratio`` / ``dds_640_p50_ms`` / ``dds_640_p95_ms``: 640x480 rgb8 at 30 Hz
  from this process to a subscriber process (sensor QoS: best effort, volatile, keep last
  ``QOS_SENSOR.depth``) on a random ``ROS_DOMAIN_ID`` in 100..200 with localhost discovery and
  the Fast DDS profile of :mod:`rock_msgs_py.rosenv` (32 MiB shared-memory segments).
  Latency = receive time in the subscriber callback minus the header stamp (set just before
  the conversion and publish), both from the system clock.  Publishing starts only after
  both sides have matched (no sleeps).

Conversion times are the best of 21 interleaved batches (each the mean of several calls);
cloud times the median of 5 runs.
"""

from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import json
import os
import queue
import secrets
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import rclpy
from numpy.typing import NDArray
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.publisher import Publisher
from rclpy.utilities import try_shutdown
from sensor_msgs.msg import Image

from rock_msgs_py import rosenv
from rock_msgs_py.contract import QOS_SENSOR
from rock_msgs_py.image import array_to_image, image_to_array
from rock_msgs_py.node_base import to_qos
from rock_msgs_py.pointcloud import map_cloud_to_msg, msg_to_map_cloud
from rockar_tools import benchutil

AIMS = {
    "image_to_msg_640_us": "<= 3x numpy_copy_640_us",
    "msg_to_image_640_us": "<= 3x numpy_copy_640_us",
    "cloud_1m_build_ms": "tens of ms",
    "cloud_1m_parse_ms": "tens of ms",
    "dds_640_received_ratio": "= 1.0",
    "dds_640_p95_ms": "<= 10",
}

#: glibc allocator settings for processes that move camera frames, the ones the launcher gives the nodes: keep
#: freed MB-sized buffers in the heap instead of unmapping them, so every frame does not pay fresh page faults
#: (on this machine serialising a 640x480 rgb8 Image takes 0.8 ms with glibc defaults and 0.17 ms with these).
MALLOC_TUNABLES = rosenv.MALLOC_TUNABLES

_CHILD_CODE = "import sys; from rockar_tools.bench_msgs import subscriber_main; sys.exit(subscriber_main(sys.argv[1:]))"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    benchutil.add_json_argument(parser)
    parser.add_argument("--duration", type=float, default=10.0, help="DDS transport test length [s] (default 10)")
    parser.add_argument("--rate", type=float, default=30.0, help="DDS publish rate [Hz] (default 30)")
    parser.add_argument("--points", type=int, default=1_000_000, help="points in the cloud test (default 1e6)")
    parser.add_argument("--no-dds", action="store_true", help="skip the two-process DDS test")
    parser.add_argument("--seed", type=int, default=0, help="seed of the synthetic images and clouds")
    parser.add_argument(
        "--default-malloc",
        action="store_true",
        help="run the DDS test with glibc's default allocator settings instead of MALLOC_TUNABLES",
    )


# --- timing helpers ---------------------------------------------------------------------
def _time_us(fns: dict[str, Callable[[], Any]], number: int, repeat: int = 21) -> dict[str, float]:
    """Best (minimum) over ``repeat`` rounds of the mean time of ``number`` calls [us], per function.

    The minimum is the least disturbed estimate (as ``timeit`` recommends): load from other
    processes only ever adds time.  The functions are interleaved batch by batch, so they
    see the same machine state.
    """
    batches: dict[str, list[float]] = {k: [] for k in fns}
    for fn in fns.values():
        fn()  # warm up
    for _ in range(repeat):
        for key, fn in fns.items():
            t0 = time.perf_counter_ns()
            for _ in range(number):
                fn()
            batches[key].append((time.perf_counter_ns() - t0) / number / 1e3)
    return {k: float(np.min(v)) for k, v in batches.items()}


def measure_images(width: int, height: int, rng: np.random.Generator) -> dict[str, float]:
    """Conversion times [us] for a width x height rgb8 image, and the bare numpy copy of the same bytes."""
    img = rng.integers(0, 256, size=(height, width, 3), dtype=np.uint8)
    msg = array_to_image(img, "rgb8")
    if not np.array_equal(image_to_array(msg), img):
        raise RuntimeError("image round trip failed in the bench")
    number = int(np.clip(5e7 // img.nbytes, 10, 500))
    return _time_us(
        {
            "copy": img.copy,
            "to_msg": lambda: array_to_image(img, "rgb8"),
            "to_img": lambda: image_to_array(msg),
            "to_img_copy": lambda: image_to_array(msg, copy=True),
        },
        number,
    )


def measure_cloud(n: int, rng: np.random.Generator, repeat: int = 5) -> dict[str, float]:
    """Build / parse times [ms] of a map cloud with x, y, z, rgb, susceptibility."""
    xyz = rng.normal(scale=50.0, size=(n, 3)).astype(np.float32)
    rgb = rng.integers(0, 256, size=(n, 3), dtype=np.uint8)
    sus = rng.random(n).astype(np.float32)
    build, parse = [], []
    out: dict[str, Any] = {}
    for _ in range(repeat):
        t0 = time.perf_counter()
        msg = map_cloud_to_msg(xyz, rgb, frame_id="slope", susceptibility=sus)
        t1 = time.perf_counter()
        out = msg_to_map_cloud(msg)
        t2 = time.perf_counter()
        build.append((t1 - t0) * 1e3)
        parse.append((t2 - t1) * 1e3)
        del msg
    if not (np.array_equal(out["xyz"], xyz) and np.array_equal(out["rgb"], rgb)):
        raise RuntimeError("cloud round trip failed in the bench")
    return {"build": float(np.median(build)), "parse": float(np.median(parse))}


# --- DDS ----------------------------------------------------------------------------------
def subscriber_main(argv: list[str]) -> int:
    """Child process: subscribe, print READY once matched, collect latencies, print one JSON line.

    argv: topic, expected frame count, overall timeout [s].  Stops when all frames arrived,
    2 s after the last frame, or at the timeout.
    """
    topic, expected, timeout_s = argv[0], int(argv[1]), float(argv[2])

    rclpy.init()
    node = rclpy.create_node("rockar_bench_msgs_sub")
    lat_ms: list[float] = []
    seqs: set[str] = set()
    last = [0.0]

    def cb(msg: Image) -> None:
        now = time.time_ns()
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        image_to_array(msg)  # what a real consumer does first
        lat_ms.append((now - stamp) / 1e6)
        seqs.add(msg.header.frame_id)
        last[0] = time.monotonic()

    sub = node.create_subscription(Image, topic, cb, to_qos(QOS_SENSOR))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    t_end = time.monotonic() + timeout_s
    ready = False
    try:
        while time.monotonic() < t_end:
            executor.spin_once(timeout_sec=0.05)
            if not ready and sub.get_publisher_count() >= 1:
                # the reader has matched the writer: a best-effort sample sent now is not dropped
                print("READY", flush=True)
                ready = True
                last[0] = time.monotonic() + 5.0  # the first frame may take a moment
            if len(seqs) >= expected or (ready and time.monotonic() - last[0] > 2.0):
                break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        print(json.dumps({"received": len(lat_ms), "unique": len(seqs), "latency_ms": lat_ms}), flush=True)
        executor.shutdown()
        node.destroy_node()
        try_shutdown()
    return 0


def tune_malloc_in_process() -> bool:
    """Apply :data:`MALLOC_TUNABLES` to the running process via ``mallopt`` (glibc only)."""
    name = ctypes.util.find_library("c")
    if not name:
        return False
    try:
        libc = ctypes.CDLL(name)
        m_trim_threshold, m_mmap_threshold = -1, -3
        ok = libc.mallopt(m_mmap_threshold, rosenv.MALLOC_MMAP_THRESHOLD) and libc.mallopt(
            m_trim_threshold, rosenv.MALLOC_TRIM_THRESHOLD
        )
    except (OSError, AttributeError):
        return False
    return bool(ok)


def _reader(stream: Any, q: queue.Queue[str]) -> None:
    for line in stream:
        q.put(line.rstrip("\n"))
    q.put("")  # EOF marker


def _stop_child(child: subprocess.Popen[str]) -> None:
    """Always end the subscriber: SIGINT, then SIGTERM, then SIGKILL."""
    if child.poll() is not None:
        return
    for sig, wait in ((signal.SIGINT, 5.0), (signal.SIGTERM, 3.0)):
        child.send_signal(sig)
        try:
            child.wait(timeout=wait)
            return
        except subprocess.TimeoutExpired:
            continue
    child.kill()
    child.wait()


def _matched(pub: Publisher, lines: queue.Queue[str], timeout_s: float) -> bool:
    """Wait for both sides to match (the child's READY and the publisher's count) instead of sleeping."""
    deadline = time.monotonic() + timeout_s
    child_ready = False
    while time.monotonic() < deadline and not (child_ready and pub.get_subscription_count() >= 1):
        try:
            line = lines.get(timeout=0.05)
        except queue.Empty:
            continue
        if line == "READY":
            child_ready = True
        elif line == "":
            break
    return child_ready and pub.get_subscription_count() >= 1


def _publish_frames(pub: Publisher, frames: list[NDArray[np.uint8]], n: int, rate_hz: float) -> int:
    """Publish ``n`` rgb8 frames at ``rate_hz``, each stamped when sent; returns the ticks more than half a
    period late."""
    t0 = time.perf_counter()
    late = 0
    for i in range(n):
        target = t0 + i / rate_hz
        delay = target - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        elif delay < -0.5 / rate_hz:
            late += 1
        msg = array_to_image(frames[i % len(frames)], "rgb8", stamp=time.time_ns(), frame_id=str(i))
        pub.publish(msg)
    return late


def _result_line(lines: queue.Queue[str]) -> str:
    """The child's JSON result line ('' if it printed none before its EOF or 5 s of silence)."""
    result_line = ""
    while True:
        try:
            line = lines.get(timeout=5.0)
        except queue.Empty:
            break
        if line.startswith("{"):
            result_line = line
        if line == "":
            break
    return result_line


def measure_dds(
    width: int, height: int, rate_hz: float, duration_s: float, rng: np.random.Generator, tune_malloc: bool = True
) -> dict[str, Any]:
    """Publish ``rate_hz * duration_s`` rgb8 frames to a subscriber process; return ratio and latencies.

    ``tune_malloc``: run both processes with :data:`MALLOC_TUNABLES` (unless the environment
    already sets ``GLIBC_TUNABLES``).
    """
    rosenv.apply()
    domain = 100 + secrets.randbelow(101)
    settings = {"ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    env = rosenv.ros_environment()
    env.update(settings)
    if tune_malloc:
        env.setdefault("GLIBC_TUNABLES", MALLOC_TUNABLES)
        tune_malloc_in_process()
    n = max(1, int(round(rate_hz * duration_s)))
    topic = f"rockar_bench/image_{os.getpid()}"
    saved = {k: os.environ.get(k) for k in settings}
    os.environ.update(settings)

    frames = [rng.integers(0, 256, size=(height, width, 3), dtype=np.uint8) for _ in range(4)]
    err_file = tempfile.TemporaryFile(mode="w+")  # noqa: SIM115 (the child's stderr; closed after it exits)
    child = subprocess.Popen(
        [sys.executable, "-c", _CHILD_CODE, topic, str(n), str(duration_s + 60.0)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=err_file,
        text=True,
    )
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=_reader, args=(child.stdout, lines), daemon=True).start()
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("rockar_bench_msgs_pub", context=ctx)
    result_line = ""
    try:
        pub = node.create_publisher(Image, topic, to_qos(QOS_SENSOR))
        if not _matched(pub, lines, 30.0):
            err_file.seek(0)
            raise RuntimeError(f"DDS subscriber did not match within 30 s (domain {domain}): {err_file.read()[-2000:]}")
        late = _publish_frames(pub, frames, n, rate_hz)
        child.wait(timeout=30.0)
        result_line = _result_line(lines)
    finally:
        node.destroy_node()
        try_shutdown(context=ctx)
        _stop_child(child)
        rosenv.clean_shm()  # only segments no live process holds
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    err_file.seek(0)
    child_err = err_file.read()[-2000:]
    err_file.close()
    if not result_line:
        raise RuntimeError(f"DDS subscriber gave no result (exit {child.returncode}): {child_err}")
    res = json.loads(result_line)
    lat = res["latency_ms"]
    return {
        "sent": n,
        "received": res["unique"],
        "ratio": res["unique"] / n,
        "p50": benchutil.percentile(lat, 50),
        "p95": benchutil.percentile(lat, 95),
        "max": max(lat) if lat else float("nan"),
        "late_ticks": late,
        "domain": domain,
        "latency_ms": lat,
    }


def run(args: argparse.Namespace) -> int:
    rng = np.random.default_rng(args.seed)
    print("image conversions ...", flush=True)
    i640 = measure_images(640, 480, rng)
    i720 = measure_images(1280, 720, rng)
    print(f"point cloud {args.points} points ...", flush=True)
    cloud = measure_cloud(args.points, rng)
    results: dict[str, Any] = {
        "numpy_copy_640_us": i640["copy"],
        "image_to_msg_640_us": i640["to_msg"],
        "msg_to_image_640_us": i640["to_img"],
        "cloud_1m_build_ms": cloud["build"],
        "cloud_1m_parse_ms": cloud["parse"],
    }
    if not args.no_dds:
        print(f"DDS 640x480 rgb8 at {args.rate:g} Hz for {args.duration:g} s ...", flush=True)
        dds = measure_dds(640, 480, args.rate, args.duration, rng, tune_malloc=not args.default_malloc)
        results["dds_640_received_ratio"] = dds["ratio"]
        results["dds_640_p95_ms"] = dds["p95"]
    # extra keys
    results["msg_to_image_copy_640_us"] = i640["to_img_copy"]
    results["numpy_copy_720_us"] = i720["copy"]
    results["image_to_msg_720_us"] = i720["to_msg"]
    results["msg_to_image_720_us"] = i720["to_img"]
    results["msg_to_image_copy_720_us"] = i720["to_img_copy"]
    results["image_to_msg_640_ratio"] = i640["to_msg"] / i640["copy"]
    results["image_to_msg_720_ratio"] = i720["to_msg"] / i720["copy"]
    if not args.no_dds:
        results["dds_640_p50_ms"] = dds["p50"]
        results["dds_640_max_ms"] = dds["max"]
        results["dds_640_frames_sent"] = dds["sent"]
        results["dds_640_frames_received"] = dds["received"]
        results["dds_640_late_publish_ticks"] = dds["late_ticks"]
        results["dds_malloc_tuned"] = not args.default_malloc
        results["load_avg_1min"] = os.getloadavg()[0]
    benchutil.report(results, args.json, "rockar bench msgs", AIMS)
    return 0


if __name__ == "__main__":  # pragma: no cover - `rockar bench msgs` is the entry point
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(p)
    raise SystemExit(run(p.parse_args()))
