"""The private input node of a node whose subscriptions a worker thread takes itself (issue 28 §2).

``vio_fallback`` (:class:`~rock_tracking.nodes.vio_fallback.WorkerInbox`) and ``bag_recorder``
(:class:`~rock_tracking.nodes.recorder.BatchInbox`) subscribe through a second rclpy node that is in no executor:
an executor would run one callback per message; a thread waiting on the subscriptions with a wait set takes them
instead.
"""

from __future__ import annotations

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
