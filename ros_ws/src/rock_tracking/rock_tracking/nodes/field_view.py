"""``field_view``: the live AR screen of the tablet — a local web app served from inside the graph (issue 22).

A thin node around :class:`rock_tracking.view.server.ViewServer` (aiohttp on its own thread and loop; the
rclpy executor never waits for a browser):

- ``rock/overlay/image/compressed`` (sensor_msgs/CompressedImage) is taken **raw** and its JPEG bytes go
  to the page untouched (no decode, no re-encode); each page gets the newest frame, a slow one drops old
  ones.  Every frame carries its stamp and the wall time the camera frame with that stamp was published
  (``camera/camera_info``'s DDS source timestamp), so the page shows the latency camera → display;
- the status panel: ``rock/camera_pose`` (1σ from the covariance), ``rock/camera_pose/status`` (source
  EDGE / VIO / NONE, inlier ratio, time since lock), ``diagnostics`` (the recorder's bag, size and free
  disk; every node's warnings and errors, shown in plain words);
- layer / opacity / guide: set on the overlay renderer through its ``rcl_interfaces/srv/SetParameters``
  service, so any ROS tool can do the same and a recording shows the change;
- record / re-init / snapshot: ``std_srvs`` services of the recorder, tracker and renderer;
- tap to query: the page sends the tap (normalised coordinates) and the stamp of the frame it shows; the
  ray is cast with *that frame's* pose (:class:`rock_tracking.view.query.SiteQuery`); the answer goes to
  the page and to ``rock/view/query`` (geometry_msgs/PointStamped), where the overlay renderer draws it
  anchored in 3-D on every frame with the frame's own pose (it already stamp-matches frames and poses,
  so nothing 3-D is drawn in the page);
- field notes: a tap in note mode stores a marker (:mod:`rock_tracking.view.notes`) in the slope frame,
  published latched on ``rock/view/notes`` (visualization_msgs/MarkerArray) and kept in a file, so a
  restart or a later session of the same site shows it again.

Security: 127.0.0.1 unless the graph's one remote switch is on
(:func:`rock_msgs_py.rosenv.remote_requested`); remote, the server binds ``remote_bind`` and needs a
random token, written to ``<state_dir>/view_token`` (0600) and shown by ``rockar view`` — never logged,
never a parameter, never published.  Parameters: :data:`SCHEMA` (``docs/PARAMETERS.md``).
"""

from __future__ import annotations

import collections
import contextlib
import json
import math
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PointStamped, PoseWithCovarianceStamped
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import CameraInfo, CompressedImage
from std_srvs.srv import SetBool, Trigger
from visualization_msgs.msg import MarkerArray

from rock_geometry.camera import PinholeCamera
from rock_geometry.errors import ConversionError, RockARError
from rock_geometry.threads import set_native_name
from rock_msgs_py import contract as C
from rock_msgs_py import rosenv
from rock_msgs_py.node_base import (
    MEDIUM_SHM_SEGMENT_BYTES,
    RockNode,
    WithMessageInfo,
    release_free_heap,
    run_node,
    to_qos,
)
from rock_msgs_py.paramspec import NodeSchema, param
from rock_msgs_py.pose_msgs import pose_to_matrix, stamp_to_ns
from rock_msgs_py.view_msgs import notes_to_marker_array, point_stamped
from rock_tracking.nodes.inputs import WorkerInbox, inputs_node
from rock_tracking.view.notes import NOTES_FILE, PRESET_TAGS, NoteError, NoteStore
from rock_tracking.view.protocol import LAYER_CHOICES, Control, ControlError, cdr_stamp_ns, cdr_to_compressed
from rock_tracking.view.query import SiteQuery
from rock_tracking.view.server import ServerConfig, ViewServer, new_token

NODE_NAME = "field_view"
#: how many stamps of poses / camera publication times are kept for stamp matching (4 s at 30 Hz)
_KEEP_STAMPS = 120
#: the inputs' thread waits this long for a frame before it takes the other inputs anyway [s]
_INPUT_WAIT_S = 0.1
#: history of the inputs taken with the frames (camera_info, pose, status: 30 Hz each): > _INPUT_WAIT_S of them
_PASSIVE_DEPTH = 10
#: a node's warning stays on screen this long after it appeared or changed [s]
_ERROR_TTL_S = 8.0
LEGEND_UNITS = "susceptibility index"


def state_dir_default() -> Path:
    """Where the token and the view's address go: ``$XDG_RUNTIME_DIR/rockar`` or ``~/.local/state/rockar``."""
    xdg = os.environ.get("XDG_RUNTIME_DIR", "")
    return Path(xdg) / "rockar" if xdg and Path(xdg).is_dir() else Path.home() / ".local" / "state" / "rockar"


def write_private(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` readable by the user only (directory 0700, file 0600, atomic rename)."""
    path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, text.encode())
    finally:
        os.close(fd)
    os.replace(tmp, path)


def _colors(name: str, n: int = 16) -> list[str]:
    from rock_tracking.overlay.palette import colormap_lut

    lut = colormap_lut(name)
    return [_hex(lut[int(round(i * 255 / (n - 1)))]) for i in range(n)]


def calibration_text(values: dict[str, str]) -> str:
    """What the page says about the camera-IMU calibration, from the ``vio_fallback`` diagnostics: its
    ``calibration`` label (file, or "uncalibrated: nominal mounting", and "refined online") and, while the VIO
    refines it online, which quantity is still unobserved and the motion that excites it (issue 24 §3)."""
    from rock_tracking.vio.calibration import describe_online_calibration  # numpy + yaml only

    words = describe_online_calibration(values)
    return values.get("calibration", "") + (f"; {words}" if words else "")


def _hex(rgb: Any) -> str:
    r, g, b = (int(c) for c in rgb)
    return f"#{r:02x}{g:02x}{b:02x}"


@dataclass(frozen=True)
class FieldViewParams:
    """Every ``field_view`` parameter."""

    port: int = param(8470, "TCP port of the view (0 = any free port)", read_only=True, range=(0, 65535))
    remote_bind: str = param(
        "0.0.0.0",
        "interface address the view binds when the graph's remote switch is on (ROCKAR_REMOTE=1 …); otherwise it"
        " binds 127.0.0.1 whatever this says",
        read_only=True,
    )
    state_dir: str = param(
        "", "directory of view.json and the token file ('' = $XDG_RUNTIME_DIR/rockar)", read_only=True
    )
    prepared_dir: str = param("", "`rockar prepare all` output of this site, for tap queries and notes")
    notes_path: str = param("", "field notes file ('' = <prepared_dir>/notes.json)", read_only=True)
    template_path: str = param("", "template.json with the init pose of the guide ('' = <prepared_dir>/template/)")
    overlay_node: str = param("overlay_renderer", "node name of the overlay renderer", read_only=True)
    service_timeout_s: float = param(3.0, "longest wait for a ROS service", unit="s", range=(0.1, 60.0))
    max_clients: int = param(8, "pages connected at once", read_only=True, range=(1, 64))
    max_message_bytes: int = param(
        4096, "largest control message from a page", unit="B", read_only=True, range=(256, 65536)
    )
    camera_timeout_s: float = param(3.0, "no camera frame for this long = 'camera disconnected'", unit="s")
    record_service: str = param(C.SRV_RECORDER_RECORD, "std_srvs/SetBool of the recorder")
    reinit_service: str = param(C.SRV_TRACKER_REINIT, "std_srvs/Trigger of the edge tracker")
    snapshot_service: str = param(C.SRV_OVERLAY_SNAPSHOT, "std_srvs/Trigger of the renderer")


SCHEMA = NodeSchema(
    node="field_view",
    package="rock_tracking",
    summary="Field view: the tablet's AR screen, a local web page (docs/FIELD_VIEW.md).",
    sections=(("parameters", FieldViewParams),),
    module=__name__,
)


class FieldViewNode(RockNode):
    """Thin node: topics -> the page's status and frames; the page's controls -> ROS parameters / services."""

    #: it publishes tap answers and the notes' markers only (at most MAX_NOTES x 2 markers, ~1.6 MB): a 4 MiB
    #: Fast DDS segment instead of the shipped 32 MiB, which Fast DDS keeps resident (measured: 34.7 MB shm)
    SHM_SEGMENT_BYTES = MEDIUM_SHM_SEGMENT_BYTES

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        p = self._params = SCHEMA.build(FieldViewParams, self.declare_schema(SCHEMA))
        port = p.port
        remote_bind = p.remote_bind
        state_dir = p.state_dir
        self.prepared_dir = str(p.prepared_dir)
        notes_path = p.notes_path
        self.template_path = str(p.template_path)
        self.overlay_node = str(p.overlay_node)
        self.service_timeout = float(p.service_timeout_s)
        max_clients = p.max_clients
        max_msg = p.max_message_bytes
        self.frame_timeout = float(p.camera_timeout_s)
        record_srv = p.record_service
        reinit_srv = p.reinit_service
        snap_srv = p.snapshot_service

        self._lock = threading.Lock()
        self._cam_pub: collections.OrderedDict[int, float] = collections.OrderedDict()  # stamp -> pub wall ms
        # stamp -> the pose's publication [wall ms] (DDS source timestamp): the bench splits camera -> overlay at it
        self._pose_pub: collections.OrderedDict[int, float] = collections.OrderedDict()
        self._cam_n = 0  # camera_info messages received (the page compares with the frames it was sent)
        # stamp -> the pose's CDR bytes, replaced by (T_slope_camera, sigma) once deserialised (on use)
        self._poses: collections.OrderedDict[int, bytes | tuple[np.ndarray, float]] = collections.OrderedDict()
        self._camera: PinholeCamera | None = None
        self._camera_key: bytes | None = None  # camera_info's bytes after the stamp: the model is re-read on a change
        self._pose_status_raw: bytes | None = None  # newest rock/camera_pose/status, read at the status rate
        self._last_cam_mono = 0.0
        self._last_frame_mono = 0.0
        self._pose_state: dict[str, Any] = {"source": C.POSE_SOURCE_NONE}
        self._node_errors: dict[str, tuple[float, str]] = {}
        self._recorder: dict[str, Any] | None = None
        #: the VIO's camera-IMU calibration in words (its diagnostics' ``calibration`` and online-refinement keys)
        self._calibration = ""
        self._layer = "planar"
        self._opacity = 0.6
        self._guide_enabled = True
        self._errors_local: dict[str, str] = {}
        self._query: SiteQuery | None = None  # loaded in the background at start-up (a few seconds)
        self._query_error: str | None = None
        self._query_lock = threading.Lock()
        threading.Thread(target=self._load_site_query, name="view_site", daemon=True).start()
        self._T_init: np.ndarray | None = None
        self._load_init_pose()

        self._notes = self._open_notes(str(notes_path))
        latched, reliable = to_qos(C.QOS_LATCHED), to_qos(C.QOS_RELIABLE)
        self.pub_query = self.create_publisher(PointStamped, C.TOPIC_VIEW_QUERY, reliable)
        self.pub_notes = self.create_publisher(MarkerArray, C.TOPIC_VIEW_NOTES, latched)
        self._publish_notes()

        self.param_client = self.create_client(SetParameters, f"{self.overlay_node}/set_parameters")
        self.record_client = self.create_client(SetBool, str(record_srv))
        self.reinit_client = self.create_client(Trigger, str(reinit_srv))
        self.snapshot_client = self.create_client(Trigger, str(snap_srv))

        # the 30 Hz inputs go through no executor: a private node (field_view_inputs, on the topics as this node
        # resolves them) whose thread waits on the overlay's frames only and takes what camera_info, the pose and
        # its status hold (they come before the frame of their stamp) on every wake: one wake-up a frame instead
        # of four executor callbacks (issue 28 §2); the wait ends after _INPUT_WAIT_S without frames, so the
        # status and the "camera disconnected" check go on while the renderer is down
        sensor, passive = to_qos(C.QOS_SENSOR.with_depth(2)), to_qos(C.QOS_SENSOR.with_depth(_PASSIVE_DEPTH))
        inputs = self._inputs = inputs_node(self)
        topic = self.resolve_topic_name
        frames = inputs.create_subscription(
            CompressedImage, topic(C.TOPIC_OVERLAY_COMPRESSED), WithMessageInfo(self.on_overlay), sensor, raw=True
        )
        # camera_info only gives its stamp's publication time unless the camera changes, the status is read at the
        # page's status rate, poses only when used: none is deserialised per frame
        passives = (
            inputs.create_subscription(
                CameraInfo, topic(C.TOPIC_CAMERA_INFO), WithMessageInfo(self.on_camera_info), passive, raw=True
            ),
            inputs.create_subscription(
                PoseWithCovarianceStamped,
                topic(C.TOPIC_CAMERA_POSE),
                WithMessageInfo(self.on_pose_raw),
                to_qos(C.QOS_RELIABLE.with_depth(_PASSIVE_DEPTH)),
                raw=True,
            ),
            inputs.create_subscription(
                DiagnosticArray,
                topic(C.TOPIC_CAMERA_POSE_STATUS),
                self.on_pose_status_raw,
                to_qos(C.QOS_RELIABLE.with_depth(_PASSIVE_DEPTH)),
                raw=True,
            ),
        )
        self._inbox = WorkerInbox(inputs, [frames], passive=passives)
        self._inputs_stop = threading.Event()
        self._inputs_thread = threading.Thread(target=self._take_inputs, name="view_inputs", daemon=True)
        self.create_subscription(DiagnosticArray, C.TOPIC_DIAGNOSTICS, self.on_diagnostics, 10)

        remote = rosenv.remote_requested(os.environ)
        token = new_token() if remote else None
        host = str(remote_bind) if remote else "127.0.0.1"
        cfg = ServerConfig(
            host=host, port=int(port), token=token, max_clients=int(max_clients), max_ws_message_bytes=int(max_msg)
        )
        self.server = ViewServer(cfg, self.on_control, log=self.warn_throttled, on_connect=self._hello)
        bound = self.server.start()
        self._inputs_thread.start()
        self.state_dir = Path(str(state_dir)).expanduser() if state_dir else state_dir_default()
        shown = "127.0.0.1" if host in ("0.0.0.0", "::") and not remote else host
        url = f"http://{shown if host not in ('0.0.0.0', '::') else _primary_address()}:{bound}/"
        self.url = url
        if token is not None:
            write_private(self.state_dir / "view_token", token + "\n")
        else:
            with contextlib.suppress(FileNotFoundError):
                (self.state_dir / "view_token").unlink()
        info = {"url": url, "remote": remote, "pid": os.getpid(), "token_file": str(self.state_dir / "view_token")}
        write_private(self.state_dir / "view.json", json.dumps(info) + "\n")
        how = (
            f"remote on {host}, token in {self.state_dir / 'view_token'} (`rockar view` shows it)"
            if remote
            else "local"
        )
        self.get_logger().info(f"field view at {url} ({how})")
        self.set_status("url", url)
        self.set_status("remote", remote)
        self.create_timer(0.25, self.push_status)
        self.create_timer(1.0, self._server_diagnostics)
        self._push_legend()

    # --- optional cores (issue 22b) --------------------------------------------------------------
    def _load_init_pose(self) -> None:
        path = self.template_path or (
            str(Path(self.prepared_dir).expanduser() / "template" / "template.json") if self.prepared_dir else ""
        )
        if not path:
            return
        p = Path(path).expanduser()
        if not p.is_file():
            self._errors_local["template"] = f"template not found: {p}"
            return
        try:
            from rock_geometry.template import load_template

            self._T_init = np.asarray(load_template(p).T_slope_camera_init, np.float64)
        except (RockARError, OSError, ValueError) as exc:
            self._errors_local["template"] = f"template cannot be read: {p} ({exc})"

    def _open_notes(self, notes_path: str) -> NoteStore:
        """The site's notes (``<prepared_dir>/notes.json`` with the site's origin and CRS), or ``notes_path``."""
        if self.prepared_dir:
            return NoteStore.for_site(Path(self.prepared_dir).expanduser(), notes_path or None)
        return NoteStore(Path(notes_path or state_dir_default() / NOTES_FILE).expanduser())

    def _publish_notes(self) -> None:
        notes = [(n.id, n.point, n.title()) for n in self._notes.notes]
        self.pub_notes.publish(notes_to_marker_array(notes, stamp=self.get_clock().now().to_msg()))
        server = getattr(self, "server", None)
        if server is not None:
            server.publish({"type": "notes", "count": len(notes)})

    def _load_site_query(self) -> None:
        """Load the site model for tap queries (a few seconds: a background thread at start-up)."""
        with self._query_lock:
            if self._query is not None or self._query_error is not None:
                return
            if not self.prepared_dir:
                self._query_error = "tap queries need the prepared site: set the field_view parameter prepared_dir"
                return
            try:
                self._query = SiteQuery.load(Path(self.prepared_dir).expanduser())
            except (RockARError, OSError, ValueError) as exc:
                self._query_error = f"site model not loaded: {exc}"
                self._errors_local["query"] = self._query_error
            # the files' parsed copies are freed now, after run_node's own release (the load runs in the background)
            release_free_heap()

    def _site_query(self) -> SiteQuery:
        self._load_site_query()  # waits for the start-up load when it is still running
        if self._query is None:
            raise ControlError(self._query_error or "site model not loaded")
        return self._query

    # --- inputs (the view_inputs thread; diagnostics: the executor) -----------------------------------
    def _take_inputs(self) -> None:
        """The inputs' thread: one wait for frames, then every callback of what it took (see __init__)."""
        set_native_name()
        while not self._inputs_stop.is_set():
            try:
                self._inbox.take(_INPUT_WAIT_S)
            except Exception as exc:  # the callbacks count bad input themselves; never end the view's frames
                if self._inputs_stop.is_set():
                    return
                self.problem("inputs", f"field view inputs: {type(exc).__name__}: {exc}")
                time.sleep(_INPUT_WAIT_S)

    def on_overlay(self, data: bytes, info: dict[str, Any]) -> None:
        self.count("frames_in")
        try:
            view = cdr_to_compressed(data, topic=C.TOPIC_OVERLAY_COMPRESSED)
        except ConversionError as exc:
            self.problem("bad_frame", str(exc))
            return
        if "jpeg" not in view.format.lower() and "jpg" not in view.format.lower():
            self.problem("bad_frame", f"{C.TOPIC_OVERLAY_COMPRESSED}: format {view.format!r} is not JPEG; not shown")
            return
        self._last_frame_mono = time.monotonic()
        # seq: frames received (the page sees which it missed); ovl_pub_ms: the renderer's publication, rx_ms: this
        # callback [wall ms] (the bench splits the view's latency at it: DDS + executor | server + WebSocket + page)
        meta: dict[str, Any] = {
            "stamp_ns": str(view.stamp_ns),
            "seq": self.counter("frames_in"),
            "rx_ms": time.time_ns() / 1e6,
        }
        src = int(info.get("source_timestamp") or 0)
        if src > 0:
            meta["ovl_pub_ms"] = src / 1e6
        pub = self._cam_pub.get(view.stamp_ns)
        if pub is not None:
            meta["cam_pub_ms"] = pub
        pose_pub = self._pose_pub.get(view.stamp_ns)
        if pose_pub is not None:
            meta["pose_pub_ms"] = pose_pub
        meta["cam_n"] = self._cam_n
        self.server.publish_frame(meta, view.data)

    def on_camera_info(self, data: bytes, info: dict[str, Any]) -> None:
        try:
            stamp = cdr_stamp_ns(data, topic=C.TOPIC_CAMERA_INFO)
        except ConversionError as exc:
            self.problem("bad_camera_info", str(exc))
            return
        src = int(info.get("source_timestamp") or 0)
        self._cam_n += 1
        self._cam_pub[stamp] = (src if src > 0 else time.time_ns()) / 1e6
        while len(self._cam_pub) > _KEEP_STAMPS:
            self._cam_pub.popitem(last=False)
        self._last_cam_mono = time.monotonic()
        key = bytes(data[12:])  # frame_id, size, distortion, K, R, P, binning, ROI: the same bytes = the same camera
        if key != self._camera_key:
            try:
                msg = deserialize_message(data, CameraInfo)
                cam = PinholeCamera.from_camera_info(msg)
            except (RockARError, ValueError) as exc:
                self.problem("bad_camera_info", f"{C.TOPIC_CAMERA_INFO}: {exc}")
                return
            except Exception as exc:  # rclpy's deserialiser raises its own types for malformed bytes
                self.problem("bad_camera_info", f"{C.TOPIC_CAMERA_INFO}: not a sensor_msgs/CameraInfo ({exc})")
                return
            with self._lock:
                self._camera, self._camera_key = cam, key
            # the first tap with this camera must not pay numba's kernel load: run one query now, off the executor
            threading.Thread(target=self._warm_query, args=(cam,), name="view_warm", daemon=True).start()

    def _warm_query(self, cam: PinholeCamera) -> None:
        try:
            self._site_query().warm_up(cam)  # waits for the site's background load
        except ControlError:
            return  # no site model: a tap says why
        except (RockARError, ValueError) as exc:
            self.warn_throttled(f"field view: the tap query's warm-up failed ({exc}); the first tap may be slow")

    def on_pose(self, msg: PoseWithCovarianceStamped) -> None:
        """A deserialised pose (tools and tests; the node takes them raw: :meth:`on_pose_raw`)."""
        got = self._pose_of(msg)
        if got is None:
            return
        with self._lock:
            self._poses[stamp_to_ns(msg.header.stamp)] = got
            while len(self._poses) > _KEEP_STAMPS:
                self._poses.popitem(last=False)
        self._pose_state["sigma_m"] = got[1] if math.isfinite(got[1]) else None

    def on_pose_raw(self, data: bytes, info: dict[str, Any] | None = None) -> None:
        """A serialized pose is kept by its stamp as it is: only the poses used (the newest at the status rate,
        a tapped frame's) are deserialised, not 30 a second.  ``info``'s DDS source timestamp is the pose's
        publication time, passed on with the frame of that stamp (the bench's camera -> pose -> overlay split)."""
        try:
            stamp = cdr_stamp_ns(data, topic=C.TOPIC_CAMERA_POSE)
        except ConversionError as exc:
            self.problem("bad_pose", str(exc))
            return
        src = int((info or {}).get("source_timestamp") or 0)
        with self._lock:
            self._poses[stamp] = data
            while len(self._poses) > _KEEP_STAMPS:
                self._poses.popitem(last=False)
            if src > 0:
                self._pose_pub[stamp] = src / 1e6
                while len(self._pose_pub) > _KEEP_STAMPS:
                    self._pose_pub.popitem(last=False)

    def _pose_of(self, msg: PoseWithCovarianceStamped) -> tuple[np.ndarray, float] | None:
        """(T_slope_camera, 1σ position [m]) of a pose, None (counted, logged) when it is unusable."""
        if msg.header.frame_id not in (C.FRAME_SLOPE, ""):
            self.problem("wrong_frame_id", f"{C.TOPIC_CAMERA_POSE}: frame {msg.header.frame_id!r}, expected 'slope'")
            return None
        try:
            T = pose_to_matrix(msg.pose.pose)
        except (RockARError, ValueError) as exc:
            self.problem("nan_pose", f"{C.TOPIC_CAMERA_POSE}: {exc}")
            return None
        cov = np.asarray(msg.pose.covariance, np.float64).reshape(6, 6)
        var = np.diag(cov)[:3]
        sigma = float(math.sqrt(var.sum())) if np.all(np.isfinite(var)) and np.all(var >= 0) else math.nan
        return T, sigma

    def _parsed_pose(self, stamp: int) -> tuple[np.ndarray, float] | None:
        """The pose of ``stamp`` deserialised (once: the result replaces the bytes), None if absent / unusable."""
        with self._lock:
            entry = self._poses.get(stamp)
        if entry is None or not isinstance(entry, bytes):
            return entry
        try:
            got = self._pose_of(deserialize_message(entry, PoseWithCovarianceStamped))
        except Exception as exc:  # rclpy's deserialiser raises its own types for malformed bytes
            self.problem("bad_pose", f"{C.TOPIC_CAMERA_POSE}: not a PoseWithCovarianceStamped ({exc})")
            got = None
        with self._lock:
            if stamp in self._poses:
                if got is None:
                    del self._poses[stamp]  # never used again, as if it had not come
                else:
                    self._poses[stamp] = got  # same place in the order
        return got

    def _newest_pose(self) -> tuple[np.ndarray, float] | None:
        """The newest usable pose (unusable ones met on the way are dropped)."""
        while True:
            with self._lock:
                stamp = next(reversed(self._poses), None) if self._poses else None
            if stamp is None:
                return None
            got = self._parsed_pose(stamp)
            if got is not None:
                return got

    def on_pose_status_raw(self, data: bytes) -> None:
        self._pose_status_raw = data  # read by push_status (4 Hz): the newest wins

    def _read_pose_status(self) -> None:
        data, self._pose_status_raw = self._pose_status_raw, None
        if data is None:
            return
        try:
            msg = deserialize_message(data, DiagnosticArray)
        except Exception as exc:  # rclpy's deserialiser raises its own types for malformed bytes
            self.problem("bad_pose_status", f"{C.TOPIC_CAMERA_POSE_STATUS}: not a DiagnosticArray ({exc})")
            return
        self.on_pose_status(msg)

    def on_pose_status(self, msg: DiagnosticArray) -> None:
        if not msg.status:
            return
        kv = {k.key: k.value for k in msg.status[0].values}

        def num(key: str) -> float | None:
            try:
                v = float(kv[key])
            except (KeyError, ValueError):
                return None
            return v if math.isfinite(v) else None

        self._pose_state.update(
            source=kv.get("source", C.POSE_SOURCE_NONE).upper(),
            inlier_ratio=num("inlier_ratio"),
            since_lock_s=num("since_lock_s"),
            status_stamp_ns=str(stamp_to_ns(msg.header.stamp)),
        )

    def on_diagnostics(self, msg: DiagnosticArray) -> None:
        now = time.monotonic()
        for st in msg.status:
            name = st.name.lstrip("/")
            if name.endswith(NODE_NAME):
                continue
            values = {k.key: k.value for k in st.values}
            if "recording" in values or name.endswith("recorder"):
                self._recorder = {"node": name, **values}
            if "calibration" in values and name.endswith("vio_fallback"):
                self._calibration = calibration_text(values)
            # a node's diagnostics keep the last problem's message (RockNode.problem): show it while it is new
            # (it appeared or changed within _ERROR_TTL_S), an ERROR as long as the node reports it
            text = f"{name}: {st.message}"
            if st.level >= DiagnosticStatus.WARN and st.message and st.message != "ok":
                seen = self._node_errors.get(name)
                if seen is None or seen[1] != text or st.level >= DiagnosticStatus.ERROR:
                    self._node_errors[name] = (now, text)
            else:
                self._node_errors.pop(name, None)

    # --- outputs to the page ----------------------------------------------------------------------
    def _hello(self) -> list[dict[str, Any]]:
        return [
            {"type": "hello", "note_tags": list(PRESET_TAGS), "layers": list(LAYER_CHOICES)},
            {"type": "notes", "count": len(self._notes.notes)},
            self._legend(),
        ]

    def _legend(self) -> dict[str, Any]:
        from rock_tracking.overlay.palette import LAYER_TITLES, joint_set_colors

        if self._layer == "none":
            return {"type": "legend", "title": "No layer", "colors": []}
        if self._layer == "joint_sets":
            n = self._n_sets()
            cols = [_hex(c) for c in joint_set_colors(max(n, 1))]
            return {
                "type": "legend",
                "title": "Joint sets",
                "colors": cols,
                "min_label": "J1",
                "max_label": f"J{len(cols)}",
                "units": "set",
            }
        return {
            "type": "legend",
            "title": LAYER_TITLES.get(self._layer, self._layer).capitalize(),
            "colors": _colors("turbo"),
            "min_label": "0",
            "max_label": "1",
            "units": LEGEND_UNITS,
        }

    def _n_sets(self) -> int:
        if not self.prepared_dir:
            return 0
        try:
            js = json.loads((Path(self.prepared_dir).expanduser() / "discontinuities" / "joint_sets.json").read_text())
            return len(js.get("joint_sets", []))
        except (OSError, ValueError):
            return 0

    def _push_legend(self) -> None:
        self.server.publish(self._legend())

    def _errors(self) -> list[str]:
        now = time.monotonic()
        out = list(self._errors_local.values())
        out += [text for t, text in self._node_errors.values() if now - t <= _ERROR_TTL_S]
        if self._last_cam_mono and now - self._last_cam_mono > self.frame_timeout:
            out.append(f"camera disconnected: no {C.TOPIC_CAMERA_INFO} for {now - self._last_cam_mono:.0f} s")
        if self._last_frame_mono and now - self._last_frame_mono > self.frame_timeout:
            out.append(f"no AR frames from the overlay renderer for {now - self._last_frame_mono:.0f} s")
        return out

    def _recorder_text(self) -> dict[str, Any] | None:
        r = self._recorder
        if r is None:
            return None
        recording = str(r.get("recording", "")).lower() == "true"
        bag = Path(str(r.get("bag", "") or r.get("output", ""))).name
        text = ("recording " + bag) if recording else ("not recording" + (f" (last bag {bag})" if bag else ""))
        parts = [text]
        with contextlib.suppress(KeyError, ValueError):
            parts.append(f"{int(r['bag_size_bytes']) / 1e6:.1f} MB")
        with contextlib.suppress(KeyError, ValueError):
            parts.append(f"{int(r['free_disk_bytes']) / 1e9:.1f} GB free")
        return {"recording": recording, "text": ", ".join(parts)}

    def guide_hint(self) -> str:
        if self._pose_state.get("source") == C.POSE_SOURCE_EDGE or self._T_init is None:
            return ""
        latest = self._newest_pose()
        if latest is None:
            return "Go to the start pose shown by the ghost edges."
        from rock_tracking.view.guide import guide_hint

        return str(guide_hint(latest[0], self._T_init))

    def push_status(self) -> None:
        self._read_pose_status()
        newest = self._newest_pose()
        if newest is not None:
            self._pose_state["sigma_m"] = newest[1] if math.isfinite(newest[1]) else None
        st = dict(self._pose_state)
        st.update(
            type="status",
            layer=self._layer,
            opacity=self._opacity,
            guide_enabled=self._guide_enabled,
            guide_hint=self.guide_hint(),
            errors=self._errors(),
            recorder=self._recorder_text(),
            calibration=self._calibration,
        )
        self.server.publish(st)

    def _server_diagnostics(self) -> None:
        s = self.server.stats
        for key in ("clients", "frames_sent", "frames_dropped", "controls", "bad_controls", "forbidden"):
            self.set_status(f"view_{key}", getattr(s, key))

    # --- controls from the page (server thread pool; never the executor) ---------------------------
    def on_control(self, ctl: Control) -> dict[str, Any]:
        f = ctl.fields
        if ctl.type == "set_layer":
            layers = [] if f["layer"] == "none" else [f["layer"]]
            self._set_params({"layers": layers})
            self._layer = f["layer"]
            self._push_legend()
            return {"layer": self._layer}
        if ctl.type == "set_opacity":
            self._set_params({"alpha": float(f["value"])})
            self._opacity = float(f["value"])
            return {"value": self._opacity}
        if ctl.type == "set_guide":
            self._set_params({"guide.enabled": bool(f["on"])})
            self._guide_enabled = bool(f["on"])
            return {"on": self._guide_enabled}
        if ctl.type == "query":
            res = self._query_at(f)
            return {"result": res.to_dict() if res is not None else None}
        if ctl.type == "note_add":
            return self._note_add(f)
        if ctl.type == "note_remove":
            if not self._notes.remove(f["note_id"]):
                raise ControlError(f"no note {f['note_id']!r}")
            self._publish_notes()
            return {"note_id": f["note_id"]}
        if ctl.type == "record":
            resp = self._call(self.record_client, SetBool.Request(data=bool(f["on"])), "the recorder")
            if not resp.success:
                raise ControlError(f"the recorder refused: {resp.message}")
            return {"on": bool(f["on"]), "message": resp.message}
        if ctl.type in ("reinit", "snapshot"):
            client = self.reinit_client if ctl.type == "reinit" else self.snapshot_client
            who = "the edge tracker" if ctl.type == "reinit" else "the overlay renderer"
            resp = self._call(client, Trigger.Request(), who)
            if not resp.success:
                raise ControlError(f"{who} refused: {resp.message}")
            return {"message": resp.message}
        raise ControlError(f"{ctl.type} is not handled by this node")

    def _call(self, client: Any, request: Any, who: str) -> Any:
        """Call a ROS service from a server thread and wait (bounded) for its answer."""
        if not client.service_is_ready() and not client.wait_for_service(timeout_sec=min(1.0, self.service_timeout)):
            raise ControlError(f"{who} does not answer: service {client.srv_name} is not available")
        done = threading.Event()
        fut = client.call_async(request)
        fut.add_done_callback(lambda _f: done.set())
        if not done.wait(self.service_timeout):
            fut.cancel()
            raise ControlError(f"{who} did not answer within {self.service_timeout:.0f} s ({client.srv_name})")
        if fut.exception() is not None:
            raise ControlError(f"{who} failed: {fut.exception()}")
        return fut.result()

    def _set_params(self, values: dict[str, Any]) -> None:
        req = SetParameters.Request()
        for name, value in values.items():
            pv = ParameterValue()
            if isinstance(value, bool):
                pv.type, pv.bool_value = ParameterType.PARAMETER_BOOL, value
            elif isinstance(value, float):
                pv.type, pv.double_value = ParameterType.PARAMETER_DOUBLE, value
            elif isinstance(value, list):
                pv.type, pv.string_array_value = ParameterType.PARAMETER_STRING_ARRAY, [str(v) for v in value]
            else:
                pv.type, pv.string_value = ParameterType.PARAMETER_STRING, str(value)
            req.parameters.append(ParameterMsg(name=name, value=pv))
        resp = self._call(self.param_client, req, "the overlay renderer")
        for name, r in zip(values, resp.results, strict=False):
            if not r.successful:
                raise ControlError(f"the overlay renderer refused {name}: {r.reason}")

    def _pose_for(self, stamp_ns: int) -> tuple[np.ndarray, bool]:
        got = self._parsed_pose(stamp_ns)
        if got is not None:
            return got[0], True
        newest = self._newest_pose()
        if newest is not None:
            return newest[0], False
        raise ControlError("no camera pose yet: the tracker is not locked (line up the guide edges first)")

    def _query_at(self, f: dict[str, Any]) -> Any:
        sq = self._site_query()
        with self._lock:
            cam = self._camera
        if cam is None:
            raise ControlError(f"no {C.TOPIC_CAMERA_INFO} received yet: the camera size is unknown")
        T, exact = self._pose_for(int(f["stamp_ns"]))
        if not exact:
            self.count("query_pose_not_matched")
        u_px, v_px = f["u"] * cam.width - 0.5, f["v"] * cam.height - 0.5
        res = sq.query(T, cam, u_px, v_px)
        if res is not None:  # the renderer anchors it on the rock, drawn on each frame with that frame's pose
            self.pub_query.publish(point_stamped(res.point, int(f["stamp_ns"])))
        self.count("queries")
        return res

    def _note_add(self, f: dict[str, Any]) -> dict[str, Any]:
        res = self._query_at(f)
        if res is None:
            raise ControlError("the tap hit no part of the site model: no note placed")
        try:
            note = self._notes.add(res.point, text=f["text"], tag=f["tag"] or None)
        except NoteError as exc:
            raise ControlError(str(exc)) from None
        self._publish_notes()
        return {"note_id": note.id, "count": len(self._notes.notes), "label": note.title()}

    def destroy_node(self) -> None:
        stop = getattr(self, "_inputs_stop", None)
        if stop is not None:
            stop.set()
            self._inbox.wake()  # out of its wait at once
            if self._inputs_thread.is_alive():
                self._inputs_thread.join(timeout=2.0)
            self._inputs.destroy_node()
        server = getattr(self, "server", None)
        if server is not None:
            server.stop()
        super().destroy_node()


def _primary_address() -> str:
    """The address other machines reach this one at (for the printed URL when bound to all interfaces)."""
    import socket

    try:
        return socket.gethostbyname(socket.gethostname())
    except OSError:
        return "127.0.0.1"


def main(args: list[str] | None = None) -> int:
    return run_node(FieldViewNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
