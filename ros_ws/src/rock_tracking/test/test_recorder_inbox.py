"""bag_recorder's BatchInbox: its thread takes the subscriptions of a node in no executor in batches, hands on every
message once, in the middleware's reception order across the topics, with rmw's message info (the bag's times);
a topic subscribed again (latched ones, per new bag) replaces the old subscription; stop() ends the thread
(issue 28 §2)."""

from __future__ import annotations

import threading
import time
from typing import Any

import pytest

pytestmark = pytest.mark.graph


def _wait(cond: Any, timeout: float = 30.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not cond():
        time.sleep(0.01)
    return bool(cond())


def test_the_batch_inbox_hands_on_every_message_in_reception_order(ros_process_env: dict[str, str]) -> None:
    import rclpy
    from rclpy.node import Node
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import CameraInfo
    from std_msgs.msg import String

    from rock_msgs_py import contract as C
    from rock_msgs_py.node_base import to_qos
    from rock_tracking.nodes.recorder import BatchInbox, subscription_qos

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(ros_process_env["ROS_DOMAIN_ID"]))
    pub_node = Node("batch_inbox_test_pub", context=ctx)
    inputs = Node("batch_inbox_test_inputs", context=ctx, start_parameter_services=False, enable_rosout=False)
    got: list[tuple[str, bytes, dict[str, Any]]] = []
    lock = threading.Lock()

    def on_message(name: str, data: bytes, info: dict[str, Any]) -> None:
        assert threading.current_thread().name == "bag-take"
        with lock:
            got.append((name, data, info))

    inbox = BatchInbox(inputs, on_message, period_s=0.25)
    try:
        rel = C.QosSpec("reliable", "volatile", 50)
        inbox.subscribe("/batch/a", CameraInfo, subscription_qos(rel))
        inbox.subscribe("/batch/b", String, subscription_qos(rel))
        pub_a = pub_node.create_publisher(CameraInfo, "/batch/a", to_qos(rel))
        pub_b = pub_node.create_publisher(String, "/batch/b", to_qos(rel))
        assert _wait(lambda: pub_a.get_subscription_count() > 0 and pub_b.get_subscription_count() > 0)
        n = 40
        for k in range(n):  # interleaved: a0 b0 a1 b1 ...
            pub_a.publish(CameraInfo(width=k + 1, height=2))
            pub_b.publish(String(data=f"b{k}"))
            time.sleep(0.002)
        assert _wait(lambda: len(got) >= 2 * n)
        time.sleep(0.3)
        assert inbox.taken == len(got) == 2 * n  # every message once
        assert inbox.batches < n  # several messages per wake-up (0.25 s between takes, 80 messages in ~0.2 s)
        recv = [int(info["received_timestamp"]) for _, _, info in got]
        assert recv == sorted(recv) and all(t > 0 for t in recv)  # reception order across the two topics
        a = [deserialize_message(d, CameraInfo).width for name, d, _ in got if name == "/batch/a"]
        b = [deserialize_message(d, String).data for name, d, _ in got if name == "/batch/b"]
        assert a == list(range(1, n + 1)) and b == [f"b{k}" for k in range(n)]
        assert all(int(info["source_timestamp"]) <= int(info["received_timestamp"]) for _, _, info in got)
        # subscribing again replaces the subscription: one subscriber, each new message once
        inbox.subscribe("/batch/a", CameraInfo, subscription_qos(rel))
        assert inbox.names() == ["/batch/a", "/batch/b"]
        assert _wait(lambda: pub_a.get_subscription_count() == 1)
        pub_a.publish(CameraInfo(width=999, height=2))
        assert _wait(lambda: len(got) == 2 * n + 1)
        time.sleep(0.3)
        assert len(got) == 2 * n + 1 and deserialize_message(got[-1][1], CameraInfo).width == 999
        inbox.unsubscribe("/batch/b")
        assert inbox.names() == ["/batch/a"]
        t0 = time.monotonic()
        inbox.stop()
        assert time.monotonic() - t0 < 5.0 and inbox.names() == []
        pub_a.publish(CameraInfo(width=1000, height=2))
        time.sleep(0.3)
        assert len(got) == 2 * n + 1  # nothing after stop()
    finally:
        inbox.stop()
        inputs.destroy_node()
        pub_node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def test_a_failing_message_costs_only_itself(ros_process_env: dict[str, str]) -> None:
    """on_message raising for one message: on_error gets it, the rest of its batch and the later ones still come."""
    import rclpy
    from rclpy.node import Node
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import CameraInfo

    from rock_msgs_py import contract as C
    from rock_msgs_py.node_base import to_qos
    from rock_tracking.nodes.recorder import BatchInbox, subscription_qos

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(ros_process_env["ROS_DOMAIN_ID"]))
    pub_node = Node("batch_inbox_fail_pub", context=ctx)
    inputs = Node("batch_inbox_fail_inputs", context=ctx, start_parameter_services=False, enable_rosout=False)
    got: list[int] = []
    errors: list[Exception] = []

    def on_message(name: str, data: bytes, info: dict[str, Any]) -> None:
        width = deserialize_message(data, CameraInfo).width
        if width == 3:
            raise RuntimeError("bad message")
        got.append(width)

    inbox = BatchInbox(inputs, on_message, period_s=0.25, on_error=errors.append)
    try:
        rel = C.QosSpec("reliable", "volatile", 50)
        inbox.subscribe("/batch_fail/a", CameraInfo, subscription_qos(rel))
        pub = pub_node.create_publisher(CameraInfo, "/batch_fail/a", to_qos(rel))
        assert _wait(lambda: pub.get_subscription_count() > 0)
        for k in range(1, 11):
            pub.publish(CameraInfo(width=k, height=2))
        assert _wait(lambda: len(got) >= 9)
        time.sleep(0.3)
        assert got == [1, 2, 4, 5, 6, 7, 8, 9, 10]
        assert len(errors) == 1 and "bad message" in str(errors[0])
    finally:
        inbox.stop()
        inputs.destroy_node()
        pub_node.destroy_node()
        rclpy.try_shutdown(context=ctx)
