"""The process environment the ROS 2 wheels need (DESIGN.md §2).

``apply()`` is called by ``rockar`` before anything else and by the test
fixtures; the launcher passes the same environment to every node process.

- ``AMENT_PREFIX_PATH`` gets ``sys.prefix`` (the venv), where the wheels put
  ``share/<pkg>/msg/*.msg`` and the ament resource index.
- ``FASTRTPS_DEFAULT_PROFILES_FILE`` points at the shipped Fast DDS profile
  (32 MiB shared-memory segments + UDPv4), unless the user set one: the default
  transports drop most best-effort images. The field profile binds UDP to the
  loopback interface; the remote profile (UDP on every interface) is used only
  when remote viewing is asked for (:func:`remote_requested`).
- ``RMW_IMPLEMENTATION`` is ``rmw_fastrtps_cpp``, the only one in the wheels.
- ``GLIBC_TUNABLES`` raises malloc's mmap threshold so frame-sized buffers are
  reused instead of mapped and unmapped per message (measured: 4x faster CDR
  serialisation of a 640x480 image, half the DDS p95 latency).
- ``ROS_AUTOMATIC_DISCOVERY_RANGE`` defaults to ``LOCALHOST``: the field default
  keeps all DDS traffic on the tablet; remote viewing is an explicit opt-in
  (set it to ``SUBNET`` or use ``ROS_STATIC_PEERS``).
"""

from __future__ import annotations

import os
import re
import sys
import time
from collections.abc import Iterable, MutableMapping
from pathlib import Path

PROFILE_FILE = Path(__file__).resolve().parent / "data" / "fastdds_profile.xml"
REMOTE_PROFILE_FILE = Path(__file__).resolve().parent / "data" / "fastdds_profile_remote.xml"


def remote_requested(env: MutableMapping[str, str]) -> bool:
    """True when the user opted in to DDS traffic beyond this machine.

    ``ROCKAR_REMOTE=1``, ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` or a non-empty
    ``ROS_STATIC_PEERS``.
    """
    return (
        env.get("ROCKAR_REMOTE") == "1"
        or env.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "").upper() == "SUBNET"
        or bool(env.get("ROS_STATIC_PEERS", "").strip())
    )


def ros_environment(base: MutableMapping[str, str] | None = None) -> dict[str, str]:
    """Return a copy of ``base`` (default ``os.environ``) with the ROS settings added."""
    env = dict(os.environ if base is None else base)
    prefix = sys.prefix
    parts = [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if prefix not in parts:
        parts.insert(0, prefix)
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(parts)
    remote = remote_requested(env)
    ours = {str(PROFILE_FILE), str(REMOTE_PROFILE_FILE)}
    if env.get("FASTRTPS_DEFAULT_PROFILES_FILE", str(PROFILE_FILE)) in ours:  # the user's own profile wins
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(REMOTE_PROFILE_FILE if remote else PROFILE_FILE)
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET" if remote else "LOCALHOST")
    env.setdefault("PYTHONUNBUFFERED", "1")
    # glibc maps every ~1 MB frame buffer afresh by default (serialising a 640x480 image then takes
    # 0.8 ms instead of 0.17 ms, and DDS p95 latency doubles); keep such buffers on the heap.
    env.setdefault("GLIBC_TUNABLES", "glibc.malloc.mmap_threshold=67108864:glibc.malloc.trim_threshold=268435456")
    return env


def apply() -> None:
    """Update ``os.environ`` in place with :func:`ros_environment`."""
    os.environ.update(ros_environment())


SHM_DIR = Path("/dev/shm")
_SEGMENT_RE = re.compile(r"^fastrtps_[0-9a-z]{16}$")
_PORT_RE = re.compile(r"^fastrtps_port(\d+)$")
_PORT_MUTEX_RE = re.compile(r"^sem\.fastrtps_port(\d+)_mutex$")


def _files_in_use(proc_dir: Path, shm_dir: Path, pids: Iterable[int] | None = None) -> set[str]:
    """Names of the files in ``shm_dir`` that some process (of ``pids``; None = any) maps or holds open
    (``/proc/PID/maps``, ``/proc/PID/fd``)."""
    used: set[str] = set()
    prefix = str(shm_dir).rstrip("/") + "/"
    dirs = proc_dir.iterdir() if pids is None else (proc_dir / str(p) for p in pids)
    for pid_dir in dirs:
        if not pid_dir.name.isdigit():
            continue
        try:
            for line in (pid_dir / "maps").read_text().splitlines():
                i = line.find(prefix)
                if i >= 0:
                    used.add(line[i + len(prefix) :].split(" ")[0])
        except OSError:  # the process ended, or is not ours to read
            pass
        try:
            for fd in (pid_dir / "fd").iterdir():
                target = os.readlink(fd)
                if target.startswith(prefix):
                    used.add(target[len(prefix) :].split(" ")[0])
        except OSError:
            pass
    return used


def shm_files_of(pids: Iterable[int], shm_dir: Path = SHM_DIR, proc_dir: Path = Path("/proc")) -> set[str]:
    """Names of the files in ``shm_dir`` that the processes ``pids`` map or hold open now: which Fast DDS
    segments, ports and lock files are theirs (Fast DDS names a segment ``fastrtps_<16 hex>`` at random, so
    only its users tell whose it is)."""
    return _files_in_use(proc_dir, shm_dir, pids)


def process_tree(root: int, proc_dir: Path = Path("/proc")) -> set[int]:
    """``root`` and every live process descended from it (by parent pid, ``/proc/PID/stat``)."""
    children: dict[int, list[int]] = {}
    for pid_dir in proc_dir.iterdir():
        if not pid_dir.name.isdigit():
            continue
        try:
            ppid = int((pid_dir / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(pid_dir.name))
    tree, todo = {root}, [root]
    while todo:
        for child in children.get(todo.pop(), []):
            if child not in tree:
                tree.add(child)
                todo.append(child)
    return tree


def shm_owner_name(name: str) -> str:
    """The segment or port a Fast DDS file belongs to: ``fastrtps_X`` for ``fastrtps_X_el`` / ``_sl`` and
    ``fastrtps_portN`` for ``sem.fastrtps_portN_mutex``; the name itself otherwise."""
    if m := _PORT_MUTEX_RE.match(name):
        return f"fastrtps_port{m.group(1)}"
    for suffix in ("_el", "_sl"):
        if name.endswith(suffix):
            return name[: -len(suffix)]
    return name


def shm_names(shm_dir: Path = SHM_DIR) -> set[str]:
    """Names of the files in ``shm_dir`` now (empty when it cannot be read)."""
    try:
        return {p.name for p in shm_dir.iterdir()}
    except OSError:
        return set()


def orphan_shm_files(
    shm_dir: Path = SHM_DIR, proc_dir: Path = Path("/proc"), min_age_s: float = 30.0, now: float | None = None
) -> list[Path]:
    """Fast DDS files in ``shm_dir`` that ``fastdds shm clean`` never removes, because it only looks at
    segments and ports that still have their lock file: a segment (``fastrtps_<16 hex>``) or port
    (``fastrtps_port<N>``) without its ``_el`` / ``_sl`` lock file, and a port's named mutex
    (``sem.fastrtps_port<N>_mutex``) whose port is gone.  A file some process still maps or holds open,
    or one younger than ``min_age_s`` [s] (a participant may be creating it), is never listed."""
    names = shm_names(shm_dir)
    now = time.time() if now is None else now

    def unlocked(name: str) -> bool:
        return f"{name}_el" not in names and f"{name}_sl" not in names

    candidates = {n for n in names if (_SEGMENT_RE.match(n) or _PORT_RE.match(n)) and unlocked(n)}
    ports_left = {m.group(1) for n in names - candidates if (m := _PORT_RE.match(n))}
    candidates |= {n for n in names if (m := _PORT_MUTEX_RE.match(n)) and m.group(1) not in ports_left}
    if not candidates:
        return []
    used = _files_in_use(proc_dir, shm_dir)
    out = []
    for name in sorted(candidates - used):
        try:
            if now - (shm_dir / name).stat().st_mtime >= min_age_s:
                out.append(shm_dir / name)
        except OSError:
            continue
    return out


def remove_orphans_since(
    before: set[str], shm_dir: Path = SHM_DIR, proc_dir: Path = Path("/proc"), min_age_s: float = 0.0
) -> list[Path]:
    """Remove the Fast DDS orphans (:func:`orphan_shm_files`) that were not in ``shm_dir`` when ``before``
    was taken: what a finished run of one's own left behind (a process maps its port files until it exits,
    so it cannot remove them itself).  Files in use, files that were there before and files younger than
    ``min_age_s`` [s] stay.  Returns the removed paths."""
    removed = []
    for path in orphan_shm_files(shm_dir, proc_dir, min_age_s=min_age_s):
        if path.name in before:
            continue
        try:
            path.unlink()
            removed.append(path)
        except OSError:
            continue
    return removed


def clean_shm(timeout_s: float = 20.0, min_age_s: float = 30.0) -> bool:
    """Remove Fast DDS shared-memory files of dead processes.

    ``fastdds shm clean`` removes segments and ports whose lock file no live
    participant holds; :func:`orphan_shm_files` adds what it misses (files
    without a lock file, mutexes of removed ports), which piled up in
    ``/dev/shm`` after killed runs (hundreds of files, 35 MB per segment).
    Files still in use are kept. Returns False when the tool is missing or fails.
    """
    import subprocess

    tool = Path(sys.prefix) / "bin" / "fastdds"
    ok = tool.exists()
    if ok:
        try:
            res = subprocess.run(
                [str(tool), "shm", "clean"], capture_output=True, timeout=timeout_s, env=ros_environment(), check=False
            )
            ok = res.returncode == 0
        except (OSError, subprocess.TimeoutExpired):
            ok = False
    for path in orphan_shm_files(min_age_s=min_age_s):
        try:
            path.unlink()
        except OSError:
            pass
    return ok
