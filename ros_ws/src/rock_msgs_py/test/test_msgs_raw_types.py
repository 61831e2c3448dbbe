"""rock_msgs_py.raw_types: raw endpoints with the type support alone, no Python message modules."""

from __future__ import annotations

import subprocess
import sys
import time
from typing import Any

import pytest


def test_raw_type_loads_no_message_module_and_no_numpy() -> None:
    """Importing rosidl's class of sensor_msgs/Imu would import every sensor_msgs message module and numpy."""
    code = (
        "import sys\nfrom rock_msgs_py.raw_types import raw_message_type\n"
        "t = raw_message_type('sensor_msgs/msg/Imu')\n"
        "assert t.__class__._TYPE_SUPPORT is not None\n"
        "print(sorted(m for m in sys.modules if m.startswith('sensor_msgs.msg') or m == 'numpy'))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def test_raw_type_names_and_errors() -> None:
    from rock_msgs_py.raw_types import raw_message_type, split_type_name

    assert split_type_name("geometry_msgs/msg/PoseWithCovarianceStamped") == (
        "geometry_msgs",
        "PoseWithCovarianceStamped",
    )
    assert split_type_name("/sensor_msgs/PointCloud2") == ("sensor_msgs", "PointCloud2")
    assert raw_message_type("sensor_msgs/msg/Imu") is raw_message_type("sensor_msgs/msg/Imu")
    with pytest.raises(ValueError):
        split_type_name("not a type")
    with pytest.raises(ImportError):
        raw_message_type("no_such_msgs/msg/Thing")
    with pytest.raises(AttributeError):
        raw_message_type("sensor_msgs/msg/NoSuchMessage")
    with pytest.raises(TypeError, match="raw"):
        raw_message_type("sensor_msgs/msg/Imu")()  # a stand-in never builds a message


@pytest.mark.parametrize(
    "type_name", ["sensor_msgs/msg/Imu", "geometry_msgs/msg/PoseWithCovarianceStamped", "sensor_msgs/msg/NavSatFix"]
)
def test_raw_endpoints_exchange_bytes_with_rosidl_endpoints(type_name: str, ros_process_env: dict[str, str]) -> None:
    """A raw subscription of the stand-in type matches a publisher of rosidl's class (same type name and hash)
    and gets its serialized bytes; a raw publisher of the stand-in reaches a typed subscription."""
    import importlib

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.serialization import deserialize_message, serialize_message

    from rock_msgs_py.raw_types import raw_message_type

    pkg, _, name = type_name.split("/")
    cls = getattr(importlib.import_module(f"{pkg}.msg"), name)
    msg = cls()
    msg.header.frame_id = "probe_frame"
    msg.header.stamp.sec = 42
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        node = rclpy.create_node("raw_types_probe", context=ctx)
        raw = raw_message_type(type_name)
        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        got_raw: list[bytes] = []
        got_typed: list[Any] = []
        node.create_subscription(raw, "raw_probe_a", got_raw.append, qos, raw=True)
        node.create_subscription(cls, "raw_probe_b", got_typed.append, qos)
        pub_typed = node.create_publisher(cls, "raw_probe_a", qos)
        pub_raw = node.create_publisher(raw, "raw_probe_b", qos)
        types = dict(node.get_topic_names_and_types())
        assert types["/raw_probe_a"] == [type_name] == types["/raw_probe_b"]
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        deadline = time.monotonic() + 20
        while (not got_raw or not got_typed) and time.monotonic() < deadline:
            pub_typed.publish(msg)
            pub_raw.publish(serialize_message(msg))
            ex.spin_once(timeout_sec=0.05)
        # the same message (not byte for byte: rmw leaves the alignment padding of some types undefined)
        assert got_raw and deserialize_message(got_raw[0], cls) == msg
        assert got_typed and got_typed[0] == msg
        ex.shutdown()
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
