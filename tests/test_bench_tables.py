"""The generated bench tables: committed ones match their JSONs; units, aims and report() output."""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import pytest

from rockar_tools import benchutil

BENCH_DIR = Path(__file__).resolve().parents[1] / "docs" / "bench"


def test_committed_tables_match_the_jsons() -> None:
    expected = benchutil.tables_for(BENCH_DIR)
    assert len(expected) == len(list(BENCH_DIR.glob("*.json"))) + 1
    stale = [p.name for p, text in expected.items() if not p.is_file() or p.read_text() != text]
    assert not stale, f"out of date, run `rockar bench table`: {stale}"


@pytest.mark.parametrize(
    "key, unit",
    [
        ("e2e_p95_ms", "ms"),
        ("track_ms_p95", "ms"),
        ("numpy_copy_640_us", "µs"),
        ("record_mb_s", "MB/s"),
        ("rss_growth_mb_per_h_per_node", "MB/h"),
        ("imu_gyro_bias_err_rad_s", "rad/s"),
        ("total_1m_s", "s"),  # "1m" is a million points, not metres
        ("edge_gt_median_m", "m"),
        ("vio_drift_10s_pct_calibrated", "%"),
        ("image_to_msg_640_ratio", ""),
        ("kills", ""),
    ],
)
def test_unit_from_key(key: str, unit: str) -> None:
    assert benchutil.unit_of(key) == unit


@pytest.mark.parametrize(
    "aim, value, met",
    [
        ("≤ 60", 27.3, True),
        ("≤ 60", 60.9, False),
        ("aim <= 0.5 px", 0.6, False),
        ("< 50 (10 000 messages a node)", 1.5, True),
        ("= 0", 0, True),
        ("= 1.0", 1.0, True),
        ("= kills", 10, True),
        ("= kills", 9, False),
        ("<= 3x numpy_copy_640_us", 36.6, True),
        ("<= 3x numpy_copy_640_us", 80.0, False),
        ("true", True, True),
        ("true", False, False),
        ("tens of ms", 22.0, None),
        (">= 0.65, > CENTER, ALL", 0.9, None),  # several clauses: not judged
        ("≤ 60", None, None),  # NaN was written as null
        ("= missing_key", 1.0, None),
    ],
)
def test_aim_met(aim: str, value: object, met: bool | None) -> None:
    assert benchutil.aim_met(aim, value, {"kills": 10, "numpy_copy_640_us": 24.3}) is met


def test_report_writes_json_and_table_but_no_index_where_there_was_none(tmp_path: Path) -> None:
    out = tmp_path / "demo.json"
    benchutil.report(
        {"latency_p95_ms": 70.0, "runs": [1, 2]}, str(out), "rockar bench demo", {"latency_p95_ms": "≤ 60"}
    )
    data = json.loads(out.read_text())
    assert data["latency_p95_ms"] == 70.0
    assert data["_meta"]["aims"] == {"latency_p95_ms": "≤ 60"}
    table = (tmp_path / "demo.md").read_text()
    assert "| `latency_p95_ms` | 70 | ms | ≤ 60 | **missed** |" in table
    assert "| `runs` | 1, 2 |" in table
    assert not (tmp_path / benchutil.INDEX).exists()


def test_report_updates_a_generated_index_and_spares_hand_written_files(tmp_path: Path) -> None:
    (tmp_path / benchutil.INDEX).write_text(benchutil.GENERATED + "\nold\n")
    (tmp_path / "hand.md").write_text("# written by hand\n")
    benchutil.report({"x_s": 1.0}, str(tmp_path / "a.json"), "rockar bench a", {"x_s": "≤ 2"})
    benchutil.report({"y_s": 3.0}, str(tmp_path / "hand.json"), "rockar bench hand")
    index = (tmp_path / benchutil.INDEX).read_text()
    assert "| [a](a.md) |" in index and "1 of 1" in index and "| [hand](hand.md) |" in index
    assert (tmp_path / "hand.md").read_text() == "# written by hand\n"


@pytest.mark.parametrize(
    "doc", ["README.md", "docs/PERFORMANCE.md", "docs/METHOD.md", "docs/bench/HISTORY.md", "docs/validation/*.md"]
)
def test_relative_links_resolve(doc: str) -> None:
    root = BENCH_DIR.parents[1]
    for page in sorted(root.glob(doc)):
        for target in re.findall(r"\]\(([^)#:]+)(?:#[^)]*)?\)", page.read_text()):
            assert (page.parent / target).exists(), f"{page.relative_to(root)} links to missing {target}"


def test_bench_table_fills_the_aims_of_a_json_written_without_them(tmp_path: Path) -> None:
    from rockar_tools import bench_msgs, bench_table

    data = {"dds_640_p95_ms": 12.0, "_meta": {"bench": "rockar bench msgs", "date": "2026-12-12T05:50:28+0000"}}
    (tmp_path / "msgs.json").write_text(json.dumps(data))
    (tmp_path / benchutil.INDEX).write_text(benchutil.GENERATED + "\n")
    args = argparse.Namespace(dir=tmp_path, check=True)
    assert bench_table.run(args) == 1  # aims missing, table missing
    assert bench_table.run(argparse.Namespace(dir=tmp_path, check=False)) == 0
    assert json.loads((tmp_path / "msgs.json").read_text())["_meta"]["aims"] == bench_msgs.AIMS
    assert "| `dds_640_p95_ms` | 12 | ms | <= 10 | **missed** |" in (tmp_path / "msgs.md").read_text()
    assert bench_table.run(args) == 0
