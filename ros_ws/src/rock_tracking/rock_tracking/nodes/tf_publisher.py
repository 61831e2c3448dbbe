"""``tf_publisher``: the RockAR TF tree on ``/tf`` and ``/tf_static`` (docs/tf.md).

- ``/tf``: ``slope -> camera_optical`` for every ``rock/camera_pose`` (stamp, frame and values copied,
  so TF and the pose topic agree exactly);
- ``/tf_static`` (latched, one message with every static transform, as tf2_ros does):
  ``survey -> slope`` (the georeference origin: ``origin`` of ``template_path``, else the ``origin``
  parameter) and ``camera_optical -> imu`` (``T_camera_imu`` read from the parameters of
  ``calibration_node`` — the VIO, which owns the calibration — or this node's own ``T_camera_imu`` when
  ``calibration_node`` is ``''``).

The transforms themselves are built by :mod:`rock_tracking.tf_frames` (no rclpy).  Without a built
``tf2_msgs`` (no compiler at bootstrap) the node stays up, publishes nothing, and says so once and in its
diagnostics (``tf: unavailable``); recordings then get TF from the poses (docs/tf.md, "Fallback").

Parameters: :data:`SCHEMA` (``docs/PARAMETERS.md``; defaults in ``config/tf_publisher.yaml``, generated).
Diagnostics: ``published``, ``bad_pose``, ``survey_origin``,
``camera_imu``, ``tf``.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

from geometry_msgs.msg import PoseWithCovarianceStamped, TransformStamped
from rcl_interfaces.srv import GetParameters

from rock_geometry.errors import ConfigError
from rock_msgs_py import contract as C
from rock_msgs_py.node_base import SMALL_SHM_SEGMENT_BYTES, RockNode, run_node, to_qos
from rock_msgs_py.paramspec import GROUP_CALIBRATION, NodeSchema, param
from rock_msgs_py.pose_cdr import pose_cdr_fields
from rock_tracking import tf_frames
from rock_tracking.vio.config import VioConfig


def _tf_message_class() -> tuple[Any, str | None]:
    """``tf2_msgs.msg.TFMessage``, or (None, why) when the workspace build of tf2_msgs is missing."""
    try:
        from tf2_msgs.msg import TFMessage

        return TFMessage, None
    except ImportError as exc:
        return None, str(exc)


_CDR_LE = b"\x00\x01\x00\x00"  # XCDR1 little-endian encapsulation, as rmw_fastrtps writes it


def tf_message_cdr(items: list[tuple[int, int, tf_frames.FrameTransform]]) -> bytes:
    """The serialized ``tf2_msgs/TFMessage`` (XCDR1 little endian, zero padding) of (sec, nanosec, transform)
    triples: the bytes rclpy's ``serialize_message`` gives (its padding bytes aside), without building messages."""
    out = bytearray(_CDR_LE)
    out += struct.pack("<I", len(items))
    for sec, nsec, tr in items:
        # the payload offset is len(out) - 4; strings and int32 are 4-aligned, the doubles 8-aligned
        out += b"\x00" * (-(len(out) - 4) % 4)
        out += struct.pack("<iI", int(sec), int(nsec))
        for name in (tr.parent, tr.child):
            raw = name.encode("utf-8") + b"\x00"
            out += b"\x00" * (-(len(out) - 4) % 4)
            out += struct.pack("<I", len(raw)) + raw
        out += b"\x00" * (-(len(out) - 4) % 8)
        out += struct.pack("<7d", *tr.translation, *tr.rotation)
    return bytes(out)


def to_transform_stamped(tr: tf_frames.FrameTransform, stamp: Any) -> TransformStamped:
    """A ``geometry_msgs/TransformStamped`` of ``tr`` stamped ``stamp`` (builtin_interfaces/Time)."""
    msg = TransformStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = tr.parent
    msg.child_frame_id = tr.child
    t, q = msg.transform.translation, msg.transform.rotation
    t.x, t.y, t.z = tr.translation
    q.x, q.y, q.z, q.w = tr.rotation
    return msg


@dataclass(frozen=True)
class TfPublisherParams:
    """Every ``tf_publisher`` parameter."""

    template_path: str = param(
        "",
        "template.json whose 'origin' is the georeference origin (survey -> slope); '' = use the origin parameter",
        read_only=True,
    )
    origin: list[float] = param(
        [0.0, 0.0, 0.0],
        "georeference origin subtracted on load, survey -> slope (used when template_path is '')",
        unit="m",
        read_only=True,
    )
    calibration_node: str = param(
        "vio_fallback",
        "node whose T_camera_imu parameter is the camera / IMU mounting (camera_optical -> imu); '' = this node's"
        " T_camera_imu",
        read_only=True,
    )
    T_camera_imu: list[float] = param(
        list(VioConfig().T_camera_imu),
        "IMU -> camera_optical extrinsic, row-major 4x4, used when calibration_node is ''",
        unit="m",
        read_only=True,
        group=GROUP_CALIBRATION,
    )
    calibration_retry_s: float = param(
        0.5, "ask calibration_node again this often until it answers", unit="s", range=(0.05, 60.0), read_only=True
    )


SCHEMA = NodeSchema(
    node="tf_publisher",
    package="rock_tracking",
    summary="TF publisher: /tf slope -> camera_optical, /tf_static survey -> slope and camera_optical -> imu.",
    sections=(("parameters", TfPublisherParams),),
    module=__name__,
)


class TfPublisher(RockNode):
    """Thin node: parameters -> static transforms, camera poses -> /tf."""

    SHM_SEGMENT_BYTES = SMALL_SHM_SEGMENT_BYTES  # publishes transforms only

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("tf_publisher", **kwargs)
        p = self._params = SCHEMA.build(TfPublisherParams, self.declare_schema(SCHEMA))
        template = str(p.template_path)
        origin = p.origin
        self.calibration_node = str(p.calibration_node)
        own_T = p.T_camera_imu
        retry = float(p.calibration_retry_s)
        if template:
            self.survey = tf_frames.survey_to_slope(tf_frames.origin_from_template(template))
            self.set_status("survey_origin", f"{list(self.survey.translation)} from {template}")
        else:
            self.survey = tf_frames.survey_to_slope(origin)
            self.set_status("survey_origin", f"{list(self.survey.translation)} (parameter origin)")
        self.camera_imu: tf_frames.FrameTransform | None = None
        if not self.calibration_node:
            self.camera_imu = tf_frames.camera_to_imu(own_T)
            self.set_status("camera_imu", "parameter T_camera_imu")
        self.set_status("published", "0")
        self.TFMessage, why = _tf_message_class()
        self._tf_pub = self._static_pub = None
        if self.TFMessage is None:
            self.set_status("tf", f"unavailable: tf2_msgs cannot be imported ({why}); see docs/tf.md")
            self.get_logger().error(
                f"tf2_msgs is not installed ({why}): no /tf or /tf_static from this node. Re-run the bootstrap "
                "on a machine with cmake, gcc/g++ and the Python headers (docs/tf.md); recordings still get TF "
                "from the poses."
            )
            return
        self.set_status("tf", "ok")
        self._tf_pub = self.create_publisher(self.TFMessage, C.TOPIC_TF, to_qos(C.QOS_TF))
        self._static_pub = self.create_publisher(self.TFMessage, C.TOPIC_TF_STATIC, to_qos(C.QOS_TF_STATIC))
        # raw in, raw out: the pose's stamp, frame and values are read from its bytes and /tf written as bytes
        # (no message objects built, no rclpy (de)serialisation at 30 Hz)
        self.create_subscription(
            PoseWithCovarianceStamped, C.TOPIC_CAMERA_POSE, self.on_pose_raw, to_qos(C.QOS_RELIABLE), raw=True
        )
        self._publish_static()
        self._pending: Any = None
        if self.calibration_node:
            self.set_status("camera_imu", f"waiting for {self.calibration_node}")
            self._param_client = self.create_client(GetParameters, f"{self.calibration_node}/get_parameters")
            self._retry = self.create_timer(retry, self._ask_calibration)

    # ------------------------------------------------------------------ static
    def _publish_static(self) -> None:
        stamp = self.get_clock().now().to_msg()
        transforms = [self.survey] + ([self.camera_imu] if self.camera_imu is not None else [])
        assert self._static_pub is not None
        self._static_pub.publish(self.TFMessage(transforms=[to_transform_stamped(t, stamp) for t in transforms]))

    def _ask_calibration(self) -> None:
        if self.camera_imu is not None:
            self._retry.cancel()
            return
        if self._pending is not None or not self._param_client.service_is_ready():
            return
        self._pending = self._param_client.call_async(GetParameters.Request(names=["T_camera_imu"]))
        self._pending.add_done_callback(self._on_calibration)

    def _on_calibration(self, future: Any) -> None:
        self._pending = None
        try:
            values = future.result().values
            T = list(values[0].double_array_value) if values else []
            self.camera_imu = tf_frames.camera_to_imu(T)
        except (ConfigError, IndexError, AttributeError, TypeError) as exc:
            self.problem("bad_calibration", f"{self.calibration_node}: T_camera_imu unusable ({exc}); asking again")
            return
        except Exception as exc:
            self.problem("calibration_call", f"{self.calibration_node}/get_parameters failed: {exc}")
            return
        self.set_status("camera_imu", f"from {self.calibration_node}")
        self.get_logger().info(f"camera_optical -> imu from {self.calibration_node}'s T_camera_imu")
        self._publish_static()

    # ------------------------------------------------------------------- poses
    def on_pose_raw(self, data: bytes) -> None:
        """A serialized ``rock/camera_pose`` -> its /tf message, bytes to bytes."""
        try:
            sec, nsec, frame, position, rotation = pose_cdr_fields(data)
        except ValueError as exc:
            self.problem("bad_pose", f"{C.TOPIC_CAMERA_POSE}: {exc}; no /tf for it")
            return
        tr = tf_frames.pose_transform(frame, position, rotation)
        if tr is None:
            self.problem(
                "bad_pose", f"{C.TOPIC_CAMERA_POSE}: non-finite or non-unit pose at {sec}.{nsec:09d} s; no /tf for it"
            )
            return
        assert self._tf_pub is not None
        self._tf_pub.publish(tf_message_cdr([(sec, nsec, tr)]))
        self.count("published")
        self.set_status("published", str(self.counter("published")))

    def on_pose(self, msg: PoseWithCovarianceStamped) -> None:
        """The same for a deserialised pose (tools and tests)."""
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        tr = tf_frames.pose_transform(msg.header.frame_id, (p.x, p.y, p.z), (q.x, q.y, q.z, q.w))
        if tr is None:
            self.problem(
                "bad_pose", f"{C.TOPIC_CAMERA_POSE}: non-finite or non-unit pose at {msg.header.stamp}; no /tf for it"
            )
            return
        assert self._tf_pub is not None
        self._tf_pub.publish(self.TFMessage(transforms=[to_transform_stamped(tr, msg.header.stamp)]))
        self.count("published")
        self.set_status("published", str(self.counter("published")))


def main(args: list[str] | None = None) -> int:
    return run_node(TfPublisher, args)


if __name__ == "__main__":
    raise SystemExit(main())
