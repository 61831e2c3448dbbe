"""The private input node of a node whose subscriptions a worker thread takes itself (issue 28 §2).

``vio_fallback`` (:class:`~rock_tracking.nodes.vio_fallback.WorkerInbox`) and ``bag_recorder``
(:class:`~rock_tracking.nodes.recorder.BatchInbox`) subscribe through a second rclpy node that is in no executor:
an executor would run one callback per message; a thread waiting on the subscriptions with a wait set takes them
instead.
"""

from __future__ import annotations

from collections.abc import Sequence
from contextlib import ExitStack
from typing import Any

from rclpy.node import Node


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
