"""In-graph fuzz over DDS (issue 25): every node that subscribes, as its own process, takes raw CDR bytes
of malformed messages (``publisher.publish(bytes)``) on each of its subscriptions — size-lying images
(0x0, 100000x100000 with 1 KB), CameraInfo claiming 100000 px, NaN poses and IMU samples, clouds claiming
50 M points, cut and bit-flipped CDR, random bytes — and then processes good input again, with bounded
memory.  ``rockar bench fuzz`` runs the same with 10 000 messages a node (docs/bench/fuzz.json); the
in-process hypothesis fuzz of the same callbacks is tests/test_fuzz_nodes.py.
"""

from __future__ import annotations

import pytest

from rockar_tools.bench_fuzz import NODES, run_fuzz

pytestmark = pytest.mark.graph


def test_every_subscribing_node_survives_malformed_cdr_and_works_after(ros_env, tmp_path) -> None:
    res = run_fuzz(ros_env, messages=300, workdir=tmp_path)
    nodes = res["nodes"]
    assert set(nodes) == set(NODES)
    for name, r in nodes.items():
        assert r["alive"], f"{name} died under malformed input: {r}"
        assert r["sent"] == 300
        assert r["good_after"], f"{name} processed no good input after the malformed burst: {r}"
        assert r["rss_growth_mb"] < 50, f"{name} grew {r['rss_growth_mb']} MB over 300 malformed messages"
    for name in ("overlay_renderer", "edge_tracker", "vio_fallback"):  # typed subscriptions: problems counted
        assert nodes[name]["problems_counted"] > 0, nodes[name]
    assert res["crashed"] == 0 and res["good_after_all"]
