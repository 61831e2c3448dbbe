"""rosbag2-compatible MCAP record / replay (issue 3 §3).

Public API::

    with BagWriter(directory, split_size_mb=None, split_duration_s=None, compression=None | "zstd") as w:
        w.add_topic("camera/image_raw", "sensor_msgs/msg/Image", QOS_SENSOR)
        w.write("camera/image_raw", cdr_bytes, log_time_ns)

    bag = open_bag(path)              # directory with metadata.yaml, or a bare .mcap file
    bag.topics                        # {"/camera/image_raw": ("sensor_msgs/msg/Image", 300), ...}
    for m in bag.messages(["camera/image_raw"]):   # BagMessage(topic, msgtype, log_time_ns, data)
        msg = decode(m)               # the rclpy message object
    for stamp_ns, rgb, info in read_camera_frames(path): ...

Topic names are stored absolute (``/camera/image_raw``) like rosbag2;
functions taking topic names accept relative ones too.  Everything raises
:class:`BagError` (a :class:`rock_geometry.errors.RockARError`) naming the file
and the problem.

The names are imported lazily (PEP 562 ``__getattr__``): a node that imports one submodule (the recorder:
``rock_tracking.bag.recording``) does not load the reader, the repair tool (tqdm) and the rest with it.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rock_tracking.bag.errors import BagError
    from rock_tracking.bag.frames import read_camera_frames, stamp_ns
    from rock_tracking.bag.mcapscan import scan_file
    from rock_tracking.bag.msgdef import message_definition, qos_from_yaml, qos_to_yaml
    from rock_tracking.bag.reader import BagMessage, BagReader, TopicInfo, decode, message_class, open_bag
    from rock_tracking.bag.repair import RepairReport, repair_bag
    from rock_tracking.bag.writer import BagWriter, topic_key

#: public name -> the submodule that defines it
_WHERE = {
    "BagError": "errors",
    "read_camera_frames": "frames",
    "stamp_ns": "frames",
    "scan_file": "mcapscan",
    "message_definition": "msgdef",
    "qos_from_yaml": "msgdef",
    "qos_to_yaml": "msgdef",
    "BagMessage": "reader",
    "BagReader": "reader",
    "TopicInfo": "reader",
    "decode": "reader",
    "message_class": "reader",
    "open_bag": "reader",
    "RepairReport": "repair",
    "repair_bag": "repair",
    "BagWriter": "writer",
    "topic_key": "writer",
}

__all__ = [
    "BagError",
    "BagMessage",
    "BagReader",
    "BagWriter",
    "RepairReport",
    "TopicInfo",
    "decode",
    "message_class",
    "message_definition",
    "open_bag",
    "qos_from_yaml",
    "qos_to_yaml",
    "read_camera_frames",
    "repair_bag",
    "scan_file",
    "stamp_ns",
    "topic_key",
]


def __getattr__(name: str) -> Any:
    """Import the submodule that defines ``name`` on first use."""
    where = _WHERE.get(name)
    if where is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{where}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_WHERE])
