"""``foxglove_bridge``: the live graph in the Foxglove app (foxglove-sdk WebSocket server, DESIGN.md §5).

Subscribes (relative names, :mod:`rock_msgs_py.contract`) and serves on the same topic names (resolved,
with a leading slash):

- ``camera/image_raw`` (sensor_msgs/Image) -> ``foxglove.CompressedImage`` (JPEG, encoded here only while a
  client subscribes, at most ``camera_max_hz``); ``rock/overlay/image/compressed`` passed on as it is;
- ``rock/camera_pose`` (PoseWithCovarianceStamped ``T_slope_camera``) -> ``foxglove.PoseInFrame`` and, on
  ``/tf``, ``foxglove.FrameTransforms`` ``slope -> camera_optical``;
- ``/tf_static``: ``survey -> slope`` (the georeference origin of ``origin_file``: template.json or
  susceptibility.json) as ``FrameTransforms``, latched;
- the latched map layers ``rock/map/*`` (PointCloud2) -> ``foxglove.PointCloud`` with ``red/green/blue/alpha``
  and ``set_id`` / ``susceptibility`` fields, latched (re-sent to each client that subscribes later);
- ``rock/template/edges`` (Marker LINE_LIST) -> ``foxglove.SceneUpdate`` lines, latched;
- ``diagnostics``, ``rock/edge/status``, ``rock/camera_pose/status`` (DiagnosticArray): the ROS messages
  themselves (``ros2msg`` schema, CDR), which the Foxglove app decodes and its Diagnostics panel shows.

Access (:mod:`rock_tracking.foxglove.access`): the server binds ``127.0.0.1:port``; only the graph's remote
switch (``ROCKAR_REMOTE=1`` ...) opens ``remote_bind:port``, through a relay that asks for a token.
Bad input (a NaN pose, a malformed layer, an unknown image encoding) is counted in ``diagnostics`` and
logged throttled; the node keeps serving.  Parameters: :data:`SCHEMA` (``docs/PARAMETERS.md``).
"""

from __future__ import annotations

import functools
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from sensor_msgs.msg import CompressedImage, PointCloud2
from visualization_msgs.msg import Marker

from rock_geometry.errors import ConfigError, RockARError
from rock_msgs_py import contract as C
from rock_msgs_py.image import array_to_compressed, image_to_array
from rock_msgs_py.node_base import RockNode, run_node, to_qos
from rock_msgs_py.paramspec import NodeSchema, param
from rock_msgs_py.pointcloud import msg_to_map_cloud
from rock_msgs_py.pose_msgs import pose_to_matrix, stamp_to_ns
from rock_tracking.bag.msgdef import message_definition
from rock_tracking.foxglove import FoxgloveBridge, TokenRelay, plan_binding
from rock_tracking.foxglove import convert as fc

NODE_NAME = "foxglove_bridge"
DIAGNOSTIC_TOPICS = (C.TOPIC_DIAGNOSTICS, C.TOPIC_EDGE_STATUS, C.TOPIC_CAMERA_POSE_STATUS)
DIAGNOSTIC_TYPE = "diagnostic_msgs/msg/DiagnosticArray"


def read_origin(path: str) -> np.ndarray | None:
    """The ``origin`` [m] (float64) of a RockAR output JSON (template.json, susceptibility.json, joint_sets.json).

    A directory is searched for ``template.json`` then ``susceptibility.json``.  ``None`` when ``path`` is "".
    """
    if not path:
        return None
    p = Path(path).expanduser()
    if p.is_dir():
        found = [q for q in (p / "template.json", p / "susceptibility.json") if q.exists()]
        if not found:
            raise ConfigError(f"{p}: no template.json or susceptibility.json to read the survey origin from")
        p = found[0]
    try:
        origin = json.loads(p.read_text()).get("origin")
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{p}: cannot read the survey origin: {exc}") from exc
    if origin is None:
        raise ConfigError(f"{p}: has no 'origin'; point origin_file at template.json or susceptibility.json")
    return np.asarray(origin, dtype=np.float64)


@dataclass(frozen=True)
class FoxgloveBridgeParams:
    """Every ``foxglove_bridge`` parameter."""

    port: int = param(8765, "TCP port the Foxglove app connects to", read_only=True, range=(0, 65535))
    remote_bind: str = param(
        "0.0.0.0",
        "address the token relay listens on when the graph's remote switch is on (ROCKAR_REMOTE=1); unused"
        " otherwise: the server then binds 127.0.0.1 only",
        read_only=True,
    )
    token_file: str = param(
        "~/.config/rockar/foxglove_token",
        "remote token file (created with a random token when missing, mode 0600); $ROCKAR_FOXGLOVE_TOKEN wins",
        read_only=True,
    )
    camera_max_hz: float = param(
        10.0, "camera frames JPEG-encoded for Foxglove at most this often", unit="Hz", range=(0.1, 120.0)
    )
    jpeg_quality: int = param(75, "JPEG quality of the camera frames", range=(1, 100))
    origin_file: str = param(
        "",
        "template.json / susceptibility.json (or their directory) whose 'origin' places the slope frame in the"
        " survey's coordinates (/tf_static survey -> slope); '' = no survey frame",
        read_only=True,
    )


SCHEMA = NodeSchema(
    node="foxglove_bridge",
    package="rock_tracking",
    summary="Foxglove bridge: the live graph in the Foxglove app (docs/foxglove.md).",
    sections=(("parameters", FoxgloveBridgeParams),),
    module=__name__,
)


class FoxgloveBridgeNode(RockNode):
    """Thin node: ROS messages -> :mod:`rock_tracking.foxglove.convert` -> :class:`FoxgloveBridge`."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        p = self._params = SCHEMA.build(FoxgloveBridgeParams, self.declare_schema(SCHEMA))
        port = p.port
        remote_bind = p.remote_bind
        token_file = p.token_file
        origin_file = p.origin_file
        origin = read_origin(str(origin_file))  # before any socket opens: a bad file fails the start cleanly
        binding = plan_binding(os.environ, int(port), str(remote_bind), str(token_file))
        self.bridge = FoxgloveBridge(host=binding.sdk_host, port=binding.sdk_port, name="rockar")
        self.relay: TokenRelay | None = None
        if binding.relay_host is not None and binding.relay_port is not None:
            self.relay = TokenRelay(binding.relay_host, binding.relay_port, self.bridge.port, binding.token)
            self.get_logger().warning(
                f"foxglove_bridge is REMOTE (the graph's remote switch is on): ws://<this host>:{self.relay.port}/"
                f"?token=<token in {token_file} or $ROCKAR_FOXGLOVE_TOKEN>; connections without it get HTTP 401"
            )
            self.set_status("access", f"remote {binding.relay_host}:{self.relay.port} (token)")
        else:
            self.get_logger().info(f"foxglove_bridge on ws://127.0.0.1:{self.bridge.port} (loopback only)")
            self.set_status("access", f"loopback 127.0.0.1:{self.bridge.port}")
        self._last_camera = -1e9
        self.t_topic = self.resolve_topic_name(C.TOPIC_TF)
        self.pose_topic = self.resolve_topic_name(C.TOPIC_CAMERA_POSE)
        self.image_topic = self.resolve_topic_name(C.TOPIC_IMAGE)
        self.overlay_topic = self.resolve_topic_name(C.TOPIC_OVERLAY_COMPRESSED)
        for topic, kind in [(self.pose_topic, "pose"), (self.t_topic, "tf"), (self.image_topic, "image")]:
            self.bridge.advertise(topic, kind)
        self.bridge.advertise(self.overlay_topic, "image")
        self.static_topic = self.resolve_topic_name(C.TOPIC_TF_STATIC)
        self._static: dict[tuple[str, str], np.ndarray] = {}  # (parent, child) -> T_parent_child
        if origin is not None:
            self._static[(C.FRAME_SURVEY, C.FRAME_SLOPE)] = fc.survey_transform(origin)
            self.set_status("survey_origin", " ".join(f"{v:.3f}" for v in origin))
            self._log_static()
        try:  # the workspace-built tf2_msgs (docs/tf.md): forward /tf_static (e.g. camera_optical -> imu)
            from tf2_msgs.msg import TFMessage

            self.create_subscription(TFMessage, C.TOPIC_TF_STATIC, self.on_tf_static, to_qos(C.QOS_TF_STATIC))
            self.set_status("tf_static_in", "subscribed")
        except ImportError as exc:
            self.set_status("tf_static_in", f"tf2_msgs unavailable ({exc}); survey -> slope only")
        sensor, reliable, latched = to_qos(C.QOS_SENSOR), to_qos(C.QOS_RELIABLE), to_qos(C.QOS_LATCHED)
        self.create_image_subscription(C.TOPIC_IMAGE, self.on_image, sensor)
        self.create_subscription(CompressedImage, C.TOPIC_OVERLAY_COMPRESSED, self.on_overlay, sensor)
        self.create_subscription(PoseWithCovarianceStamped, C.TOPIC_CAMERA_POSE, self.on_pose, reliable)
        for layer, topic in C.MAP_LAYERS.items():
            self.create_subscription(PointCloud2, topic, functools.partial(self.on_layer, layer), latched)
        self.create_subscription(Marker, C.TOPIC_TEMPLATE_EDGES, self.on_edges, latched)
        self._diag_def = message_definition(DIAGNOSTIC_TYPE)
        for topic in DIAGNOSTIC_TOPICS:
            name = self.resolve_topic_name(topic)
            self.create_subscription(
                DiagnosticArray, topic, functools.partial(self.on_diagnostics, name), reliable, raw=True
            )
        self.create_timer(0.1, self.bridge.poll)

    # --- callbacks ---------------------------------------------------------------------
    def on_image(self, view: Any) -> None:
        if not self.bridge.subscribed(self.image_topic):
            return
        now = time.monotonic()
        if now - self._last_camera < 1.0 / float(self.param("camera_max_hz")):
            return
        self._last_camera = now
        try:
            msg = array_to_compressed(
                image_to_array(view, topic=self.image_topic), "jpeg", int(self.param("jpeg_quality")), view.encoding
            )
        except RockARError as exc:
            self.problem("bad_image", f"{self.image_topic}: {exc}")
            return
        stamp = stamp_to_ns(view.header.stamp)
        self.bridge.log(
            self.image_topic, "image", fc.compressed_image(bytes(msg.data), stamp, view.header.frame_id), stamp
        )
        self.count("camera_frames_out")

    def on_overlay(self, msg: CompressedImage) -> None:
        if not self.bridge.subscribed(self.overlay_topic):
            return
        stamp = stamp_to_ns(msg.header.stamp)
        try:
            out = fc.compressed_image(bytes(msg.data), stamp, msg.header.frame_id or C.FRAME_CAMERA, msg.format)
        except RockARError as exc:
            self.problem("bad_overlay", f"{self.overlay_topic}: {exc}")
            return
        self.bridge.log(self.overlay_topic, "image", out, stamp)
        self.count("overlay_frames_out")

    def on_pose(self, msg: PoseWithCovarianceStamped) -> None:
        stamp = stamp_to_ns(msg.header.stamp)
        frame = msg.header.frame_id or C.FRAME_SLOPE
        try:
            T = pose_to_matrix(msg.pose.pose)
            pose = fc.pose_in_frame(T, stamp, frame)
            tf = fc.frame_transforms([(frame, C.FRAME_CAMERA, T)], stamp)
        except (RockARError, ValueError) as exc:
            self.problem("bad_pose", f"{self.pose_topic}: {exc}")
            return
        self.bridge.log(self.pose_topic, "pose", pose, stamp)
        self.bridge.log(self.t_topic, "tf", tf, stamp)
        self.count("poses_out")

    def on_layer(self, layer: str, msg: PointCloud2) -> None:
        topic = self.resolve_topic_name(C.MAP_LAYERS[layer])
        stamp = stamp_to_ns(msg.header.stamp)
        try:
            cloud = fc.point_cloud(msg_to_map_cloud(msg, topic=topic), stamp, msg.header.frame_id or C.FRAME_SLOPE)
        except RockARError as exc:
            self.problem("bad_layer", f"{topic}: {exc}")
            return
        self.bridge.log(topic, "cloud", cloud, stamp, latched=True)
        self.set_status(f"layer_{layer}_points", msg.width * msg.height)

    def on_edges(self, msg: Marker) -> None:
        topic = self.resolve_topic_name(C.TOPIC_TEMPLATE_EDGES)
        stamp = stamp_to_ns(msg.header.stamp)
        pts = np.array([[p.x, p.y, p.z] for p in msg.points], dtype=np.float64).reshape(-1, 3)
        if msg.type != Marker.LINE_LIST or len(pts) % 2:
            self.problem(
                "bad_edges",
                f"{topic}: expected a LINE_LIST with an even point count, got type {msg.type} with {len(pts)} points",
            )
            return
        c = msg.color
        rgba = (c.r, c.g, c.b, c.a) if c.a > 0 else (0.0, 1.0, 1.0, 1.0)
        try:
            scene = fc.scene_lines(pts.reshape(-1, 2, 3), stamp, msg.header.frame_id or C.FRAME_SLOPE, rgba=rgba)
        except RockARError as exc:
            self.problem("bad_edges", f"{topic}: {exc}")
            return
        self.bridge.log(topic, "scene", scene, stamp, latched=True)
        self.set_status("template_edges", len(pts) // 2)

    def on_tf_static(self, msg: Any) -> None:
        for t in msg.transforms:
            q, p = t.transform.rotation, t.transform.translation
            try:
                T = fc.check_rigid_from_parts([p.x, p.y, p.z], [q.x, q.y, q.z, q.w])
            except RockARError as exc:
                self.problem("bad_tf_static", f"{self.static_topic}: {t.header.frame_id} -> {t.child_frame_id}: {exc}")
                continue
            self._static[(t.header.frame_id, t.child_frame_id)] = T
        self._log_static()

    def _log_static(self) -> None:
        """All static transforms in one latched FrameTransforms on /tf_static."""
        static = fc.frame_transforms([(p, c, T) for (p, c), T in sorted(self._static.items())], 0)
        self.bridge.log(self.static_topic, "tf", static, time.time_ns(), latched=True)
        self.set_status("static_transforms", len(self._static))

    def on_diagnostics(self, topic: str, data: bytes) -> None:
        self.bridge.log_cdr(topic, DIAGNOSTIC_TYPE, self._diag_def, data, time.time_ns())

    def destroy_node(self) -> None:
        if self.relay is not None:
            self.relay.stop()
        self.bridge.stop()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run_node(FoxgloveBridgeNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
