"""A scripted stand-in for the graph in front of the field view: what ``field_view`` subscribes to, at 30 Hz.

:class:`ViewFeed` attaches to an rclpy node (the test's probe) and publishes, per frame and with one stamp
(the machine clock, as a live camera):

- ``camera/camera_info`` (the committed site's camera, 640x480);
- ``rock/camera_pose`` (``T_slope_camera``, a fixed pose: the site's predefined init pose by default) and
  ``rock/camera_pose/status`` (``source`` as set by :meth:`ViewFeed.set_source`);
- ``rock/overlay/image/compressed``: a JPEG whose colour block shows the layer and opacity the node's
  parameters ``layers`` / ``alpha`` hold — the node plays the overlay renderer's parameter interface
  (``field_view`` sets them through ``<node>/set_parameters``), so a layer switch changes the pixels.

The JPEG of each (layer, opacity) state is encoded once; a frame costs a publish, not an encode.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import cv2
import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.parameter import Parameter
from sensor_msgs.msg import CameraInfo, CompressedImage

from rock_geometry.camera import PinholeCamera
from rock_msgs_py import contract as C
from rock_msgs_py.camera_msgs import camera_to_info
from rock_msgs_py.node_base import to_qos
from rock_msgs_py.pose_msgs import matrix_to_pose, ns_to_stamp

#: the colour block of each layer (RGB), so a test can tell the layers apart on the page
LAYER_RGB = {
    "joint_sets": (200, 30, 200),
    "planar": (230, 40, 20),
    "wedge": (20, 160, 40),
    "toppling": (30, 60, 230),
    "": (128, 128, 128),
}


class ViewFeed:
    """Publish a field view's inputs from ``node`` at ``rate_hz``; see the module docstring."""

    def __init__(self, node: Any, T_slope_camera: np.ndarray, camera: PinholeCamera, rate_hz: float = 30.0) -> None:
        self.node = node
        self.T = np.asarray(T_slope_camera, np.float64)
        self.camera = camera
        self.source = C.POSE_SOURCE_NONE
        self.published = 0
        node.declare_parameter("layers", ["planar"])
        node.declare_parameter("alpha", 0.6)
        node.declare_parameter("guide.enabled", True)
        self.param_sets: list[dict[str, Any]] = []
        node.add_post_set_parameters_callback(self._on_params)
        stream, reliable = to_qos(C.QOS_STREAM), to_qos(C.QOS_RELIABLE)
        self.pub_img = node.create_publisher(CompressedImage, C.TOPIC_OVERLAY_COMPRESSED, stream)
        self.pub_info = node.create_publisher(CameraInfo, C.TOPIC_CAMERA_INFO, stream)
        self.pub_pose = node.create_publisher(PoseWithCovarianceStamped, C.TOPIC_CAMERA_POSE, reliable)
        self.pub_status = node.create_publisher(DiagnosticArray, C.TOPIC_CAMERA_POSE_STATUS, reliable)
        self._jpeg: dict[tuple[str, float], bytes] = {}
        self._lock = threading.Lock()
        self.timer = node.create_timer(1.0 / rate_hz, self.tick)

    def _on_params(self, params: list[Parameter]) -> None:
        self.param_sets.append({p.name: p.value for p in params})

    def set_source(self, source: str) -> None:
        self.source = source

    def jpeg(self) -> bytes:
        layers = list(self.node.get_parameter("layers").value or [])
        alpha = float(self.node.get_parameter("alpha").value)
        key = (layers[0] if layers else "", round(alpha, 2))
        with self._lock:
            if key not in self._jpeg:
                h, w = self.camera.height, self.camera.width
                yy, xx = np.mgrid[0:h, 0:w]
                img = np.stack([(xx * 255 // w), (yy * 255 // h), np.full_like(xx, 90)], axis=-1).astype(np.float32)
                block = np.array(LAYER_RGB.get(key[0], LAYER_RGB[""]), np.float32)
                sl = (slice(h // 4, 3 * h // 4), slice(w // 4, 3 * w // 4))
                img[sl] = (1 - key[1]) * img[sl] + key[1] * block
                ok, buf = cv2.imencode(".jpg", cv2.cvtColor(img.astype(np.uint8), cv2.COLOR_RGB2BGR))
                assert ok
                self._jpeg[key] = buf.tobytes()
            return self._jpeg[key]

    def tick(self) -> None:
        stamp_ns = time.time_ns()
        stamp = ns_to_stamp(stamp_ns)
        info = camera_to_info(self.camera, stamp, C.FRAME_CAMERA)
        self.pub_info.publish(info)
        status = DiagnosticArray()
        status.header.stamp = stamp
        status.status = [
            DiagnosticStatus(
                name="pose_arbiter",
                values=[
                    KeyValue(key="source", value=self.source),
                    KeyValue(key="inlier_ratio", value="0.71" if self.source == C.POSE_SOURCE_EDGE else "0.2"),
                    KeyValue(key="since_lock_s", value="0.0"),
                ],
            )
        ]
        self.pub_status.publish(status)
        pose = PoseWithCovarianceStamped()  # a pose every frame (a VIO pose while "unlocked")
        pose.header.stamp, pose.header.frame_id = stamp, C.FRAME_SLOPE
        pose.pose.pose = matrix_to_pose(self.T)
        cov = np.zeros(36)
        cov[0] = cov[7] = cov[14] = 0.01**2
        cov[21] = cov[28] = cov[35] = 1e-4
        pose.pose.covariance = cov.tolist()
        self.pub_pose.publish(pose)
        msg = CompressedImage()
        msg.header.stamp, msg.header.frame_id = stamp, C.FRAME_CAMERA
        msg.format = "rgb8; jpeg compressed bgr8"
        msg.data = self.jpeg()
        self.pub_img.publish(msg)
        self.published += 1
