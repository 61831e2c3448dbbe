"""``edge_tracker``: model-based edge tracking of the rock target (paper §2.3; issue 7).

Subscribes (relative names, remappable; rock_msgs_py.contract):

- ``camera/image_raw`` (sensor_msgs/Image, mono8 / rgb8 / bgr8 / mono16, sensor QoS)
- ``camera/camera_info`` (sensor_msgs/CameraInfo; the intrinsics the tracker uses)
- ``rock/vio/predicted_pose`` (PoseWithCovarianceStamped, T_slope_camera): re-acquisition prior

Publishes:

- ``rock/edge/pose`` (PoseWithCovarianceStamped, frame ``slope``, T_slope_camera, stamped with
  the image stamp) — only while the state is TRACKING
- ``rock/edge/status`` (DiagnosticArray, every processed frame: state, inlier ratio, sites, iterations, ms;
  and for every frame dropped unprocessed, state ``SKIPPED``, sent when the worker takes the next frame,
  so the VIO does not wait for a result that will not come)
- ``rock/edge/debug_image`` (Image bgr8, at most ``debug_rate_hz``; sites coloured by state + guide view)

Service ``rock/tracker/reinit`` (``std_srvs/Trigger``, :data:`rock_msgs_py.contract.SRV_TRACKER_REINIT`): the
tracker goes back to WAITING_FOR_INIT at the template's predefined pose (the geologist lines the edges up
again); the response's ``message`` says the state it left.

Frames are handed to one worker thread through a bounded queue. Live (``queue_frames: 0``,
the default) it holds one frame: a frame that arrives while the previous is still being
tracked replaces the waiting one (``frames_dropped``). For replay, ``queue_frames: N`` keeps up
to N frames and tracks every one in order, so the same bag gives the same poses whatever the
machine's timing (the oldest is dropped, and counted, only if N are waiting); with
``reliable_input`` the camera subscription is reliable too, so a busy moment loses no frame
between the player and the node. Nothing queues without bound.  All maths is in :mod:`rock_tracking.tracker`.
Parameters: :data:`SCHEMA` (``docs/PARAMETERS.md``; defaults in ``config/edge_tracker.yaml``, generated): the
node's own and every field of :class:`~rock_tracking.tracker.TrackerConfig` (its experiments as ``experimental.*``).
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import CameraInfo, Image
from std_srvs.srv import Trigger

from rock_geometry.camera import PinholeCamera, numpy_only
from rock_geometry.errors import ConversionError, RockARError
from rock_msgs_py import contract as C
from rock_msgs_py.contract import TrackerState
from rock_msgs_py.image import array_to_image, image_to_array
from rock_msgs_py.node_base import RockNode, WorkerThread, run_node, to_qos
from rock_msgs_py.paramspec import NodeSchema, param, specs_of
from rock_msgs_py.pose_cdr import StatusCdr, diagnostic_array_cdr, pose_cov_stamped_cdr, pose_cov_stamped_from_cdr
from rock_msgs_py.pose_msgs import stamp_to_ns
from rock_tracking.tracker import EdgeTracker, TrackerConfig, load_tracker_model

_OK, _WARN = ord(DiagnosticStatus.OK), ord(DiagnosticStatus.WARN)  # rosidl's byte constants as the CDR's octet
_LEVEL = {
    TrackerState.TRACKING: _OK,
    TrackerState.WAITING_FOR_INIT: _WARN,
    TrackerState.LOST: _WARN,
}


@dataclass(frozen=True)
class EdgeTrackerParams:
    """The ``edge_tracker`` node's own parameters (the tracker's are :class:`TrackerConfig`)."""

    template_path: str = param("", "template.json (or its directory) to track", read_only=True)
    debug_image: bool = param(True, "publish rock/edge/debug_image")
    debug_rate_hz: float = param(5.0, "max rate of the debug image", unit="Hz", range=(0.1, 60.0))
    queue_frames: int = param(
        0,
        "frames kept while the worker is busy: 0 = only the newest (live); N = track every frame in order (replay)",
        range=(0, 1000),
        read_only=True,
    )
    reliable_input: bool = param(
        False,
        "subscribe to the camera reliable (depth max(queue_frames, 10)): with queue_frames, a replay tracks every"
        " frame even when the machine is busy; needs a reliable publisher (rockar play's default,"
        " camera_imu_ingest), a best-effort camera driver would not match",
        read_only=True,
    )
    prediction_max_age_s: float = param(
        0.5, "ignore predicted poses older than this vs the image stamp", unit="s", range=(0.0, 10.0)
    )


SCHEMA = NodeSchema(
    node="edge_tracker",
    package="rock_tracking",
    summary="Model-based edge tracker: the camera pose from the template's edges (paper section 2.3).",
    sections=(("node", EdgeTrackerParams), ("tracker", TrackerConfig)),
    module=__name__,
)
#: ROS name -> TrackerConfig field of the runtime-changeable tracker parameters
_CORE_FIELDS = {s.name: s.field for s in specs_of(TrackerConfig)}


class EdgeTrackerNode(RockNode):
    """Thin wrapper: parameters -> TrackerConfig, messages -> arrays, TrackResult -> messages."""

    SHM_SEGMENT_BYTES = 8 * 2**20  # its largest message is the debug image (2.7 MB at 1280x720, at most debug_rate_hz)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("edge_tracker", **kwargs)
        numpy_only()  # the camera maths on numpy even for the template sketch: this process never loads numba
        values = self.declare_schema(SCHEMA)
        node = SCHEMA.build(EdgeTrackerParams, values)
        self.template_path = node.template_path
        self.debug_image = node.debug_image
        self.debug_rate_hz = node.debug_rate_hz
        self.queue_frames = node.queue_frames
        self.reliable_input = node.reliable_input
        self.prediction_max_age_s = node.prediction_max_age_s
        core = SCHEMA.section_values(TrackerConfig, values)
        self.config = TrackerConfig.from_dict(core, source="edge_tracker parameters")
        if not self.template_path:
            raise RockARError("edge_tracker: parameter template_path is empty; set it to a template.json")
        self.model = load_tracker_model(self.template_path)
        self.tracker: EdgeTracker | None = None
        self._camera_key: tuple[Any, ...] | None = None
        self._camera_cdr: bytes | None = None  # the camera_info bytes the tracker's camera was made from
        self._predicted: tuple[int, np.ndarray] | None = None
        self._worker = WorkerThread(self._work, "tracker_worker")
        self._track_lock = threading.Lock()
        self._lock = self._worker.cond
        self._queue: deque[Image] = deque()
        self._skipped: list[Any] = []  # headers of frames dropped unprocessed, until the worker reports them
        self._last_debug = 0.0
        self._last_state: TrackerState | None = None
        if hasattr(self, "add_post_set_parameters_callback"):
            self.add_post_set_parameters_callback(self._on_params_changed)
        sensor = to_qos(C.QOS_SENSOR)
        self.pub_pose = self.create_publisher(PoseWithCovarianceStamped, C.TOPIC_EDGE_POSE, to_qos(C.QOS_RELIABLE))
        self.pub_status = self.create_publisher(DiagnosticArray, C.TOPIC_EDGE_STATUS, to_qos(C.QOS_RELIABLE))
        self.pub_debug = self.create_publisher(Image, C.TOPIC_EDGE_DEBUG, sensor)
        self._image_topic = self.resolve_topic_name(C.TOPIC_IMAGE)  # after remapping (camera/image_mono in replay)
        self.create_service(Trigger, C.SRV_TRACKER_REINIT, self._on_reinit)
        self._worker.start()
        self.set_status("state", "NO_CAMERA_INFO")
        self.set_status("template", f"{self.model.kind} ({self.model.n_edges} edges) {self.template_path}")
        # the warm-up runs while the node spins (its diagnostics show it alive at once, e.g. after a restart);
        # the inputs are subscribed after it: a matched subscription means the node is ready for frames
        self._warm_done = self.warm_up_then(self._warm_up, self._subscribe_inputs)

    def _subscribe_inputs(self) -> None:
        """camera_info, the predicted pose and the camera frames (after the warm-up)."""
        sensor = to_qos(C.QOS_SENSOR)
        camera = to_qos(C.QOS_STREAM.with_depth(max(self.queue_frames, 10))) if self.reliable_input else sensor
        # both raw (CDR bytes): the same camera_info comes with every frame and is converted only when it
        # changes, the predicted pose is read without building its message (issue 28 §2: the wrapper's CPU)
        self.create_subscription(CameraInfo, C.TOPIC_CAMERA_INFO, self._on_info_cdr, camera, raw=True)
        self.create_subscription(
            PoseWithCovarianceStamped, C.TOPIC_PREDICTED_POSE, self._on_predicted, to_qos(C.QOS_RELIABLE), raw=True
        )
        self.create_image_subscription(C.TOPIC_IMAGE, self._on_image, camera)  # zero-copy pixels

    def _warm_up(self) -> None:
        """Track a few sketches of the template at its initial pose before subscribing: the whole tracking path
        (edge search, IRLS, the occlusion cache's first ray casts) runs once here instead of on the first camera
        frame.  (Its kernels are C since issue 28 §2: nothing compiles any more; the node never loads numba.)"""
        t0 = time.perf_counter()
        try:
            probe = EdgeTracker(self.model, None, self.config)
            sketch = _template_sketch(self.model, probe.camera)
            for i in range(4):
                probe.process(sketch, i)
            sketch.setflags(write=False)  # the camera frames come as read-only zero-copy views
            probe.process(sketch, 4)
        except Exception as exc:  # a warm-up failure only costs speed on the first frames
            self.get_logger().warning(f"warm-up skipped: {exc!r}")
            return
        self.set_status("warm_up_ms", round((time.perf_counter() - t0) * 1e3, 1))

    # --- callbacks (cheap: no maths here) ---------------------------------------------------------
    def _on_params_changed(self, params: list[Any]) -> None:
        changed = {_CORE_FIELDS[p.name]: p.value for p in params if p.name in _CORE_FIELDS}
        if changed:
            try:
                cfg = dataclasses.replace(self.config, **changed)
            except RockARError as exc:  # e.g. init_inlier_ratio < tracking_inlier_ratio: keep the old config
                self.problem("bad_parameter", f"parameter change {changed} rejected: {exc}")
                return
            self.config = cfg
            if self.tracker is not None:
                self.tracker.config = cfg

    def _on_info_cdr(self, data: bytes) -> None:
        """Serialized camera_info: the same bytes as last time but for the header's stamp (every frame has its
        own) change nothing, and no message is built for them."""
        if same_but_stamp(data, self._camera_cdr):
            return
        try:
            msg = deserialize_message(data, CameraInfo)
        except Exception as exc:  # rclpy raises a bare error for bytes that are no CameraInfo
            self.problem("bad_camera_info", f"{C.TOPIC_CAMERA_INFO}: cannot deserialize {len(data)} B: {exc}")
            return
        if self._on_info(msg):
            self._camera_cdr = data

    def _on_info(self, msg: CameraInfo) -> bool:
        """A camera_info message; True when the tracker has its camera (unchanged or set from it)."""
        key = (msg.width, msg.height, tuple(msg.k), tuple(msg.d))
        if key == self._camera_key:
            return True
        try:
            cam = PinholeCamera.from_camera_info(msg)
        except RockARError as exc:
            self.problem("bad_camera_info", f"{C.TOPIC_CAMERA_INFO}: {exc}")
            return False
        with self._lock:
            if self.tracker is None:
                self.tracker = EdgeTracker(self.model, cam, self.config)
            else:
                self.tracker.set_camera(cam)
            self._camera_key = key
        self.set_status("camera", f"{cam.width}x{cam.height} fx={cam.fx:.1f}")
        return True

    def _on_reinit(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """``rock/tracker/reinit``: back to WAITING_FOR_INIT, between two frames (after the one being tracked)."""
        self.count("reinit")
        with self._track_lock, self._lock:
            tracker = self.tracker
            if tracker is None:
                response.success = True
                response.message = f"waiting for init already (no {C.TOPIC_CAMERA_INFO} yet)"
                return response
            before = tracker.state.value
            tracker.reset()
            self._predicted = None  # a prediction from before the re-init must not seed the search
        self.set_status("state", TrackerState.WAITING_FOR_INIT.value)
        self.get_logger().info(f"re-initialisation requested ({C.SRV_TRACKER_REINIT}): {before} -> WAITING_FOR_INIT")
        response.success = True
        response.message = f"edge tracker back to WAITING_FOR_INIT (was {before})"
        return response

    def _on_predicted(self, data: bytes) -> None:
        try:
            stamp_ns, _frame, T, _cov = pose_cov_stamped_from_cdr(data)
        except (RockARError, ValueError) as exc:
            self.problem("bad_predicted_pose", f"{C.TOPIC_PREDICTED_POSE}: {exc}")
            return
        self._predicted = (stamp_ns, T)

    def _on_image(self, msg: Image) -> None:
        self.count("frames_in")
        with self._lock:
            if self.queue_frames == 0 and self._queue:
                self._skipped.extend(m.header for m in self._queue)
                self._queue.clear()
                self.count("frames_dropped")  # the worker is busy: keep only the newest frame
            elif self.queue_frames and len(self._queue) >= self.queue_frames:
                self._skipped.append(self._queue.popleft().header)
                self.count("frames_dropped")
            self._queue.append(msg)
            self._lock.notify()

    def _publish_skipped(self, headers: list[Any]) -> None:
        """Status ``SKIPPED`` for frames dropped unprocessed (from the worker thread, like every status)."""
        for h in headers:
            st = StatusCdr(
                _WARN,
                f"{self.get_fully_qualified_name()}/tracking",
                "frame dropped: the tracker was busy",
                h.frame_id,
                (("state", C.EDGE_STATE_SKIPPED),),
            )
            self.pub_status.publish(diagnostic_array_cdr(stamp_to_ns(h.stamp), [st]))

    # --- worker -------------------------------------------------------------------------------------
    def _work(self) -> None:
        while True:
            with self._lock:
                while not self._queue and not self._worker.stop_requested:
                    self._lock.wait(timeout=0.5)
                if self._worker.stop_requested:
                    return
                tracker = self.tracker
                if tracker is None and self.queue_frames:
                    # replay: frames wait for the calibration instead of being skipped (same input, same poses)
                    self._lock.wait(timeout=0.05)
                    continue
                msg = self._queue.popleft()
                skipped, self._skipped = self._skipped, []
            if skipped:
                self._publish_skipped(skipped)
            if tracker is None:
                self.problem("no_camera_info", f"no {C.TOPIC_CAMERA_INFO} yet: frame skipped")
                continue
            self.handle_frame(tracker, msg)

    def handle_frame(self, tracker: EdgeTracker, msg: Image) -> None:
        """One camera frame through the tracker; whatever it holds is counted (``bad_image``,
        ``tracker_error``), never raised: the worker lives on."""
        try:
            with self._track_lock:  # a re-init (service thread) waits for the frame being tracked
                self._track(tracker, msg)
        except RockARError as exc:
            self.problem("bad_image", f"{self._image_topic}: {exc}")
        except Exception as exc:  # keep the node alive; the reason is logged and counted
            self.problem("tracker_error", f"edge tracker failed on a frame: {exc!r}")

    def _track(self, tracker: EdgeTracker, msg: Image) -> None:
        img = image_to_array(msg, topic=self._image_topic)
        if img.size == 0:
            raise ConversionError(f"{self._image_topic}: empty image {msg.width}x{msg.height}: no pixels to track")
        if msg.encoding.lower().startswith("bgr"):
            img = img[:, :, 2::-1] if img.ndim == 3 else img
        stamp = stamp_to_ns(msg.header.stamp)
        pred = None
        if self._predicted is not None and abs(stamp - self._predicted[0]) <= self.prediction_max_age_s * 1e9:
            pred = self._predicted[1]
        res = tracker.process(img, stamp, pred)
        self.count("frames_tracked" if res.state == TrackerState.TRACKING else "frames_not_tracking")
        # pose and status straight to their CDR bytes (the same bytes rclpy would serialize the messages to)
        if res.state == TrackerState.TRACKING:
            cov = np.nan_to_num(res.covariance, nan=1e6)
            self.pub_pose.publish(pose_cov_stamped_cdr(res.T_slope_camera, cov, stamp, C.FRAME_SLOPE))
        kv = {
            "state": res.state.value,
            "inlier_ratio": f"{res.inlier_ratio:.4f}",
            "sites": res.n_sites,
            "sites_ok": res.n_ok,
            "iterations": res.iterations,
            "ms": f"{res.ms:.2f}",
            "residual_px": f"{res.residual_px:.3f}",
            **{f"sites_{k}": v for k, v in res.counts.items()},
        }
        st = StatusCdr(
            _LEVEL[res.state],
            f"{self.get_fully_qualified_name()}/tracking",
            res.reason or res.state.value,
            msg.header.frame_id,
            [(k, str(v)) for k, v in kv.items()],
        )
        self.pub_status.publish(diagnostic_array_cdr(stamp, [st]))
        self.set_status("state", res.state.value)
        self.set_status("inlier_ratio", f"{res.inlier_ratio:.3f}")
        self.set_status("ms", f"{res.ms:.1f}")
        if res.state != self._last_state:
            self.get_logger().info(f"state {res.state.value}: {res.reason or 'start'}")
            self._last_state = res.state
        now = time.monotonic()
        if (
            self.debug_image
            and now - self._last_debug >= 1.0 / self.debug_rate_hz
            and self.pub_debug.get_subscription_count() > 0  # drawing and sending 1 MB only for a viewer
        ):
            self._last_debug = now
            self.pub_debug.publish(
                array_to_image(tracker.draw_debug(img, res), "bgr8", msg.header.stamp, msg.header.frame_id)
            )

    def destroy_node(self) -> None:
        self._worker.stop()
        super().destroy_node()


def same_but_stamp(data: bytes, last: bytes | None) -> bool:
    """Whether two serialized messages that start with a ``std_msgs/Header`` are equal but for its stamp (the
    8 bytes after the 4-byte encapsulation header: sec, nanosec)."""
    return last is not None and len(data) == len(last) and data[:4] == last[:4] and data[12:] == last[12:]


def _template_sketch(model: Any, camera: PinholeCamera) -> np.ndarray:
    """A grey frame with the template's edges drawn dark at its predefined initial pose (warm-up input)."""
    import cv2

    img = np.full((camera.height, camera.width), 150, np.uint8)
    T_cs = np.linalg.inv(model.T_slope_camera_init)
    seg = np.asarray(model.segments, np.float64).reshape(-1, 3)
    uv = camera.project(seg @ T_cs[:3, :3].T + T_cs[:3, 3]).reshape(-1, 2, 2)
    for a, b in uv:
        if np.all(np.isfinite(a)) and np.all(np.isfinite(b)):
            cv2.line(img, (int(a[0]), int(a[1])), (int(b[0]), int(b[1])), 40, 3, cv2.LINE_AA)
    return cv2.GaussianBlur(img, (5, 5), 1.0)


def main(args: list[str] | None = None) -> int:
    return run_node(EdgeTrackerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
