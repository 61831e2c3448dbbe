"""The soak bench's pure parts (issue 25 §7): memory sampling and slopes, the import times from the log."""

from __future__ import annotations

from pathlib import Path

import pytest

from rockar_tools.bench_soak import (
    Kill,
    Probe,
    _kill_entry,
    _kill_events,
    import_times,
    read_mem_mb,
    rss_per_process,
    rss_slopes,
    rss_spans,
    startup_stages,
    taken_over,
)

STATUS = """Name:\tpython
VmPeak:\t  900000 kB
VmRSS:\t  409600 kB
RssAnon:\t  204800 kB
RssFile:\t  102400 kB
RssShmem:\t  102400 kB
Threads:\t12
"""


def test_read_mem_mb_splits_resident_memory_and_skips_zombies(tmp_path: Path) -> None:
    (tmp_path / "7").mkdir()
    (tmp_path / "7" / "status").write_text(STATUS)
    assert read_mem_mb(7, tmp_path) == {"VmRSS": 400.0, "RssAnon": 200.0, "RssFile": 100.0, "RssShmem": 100.0}
    (tmp_path / "8").mkdir()  # a zombie's status has no memory lines
    (tmp_path / "8" / "status").write_text("Name:\tpython\nState:\tZ (zombie)\n")
    assert read_mem_mb(8, tmp_path) == {}
    assert read_mem_mb(9, tmp_path) == {}  # gone


def test_the_slope_is_of_private_memory_not_of_shared_segments_being_touched() -> None:
    """A node whose Fast DDS segments' pages fill up (RssShmem, bounded by the segments) while its heap stays
    flat grows in VmRSS but not in the headline slope; a heap that grows is reported, samples of the first
    ``warmup_s`` and of shorter-lived processes left out."""
    flat_heap = [(60.0 * m, {"VmRSS": 300.0 + 2 * m, "RssAnon": 200.0, "RssShmem": 2.0 * m}) for m in range(31)]
    leaking = [(60.0 * m, {"VmRSS": 300.0 + m, "RssAnon": 200.0 + m, "RssShmem": 0.0}) for m in range(31)]
    early_spike = [(60.0 * m, {"VmRSS": 100.0, "RssAnon": 500.0 if m < 2 else 100.0}) for m in range(31)]
    short = [(t, {"VmRSS": 9e3, "RssAnon": 9e3 + t}) for t in range(5)]
    series = {"renderer": {1: flat_heap}, "recorder": {2: short, 3: leaking}, "player": {4: early_spike}}
    anon = rss_slopes(series, warmup_s=120.0)
    assert anon["renderer"] == pytest.approx(0.0, abs=1e-6)
    assert anon["recorder"] == pytest.approx(60.0)  # 1 MB/min
    assert anon["player"] == pytest.approx(0.0, abs=1e-6)
    total = rss_slopes(series, warmup_s=120.0, key="VmRSS")
    assert total["renderer"] == pytest.approx(120.0)
    spans = rss_spans(series, warmup_s=120.0)
    assert spans["recorder"]["RssAnon"] == [202.0, 230.0, 28.0]


def test_every_process_of_a_node_gets_its_own_slope_and_trace() -> None:
    """A node restarted at 600 s: its first process is flat, the restarted one steps up 12 MB over its first 4
    minutes and is then flat (a warm-up: after a 300 s warm-up its slope is ~0), a third one leaks 1 MB/min."""
    first = [(10.0 * k, {"RssAnon": 200.0}) for k in range(61)]
    step = [(600.0 + 10.0 * k, {"RssAnon": 210.0 + min(k, 24) * 0.5}) for k in range(91)]
    leak = [(1600.0 + 10.0 * k, {"RssAnon": 200.0 + k / 6.0}) for k in range(61)]
    series = {"renderer": {30: step, 20: first, 40: leak}}
    rows = rss_per_process(series, warmup_s=300.0, t0=0.0, every_s=60.0)["renderer"]
    assert [r["pid"] for r in rows] == [20, 30, 40]  # in start order
    assert rows[0]["slope_mb_per_h"] == pytest.approx(0.0, abs=1e-6)
    assert rows[1]["slope_mb_per_h"] == pytest.approx(0.0, abs=1e-6) and rows[1]["start_s"] == 600.0
    assert rows[1]["RssAnon_mb_every_60s"][:5] == [210.0, 213.0, 216.0, 219.0, 222.0]
    assert rows[2]["slope_mb_per_h"] == pytest.approx(60.0)
    # with the warm-up too short for the restarted process, its step shows as a slope
    assert rss_per_process(series, warmup_s=60.0, t0=0.0)["renderer"][1]["slope_mb_per_h"] > 20


def test_kill_schedule_first_kill_and_recorder_half_way() -> None:
    assert _kill_events(0.0, 600.0, 200.0) == [(200.0, "node"), (300.0, "recorder"), (400.0, "node")]
    assert _kill_events(0.0, 600.0, 1000.0, first_kill=30.0) == [(30.0, "node"), (300.0, "recorder")]


def test_a_renderer_kill_row_says_when_the_map_was_back() -> None:
    """The restarted renderer shows its first frames plain until its layers are indexed: the kill's row has the
    new process's first_map_overlay_s (from its diagnostics, reported after it started), other nodes None."""
    probe = Probe()
    probe.map_overlays = [(5.0, 40.0), (12.0, 1.8)]  # the old process's report, then the new one's
    probe.saw("overlay_renderer", data=True)
    k = Kill("overlay_renderer", t_kill=9.0, wall_kill=0.0, pid=1, new_pid=2, t_started=10.0, t_recovered=11.0)
    assert _kill_entry(k, 0.0, probe, {}, set())["first_map_overlay_s"] == 1.8
    late = Kill("overlay_renderer", t_kill=19.0, wall_kill=0.0, pid=2, new_pid=3, t_started=20.0)
    assert _kill_entry(late, 0.0, probe, {}, set())["first_map_overlay_s"] is None  # not reported yet
    vio = Kill("vio_fallback", t_kill=9.0, wall_kill=0.0, pid=4, new_pid=5, t_started=10.0)
    assert _kill_entry(vio, 0.0, probe, {}, set())["first_map_overlay_s"] is None


def test_import_times_belong_to_the_process_started_last_under_that_name() -> None:
    log = [
        "[launch] started edge_tracker (pid 10)",
        "[launch] started vio_fallback (pid 11)",
        "[vio_fallback] [startup] imports done 2.50 s after exec",
        "[edge_tracker] [startup] imports done 5.93 s after exec",
        "[edge_tracker] [INFO] something else",
        "[launch] started edge_tracker (pid 12)",
        "[edge_tracker] [startup] imports done 1.25 s after exec",
        "[launch] started topic_monitor (pid 13)",
    ]
    assert import_times(log) == {10: 5.93, 11: 2.5, 12: 1.25}


def test_startup_stages_split_each_process_start() -> None:
    log = [
        "[launch] started tf_publisher (pid 20)",
        "[tf_publisher] [startup] imports done 0.52 s after exec, 0.41 s CPU",
        "[tf_publisher] [startup] node ready 0.81 s after exec, 0.55 s CPU (rclpy.init 0.05 s, node 0.21 s)",
        "[launch] started tf_publisher (pid 21)",
        "[tf_publisher] [startup] imports done 6.30 s after exec, 0.44 s CPU",
        "[tf_publisher] [startup] first diagnostics 7.75 s after exec, 0.61 s CPU",
        "[other] [startup] node ready 1.00 s after exec, 1.00 s CPU",  # a node never started: ignored
    ]
    assert startup_stages(log) == {
        20: {"import_s": 0.52, "import_cpu_s": 0.41, "ready_s": 0.81, "ready_cpu_s": 0.55},
        21: {"import_s": 6.3, "import_cpu_s": 0.44, "first_diag_s": 7.75, "first_diag_cpu_s": 0.61},
    }
    assert import_times(log) == {20: 0.52, 21: 6.3}


def test_a_standby_s_lines_stay_apart_until_it_takes_over() -> None:
    """The standby's own start-up lines (labelled NAME~standby) do not count for the running node; once it takes
    over, its lines belong to it and it is known as a standby."""
    log = [
        "[launch] started overlay_renderer (pid 30)",
        "[overlay_renderer] [startup] imports done 1.50 s after exec, 0.80 s CPU",
        "[launch] standby of overlay_renderer (pid 31) started",
        "[overlay_renderer~standby] [startup] imports done 2.40 s after exec, 0.79 s CPU",
        "[overlay_renderer~standby] [startup] standby ready 3.10 s after exec, 1.31 s CPU",
        "[launch] started overlay_renderer (pid 31) from its standby",
        "[overlay_renderer] [startup] standby taken over 60.20 s after exec, 1.31 s CPU",
        "[overlay_renderer] [startup] node ready 60.90 s after exec, 1.50 s CPU (rclpy.init 0.00 s, node 0.40 s)",
    ]
    stages = startup_stages(log)
    assert stages[30] == {"import_s": 1.5, "import_cpu_s": 0.8}
    assert stages[31] == {"takeover_s": 60.2, "takeover_cpu_s": 1.31, "ready_s": 60.9, "ready_cpu_s": 1.5}
    assert taken_over(log) == {31}
