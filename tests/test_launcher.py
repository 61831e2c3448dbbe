"""rockar launch: graph-file validation, two real node processes, restart, clean shutdown."""

from __future__ import annotations

import argparse
import math
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import pytest
import yaml

from conftest import stop_process, wait_until
from rock_msgs_py import rosenv
from rock_tracking.launcher import (
    STARTUP_MARK,
    Graph,
    GraphError,
    Launcher,
    NodeSpec,
    RestartBackoff,
    RestartPolicy,
    ShmCleaner,
    load_graph,
    resolve_executable,
)

ROCKAR = [sys.executable, "-m", "rockar_tools.cli"]
REPO_ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _private_tempdir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The inline params files of the graphs loaded here go to this test's own directory (graphs that are
    only loaded, not run, are discarded by the tests that check it; nothing reaches the shared /tmp)."""
    d = tmp_path / "tempdir"
    d.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(d))
    return d


def write_graph(tmp_path: Path, graph: dict) -> Path:
    path = tmp_path / "graph.yaml"
    path.write_text(yaml.safe_dump(graph))
    return path


TWO_NODES = {
    "graph": "two_nodes",
    "restart": {"policy": "always", "backoff_s": 0.2, "max_restarts": 3},
    "stop_timeout_s": 10,
    "nodes": [
        {"name": "talker", "module": "tests.support.talker", "parameters": {"rate_hz": 20.0}},
        {
            "name": "monitor",
            "package": "rock_tracking",
            "executable": "topic_monitor",
            "parameters": {"topics": ["camera/image_raw"]},
        },
    ],
}


@pytest.mark.parametrize(
    ("graph", "match"),
    [
        ("nodes: [", "not valid YAML"),
        ({"nodes": []}, "non-empty 'nodes'"),
        ({"nodes": [{"name": "a", "package": "rock_tracking", "executable": "nope"}]}, "has no executable 'nope'"),
        ({"nodes": [{"name": "a", "package": "no_such_pkg", "executable": "x"}]}, "not installed"),
        ({"nodes": [{"name": "a", "module": "m", "params_file": "missing.yaml"}]}, "missing.yaml does not exist"),
        ({"nodes": [{"name": "a", "module": "m", "colour": 1}]}, r"unknown key\(s\) \['colour'\]"),
        ({"nodes": [{"name": "a", "module": "m"}, {"name": "a", "module": "m"}]}, "duplicate node name"),
        ({"nodes": [{"name": "a", "module": "m", "restart": {"policy": "sometimes"}}]}, "restart policy"),
        ({"ros_domain_id": 999, "nodes": [{"name": "a", "module": "m"}]}, "outside 0–232"),
        ({"nodes": [{"name": "a", "module": "m", "nice": 25}]}, r"'nice' = 25 must be an integer 0..19"),
        ({"nodes": [{"name": "a", "module": "m", "standby": "yes"}]}, r"standby = 'yes' must be true or false"),
        ({"nodes": [{"name": "a", "module": "m", "nice": "low"}]}, r"'nice' = 'low' must be an integer"),
        # every setting type- and range-checked (issue 25): the key, the value and an example of a fix
        (
            {"restart": {"max_restarts": "five"}, "nodes": [{"name": "a", "module": "m"}]},
            r"restart.max_restarts = 'five' must be an integer >= 0 .*e\.g\. max_restarts: 5",
        ),
        ({"restart": {"max_restarts": 2.5}, "nodes": [{"name": "a", "module": "m"}]}, "max_restarts = 2.5"),
        ({"restart": {"max_restarts": True}, "nodes": [{"name": "a", "module": "m"}]}, "max_restarts = True"),
        (
            {"restart": {"backoff_s": float("nan")}, "nodes": [{"name": "a", "module": "m"}]},
            r"restart.backoff_s = nan must be a number >= 0 .*e\.g\. backoff_s: 0.5",
        ),
        ({"restart": {"backoff_s": -1}, "nodes": [{"name": "a", "module": "m"}]}, "backoff_s = -1"),
        (
            {"restart": {"backoff_s": 4, "backoff_max_s": 1}, "nodes": [{"name": "a", "module": "m"}]},
            "backoff_max_s = 1 is below backoff_s = 4",
        ),
        ({"restart": {"window_s": 0}, "nodes": [{"name": "a", "module": "m"}]}, r"window_s = 0 must be a number > 0"),
        ({"restart": {"reset_after_s": -5}, "nodes": [{"name": "a", "module": "m"}]}, r"reset_after_s = -5 must be"),
        ({"nodes": [{"name": "a", "module": "m", "restart": {"backoff_max_s": "8s"}}]}, "backoff_max_s = '8s'"),
        ({"stop_timeout_s": -1, "nodes": [{"name": "a", "module": "m"}]}, r"stop_timeout_s = -1 must be a number > 0"),
        ({"stop_timeout_s": float("nan"), "nodes": [{"name": "a", "module": "m"}]}, "stop_timeout_s = nan"),
        ({"stop_timeout_s": "10", "nodes": [{"name": "a", "module": "m"}]}, "stop_timeout_s = '10'"),
        ({"ros_domain_id": 4.5, "nodes": [{"name": "a", "module": "m"}]}, "ros_domain_id 4.5 is not an integer"),
        ({"ros_domain_id": True, "nodes": [{"name": "a", "module": "m"}]}, "ros_domain_id True is not an integer"),
        ({"namespace": 5, "nodes": [{"name": "a", "module": "m"}]}, "namespace = 5 must be a string"),
        ({"nodes": [{"name": "a", "module": "m", "required": "yes"}]}, "required = 'yes' must be true or false"),
        ({"nodes": [{"name": "a", "module": "m", "args": "--x"}]}, "args = '--x' must be a list"),
        ({"nodes": [{"name": "a", "module": "m", "env": ["A=1"]}]}, "env = .* must be a mapping"),
        ({"nodes": [{"name": "a", "module": "m", "remap": {"a": 5}}]}, "remap = .* must be a mapping"),
        ({"nodes": [{"name": "a", "module": 5}]}, "module = 5 must be a string"),
    ],
)
def test_bad_graph_files_are_rejected_before_start(tmp_path: Path, graph: object, match: str) -> None:
    path = tmp_path / "graph.yaml"
    path.write_text(graph if isinstance(graph, str) else yaml.safe_dump(graph))
    with pytest.raises(GraphError, match=match):
        load_graph(path)


def test_inline_params_files_are_removed(tmp_path: Path, _private_tempdir: Path) -> None:
    """The temporary params files of inline parameters: removed when a later node makes the graph invalid,
    by Graph.discard, and after ``rockar launch --check``."""
    node = {"name": "a", "module": "m", "parameters": {"x": 1}}
    bad = write_graph(tmp_path, {"nodes": [node, {"name": "b", "module": "m", "nice": 25}]})
    with pytest.raises(GraphError, match="'nice' = 25"):
        load_graph(bad)
    assert list(_private_tempdir.iterdir()) == []
    graph = load_graph(write_graph(tmp_path, {"nodes": [node, {**node, "name": "b"}]}))
    files = [pf for n in graph.nodes for pf in n.params_files]
    assert len(files) == 2 and all(Path(f).exists() for f in files)
    graph.discard()
    assert list(_private_tempdir.iterdir()) == []
    from rock_tracking import launcher

    args = argparse.Namespace(graph=str(write_graph(tmp_path, {"nodes": [node]})), check=True)
    assert launcher.run(args) == 0
    assert list(_private_tempdir.iterdir()) == []


def test_graph_commands_carry_params_remaps_and_namespace(tmp_path: Path) -> None:
    params = tmp_path / "p.yaml"
    params.write_text(yaml.safe_dump({"talker": {"ros__parameters": {"rate_hz": 5.0}}}))
    graph = load_graph(
        write_graph(
            tmp_path,
            {
                "ros_domain_id": 77,
                "namespace": "tablet",
                "nodes": [
                    {
                        "name": "talker",
                        "module": "tests.support.talker",
                        "params_file": "p.yaml",
                        "remap": {"camera/image_raw": "cam/image"},
                    }
                ],
            },
        ),
        environ={"ROS_DOMAIN_ID": "5"},
    )
    (node,) = graph.nodes
    assert node.env["ROS_DOMAIN_ID"] == "77"  # the file wins over the environment
    assert not rosenv.network_mode(node.env).remote  # the field default: loopback only (rosenv.network_mode)
    cmd = " ".join(node.command)
    assert "__node:=talker" in cmd and "__ns:=/tablet" in cmd and "camera/image_raw:=cam/image" in cmd
    assert f"--params-file {params.resolve()}" in cmd
    assert node.env["FASTRTPS_DEFAULT_PROFILES_FILE"].endswith("fastdds_profile.xml")


def test_nice_is_kept_for_after_the_start_up(tmp_path: Path) -> None:
    """``nice`` is applied by the launcher once the node is ready (tests/test_startup.py), not with nice(1):
    the command is the plain one."""
    g = load_graph(
        write_graph(tmp_path, {"nodes": [{"name": "rec", "module": "m", "nice": 5}, {"name": "b", "module": "m"}]})
    )
    rec, b = g.nodes
    assert (rec.nice, b.nice) == (5, 0)
    assert rec.command[:3] == b.command[:3] == [sys.executable, "-m", "m"]


def test_inline_parameters_expand_home_and_variables(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HOME", "/home/geo")
    monkeypatch.setenv("ROCK_T", "site")
    entry = {"name": "a", "module": "m", "parameters": {"p": "~/x/$ROCK_T", "l": ["$ROCK_T"], "n": 3}}
    graph = load_graph(write_graph(tmp_path, {"nodes": [entry]}))
    (pf,) = graph.nodes[0].params_files
    values = yaml.safe_load(Path(pf).read_text())["/**"]["ros__parameters"]
    assert values == {"p": "/home/geo/x/site", "l": ["site"], "n": 3}


def test_shipped_tablet_graph_is_valid() -> None:
    graph = load_graph(REPO_ROOT / "ros_ws" / "src" / "rock_tracking" / "config" / "graph_tablet.yaml")
    names = {n.name for n in graph.nodes}
    assert {"camera_imu_ingest", "edge_tracker", "vio_fallback", "overlay_renderer", "bag_recorder"} <= names
    assert not rosenv.network_mode(graph.env).remote  # the field default keeps traffic local
    assert graph.env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(rosenv.PROFILE_FILE)
    assert all(n.params_files for n in graph.nodes)
    # the tracker and the VIO take the ingest node's grey frames (publish_mono), which the recorder leaves out
    mono = {n.name for n in graph.nodes if "camera/image_raw:=camera/image_mono" in n.command}
    assert mono == {"edge_tracker", "vio_fallback"}
    graph.discard()


class LaunchRun:
    """``rockar launch`` as a subprocess with its output collected line by line."""

    def __init__(self, graph: Path, env: dict[str, str]) -> None:
        self.proc = subprocess.Popen(
            [*ROCKAR, "launch", str(graph)], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        self.lines: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line)

    def pids(self, name: str) -> list[int]:
        return [int(m.group(1)) for ln in list(self.lines) if (m := re.search(rf"started {name} \(pid (\d+)\)", ln))]


def monitor_count(probe_msgs: list) -> int:
    """Latest ``/camera/image_raw.count`` the monitor node reported in its diagnostics."""
    for arr in reversed(probe_msgs):
        for status in arr.status:
            if status.name.endswith("monitor"):
                for kv in status.values:
                    if kv.key == "/camera/image_raw.count":
                        return int(kv.value)
    return 0


@pytest.mark.graph
def test_two_node_graph_runs_restarts_and_stops_cleanly(tmp_path: Path, ros_env: dict, ros_probe) -> None:
    from diagnostic_msgs.msg import DiagnosticArray

    diags = ros_probe.subscribe("/diagnostics", DiagnosticArray, qos=10)
    run = LaunchRun(write_graph(tmp_path, TWO_NODES), ros_env)
    try:
        # a message crosses from the talker process to the monitor process
        wait_until(lambda: monitor_count(diags) >= 5, timeout=30)
        (talker_pid,) = wait_until(lambda: run.pids("talker"), timeout=5)
        monitor_pids = run.pids("monitor")
        assert talker_pid not in monitor_pids  # separate processes

        # kill the talker: the launcher restarts it and messages flow again
        os.kill(talker_pid, signal.SIGKILL)
        wait_until(lambda: len(run.pids("talker")) == 2, timeout=15)
        assert run.pids("talker")[1] != talker_pid
        before = monitor_count(diags)
        wait_until(lambda: monitor_count(diags) >= before + 5, timeout=30)
        assert run.pids("monitor") == monitor_pids  # the other node was left alone

        # SIGINT: every child stops, the launcher exits 0
        run.proc.send_signal(signal.SIGINT)
        assert run.proc.wait(timeout=30) == 0
        assert any("all nodes stopped" in ln for ln in run.lines)
        for pid in run.pids("talker")[1:] + monitor_pids:
            with pytest.raises(ProcessLookupError):
                os.kill(pid, 0)
    finally:
        stop_process(run.proc)


@pytest.mark.graph
def test_required_node_exit_stops_the_graph(tmp_path: Path, ros_env: dict) -> None:
    graph = {
        "restart": {"policy": "never"},
        "nodes": [
            {"name": "talker", "module": "tests.support.talker", "parameters": {"exit_after": 5}, "required": True},
            {"name": "monitor", "package": "rock_tracking", "executable": "topic_monitor"},
        ],
    }
    run = LaunchRun(write_graph(tmp_path, graph), ros_env)
    try:
        assert run.proc.wait(timeout=60) == 0
        assert any("it is required: stopping the graph" in ln for ln in run.lines)
    finally:
        stop_process(run.proc)


@pytest.mark.graph
def test_crashing_node_gives_up_after_the_restart_limit(tmp_path: Path, ros_env: dict) -> None:
    """The launcher's exit status tells the truth: a node that gave up makes it exit 1, naming the node, its
    exit code and its last output line (it exited 0 before issue 25)."""
    graph = {
        "restart": {"policy": "on-failure", "max_restarts": 2, "backoff_s": 0.1},
        "nodes": [
            {"name": "talker", "module": "tests.support.talker", "parameters": {"exit_after": 1, "exit_code": 3}}
        ],
    }
    run = LaunchRun(write_graph(tmp_path, graph), ros_env)
    try:
        assert run.proc.wait(timeout=60) == 1
        assert len(run.pids("talker")) == 3  # first start + 2 restarts
        assert any("restart limit reached" in ln for ln in run.lines)
        (failed,) = [ln for ln in run.lines if "FAILED: node talker" in ln]
        assert "gave up after 2 restart(s)" in failed and "exit code 3" in failed
        assert "; last output: " in failed  # the node's last words
    finally:
        stop_process(run.proc)


def test_check_names_the_file_the_key_the_value_and_the_fix(tmp_path: Path, capsys) -> None:
    from rock_tracking import launcher

    path = write_graph(tmp_path, {"restart": {"max_restarts": "five"}, "nodes": [{"name": "a", "module": "m"}]})
    assert launcher.run(argparse.Namespace(graph=str(path), check=True)) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "max_restarts = 'five'" in err and "e.g. max_restarts: 5" in err


def test_graph_that_cannot_start_exits_non_zero_naming_each_node(tmp_path: Path, ros_env: dict) -> None:
    """Every node fails at start (a missing module, a missing executable): exit 1 and each node named with
    why; before issue 25 the launcher said nothing of it and exited 0."""
    graph = {
        "restart": {"policy": "on-failure", "max_restarts": 1, "backoff_s": 0.0},
        "nodes": [
            {"name": "ghost", "module": "no_such_module_25"},
            {"name": "nonode", "module": "tests.support.sleeper", "args": [0, 4]},
        ],
    }
    run = LaunchRun(write_graph(tmp_path, graph), ros_env)
    try:
        assert run.proc.wait(timeout=60) == 1
        text = "".join(run.lines)
        ghost = r"FAILED: node ghost: gave up .*exit code 1; last output: .*No module named no_such_module_25"
        assert re.search(ghost, text), text
        assert re.search(r"FAILED: node nonode: gave up .*exit code 4", text), text
        assert "2 of 2 node(s) failed (ghost, nonode)" in text
    finally:
        stop_process(run.proc)


def _alive(pid: int) -> bool:
    """The process exists and is no zombie."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def _sleeper_pids(run: LaunchRun, n: int) -> list[tuple[int, int]]:
    """(node pid, grandchild pid) of the ``n`` sleeper nodes, once all have reported them."""
    found = [
        tuple(map(int, m.groups()))
        for ln in list(run.lines)
        if (m := re.search(r"sleeper pid (\d+) grandchild pid (\d+)", ln))
    ]
    return found if len(found) >= n else []


SLEEPERS = {
    "restart": {"policy": "never"},
    "stop_timeout_s": 5,
    "nodes": [
        {"name": "s1", "module": "tests.support.sleeper"},
        {"name": "s2", "module": "tests.support.sleeper", "nice": 3},
    ],
}


def test_supervisor_killed_by_sigkill_leaves_no_node_running(tmp_path: Path, ros_env: dict) -> None:
    run = LaunchRun(write_graph(tmp_path, SLEEPERS), ros_env)
    try:
        pids = wait_until(lambda: _sleeper_pids(run, 2), timeout=30)
        nodes = [p for p, _ in pids]
        assert all(_alive(p) for p in nodes)
        run.proc.kill()  # SIGKILL: no handler runs in the launcher
        run.proc.wait(timeout=10)
        wait_until(lambda: not any(_alive(p) for p in nodes), timeout=10)
    finally:
        stop_process(run.proc)
        for _, g in _sleeper_pids(run, 2):  # the nodes' own children are theirs to end (and orphaned here)
            if _alive(g):
                os.kill(g, signal.SIGKILL)


def test_stop_and_crash_kill_the_whole_process_group(tmp_path: Path, ros_env: dict) -> None:
    """What a node started (here a ``sleep``) goes with it: when the node crashes and leaves it behind, and when
    the graph is stopped."""
    graph = {
        **SLEEPERS,
        "nodes": [*SLEEPERS["nodes"], {"name": "crash", "module": "tests.support.sleeper", "args": [0.5, 3]}],
    }
    run = LaunchRun(write_graph(tmp_path, graph), ros_env)
    try:
        pids = wait_until(lambda: _sleeper_pids(run, 3), timeout=30)
        wait_until(lambda: any("crash exited with code 3" in ln for ln in run.lines), timeout=20)
        crash_child = [g for p, g in pids if p == run.pids("crash")[0]]
        wait_until(lambda: not _alive(crash_child[0]), timeout=10)
        assert all(_alive(g) for p, g in pids if g not in crash_child)
        run.proc.send_signal(signal.SIGINT)
        assert run.proc.wait(timeout=30) == 1  # the crashed node (policy never) is reported
        assert not [pid for pair in pids for pid in pair if _alive(pid)]
        assert any("FAILED: node crash: ended (exit code 3" in ln for ln in run.lines)
    finally:
        stop_process(run.proc)
        for pair in _sleeper_pids(run, 3):
            for pid in pair:
                if _alive(pid):
                    os.kill(pid, signal.SIGKILL)


def test_backoff_doubles_per_quick_crash_and_resets_after_a_healthy_run() -> None:
    """Times injected [s]: crashes right after each start double the delay up to backoff_max_s; a node that
    stayed up reset_after_s before it ended restarts after backoff_s again (the soak's kills minutes apart
    were waiting up to 8 s before)."""
    b = RestartBackoff(RestartPolicy(backoff_s=0.5, backoff_max_s=8.0, reset_after_s=10.0))
    now, delays = 100.0, []
    for _ in range(6):  # each run lasts 1 s
        b.started(now)
        now += 1.0
        delays.append(b.next_delay(now))
        now += delays[-1]
    assert delays == [0.5, 1.0, 2.0, 4.0, 8.0, 8.0]
    b.started(now)
    assert b.next_delay(now + 9.99) == 8.0  # not yet a healthy run
    b.started(now + 20.0)
    assert b.next_delay(now + 30.0) == 0.5  # up 10 s: back to the first back-off
    b.started(now + 31.0)
    assert b.next_delay(now + 32.0) == 1.0  # and doubling again from there


def test_a_zero_backoff_stays_zero() -> None:
    b = RestartBackoff(RestartPolicy(backoff_s=0.0, backoff_max_s=0.0))
    b.started(0.0)
    assert [b.next_delay(1.0), b.next_delay(2.0)] == [0.0, 0.0]


def test_shm_cleaner_runs_in_the_background_and_coalesces_requests() -> None:
    entered, release = threading.Event(), threading.Event()
    calls: list[int] = []

    def clean() -> None:
        calls.append(1)
        entered.set()
        release.wait(60)

    cleaner = ShmCleaner(clean, lambda msg: None)
    cleaner.request()  # returns while the clean is still running
    assert entered.wait(60) and not release.is_set()
    cleaner.request()
    cleaner.request()  # both during the first run: one more run after it
    release.set()
    wait_until(lambda: cleaner.runs == 2, timeout=60)
    cleaner.close()
    assert cleaner.runs == 2 and len(calls) == 2


def test_shm_cleaner_survives_a_failing_clean() -> None:
    logged: list[str] = []

    def clean() -> None:
        raise OSError("fastdds vanished")

    cleaner = ShmCleaner(clean, logged.append)
    cleaner.request()
    wait_until(lambda: cleaner.runs == 1, timeout=60)
    cleaner.close()
    assert logged == ["shared-memory clean failed: OSError('fastdds vanished')"]


# first run: the node kills itself with SIGKILL (as the soak does); the restarted node stays up
KILLED_ONCE = """import os, pathlib, signal, sys, time
mark = pathlib.Path(sys.argv[1])
if not mark.exists():
    mark.touch()
    os.kill(os.getpid(), signal.SIGKILL)
time.sleep(120)
"""


class _Lines:
    def __init__(self) -> None:
        self.lines: list[str] = []

    def write(self, text: str) -> int:
        self.lines.extend(text.splitlines())
        return len(text)

    def flush(self) -> None:
        pass


def test_a_killed_node_restarts_while_its_shm_clean_still_runs(tmp_path: Path) -> None:
    """The restart path does not wait for the shared-memory clean (~1.4 s with fastdds): here the clean of the
    killed node's segments is held until the node has been restarted."""
    release = threading.Event()
    calls: list[int] = []

    def clean() -> None:
        calls.append(1)
        if len(calls) == 2:  # the restart path's clean (the first is the launcher's start-up clean)
            release.wait(60)

    env = {**os.environ, "ROS_DOMAIN_ID": "0"}  # no ROS here: a plain process
    cmd = [sys.executable, "-c", KILLED_ONCE, str(tmp_path / "mark")]
    spec = NodeSpec("selfkill", cmd, env, False, RestartPolicy(policy="on-failure", backoff_s=0.0))
    out = _Lines()
    launcher = Launcher(Graph("t", tmp_path / "g.yaml", [spec], env, 10.0), out, clean)  # type: ignore[arg-type]
    codes: list[int] = []
    runner = threading.Thread(target=lambda: codes.append(launcher.run()))
    runner.start()
    try:
        wait_until(lambda: sum("started selfkill" in ln for ln in out.lines) == 2, timeout=60)
        wait_until(lambda: len(calls) == 2, timeout=60)  # the restart path's clean, still held
        assert any("selfkill exited with code -9; restarting in 0.0 s" in ln for ln in out.lines)
    finally:
        release.set()
        launcher.request_stop()
        runner.join(60)
    assert codes == [0] and len(calls) == 3  # start-up, restart path (background), final


def test_a_console_script_node_reports_how_long_its_imports_took() -> None:
    """The launcher's wrapper of a console-script node prints one ``[startup]`` line once the node's module is
    imported (the soak splits a restart into the launcher's delay, the imports and the rest with it)."""
    cmd = resolve_executable("rockar_tools", "rockar", "test")
    out = subprocess.run([*cmd, "--help"], capture_output=True, text=True, timeout=120, check=True).stdout
    first = out.splitlines()[0]
    m = re.fullmatch(re.escape(STARTUP_MARK) + r" imports done ([0-9.]+) s after exec, [0-9.]+ s CPU", first)
    assert m is not None, out[:500]
    assert 0.0 < float(m[1]) < 120.0
    assert "usage" in out.lower()  # and then the console script ran


def test_a_console_script_node_does_not_load_coverage_unless_a_coverage_run_asks() -> None:
    """numba imports coverage.py whenever it is installed (70 ms of CPU per numba node start): the wrapper keeps
    it out of a node process, except under a coverage run (COVERAGE_PROCESS_START)."""
    cmd = resolve_executable("rock_tracking", "topic_monitor", "test")
    probe = "import numba.misc.coverage_support as c\nprint('coverage', c.coverage_available)\nsys.exit(0)"
    code = cmd[2].replace("sys.exit(_m())", probe)
    env = {k: v for k, v in os.environ.items() if k != "COVERAGE_PROCESS_START"}
    out = subprocess.run([*cmd[:2], code], capture_output=True, text=True, timeout=120, check=True, env=env)
    assert out.stdout.splitlines()[-1] == "coverage False", out.stdout[-500:]
    env["COVERAGE_PROCESS_START"] = "/nonexistent/.coveragerc"
    out = subprocess.run([*cmd[:2], code], capture_output=True, text=True, timeout=120, check=True, env=env)
    assert out.stdout.splitlines()[-1] == "coverage True", out.stdout[-500:]


def test_process_age_counts_from_the_exec() -> None:
    code = "import time; time.sleep(0.5); from rock_msgs_py.rosenv import process_age_s; print(process_age_s())"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert 0.5 <= float(out.stdout) < 120.0
    assert math.isnan(rosenv.process_age_s(Path("/nonexistent/stat")))
