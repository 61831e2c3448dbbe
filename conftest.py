"""Shared pytest fixtures for every RockAR test (package tests and tests/).

- ``--runslow`` (or ``ROCKAR_SLOW=1``) also runs tests marked ``slow``.
- ``ros_domain``: a ``ROS_DOMAIN_ID`` of this test alone (100–230).
- ``ros_env``: the environment for node subprocesses: the ROS settings of
  :mod:`rock_msgs_py.rosenv`, the test's domain, discovery on localhost only.
- ``ros_probe``: an in-process rclpy node on the test's domain, spun in a
  thread, with helpers to subscribe and to *wait for a condition* (tests wait
  for discovery instead of sleeping).
- ``spawn``: start node processes that are always stopped (SIGINT, then
  SIGKILL) at the end of the test.
- Tests marked ``graph`` check that no Fast DDS shared-memory segment created
  by the test's own participants is left in ``/dev/shm`` (after ``fastdds shm
  clean``, which removes only segments no live process holds).  Fast DDS names
  segments at random, so :class:`ShmOwners` samples which files the test
  process and the processes it started (its process tree) map or hold open
  while the test runs; segments of any other ROS 2 program on the machine
  (another graph, another test run, in any domain) are not the test's business.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parent
SHARED = REPO.parent / "shared"

sys.path.insert(0, str(REPO))  # `tests.support` importable from package tests too

from rock_msgs_py import rosenv  # noqa: E402
from tests.support.domains import domain_id_for  # noqa: E402

rosenv.apply()


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--runslow", action="store_true", default=False, help="also run tests marked slow")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if config.getoption("--runslow") or os.environ.get("ROCKAR_SLOW") == "1":
        return
    skip = pytest.mark.skip(reason="slow: run with --runslow or ROCKAR_SLOW=1")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture
def ros_domain(request: pytest.FixtureRequest) -> int:
    """A domain id derived from the test id and the pid: distinct per test, stable per run, and in this
    pytest-xdist worker's own slice (:mod:`tests.support.domains`)."""
    return domain_id_for(request.node.nodeid)


@pytest.fixture
def ros_env(ros_domain: int) -> dict[str, str]:
    env = rosenv.ros_environment()
    env["ROS_DOMAIN_ID"] = str(ros_domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


@pytest.fixture
def ros_process_env(ros_env: dict[str, str], monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    """:func:`ros_env` applied to this test process as well (for rclpy probes created in the test itself);
    returns the environment for the node processes it starts."""
    for key, value in ros_env.items():
        monkeypatch.setenv(key, value)
    return dict(os.environ)


def stop_with_output(proc: subprocess.Popen[str], timeout: float = 20.0) -> tuple[str, str]:
    """SIGINT (SIGKILL after ``timeout``) a child started with stdout / stderr pipes; its (stdout, stderr)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            return proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
    return proc.communicate()


def thread_nices(pid: int) -> list[int]:
    """The nice value of every thread of process ``pid`` (field 19 of ``/proc/PID/task/TID/stat``; a thread
    that ends while it is read is left out)."""
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out.append(int((task / "stat").read_text().rsplit(")", 1)[1].split()[16]))
        except (OSError, IndexError, ValueError):
            continue
    return out


def wait_until(predicate: Callable[[], Any], timeout: float = 20.0, period: float = 0.02) -> Any:
    """Poll ``predicate`` until it returns something truthy; fail the test after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(period)
    pytest.fail(f"condition not met within {timeout} s: {getattr(predicate, '__name__', predicate)}")


class RosProbe:
    """An rclpy node in the test process, on the test's domain, spun in a background thread."""

    def __init__(self, domain: int) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node(f"probe_{os.getpid()}", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.received: dict[str, list[Any]] = {}
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # context shut down under us
                break

    def subscribe(self, topic: str, msg_type: Any, qos: Any = None, raw: bool = False) -> list[Any]:
        """Record every message on ``topic``; returns the (live) list of received messages."""
        from rclpy.qos import qos_profile_sensor_data

        box: list[Any] = self.received.setdefault(topic, [])

        def cb(msg: Any) -> None:
            with self._lock:
                box.append(msg)

        self.node.create_subscription(msg_type, topic, cb, qos or qos_profile_sensor_data, raw=raw)
        return box

    def wait_for(self, predicate: Callable[[], Any], timeout: float = 20.0) -> Any:
        return wait_until(predicate, timeout)

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)
        self._thread.join(timeout=2.0)


@pytest.fixture
def ros_probe(ros_domain: int) -> Iterator[RosProbe]:
    probe = RosProbe(ros_domain)
    try:
        yield probe
    finally:
        probe.close()


def stop_process(proc: subprocess.Popen[Any], timeout: float = 10.0) -> int | None:
    """SIGINT, then SIGKILL after ``timeout``; returns the exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
    return proc.returncode


@pytest.fixture
def spawn(ros_env: dict[str, str]) -> Iterator[Callable[..., subprocess.Popen[str]]]:
    """``spawn(cmd, **popen_kwargs)`` starts a process in the test's ROS environment; stopped at teardown."""
    procs: list[subprocess.Popen[str]] = []

    def _spawn(cmd: list[str], **kwargs: Any) -> subprocess.Popen[str]:
        kwargs.setdefault("env", ros_env)
        kwargs.setdefault("stdout", subprocess.PIPE)
        kwargs.setdefault("stderr", subprocess.STDOUT)
        kwargs.setdefault("text", True)
        proc = subprocess.Popen(cmd, **kwargs)
        procs.append(proc)
        return proc

    yield _spawn
    for proc in procs:
        stop_process(proc)


def _shm_segments() -> set[str]:
    return {n for n in rosenv.shm_names() if "fastrtps" in n or "fastdds" in n}


class ShmOwners:
    """The Fast DDS files in ``/dev/shm`` that the process tree of ``root`` (default: this test process and
    every process it started, the launcher's nodes included) mapped or held open at some point, sampled every
    ``period`` s in a background thread from :meth:`start` to :meth:`stop`.  A participant maps its segment
    for its whole life, so a node living longer than ``period`` is seen."""

    def __init__(self, root: int | None = None, period: float = 0.25) -> None:
        self.root = os.getpid() if root is None else root
        self.period = period
        self.names: set[str] = set()
        self.pids: set[int] = set()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="shm_owners", daemon=True)

    def sample(self) -> None:
        tree = rosenv.process_tree(self.root)
        self.pids |= tree
        self.names |= {rosenv.shm_owner_name(n) for n in rosenv.shm_files_of(tree)}

    def _run(self) -> None:
        while not self._stop.wait(self.period):
            self.sample()

    def start(self) -> ShmOwners:
        self.sample()
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.sample()

    def own(self, names: set[str]) -> set[str]:
        """Those of ``names`` that belong to a segment or port one of the sampled processes used."""
        return {n for n in names if rosenv.shm_owner_name(n) in self.names}


def own_shm_leftovers(before: set[str], owners: ShmOwners, wait_s: float = 5.0) -> set[str]:
    """Participant segments (and their lock files) made by ``owners``' processes since ``before`` that are still
    in ``/dev/shm``, after waiting ``wait_s`` s for closing participants and removing the unused ones."""
    # segments of participants that ended normally disappear shortly after they close
    deadline = time.monotonic() + wait_s
    leaked = owners.own(_shm_segments() - before)
    while leaked and time.monotonic() < deadline:
        time.sleep(0.1)
        leaked = owners.own(_shm_segments() - before)
    if leaked:  # port segments outlive their participants; remove the unused ones like the launcher does
        rosenv.clean_shm()
        leaked = owners.own(_shm_segments() - before)
    # Port segments (fastrtps_portNNNN) stay mapped by the Fast DDS library of the *test* process
    # (the probe) until it exits, so only participant segments are checked here.
    return {s for s in leaked if "_port" not in s}


@pytest.fixture(autouse=True)
def _no_shm_leftovers(request: pytest.FixtureRequest) -> Iterator[None]:
    if "graph" not in request.keywords:
        yield
        return
    before = _shm_segments()
    owners = ShmOwners().start()
    try:
        yield
    finally:
        owners.stop()
    leaked = own_shm_leftovers(before, owners)
    if leaked and os.environ.get("ROCKAR_SHARED_MACHINE") != "1":
        pytest.fail(f"Fast DDS shared-memory segments of this test's participants left in /dev/shm: {sorted(leaked)}")
