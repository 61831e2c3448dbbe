"""Issue 25 §7: the soak bench in 90 seconds — the look-away recording looped through the whole graph, one node
(seeded choice) SIGKILL-ed at 50 s and the recorder at 60 s (half-way, moved clear of the other kill), malformed
bursts every 30 s.

Behaviour asserted, not speed: every killed node publishes again, the recorder's bags hold every message
it had reported received (after repair), overlays keep coming, and the JSON has the issue's keys.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support.prepared_site import prepared_committed_site

pytestmark = pytest.mark.graph

KEYS = (
    "soak_minutes",
    "kills",
    "recovered",
    "recovery_s_max",
    "overlay_gap_max_s",
    "rss_growth_mb_per_h",
    "recorded_lost",
    "recorder_gap_s",
)


def test_short_soak_recovers_every_kill_and_loses_no_recorded_message(
    tmp_path: Path, tmp_path_factory: pytest.TempPathFactory, ros_env: dict, ros_domain: int
) -> None:
    # the session's shared prepared site (every stage cached there: the bench's own prepare only reads it)
    prepared = prepared_committed_site(tmp_path_factory)
    out = tmp_path / "soak.json"
    cmd = [sys.executable, "-m", "rockar_tools.cli", "bench", "soak", "--minutes", "1.5", "--kill-every", "50"]
    cmd += ["--burst-every", "30", "--seed", "3", "--rss-warmup", "30", "--domain", str(ros_domain), "--json", str(out)]
    cmd += ["--prepared", str(prepared)]
    proc = subprocess.run(cmd, env=ros_env, capture_output=True, text=True, timeout=480, check=False)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    res = json.loads(out.read_text())
    assert all(k in res for k in KEYS)
    assert res["kills"] == 2 and [k["node"] for k in res["kill_log"]].count("bag_recorder") == 1
    assert res["recovered"] == res["kills"], res["kill_log"]
    assert math.isfinite(res["recovery_s_max"]) and math.isfinite(res["recorder_gap_s"])
    assert res["recorded_lost"] == 0
    assert len(res["bags"]) == 2 and all(b["messages"] > 0 for b in res["bags"])
    assert res["malformed_sent"] > 0 and res["overlay_frames"] > 0
    # overlays came back after each kill (a gap is bounded by the recovery timeout, not the run)
    assert res["overlay_gap_max_s"] < 60.0
    assert res["soak_minutes"] >= 1.4
    # each restart split: the launcher's delay, the new process's imports (its [startup] line), its first output
    for k in res["kill_log"]:
        assert k["restart_s"] is not None and k["import_s"] is not None and k["import_s"] > 0, k
        assert k["import_s"] < k["recovery_s"], k
    # private memory is the headline slope; all resident pages beside it
    assert set(res["mem_growth_mb_per_h_per_field"]) == {"VmRSS", "RssAnon", "RssFile", "RssShmem"}
    assert res["rss_growth_mb_per_h"] == max(res["mem_growth_mb_per_h_per_field"]["RssAnon"].values())
