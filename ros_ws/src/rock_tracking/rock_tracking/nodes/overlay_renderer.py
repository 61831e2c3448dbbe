"""``overlay_renderer``: the AR view (paper §2.6, figs. 18–19) — map layers drawn on the live image.

Subscribes (relative names, :mod:`rock_msgs_py.contract`):

- ``camera/image_raw`` (sensor_msgs/Image: rgb8, bgr8, rgba8, bgra8, mono8, mono16) — or, with
  ``image_transport: compressed`` (image_transport's name), ``camera/image_raw/compressed``
  (sensor_msgs/CompressedImage, JPEG / PNG), decoded here: a replayed bag holds the JPEG frames, and a
  1280x720 JPEG decodes in ~4.7 ms where receiving the rgb8 frame costs ~7 ms — and
  ``camera/camera_info`` (sensor QoS);
- ``rock/camera_pose`` (PoseWithCovarianceStamped, ``T_slope_camera``, stamped like its image) and
  ``rock/camera_pose/status`` (DiagnosticArray: ``source`` EDGE/VIO/NONE, ``inlier_ratio``,
  ``since_lock_s``), reliable;
- the latched map layers ``rock/map/{joint_sets,planar,wedge,toppling}`` (PointCloud2 with
  ``set_id`` / ``susceptibility``) and ``rock/template/edges`` (Marker LINE_LIST), TRANSIENT_LOCAL.

Publishes ``rock/overlay/image`` (rgb8, the input image's header) and its JPEG
``rock/overlay/image/compressed``, each only while it has a subscriber (encoding and
serialising a frame costs several ms: nobody listening, nothing spent).  Each overlay is drawn
on the frame whose stamp equals the pose's stamp (:class:`rock_tracking.overlay.StampMatcher`);
frames the tracker skipped are dropped, frames whose pose never comes are published plain with
a banner.  Dynamic resolution (``adaptive_detail``, :mod:`rock_tracking.overlay.detail`): while
the overlays cost more CPU time than ``render_budget`` of the camera period, or the renderer falls behind
the camera (more wall time than the period per frame and a backlog of frames that lasts: a busy CPU), the
map is splatted on a raster half as wide; diagnostics ``map_detail``, ``frames_low_detail``,
``detail_switches``, ``detail_down_cpu`` / ``detail_down_wall`` (why), and ``cpu_ms_<stage>``: the mean CPU
time per full-detail frame of each stage (decode, render and its parts, view, encode, publish; ``frame``: all).
Behind that, when the renderer has fallen so far behind that a frame waited over ``max_frame_age_s`` in the
subscription queue, the frame is not drawn (``frames_stale``): the view shows the newest frames rather than
working through a second of old ones (the queue holds 30).

Field view (issue 22; :mod:`rock_tracking.overlay.annotations`), drawn on each stamp-matched frame with
that frame's own pose: the guide ghost (the template's edges at its initial pose, ``guide.template``) while
the pose source is not EDGE, with the hint "move 2.0 m left, turn 10° right" while it is VIO; the last
``view.max_queries`` tapped points of ``rock/view/query`` (geometry_msgs/PointStamped, slope), labelled from
the map layers; the field notes of the latched ``rock/view/notes`` (visualization_msgs/MarkerArray).
Service ``rock/overlay/snapshot`` (std_srvs/Trigger): the last overlay as PNG plus a JSON sidecar (stamp,
pose, pose source, layers) in ``snapshot.directory``; the response's ``message`` is the PNG's path.

Bad input — no camera_info yet, an unsupported encoding, an empty (0x0) image or one whose header
claims an impossible size (``bad_image_size``; the grey stand-in frame is never larger than the message),
an empty or malformed layer, a NaN pose — is counted and reported in ``diagnostics``
(:meth:`RockNode.problem`) and the node keeps publishing the plain image with a warning banner.
Parameters: :data:`SCHEMA` (``docs/PARAMETERS.md``; defaults in ``config/overlay_renderer.yaml``, generated).
The drawing ones can be changed while running
(``ros2 param set /overlay_renderer layers "['joint_sets', 'template_edges']"``).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, PoseWithCovarianceStamped
from rclpy.parameter import Parameter
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker, MarkerArray

from rock_geometry.camera import PinholeCamera
from rock_geometry.errors import RockARError
from rock_geometry.limits import MAX_IMAGE_SIDE, check_image_size
from rock_geometry.template import load_template
from rock_msgs_py import contract as C
from rock_msgs_py.image import array_to_cdr, array_to_compressed, compressed_to_array, image_to_array
from rock_msgs_py.node_base import (
    FRAME_SHM_SEGMENT_BYTES,
    RockNode,
    WithMessageInfo,
    release_free_heap,
    run_node,
    to_qos,
)
from rock_msgs_py.paramspec import NodeSchema, param, specs_of
from rock_msgs_py.pointcloud import msg_to_map_cloud
from rock_msgs_py.pose_msgs import stamp_to_ns
from rock_msgs_py.rosenv import process_age_s
from rock_msgs_py.view_msgs import marker_array_to_notes, point_from_msg
from rock_tracking.overlay import OverlayConfig, OverlayError, OverlayRenderer, PoseStatus, StampMatcher, position_std
from rock_tracking.overlay.annotations import Anchor, GuideGhost, PointLabeler, draw_anchors, draw_hint
from rock_tracking.overlay.detail import DetailController
from rock_tracking.overlay.renderer import Layer
from rock_tracking.overlay.stages import StageClock, StageTotals
from rock_tracking.overlay.status import draw_banner, draw_status_line, pose_problem
from rock_tracking.view.guide import guide_hint

NODE_NAME = "overlay_renderer"
#: the renderer's camera until camera_info arrives (layers are indexed meanwhile; nothing is drawn with it)
_PLACEHOLDER_CAMERA = PinholeCamera(
    64, 48, np.array([[50.0, 0.0, 31.5], [0.0, 50.0, 23.5], [0.0, 0.0, 1.0]]), np.zeros(5)
)
LAYER_FIELD = {
    "joint_sets": "set_id",
    "planar": "susceptibility",
    "wedge": "susceptibility",
    "toppling": "susceptibility",
}


class _LiveRenderer(OverlayRenderer):
    """The node's renderer: it also takes point layers whose index another renderer built (:class:`LayerIndexer`)."""

    def adopt_layer(self, layer: Layer) -> None:
        """Install ``layer`` (made by :meth:`OverlayRenderer.set_layer` of another renderer) as ``set_layer`` does."""
        self.layers[layer.name] = layer
        self._version += 1  # every cache keyed on the layers (splat re-use, merged occluder) is rebuilt


@dataclass
class IndexedLayer:
    """A point layer the :class:`LayerIndexer` has finished: the layer (None: it could not be indexed, ``error``
    says why), the arrays it came from and the CPU time its index took [ms]."""

    name: str
    layer: Layer | None
    xyz: np.ndarray
    values: np.ndarray | None
    error: str = ""
    cpu_ms: float = 0.0


class LayerIndexer:
    """Indexes map layers in a worker thread, off the executor: a restarted renderer receives the latched layers
    while it warms up, and a map server's restart re-sends them while frames are drawn; neither may hold up the
    diagnostics or the frames.  :meth:`submit` a layer's arrays (a newer one of the same name replaces one not
    started yet); the executor picks up the finished layers with :meth:`take` and installs them, so the frames
    are drawn with the layers there are until then.  The thread runs while there is work and then ends."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._pending: dict[str, tuple[np.ndarray, np.ndarray | None]] = {}
        self._done: list[IndexedLayer] = []
        self._running = False
        self._current: str | None = None  # the layer being indexed
        self._scratch: OverlayRenderer | None = None  # the worker's own renderer: set_layer builds the index

    def submit(self, name: str, xyz: np.ndarray, values: np.ndarray | None) -> None:
        """Index layer ``name`` (points [m, slope], their values) in the worker thread."""
        with self._cond:
            self._pending[name] = (xyz, values)
            if not self._running:
                self._running = True
                threading.Thread(target=self._run, name="layer_index", daemon=True).start()

    def pending(self) -> set[str]:
        """The layers submitted and not taken yet."""
        with self._cond:
            current = {self._current} if self._current is not None else set()
            return set(self._pending) | {d.name for d in self._done} | current

    def _run(self) -> None:
        while True:
            with self._cond:
                if not self._pending:
                    self._running = False
                    self._cond.notify_all()
                    return
                name = self._current = next(iter(self._pending))
                xyz, values = self._pending.pop(name)
            c0 = time.thread_time()
            try:
                if self._scratch is None:
                    self._scratch = OverlayRenderer(_PLACEHOLDER_CAMERA)
                done = IndexedLayer(name, self._scratch.set_layer(name, xyz, values=values), xyz, values)
            except Exception as exc:  # RockARError for bad data; anything else must not end the worker silently
                done = IndexedLayer(
                    name, None, xyz, values, error=str(exc) if isinstance(exc, RockARError) else repr(exc)
                )
            done.cpu_ms = (time.thread_time() - c0) * 1e3
            with self._cond:
                self._done.append(done)
                self._current = None
                self._cond.notify_all()

    def take(self) -> list[IndexedLayer]:
        """The layers finished since the last call, in the order they were finished."""
        with self._cond:
            out, self._done = self._done, []
            return out

    def wait_idle(self, timeout: float) -> bool:
        """Wait until every submitted layer is finished (tests, tools) [s]; False on timeout."""
        with self._cond:
            return self._cond.wait_for(lambda: not self._running and not self._pending, timeout)


@dataclass(frozen=True)
class OverlayNodeParams:
    """The ``overlay_renderer`` node's own parameters (the drawing ones are :class:`OverlayConfig`)."""

    jpeg_quality: int = param(80, "JPEG quality of the compressed overlay", range=(1, 100))
    adaptive_detail: bool = param(
        True,
        "dynamic resolution: while a frame costs the node more than render_budget of the camera period (a busy"
        " CPU), splat the map on a raster half as wide, so the overlay keeps up instead of falling behind",
    )
    render_budget: float = param(
        0.5,
        "share of the camera frame period one overlay may cost (decode, draw, encode, publish; CPU time) before"
        " adaptive_detail halves the map raster (also halved when the renderer falls behind the camera: frames"
        " taking more than a period of wall time with a backlog of frames that lasts)",
        range=(0.05, 1.0),
        read_only=True,
    )
    publish_compressed: bool = param(True, "also publish the JPEG overlay")
    max_wait_s: float = param(
        0.5, "longest a frame waits for its pose before it is shown plain", unit="s", range=(0.0, 10.0), read_only=True
    )
    reorder_wait_s: float = param(
        0.03,
        "wait for an older frame's pose once a newer frame is matched (poses come in stamp order from one"
        " publisher: a gap means the pose pipeline skipped that frame; this only absorbs reordering)",
        unit="s",
        range=(0.0, 10.0),
        read_only=True,
    )
    max_frames: int = param(30, "frames buffered while waiting for poses", range=(1, 1000), read_only=True)
    max_frame_age_s: float = param(
        0.25,
        "a camera frame that waited longer than this in the node's subscription queue (from its receipt by the"
        " middleware to its callback: the renderer fell behind the camera) is not drawn but counted under"
        " frames_stale, so the overlay stays live instead of working through a backlog of old frames; 0 = draw"
        " every frame however late",
        unit="s",
        range=(0.0, 10.0),
        read_only=True,
    )
    image_transport: str = param(
        "raw",
        "camera frames from camera/image_raw (raw, sensor_msgs/Image) or camera/image_raw/compressed (compressed,"
        " sensor_msgs/CompressedImage, decoded by the node)",
        choices=("raw", "compressed"),
        read_only=True,
    )
    layer_wait_s: float = param(
        0.0,
        "at start-up, wait up to this long for the enabled map layers to be indexed before taking camera frames;"
        " 0 = take them after the warm-up (the layers are indexed in a worker thread, never in the frames' way: the"
        " first frames of a (re)start are shown plain, with a note, until the map is in)",
        unit="s",
        range=(0.0, 600.0),
        read_only=True,
    )
    guide_enabled: bool = param(
        True,
        "draw the guide ghost (template edges at the initial pose) while the pose source is not EDGE",
        name="guide.enabled",
        group="field view",
    )
    guide_hint: bool = param(
        True,
        "while the pose source is VIO, say the way to the initial pose ('move 2.0 m left')",
        name="guide.hint",
        group="field view",
    )
    guide_template: str = param(
        "",
        "template.json (or its directory) whose edges and T_slope_camera_init make the guide ghost; '' = none",
        read_only=True,
        name="guide.template",
        group="field view",
    )
    view_max_queries: int = param(
        3,
        "tapped points (rock/view/query) kept anchored on the rock",
        range=(0, 50),
        name="view.max_queries",
        group="field view",
    )
    snapshot_directory: str = param(
        "snapshots",
        "where rock/overlay/snapshot writes PNG + JSON (relative: the cwd)",
        name="snapshot.directory",
        group="field view",
    )


SCHEMA = NodeSchema(
    node=NODE_NAME,
    package="rock_tracking",
    summary="Overlay renderer: the susceptibility map drawn over each camera frame at its pose (paper section 2.6).",
    sections=(("node", OverlayNodeParams), ("drawing (runtime-changeable)", OverlayConfig)),
    module=__name__,
)
#: runtime-changeable drawing parameters (the OverlayConfig fields)
_DRAW = {s.name for s in specs_of(OverlayConfig)}
SUPPORTED_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8", "mono16")


def to_rgb8(msg: Image, topic: str) -> np.ndarray:
    """Image message -> (H, W, 3) uint8 RGB; ConversionError / OverlayError for what cannot be shown."""
    enc = msg.encoding
    if enc not in SUPPORTED_ENCODINGS:
        raise OverlayError(
            f"{topic}: image encoding {enc!r} is not supported; publish one of {', '.join(SUPPORTED_ENCODINGS)}"
        )
    a = image_to_array(msg, topic=topic)
    if enc == "rgb8":
        return np.ascontiguousarray(a)
    if enc == "bgr8":
        return cv2.cvtColor(a, cv2.COLOR_BGR2RGB)
    if enc == "rgba8":
        return cv2.cvtColor(a, cv2.COLOR_RGBA2RGB)
    if enc == "bgra8":
        return cv2.cvtColor(a, cv2.COLOR_BGRA2RGB)
    if enc == "mono16":
        a = (a >> 8).astype(np.uint8)
    return cv2.cvtColor(np.ascontiguousarray(a), cv2.COLOR_GRAY2RGB)


def _camera_info_key(msg: CameraInfo) -> tuple[Any, ...]:
    """Every field of a CameraInfo that :meth:`PinholeCamera.from_camera_info` reads (bytes of the arrays)."""
    roi = msg.roi
    return (
        msg.width,
        msg.height,
        msg.binning_x,
        msg.binning_y,
        (roi.x_offset, roi.y_offset, roi.width, roi.height),
        msg.distortion_model,
        np.asarray(msg.k, np.float64).tobytes(),
        np.asarray(msg.d, np.float64).tobytes(),
        np.asarray(msg.r, np.float64).tobytes(),
        np.asarray(msg.p, np.float64).tobytes(),
    )


class OverlayRendererNode(RockNode):
    """Thin node: messages -> arrays -> :class:`OverlayRenderer` -> overlay images."""

    SHM_SEGMENT_BYTES = FRAME_SHM_SEGMENT_BYTES  # overlays: JPEG, and rgb8 frames while someone subscribes

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        values = self.declare_schema(SCHEMA)
        self._node_params = node = SCHEMA.build(OverlayNodeParams, values)
        draw = SCHEMA.section_values(OverlayConfig, values)
        self._values: dict[str, Any] = {k: list(v) if isinstance(v, list) else v for k, v in draw.items()}
        for name in _DRAW:  # each change is checked against the others (min_point_px <= max_point_px, ...)
            self.add_validator(name, functools.partial(self._check, name))
        self.config = OverlayConfig.from_dict(self._values, source=f"{NODE_NAME} parameters")
        self.jpeg_quality = node.jpeg_quality
        self.adaptive_detail = node.adaptive_detail
        self.detail = DetailController(budget=float(node.render_budget))
        self._busy_ms = 0.0  # wall time spent on the frame being assembled (decoding), added to its drawing
        self._busy_cpu_ms = 0.0  # the same in CPU time of the executor thread
        self._stage_clock = StageClock()  # per-stage CPU time of the frame being drawn (diagnostics cpu_ms_<stage>)
        self._stages_full, self._stages_low = StageTotals(), StageTotals()  # full / half-detail frames' stages
        self.publish_compressed = node.publish_compressed
        max_wait, reorder, max_frames = node.max_wait_s, node.reorder_wait_s, node.max_frames
        # a frame: header, rgb8 (None: not showable), note, (h, w), arrival time [ns, system clock]
        self.matcher: StampMatcher[tuple[Any, np.ndarray | None, str, tuple[int, int], int]] = StampMatcher(
            max_frames=int(max_frames), max_wait_ns=int(max_wait * 1e9), reorder_wait_ns=int(reorder * 1e9)
        )
        self.add_post_set_parameters_callback(self._on_params_set)
        self.image_transport = node.image_transport
        self.layer_wait_s = node.layer_wait_s
        self.max_frame_age_ns = int(node.max_frame_age_s * 1e9)
        self.camera: PinholeCamera | None = None
        self._camera_info_key: tuple[Any, ...] | None = None  # the last CameraInfo taken (on_camera_info)
        # the renderer exists from the start so layers are installed on arrival; its camera is a placeholder
        # until camera_info comes (nothing is drawn before); the layers' indices are built in the LayerIndexer's
        # thread and the merged occluder in the renderer's: a new map layer never stalls the live view
        self.renderer = _LiveRenderer(_PLACEHOLDER_CAMERA, self.config, background_occluder=True)
        self._layers_in: set[str] = set()
        self._indexer = LayerIndexer()  # the layers' indices are built in its thread, installed by the executor
        self._map_shown = False  # an overlay with a map layer drawn has gone out (diagnostics first_map_overlay_s)
        self.pose_status = PoseStatus(source="UNKNOWN")  # until rock/camera_pose/status arrives
        self._status_by_stamp: dict[int, PoseStatus] = {}
        sensor, reliable, latched = to_qos(C.QOS_SENSOR), to_qos(C.QOS_RELIABLE), to_qos(C.QOS_LATCHED)
        stream = to_qos(C.QOS_STREAM)  # reliable keep-last: matches best-effort viewers, recorders lose nothing
        self.pub = self.create_publisher(Image, C.TOPIC_OVERLAY, stream)
        self.pub_jpeg = self.create_publisher(CompressedImage, C.TOPIC_OVERLAY_COMPRESSED, stream)
        self._image_sub: Any = None
        self._t_start = time.monotonic()
        self._wait_timer: Any = None
        # the warm-up runs while the node spins (its diagnostics show it alive at once, e.g. after a restart, and
        # the map layers are indexed meanwhile); the wait for the camera frames starts after it
        self._warm_done = self.warm_up_then(self._warm_up, self._start_frame_wait)
        self.create_subscription(CameraInfo, C.TOPIC_CAMERA_INFO, self.on_camera_info, sensor)
        self.create_subscription(PoseWithCovarianceStamped, C.TOPIC_CAMERA_POSE, self.on_pose, reliable)
        self.create_subscription(DiagnosticArray, C.TOPIC_CAMERA_POSE_STATUS, self.on_pose_status, reliable)
        for layer, topic in C.MAP_LAYERS.items():
            # functools.partial, not a lambda with a default argument: rclpy passes MessageInfo to
            # callbacks that take two parameters
            self.create_subscription(PointCloud2, topic, functools.partial(self.on_layer, layer), latched)
        self.create_subscription(Marker, C.TOPIC_TEMPLATE_EDGES, self.on_edges, latched)
        self.create_timer(0.05, self.flush)
        self.set_status("layers", ",".join(self.config.layers))
        self.set_status("map_detail", 1.0)
        self._init_view_features()

    # --- parameters -----------------------------------------------------------------
    def _check(self, name: str, value: Any) -> str | None:
        try:
            OverlayConfig.from_dict({**self._values, name: value}, source=f"{NODE_NAME} parameter {name}")
        except OverlayError as exc:
            return str(exc)
        return None

    def _on_params_set(self, params: list[Parameter]) -> None:
        changed = False
        for p in params:
            if p.name in _DRAW:
                self._values[p.name] = list(p.value) if isinstance(self._values[p.name], list) else p.value
                changed = True
            elif p.name == "jpeg_quality":
                self.jpeg_quality = int(p.value)
            elif p.name == "publish_compressed":
                self.publish_compressed = bool(p.value)
            elif p.name == "adaptive_detail":
                self.adaptive_detail = bool(p.value)
                if not self.adaptive_detail:  # full detail from now on; a later re-enable starts afresh
                    self.renderer.set_detail(1.0)
                    self.detail = DetailController(budget=self.detail.budget)
                    self.set_status("map_detail", 1.0)
        if changed:
            self.config = OverlayConfig.from_dict(self._values, source=f"{NODE_NAME} parameters")
            self.renderer.set_config(self.config)
            self.set_status("layers", ",".join(self.config.layers))

    # --- inputs ------------------------------------------------------------------------
    def _warm_up(self) -> None:
        """Render one small synthetic frame (loads the C splatting kernels and the JPEG encoder; the image border's
        undistortion and the renderer's projections never run the camera's numba kernels)."""
        t0 = time.perf_counter()
        try:
            cam = PinholeCamera(
                160, 120, np.array([[120.0, 0.0, 79.5], [0.0, 120.0, 59.5], [0.0, 0.0, 1.0]]), np.zeros(5)
            )
            renderer = OverlayRenderer(cam, self.config)
            rng = np.random.default_rng(0)
            xyz = rng.uniform([-1.0, -1.0, 4.0], [1.0, 1.0, 6.0], (2000, 3))
            renderer.set_layer("planar", xyz, values=rng.uniform(0.0, 1.0, 2000))
            out = renderer.render(np.zeros((120, 160, 3), np.uint8), np.eye(4), PoseStatus(source="EDGE"))
            array_to_compressed(out, "jpeg", 80, encoding="rgb8")
        except Exception as exc:  # a warm-up failure only costs speed on the first frames
            self.get_logger().warning(f"warm-up skipped: {exc!r}")
            return
        self.set_status("warm_up_ms", round((time.perf_counter() - t0) * 1e3, 1))

    def _start_frame_wait(self) -> None:
        """After the warm-up: check every 50 ms whether the camera frames can be taken."""
        if self._image_sub is None and self._wait_timer is None:
            self._wait_timer = self.create_timer(0.05, self._subscribe_images_when_ready)

    def _subscribe_images_when_ready(self) -> None:
        """Take camera frames once the enabled map layers are indexed, or after layer_wait_s (default 0: at once;
        without the missing layers, the plain image is shown, with a note naming them, until they are indexed).
        The merged occluder of the other layers is built in the background meanwhile (~0.25 s of CPU for the
        demo map, seconds on a loaded machine): each drawn layer hides what is behind its own points at once, and
        the cross-layer occlusion comes from the frame the build is done (``frames_occluder_pending`` counts the
        frames drawn before).  The timer that calls this starts after the warm-up."""
        if self._image_sub is not None:
            return
        self._adopt_layers()
        waited = time.monotonic() - self._t_start
        missing = [n for n in self.config.layers if n not in self._layers_in]
        if missing and waited < self.layer_wait_s:
            return
        if not missing:
            self.renderer.prepare_occluder()  # started now, in its thread; frames do not wait for it
        if self._wait_timer is not None:
            self._wait_timer.cancel()
            self.destroy_timer(self._wait_timer)
        if missing and self.layer_wait_s > 0:
            self.get_logger().warning(f"no {', '.join(missing)} after {waited:.1f} s: taking camera frames anyway")
        elif missing:
            self.get_logger().info(f"taking camera frames; {', '.join(missing)} drawn from when they are indexed")
        # a deeper image queue than the sensor default (5): a burst of slow renders (CPU contention)
        # must not lose frames at the DDS level, every camera frame gets an overlay [frames]; a frame that
        # waited in it over max_frame_age_s is dropped instead (_stale): a live view, not a replay of the backlog
        qos = to_qos(C.QOS_SENSOR.with_depth(30))
        if self.image_transport == "compressed":
            topic = self.resolve_topic_name(C.TOPIC_IMAGE_COMPRESSED)
            self._image_sub = self.create_subscription(
                CompressedImage,
                C.TOPIC_IMAGE_COMPRESSED,
                WithMessageInfo(functools.partial(self.on_compressed, topic)),
                qos,
            )
        else:
            self._image_sub = self.create_image_subscription(C.TOPIC_IMAGE, self.on_image, qos, with_info=True)
        self.set_status("layers_wait_s", round(waited, 2))

    def on_camera_info(self, msg: CameraInfo) -> None:
        # the camera sends the same calibration with every frame: only a message that differs from the last one
        # taken (any field the camera is made of) is converted and compared (~45 us a frame saved)
        key = _camera_info_key(msg)
        if self.camera is not None and key == self._camera_info_key:
            return
        try:
            cam = PinholeCamera.from_camera_info(msg)
        except RockARError as exc:
            self.problem("bad_camera_info", f"{C.TOPIC_CAMERA_INFO}: {exc}")
            return
        self._camera_info_key = key
        if self.camera is not None and cam == self.camera:
            return
        self.camera = cam
        self.renderer.set_camera(cam)
        self.set_status("camera", f"{cam.width}x{cam.height} fx={cam.fx:.1f}")

    def _stale(self, info: dict[str, Any] | None, now_ns: int) -> bool:
        """True (counted ``frames_stale``) when the frame waited over ``max_frame_age_s`` in the subscription
        queue: from its receipt by the middleware (``info['received_timestamp']``, system clock; 0 or missing =
        unknown, never stale) to ``now_ns`` (``time.time_ns`` at its callback)."""
        if self.max_frame_age_ns <= 0 or not info:
            return False
        received = int(info.get("received_timestamp") or 0)
        if received <= 0 or now_ns - received <= self.max_frame_age_ns:
            return False
        self.count("frames_stale")
        self.set_status("frames_stale_last_ms", round((now_ns - received) / 1e6, 1))
        return True

    def on_image(self, msg: Image, info: dict[str, Any] | None = None) -> None:
        self.count("frames_in")
        arrival = time.time_ns()  # the stamps' clock: how late the frame came (DetailController's backlog)
        if self._stale(info, arrival):
            return
        t0, c0 = time.perf_counter(), time.thread_time()
        h, w = int(msg.height), int(msg.width)
        rgb: np.ndarray | None = None
        try:
            check_image_size(w, h, f"{C.TOPIC_IMAGE}: ")
        except RockARError as exc:
            self.problem("bad_image_size", str(exc))
            note = f"impossible image size {w}x{h}"
        else:
            if h == 0 or w == 0:
                self.problem("bad_image_size", f"{C.TOPIC_IMAGE}: empty image {w}x{h}; the camera sent no pixels")
                note = f"empty image {w}x{h}"
            else:
                try:
                    rgb = to_rgb8(msg, C.TOPIC_IMAGE)
                    note = ""
                except RockARError as exc:
                    self.problem("bad_encoding", str(exc))
                    note = f"unsupported image encoding {msg.encoding!r}"
        self._busy_ms += (time.perf_counter() - t0) * 1e3
        self._busy_cpu_ms += (time.thread_time() - c0) * 1e3
        hw = (h, w) if rgb is not None else self._placeholder_size(h, w, len(msg.data))
        self._take_frame(msg.header, rgb, note, hw, arrival)

    def _placeholder_size(self, height: int, width: int, nbytes: int) -> tuple[int, int]:
        """Size (h, w) [px] of the grey frame shown for an image that cannot be shown: the camera's once
        camera_info came; else the header's size if the message holds at least a byte per claimed pixel
        (never more than it really holds, however large the header claims to be); else 64x48."""
        cam = self.camera
        if cam is not None:
            return cam.height, cam.width
        if 0 < height * width <= nbytes and height <= MAX_IMAGE_SIDE and width <= MAX_IMAGE_SIDE:
            return height, width
        return 48, 64

    def _take_frame(self, header: Any, rgb: np.ndarray | None, note: str, hw: tuple[int, int], arrival: int) -> None:
        """A camera frame (rgb8, or None with the reason in ``note``) that came at ``arrival`` (``time.time_ns``,
        when its callback started) into the stamp matcher."""
        self.matcher.add_frame(stamp_to_ns(header.stamp), (header, rgb, note, hw, arrival), time.monotonic_ns())
        self.flush()

    def on_compressed(self, topic: str, msg: CompressedImage, info: dict[str, Any] | None = None) -> None:
        """A compressed camera frame (``image_transport: compressed``): decoded to rgb8, then as ``on_image``."""
        self.count("frames_in")
        arrival = time.time_ns()
        if self._stale(info, arrival):
            return
        t0, c0 = time.perf_counter(), time.thread_time()
        try:
            decoded = compressed_to_array(msg, encoding="rgb8", topic=topic)
            rgb: np.ndarray | None = decoded
            note = ""
            hw = decoded.shape[:2]
        except (RockARError, cv2.error, ValueError) as exc:  # compressed_to_array's own errors name the topic
            self.problem("bad_image", str(exc) if isinstance(exc, RockARError) else f"{topic}: {exc}")
            rgb, note = None, f"cannot decode the compressed frame ({msg.format!r})"
            hw = self._placeholder_size(0, 0, 0)
        self._busy_ms += (time.perf_counter() - t0) * 1e3
        self._busy_cpu_ms += (time.thread_time() - c0) * 1e3
        self._take_frame(msg.header, rgb, note, (int(hw[0]), int(hw[1])), arrival)

    def on_pose(self, msg: PoseWithCovarianceStamped) -> None:
        from rock_msgs_py.pose_msgs import pose_to_matrix

        self.count("poses_in")
        stamp = stamp_to_ns(msg.header.stamp)
        T: np.ndarray | None
        if not self._frame_ok(C.TOPIC_CAMERA_POSE, msg.header.frame_id):
            T = None  # no transforms between frames here: a pose in another frame cannot be drawn
        else:
            try:
                T = pose_to_matrix(msg.pose.pose)
            except (RockARError, ValueError) as exc:
                self.problem("nan_pose", f"{C.TOPIC_CAMERA_POSE}: pose at {stamp} ns is unusable ({exc}); map hidden")
                T = None
        if T is not None and not np.all(np.isfinite(T)):
            self.problem("nan_pose", f"{C.TOPIC_CAMERA_POSE}: pose at {stamp} ns has NaN / inf; map hidden")
        cov = np.asarray(msg.pose.covariance, np.float64)
        self.matcher.add_pose(stamp, (T, position_std(cov) if cov.size == 36 else math.nan))
        self.flush()

    def on_pose_status(self, msg: DiagnosticArray) -> None:
        if not msg.status:
            return
        values = {kv.key: kv.value for kv in msg.status[0].values}
        st = PoseStatus.from_key_values(values)
        self.pose_status = st
        stamp = stamp_to_ns(msg.header.stamp)
        self._status_by_stamp[stamp] = st
        while len(self._status_by_stamp) > 64:
            del self._status_by_stamp[min(self._status_by_stamp)]
        self.set_status("pose_source", st.source)
        if st.source == C.POSE_SOURCE_NONE:
            # the pose pipeline processed this frame and has no pose for it (no camera_pose follows): show it
            # now with "pose not trusted" instead of holding it, and every newer frame, until max_wait_s
            self.matcher.add_pose(stamp, (None, math.nan))
            self.flush()

    def _frame_ok(self, topic: str, frame_id: str) -> bool:
        """Maps, template edges and poses must be in the slope frame (DESIGN.md §3)."""
        if frame_id in (C.FRAME_SLOPE, ""):
            return True
        self.problem(
            "wrong_frame_id",
            f"{topic}: frame_id {frame_id!r}, expected {C.FRAME_SLOPE!r}; ignored (publish it in {C.FRAME_SLOPE!r})",
        )
        return False

    def on_layer(self, name: str, msg: PointCloud2) -> None:
        topic = C.MAP_LAYERS[name]
        if not self._frame_ok(topic, msg.header.frame_id):
            return
        try:
            cloud = msg_to_map_cloud(msg, topic=topic)
        except RockARError as exc:
            self.problem("bad_layer", f"{topic}: {exc}")
            return
        field = LAYER_FIELD[name]
        if field not in cloud:
            self.problem("bad_layer", f"{topic}: no '{field}' field (fields: {sorted(cloud)}); re-run the map server")
            return
        xyz, values = cloud["xyz"], cloud[field]
        ok = np.isfinite(xyz).all(axis=1)
        if not ok.all():
            self.problem("nan_points", f"{topic}: dropped {int((~ok).sum())} NaN points")
            xyz, values = xyz[ok], values[ok]
        if len(xyz) == 0:
            self.problem("empty_layer", f"{topic}: layer {name} is empty; nothing of it will be drawn")
        self.set_status(f"{name}_points", len(xyz))
        self._indexer.submit(name, xyz, values)  # indexed in the worker; installed by _adopt_layers

    def on_edges(self, msg: Marker) -> None:
        if not self._frame_ok(C.TOPIC_TEMPLATE_EDGES, msg.header.frame_id):
            return
        if msg.type != Marker.LINE_LIST:
            self.problem("bad_layer", f"{C.TOPIC_TEMPLATE_EDGES}: marker type {msg.type} is not LINE_LIST (5)")
            return
        pts = np.array([[p.x, p.y, p.z] for p in msg.points], np.float64).reshape(-1, 3)
        if len(pts) % 2:
            self.problem("bad_layer", f"{C.TOPIC_TEMPLATE_EDGES}: LINE_LIST has an odd number of points ({len(pts)})")
            return
        if len(pts) == 0:
            self.problem("empty_layer", f"{C.TOPIC_TEMPLATE_EDGES}: template edges are empty")
        self.set_status("template_edges", len(pts) // 2)
        self._apply_layer("template_edges", pts, None)

    def _apply_layer(self, name: str, xyz: np.ndarray, values: np.ndarray | None) -> None:
        try:
            if name == "template_edges":
                self.renderer.set_layer(name, xyz.reshape(-1, 2, 3))
            else:
                self._label_layer(name, self.renderer.set_layer(name, xyz, values=values))
        except RockARError as exc:
            self.problem("bad_layer", f"layer {name}: {exc}")
        self._layers_in.add(name)  # received (an empty or bad layer too: waiting longer would not help)

    def _label_layer(self, name: str, layer: Layer) -> None:
        """Labels of tapped points (field view) from the layer's own sorted points and values: the same points
        and pairs as the message's arrays, which are then freed (9 MB for the demo map's four layers)."""
        if layer.index is not None:
            self._labeler.set_layer(name, layer.index.points, layer.values)

    def _adopt_layers(self) -> None:
        """Install the layers the worker has indexed (executor thread: the frames see a layer change between two
        frames, never during one)."""
        adopted = False
        for done in self._indexer.take():
            adopted = True
            if done.layer is None:
                self.problem("bad_layer", f"layer {done.name}: {done.error}")
            else:
                self.renderer.adopt_layer(done.layer)
                self.set_status(f"{done.name}_index_cpu_ms", round(done.cpu_ms, 1))
                self.count("layers_indexed")
                self._label_layer(done.name, done.layer)
            self._layers_in.add(done.name)  # received (an empty or bad layer too: waiting longer would not help)
        if adopted and not self._indexer.pending():
            # the replaced layers' arrays are free now, in the heap of the worker thread's malloc arena: without a
            # trim (rosenv's GLIBC_TUNABLES keep freed memory) each arena would keep a copy of the map resident
            release_free_heap()

    def wait_layers(self, timeout: float = 60.0) -> bool:
        """Wait until the layers received so far are indexed, and install them (tests, tools) [s]."""
        ok = self._indexer.wait_idle(timeout)
        self._adopt_layers()
        return ok

    # --- output ----------------------------------------------------------------------------
    def flush(self) -> None:
        """Install newly indexed layers; draw and publish every frame the stamp matcher releases."""
        self._adopt_layers()
        for m in self.matcher.pop_ready(time.monotonic_ns()):
            header, rgb, note, (h, w), arrival = m.frame
            if m.reason == "skipped":
                # the pose pipeline skipped this frame (busy): publish it plain, never with another frame's pose
                self.count("frames_skipped")
                note = "no pose for this frame (tracker busy)"
            pose = m.pose
            self._publish(header, rgb, note, (h, w), pose, m.stamp_ns, m.reason, arrival)
        for k, v in self.matcher.counts.items():
            self._counters[f"match_{k}"] = v

    def _publish(
        self,
        header: Any,
        rgb: np.ndarray | None,
        note: str,
        hw: tuple[int, int],
        pose: Any,
        stamp: int,
        reason: str,
        arrival: int | None = None,
    ) -> None:
        t0, c0 = time.perf_counter(), time.thread_time()
        clock = self._stage_clock
        clock.start()
        full = self.renderer.detail >= 1.0
        self._draw_and_publish(header, rgb, note, hw, pose, stamp, reason)
        wall = self._busy_ms + (time.perf_counter() - t0) * 1e3
        cpu = self._busy_cpu_ms + (time.thread_time() - c0) * 1e3
        stages = {"decode": self._busy_cpu_ms, **clock.ms, "frame": cpu}
        self._busy_ms = self._busy_cpu_ms = 0.0
        (self._stages_full if full else self._stages_low).add(stages)
        self._adapt_detail(stamp, cpu, wall, arrival)
        if (self._stages_full.frames + self._stages_low.frames) % 30 == 1:
            self._report_stages()

    def _report_stages(self) -> None:
        """Diagnostics ``cpu_ms_<stage>``: the mean CPU time per full-detail frame of each stage since the start
        [ms] (``cpu_ms_frame``: the whole frame, decoding included); ``cpu_ms_frame_low``: per half-detail frame."""
        for k, v in self._stages_full.means().items():
            self.set_status(f"cpu_ms_{k}", round(v, 3))
        if self._stages_low.frames:
            self.set_status("cpu_ms_frame_low", round(self._stages_low.means().get("frame", 0.0), 3))

    def _adapt_detail(
        self, stamp: int, cost_ms: float, wall_ms: float | None = None, arrival: int | None = None
    ) -> None:
        """Dynamic resolution (:class:`~rock_tracking.overlay.detail.DetailController`): the map raster scale
        for the next frame from what the frames cost (CPU time of this thread [ms], and wall time [ms])."""
        if self.renderer.detail < 1.0:
            self.count("frames_low_detail")
        if not self.adaptive_detail:
            return
        ctl = self.detail
        detail = ctl.update(stamp, cost_ms, wall_ms, arrival)
        if detail != self.renderer.detail:
            self.renderer.set_detail(detail)
            self.count("detail_switches")
            if detail < 1.0:
                self.count(f"detail_down_{ctl.last_reason}")  # over the CPU budget, or behind in wall time
            self.set_status("map_detail", detail)
            how = "halved" if detail < 1.0 else "back to full size"
            self.get_logger().info(
                f"map raster {how}: overlays cost {ctl.last_cost_ms:.1f} ms of CPU ({ctl.last_wall_ms:.1f} ms wall) "
                f"on average, frames {ctl.lag_ms:.0f} ms behind ({ctl.last_reason}), the frame period is "
                f"{ctl.period_ms or 0.0:.1f} ms (render_budget {ctl.budget})"
            )

    def _draw_and_publish(
        self, header: Any, rgb: np.ndarray | None, note: str, hw: tuple[int, int], pose: Any, stamp: int, reason: str
    ) -> None:
        if rgb is None or rgb.size == 0:
            out = np.full((max(hw[0], 48), max(hw[1], 64), 3), 60, np.uint8)
            draw_banner(out, "CANNOT SHOW IMAGE", note)
        elif self.camera is None:
            self.problem("missing_camera_info", f"no {C.TOPIC_CAMERA_INFO} received yet; publishing the plain image")
            out = rgb.copy()
            draw_banner(out, "NO CAMERA_INFO", f"waiting for {C.TOPIC_CAMERA_INFO}: map hidden")
        elif (rgb.shape[1], rgb.shape[0]) != (self.camera.width, self.camera.height):
            self.problem(
                "size_mismatch",
                f"{C.TOPIC_IMAGE}: image {rgb.shape[1]}x{rgb.shape[0]} != camera_info "
                f"{self.camera.width}x{self.camera.height}; map hidden",
            )
            out = rgb.copy()
            draw_banner(out, "IMAGE / CAMERA_INFO SIZE MISMATCH", "map hidden")
        else:
            T, std = pose if pose is not None else (None, math.nan)
            st = self._status_by_stamp.get(stamp, self.pose_status)
            st = dataclasses.replace(st, position_std_m=std)
            if pose is None and reason != "skipped":
                self.problem("no_pose", f"no {C.TOPIC_CAMERA_POSE} for frame {stamp} ns within the wait ({reason})")
            self._stage_clock.lap("match")
            out = self.renderer.render(rgb, T, st, in_place=True)  # the frame is ours: drawn on, not copied
            self._stage_clock.lap("render")  # its parts: render_<stage> (the renderer's own clock)
            self._stage_clock.ms.update({f"render_{k}": v for k, v in self.renderer.info.stage_ms.items()})
            self._draw_view(out, T, st, stamp, header.frame_id)
            self._stage_clock.lap("view")
            info = self.renderer.info
            if info.occluder_pending:
                self.count("frames_occluder_pending")
            for w in info.warnings:
                self.problem("layer_missing" if "received" in w else "empty_layer", w, period=30.0)
            self.set_status("render_ms", round(info.ms, 2))
            if info.drawn:
                self.count("overlays_drawn")
                if not self._map_shown and any(n in self.renderer.layers for n in self.config.layers):
                    self._map_shown = True
                    # start-up: from this process's exec to its first overlay with a map layer in it [s]
                    self.set_status("first_map_overlay_s", round(process_age_s(), 2))
        clock = self._stage_clock
        clock.lap("draw_other")
        if self.pub.get_subscription_count() > 0:  # serialising 1 MB per frame only for someone who listens
            self.pub.publish(array_to_cdr(out, "rgb8", stamp=stamp, frame_id=header.frame_id))
            clock.lap("publish_raw")
        if self.publish_compressed and self.pub_jpeg.get_subscription_count() > 0:  # JPEG only for viewers
            jm = array_to_compressed(
                out, "jpeg", int(self.jpeg_quality), encoding="rgb8", stamp=stamp, frame_id=header.frame_id
            )
            clock.lap("encode")
            self.pub_jpeg.publish(jm)
            clock.lap("publish")
        self.count("frames_out")
        if self.counter("frames_out") == 1:  # start-up: from this process's exec to its first overlay [s]
            self.set_status("first_overlay_s", round(process_age_s(), 2))

    # --- field view (issue 22): guide ghost, anchored answers, notes, snapshots ------------------------------
    def _init_view_features(self) -> None:
        """Parameters, subscriptions and the snapshot service of the field view's drawings."""
        node = self._node_params
        self.guide_enabled = node.guide_enabled
        self.guide_hint_enabled = node.guide_hint
        tpl = node.guide_template
        self.max_queries = node.view_max_queries
        self.snapshot_dir = node.snapshot_directory
        self._ghost: GuideGhost | None = None
        self._T_init: np.ndarray | None = None
        if tpl:
            try:
                t = load_template(Path(str(tpl)).expanduser())
            except (RockARError, OSError) as exc:
                self.problem("guide_template", f"guide.template {tpl}: {exc}; no guide ghost", period=1e9)
            else:
                self._ghost = GuideGhost(t.segments, t.T_slope_camera_init)
                self._T_init = np.asarray(t.T_slope_camera_init, np.float64)
                self.set_status("guide_edges", len(t.segments))
        self._labeler = getattr(self, "_labeler", PointLabeler())
        self._queries: list[Anchor] = []
        self._labelling = False
        self._notes: list[Anchor] = []
        self._last_frame: tuple[np.ndarray, int, str, np.ndarray | None, PoseStatus] | None = None
        self.create_subscription(PointStamped, C.TOPIC_VIEW_QUERY, self._on_view_query, to_qos(C.QOS_RELIABLE))
        self.create_subscription(MarkerArray, C.TOPIC_VIEW_NOTES, self._on_view_notes, to_qos(C.QOS_LATCHED))
        self.create_service(Trigger, C.SRV_OVERLAY_SNAPSHOT, self._on_snapshot)
        self.add_post_set_parameters_callback(self._on_view_params)

    def _on_view_params(self, params: list[Parameter]) -> None:
        """The field view's runtime parameters (validated by their descriptors before this runs)."""
        for p in params:
            if p.name == "guide.enabled":
                self.guide_enabled = bool(p.value)
            elif p.name == "guide.hint":
                self.guide_hint_enabled = bool(p.value)
            elif p.name == "view.max_queries":
                self.max_queries = int(p.value)
                self._queries = self._queries[-self.max_queries :] if self.max_queries else []
            elif p.name == "snapshot.directory":
                self.snapshot_dir = str(p.value)

    def _on_view_query(self, msg: PointStamped) -> None:
        try:
            p = point_from_msg(msg, C.TOPIC_VIEW_QUERY)
        except RockARError as exc:
            self.problem("bad_query", str(exc))
            return
        self.count("queries_in")
        if not self.max_queries:
            return
        # labels come from k-d trees of the map layers: built once, off the executor thread (a big map takes
        # seconds), the pin shows at once with "…" until then
        label = self._labeler.label(p) if self._labeler.ready() else "…"
        self._queries = [*self._queries, Anchor(p, label, "query")][-int(self.max_queries) :]
        if label == "…" and not self._labelling:
            self._labelling = True
            threading.Thread(target=self._label_queries, name="query_labels", daemon=True).start()

    def _label_queries(self) -> None:
        """Build the labeller's trees, then label the pins that wait for it (a new list: atomic for the reader)."""
        try:
            self._labeler.prepare()
            self._queries = [Anchor(a.point, self._labeler.label(a.point), a.kind) for a in self._queries]
        except Exception as exc:  # a label is a nicety: never lose the node over it
            self.problem("query_label", f"cannot label tapped points from the map layers: {exc!r}")
        finally:
            self._labelling = False

    def _on_view_notes(self, msg: MarkerArray) -> None:
        try:
            notes = marker_array_to_notes(msg, C.TOPIC_VIEW_NOTES)
        except RockARError as exc:
            self.problem("bad_notes", str(exc))
            return
        self._notes = [Anchor(p, label, "note") for _i, p, label in notes]
        self.set_status("notes", len(self._notes))

    def _draw_view(self, out: np.ndarray, T: np.ndarray | None, st: PoseStatus, stamp: int, frame_id: str) -> None:
        """The field view's drawings on this frame, with this frame's pose ``T`` (None: no pose)."""
        cam = self.camera
        if cam is not None and self.guide_enabled and self._ghost is not None and st.source != C.POSE_SOURCE_EDGE:
            self._ghost.draw(out, cam)
            self.count("guide_frames")
            if (
                self.guide_hint_enabled
                and st.source == C.POSE_SOURCE_VIO
                and T is not None
                and self._T_init is not None
            ) and np.all(np.isfinite(T)):
                draw_hint(out, guide_hint(T, self._T_init))
        anchors = [*self._notes, *self._queries]
        if cam is not None and anchors and T is not None and not pose_problem(T, st, self.config.max_position_std_m):
            draw_anchors(out, cam, T, anchors)
        self._last_frame = (out, stamp, frame_id, None if T is None else np.array(T, np.float64), st)

    def _on_snapshot(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """``rock/overlay/snapshot``: the last overlay as PNG + JSON sidecar in ``snapshot.directory``."""
        last = self._last_frame
        if last is None:
            response.success, response.message = False, "no overlay frame drawn yet (no camera frame with camera_info)"
            return response
        img, stamp, frame_id, T, st = last
        d = Path(str(self.snapshot_dir)).expanduser()
        png = d / f"overlay_{stamp}.png"
        try:
            d.mkdir(parents=True, exist_ok=True)
            if not cv2.imwrite(str(png), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
                raise OSError(f"cv2.imwrite could not write {png}")
            sidecar = {
                "format_version": 1,
                "kind": "rockar_overlay_snapshot",
                "image": png.name,
                "stamp_ns": int(stamp),
                "stamp": {"sec": int(stamp // 10**9), "nanosec": int(stamp % 10**9)},
                "frame_id": frame_id,
                "width": int(img.shape[1]),
                "height": int(img.shape[0]),
                "T_slope_camera": None if T is None else T.tolist(),
                "pose_frame": C.FRAME_SLOPE,
                "pose_source": st.source,
                "inlier_ratio": None if math.isnan(st.inlier_ratio) else st.inlier_ratio,
                "layers": list(self.config.layers),
                "alpha": self.config.alpha,
            }
            png.with_suffix(".json").write_text(json.dumps(sidecar, indent=1))
        except OSError as exc:
            self.problem("snapshot", f"{C.SRV_OVERLAY_SNAPSHOT}: {exc}")
            response.success, response.message = False, f"cannot write the snapshot: {exc}"
            return response
        self.count("snapshots")
        response.success, response.message = True, str(png.resolve())
        return response


# status line helper kept importable for tools that annotate plain frames
__all__ = ["OverlayRendererNode", "draw_status_line", "main", "to_rgb8"]


def main(args: list[str] | None = None) -> int:
    return run_node(OverlayRendererNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
