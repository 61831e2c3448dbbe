"""Helpers for the bag graph tests: isolated ROS domain, in-process node, child processes, /dev/shm audit."""

from __future__ import annotations

import os
import random
import secrets
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

from rock_msgs_py import rosenv

SHM = Path("/dev/shm")


def unique_namespace() -> str:
    """A namespace no concurrent test run uses: topics stay apart even if two runs share a domain id."""
    return "/bagtest_" + secrets.token_hex(4)


def pick_domain() -> int:
    """A random ROS_DOMAIN_ID in 100..230 (isolates concurrent test runs)."""
    return random.SystemRandom().randint(100, 230)


def graph_env(domain: int) -> dict[str, str]:
    env = rosenv.ros_environment()
    env["ROS_DOMAIN_ID"] = str(domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    return env


def shm_files() -> set[str]:
    try:
        return {p.name for p in SHM.iterdir() if "fastrtps" in p.name or "fastdds" in p.name}
    except OSError:
        return set()


def _mapped_shm_names() -> set[str]:
    """Names under /dev/shm that some live process has mapped or open."""
    names: set[str] = set()
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open(f"/proc/{pid}/maps") as f:
                for line in f:
                    if "/dev/shm/" in line:
                        names.add(line.rsplit("/dev/shm/", 1)[1].strip().split(" ")[0])
        except OSError:
            continue
        try:
            for fd in os.listdir(f"/proc/{pid}/fd"):
                try:
                    target = os.readlink(f"/proc/{pid}/fd/{fd}")
                except OSError:
                    continue
                if target.startswith("/dev/shm/"):
                    names.add(target[len("/dev/shm/") :])
        except OSError:
            continue
    return names


def stale_new_shm(before: set[str]) -> set[str]:
    """Fast DDS shared-memory files that appeared since ``before`` and no live process uses.

    Port files (``fastrtps_port*``) are left by every Fast DDS participant by design
    and reused; they are not counted.
    """
    new = {n for n in shm_files() - before if "_port" not in n}
    if not new:
        return set()
    used = _mapped_shm_names()
    return {n for n in new if n not in used and n.replace("sem.", "", 1) not in used}


def owned_shm(pid: int, before: set[str]) -> set[str]:
    """Fast DDS segments process ``pid`` created: new since ``before`` and mapped by it (with their
    ``_el`` lock files).  Other runs use other domains, so their segments are not mapped by ``pid``."""
    try:
        with open(f"/proc/{pid}/maps") as f:
            mapped = {line.rsplit("/dev/shm/", 1)[1].strip() for line in f if "/dev/shm/fastrtps_" in line}
    except OSError:
        return set()
    own = {n for n in mapped - before if "_port" not in n}
    return own | {n + "_el" for n in own if (SHM / (n + "_el")).exists()}


def remove_shm(names: set[str]) -> None:
    """Remove the given (stale, ours) /dev/shm entries."""
    for n in names:
        with suppress(OSError):
            (SHM / n).unlink()


def start_node(
    module: str, params: dict[str, object], env: dict[str, str], cwd: Path, *extra: str, ns: str | None = None
):
    """Start ``python -m module --ros-args -p k:=v ...`` (in namespace ``ns``) as a child process
    (stdout/stderr to a file in cwd)."""
    args = [sys.executable, "-m", module, "--ros-args"]
    for k, v in params.items():
        if isinstance(v, bool):
            v = "true" if v else "false"
        elif isinstance(v, (list, tuple)):
            v = "[" + ", ".join(f"'{x}'" for x in v) + "]"
        elif isinstance(v, str):
            v = f"'{v}'"
        args += ["-p", f"{k}:={v}"]
    if ns:
        args += ["-r", f"__ns:={ns}"]
    args += list(extra)
    name = module.rsplit(".", 1)[-1]
    out = open(cwd / f"{name}.out", "wb")  # noqa: SIM115 - closed by stop()
    proc = subprocess.Popen(args, env=env, cwd=cwd, stdout=out, stderr=subprocess.STDOUT)
    proc._logfile = out  # type: ignore[attr-defined]
    return proc


def stop(proc: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 15.0) -> int:
    """Send ``sig`` (if still running), wait ``timeout`` s, SIGKILL if needed; the exit code."""
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
    log = getattr(proc, "_logfile", None)
    if log is not None:
        log.close()
    return int(proc.returncode)


def log_of(proc: subprocess.Popen) -> str:
    log = getattr(proc, "_logfile", None)
    if log is None:
        return ""
    try:
        if not log.closed:
            log.flush()
        return Path(log.name).read_text(errors="replace")[-4000:]
    except (OSError, ValueError):
        return ""


@contextmanager
def ros_node(name: str, domain: int, ns: str | None = None) -> Iterator[tuple[object, object]]:
    """An rclpy node (in namespace ``ns``) in its own context on ``domain`` plus a single-threaded executor."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node(name, context=ctx, namespace=ns or "")
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    try:
        yield node, ex
    finally:
        ex.shutdown()
        node.destroy_node()
        ctx.try_shutdown()


def spin_until(ex, cond: Callable[[], bool], timeout: float, step: float = 0.01) -> bool:
    """Spin ``ex`` until ``cond()`` holds or ``timeout`` [s] passes; the final ``cond()``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        ex.spin_once(timeout_sec=step)
    return cond()


def shm_owners(names: set[str]) -> dict[str, list[str]]:
    """Which live processes map each of ``names`` (for diagnosing a leak report)."""
    out: dict[str, list[str]] = {n: [] for n in names}
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            maps = Path(f"/proc/{pid}/maps").read_text()
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()[:90]
        except OSError:
            continue
        for n in names:
            if "/dev/shm/" + n in maps:
                out[n].append(f"{pid}{' (me)' if int(pid) == os.getpid() else ''}: {cmd}")
    return out
