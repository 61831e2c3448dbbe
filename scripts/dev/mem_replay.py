"""Leak or plateau? A node's core run standalone on synthetic input, its memory followed over minutes.

Issue 25 §7: the soak saw the overlay renderer, the edge tracker and the recorder grow. This runs the core of
one of them in a loop (no ROS), samples ``RssAnon`` (private resident memory) every ``--every`` s and diffs
``tracemalloc`` snapshots taken after the first sample and at the end (the Python / numpy allocations that
stayed), so a leak shows as lines that keep growing and a plateau as a flat tail.

    .venv/bin/python scripts/dev/mem_replay.py overlay --minutes 4
    .venv/bin/python scripts/dev/mem_replay.py recorder --minutes 4
    .venv/bin/python scripts/dev/mem_replay.py overlay --minutes 4 --trim   # malloc_trim(0) before each sample

The numbers go to docs/soak.md; this is a diagnostic, not a bench.
"""

from __future__ import annotations

import argparse
import ctypes
import tempfile
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path

import numpy as np

from rock_geometry.camera import PinholeCamera


def rss_anon_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("RssAnon:"):
            return float(line.split()[1]) / 1024.0
    return float("nan")


def overlay_step() -> Callable[[int], None]:
    """One camera frame through the renderer (640x480, a 200k-point planar layer) and the JPEG encoder."""
    from rock_msgs_py.image import array_to_compressed
    from rock_tracking.overlay.config import OverlayConfig
    from rock_tracking.overlay.renderer import OverlayRenderer
    from rock_tracking.overlay.status import PoseStatus

    cam = PinholeCamera(640, 480, np.array([[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]]), np.zeros(5))
    renderer = OverlayRenderer(cam, OverlayConfig(), background_occluder=False)
    rng = np.random.default_rng(0)
    xyz = rng.uniform([-3.0, -2.0, 5.0], [3.0, 2.0, 9.0], (200_000, 3))
    renderer.set_layer("planar", xyz, values=rng.uniform(0.0, 1.0, len(xyz)))
    rgb = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)

    def step(i: int) -> None:
        T = np.eye(4)
        T[:3, 3] = [0.2 * np.sin(i / 30.0), 0.1 * np.cos(i / 40.0), 0.0]
        out = renderer.render(rgb, T, PoseStatus(source="EDGE"))
        array_to_compressed(out, "jpeg", 80, encoding="rgb8", stamp=i, frame_id="camera")

    return step


def recorder_step() -> Callable[[int], None]:
    """30 Hz 40 KB frames (a JPEG's size) and 200 Hz IMU samples (random CDR-sized payloads) into a BagWriter
    (uncompressed chunks closed every second, as the recorder's config has it); the bag is removed at exit."""
    import atexit
    import shutil

    from rock_msgs_py import rosenv
    from rock_tracking.bag.writer import BagWriter

    rosenv.apply()  # the message definitions come from the ament index
    work = Path(tempfile.mkdtemp(prefix="mem_replay_bag_"))
    writer = BagWriter(work / "bag", chunk_interval_s=1.0)
    atexit.register(shutil.rmtree, work, True)
    writer.add_topic("/camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage")
    writer.add_topic("/imu/data_raw", "sensor_msgs/msg/Imu")
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, 40_000, dtype=np.uint8).tobytes()
    imu = rng.integers(0, 256, 320, dtype=np.uint8).tobytes()

    def step(i: int) -> None:
        t = 1_000_000_000 + i * 33_333_333
        writer.write("/camera/image_raw/compressed", frame, t)
        for j in range(7):
            writer.write("/imu/data_raw", imu, t + j * 5_000_000)

    return step


def overlay_node_step() -> Callable[[int], None]:
    """The renderer node in this process (rclpy, its own domain, nothing spinning): per frame a JPEG camera
    frame, the pose status and the pose into its callbacks, the overlay published (JPEG and raw) as if a
    viewer listened, its diagnostics built; a 15k-point planar layer; every 300 frames the layer again (the
    map server's restart)."""
    import os

    from rock_msgs_py import rosenv

    rosenv.apply()
    os.environ["ROS_DOMAIN_ID"] = str(200 + os.getpid() % 30)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import CompressedImage

    from rock_msgs_py.camera_msgs import camera_to_info
    from rock_msgs_py.image import array_to_compressed
    from rock_msgs_py.pointcloud import map_cloud_to_msg
    from rock_msgs_py.pose_msgs import matrix_to_pose_cov_stamped, ns_to_stamp
    from rock_tracking.nodes.overlay_renderer import OverlayRendererNode

    rclpy.init()
    params = [Parameter("layers", value=["planar"]), Parameter("image_transport", value="compressed")]
    node = OverlayRendererNode(parameter_overrides=[*params, Parameter("max_wait_s", value=0.0)])
    node._warm_done.wait(300)
    node._subscribe_images_when_ready()
    node.pub.get_subscription_count = lambda: 1  # type: ignore[method-assign]
    node.pub_jpeg.get_subscription_count = lambda: 1  # type: ignore[method-assign]
    cam = PinholeCamera(640, 480, np.array([[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]]))
    u, v = np.meshgrid(np.linspace(-1.5, 1.5, 150), np.linspace(-1.0, 1.0, 100))
    xyz = np.column_stack([u.ravel(), v.ravel(), np.full(u.size, 5.0)]).astype(np.float32)
    layer = map_cloud_to_msg(xyz, None, "slope", 1, susceptibility=np.linspace(0, 1, len(xyz), dtype=np.float32))
    node.on_layer("planar", layer)
    rng = np.random.default_rng(0)
    frame = array_to_compressed(rng.integers(0, 256, (480, 640, 3), dtype=np.uint8), "jpeg", 80, encoding="rgb8")
    topic = node.resolve_topic_name("camera/image_raw/compressed")

    def step(i: int) -> None:
        stamp = 1_000_000_000 + i * 33_333_333
        if i % 300 == 0:
            node.on_layer("planar", layer)
        node.on_camera_info(camera_to_info(cam, stamp))
        st = DiagnosticArray(status=[DiagnosticStatus(name="pose", values=[KeyValue(key="source", value="EDGE")])])
        st.header.stamp = ns_to_stamp(stamp)
        node.on_pose_status(st)
        T = np.eye(4)
        T[0, 3] = 0.1 * np.sin(i / 30.0)
        node.on_pose(matrix_to_pose_cov_stamped(T, np.eye(6) * 1e-4, stamp, "slope"))  # the pose first: drawn
        frame.header.stamp = ns_to_stamp(stamp)
        node.on_compressed(topic, frame)
        node.flush()
        if i % 30 == 0:
            node.diagnostics_message()
        if BURSTS and i % 100 == 0:  # the soak's malformed burst: 10 JPEGs of random bytes
            for k in range(10):
                bad = CompressedImage(format="jpeg", data=rng.integers(0, 256, 2048, dtype=np.uint8).tobytes())
                bad.header.stamp = ns_to_stamp(stamp + k + 1)
                node.on_compressed(topic, bad)
            node.flush()

    return step


BURSTS = False  # --bursts


CORES = {"overlay": overlay_step, "overlay_node": overlay_node_step, "recorder": recorder_step}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("core", choices=sorted(CORES))
    ap.add_argument("--minutes", type=float, default=4.0)
    ap.add_argument("--every", type=float, default=30.0, help="sample period [s]")
    ap.add_argument("--trim", action="store_true", help="malloc_trim(0) before each sample")
    ap.add_argument("--no-tracemalloc", action="store_true", help="RSS only (tracemalloc slows numpy a lot)")
    ap.add_argument("--bursts", action="store_true", help="overlay_node: a malformed burst every 100 frames")
    args = ap.parse_args()
    global BURSTS
    BURSTS = args.bursts
    step = CORES[args.core]()
    libc = ctypes.CDLL("libc.so.6")
    for i in range(30):  # warm: kernels loaded, buffers allocated once
        step(i)
    if not args.no_tracemalloc:
        tracemalloc.start(8)
    first: tracemalloc.Snapshot | None = None
    t0 = time.monotonic()
    next_sample = t0
    i = 30
    rows = []
    while True:
        now = time.monotonic()
        if now >= next_sample:
            if args.trim:
                libc.malloc_trim(0)
            traced = tracemalloc.get_traced_memory()[0] / 2**20 if tracemalloc.is_tracing() else float("nan")
            rows.append((now - t0, i, rss_anon_mb(), traced))
            print(f"t {now - t0:6.0f} s  frames {i:6d}  RssAnon {rows[-1][2]:7.1f} MB  traced {traced:7.2f} MB")
            if first is None and tracemalloc.is_tracing():
                first = tracemalloc.take_snapshot()
            next_sample += args.every
            if now - t0 >= 60.0 * args.minutes:
                break
        step(i)
        i += 1
    if first is not None:
        last = tracemalloc.take_snapshot()
        print("tracemalloc: the allocations that grew most between the first and the last sample")
        for stat in last.compare_to(first, "traceback")[:8]:
            print(f"  {stat.size_diff / 1024:+9.1f} KiB  {stat.count_diff:+6d} blocks  {stat.traceback.format()[-1]}")
    t = np.array([r[0] for r in rows])
    anon = np.array([r[2] for r in rows])
    half = len(rows) // 2
    slope = np.polyfit(t / 3600.0, anon, 1)[0]
    tail = np.polyfit(t[half:] / 3600.0, anon[half:], 1)[0] if len(rows) - half >= 3 else float("nan")
    print(f"RssAnon slope {slope:.1f} MB/h over the run, {tail:.1f} MB/h over its second half")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
