"""``run_node``'s executors (``$ROCKAR_EXECUTOR``): each spins a node's timers and subscriptions and ends
cleanly on SIGINT and SIGTERM (exit 0, no traceback), and a bad value is refused by name."""

from __future__ import annotations

import signal
import sys

import pytest

from conftest import REPO, wait_until
from rock_msgs_py.node_base import EXECUTOR_ENV, executor_kind

TALKER = REPO / "tests" / "support" / "talker.py"


def test_executor_kind_default_and_bad_value(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(EXECUTOR_ENV, raising=False)
    assert executor_kind() == "events"
    monkeypatch.setenv(EXECUTOR_ENV, " Single ")
    assert executor_kind() == "single"
    monkeypatch.setenv(EXECUTOR_ENV, "multi")
    with pytest.raises(ValueError, match=r"ROCKAR_EXECUTOR='multi'.*\['events', 'single'\]"):
        executor_kind()


@pytest.mark.graph
@pytest.mark.parametrize("kind", ["events", "single"])
@pytest.mark.parametrize("stop", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_node_spins_and_stops_on_signal(kind: str, stop: signal.Signals, ros_env: dict, ros_probe, spawn) -> None:
    from sensor_msgs.msg import Image

    images = ros_probe.subscribe("/camera/image_raw", Image)
    # each callback busy for 15 of its 20 ms: the signal lands inside one, which must still end normally
    proc = spawn(
        [sys.executable, str(TALKER), "--ros-args", "-p", "rate_hz:=50.0", "-p", "busy_ms:=15.0"],
        env={**ros_env, EXECUTOR_ENV: kind},
    )
    # the timer publishes and the node's own parameter services / diagnostics run alongside
    wait_until(lambda: len(images) >= 10, timeout=30)
    proc.send_signal(stop)
    out, _ = proc.communicate(timeout=20)
    assert proc.returncode == 0, out
    assert "Traceback" not in out, out
    assert "FATAL" not in out and "Exception in" not in out, out  # no KeyboardInterrupt inside a callback
    counters = [int(m.header.frame_id) for m in images]
    assert counters == sorted(counters)
