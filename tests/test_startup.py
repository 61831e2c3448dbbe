"""Node start-up and the restart path (issue 25 §7: a killed node is back within 5 s; docs/startup.md).

- a new RockNode publishes its first diagnostics as soon as a reader matched, not a period later;
- run_node prints its start-up stages (the soak bench splits each restart with them);
- the launcher handles a node's end at once (no polling tick), starts a ``nice`` node at its own priority and
  lowers it (every thread) once the node is ready, and runs the shared-memory clean at the lowest priority.
"""

from __future__ import annotations

import io
import os
import re
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from conftest import stop_with_output, thread_nices, wait_until
from rock_msgs_py import rosenv

rosenv.apply()

import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402

from rock_msgs_py.node_base import RockNode  # noqa: E402
from rock_tracking import launcher as launcher_mod  # noqa: E402
from rock_tracking.launcher import READY_MARK, Graph, Launcher, NodeSpec, RestartPolicy, ShmCleaner  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


class _Lines:
    """A text stream keeping the lines written to it (the launcher's output)."""

    def __init__(self) -> None:
        self.lines: list[str] = []
        self._lock = threading.Lock()

    def write(self, text: str) -> int:
        with self._lock:
            self.lines.extend(text.splitlines())
        return len(text)

    def flush(self) -> None:
        pass

    def count(self, needle: str) -> int:
        with self._lock:
            return sum(needle in ln for ln in self.lines)


def _run_launcher(specs: list[NodeSpec], tmp_path: Path) -> tuple[Launcher, _Lines, threading.Thread, list[int]]:
    env = {**os.environ, "ROS_DOMAIN_ID": "0"}  # plain processes: no ROS here
    out = _Lines()
    launcher = Launcher(Graph("t", tmp_path / "g.yaml", specs, env, 10.0), out, lambda: None)  # type: ignore[arg-type]
    codes: list[int] = []
    runner = threading.Thread(target=lambda: codes.append(launcher.run()), daemon=True)
    runner.start()
    return launcher, out, runner, codes


# a plain process that SIGKILLs itself on its first run (as the soak does) and then stays up
KILLED_ONCE = """import os, pathlib, signal, sys, time
mark = pathlib.Path(sys.argv[1])
if not mark.exists():
    mark.touch()
    time.sleep(0.3)
    os.kill(os.getpid(), signal.SIGKILL)
time.sleep(120)
"""


def test_a_killed_node_is_restarted_without_waiting_for_a_polling_tick(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The supervisor learns of a node's end from the thread waiting for its process and starts it again when
    the back-off is over: with its safety-net poll at an hour, the restart still happens."""
    monkeypatch.setattr(launcher_mod, "SUPERVISE_POLL_S", 3600.0)
    cmd = [sys.executable, "-c", KILLED_ONCE, str(tmp_path / "mark")]
    spec = NodeSpec("selfkill", cmd, dict(os.environ), False, RestartPolicy(policy="on-failure", backoff_s=0.2))
    launcher, out, runner, codes = _run_launcher([spec], tmp_path)
    try:
        wait_until(lambda: out.count("started selfkill") == 2, timeout=30)
        assert out.count("selfkill exited with code -9; restarting in 0.2 s") == 1
    finally:
        launcher.request_stop()  # wakes the supervisor too (else it would sleep out its hour)
        runner.join(60)
    assert codes == [0] and not runner.is_alive()


# prints its nice, starts a thread and one that makes itself nicer (12), prints the ready line, starts another
# thread, waits
NICE_NODE = f"""import os, threading, time
def nicer():
    os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 12)
    time.sleep(120)
print("nice before ready", os.nice(0), flush=True)
threading.Thread(target=time.sleep, args=(120,), daemon=True).start()
threading.Thread(target=nicer, daemon=True).start()
time.sleep(0.2)
print({READY_MARK!r} + " 0.30 s after exec, 0.10 s CPU", flush=True)
time.sleep(0.5)
threading.Thread(target=time.sleep, args=(120,), daemon=True).start()
time.sleep(120)
"""


def test_a_nice_node_starts_at_full_priority_and_is_lowered_once_ready(tmp_path: Path) -> None:
    base = os.nice(0)
    spec = NodeSpec(
        "offpath", [sys.executable, "-c", NICE_NODE], dict(os.environ), False, RestartPolicy(policy="never"), nice=5
    )
    launcher, out, runner, _codes = _run_launcher([spec], tmp_path)
    try:
        wait_until(lambda: out.count("nice before ready"), timeout=30)
        assert out.count(f"nice before ready {base}") == 1  # started at the launcher's own priority
        pid = wait_until(lambda: launcher.pids().get("offpath"), timeout=10)
        # every thread, the ones started before and after the ready line, ends up 5 nicer than the launcher; the
        # thread that made itself nicer still is
        t = min(19, base + 5)
        wait_until(lambda: sorted(thread_nices(pid)) == sorted([t, t, t, max(12, t)]), timeout=30)
    finally:
        launcher.request_stop()
        runner.join(60)


def test_a_nice_node_that_never_says_ready_is_lowered_after_the_start_up_limit(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(launcher_mod, "STARTUP_NICE_MAX_S", 0.5)
    monkeypatch.setattr(launcher_mod, "SUPERVISE_POLL_S", 0.1)
    cmd = [sys.executable, "-c", "import time; time.sleep(120)"]
    spec = NodeSpec("quiet", cmd, dict(os.environ), False, RestartPolicy(policy="never"), nice=3)
    launcher, _out, runner, _codes = _run_launcher([spec], tmp_path)
    try:
        pid = wait_until(lambda: launcher.pids().get("quiet"), timeout=10)
        wait_until(lambda: thread_nices(pid) == [min(19, os.nice(0) + 3)], timeout=30)
    finally:
        launcher.request_stop()
        runner.join(60)


def test_the_shm_clean_runs_at_the_lowest_priority() -> None:
    """``fastdds shm clean`` (~1.4 s of CPU) runs in the cleaner's thread and inherits its nice value: it must
    not take CPU from the restart that asked for it."""
    seen: list[int] = []

    def clean() -> None:
        seen.append(os.getpriority(os.PRIO_PROCESS, threading.get_native_id()))
        out = subprocess.run(["nice"], capture_output=True, text=True, check=True)  # a child process's nice
        seen.append(int(out.stdout))

    cleaner = ShmCleaner(clean, lambda msg: None)
    cleaner.request()
    wait_until(lambda: cleaner.runs == 1, timeout=60)
    cleaner.close()
    assert seen == [19, 19]
    assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) < 19  # the caller's thread is left alone


# --- RockNode / run_node (ROS) ---------------------------------------------------------------------------------


@pytest.fixture
def ros_context(ros_process_env: dict[str, str]) -> Iterator[Any]:
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


@pytest.mark.graph
def test_first_diagnostics_go_out_when_a_reader_matches_not_a_period_later(ros_context: Any) -> None:
    class _Slow(RockNode):
        DIAGNOSTICS_PERIOD_S = 120.0  # the periodic diagnostics would come after the test's timeout

    got: list[Any] = []
    listener = rclpy.create_node("diag_listener", context=ros_context)
    listener.create_subscription(DiagnosticArray, "/diagnostics", got.append, 10)
    node = _Slow("slow_diag", context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(listener)
    th = threading.Thread(target=ex.spin, daemon=True)
    th.start()
    try:
        wait_until(lambda: any(s.name.endswith("slow_diag") for m in got for s in m.status), timeout=30)
    finally:
        ex.shutdown(timeout_sec=5)
        node.destroy_node()
        listener.destroy_node()


@pytest.mark.graph
def test_run_node_prints_its_start_up_stages(ros_env: dict[str, str]) -> None:
    """``node ready`` (with the times of rclpy.init and of the constructor) and ``first diagnostics``, each with
    the process's age and CPU time: what ``rockar bench soak`` splits a restart with."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.support.talker"],
        env=ros_env,
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines: list[str] = []

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line.strip())

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        # the first diagnostics go out after a period when nobody listens (nothing matches here)
        wait_until(lambda: any("first diagnostics" in ln for ln in lines), timeout=60)
    finally:
        proc.send_signal(signal.SIGINT)
        stop_with_output(proc)
        reader.join(10)
    num = r"[0-9]+\.[0-9]{2}"
    ready = [ln for ln in lines if ln.startswith(READY_MARK)]
    assert len(ready) == 1, lines
    m = re.fullmatch(
        re.escape(READY_MARK) + rf" ({num}) s after exec, ({num}) s CPU \(rclpy\.init ({num}) s, node ({num}) s\)",
        ready[0],
    )
    assert m is not None, ready
    first = [ln for ln in lines if "first diagnostics" in ln]
    assert len(first) == 1 and re.fullmatch(
        rf"\[startup\] first diagnostics ({num}) s after exec, {num} s CPU", first[0]
    )
    assert float(m[1]) >= float(m[3]) + float(m[4]) - 0.02  # the age includes both stages


# a node of the standby tests: says which role it started in; a standby waits in rosenv.standby_wait
STANDBY_NODE = """import os, sys, time
from rock_msgs_py.rosenv import standby_wait
print("role", "standby" if os.environ.get("ROCKAR_STANDBY") else "first", os.getpid(), flush=True)
if not standby_wait():
    sys.exit(0)
print("running", os.getpid(), flush=True)
time.sleep(120)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"


def test_a_standby_takes_over_when_its_node_dies_and_a_new_one_is_started(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(launcher_mod, "STANDBY_DELAY_S", 0.2)
    spec = NodeSpec(
        "n",
        [sys.executable, "-c", STANDBY_NODE],
        {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)},
        False,
        RestartPolicy(policy="on-failure", backoff_s=0.5),
        standby=True,
    )
    launcher, out, runner, codes = _run_launcher([spec], tmp_path)
    try:
        first = wait_until(lambda: launcher.pids().get("n"), timeout=30)
        spare = wait_until(lambda: launcher.standby_pids().get("n"), timeout=30)
        wait_until(lambda: out.count("[n~standby] [startup] standby ready"), timeout=60)
        assert out.count(f"[n] running {first}") == 1 and out.count(f"running {spare}") == 0  # it waits
        os.kill(first, signal.SIGKILL)
        wait_until(lambda: out.count(f"started n (pid {spare}) from its standby"), timeout=30)
        wait_until(lambda: out.count(f"[n] running {spare}"), timeout=30)  # labelled with the node's name now
        assert launcher.pids()["n"] == spare
        # a new standby for the next time
        second = wait_until(lambda: launcher.standby_pids().get("n"), timeout=30)
        assert second not in (first, spare)
        wait_until(lambda: out.count(f"[n~standby] role standby {second}"), timeout=30)
    finally:
        launcher.request_stop()
        runner.join(60)
    assert codes == [0]
    assert not _alive(spare) and not _alive(second)  # the stop ends the standby too


def test_standby_wait_goes_on_after_go_and_ends_without_it(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(rosenv.STANDBY_ENV, raising=False)
    assert rosenv.standby_wait(io.StringIO(""))  # not a standby: the node starts at once
    monkeypatch.setenv(rosenv.STANDBY_ENV, "1")
    assert rosenv.standby_wait(io.StringIO("go\n"))
    assert rosenv.STANDBY_ENV not in os.environ  # the node's own children are no standbys
    monkeypatch.setenv(rosenv.STANDBY_ENV, "1")
    assert not rosenv.standby_wait(io.StringIO(""))  # the launcher stopped it (or died): exit quietly


# --- the heap a node keeps (issue 28: rss_total_mb) -------------------------------------------------------------


def test_a_node_hands_its_free_heap_back_every_few_diagnostics_periods(
    ros_context: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    from rock_msgs_py import node_base

    calls: list[int] = []
    monkeypatch.setattr(node_base, "release_free_heap", lambda: calls.append(1))
    node = RockNode("heap_probe", context=ros_context)
    try:
        for _ in range(2 * RockNode.HEAP_TRIM_EVERY + 1):
            node.publish_diagnostics()
        assert len(calls) == 2
        keys = {kv.key for kv in node.diagnostics_message().status[0].values}
        assert "heap_trim_ms" in keys
    finally:
        node.destroy_node()


_HEAP_PROBE = r"""
import sys
def anon_mb():
    for line in open("/proc/self/status"):
        if line.startswith("RssAnon:"):
            return int(line.split()[1]) / 1024
blocks = [bytearray(1 << 20) for _ in range(48)]  # 48 frame-sized buffers on the heap (below mmap_threshold)
full = anon_mb()
del blocks
print(full - anon_mb())
"""


def _heap_given_back_mb(tunables: str) -> float:
    env = {**os.environ, "GLIBC_TUNABLES": tunables}
    out = subprocess.run([sys.executable, "-c", _HEAP_PROBE], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return float(out.stdout)


def test_the_nodes_malloc_settings_give_freed_megabytes_back_and_keep_frame_buffers_on_the_heap() -> None:
    """rosenv's GLIBC_TUNABLES: MB-sized buffers come from the heap (no mmap per frame), and what a node frees
    beyond the trim threshold goes back to the system; the former 256 MiB threshold kept it all resident."""
    assert rosenv.ros_environment({})["GLIBC_TUNABLES"] == rosenv.MALLOC_TUNABLES
    assert rosenv.ros_environment({"GLIBC_TUNABLES": "glibc.malloc.arena_max=2"})["GLIBC_TUNABLES"].endswith("=2")
    assert rosenv.MALLOC_TRIM_THRESHOLD > 1280 * 720 * 3 and rosenv.MALLOC_MMAP_THRESHOLD > 1280 * 720 * 3
    assert _heap_given_back_mb(rosenv.MALLOC_TUNABLES) > 40
    kept = rosenv.MALLOC_TUNABLES.replace(f"trim_threshold={rosenv.MALLOC_TRIM_THRESHOLD}", "trim_threshold=268435456")
    assert _heap_given_back_mb(kept) < 8
