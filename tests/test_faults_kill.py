"""Issue 10 §4: SIGKILL each node of a running graph under ``rockar launch``.

The launcher must start each killed node again (a new PID) and its output must flow again; the killed
recorder's bag stays readable after repair. After SIGINT to the launcher no process of the graph and
(``graph`` marker) no Fast DDS segment is left.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path
from typing import Any

import psutil
import pytest
import yaml

from conftest import stop_process, wait_until
from tests.support.fault_kit import LaunchRun, build_graph, diag_values

pytestmark = pytest.mark.graph


def _alive(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def test_sigkill_each_node_restarts_and_the_graph_recovers(
    tmp_path: Path, ros_env: dict, ros_domain: int, ros_probe
) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import Image, PointCloud2
    from std_msgs.msg import String

    from rock_msgs_py import contract as C
    from rock_msgs_py.node_base import to_qos
    from rock_tracking.bag import open_bag, repair_bag

    reliable = to_qos(C.QOS_RELIABLE)
    boxes = {
        "camera_imu_ingest": ros_probe.subscribe(C.TOPIC_IMAGE, Image),
        "edge_tracker": ros_probe.subscribe(C.TOPIC_EDGE_STATUS, DiagnosticArray, qos=reliable),
        "vio_fallback": ros_probe.subscribe(C.TOPIC_CAMERA_POSE_STATUS, DiagnosticArray, qos=reliable),
        "overlay_renderer": ros_probe.subscribe(C.TOPIC_OVERLAY, Image),
        "susceptibility_map_server": ros_probe.subscribe(C.TOPIC_MAP_PLANAR, PointCloud2, qos=to_qos(C.QOS_LATCHED)),
        "bag_player": ros_probe.subscribe("/replay/chatter", String, qos=reliable),
    }
    diags = ros_probe.subscribe("/diagnostics", DiagnosticArray, qos=100)
    # the recorder and the monitor show their work in diagnostics: count only reports of a live process
    boxes["bag_recorder"] = []
    boxes["topic_monitor"] = []

    def diag_box_update() -> None:
        for name, key in (("bag_recorder", "received"), ("topic_monitor", "/camera/image_raw.count")):
            v = diag_values(diags, name).get(key)
            if v is not None and int(v) > 0 and (not boxes[name] or boxes[name][-1] != int(v)):
                boxes[name].append(int(v))  # one entry per change of the counter

    run = LaunchRun(build_graph(tmp_path, ros_domain), ros_env, cwd=tmp_path)  # the recorder writes rockar_<time>/ here
    try:

        def flowing(name: str, n0: int, by: int = 2) -> bool:
            assert run.proc.poll() is None, run.text()
            diag_box_update()
            return len(boxes[name]) >= n0 + by

        for name in boxes:
            wait_until(lambda name=name: flowing(name, 0, 1), timeout=90)
        first_pids = {name: run.pids(name)[0] for name in boxes}
        assert len(set(first_pids.values())) == len(boxes)  # separate processes
        recorder_bag = tmp_path / diag_values(diags, "bag_recorder")["output"]  # relative to the cwd
        wait_until(
            lambda: any(
                s.status and s.status[0].values and s.status[0].values[0].value == "TRACKING"
                for s in list(boxes["edge_tracker"])
            ),
            timeout=30,
        )

        killed: set[str] = set()
        for name in boxes:
            os.kill(run.pids(name)[-1], signal.SIGKILL)
            wait_until(lambda name=name: len(run.pids(name)) == 2, timeout=20)
            if name in ("bag_recorder", "topic_monitor"):
                diags.clear()  # forget the killed process's reports
                boxes[name].clear()
            n0 = len(boxes[name])

            def recovered(name: str = name, n0: int = n0) -> bool:
                return flowing(name, n0, 1 if name == "susceptibility_map_server" else 2)

            recovered.__name__ = f"{name} flowing again after its SIGKILL"  # named in the failure
            try:
                wait_until(recovered, timeout=60)
            except pytest.fail.Exception as exc:  # which node, and what the launcher saw
                pytest.fail(f"{exc}\n--- launch output, last 4000 characters ---\n{run.text()[-4000:]}")
            # only the killed nodes were restarted: every other node kept its process
            killed.add(name)
            for other in boxes:
                assert len(run.pids(other)) == (2 if other in killed else 1), (other, run.text()[-3000:])
        # the restarted tracker re-initialises
        n0 = len(boxes["edge_tracker"])
        wait_until(
            lambda: any(s.status[0].values[0].value == "TRACKING" for s in list(boxes["edge_tracker"])[n0:]), timeout=30
        )
        all_pids = [pid for name in boxes for pid in run.pids(name)]
        assert all(len(run.pids(name)) == 2 for name in boxes), run.text()

        run.proc.send_signal(signal.SIGINT)
        assert run.proc.wait(timeout=60) == 0, run.text()
        assert "all nodes stopped" in run.text()
    finally:
        stop_process(run.proc)

    wait_until(lambda: not [p for p in all_pids if _alive(p)], timeout=10)
    orphans = [p.pid for p in psutil.process_iter(["environ"]) if _of_this_graph(p, ros_domain, tmp_path)]
    assert not orphans, f"processes of the graph left after shutdown: {orphans}"

    # the killed recorder's bag is readable as it is (truncated) and after repair
    with open_bag(recorder_bag, allow_truncated=True) as bag:
        n_truncated = sum(1 for _ in bag.messages())
    assert n_truncated > 0
    repair_bag(recorder_bag)
    with open_bag(recorder_bag) as bag:
        assert sum(1 for _ in bag.messages()) >= n_truncated
        assert "/camera/image_raw" in bag.topics
    # the restarted recorder wrote a second, complete bag
    bags = [
        p
        for p in tmp_path.iterdir()
        if p.is_dir() and (p / "metadata.yaml").is_file() and p != recorder_bag and p.name.startswith("rockar_")
    ]
    assert bags, sorted(p.name for p in tmp_path.iterdir())
    with open_bag(bags[0]) as bag:
        assert bag.topics.get("/camera/image_raw", ("", 0))[1] > 0


def _of_this_graph(p: Any, domain: int, tmp: Path) -> bool:
    try:
        env = p.info.get("environ") or {}
        cmd = " ".join(p.cmdline())
    except (psutil.Error, OSError):
        return False
    return env.get("ROS_DOMAIN_ID") == str(domain) and ("rock_" in cmd or str(tmp) in cmd) and p.pid != os.getpid()


def test_recorder_with_a_fixed_output_keeps_recording_after_sigkill(
    tmp_path: Path, ros_env: dict, ros_domain: int
) -> None:
    """A graph file names the bag (``output: session``): after a crash the restarted recorder must record
    again (to a new bag or a new split) instead of failing on the existing directory."""
    out = tmp_path / "session"
    graph = {
        "ros_domain_id": ros_domain,
        "restart": {"policy": "always", "backoff_s": 0.2, "max_restarts": 2},
        "nodes": [
            {"name": "talker", "module": "tests.support.talker", "parameters": {"rate_hz": 20.0}},
            {
                "name": "bag_recorder",
                "package": "rock_tracking",
                "executable": "bag_recorder",
                "parameters": {"output": str(out), "topics": ["camera/image_raw"], "chunk_interval_s": 0.2},
            },
        ],
    }
    path = tmp_path / "graph.yaml"
    path.write_text(yaml.safe_dump(graph))
    run = LaunchRun(path, ros_env, cwd=tmp_path)
    try:
        wait_until(lambda: run.pids("bag_recorder") and "recording /camera/image_raw" in run.text(), timeout=60)
        time.sleep(1.0)  # let it write a chunk or two (the bag's content is what is checked)
        os.kill(run.pids("bag_recorder")[0], signal.SIGKILL)
        wait_until(lambda: len(run.pids("bag_recorder")) >= 2, timeout=20)
        # the restarted recorder must get as far as recording (not exit on the existing directory)
        try:
            wait_until(lambda: run.text().count("recording /camera/image_raw") >= 2, timeout=15)
        except BaseException:
            print(run.text())
            raise
    finally:
        run.proc.send_signal(signal.SIGINT)
        run.proc.wait(timeout=60)
        stop_process(run.proc)
