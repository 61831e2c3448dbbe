"""OS-level names for the threads of a node (no rclpy here: libraries use it too).

Python threads are all called ``python`` by the kernel, so ``top -H -p PID``, ``ps -L`` and
``/proc/PID/task/*/comm`` cannot tell a node's tracking worker from its DDS or read-ahead
threads.  :func:`set_native_name` gives the calling thread its name there (Linux keeps 15 bytes).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys
import threading

__all__ = ["set_native_name"]

_PR_SET_NAME = 15
_libc: ctypes.CDLL | None = None


def set_native_name(name: str | None = None) -> bool:
    """Name the calling thread in the OS (default: its Python name), cut to 15 bytes; False where that
    is not possible (not Linux, no libc): the name is only for diagnostics, nothing depends on it."""
    global _libc
    if not sys.platform.startswith("linux"):
        return False
    raw = (name or threading.current_thread().name).encode("utf-8", "replace")[:15]
    try:
        if _libc is None:
            _libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        return bool(_libc.prctl(_PR_SET_NAME, ctypes.c_char_p(raw), 0, 0, 0) == 0)
    except (OSError, AttributeError):
        return False
