"""``rockar bench view``'s per-frame stage split and tail attribution (pure: no graph, no browser)."""

from __future__ import annotations

import math

from rockar_tools.bench_view import FRAME_COLUMNS, STAGES, frame_stages, query_way, tail_analysis


def _row(cam: float, pose: float, ovl: float, rx: float, tx: float, recv: float, dec: float) -> list[object]:
    # [stamp, decoded, cam_pub, ovl_pub, seq, decode, rx, recv, tx, pose_pub, shown, cam_n, skipped]
    return ["1", dec, cam, ovl, 1, dec - recv, rx, recv, tx, pose, dec + 8.0, 1, 0]


def test_each_stage_is_the_time_between_its_two_stamps_and_the_tail_names_the_slow_stage() -> None:
    assert len(FRAME_COLUMNS) == 13 and [s[0] for s in STAGES][:2] == ["tracker", "renderer"]
    fast = [_row(t, t + 10, t + 20, t + 21, t + 22, t + 25, t + 30) for t in range(0, 900, 33)]
    slow_renderer = [_row(t, t + 10, t + 300, t + 301, t + 302, t + 305, t + 310) for t in (1000, 1033)]
    slow_page = [_row(2000, 2010, 2020, 2021, 2022, 2025, 2200)]
    no_pose = [_row(3000, 3010, 3020, 3021, 3022, 3025, 3030)]
    no_pose[0][9] = None  # a frame whose pose's publication time the node did not have
    rows = fast + slow_renderer + slow_page + no_pose
    st = frame_stages(rows)
    assert st["tracker"][0] == 10 and st["renderer"][0] == 10 and st["view_dds"][0] == 1
    assert st["view_server"][0] == 1 and st["view_socket"][0] == 3 and st["page_decode"][0] == 5
    assert st["page_show"][0] == 8 and st["latency"][0] == 30 and st["upstream"][0] == 20
    assert math.isnan(st["tracker"][-1]) and st["latency"][-1] == 30
    tail = tail_analysis(st, 100.0)
    assert tail["frames"] == 3
    assert tail["dominant_stage"]["renderer"] == 2 and tail["dominant_stage"]["page_decode"] == 1
    assert sum(tail["dominant_stage"].values()) == 3
    assert tail["stage_ms_p50"]["renderer"] == 290
    assert tail_analysis(frame_stages(fast), 100.0) == {"frames": 0, "share_of_frames": 0.0}


def test_a_query_round_trip_is_split_at_the_node_and_the_page() -> None:
    way = query_way([{"way": [0.0, 10.0, 15.0, 40.0, 45.0]}, {"ms": 3.0}, {"way": [0.0, None, 5.0, 9.0, 9.5]}])
    assert list(way["to_node"][:1]) == [10] and list(way["node"][:1]) == [5]
    assert list(way["to_page"]) == [25, 4] and list(way["page"]) == [5, 0.5]
    assert math.isnan(way["to_node"][1])
