"""Player / recorder cores and the bag CLIs, without a ROS graph (issue 3 §3)."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from rock_msgs_py import rosenv

rosenv.apply()

from rock_msgs_py.contract import QOS_IMU, QOS_LATCHED, QOS_RELIABLE, QOS_SENSOR, QosSpec  # noqa: E402
from rock_tracking.bag import BagError, BagWriter, open_bag  # noqa: E402
from rock_tracking.bag.playback import (  # noqa: E402
    Pacer,
    PlayOptions,
    Prefetcher,
    bag_messages_from,
    interval_errors_ms,
    parse_remaps,
    set_timer_slack,
    sleep_until,
)
from rock_tracking.bag.recording import ThreadedRecorder  # noqa: E402

T0 = 1_600_000_000_000_000_000


def _bag(path: Path, n: int = 50, dt_ns: int = 10_000_000) -> Path:
    with BagWriter(path) as w:
        w.add_topic("a", "std_msgs/msg/String", QOS_RELIABLE)
        w.add_topic("b", "std_msgs/msg/String", QOS_SENSOR)
        for i in range(n):
            w.write("a" if i % 2 == 0 else "b", bytes([0, 1, 0, 0, 2, 0, 0, 0, 65 + i % 26, 0]), T0 + i * dt_ns)
    return path


def test_sleep_until_reaches_target_and_honours_stop() -> None:
    target = time.monotonic() + 0.02
    assert sleep_until(target)
    assert time.monotonic() >= target
    stop = threading.Event()
    stop.set()
    assert not sleep_until(time.monotonic() + 3600.0, stop)
    assert sleep_until(time.monotonic() - 1.0, stop)  # already due: no waiting, True


def test_pacer_is_never_early_and_learns_how_late_sleeps_wake() -> None:
    set_timer_slack(1000)  # as the player's timing thread does
    pacer = Pacer(spin_s=0.002)
    assert 0.0 < pacer.overshoot_s <= 0.002  # before any sleep: a typical overshoot within the window
    t = time.monotonic()
    for i in range(1, 41):
        target = t + i * 0.003
        assert pacer.wait_until(target)
        assert time.monotonic() >= target  # never early, whatever the estimate
    # the estimate follows what the sleeps really overshot: a positive figure that stays within the window
    # (a falling estimate needs sleeps that wake < 2 ms late, which even this shared VM manages most of the time)
    assert 0.0 <= pacer.overshoot_s <= 0.002
    stop = threading.Event()
    stop.set()
    assert not pacer.wait_until(time.monotonic() + 3600.0, stop)
    assert pacer.wait_until(time.monotonic() - 1.0, stop)  # already due: True without waiting
    sleep_only = Pacer(spin_s=0.0)
    target = time.monotonic() + 0.01
    assert sleep_only.wait_until(target) and time.monotonic() >= target and sleep_only.overshoot_s >= 0.0


def _wait_for(cond, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.005)
    return cond()


def test_prefetcher_refills_in_bursts(tmp_path: Path) -> None:
    """The prefetch thread fills the buffer, then waits until half of it was taken (not one read per get)."""
    bag = open_bag(_bag(tmp_path / "burst", n=40))
    calls: list[int] = []
    pf = Prefetcher(lambda: bag.messages(), lambda m: calls.append(m.log_time_ns) or m.log_time_ns, depth=8)
    try:
        # 8 buffered, the 9th transformed and waiting for room
        assert _wait_for(lambda: len(calls) == 9)
        got = [pf.get() for _ in range(3)]  # 5 left: above half, the thread stays asleep
        time.sleep(0.2)
        assert len(calls) == 9
        got.append(pf.get())  # 4 left = half: it wakes and fills up again (9th + 3 more, then the 13th waits)
        assert _wait_for(lambda: len(calls) == 13)
        while (item := pf.get()) is not None:
            got.append(item)
        assert got == [T0 + i * 10_000_000 for i in range(40)]  # every message, in order
        assert pf.get() is StopIteration
    finally:
        pf.stop()


def test_interval_errors_oracle() -> None:
    rng = np.random.default_rng(2)
    rec = np.cumsum(rng.integers(1_000_000, 9_000_000, 30)).tolist()
    act = [t // 2 + int(rng.integers(-100, 100)) for t in rec]
    got = interval_errors_ms(rec, act, rate=2.0)
    ref = []
    for i in range(1, len(rec)):  # obviously-correct loop
        ref.append(abs((act[i] - act[i - 1]) - (rec[i] - rec[i - 1]) / 2.0) / 1e6)
    np.testing.assert_allclose(got, ref)
    assert max(got) < 0.001


def test_options_remaps_and_selection(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="rate"):
        PlayOptions(rate=0).validate("x")
    with pytest.raises(BagError, match="offset"):
        PlayOptions(start_offset_s=-1).validate("x")
    assert parse_remaps(["imu/data_raw:=imu/replayed", ""]) == (("/imu/data_raw", "/imu/replayed"),)
    with pytest.raises(BagError, match="FROM:=TO"):
        parse_remaps(["nonsense"])
    bag = open_bag(_bag(tmp_path / "s"))
    all_msgs = list(bag_messages_from(bag, PlayOptions()))
    assert len(all_msgs) == 50
    later = list(bag_messages_from(bag, PlayOptions(start_offset_s=0.2)))
    assert [m.log_time_ns for m in later] == [T0 + i * 10_000_000 for i in range(20, 50)]
    only_b = list(bag_messages_from(bag, PlayOptions(topics=("b",))))
    assert {m.topic for m in only_b} == {"/b"} and len(only_b) == 25


def test_prefetcher_passes_transform_and_errors(tmp_path: Path) -> None:
    bag = open_bag(_bag(tmp_path / "p", n=10))
    pf = Prefetcher(lambda: bag.messages(), lambda m: (m.log_time_ns, len(m.data)), depth=4, passes=2)
    items = []
    while True:
        item = pf.get()
        if item is StopIteration:
            break
        items.append(item)
    pf.stop()
    assert items.count(None) == 2 and len(items) == 22
    assert items[:10] == [(T0 + i * 10_000_000, 10) for i in range(10)]

    def bad(_m):
        raise ValueError("boom")

    pf = Prefetcher(lambda: bag.messages(), bad)
    with pytest.raises(ValueError, match="boom"):
        for _ in range(100):
            if pf.get() is StopIteration:
                break
    pf.stop()


def test_threaded_recorder_counts_and_drops(tmp_path: Path) -> None:
    rec = ThreadedRecorder(tmp_path / "t", chunk_size=4096)
    rec.add_topic("x", "std_msgs/msg/String", QOS_RELIABLE)
    payload = bytes([0, 1, 0, 0, 2, 0, 0, 0, 65, 0])

    def producer(k: int) -> None:
        for i in range(200):
            rec.submit("x", payload, T0 + k * 1000 + i * 1_000_000)

    threads = [threading.Thread(target=producer, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    rec.close()
    assert rec.stats.received == rec.stats.written == 800 and rec.stats.dropped == 0
    assert open_bag(tmp_path / "t").topics == {"/x": ("std_msgs/msg/String", 800)}

    # the writer thread drains in batches (batch_s) or wakes per message (0): the same bag either way
    for batch_s in (0.0, 0.05):
        one = ThreadedRecorder(tmp_path / f"b{batch_s}", chunk_size=4096, batch_s=batch_s)
        one.add_topic("x", "std_msgs/msg/String", QOS_RELIABLE)
        for i in range(50):
            assert one.submit("x", payload, T0 + i * 1_000_000)
        one.close()
        msgs = list(open_bag(tmp_path / f"b{batch_s}").messages())
        assert [m.log_time_ns for m in msgs] == [T0 + i * 1_000_000 for i in range(50)]

    # a queue too small for a burst drops (and counts) instead of blocking the producer
    small = ThreadedRecorder(tmp_path / "s", max_queue_mb=0.001)  # 1000 bytes
    small.add_topic("y", "std_msgs/msg/String", QOS_RELIABLE)
    big = bytes([0, 1, 0, 0]) + (600).to_bytes(4, "little") + b"a" * 599 + b"\0"
    gate = threading.Event()
    real_write = small.writer.write

    def slow_write(*args, **kwargs):  # a stalled disk: the writer thread waits for the gate
        gate.wait(10.0)
        return real_write(*args, **kwargs)

    small.writer.write = slow_write
    results = [small.submit("y", big, T0 + i) for i in range(20)]
    gate.set()
    small.close()
    s = small.stats
    # 610 B messages in a 1000 B queue: the first is queued, the other 19 are dropped while the disk stalls
    assert results == [True] + [False] * 19
    assert (s.received, s.written, s.dropped) == (20, 1, 19)
    assert open_bag(tmp_path / "s").message_count == s.written


def test_recorder_qos_choice() -> None:
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    from rock_tracking.nodes.recorder import default_qos, offered_qos, subscription_qos

    assert default_qos("/camera/image_raw") == QOS_SENSOR
    assert default_qos("imu/data_raw") == QOS_SENSOR
    assert default_qos("/rock/map/planar") == QOS_LATCHED
    assert default_qos("rock/template/edges") == QOS_LATCHED
    assert default_qos("/rock/edge/pose") == QOS_RELIABLE

    def info(rel, dur, depth=0):
        return SimpleNamespace(qos_profile=SimpleNamespace(reliability=rel, durability=dur, depth=depth))

    R, B = ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT
    V, L = DurabilityPolicy.VOLATILE, DurabilityPolicy.TRANSIENT_LOCAL
    assert offered_qos([]) is None
    # one best-effort publisher forces a best-effort subscription (a reliable one would not match it)
    assert offered_qos([info(R, V), info(B, V)]) == QosSpec("best_effort", "volatile", 10)
    # latched only when every publisher is latched
    assert offered_qos([info(R, L, 1), info(R, L, 1)]) == QosSpec("reliable", "transient_local", 1)
    assert offered_qos([info(R, L), info(R, V)]).durability == "volatile"
    sub = subscription_qos(QOS_IMU)
    assert sub.reliability == B and sub.durability == V and sub.depth >= 200
    sub = subscription_qos(QOS_LATCHED)
    assert sub.reliability == R and sub.durability == L


def _cli(argv: list[str], capsys) -> tuple[int, str, str]:
    from rockar_tools.cli import main

    rc = main(argv)
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_cli_info_repair_and_play_errors(tmp_path: Path, capsys) -> None:
    bag_dir = _bag(tmp_path / "c", n=40)
    rc, out, _ = _cli(["bag", "info", str(bag_dir), "--json"], capsys)
    assert rc == 0
    info = json.loads(out)
    assert info["message_count"] == 40 and {t["name"]: t["count"] for t in info["topics"]} == {"/a": 20, "/b": 20}
    assert info["files"][0]["path"] == "c_0.mcap" and not info["truncated"]
    rc, out, _ = _cli(["bag", "info", str(bag_dir)], capsys)
    assert rc == 0 and "/a" in out and "std_msgs/msg/String" in out

    # cut the file: info refuses and points to repair; repair recovers; info works again
    f = bag_dir / "c_0.mcap"
    data = f.read_bytes()
    f.write_bytes(data[: len(data) - 200])
    rc, _, err = _cli(["bag", "info", str(bag_dir)], capsys)
    assert rc == 2 and "c_0.mcap" in err and "repair" in err
    rc, out, _ = _cli(["bag", "info", str(bag_dir), "--truncated", "--json"], capsys)
    assert rc == 0 and json.loads(out)["truncated"]
    rc, out, _ = _cli(["bag", "repair", str(bag_dir)], capsys)
    assert rc == 0 and "repaired" in out
    assert open_bag(bag_dir).message_count == 40  # the summary was cut, not the chunk

    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x00" * 64)
    rc, _, err = _cli(["play", str(bad)], capsys)
    assert rc == 2 and "bad.mcap" in err and "not an MCAP" in err
    rc, _, err = _cli(["bag", "repair", str(bad)], capsys)
    assert rc == 2 and "bad.mcap" in err


def test_bench_cdr_patching_matches_rclpy() -> None:
    """The bench publisher patches stamp and sequence number into pre-serialized CDR."""
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import Image, Imu

    from rockar_tools.bench_sensors import _patch, _template, seq_of

    img = Image(height=2, width=3, encoding="rgb8", step=9, data=bytes(range(18)))
    data, off = _template(img)
    for seq, stamp in ((0, 0), (7, 1_700_000_000_123_456_789), (123456, 5)):
        out = deserialize_message(_patch(data, off, seq, stamp), Image)
        assert (out.header.stamp.sec, out.header.stamp.nanosec) == divmod(stamp, 1_000_000_000)
        assert out.header.frame_id == f"{seq:010d}" and bytes(out.data) == bytes(range(18))
        assert seq_of(_patch(data, off, seq, stamp)) == seq
    imu = Imu()
    imu.header.frame_id = "warmup"
    assert seq_of(serialize_message(imu)) is None
