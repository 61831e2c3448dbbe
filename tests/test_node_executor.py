"""``run_node``'s executors (``$ROCKAR_EXECUTOR``): each spins a node's timers and subscriptions and ends
cleanly on SIGINT and SIGTERM (exit 0, no traceback), a bad value is refused by name, and a
:class:`WithMessageInfo` callback gets the message and its middleware timestamps under both."""

from __future__ import annotations

import signal
import sys
import time
from typing import Any

import pytest

from conftest import REPO, wait_until
from rock_msgs_py.node_base import EXECUTOR_ENV, WithMessageInfo, executor_kind, make_executor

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


def test_with_message_info_unpacks_both_call_forms() -> None:
    import inspect

    got: list[tuple[Any, Any]] = []
    cb = WithMessageInfo(lambda msg, info: got.append((msg, info)))
    cb(b"a", {"received_timestamp": 2})  # SingleThreadedExecutor: two arguments
    cb((b"b", {"received_timestamp": 3}))  # EventsExecutor: one (message, info) tuple
    assert got == [(b"a", {"received_timestamp": 2}), (b"b", {"received_timestamp": 3})]
    assert len(inspect.signature(cb).parameters) == 2  # what rclpy checks to pass the info at all


@pytest.mark.graph
@pytest.mark.parametrize("kind", ["events", "single"])
def test_with_message_info_gets_middleware_timestamps(kind: str, ros_process_env: dict, ros_domain: int) -> None:
    import rclpy
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import String

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    try:
        node = rclpy.create_node("info_probe", context=ctx)
        ex = make_executor(kind, ctx)
        ex.add_node(node)
        got: list[tuple[bytes, dict]] = []
        node.create_subscription(String, "info_test", WithMessageInfo(lambda m, i: got.append((m, i))), 10, raw=True)
        pub = node.create_publisher(String, "info_test", 10)
        t0 = time.time_ns()
        deadline = time.monotonic() + 20
        while not got and time.monotonic() < deadline:
            if pub.get_subscription_count():
                pub.publish(String(data="x"))
            ex.spin_once(timeout_sec=0.05)
        t1 = time.time_ns()
        assert got, f"{kind}: nothing received in 20 s"
        data, info = got[0]
        assert deserialize_message(data, String).data == "x"
        assert t0 <= info["source_timestamp"] <= info["received_timestamp"] <= t1, info
        ex.shutdown(timeout_sec=1.0)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
