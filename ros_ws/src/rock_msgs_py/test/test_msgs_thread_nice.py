"""rock_msgs_py.node_base.set_thread_nice: a per-thread nice value (Linux), the rest of the process untouched."""

from __future__ import annotations

import os
import threading

import pytest

from rock_msgs_py.node_base import set_thread_nice

pytestmark = pytest.mark.skipif(not hasattr(os, "setpriority"), reason="needs os.setpriority (Linux)")


def _nice_of(tid: int) -> int:
    return os.getpriority(os.PRIO_PROCESS, tid)


def test_only_the_calling_thread_gets_nicer() -> None:
    main_before = _nice_of(threading.get_native_id())
    seen: dict[str, object] = {}

    def work() -> None:
        seen["zero"] = set_thread_nice(0)  # 0: left as it is
        seen["after_zero"] = _nice_of(threading.get_native_id())
        seen["why"] = set_thread_nice(7)
        seen["after"] = _nice_of(threading.get_native_id())

    th = threading.Thread(target=work)
    th.start()
    th.join(10)
    assert seen["zero"] is None and seen["after_zero"] == main_before
    assert seen["why"] is None and seen["after"] == min(19, main_before + 7)  # relative to the thread's own value
    assert _nice_of(threading.get_native_id()) == main_before  # the caller of the thread is not touched
