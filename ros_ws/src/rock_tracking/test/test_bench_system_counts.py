"""``rockar bench system``'s frame accounting (issue 10 §3) on a hand-made session bag: a camera frame
without an overlay of its stamp is dropped, start-up and shut-down margins are left out, and a looped
bag's repeated stamps are matched one overlay per frame; the latency in 10 s windows shows a slow spell."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import CompressedImage

from rock_msgs_py import contract as C
from rock_tracking.bag import BagWriter
from rock_tracking.view.server import ServerConfig, ViewServer
from rockar_tools.bench_system import (
    ViewClient,
    _dropped_frames,
    _Sampler,
    _stage_latency_series,
    machine_probe,
    steady_cpu,
    wait_view_url,
    window_p95,
)

S = 1_000_000_000


def _jpeg(stamp_ns: int) -> bytes:
    msg = CompressedImage(format="jpeg", data=b"\xff\xd8")
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, S)
    return serialize_message(msg)


def _bag(path: Path, frames: list[tuple[int, int]], overlays: list[tuple[int, int]]) -> Path:
    """frames / overlays: (stamp, receive time) [ns]."""
    cam, ovl = "/" + C.TOPIC_IMAGE_COMPRESSED, "/" + C.TOPIC_OVERLAY_COMPRESSED
    with BagWriter(path) as w:
        w.add_topic(cam, "sensor_msgs/msg/CompressedImage")
        w.add_topic(ovl, "sensor_msgs/msg/CompressedImage")
        events = [(t, cam, s) for s, t in frames] + [(t, ovl, s) for s, t in overlays]
        for t, topic, s in sorted(events):
            w.write(topic, _jpeg(s), t)
    return path


def test_dropped_frames_counts_the_middle_and_matches_loops(tmp_path: Path) -> None:
    period = S // 25
    # 10 s at 25 Hz; the stamps repeat after 5 s (a bag replayed in a loop)
    frames = [((i % 125) * period + 7 * S, 100 * S + i * period) for i in range(250)]
    lost = {5, 60, 61, 200, 245}  # 5: before the first overlay, 245: in the last second; neither counts
    overlays = [(s, t + 30_000_000) for i, (s, t) in enumerate(frames) if i >= 10 and i not in lost]
    assert _dropped_frames(_bag(tmp_path / "b", frames, overlays)) == 3
    # the first pass's overlays cannot stand in for the second pass's frames (125..224 are in the window)
    overlays = [(s, t + 30_000_000) for i, (s, t) in enumerate(frames) if 10 <= i < 125]
    assert _dropped_frames(_bag(tmp_path / "c", frames, overlays)) == 100


def test_latency_per_window_shows_a_slow_spell(tmp_path: Path) -> None:
    period = S // 25
    frames = [(i * period + 7 * S, 100 * S + i * period) for i in range(750)]  # 30 s at 25 Hz
    # 20 ms everywhere, 80 ms during 12-18 s of the run (a slow spell of the machine)
    lat = [80_000_000 if 12 * S <= i * period < 18 * S else 20_000_000 for i in range(750)]
    overlays = [(s, t + d) for (s, t), d in zip(frames, lat)]
    t, ms = _stage_latency_series(_bag(tmp_path / "w", frames, overlays), C.TOPIC_OVERLAY_COMPRESSED)
    assert len(t) == 750 and t[0] == 0.0 and abs(t[-1] - 749 * 0.04) < 1e-6
    assert sorted(set(ms.round(3))) == [20.0, 80.0]
    assert window_p95(t, ms) == [20.0, 80.0, 20.0]  # windows 0-10, 10-20, 20-30 s
    assert window_p95(t[:10], ms[:10]) == []  # too few frames for a window


def test_machine_probe_times_a_fixed_unit_of_work() -> None:
    p = machine_probe(seconds=0.3, unit_ms=1.0)
    assert set(p) == {"unit_ms_median", "unit_ms_p99", "unit_ms_max", "stalled_share"}
    # ordered statistics of the timed units (their size in ms depends on the machine's speed right now: a
    # CI run once measured a 0.29 ms median, its sizing having fallen in a stall, so no bound on it here)
    assert 0.0 < p["unit_ms_median"] <= p["unit_ms_p99"] <= p["unit_ms_max"]
    assert 0.0 <= p["stalled_share"] <= 1.0


def test_steady_cpu_leaves_out_the_start_up() -> None:
    samples = _Sampler(launcher=None)
    samples.cpu = {"renderer": [180.0, 150.0, 40.0, 42.0, 44.0], "monitor": [90.0, 3.0]}
    samples.cpu_t_ns = {"renderer": [1 * S, 2 * S, 5 * S, 6 * S, 7 * S], "monitor": [1 * S, 6 * S]}
    steady = steady_cpu(samples, first_overlay_ns=3 * S, after_s=2.0)
    assert steady == {"renderer": 42.0, "monitor": 3.0}  # the samples from 5 s on
    assert steady_cpu(samples, None) == {}  # no overlay: no steady state
    # a node whose samples all fall in the start-up has no steady figure
    assert "monitor" not in steady_cpu(samples, first_overlay_ns=5 * S, after_s=2.0)


def test_view_client_takes_and_acknowledges_every_frame(tmp_path: Path) -> None:
    """The bench's stand-in page: it finds the running view by its view.json and acknowledges each frame, so
    the server keeps sending past its ``max_inflight`` window (a client that did not ack would get 2)."""

    class _Launcher:
        def pids(self) -> dict[str, int]:
            return {"field_view": os.getpid()}

    srv = ViewServer(ServerConfig(port=0, max_inflight=2), lambda c: {})
    srv.start()
    try:
        (tmp_path / "view.json").write_text(json.dumps({"url": f"http://127.0.0.1:{srv.port}/", "pid": os.getpid()}))
        client = ViewClient(tmp_path, _Launcher())
        client.start()
        deadline = time.monotonic() + 20
        while srv.n_clients < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        for i in range(12):
            srv.publish_frame({"stamp_ns": str(i)}, b"\xff\xd8")
            while client.frames <= i and time.monotonic() < deadline:
                time.sleep(0.005)
        client.close()
    finally:
        srv.stop()
    assert client.error == ""
    assert client.frames == 12 == srv.stats.frames_sent


def test_view_client_reports_a_view_that_never_starts(tmp_path: Path) -> None:
    class _Launcher:
        def pids(self) -> dict[str, int]:
            return {}

    with pytest.raises(RuntimeError, match="did not start within"):
        wait_view_url(tmp_path, _Launcher(), timeout=0.3)
