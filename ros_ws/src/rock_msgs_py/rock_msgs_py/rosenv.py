"""The process environment the ROS 2 wheels need (DESIGN.md §2).

``apply()`` is called by ``rockar`` before anything else, by every node's
``run_node`` before ``rclpy.init`` (so a node started from its console script
gets the same profile) and by the test fixtures; the launcher passes the same
environment to every node process.

- ``AMENT_PREFIX_PATH`` gets ``sys.prefix`` (the venv), where the wheels put
  ``share/<pkg>/msg/*.msg`` and the ament resource index.
- ``FASTRTPS_DEFAULT_PROFILES_FILE`` points at the shipped Fast DDS profile
  (32 MiB shared-memory segments + UDPv4), unless the user set one: the default
  transports drop most best-effort images. The field profile binds UDP to the
  loopback interface; the remote profile (UDP on every interface) is used only
  when remote viewing is asked for (:func:`remote_requested`).
- A node that never publishes large messages asks for a smaller segment (``apply(shm_segment_bytes=...)``,
  from :attr:`rock_msgs_py.node_base.RockNode.SHM_SEGMENT_BYTES`): Fast DDS keeps a participant's whole
  segment resident (measured: 32.6 MB of RSS and of ``/dev/shm`` per process with 32 MiB, 4.2 MB with
  4 MiB), so the field profile is then a copy with that ``segment_size`` (:func:`profile_with_segment`).
- ``RMW_IMPLEMENTATION`` is ``rmw_fastrtps_cpp``, the only one in the wheels.
- ``GLIBC_TUNABLES`` (:data:`MALLOC_TUNABLES`) raises malloc's mmap threshold so frame-sized buffers are
  reused instead of mapped and unmapped per message (measured: 4x faster CDR
  serialisation of a 640x480 image, half the DDS p95 latency), and sets the trim threshold to 4 MiB: the
  heap keeps a freed 1280x720 frame (2.7 MB) for the next one, while the tens of MB a node frees after
  start-up (map layers, the merged occluder) go back to the system.  With a 256 MiB trim threshold the
  graph's ``rss_total_mb`` was 1054-1073 MB, with 4 MiB 1019-1039 (``rockar bench system``, 25 Dec).
- :func:`network_mode` decides, in one place, field (the default: every socket
  on loopback) or remote viewing (an explicit opt-in: ``ROCKAR_REMOTE=1``,
  ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` or ``ROS_STATIC_PEERS``); the profile
  and the ``ROS_AUTOMATIC_DISCOVERY_RANGE`` handed to rmw follow it
  (:func:`ros_environment`), and the launcher logs :meth:`NetworkMode.describe`.
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import tempfile
import time
from collections.abc import Iterable, Mapping, MutableMapping
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

PROFILE_FILE = Path(__file__).resolve().parent / "data" / "fastdds_profile.xml"
REMOTE_PROFILE_FILE = Path(__file__).resolve().parent / "data" / "fastdds_profile_remote.xml"


RANGE = "ROS_AUTOMATIC_DISCOVERY_RANGE"
#: malloc's mmap threshold [bytes]: glibc maps every ~1 MB frame buffer afresh by default (serialising a
#: 640x480 image then takes 0.8 ms instead of 0.17 ms, and DDS p95 latency doubles); below it buffers stay
#: on the heap and are reused
MALLOC_MMAP_THRESHOLD = 64 * 2**20
#: malloc's trim threshold [bytes]: free memory at the top of a heap beyond it goes back to the system; above
#: the largest frame buffer (1280x720 rgb8, 2.7 MB), so a frame freed and allocated again is not faulted in anew
MALLOC_TRIM_THRESHOLD = 4 * 2**20
#: both, as ``GLIBC_TUNABLES`` (glibc reads it when a process starts: the launcher passes it to every node)
MALLOC_TUNABLES = (
    f"glibc.malloc.mmap_threshold={MALLOC_MMAP_THRESHOLD}:glibc.malloc.trim_threshold={MALLOC_TRIM_THRESHOLD}"
)
PROFILE = "FASTRTPS_DEFAULT_PROFILES_FILE"
#: the shipped field profile's shared-memory segment [bytes] (data/fastdds_profile.xml)
SHIPPED_SEGMENT_BYTES = 33554432
_SEGMENT_PROFILE_RE = re.compile(r"^fastdds_profile_shm(\d+)\.xml$")


def _segment_profile_dir() -> Path:
    """Where :func:`profile_with_segment` writes its copies (per user, in the temporary directory)."""
    return Path(tempfile.gettempdir()) / f"rockar_fastdds_{os.getuid()}"


def _shipped(path: str) -> bool:
    """``path`` is one of RockAR's own profiles (the field or remote one, or a field copy with another segment)."""
    if path in (str(PROFILE_FILE), str(REMOTE_PROFILE_FILE)):
        return True
    p = Path(path)
    return p.parent == _segment_profile_dir() and _SEGMENT_PROFILE_RE.match(p.name) is not None


def profile_with_segment(segment_bytes: int) -> Path:
    """The field profile with a shared-memory ``segment_size`` of ``segment_bytes``, written once (atomically)
    to a per-user directory; the shipped file itself for its own size."""
    n = int(segment_bytes)
    if n == SHIPPED_SEGMENT_BYTES:
        return PROFILE_FILE
    if n < 65536:
        raise ValueError(f"Fast DDS shared-memory segment of {n} bytes: give at least 65536")
    text = PROFILE_FILE.read_text()
    tag = f"<segment_size>{SHIPPED_SEGMENT_BYTES}</segment_size>"
    if tag not in text:
        raise ValueError(f"{PROFILE_FILE}: no {tag} to replace")
    out = _segment_profile_dir() / f"fastdds_profile_shm{n}.xml"
    want = text.replace(tag, f"<segment_size>{n}</segment_size>")
    with contextlib.suppress(OSError):
        if out.read_text() == want:
            return out
    out.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    tmp = out.with_name(f"{out.name}.{os.getpid()}.tmp")
    tmp.write_text(want)
    os.replace(tmp, out)
    return out


@dataclass(frozen=True)
class NetworkMode:
    """The one decision on how far the graph's DDS traffic reaches (:func:`network_mode`).

    ``remote``: UDP on every interface (remote viewing, an explicit opt-in); ``reason``: the setting that
    decided it; ``own_profile``: a user's own Fast DDS profile is in force (RockAR does not replace it,
    so the field confinement is then rmw's ``LOCALHOST`` discovery range only)."""

    remote: bool
    reason: str
    own_profile: bool = False

    def describe(self) -> str:
        """One line for logs: the mode and why."""
        if self.remote:
            return f"remote viewing (UDP on every interface; opted in by {self.reason})"
        if self.own_profile:
            return f"field, with your own Fast DDS profile ({self.reason})"
        why = "" if self.reason == "field default" else f"; {self.reason}"
        return f"field (loopback only: UDP bound to 127.0.0.1, discovery among local participants{why})"


def network_mode(env: Mapping[str, str]) -> NetworkMode:
    """Field or remote, decided in one place for the CLI, the launcher and every node.

    Remote viewing is opted in by ``ROCKAR_REMOTE=1``, ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` or a
    non-empty ``ROS_STATIC_PEERS``; any of them wins over a graph file's ``discovery_range: LOCALHOST``
    (and the launcher's log says so). ``ROCKAR_REMOTE=0`` is the field default, stated explicitly."""
    own = env.get(PROFILE, "") != "" and not _shipped(env.get(PROFILE, ""))
    flag = env.get("ROCKAR_REMOTE", "").strip()
    if flag.lower() in ("1", "true", "yes", "on"):
        return NetworkMode(True, f"ROCKAR_REMOTE={flag}", own)
    if env.get(RANGE, "").upper() == "SUBNET":
        return NetworkMode(True, f"{RANGE}=SUBNET", own)
    peers = env.get("ROS_STATIC_PEERS", "").strip()
    if peers:
        return NetworkMode(True, f"ROS_STATIC_PEERS={peers}", own)
    if own:
        return NetworkMode(False, f"{PROFILE}={env.get(PROFILE)}", own)
    return NetworkMode(False, f"ROCKAR_REMOTE={flag} is not 1: field default" if flag else "field default", own)


def remote_requested(env: Mapping[str, str]) -> bool:
    """True when the user opted in to DDS traffic beyond this machine (:func:`network_mode`)."""
    return network_mode(env).remote


def ros_environment(base: MutableMapping[str, str] | None = None) -> dict[str, str]:
    """Return a copy of ``base`` (default ``os.environ``) with the ROS settings added.

    The discovery range handed to rmw follows :func:`network_mode`: remote -> ``SUBNET``; field with the
    shipped profile -> ``SYSTEM_DEFAULT``, so the profile alone decides (loopback peers and locators:
    rmw's own ``LOCALHOST`` handling adds a default UDP locator for which Fast DDS opens two send
    sockets on ``0.0.0.0`` and the host's address); field with a user's own profile -> ``LOCALHOST``.
    ``OFF`` stays ``OFF``."""
    env = dict(os.environ if base is None else base)
    prefix = sys.prefix
    parts = [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if prefix not in parts:
        parts.insert(0, prefix)
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(parts)
    mode = network_mode(env)
    if not mode.own_profile:  # the user's own profile wins
        env[PROFILE] = str(REMOTE_PROFILE_FILE if mode.remote else PROFILE_FILE)
    rng = env.get(RANGE, "").upper()
    if mode.remote:
        if rng in ("", "LOCALHOST", "SYSTEM_DEFAULT"):
            env[RANGE] = "SUBNET"
    elif rng != "OFF":
        env[RANGE] = "LOCALHOST" if mode.own_profile else "SYSTEM_DEFAULT"
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    env.setdefault("PYTHONUNBUFFERED", "1")
    env.setdefault("GLIBC_TUNABLES", MALLOC_TUNABLES)
    return env


def process_age_s(stat_file: Path = Path("/proc/self/stat")) -> float:
    """Seconds since this process started (its exec, from ``starttime`` in ``/proc/self/stat``; 10 ms
    resolution), e.g. how long a node's imports took; NaN where ``/proc`` cannot tell (not Linux)."""
    try:
        fields = stat_file.read_text().rsplit(")", 1)[1].split()
        started = int(fields[19]) / os.sysconf("SC_CLK_TCK")  # field 22 of proc(5); fields[0] is field 3
        return time.clock_gettime(time.CLOCK_BOOTTIME) - started
    except (OSError, IndexError, ValueError, AttributeError):
        return float("nan")


#: the start of the lines a node prints at its start-up stages (:func:`startup_mark`; the launcher's wrapper of a
#: console script prints the first, ``imports done``); ``rockar bench soak`` reads them from the launcher's log
STARTUP_MARK = "[startup]"


def startup_mark(stage: str, extra: str = "") -> str:
    """The start-up line of ``stage`` (``imports done``, ``node ready``, ``first diagnostics``): the process's age
    [s] and its CPU time so far [s, every thread] (a loaded machine stretches the one, not the other), e.g.
    ``[startup] node ready 1.84 s after exec, 0.92 s CPU (rclpy.init 0.05 s, node 0.31 s)``."""
    line = f"{STARTUP_MARK} {stage} {process_age_s():.2f} s after exec, {time.process_time():.2f} s CPU"
    return f"{line} ({extra})" if extra else line


#: set in the environment of a node's standby process (the launcher's ``standby: true``): after its imports the
#: process waits in :func:`standby_wait` until it is told to become the node
STANDBY_ENV = "ROCKAR_STANDBY"


def standby_wait(stdin: TextIO | None = None) -> bool:
    """In a standby process (``$ROCKAR_STANDBY``): load numba's compiler state if the node uses numba (its
    first cached kernel costs ~0.5 s of CPU, measured), then wait for ``go`` on ``stdin``; True to go on as the
    node, False to exit (end of input: the launcher stopped the standby or died). Outside a standby: True."""
    if not os.environ.pop(STANDBY_ENV, ""):
        return True
    camera = sys.modules.get("rock_geometry.camera")  # the camera kernels are shared by every numba node
    if camera is not None and "numba" in sys.modules:  # a node without numba (the VIO) must not load it here
        with contextlib.suppress(Exception):  # a failed warm-up only costs the node's own warm-up time
            camera.warm_kernels()
    print(startup_mark("standby ready"), flush=True)
    line = (stdin or sys.stdin).readline()
    if line.strip() != "go":
        return False
    print(startup_mark("standby taken over"), flush=True)
    return True


def apply(shm_segment_bytes: int | None = None) -> None:
    """Update ``os.environ`` in place with :func:`ros_environment`; with ``shm_segment_bytes``, and the field
    profile in force, a copy of it with that shared-memory segment size (:func:`profile_with_segment`)."""
    env = ros_environment()
    if shm_segment_bytes is not None and _shipped(env[PROFILE]) and env[PROFILE] != str(REMOTE_PROFILE_FILE):
        env[PROFILE] = str(profile_with_segment(shm_segment_bytes))
    os.environ.update(env)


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
        with contextlib.suppress(OSError):
            path.unlink()
    return ok
