"""``sensor_msgs/CameraInfo`` <-> :class:`rock_geometry.camera.PinholeCamera`.

Reading a message needs no ROS import (:meth:`PinholeCamera.from_camera_info` reads its fields); writing
one lives here, with the ROS message class.
"""

from __future__ import annotations

from pathlib import Path

from builtin_interfaces.msg import Time
from sensor_msgs.msg import CameraInfo

from rock_geometry.camera import PinholeCamera
from rock_msgs_py.pose_msgs import as_stamp

__all__ = ["CameraInfo", "camera_info_from_yaml", "camera_to_info"]


def camera_to_info(cam: PinholeCamera, stamp: Time | int | None = None, frame_id: str = "camera_optical") -> CameraInfo:
    """Camera -> ``sensor_msgs/CameraInfo`` (stamp: Time, int ns or None)."""
    msg = CameraInfo()
    msg.header.stamp = as_stamp(stamp)
    msg.header.frame_id = frame_id
    msg.width, msg.height = cam.width, cam.height
    msg.distortion_model = cam.distortion_model
    msg.d = [float(v) for v in cam.D]
    msg.k = cam.K.reshape(9)
    msg.r = cam.rectification.reshape(9)
    msg.p = cam.projection.reshape(12)
    return msg


def camera_info_from_yaml(
    path: str | Path, stamp: Time | int | None = None, frame_id: str = "camera_optical"
) -> CameraInfo:
    """Read a calibration YAML straight into a ``sensor_msgs/CameraInfo``."""
    return camera_to_info(PinholeCamera.from_yaml(path), stamp, frame_id)
