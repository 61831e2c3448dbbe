"""RockNode.warm_up_then (issue 25 §7): a (re)started node spins and publishes diagnostics while it warms up,
and takes its inputs only after the warm-up."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from typing import Any

import pytest

from conftest import wait_until
from rock_msgs_py import rosenv

rosenv.apply()

import rclpy  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402

from rock_msgs_py.node_base import RockNode  # noqa: E402


class _Warming(RockNode):
    """Counts its diagnostics; its warm-up waits for ``release``, then ``inputs`` are 'subscribed'."""

    DIAGNOSTICS_PERIOD_S = 0.05

    def __init__(self, release: threading.Event, **kwargs: Any) -> None:
        super().__init__("warming_probe", **kwargs)
        self.release = release
        self.published: list[dict[str, str]] = []
        self.subscribed_at_diag: int | None = None
        self.warm_thread = ""
        self.warm_up_then(self._warm, self._subscribe)

    def _warm(self) -> None:
        self.warm_thread = threading.current_thread().name
        self.release.wait(60)

    def _subscribe(self) -> None:
        self.subscribed_at_diag = len(self.published)

    def publish_diagnostics(self) -> None:
        msg = self.diagnostics_message()
        self.published.append({kv.key: kv.value for kv in msg.status[0].values})


@pytest.fixture
def spun(ros_process_env: dict[str, str]) -> Iterator[tuple[_Warming, threading.Event]]:
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    release = threading.Event()
    node = _Warming(release, context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    th = threading.Thread(target=ex.spin, daemon=True)
    th.start()
    try:
        yield node, release
    finally:
        release.set()
        ex.shutdown()
        node.destroy_node()
        ctx.try_shutdown()
        th.join(timeout=10)


def test_diagnostics_flow_during_the_warm_up_and_inputs_come_after_it(spun: tuple[_Warming, threading.Event]) -> None:
    node, release = spun
    wait_until(lambda: len(node.published) >= 3, timeout=60)  # the executor spins while the warm-up waits
    assert node.subscribed_at_diag is None
    assert node.published[-1]["warm_up"] == "running"
    assert node.warm_thread == "warm_up"  # off the executor's thread
    release.set()
    wait_until(lambda: node.subscribed_at_diag is not None, timeout=60)
    n = len(node.published)
    wait_until(lambda: len(node.published) >= n + 2, timeout=60)
    assert node.published[-1]["warm_up"] == "done"
