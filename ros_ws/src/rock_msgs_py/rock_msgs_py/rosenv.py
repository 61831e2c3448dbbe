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
import sys
from collections.abc import MutableMapping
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


def clean_shm(timeout_s: float = 20.0) -> bool:
    """Remove Fast DDS shared-memory segments of dead processes (``fastdds shm clean``).

    A process killed with SIGKILL leaves its segments in ``/dev/shm``; segments
    still locked by a live participant are kept. Returns False when the tool is
    missing or fails.
    """
    import subprocess

    tool = Path(sys.prefix) / "bin" / "fastdds"
    if not tool.exists():
        return False
    try:
        res = subprocess.run(
            [str(tool), "shm", "clean"], capture_output=True, timeout=timeout_s, env=ros_environment(), check=False
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return res.returncode == 0
