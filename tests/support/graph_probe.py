"""Test-only probe process: which topics can it see, and how many messages of one topic arrive?

``python -m tests.support.graph_probe SECONDS [TOPIC]`` spins for SECONDS and prints
one JSON line: ``{"topics": [...], "publishers": P, "received": N}`` — every topic it
discovered (its own subscription included), the publishers of TOPIC it discovered,
and the messages of TOPIC it received. Used from other network
namespaces, so it imports nothing of RockAR's (a plain rclpy participant).
"""

from __future__ import annotations

import json
import sys
import time

import rclpy
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image


def main() -> int:
    seconds = float(sys.argv[1])
    topic = sys.argv[2] if len(sys.argv) > 2 else None
    rclpy.init()
    node = rclpy.create_node("graph_probe")
    received = [0]
    if topic:
        node.create_subscription(
            Image, topic, lambda _m: received.__setitem__(0, received[0] + 1), qos_profile_sensor_data
        )
    seen: set[str] = set()
    publishers = 0
    deadline = time.monotonic() + seconds
    try:
        while time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
            seen.update(name for name, _ in node.get_topic_names_and_types())
            if topic:
                publishers = max(publishers, node.count_publishers(topic))
            if topic and received[0] >= 5:
                break
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    print(json.dumps({"topics": sorted(seen), "publishers": publishers, "received": received[0]}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
