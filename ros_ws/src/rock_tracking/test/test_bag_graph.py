"""Recorder and player as real node processes (issue 3 §3).

Each test runs on its own random ROS_DOMAIN_ID with localhost discovery, waits
for matching instead of sleeping, always stops its children (SIGINT, then
SIGKILL) and audits /dev/shm for Fast DDS segments it leaked.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from conftest import thread_nices
from rock_msgs_py import rosenv

rosenv.apply()

import contextlib  # noqa: E402
import itertools  # noqa: E402

from bag_graph_support import (  # noqa: E402
    graph_env,
    log_of,
    owned_shm,
    remove_shm,
    ros_node,
    shm_files,
    spin_until,
    stale_new_shm,
    start_node,
    stop,
    unique_namespace,
)
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from rock_msgs_py.contract import QOS_IMU, QOS_LATCHED, QOS_RELIABLE, QOS_SENSOR  # noqa: E402
from rock_msgs_py.image import array_to_compressed, image_to_array  # noqa: E402
from rock_msgs_py.node_base import to_qos  # noqa: E402
from rock_tracking.bag import BagError, BagWriter, open_bag, repair_bag  # noqa: E402
from rock_tracking.bag.playback import interval_errors_ms  # noqa: E402

pytestmark = pytest.mark.graph

T0 = 1_750_000_000_000_000_000


@pytest.fixture
def domain(ros_domain: int):
    """The test's ROS domain (root conftest); on teardown removes the Fast DDS segments our children
    leaked (new since the start and mapped by no live process) and checks none is left."""
    before = shm_files()
    yield ros_domain
    leaked = stale_new_shm(before)
    remove_shm(leaked)  # only new, unused segments: ours (a SIGKILL-ed child leaves them by design)
    assert not stale_new_shm(before)


@pytest.fixture
def ns() -> str:
    """This test's namespace (the conftest domain ids of concurrent runs can collide)."""
    return unique_namespace()


def _imu(i: int):
    from sensor_msgs.msg import Imu

    m = Imu()
    m.header.frame_id = str(i)
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(T0 + i * 5_000_000, 1_000_000_000)
    m.linear_acceleration.z = 9.81 + i * 1e-3
    return m


class DiagWatch:
    """Collects the values the recorder publishes on /diagnostics (1 Hz)."""

    def __init__(self, node) -> None:
        from diagnostic_msgs.msg import DiagnosticArray

        self.values: dict[str, list[int]] = {}
        node.create_subscription(DiagnosticArray, "diagnostics", self._cb, 10)

    def _cb(self, msg) -> None:
        for st in msg.status:
            if st.name.endswith("bag_recorder"):
                for kv in st.values:
                    if kv.key.startswith("count:") or kv.key in ("received", "written", "dropped"):
                        self.values.setdefault(kv.key, []).append(int(kv.value))

    def latest(self, key: str) -> int:
        v = self.values.get(key)
        return v[-1] if v else -1

    def settled(self, key: str, target: int) -> bool:
        """``key`` reached ``target`` and did not change over the last two reports."""
        v = self.values.get(key, [])
        return len(v) >= 2 and v[-1] >= target and v[-1] == v[-2]


def test_recorder_records_every_message_and_latched(tmp_path: Path, domain: int, ns: str) -> None:
    from sensor_msgs.msg import Image, Imu, PointCloud2

    env = graph_env(domain)
    bag_dir = tmp_path / "rec"
    with ros_node("bag_test_pub", domain, ns) as (node, ex):
        # a latched map published before the recorder exists
        latched = node.create_publisher(PointCloud2, "rock/map/planar", to_qos(QOS_LATCHED))
        cloud = PointCloud2(height=1, width=0)
        cloud.header.frame_id = "slope"
        latched.publish(cloud)
        imu_pub = node.create_publisher(Imu, "imu/data_raw", to_qos(QOS_IMU))
        img_pub = node.create_publisher(Image, "camera/image_raw", to_qos(QOS_SENSOR))
        proc = start_node(
            "rock_tracking.nodes.recorder",
            {"output": str(bag_dir), "topics": ["imu/data_raw", "camera/image_raw", "rock/map/planar"]},
            env,
            tmp_path,
            ns=ns,
        )
        try:
            assert spin_until(
                ex,
                lambda: (
                    imu_pub.get_subscription_count() >= 1
                    and img_pub.get_subscription_count() >= 1
                    and latched.get_subscription_count() >= 1
                ),
                30.0,
            ), log_of(proc)
            # warm up until the recorder's reader side has matched too (best effort drops before that)
            diag = DiagWatch(node)
            for _ in range(300):
                warm_img = Image(height=2, width=2, encoding="rgb8", step=6, data=bytes(12))
                warm_img.header.frame_id = "warmup"
                img_pub.publish(warm_img)
                warm_imu = _imu(-1)
                warm_imu.header.frame_id = "warmup"
                imu_pub.publish(warm_imu)
                if spin_until(
                    ex,
                    lambda: (
                        diag.latest(f"count:{ns}/camera/image_raw") >= 1
                        and diag.latest(f"count:{ns}/imu/data_raw") >= 1
                    ),
                    0.1,
                ):
                    break
            n_imu = 300
            n_img = (n_imu + 6) // 7  # one image every 7th IMU sample (~29 Hz)
            rng = np.random.default_rng(11)
            t_next = time.monotonic()
            t_first = time.time_ns()
            for i in range(n_imu):  # 200 Hz IMU, 30 Hz images
                imu_pub.publish(_imu(i))
                if i % 7 == 0 and i // 7 < n_img:
                    img = Image(height=48, width=64, encoding="rgb8", step=64 * 3)
                    img.header.frame_id = str(i // 7)
                    img.data = rng.integers(0, 256, 48 * 64 * 3, dtype=np.uint8).tobytes()
                    img_pub.publish(img)
                t_next += 0.005
                spin_until(ex, lambda t=t_next: time.monotonic() >= t, 1.0, step=0.001)
            # all taken from DDS (counts include >= 1 warm-up each, then stop changing) before SIGINT
            spin_until(
                ex,
                lambda: (
                    diag.settled(f"count:{ns}/camera/image_raw", n_img + 1)
                    and diag.settled(f"count:{ns}/imu/data_raw", n_imu + 1)
                ),
                30.0,
            )
            assert diag.latest("dropped") == 0
            t_last = time.time_ns()
        finally:
            rc = stop(proc, signal.SIGINT)
    assert rc == 0, log_of(proc)
    bag = open_bag(bag_dir)
    total = bag.message_count
    assert bag.topics[f"{ns}/rock/map/planar"] == ("sensor_msgs/msg/PointCloud2", 1)
    imu_msgs = list(bag.messages(["imu/data_raw"]))
    ids = [deserialize_message(m.data, Imu).header.frame_id for m in imu_msgs]
    assert [i for i in ids if i != "warmup"] == [str(i) for i in range(n_imu)]
    # log time = DDS reception, publish time = the publisher's send time (system clock), as rosbag2 records them
    sent = [m for m, i in zip(imu_msgs, ids, strict=True) if i != "warmup"]
    assert all(t_first <= m.publish_time_ns <= m.log_time_ns <= t_last for m in sent)
    assert sum(m.publish_time_ns < m.log_time_ns for m in sent) >= 0.9 * len(sent)  # not one stamp copied
    img_ids = [deserialize_message(m.data, Image).header.frame_id for m in bag.messages(["camera/image_raw"])]
    assert [i for i in img_ids if i != "warmup"] == [str(i) for i in range(n_img)]
    assert bag.topic_info[f"{ns}/imu/data_raw"].qos.reliability == "best_effort"
    assert bag.topic_info[f"{ns}/rock/map/planar"].qos.durability == "transient_local"
    from rosbags.highlevel import AnyReader

    with AnyReader([bag_dir]) as reader:
        assert sum(1 for _ in reader.messages()) == total


def test_sigkilled_recorder_bag_is_readable_after_repair(tmp_path: Path, domain: int, ns: str) -> None:
    from sensor_msgs.msg import Imu

    from rock_tracking.bag import scan_file

    env = graph_env(domain)
    bag_dir = tmp_path / "killed"
    with ros_node("bag_test_pub", domain, ns) as (node, ex):
        pub = node.create_publisher(Imu, "rock/test/imu", to_qos(QOS_RELIABLE))
        shm_before = shm_files()
        proc = start_node(
            "rock_tracking.nodes.recorder",
            {"output": str(bag_dir), "topics": ["rock/test/imu"], "chunk_interval_s": 0.2},
            env,
            tmp_path,
            ns=ns,
        )
        killed_segments: set[str] = set()
        try:
            assert spin_until(ex, lambda: pub.get_subscription_count() >= 1, 30.0), log_of(proc)
            killed_segments = owned_shm(proc.pid, shm_before)  # what SIGKILL will leave behind
            first = 400
            for i in range(first):
                pub.publish(_imu(i))
                spin_until(ex, lambda: False, 0.002, step=0.001)
            # wait (on the file, not a clock) until the idle flush has put all of them into complete chunks
            mcap = bag_dir / "killed_0.mcap"
            assert spin_until(ex, lambda: mcap.exists() and scan_file(mcap).message_count >= first, 30.0)
            for i in range(first, first + 50):  # these may sit in the open chunk when the recorder dies
                pub.publish(_imu(i))
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
        finally:
            stop(proc)
    remove_shm(killed_segments)  # a SIGKILL-ed participant cannot remove its own segments
    assert proc.returncode == -signal.SIGKILL
    with pytest.raises(BagError, match=r"truncated.*repair"):
        open_bag(bag_dir)
    report = repair_bag(bag_dir)
    assert report.metadata_written
    bag = open_bag(bag_dir)
    ids = [int(deserialize_message(m.data, Imu).header.frame_id) for m in bag.messages()]
    assert first <= len(ids) <= first + 50
    assert ids == list(range(len(ids)))  # reliable topic: an exact prefix of what was published


def test_player_timing_bytes_remap_decode_clock(tmp_path: Path, domain: int, ns: str) -> None:
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import CompressedImage, Image, Imu

    rng = np.random.default_rng(7)
    bag_dir = tmp_path / "play"
    intervals = rng.uniform(3e6, 15e6, size=119).astype(np.int64)  # recorded gaps 3-15 ms
    times = np.concatenate([[T0], T0 + np.cumsum(intervals)]).tolist()
    imu_bytes = [serialize_message(_imu(i)) for i in range(len(times))]
    frames = [rng.integers(0, 256, (24, 32, 3), dtype=np.uint8) for _ in range(4)]
    with BagWriter(bag_dir) as w:
        w.add_topic(f"{ns}/imu/data_raw", "sensor_msgs/msg/Imu", QOS_IMU)
        w.add_topic(f"{ns}/camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage", QOS_SENSOR)
        w.add_topic(f"{ns}/rock/extra", "sensor_msgs/msg/Imu", QOS_RELIABLE)
        for i, (t, d) in enumerate(zip(times, imu_bytes)):
            w.write(f"{ns}/imu/data_raw", d, t)
            if i % 30 == 5:
                c = array_to_compressed(frames[i // 30], fmt="png", encoding="rgb8")
                c.header.frame_id = str(i // 30)
                w.write(f"{ns}/camera/image_raw/compressed", serialize_message(c), t + 1)
            if i % 40 == 0:
                w.write(f"{ns}/rock/extra", d, t + 2)

    got_imu: list[tuple[int, bytes]] = []
    got_img: list = []
    got_mono: list = []
    got_comp: list = []
    got_clock: list[int] = []
    env = graph_env(domain)
    with ros_node("bag_test_sub", domain, ns) as (node, ex):
        qos = to_qos(QOS_IMU.with_depth(500))
        node.create_subscription(
            Imu, "imu/replayed", lambda b: got_imu.append((time.monotonic_ns(), bytes(b))), qos, raw=True
        )
        node.create_subscription(Image, "camera/image_raw", got_img.append, to_qos(QOS_SENSOR.with_depth(20)))
        node.create_subscription(Image, "camera/image_mono", got_mono.append, to_qos(QOS_SENSOR.with_depth(20)))
        node.create_subscription(
            CompressedImage, "camera/image_raw/compressed", got_comp.append, to_qos(QOS_SENSOR.with_depth(20))
        )
        node.create_subscription(
            Clock, "/clock", lambda m: got_clock.append(m.clock.sec * 10**9 + m.clock.nanosec), 100
        )
        proc = start_node(
            "rock_tracking.nodes.player",
            {
                "bag": str(bag_dir),
                "topics": ["imu/data_raw", f"{ns}/camera/image_raw/compressed"],  # relative names find {ns}/...
                "remap": [f"{ns}/imu/data_raw:={ns}/imu/replayed"],
                "clock": True,
                "clock_rate_hz": 50.0,
                "decode_mono": True,
                "wait_for_subscribers": 4,
            },
            env,
            tmp_path,
            ns=ns,
        )
        seen_nices: set[int] = set()

        def ended() -> bool:  # also: the nice values of the player's threads while it plays
            seen_nices.update(thread_nices(proc.pid))
            return proc.poll() is not None

        try:
            spin_until(ex, ended, 60.0, step=0.0005)
            spin_until(ex, lambda: False, 0.2, step=0.001)
            assert node.count_publishers(f"{ns}/rock/extra") == 0
        finally:
            rc = stop(proc)
    assert rc == 0, log_of(proc)
    # every IMU message, byte for byte, in order, on the remapped topic
    assert [d for _, d in got_imu] == imu_bytes
    # recorded intervals are kept: compare received vs recorded gaps (robust statistics; no absolute speed)
    errs = interval_errors_ms(times, [t for t, _ in got_imu])
    # (precision is the bench's play_interval_p95_ms; here: the schedule is followed, not burst through,
    # which would make the typical error the mean recorded gap, ~9 ms, even on a heavily loaded machine)
    assert np.median(errs) < 6.0, (np.median(errs), np.percentile(errs, 95))
    # speed: the typical received/recorded interval ratio is 1 (stalls of this shared VM are outliers)
    ratio = np.diff([t for t, _ in got_imu]) / np.diff(times)
    assert 0.8 < np.median(ratio) < 1.25
    # compressed frames are replayed and also republished decoded
    assert len(got_comp) == len(got_img) == 4
    for msg in got_img:
        np.testing.assert_array_equal(image_to_array(msg), frames[int(msg.header.frame_id)])
        assert msg.encoding == "rgb8"
    # ... and as mono8 on image_mono next to it (decode_mono), the luma cv2 computes from the same frame
    assert len(got_mono) == 4
    for msg in got_mono:
        assert msg.encoding == "mono8"
        np.testing.assert_array_equal(
            image_to_array(msg), cv2.cvtColor(frames[int(msg.header.frame_id)], cv2.COLOR_RGB2GRAY)
        )
    # the read-ahead / decode thread ran prefetch_nice (10 in the shipped config) nicer than the rest, which ran at
    # the suite's own nice value
    base = os.nice(0)
    assert {base, min(19, base + 10)} <= seen_nices, seen_nices
    # /clock (a global name: keep the ticks in this bag's time range) runs through bag time
    ours = [c for c in got_clock if times[0] <= c <= times[-1]]
    assert len(ours) >= 10 and ours == sorted(ours)


def test_player_mono_only(tmp_path: Path, domain: int, ns: str) -> None:
    """decode_mono without decode_compressed (the replay graph): the JPEGs go out decoded straight to grey on
    camera/image_mono, and no rgb8 camera/image_raw publisher exists."""
    from sensor_msgs.msg import Image

    rng = np.random.default_rng(3)
    frames = [cv2.GaussianBlur(rng.integers(0, 256, (48, 64, 3), dtype=np.uint8), (5, 5), 0) for _ in range(3)]
    bag_dir = tmp_path / "mono"
    with BagWriter(bag_dir) as w:
        w.add_topic(f"{ns}/camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage", QOS_SENSOR)
        for i, f in enumerate(frames):
            c = array_to_compressed(f, fmt="jpeg", encoding="rgb8", quality=95)
            c.header.frame_id = str(i)
            w.write(f"{ns}/camera/image_raw/compressed", serialize_message(c), T0 + i * 50_000_000)
    got: list = []
    with ros_node("bag_test_mono", domain, ns) as (node, ex):
        node.create_subscription(Image, "camera/image_mono", got.append, to_qos(QOS_SENSOR.with_depth(20)))
        proc = start_node(
            "rock_tracking.nodes.player",
            {
                "bag": str(bag_dir),
                "decode_compressed": False,
                "decode_mono": True,
                "wait_for_subscribers": 1,
                "linger_s": 1.0,
            },
            graph_env(domain),
            tmp_path,
            ns=ns,
        )
        try:
            spin_until(ex, lambda: len(got) == 3, 60.0)
            assert node.count_publishers(f"{ns}/camera/image_raw") == 0
            assert node.count_publishers(f"{ns}/camera/image_mono") == 1
        finally:
            rc = stop(proc)
    assert rc == 0, log_of(proc)
    for msg in got:
        assert msg.encoding == "mono8"
        grey = image_to_array(msg)
        # the JPEG's own luma: within a few grey levels of the luma of the colour decode
        assert grey.shape == (48, 64)
        assert np.abs(grey.astype(int) - cv2.cvtColor(frames[int(msg.header.frame_id)], cv2.COLOR_RGB2GRAY)).mean() < 4


def test_player_exits_2_on_bad_bag(tmp_path: Path, domain: int, ns: str) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    proc = start_node("rock_tracking.nodes.player", {"bag": str(bad)}, graph_env(domain), tmp_path)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(60)
    rc = stop(proc)
    assert rc == 2
    assert "bad.mcap" in log_of(proc) and "not an MCAP file" in log_of(proc)


def test_recorder_sigterm_split_zstd(tmp_path: Path, domain: int, ns: str) -> None:
    from sensor_msgs.msg import Imu

    bag_dir = tmp_path / "zs"
    with ros_node("bag_test_pub", domain, ns) as (node, ex):
        pub = node.create_publisher(Imu, "rock/test/imu", to_qos(QOS_RELIABLE))
        proc = start_node(
            "rock_tracking.nodes.recorder",
            {"output": str(bag_dir), "topics": ["rock/test/imu"], "compression": "zstd", "split_duration_s": 0.5},
            graph_env(domain),
            tmp_path,
            ns=ns,
        )
        try:
            assert spin_until(ex, lambda: pub.get_subscription_count() >= 1, 30.0), log_of(proc)
            diag = DiagWatch(node)
            t_next = time.monotonic()
            for i in range(300):  # 1.5 s at 200 Hz
                pub.publish(_imu(i))
                t_next += 0.005
                spin_until(ex, lambda t=t_next: time.monotonic() >= t, 1.0, step=0.001)
            assert spin_until(ex, lambda: diag.settled(f"count:{ns}/rock/test/imu", 300), 30.0)
        finally:
            rc = stop(proc, signal.SIGTERM)
    assert rc == 0, log_of(proc)
    bag = open_bag(bag_dir)  # closed cleanly: complete summaries and metadata.yaml
    assert len(bag.files) >= 3
    assert bag.message_count == 300
    ids = [int(deserialize_message(m.data, Imu).header.frame_id) for m in bag.messages()]
    assert ids == list(range(300))
    from mcap.reader import make_reader

    with open(bag.files[0], "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert chunks and all(c.compression == "zstd" for c in chunks)


def test_player_loop_and_rate(tmp_path: Path, domain: int, ns: str) -> None:
    from sensor_msgs.msg import Imu

    bag_dir = tmp_path / "loop"
    times = [T0 + i * 20_000_000 for i in range(20)]  # 20 messages 20 ms apart
    with BagWriter(bag_dir) as w:
        w.add_topic(f"{ns}/imu/data_raw", "sensor_msgs/msg/Imu", QOS_IMU)
        for i, t in enumerate(times):
            w.write(f"{ns}/imu/data_raw", serialize_message(_imu(i)), t)
    got: list[tuple[int, int]] = []
    with ros_node("bag_test_sub", domain, ns) as (node, ex):
        node.create_subscription(
            Imu,
            "imu/data_raw",
            lambda m: got.append((time.monotonic_ns(), int(m.header.frame_id))),
            to_qos(QOS_IMU.with_depth(200)),
        )
        proc = start_node(
            "rock_tracking.nodes.player",
            {"bag": str(bag_dir), "loop": True, "rate": 4.0, "wait_for_subscribers": 1},
            graph_env(domain),
            tmp_path,
            ns=ns,
        )
        try:
            assert spin_until(ex, lambda: len(got) >= 50, 60.0, step=0.0005), log_of(proc)
            assert proc.poll() is None  # looping: still running
        finally:
            rc = stop(proc, signal.SIGINT)
    assert rc == 0, log_of(proc)
    ids = [i for _, i in got]
    assert ids[:20] == list(range(20)) and ids[20:40] == list(range(20))  # pass 2 starts again at 0
    # 20 ms recorded at rate 4 -> 5 ms; within a pass the typical gap is a quarter of the recorded one
    gaps = [(b[0] - a[0]) / 1e6 for a, b in itertools.pairwise(got) if b[1] == a[1] + 1]
    assert 3.5 < float(np.median(gaps)) < 7.0
