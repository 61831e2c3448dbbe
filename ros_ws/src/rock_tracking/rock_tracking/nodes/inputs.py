"""The private input node of a node whose subscriptions a worker thread takes itself (issue 28 §2).

``vio_fallback`` and ``field_view`` (:class:`WorkerInbox`) and ``bag_recorder``
(:class:`~rock_tracking.nodes.recorder.BatchInbox`) subscribe through a second rclpy node that is in no executor:
an executor would run one callback per message; a thread waiting on the subscriptions with a wait set takes them
instead.
"""

from __future__ import annotations

from collections.abc import Sequence
from contextlib import ExitStack
from typing import Any

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node

from rock_msgs_py.node_base import WithMessageInfo


def inputs_node(node: Node) -> Node:
    """``<name>_inputs`` in ``node``'s namespace and context: no executor, no parameter services, no rosout, no
    global arguments (the topics it subscribes are the ones ``node`` resolved, remappings included)."""
    return Node(
        f"{node.get_name()}_inputs",
        namespace=node.get_namespace(),
        context=node.context,
        use_global_arguments=False,
        enable_rosout=False,
        start_parameter_services=False,
    )


def wait_and_take(
    wait_set: Any, guard: Any, subs: Sequence[Any], timeout_s: float, max_take: int, passive: Sequence[Any] = ()
) -> list[tuple[Any, Any, dict[str, Any]]]:
    """One round of a worker on an :func:`inputs_node`: wait up to ``timeout_s`` [s] (``wait_set``: an rcl wait
    set sized for ``subs`` and one guard condition) until a message is there or ``guard`` is triggered, then take
    up to ``max_take`` messages from each ready subscription and from every ``passive`` one (which does not wake
    the wait), passive first. Returns ``(subscription, message or its bytes, rmw message info)`` in take order."""
    got: list[tuple[Any, Any, dict[str, Any]]] = []
    with ExitStack() as handles:
        for sub in (*passive, *subs):
            handles.enter_context(sub.handle)
        handles.enter_context(guard.handle)
        wait_set.clear_entities()
        for sub in subs:
            wait_set.add_subscription(sub.handle)
        wait_set.add_guard_condition(guard.handle)
        wait_set.wait(max(0, int(timeout_s * 1e9)))
        ready = wait_set.get_ready_entities("subscription")
        for sub in (*passive, *subs):
            if sub.handle.pointer not in ready and not any(sub is p for p in passive):
                continue
            for _ in range(max_take):
                msg = sub.handle.take_message(sub.msg_type, sub.raw)  # (message or bytes, info) or None
                if msg is None:
                    break
                got.append((sub, msg[0], msg[1]))
    return got


class WorkerInbox:
    """Subscriptions of a node that is in no executor, received by the thread that calls :meth:`take`.

    :meth:`take` waits (one rcl wait set over the subscriptions and a guard condition) until a message is
    there or the timeout passed, then takes everything each ready subscription holds, in the order of
    ``subscriptions``, and calls the subscription's callback with each message (its bytes for a raw
    subscription; ``fn(msg, info)`` with rmw's message info for a :class:`~rock_msgs_py.node_base.WithMessageInfo`
    callback), as an executor would, without the executor's per-message cost (issue 28,
    ``docs/bench/vio_profile.md``). ``passive`` subscriptions do not wake the wait: what they hold is taken,
    first, on every call (camera_info: 30 Hz, needed only with the frames). :meth:`wake` ends a wait at once
    (another thread may call it).
    """

    def __init__(
        self, node: Node, subscriptions: list[Any], passive: tuple[Any, ...] = (), max_take: int = 100
    ) -> None:
        """``max_take``: messages taken per subscription and call at most (the rest come with the next)."""
        self.subscriptions = list(subscriptions)
        self.passive = tuple(passive)
        self.max_take = int(max_take)
        self.taken = 0  # messages taken so far
        self._guard = node.create_guard_condition(_never_called)
        self._context = node.context
        self._wait_set = _rclpy.WaitSet(len(self.subscriptions), 1, 0, 0, 0, 0, node.context.handle)

    def wake(self) -> None:
        """End the current (or the next) :meth:`take`'s wait."""
        self._guard.trigger()

    def take(self, timeout_s: float) -> int:
        """Wait up to ``timeout_s`` [s] for messages, then hand every message there to its callback; returns how
        many. A callback's exception propagates (the node's callbacks count bad input and never raise)."""
        got = wait_and_take(self._wait_set, self._guard, self.subscriptions, timeout_s, self.max_take, self.passive)
        for sub, msg, info in got:
            if isinstance(sub.callback, WithMessageInfo):
                sub.callback(msg, info)
            else:
                sub.callback(msg)
        self.taken += len(got)
        return len(got)


def _never_called() -> None:
    """The guard condition's callback: its node is in no executor, so nothing calls it."""
