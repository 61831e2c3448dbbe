"""Camera frames out of a bag as numpy arrays (for evaluation and offline tools)."""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Iterator
from typing import Any

import numpy as np

from rock_msgs_py import image as image_conv
from rock_msgs_py.contract import TOPIC_CAMERA_INFO, TOPIC_IMAGE, TOPIC_IMAGE_COMPRESSED
from rock_tracking.bag.errors import BagError
from rock_tracking.bag.reader import BagReader, decode, open_bag
from rock_tracking.bag.writer import topic_key

#: frames held back while waiting for their camera_info
MAX_PENDING = 8


def stamp_ns(header: Any) -> int:
    """``header.stamp`` as integer nanoseconds."""
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _to_array(msg: Any, compressed: bool) -> np.ndarray:
    if compressed:
        return image_conv.compressed_to_array(msg)
    return image_conv.image_to_array(msg)


def read_camera_frames(
    path: str | os.PathLike[str] | BagReader,
    *,
    image_topic: str | None = None,
    info_topic: str = TOPIC_CAMERA_INFO,
) -> Iterator[tuple[int, np.ndarray, Any | None]]:
    """Yield ``(stamp_ns, image, camera_info or None)`` for every camera frame of a bag.

    ``image`` is (H, W) or (H, W, C) as :func:`rock_msgs_py.image.image_to_array`
    gives it (RGB order for ``rgb8``; a decoded JPEG/PNG is RGB too).  Frames
    come from ``camera/image_raw`` (``sensor_msgs/Image``) when the bag has it,
    else from ``camera/image_raw/compressed`` (``sensor_msgs/CompressedImage``);
    ``image_topic`` chooses explicitly.  ``camera_info`` is the
    ``sensor_msgs/CameraInfo`` with the same header stamp, else the latest one
    recorded before the frame, else None.  ``stamp_ns`` is the image header
    stamp [ns].
    """
    bag = path if isinstance(path, BagReader) else open_bag(path)
    topics = bag.topics

    def found(name: str) -> str | None:
        hits = [t for t in bag.find_topics(name) if topics.get(t, ("", 0))[1] > 0]
        return hits[0] if len(hits) == 1 else None

    if image_topic is None:
        image_topic = found(TOPIC_IMAGE) or found(TOPIC_IMAGE_COMPRESSED)
        if image_topic is None:
            raise BagError(
                f"{bag.path}: no camera frames on {TOPIC_IMAGE} or {TOPIC_IMAGE_COMPRESSED}; "
                f"topics with messages: {sorted(t for t, (_, n) in topics.items() if n)}"
            )
    key = (bag.find_topics(image_topic) or [topic_key(image_topic)])[0]
    if key not in topics:
        raise BagError(f"{bag.path}: topic {key} is not in the bag; topics: {sorted(topics)}")
    msgtype = topics[key][0]
    if msgtype not in ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"):
        raise BagError(f"{bag.path}: topic {key} is {msgtype}, not sensor_msgs/msg/Image or CompressedImage")
    compressed = msgtype.endswith("CompressedImage")
    # the camera_info in the image topic's namespace (``/robot1/camera/...`` -> ``/robot1``)
    image_ns = key.rsplit("/camera/", 1)[0] if "/camera/" in key else ""
    candidates = bag.find_topics(info_topic)
    info_key = next(
        (c for c in candidates if c.startswith(image_ns + "/")), candidates[0] if candidates else topic_key(info_topic)
    )
    selected = [key, info_key] if info_key in topics else [key]
    # One pass in log-time order.  A frame waits in ``pending`` (at most MAX_PENDING frames) for the
    # camera_info with its stamp, which a driver publishes just after the image; meanwhile it keeps
    # the info that was latest when it was recorded as the fallback.
    pending: deque[tuple[int, Any, Any]] = deque()  # (stamp_ns, image msg, latest info at its log time)
    latest = None

    def release(item: tuple[int, Any, Any], info: Any | None) -> tuple[int, np.ndarray, Any | None]:
        s, msg, fallback = item
        return s, _to_array(msg, compressed), info if info is not None else fallback

    for m in bag.messages(selected):
        msg = decode(m)
        s = stamp_ns(msg.header)
        if m.topic == info_key:
            latest = msg
            while pending and pending[0][0] <= s:
                item = pending.popleft()
                yield release(item, msg if item[0] == s else None)
            continue
        pending.append((s, msg, latest))
        while len(pending) > MAX_PENDING:
            yield release(pending.popleft(), None)
    while pending:
        yield release(pending.popleft(), None)
