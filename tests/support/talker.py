"""Test-only node: publishes sensor_msgs/Image at a fixed rate with header stamps and a counter.

Used by the launcher and graph tests as a small real publisher. Parameters:
``rate_hz``, ``width``, ``height``, ``topic``, ``exit_after`` (messages; 0 = never),
``exit_code`` (when it exits by itself), ``busy_ms`` (CPU time each publish takes: a signal then
lands inside a callback).
"""

from __future__ import annotations

import sys
import time

from sensor_msgs.msg import Image

from rock_msgs_py.contract import QOS_SENSOR
from rock_msgs_py.node_base import RockNode, run_node, to_qos


class Talker(RockNode):
    def __init__(self) -> None:
        super().__init__("talker")
        rate = self.declare("rate_hz", 20.0, "publish rate [Hz]", range=(0.1, 1000.0))
        self.width = self.declare("width", 64, "image width [px]", range=(1, 4096))
        self.height = self.declare("height", 48, "image height [px]", range=(1, 4096))
        topic = self.declare("topic", "camera/image_raw", "topic to publish on", read_only=True)
        self.exit_after = self.declare("exit_after", 0, "exit after this many messages (0 = never)", range=(0, 10**9))
        self.exit_code = self.declare("exit_code", 0, "exit code when exiting by itself", range=(0, 255))
        self.busy_ms = self.declare("busy_ms", 0.0, "CPU time spent in each timer callback [ms]", range=(0.0, 1000.0))
        self.pub = self.create_publisher(Image, topic, to_qos(QOS_SENSOR))
        self.n = 0
        self.create_timer(1.0 / rate, self._tick)

    def _tick(self) -> None:
        end = time.perf_counter() + self.busy_ms * 1e-3
        while time.perf_counter() < end:  # Python bytecode running: where a signal's handler would run
            pass
        msg = Image(height=self.height, width=self.width, encoding="mono8", step=self.width)
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = str(self.n)
        msg.data = bytes(self.width * self.height)
        self.pub.publish(msg)
        self.n += 1
        self.count("published")
        if self.exit_after and self.n >= self.exit_after:
            self.get_logger().info(f"published {self.n} messages, exiting with {self.exit_code}")
            sys.exit(self.exit_code)


if __name__ == "__main__":
    raise SystemExit(run_node(Talker))
