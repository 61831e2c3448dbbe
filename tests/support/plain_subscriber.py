"""A plain ROS 2 subscriber that knows nothing of RockAR: rclpy, standard messages and numpy only.

``python tests/support/plain_subscriber.py SECONDS [NAMESPACE]`` subscribes to the topics a
foreign robot stack would use — the camera pose, the VIO odometry, the pose and tracker status,
the map layers and template edges (latched) and the overlay image — decodes each with standard
tools (PointCloud2 fields by byte offset with numpy, Image rows by ``step`` and ``encoding``, JPEG
by its markers) and prints ONE JSON line summarising what it got, then exits.  It stops early once
every topic has delivered.  It deliberately imports nothing of this repository; the summary lists
any ``rock*`` module found in ``sys.modules`` so a test can check that.
"""

from __future__ import annotations

import json
import sys
import time
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CompressedImage, Image, PointCloud2, PointField
from visualization_msgs.msg import Marker

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)

# PointField datatype -> numpy type (sensor_msgs/PointField constants)
NUMPY_OF = {
    PointField.INT8: np.int8,
    PointField.UINT8: np.uint8,
    PointField.INT16: np.int16,
    PointField.UINT16: np.uint16,
    PointField.INT32: np.int32,
    PointField.UINT32: np.uint32,
    PointField.FLOAT32: np.float32,
    PointField.FLOAT64: np.float64,
}

TOPICS: dict[str, tuple[Any, QoSProfile]] = {
    "rock/camera_pose": (PoseWithCovarianceStamped, RELIABLE),
    "rock/vio/odom": (Odometry, RELIABLE),
    "rock/camera_pose/status": (DiagnosticArray, RELIABLE),
    "rock/edge/status": (DiagnosticArray, RELIABLE),
    "rock/edge/pose": (PoseWithCovarianceStamped, RELIABLE),
    "rock/map/planar": (PointCloud2, LATCHED),
    "rock/map/joint_sets": (PointCloud2, LATCHED),
    "rock/template/edges": (Marker, LATCHED),
    "rock/overlay/image": (Image, qos_profile_sensor_data),
    "rock/overlay/image/compressed": (CompressedImage, qos_profile_sensor_data),
}


def decode_cloud(msg: PointCloud2) -> dict[str, Any]:
    """Every field by its offset (numpy strided view of ``data``), then a few statistics."""
    order = ">" if msg.is_bigendian else "<"
    dt = np.dtype(
        {
            "names": [f.name for f in msg.fields],
            "formats": [np.dtype(NUMPY_OF[f.datatype]).newbyteorder(order) for f in msg.fields],
            "offsets": [f.offset for f in msg.fields],
            "itemsize": msg.point_step,
        }
    )
    raw = np.frombuffer(bytes(msg.data), np.uint8).reshape(msg.height, msg.row_step)[:, : msg.width * msg.point_step]
    pts = np.ascontiguousarray(raw).view(dt).reshape(-1)
    xyz = np.stack([pts["x"], pts["y"], pts["z"]], axis=1).astype(np.float64)
    out: dict[str, Any] = {
        "frame_id": msg.header.frame_id,
        "fields": [[f.name, f.offset, f.datatype] for f in msg.fields],
        "points": int(pts.size),
        "finite": bool(np.isfinite(xyz).all()),
        "xyz_min": xyz.min(axis=0).tolist() if len(xyz) else [],
        "xyz_max": xyz.max(axis=0).tolist() if len(xyz) else [],
    }
    if "rgb" in dt.names:
        u = pts["rgb"].astype(np.float32).view(np.uint32)  # PCL packing 0x00RRGGBB
        rgb = np.stack([(u >> 16) & 255, (u >> 8) & 255, u & 255], axis=1)
        out["rgb_distinct"] = int(len(np.unique(rgb, axis=0)))
    for name in ("susceptibility", "set_id"):
        if name in dt.names:
            v = pts[name].astype(np.float64)
            out[name] = [float(v.min()), float(v.max())] if v.size else []
    return out


def decode_image(msg: Image) -> dict[str, Any]:
    """Rows by ``step``, pixels by ``encoding`` (8-bit encodings only, like most viewers)."""
    channels = {"rgb8": 3, "bgr8": 3, "mono8": 1, "rgba8": 4, "bgra8": 4}[msg.encoding]
    rows = np.frombuffer(bytes(msg.data), np.uint8).reshape(msg.height, msg.step)
    img = rows[:, : msg.width * channels].reshape(msg.height, msg.width, channels)
    return {
        "width": msg.width,
        "height": msg.height,
        "encoding": msg.encoding,
        "step": msg.step,
        "mean": float(img.mean()),
        "std": float(img.std()),
        "frame_id": msg.header.frame_id,
    }


def decode_pose(p: Any, frame_id: str, cov: Any) -> dict[str, Any]:
    q = np.array([p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w])
    c = np.asarray(cov, np.float64).reshape(6, 6)
    return {
        "frame_id": frame_id,
        "position": [p.position.x, p.position.y, p.position.z],
        "quat_norm": float(np.linalg.norm(q)),
        "cov_finite": bool(np.isfinite(c).all()),
        "cov_symmetric": bool(np.allclose(c, c.T)),
    }


def summarise(topic: str, msg: Any) -> dict[str, Any]:
    if isinstance(msg, PoseWithCovarianceStamped):
        return decode_pose(msg.pose.pose, msg.header.frame_id, msg.pose.covariance)
    if isinstance(msg, Odometry):
        d = decode_pose(msg.pose.pose, msg.header.frame_id, msg.pose.covariance)
        d["child_frame_id"] = msg.child_frame_id
        return d
    if isinstance(msg, DiagnosticArray):
        return {"statuses": [{"name": s.name, "values": {kv.key: kv.value for kv in s.values}} for s in msg.status]}
    if isinstance(msg, PointCloud2):
        return decode_cloud(msg)
    if isinstance(msg, Marker):
        pts = np.array([[p.x, p.y, p.z] for p in msg.points]).reshape(-1, 3)
        return {
            "type": msg.type,
            "points": len(pts),
            "frame_id": msg.header.frame_id,
            "finite": bool(np.isfinite(pts).all()),
        }
    if isinstance(msg, Image):
        return decode_image(msg)
    if isinstance(msg, CompressedImage):
        data = bytes(msg.data)
        return {"format": msg.format, "bytes": len(data), "jpeg": data[:2] == b"\xff\xd8" and data[-2:] == b"\xff\xd9"}
    return {}


def main() -> int:
    seconds = float(sys.argv[1])
    ns = sys.argv[2].rstrip("/") + "/" if len(sys.argv) > 2 else ""
    rclpy.init()
    node = rclpy.create_node("plain_subscriber")
    got: dict[str, dict[str, Any]] = {}
    counts: dict[str, int] = {}

    def on(topic: str, msg: Any) -> None:
        counts[topic] = counts.get(topic, 0) + 1
        if topic == "rock/camera_pose/status" and topic in got:
            # keep a status that says EDGE once one arrived (the source is what a foreign stack reads)
            sources = [s["values"].get("source") for s in got[topic]["statuses"]]
            if "EDGE" in sources:
                return
        if topic == "rock/edge/status" and topic in got:
            # likewise a TRACKING one (a busy tracker also reports the frames it dropped, state SKIPPED)
            if got[topic]["statuses"][0]["values"].get("state") == "TRACKING":
                return
        got[topic] = summarise(topic, msg)

    subs = [
        node.create_subscription(cls, ns + topic, lambda m, t=topic: on(t, m), qos)
        for topic, (cls, qos) in TOPICS.items()
    ]
    deadline = time.monotonic() + seconds
    try:
        while time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
            if len(got) == len(TOPICS) and all(
                counts[t] >= 3 for t in TOPICS if "map" not in t and "template" not in t
            ):
                break
    finally:
        for s in subs:
            node.destroy_subscription(s)
        node.destroy_node()
        rclpy.try_shutdown()
    ours = sorted(m for m in sys.modules if m.split(".")[0].startswith("rock") or m.split(".")[0] == "tests")
    print(json.dumps({"received": got, "counts": counts, "rock_modules": ours}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
