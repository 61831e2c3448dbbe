"""End-to-end: the committed look-away session through the full graph, each node its own process.

The demo graph (:func:`rockar_tools.demo.build_graph`) replays ``bags/look_away``
(timeline in ``bags/README.md``: init possible 0–1.5 s, target out of view
3.6–9.9 s, back from 10.1 s) at half speed, so a 2-core CI machine keeps up;
the recorder writes everything to a new bag, which the assertions read:

- the edge tracker initialises, and the pose source goes EDGE → VIO → EDGE;
- while the source is EDGE the pose error stays within the tracker's bounds;
- an overlay image is published for every camera frame (after the first second, see below);
- the recorder captured every message the player published (per topic);
- replaying the same bag twice (at once, in two domains) through the edge tracker gives the same poses.
"""

from __future__ import annotations

import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import yaml

from conftest import REPO

BAG = REPO / "bags" / "look_away"
pytestmark = [
    pytest.mark.graph,
    pytest.mark.skipif(not (BAG / "metadata.yaml").is_file(), reason="bags/look_away is not committed"),
]


@pytest.fixture(scope="module")
def prepared(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``rockar prepare all`` on the committed site (discontinuities, susceptibility, template), shared with the
    field view tests and kept between sessions (``tests/support/prepared_site.py``; read-only here)."""
    from tests.support.prepared_site import prepared_committed_site

    return prepared_committed_site(tmp_path_factory)


def run_graph(graph: dict, tmp: Path, env: dict[str, str], timeout: float = 240.0) -> str:
    path = tmp / "graph.yaml"
    path.write_text(yaml.safe_dump(graph))
    res = subprocess.run(
        [sys.executable, "-m", "rockar_tools.cli", "launch", str(path)],
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )
    assert res.returncode == 0, res.stdout[-4000:]
    return res.stdout


def recorded_stamps(bag: Path) -> tuple[list[int], set[int]]:
    """Header stamps of the recorded camera frames (sorted) and of the recorded overlay frames."""
    from rock_msgs_py.pose_msgs import stamp_to_ns
    from rock_tracking.bag import decode, open_bag

    cam: list[int] = []
    ovl: set[int] = set()
    for m in open_bag(bag).messages(["/camera/image_raw/compressed", "/rock/overlay/image/compressed"]):
        stamp = stamp_to_ns(decode(m).header.stamp)
        (cam.append(stamp) if m.topic.startswith("/camera") else ovl.add(stamp))
    return sorted(cam), ovl


def recorded_statuses(bag: Path) -> list[dict[str, str]]:
    """The key/values of every recorded rock/camera_pose/status, in order."""
    from rock_msgs_py import contract as C
    from rock_tracking.bag import decode, open_bag

    return [
        {kv.key: kv.value for kv in decode(m).status[0].values}
        for m in open_bag(bag).messages(["/" + C.TOPIC_CAMERA_POSE_STATUS])
    ]


def source_runs(sources: list[str]) -> list[str]:
    """Collapse a per-pose source sequence into runs: EDGE EDGE VIO VIO EDGE → EDGE VIO EDGE."""
    runs: list[str] = []
    for s in sources:
        if not runs or runs[-1] != s:
            runs.append(s)
    return runs


def test_look_away_session_through_the_full_graph(prepared: Path, tmp_path: Path, ros_env: dict, ros_domain: int):
    from rock_tracking.bag import open_bag
    from rockar_tools.demo import build_graph
    from rockar_tools.session_report import analyse_session

    session = tmp_path / "session_bag"
    graph = build_graph(BAG, prepared, session, ros_domain, rate=0.5)
    log = run_graph(graph, tmp_path, ros_env)
    an = analyse_session(session)

    # the tracker initialised and the arbiter went EDGE -> VIO -> EDGE (NONE may appear in between)
    runs = [s for s in source_runs(an.pose_source) if s != "NONE"]
    assert "EDGE" in runs, (runs, log[-3000:])
    first = runs.index("EDGE")
    assert "VIO" in runs[first:], runs
    assert "EDGE" in runs[runs.index("VIO", first) :], runs
    # the arbiter's status passes on the tracker's inlier ratio (the overlay's status line shows it)
    edge_ratios = [float(kv["inlier_ratio"]) for kv in recorded_statuses(session) if kv["source"] == "EDGE"]
    assert edge_ratios and all(0.0 < r <= 1.0 for r in edge_ratios), edge_ratios[:20]

    # pose error while edge-tracked: within the tracker's bounds (median ≤ 0.5 % of ~6 m, rotation ≤ 0.5°)
    edge = np.array([s == "EDGE" for s in an.err_source])
    assert edge.sum() >= 60
    assert np.median(an.err_trans_m[edge]) <= 0.05
    assert np.median(an.err_rot_deg[edge]) <= 0.5

    # an overlay for every camera frame. The first second is left out: the recorder subscribes to the
    # overlay's topic only once it has discovered that publisher, so the earliest overlays may go
    # unrecorded even though they were published (a start-up limit of discovery, noted in the README).
    assert an.camera_frames == open_bag(BAG).topics["/camera/image_raw/compressed"][1]
    cam, ovl = recorded_stamps(session)
    late_missing = [s for s in cam if s not in ovl and s - cam[0] > 1_000_000_000]
    assert not late_missing, f"{len(late_missing)} camera frames after the first second have no overlay"

    # the recorder kept every message the player published (topics recorded from the source bag)
    source = open_bag(BAG).topics
    recorded = open_bag(session).topics
    for topic in (
        "/camera/image_raw/compressed",
        "/camera/camera_info",
        "/imu/data_raw",
        "/rock/ground_truth/camera_pose",
    ):
        assert recorded[topic][1] == source[topic][1], topic
    # TF recorded with the rest: live from tf_publisher (or synthesised by the recorder without tf2_msgs)
    assert recorded["/tf_static"][1] >= 1
    assert recorded["/tf"][1] >= 0.9 * recorded["/rock/camera_pose"][1], (
        recorded["/tf"],
        recorded["/rock/camera_pose"],
    )


def test_replaying_the_same_bag_gives_the_same_poses(prepared: Path, tmp_path: Path, ros_env: dict, ros_domain: int):
    """The edge tracker alone, fed by the player at a fixed (slow) rate, twice: identical poses.

    The two replays run at the same time, each graph in its own domain (the second from the same worker's
    slice, :mod:`tests.support.domains`): what one run computes cannot depend on the other's timing, and
    the test takes one replay's time instead of two.
    """
    from rock_msgs_py.pose_msgs import pose_cov_stamped_to_matrix, stamp_to_ns
    from rock_tracking.bag import decode, open_bag
    from tests.support.domains import domain_id_for

    template = prepared / "template" / "template.json"
    domains = [ros_domain, domain_id_for(f"{ros_domain}:second replay")]
    if domains[1] == domains[0]:
        domains[1] = domain_id_for(f"{ros_domain}:second replay, again")
    assert domains[1] != domains[0]

    def replay(run: int) -> Path:
        out = tmp_path / f"run{run}"
        work = tmp_path / f"graph{run}"
        work.mkdir()
        graph = {
            "ros_domain_id": domains[run],
            "nodes": [
                {
                    "name": "bag_recorder",
                    "package": "rock_tracking",
                    "executable": "bag_recorder",
                    "parameters": {"output": str(out), "topics": ["rock/edge/pose"]},
                },
                {
                    "name": "edge_tracker",
                    "package": "rock_tracking",
                    "executable": "edge_tracker",
                    "params_file": "pkg://rock_tracking/config/edge_tracker.yaml",
                    # every frame tracked in order (a replay), not the newest only (live)
                    "parameters": {
                        "template_path": str(template),
                        "debug_image": False,
                        "queue_frames": 300,
                        "reliable_input": True,  # a busy moment must not lose a frame of the replay
                    },
                },
                {
                    "name": "bag_player",
                    "package": "rock_tracking",
                    "executable": "bag_player",
                    "parameters": {
                        "bag": str(BAG),
                        "rate": 0.5,
                        "topics": ["camera/image_raw/compressed", "camera/camera_info"],
                        "wait_for_subscribers": 2,
                        # the tracker creates its pose publisher just before it subscribes; the recorder looks
                        # for new topics every 0.5 s: without a delay a slow moment cost it the first poses
                        # (run 2 of a CI run began 18 frames late); with the two graphs starting at once, 1.5 s
                        # was not enough either (a CI-style run lost the first 11 poses of one replay)
                        "start_delay_s": 4.0,
                        "linger_s": 3.0,
                    },
                    "required": True,
                },
            ],
        }
        run_graph(graph, work, {**ros_env, "ROS_DOMAIN_ID": str(domains[run])})
        return out

    with ThreadPoolExecutor(max_workers=2) as pool:
        outs = list(pool.map(replay, range(2)))
    poses = []
    for out in outs:
        got = {}
        for m in open_bag(out).messages(["rock/edge/pose"]):
            msg = decode(m)
            got[stamp_to_ns(msg.header.stamp)] = pose_cov_stamped_to_matrix(msg)[0]
        poses.append(got)
    assert len(poses[0]) >= 60
    common = sorted(set(poses[0]) & set(poses[1]))
    assert len(common) >= 0.95 * max(len(poses[0]), len(poses[1]))
    diff = max(float(np.abs(poses[0][s][:3, 3] - poses[1][s][:3, 3]).max()) for s in common)
    assert diff <= 1e-6
