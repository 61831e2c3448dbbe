"""TF in recordings where ``tf2_msgs`` is not built (docs/tf.md, "Fallback"): the recorder writes ``/tf``
from the camera poses it records and ``/tf_static`` from ``tf_publisher``'s parameters, serialized with
rosbags' Jazzy typestore (:func:`rock_tracking.tf_frames.tf_message_cdr`) — the same bytes a live
``tf_publisher`` would have sent.

Used by ``bag_recorder`` only when tf2_msgs is not installed (``recorder.tf2_msgs_missing``); with the
workspace build the live topics are recorded like any other.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from geometry_msgs.msg import PoseWithCovarianceStamped
from rcl_interfaces.msg import ParameterType
from rcl_interfaces.srv import GetParameters
from rclpy.serialization import deserialize_message

from rock_geometry.errors import ConfigError
from rock_msgs_py import contract as C
from rock_tracking import tf_frames


def _param_value(v: Any) -> Any:
    getters: dict[int, Callable[[], Any]] = {
        ParameterType.PARAMETER_STRING: lambda: v.string_value,
        ParameterType.PARAMETER_DOUBLE_ARRAY: lambda: list(v.double_array_value),
        ParameterType.PARAMETER_DOUBLE: lambda: v.double_value,
        ParameterType.PARAMETER_BOOL: lambda: v.bool_value,
    }
    return getters.get(v.type, lambda: None)()


class ParameterFetch:
    """Ask node ``target`` for ``names`` (rcl_interfaces GetParameters) every ``retry_s`` until it answers,
    then call ``on_values({name: value})`` once, in the executor thread.

    A request unanswered after ``answer_timeout_s`` is dropped and asked again: a service can be ready for
    requests before its reply writer has matched this client, and DDS then loses the reply."""

    def __init__(
        self,
        node: Any,
        target: str,
        names: list[str],
        on_values: Callable[[dict[str, Any]], None],
        retry_s: float = 0.5,
        answer_timeout_s: float = 3.0,
    ) -> None:
        self.node, self.names, self.on_values = node, names, on_values
        self.client = node.create_client(GetParameters, f"{target}/get_parameters")
        self.pending: Any = None
        self.waited = 0  # retry ticks the pending request has waited
        self.max_wait = max(1, math.ceil(answer_timeout_s / retry_s))
        self.done = False
        self.timer = node.create_timer(retry_s, self._ask)

    def _ask(self) -> None:
        if self.done:
            self.timer.cancel()
            return
        if self.pending is not None:
            self.waited += 1
            if self.waited < self.max_wait:
                return
            self.client.remove_pending_request(self.pending)  # its reply was lost: ask again
            self.pending = None
        if self.client.service_is_ready():
            self.waited = 0
            self.pending = self.client.call_async(GetParameters.Request(names=self.names))
            self.pending.add_done_callback(self._answer)

    def _answer(self, future: Any) -> None:
        self.pending = None
        try:
            values = [_param_value(v) for v in future.result().values]
        except Exception:
            return
        if len(values) != len(self.names) or any(v is None for v in values):
            return  # not (yet) declared there: ask again
        self.done = True
        self.timer.cancel()
        self.on_values(dict(zip(self.names, values, strict=True)))


class TfRecordingFallback:
    """Synthesise /tf and /tf_static into a recording (``core``: the recorder's ThreadedRecorder, or None
    while it records nothing; :meth:`set_core` follows the recorder to each new bag).

    ``source_node``: the tf_publisher whose parameters give the static transforms; ``want(topic)`` says
    whether the recorder records a topic (absolute name).
    """

    def __init__(self, node: Any, core: Any, source_node: str, want: Callable[[str], bool]) -> None:
        self.node, self.core = node, core
        self.want_tf = want(C.TOPIC_TF)
        self.want_static = want(C.TOPIC_TF_STATIC)
        self.survey: tf_frames.FrameTransform | None = None
        self.camera_imu: tf_frames.FrameTransform | None = None
        self._fetches: list[ParameterFetch] = []
        node.set_status("tf_fallback", f"synthesising /tf from poses, /tf_static from {source_node} (no tf2_msgs)")
        if self.want_static:
            names = ["template_path", "origin", "calibration_node", "T_camera_imu"]
            self._fetches.append(ParameterFetch(node, source_node, names, self._on_source))

    # ------------------------------------------------------------------ static
    def _on_source(self, p: dict[str, Any]) -> None:
        try:
            origin = tf_frames.origin_from_template(p["template_path"]) if p["template_path"] else p["origin"]
            self.survey = tf_frames.survey_to_slope(origin)
            if not p["calibration_node"]:
                self.camera_imu = tf_frames.camera_to_imu(p["T_camera_imu"])
        except ConfigError as exc:
            self.node.problem("tf_fallback", f"/tf_static not synthesised: {exc}")
            return
        self._write_static()
        if p["calibration_node"]:
            self._fetches.append(ParameterFetch(self.node, p["calibration_node"], ["T_camera_imu"], self._on_calib))

    def _on_calib(self, p: dict[str, Any]) -> None:
        try:
            self.camera_imu = tf_frames.camera_to_imu(p["T_camera_imu"])
        except ConfigError as exc:
            self.node.problem("tf_fallback", f"camera_optical -> imu not synthesised: {exc}")
            return
        self._write_static()

    def set_core(self, core: Any) -> None:
        """The recorder's bag changed (``None``: not recording); a new bag gets the static transforms again."""
        self.core = core
        if core is not None and (self.survey is not None or self.camera_imu is not None):
            self._write_static()

    def _write_static(self) -> None:
        if self.core is None:
            return
        now = self.node.get_clock().now().nanoseconds
        items = [(now, t) for t in (self.survey, self.camera_imu) if t is not None]
        if not self.core.has_topic(C.TOPIC_TF_STATIC):
            self.core.add_topic(C.TOPIC_TF_STATIC, tf_frames.TF_MSGTYPE, C.QOS_TF_STATIC)
        self.core.submit(C.TOPIC_TF_STATIC, tf_frames.tf_message_cdr(items), now)
        self.node.count("tf_static_synthesised")

    # ------------------------------------------------------------------- poses
    def on_pose(self, data: bytes, log_time_ns: int) -> None:
        """A recorded ``rock/camera_pose`` (CDR) -> one /tf message at the same log time."""
        if not self.want_tf or self.core is None:
            return
        try:
            msg = deserialize_message(data, PoseWithCovarianceStamped)
        except Exception as exc:
            self.node.problem("tf_fallback_bad_pose", f"cannot read a camera pose for /tf: {exc}")
            return
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        tr = tf_frames.pose_transform(msg.header.frame_id, (p.x, p.y, p.z), (q.x, q.y, q.z, q.w))
        if tr is None:
            self.node.problem("tf_fallback_bad_pose", "non-finite or non-unit camera pose: no /tf for it")
            return
        if not self.core.has_topic(C.TOPIC_TF):
            self.core.add_topic(C.TOPIC_TF, tf_frames.TF_MSGTYPE, C.QOS_TF)
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        self.core.submit(C.TOPIC_TF, tf_frames.tf_message_cdr([(stamp_ns, tr)]), log_time_ns)
        self.node.count("tf_synthesised")
