"""``topic_monitor``: counts messages, rate and header-stamp latency on chosen topics.

A diagnostics tool for the graph (and the system bench): it subscribes *raw*
(CDR bytes, no deserialisation) to each topic in ``topics``, discovers its type
from the graph, and reports per topic ``<topic>.count``, ``<topic>.hz``,
``<topic>.publishers`` (publishers matched by its subscription) and,
for messages that start with a ``std_msgs/Header``, ``<topic>.latency_ms``
(receive time minus header stamp, p50 over the last window) on ``diagnostics``.
"""

from __future__ import annotations

import functools
import importlib
import statistics
import struct
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

from rclpy.qos import QoSProfile, qos_profile_sensor_data

from rock_msgs_py.node_base import SMALL_SHM_SEGMENT_BYTES, RockNode, run_node
from rock_msgs_py.paramspec import NodeSchema, param

#: history depth of each monitored topic [messages]
QUEUE_DEPTH = 50


def header_stamp_ns(cdr: bytes) -> int | None:
    """Header stamp [ns] read from the CDR bytes of a message whose first field is a std_msgs/Header."""
    if len(cdr) < 12:
        return None
    little = cdr[1] & 1 == 1  # encapsulation id 0x0001 = CDR_LE, 0x0000 = CDR_BE
    sec, nsec = struct.unpack_from("<iI" if little else ">iI", cdr, 4)
    return int(sec) * 1_000_000_000 + int(nsec)


def message_class(type_name: str) -> Any:
    """``sensor_msgs/msg/Image`` → the rosidl Python class."""
    pkg, _, name = type_name.replace("/msg/", "/").partition("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


@dataclass(frozen=True)
class TopicMonitorParams:
    """Every ``topic_monitor`` parameter."""

    topics: list[str] = param(["camera/image_raw"], "topics to monitor (relative names are namespaced)")
    window: int = param(100, "messages kept per topic for rate/latency", range=(2, 10000))


SCHEMA = NodeSchema(
    node="topic_monitor",
    package="rock_tracking",
    summary="Topic monitor: message counts, rate and header-stamp latency of chosen topics.",
    sections=(("parameters", TopicMonitorParams),),
    module=__name__,
)


class TopicMonitor(RockNode):
    SHM_SEGMENT_BYTES = SMALL_SHM_SEGMENT_BYTES  # publishes diagnostics only

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("topic_monitor", **kwargs)
        p = self._params = SCHEMA.build(TopicMonitorParams, self.declare_schema(SCHEMA))
        self.topics: list[str] = list(p.topics)
        self.window = int(p.window)
        self.subs: dict[str, Any] = {}
        self.arrivals: dict[str, deque[float]] = {}
        self.latency: dict[str, deque[float]] = {}
        self.has_header: dict[str, bool] = {}
        self.create_timer(0.5, self._discover)
        self.create_timer(self.DIAGNOSTICS_PERIOD_S, self._summarise)  # diagnostics go out at this rate

    def _discover(self) -> None:
        if self.subs.keys() >= {self.resolve_topic_name(t) for t in self.topics}:
            return  # every topic subscribed: no graph query (a walk of every endpoint of the graph) twice a second
        known = dict(self.get_topic_names_and_types())
        for topic in self.topics:
            full = self.resolve_topic_name(topic)
            if full in self.subs or full not in known:
                continue
            type_name = known[full][0]
            cls = message_class(type_name)
            self.has_header[full] = next(iter(cls.get_fields_and_field_types()), "") == "header"
            self.arrivals[full] = deque(maxlen=self.window)
            self.latency[full] = deque(maxlen=self.window)
            # best effort (matches every publisher) with a deep history: a busy moment must not lose counts
            qos = QoSProfile(
                depth=QUEUE_DEPTH,
                reliability=qos_profile_sensor_data.reliability,
                durability=qos_profile_sensor_data.durability,
            )
            self.subs[full] = self.create_subscription(cls, full, functools.partial(self._on_msg, full), qos, raw=True)
            self.set_status(f"{full}.type", type_name)

    def _on_msg(self, topic: str, data: bytes) -> None:
        now_ns = time.time_ns()
        self.count(f"{topic}.count")
        self.arrivals[topic].append(now_ns * 1e-9)
        if self.has_header[topic]:
            stamp = header_stamp_ns(data)
            if stamp:
                self.latency[topic].append((now_ns - stamp) * 1e-6)

    def _summarise(self) -> None:
        for topic, sub in self.subs.items():
            self.set_status(f"{topic}.publishers", sub.get_publisher_count())  # matched on this side
        for topic, arr in self.arrivals.items():
            if len(arr) >= 2:
                self.set_status(f"{topic}.hz", f"{(len(arr) - 1) / max(arr[-1] - arr[0], 1e-9):.2f}")
            if self.latency[topic]:
                self.set_status(f"{topic}.latency_ms", f"{statistics.median(self.latency[topic]):.2f}")


def main(args: list[str] | None = None) -> int:
    return run_node(TopicMonitor, args)


if __name__ == "__main__":
    raise SystemExit(main())
