"""WorkerInbox (vio_fallback's and field_view's inputs): a thread that waits on subscriptions of a node in no
executor (a wait set) gets every message, in order, through the subscription's own callback, as the executor
did; a passive subscription's messages come with every take; a WithMessageInfo callback gets rmw's message info
too (issue 28)."""

from __future__ import annotations

import threading
import time
from typing import Any

import pytest

pytestmark = pytest.mark.graph


def test_the_inbox_takes_every_message_in_order_and_wakes_on_request(ros_process_env: dict[str, str]) -> None:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.node import Node
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import CameraInfo

    from rock_msgs_py import contract as C
    from rock_msgs_py.node_base import WithMessageInfo, to_qos
    from rock_tracking.nodes.inputs import WorkerInbox

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(ros_process_env["ROS_DOMAIN_ID"]))
    pub_node = Node("inbox_test_pub", context=ctx)
    inputs = Node("inbox_test_inputs", context=ctx, start_parameter_services=False, enable_rosout=False)
    got: list[tuple[str, Any]] = []
    try:
        rel = to_qos(C.QosSpec("reliable", "volatile", 50))
        subs = [
            inputs.create_subscription(CameraInfo, "inbox/info", lambda b: got.append(("info", b)), rel, raw=True),
            inputs.create_subscription(DiagnosticArray, "inbox/status", lambda m: got.append(("status", m)), rel),
        ]
        infos_seen: list[dict[str, Any]] = []
        on_passive = WithMessageInfo(lambda b, info: (got.append(("passive", b)), infos_seen.append(info)))
        passive = inputs.create_subscription(CameraInfo, "inbox/passive", on_passive, rel, raw=True)
        inbox = WorkerInbox(inputs, subs, passive=(passive,), max_take=7)
        pub_passive = pub_node.create_publisher(CameraInfo, "inbox/passive", rel)
        pub_info = pub_node.create_publisher(CameraInfo, "inbox/info", rel)
        pub_status = pub_node.create_publisher(DiagnosticArray, "inbox/status", rel)
        deadline = time.monotonic() + 30
        pubs = (pub_info, pub_status, pub_passive)
        while time.monotonic() < deadline and any(p.get_subscription_count() == 0 for p in pubs):
            time.sleep(0.02)
        assert inbox.take(0.0) == 0  # nothing there: returns at once
        n = 20
        for k in range(n):
            info = CameraInfo(width=k + 1, height=2)
            pub_info.publish(info)
            pub_status.publish(DiagnosticArray(status=[DiagnosticStatus(name=f"s{k}")]))
            pub_passive.publish(CameraInfo(width=100 + k, height=2))
        deadline = time.monotonic() + 30
        while len(got) < 3 * n and time.monotonic() < deadline:
            inbox.take(0.5)  # the passive subscription's messages come with the others' (or at the timeout)
        assert inbox.take(0.0) == 0 and inbox.taken == 3 * n == len(got)
        passives = [deserialize_message(b, CameraInfo).width for kind, b in got if kind == "passive"]
        assert passives == list(range(100, 100 + n))
        assert len(infos_seen) == n and all(int(i["source_timestamp"]) > 0 for i in infos_seen)
        infos = [deserialize_message(b, CameraInfo).width for kind, b in got if kind == "info"]
        statuses = [m.status[0].name for kind, m in got if kind == "status"]
        assert infos == list(range(1, n + 1))  # raw bytes, every one, in order
        assert statuses == [f"s{k}" for k in range(n)]  # rclpy messages, every one, in order
        # wake(): another thread ends a long wait (the node's destroy_node)
        threading.Timer(0.2, inbox.wake).start()
        t0 = time.monotonic()
        assert inbox.take(60.0) == 0
        assert time.monotonic() - t0 < 30.0
    finally:
        inputs.destroy_node()
        pub_node.destroy_node()
        rclpy.try_shutdown(context=ctx)
