"""rock_geometry.threads.set_native_name: the calling thread's OS name (Linux /proc comm), others untouched."""

from __future__ import annotations

import sys
import threading
from pathlib import Path

import pytest

from rock_geometry.threads import set_native_name

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="OS thread names via /proc (Linux)")


def _comm(tid: int) -> str:
    return Path(f"/proc/self/task/{tid}/comm").read_text().strip()


def test_a_thread_takes_its_python_name_cut_to_15_bytes() -> None:
    main_before = _comm(threading.get_native_id())
    seen: dict[str, object] = {}

    def work() -> None:
        seen["default"] = set_native_name()
        seen["comm_default"] = _comm(threading.get_native_id())
        seen["long"] = set_native_name("a_rather_long_thread_name")
        seen["comm_long"] = _comm(threading.get_native_id())

    th = threading.Thread(target=work, name="tracker_worker")
    th.start()
    th.join(10)
    assert seen["default"] is True and seen["comm_default"] == "tracker_worker"
    assert seen["long"] is True and seen["comm_long"] == "a_rather_long_t"
    assert _comm(threading.get_native_id()) == main_before


def test_a_node_worker_thread_is_named() -> None:
    from rock_msgs_py.node_base import WorkerThread

    seen: list[str] = []
    worker = WorkerThread(lambda: seen.append(_comm(threading.get_native_id())), "vio_worker")
    worker.start()
    worker.stop(timeout=10)
    assert seen == ["vio_worker"]
