"""``vio_fallback``: VIO fallback and pose arbiter (paper §2.3 fig. 9; issue 8).

Subscribes (relative names; rock_msgs_py.contract):

- ``camera/image_raw`` (sensor_msgs/Image), ``camera/camera_info`` (intrinsics), sensor QoS
- ``imu/data_raw`` (sensor_msgs/Imu, IMU frame, 200 Hz), IMU QoS
- ``rock/edge/pose`` (PoseWithCovarianceStamped, T_slope_camera) and ``rock/edge/status``
  (DiagnosticArray with ``state``) from the edge tracker

Publishes:

- ``rock/camera_pose`` (PoseWithCovarianceStamped, ``slope``, stamped with the image): the
  authoritative pose, every frame that has one (also while NONE, with its covariance: the
  status says it is not trustworthy)
- ``rock/camera_pose/status`` (DiagnosticArray): ``source`` EDGE / VIO / NONE,
  ``inlier_ratio`` (the edge tracker's, for this frame; NaN when it sent none),
  ``time_since_edge_s`` (= ``since_lock_s``), ``jump_m`` / ``jump_deg`` of the last re-lock,
  ``flags`` (IMU_DROPOUT, FRAME_DROP, DARK, LOW_TEXTURE, FAST_MOTION, NO_PNP, ...), 1-σ, ms
- ``rock/vio/odom`` (nav_msgs/Odometry, ``odom`` → ``camera_optical``): continuous, never jumps
- ``rock/vio/predicted_pose`` (PoseWithCovarianceStamped): while the source is VIO, the
  IMU-propagated pose of each new frame, published *before* waiting for the tracker so it can
  re-acquire from it (hand-back); nothing while NONE, so the tracker falls back to its own
  re-initialisation

No input goes through the executor (issue 28, ``docs/bench/vio_profile.md``): the subscriptions belong to a
private node (``vio_fallback_inputs``, in no executor) and a worker thread receives them itself: it waits on
the frames, camera_info and the edge tracker's results with a wait set (:class:`WorkerInbox`) and puts each
frame into a one-slot mailbox (newest wins, ``frames_dropped``); the IMU (200 Hz) it takes once per frame
(and every 0.1 s without frames), parsed in one go (:mod:`rock_msgs_py.imu_cdr`). Poses, odometry and status
are published as CDR bytes (:mod:`rock_msgs_py.pose_cdr`).  For each frame the worker
waits up to ``edge_wait_s``
for the edge tracker's status of the same stamp (else the edge is treated as not tracking
for this frame).  In EDGE mode (edge TRACKING and its pose passes the consistency gate) the pose,
its status and the odometry are published as soon as the edge observation is known, *before* the
KLT front end runs on the frame (:meth:`VioFallback.begin`; the front end and the landmarks follow
in :meth:`VioFallback.finish`): the overlay, which waits for the pose, does not wait for the KLT.
That status reports the last complete frame's ``features`` / ``landmarks_in_view``
(``frontend=after_publish``) and lacks the front end's DARK / LOW_TEXTURE flags of this frame
(they are still counted); its ``pose_ms`` and ``vio_ms`` are the core time until the pose was known.
In VIO / NONE mode the visual update needs the frame's features: everything is published after it.
While the lock holds, the front end runs on at most ``edge_frontend_max_hz`` frames per second (the
others: ``frontend=skipped``, counted in ``frontend_skipped``); the frame after a VIO / NONE one always
gets it.
All maths is in :mod:`rock_tracking.vio`; parameters: :data:`SCHEMA` (``docs/PARAMETERS.md``; defaults in
``config/vio_fallback.yaml``, generated): every :class:`~rock_tracking.vio.VioConfig` field, plus
``calibration_file`` (the tablet's camera–IMU calibration, :mod:`rock_tracking.vio.calibration`; empty = the
nominal mounting ``T_camera_imu`` with no time offset: a start-up warning and ``calibration=uncalibrated: ...``
in every status), ``site_mesh_path`` (the site mesh in the ``slope`` frame, e.g. the prepared ``site.obj``; empty =
triangulated landmarks only) and ``site_ground`` / ``site_ground_z`` (add the flat ground at that height, slope frame):
with a mesh, features are ray cast into absolute landmarks (:mod:`rock_tracking.vio.geometry`).
"""

from __future__ import annotations

import queue
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import CameraInfo, Image, Imu

from rock_geometry.camera import PinholeCamera
from rock_geometry.errors import ConfigError, ConversionError, RockARError
from rock_geometry.threads import set_native_name
from rock_msgs_py import contract as C
from rock_msgs_py.image import cdr_to_image, image_to_array
from rock_msgs_py.imu_cdr import imu_from_cdr
from rock_msgs_py.node_base import SMALL_SHM_SEGMENT_BYTES, RockNode, WorkerThread, run_node, set_thread_nice, to_qos
from rock_msgs_py.paramspec import GROUP_CALIBRATION, NodeSchema, param
from rock_msgs_py.pose_cdr import StatusCdr, diagnostic_array_cdr, odometry_cdr, pose_cov_stamped_cdr
from rock_msgs_py.pose_msgs import (
    pose_cov_stamped_to_matrix,
    stamp_to_ns,
)
from rock_tracking.nodes.inputs import WorkerInbox, inputs_node
from rock_tracking.vio import EdgeObservation, FallbackOutput, VioConfig, VioFallback
from rock_tracking.vio.blas import pin_blas_threads
from rock_tracking.vio.calibration import describe_mounting, load_calibration
from rock_tracking.vio.estimator import FrameStats
from rock_tracking.vio.geometry import SiteGeometry
from rock_tracking.vio.imu import MAX_ACCEL_M_S2, MAX_GYRO_RAD_S
from rock_tracking.vio.pipeline import EDGE_FRONTEND_MAX_HZ, FrontEndRate
from rock_tracking.vio.sync import ClockJump, ClockJumpPolicy, EdgeResultSync, EdgeResultWaiter

#: IMU samples kept for the core at most (20 s at 200 Hz; the oldest go first)
IMU_PENDING_MAX = 4000
#: the IMU subscription the worker takes from once per frame (and every IDLE_WAIT_S without frames): the
#: contract's IMU QoS with 2 s of history at 200 Hz, so a slow frame loses no sample
IMU_TAKE_QOS = C.QosSpec(C.QOS_IMU.reliability, C.QOS_IMU.durability, 400)
#: the worker's wait for a frame before it takes the IMU anyway [s]
IDLE_WAIT_S = 0.1
#: this many frames in a row failing in the core (not one bad image: a broken state) restart the VIO
FAILED_FRAMES_RESTART = 3

_WARN = ord(DiagnosticStatus.WARN)
_LEVEL = {
    C.POSE_SOURCE_EDGE: ord(DiagnosticStatus.OK),
    C.POSE_SOURCE_VIO: _WARN,
    C.POSE_SOURCE_NONE: ord(DiagnosticStatus.ERROR),
}


def grey_for_core(img: np.ndarray) -> np.ndarray:
    """An 8-bit RGB / RGBA frame as grey, as the tracker's ``to_gray`` makes it (OpenCV's BT.601); anything
    else as it is.  The VIO core then never imports the tracker package for the conversion, whose kernels load
    numba and LLVM (~150 MB of RSS in this process, issue 28 §2)."""
    if img.ndim == 3 and img.shape[2] in (3, 4) and img.dtype == np.uint8:
        import cv2

        return cv2.cvtColor(np.ascontiguousarray(img[:, :, :3]), cv2.COLOR_RGB2GRAY)
    return img


@dataclass(frozen=True)
class VioNodeParams:
    """The ``vio_fallback`` node's own parameters (the VIO's are :class:`VioConfig`)."""

    edge_wait_s: float = param(0.08, "wait this long for the edge status of a frame", unit="s", range=(0.0, 1.0))
    frontend_nice: int = param(
        5,
        "in EDGE mode the front end (KLT, ray casts) runs after the pose is out, in a thread this much nicer"
        " (0 = in the worker itself): the tracker and the renderer get the CPU first",
        range=(0, 19),
        read_only=True,
    )
    edge_frontend_max_hz: float = param(
        EDGE_FRONTEND_MAX_HZ,
        "while the edge tracker holds the lock (EDGE mode), run the front end (KLT, landmarks) on at most this many"
        " frames per second; the other frames get their pose only and the features track across them"
        " (0 = every frame)",
        unit="Hz",
        range=(0.0, 1000.0),
        read_only=True,
    )
    opencv_threads: int = param(
        1,
        "OpenCV worker threads in this process (its KLT is parallel over the features); 1: on a 2-core tablet a"
        " pool of 2 costs about 25 % more CPU for the same tracks (measured, docs/bench/vio_profile.md), and the"
        " front end runs after the pose is out; 0 = OpenCV's default (all cores)",
        range=(0, 64),
        read_only=True,
    )
    calibration_file: str = param(
        "",
        "camera-IMU calibration file (rockar calibrate camera-imu; pkg:// allowed): overrides T_camera_imu,"
        " camera_time_offset_s and the IMU noise densities; '' = none (nominal mounting T_camera_imu, offset"
        " camera_time_offset_s)",
        read_only=True,
        group=GROUP_CALIBRATION,
    )
    site_mesh_path: str = param("", "site mesh (slope frame) for ray-cast landmarks; '' = none", read_only=True)
    site_ground: bool = param(
        False,
        "add the flat ground z = site_ground_z to the mesh (synthetic sites, whose mesh ends at the foot of the cliff)",
        read_only=True,
    )
    site_ground_z: float = param(
        0.0, "height of the flat ground in the slope frame", unit="m", range=(-1000.0, 1000.0), read_only=True
    )


SCHEMA = NodeSchema(
    node="vio_fallback",
    package="rock_tracking",
    summary="VIO fallback and pose arbiter: the camera pose when the edge tracker has none.",
    sections=(("node", VioNodeParams), ("VIO and arbiter", VioConfig)),
    module=__name__,
)


def _info_key(msg: CameraInfo) -> tuple[Any, ...]:
    """What makes a camera_info a new camera for the VIO (a new core): size, intrinsics, distortion."""
    return (msg.width, msg.height, tuple(msg.k), tuple(msg.d))


def _finite_cov(cov: np.ndarray) -> np.ndarray:
    """A covariance to publish: NaN / inf as 1e6 (unknown), and the array itself when all finite (most frames)."""
    if np.isfinite(cov).all():
        return cov
    out: np.ndarray = np.nan_to_num(cov, nan=1e6, posinf=1e6)
    return out


def _no_callback(_msg: Any) -> None:
    """The IMU subscription's callback: never called (its node is in no executor; the worker takes)."""


class VioFallbackNode(RockNode):
    """Thin wrapper: parameters -> VioConfig, messages -> arrays, FallbackOutput -> messages."""

    SHM_SEGMENT_BYTES = SMALL_SHM_SEGMENT_BYTES  # publishes poses, odometry and status only

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("vio_fallback", **kwargs)
        values = self.declare_schema(SCHEMA)
        node = SCHEMA.build(VioNodeParams, values)
        self.edge_wait_s = node.edge_wait_s
        self.frontend_nice = node.frontend_nice
        self.edge_frontend_max_hz = node.edge_frontend_max_hz
        if node.opencv_threads > 0:
            import cv2  # the VIO core's own dependency (KLT, PnP)

            cv2.setNumThreads(int(node.opencv_threads))
        self._front_rate = FrontEndRate(self.edge_frontend_max_hz)  # EDGE mode: the front end at <= this rate
        vio = SCHEMA.section_values(VioConfig, values)
        vio["T_camera_imu"] = [float(v) for v in vio["T_camera_imu"]]
        self.config = VioConfig.from_dict(vio, source="vio_fallback parameters")
        calib_file = node.calibration_file
        if calib_file:
            # a ConfigError names the file, the key and the fix
            self.config = self.config.with_calibration(load_calibration(calib_file))
        self._calibration = self.config.calibration_label + (f" ({calib_file})" if calib_file else "")
        if self.config.online_calibration:
            c = self.config
            wide = f" from wide priors ({c.online_rotation_sigma_deg:g} deg, {c.online_time_offset_sigma_s * 1e3:g} ms)"
            self._calibration += ", refined online" + ("" if c.calibrated else wide)
        if not self.config.calibrated:
            self.get_logger().warning(
                f"no camera-IMU calibration: running on the nominal mounting "
                f"{describe_mounting(self.config.T_camera_imu)} with a time offset of "
                f"{self.config.camera_time_offset_s * 1e3:.1f} ms; run rockar calibrate camera-imu and set "
                "calibration_file (docs/CALIBRATION.md)"
            )
        self.set_status("calibration", self._calibration)
        mesh_path, ground, ground_z = node.site_mesh_path, node.site_ground, node.site_ground_z
        self.geometry: SiteGeometry | None = None
        self._mesh = (str(mesh_path), ground_z if ground else None) if mesh_path else None
        if mesh_path and not Path(str(mesh_path)).expanduser().is_file():  # at start-up: the node exits 2
            raise ConfigError(
                f"site_mesh_path {mesh_path}: no such file; give the site's mesh (e.g. site.obj) or leave it empty"
            )
        self.core: VioFallback | None = None
        self._camera_key: tuple[Any, ...] | None = None
        self._info_body: bytes | None = None  # camera_info bytes after the stamp, of the camera in use
        self._worker = WorkerThread(self._work, "vio_worker")
        self._lock = self._worker.cond
        self._mailbox: Image | None = None
        # the IMU (200 Hz) does not go through the executor: the worker takes the serialized messages from a
        # subscription of a private node (no callback, no rclpy message per sample) once per frame and parses
        # them in one go (rock_msgs_py.imu_cdr); then the samples not fed to the core yet (stamps [ns], gyro,
        # accel; at most IMU_PENDING_MAX)
        self._inputs_node: Node | None = None  # the private node of the inputs (_subscribe_inputs)
        self._inbox: WorkerInbox | None = None
        self._imu_sub: Any = None
        self._imu_taken_at = 0.0  # time.monotonic() of the last _take_imu
        self._imu_t = np.zeros(0, np.int64)
        self._imu_g = np.zeros((0, 3))
        self._imu_a = np.zeros((0, 3))
        self._behind: deque[Image] = deque(maxlen=3)  # frames pushed out of the mailbox: pose only
        self._clock_jumps = ClockJumpPolicy()  # image stamps going back: the VIO starts over
        self._failed_frames = 0  # frames in a row the core failed on (FAILED_FRAMES_RESTART restarts it)
        self._edges = EdgeResultWaiter(EdgeResultSync(), self._lock)  # the tracker's pose + status per frame
        self._last_stats = FrameStats()  # front-end counts of the last complete frame (for early statuses)
        # the EDGE-mode front end of frame N runs in its own (lower-priority) thread; frame N + 1 starts
        # only once it is done (the core is sequential), so results are those of the single-thread order
        self._front_jobs: queue.Queue[tuple[VioFallback, np.ndarray, int] | None] = queue.Queue()
        self._front_idle = threading.Event()
        self._front_idle.set()
        self._front: threading.Thread | None = None
        if self.frontend_nice > 0:
            self._front = threading.Thread(target=self._front_work, name="vio_frontend", daemon=True)
            self._front.start()
        reliable = to_qos(C.QOS_RELIABLE)
        self.pub_pose = self.create_publisher(PoseWithCovarianceStamped, C.TOPIC_CAMERA_POSE, reliable)
        self.pub_status = self.create_publisher(DiagnosticArray, C.TOPIC_CAMERA_POSE_STATUS, reliable)
        self.pub_odom = self.create_publisher(Odometry, C.TOPIC_VIO_ODOM, reliable)
        self.pub_pred = self.create_publisher(PoseWithCovarianceStamped, C.TOPIC_PREDICTED_POSE, reliable)
        self._image_topic = self.resolve_topic_name(C.TOPIC_IMAGE)  # after remapping (camera/image_mono in replay)
        self._imu_topic = self.resolve_topic_name(C.TOPIC_IMU)
        self._status_name = f"{self.get_fully_qualified_name()}/pose"
        self._worker.start()
        self.set_status("source", C.POSE_SOURCE_NONE)
        self.set_status("state", "NO_CAMERA_INFO")
        # the warm-up runs while the node spins (its diagnostics show it alive at once, e.g. after a restart);
        # the inputs are subscribed after it: a matched subscription means the node is ready for frames
        self._warm_done = self.warm_up_then(self._load_and_warm_up, self._subscribe_inputs)

    def _load_and_warm_up(self) -> None:
        """The site mesh (Open3D's import and the ray-casting scene take seconds), then :meth:`_warm_up`."""
        if self._mesh is not None:
            path, ground_z = self._mesh
            try:
                self.geometry = SiteGeometry.from_file(path, ground_z)
                self.set_status("site_mesh", f"{self.geometry.n_faces} faces {path}")
            except (RockARError, RuntimeError, ValueError) as exc:  # unreadable: the VIO runs without ray casting
                self.problem("site_mesh", f"site_mesh_path {path}: {exc}; running without ray casting", period=1e9)
        self._warm_up()

    def _subscribe_inputs(self) -> None:
        """camera_info, the IMU, the edge tracker's pose and status, and the camera frames (after the warm-up).

        None of them goes through the executor: they belong to a private node (``vio_fallback_inputs``, in no
        executor, no parameter services, no rosout) on the topics as this node resolves them (remappings
        hold). The worker waits on the frames, camera_info and the edge results with a wait set
        (:class:`WorkerInbox`, the callbacks run in the worker) and takes the IMU once per frame."""
        reliable, sensor = to_qos(C.QOS_RELIABLE), to_qos(C.QOS_SENSOR)
        inputs = inputs_node(self)
        topic = self.resolve_topic_name
        # in the order the worker handles what one wait found ready: the camera before its frames (camera_info
        # does not wake the worker: taken on every wake), the edge status before the pose (a TRACKING status
        # waits for its pose), the frames last
        info = inputs.create_subscription(CameraInfo, topic(C.TOPIC_CAMERA_INFO), self._on_info_raw, sensor, raw=True)
        subs = [
            inputs.create_subscription(DiagnosticArray, topic(C.TOPIC_EDGE_STATUS), self._on_edge_status, reliable),
            inputs.create_subscription(
                PoseWithCovarianceStamped, topic(C.TOPIC_EDGE_POSE), self._on_edge_pose, reliable
            ),
            inputs.create_subscription(Image, self._image_topic, self._on_image_raw, sensor, raw=True),
        ]
        self._imu_sub = inputs.create_subscription(Imu, self._imu_topic, _no_callback, to_qos(IMU_TAKE_QOS), raw=True)
        with self._lock:
            self._inputs_node = inputs
            self._inbox = WorkerInbox(inputs, subs, passive=(info,))
            self._lock.notify_all()

    def _warm_up(self) -> None:
        """A few synthetic frames through the whole core (KLT, landmarks, PnP, filter, ray casting): lazy
        initialisation in OpenCV and Embree (hundreds of ms) is paid here, not on the first real frames.  The VIO
        loads no numba: its kernels (``vio/kernels.py``) and its few hundred points of camera maths are numpy."""
        t0 = time.perf_counter()
        try:
            import cv2

            cam = PinholeCamera(160, 120, np.array([[130.0, 0.0, 79.5], [0.0, 130.0, 59.5], [0.0, 0.0, 1.0]]))
            core = VioFallback(cam, self.config, self.geometry)
            rng = np.random.default_rng(0)
            texture = cv2.GaussianBlur((rng.random((120, 200)) * 255).astype(np.uint8), (5, 5), 1.5)
            T, accel = np.eye(4), np.array([0.0, 0.0, 9.81])
            for k in range(6):
                stamp = 1_000_000_000 + k * 33_333_333
                for j in range(6, 0, -1):
                    core.add_imu(stamp - j * 5_000_000, np.zeros(3), accel)
                edge = EdgeObservation(C.TrackerState.LOST)
                if k < 3:
                    edge = EdgeObservation(C.TrackerState.TRACKING, T, np.eye(6) * 1e-6)
                core.process(np.ascontiguousarray(texture[:, k : k + 160]), stamp, edge)
        except Exception as exc:  # a warm-up failure only costs speed on the first frames
            self.get_logger().warning(f"warm-up skipped: {exc!r}")
            return
        self.set_status("warm_up_ms", round((time.perf_counter() - t0) * 1e3, 1))

    # --- callbacks (cheap) ------------------------------------------------------------------------
    def _on_info_raw(self, data: bytes) -> None:
        """camera_info (30 Hz) as bytes: the same bytes after the stamp as the last message are the same
        camera (nothing to convert); other bytes go through :meth:`_on_info`."""
        body = data[12:]  # after the encapsulation header and header.stamp: frame_id, size, intrinsics, ...
        if body == self._info_body:
            return
        try:
            msg = deserialize_message(data, CameraInfo)
        except Exception as exc:  # rclpy raises plain exceptions for bytes that are no CameraInfo
            self.problem("bad_camera_info", f"{C.TOPIC_CAMERA_INFO}: not a sensor_msgs/CameraInfo ({exc})")
            return
        self._on_info(msg)
        if self._camera_key is not None and self._camera_key == _info_key(msg):
            self._info_body = body

    def _on_info(self, msg: CameraInfo) -> None:
        key = _info_key(msg)
        if key == self._camera_key:
            return
        try:
            cam = PinholeCamera.from_camera_info(msg)
        except RockARError as exc:
            self.problem("bad_camera_info", f"{C.TOPIC_CAMERA_INFO}: {exc}")
            return
        with self._lock:
            self.core = VioFallback(
                cam, self.config, self.geometry
            )  # new intrinsics: start over (re-anchors at the next lock)
            self._camera_key = key
        self.set_status("camera", f"{cam.width}x{cam.height} fx={cam.fx:.1f}")

    def _take_imu(self) -> None:
        """The IMU messages received since the last call, parsed (:func:`~rock_msgs_py.imu_cdr.imu_from_cdr`)
        and checked, onto the samples waiting for the core; bad ones are counted (``bad_imu``) and dropped."""
        sub = self._imu_sub
        self._imu_taken_at = time.monotonic()
        if sub is None:
            return
        raw: list[bytes] = []
        with sub.handle:
            while len(raw) < IMU_PENDING_MAX:
                taken = sub.handle.take_message(sub.msg_type, True)  # (bytes, message info) or None
                if taken is None:
                    break
                raw.append(taken[0])
        if not raw:
            return
        imu = imu_from_cdr(raw, self._imu_topic)
        for why in imu.errors:
            self.problem("bad_imu", why)
        t, g, a = imu.stamps_ns, imu.gyro, imu.accel
        finite = np.asarray(np.isfinite(g).all(axis=1) & np.isfinite(a).all(axis=1), dtype=bool)
        possible = np.asarray(
            (np.abs(g) <= MAX_GYRO_RAD_S).all(axis=1) & (np.abs(a) <= MAX_ACCEL_M_S2).all(axis=1), dtype=bool
        )
        if not possible.all():  # rare: one message per bad sample, as it arrived
            for i in np.flatnonzero(~possible):
                if not finite[i]:
                    self.problem("bad_imu", f"{self._imu_topic}: non-finite sample dropped (gyro {g[i]}, accel {a[i]})")
                else:
                    self.problem(
                        "bad_imu",
                        f"{self._imu_topic}: impossible sample dropped (gyro {g[i]} rad/s, accel {a[i]} m/s²; limits "
                        f"{MAX_GYRO_RAD_S:g} rad/s, {MAX_ACCEL_M_S2:g} m/s²): a corrupt message or a wrong unit",
                    )
            t, g, a = t[possible], g[possible], a[possible]
        keep = IMU_PENDING_MAX
        self._imu_t = np.concatenate([self._imu_t, t])[-keep:]
        self._imu_g = np.concatenate([self._imu_g, g])[-keep:]
        self._imu_a = np.concatenate([self._imu_a, a])[-keep:]

    def _on_edge_pose(self, msg: PoseWithCovarianceStamped) -> None:
        try:
            T, cov = pose_cov_stamped_to_matrix(msg)
        except RockARError as exc:
            self.problem("bad_edge_pose", f"{C.TOPIC_EDGE_POSE}: {exc}; ignored")
            return
        self._edges.add_pose(stamp_to_ns(msg.header.stamp), T, cov)

    def _on_edge_status(self, msg: DiagnosticArray) -> None:
        state = None
        inliers = float("nan")
        for st in msg.status:
            for kv in st.values:
                if kv.key == "state":
                    state = kv.value
                elif kv.key == "inlier_ratio":
                    try:
                        inliers = float(kv.value)
                    except ValueError:
                        why = f"{C.TOPIC_EDGE_STATUS}: inlier_ratio {kv.value!r} is not a number; shown as unknown"
                        self.problem("bad_edge_status", why)
        if state is None:
            self.problem("bad_edge_status", f"{C.TOPIC_EDGE_STATUS}: no 'state' key; ignored")
            return
        self._edges.add_status(stamp_to_ns(msg.header.stamp), state, inliers)

    def _on_image_raw(self, data: bytes) -> None:
        """A camera frame as bytes: its pixels a zero-copy view of them (:func:`rock_msgs_py.image.cdr_to_image`)."""
        try:
            view = cdr_to_image(data, topic=self._image_topic)
        except ConversionError as exc:
            self.problem("bad_image", str(exc))
            return
        self._on_image(view)

    def _on_image(self, msg: Image) -> None:
        self.count("frames_in")
        with self._lock:
            if self._mailbox is not None:
                # the worker is behind: the older frame gets its pose only (EDGE mode), no front end
                if len(self._behind) == self._behind.maxlen:
                    self.count("frames_dropped")
                self._behind.append(self._mailbox)
            self._mailbox = msg
            self._lock.notify_all()

    # --- worker -------------------------------------------------------------------------------------
    def _work(self) -> None:
        while True:
            inbox = self._inbox
            if inbox is not None:
                with self._lock:
                    idle = self._mailbox is None and not self._worker.stop_requested
                if idle:  # the callbacks (camera_info, edge results, frames) run here, in the worker
                    self._take_inputs(IDLE_WAIT_S)
            with self._lock:
                if self._mailbox is None and not self._worker.stop_requested and self._inbox is None:
                    self._lock.wait(timeout=IDLE_WAIT_S)  # before the inputs are subscribed (warm-up)
                if self._worker.stop_requested:
                    return
                msg, self._mailbox = self._mailbox, None
                behind = list(self._behind)
                self._behind.clear()
                core = self.core
            if msg is None:
                # no frame (camera_info or an edge result woke the worker, or IDLE_WAIT_S passed): take the IMU
                # anyway once IDLE_WAIT_S has passed without (its history is bounded), not on every message
                if time.monotonic() - self._imu_taken_at >= IDLE_WAIT_S:
                    self._take_imu()
                continue
            if core is None:
                self.problem("no_camera_info", f"no {C.TOPIC_CAMERA_INFO} yet: frame skipped")
                continue
            self.handle_frame(core, msg, behind)

    def _take_inputs(self, timeout_s: float) -> int:
        """:meth:`WorkerInbox.take` for the worker: an rcl error is counted (``vio_error``) and the worker lives on;
        once the context is shut down (or the node is being destroyed) the worker ends."""
        inbox = self._inbox
        if inbox is None:
            return 0
        try:
            return inbox.take(timeout_s)
        except Exception as exc:  # e.g. the context shut down under the wait
            if self._worker.stop_requested or not self.context.ok():
                with self._lock:
                    self._worker.stop_requested = True
                return 0
            self.problem("vio_error", f"taking the inputs failed: {exc!r}", period=1.0)
            time.sleep(min(max(timeout_s, 0.0), IDLE_WAIT_S))
            return 0

    def handle_frame(self, core: VioFallback, msg: Image, behind: list[Image] | tuple[()] = ()) -> None:
        """One camera frame (and the older ones the worker fell behind on) through the VIO core; whatever
        the frame holds is counted (``bad_image``, ``vio_error``), never raised: the worker lives on."""
        stamp = stamp_to_ns(msg.header.stamp)
        self._front_idle.wait()  # the previous frame's front end first
        jump = self._clock_jumps.frame(stamp)
        if jump is not None:
            core = self._restart_after_clock_jump(core, jump)
        try:
            for old in behind:
                if stamp_to_ns(old.header.stamp) < stamp:
                    self._pose_only(core, old)
            self._frame(core, msg)
            self._failed_frames = 0
            return
        except RockARError as exc:
            self.problem("bad_image", f"{self._image_topic}: {exc}")
            why = str(exc)
        except Exception as exc:  # keep the node alive; counted and logged
            self.problem("vio_error", f"VIO failed on a frame: {exc!r}")
            why = repr(exc)
        self._failed_frames += 1
        if self._failed_frames >= FAILED_FRAMES_RESTART:
            # a state no frame gets through any more (e.g. NaN left in the filter): start over, as after a
            # clock jump; the next edge lock anchors the new core
            self.problem(
                "vio_restarts",
                f"{FAILED_FRAMES_RESTART} frames in a row failed (last: {why}); VIO restarted",
                period=1.0,
            )
            self._failed_frames = 0
            with self._lock:
                self.core = VioFallback(core.camera, self.config, self.geometry)

    def _restart_after_clock_jump(self, core: VioFallback, jump: ClockJump) -> VioFallback:
        """The stamps went back (:class:`~rock_tracking.vio.sync.ClockJumpPolicy`): the filter, the IMU buffer
        and the edge results belong to the old timeline. Start over; the next edge lock anchors the new one."""
        why = f"{self._image_topic}: stamps went back {jump.back_s:.1f} s; VIO restarted"
        self.problem("clock_jumps", why, period=1.0)
        self._front_rate.reset()
        with self._lock:
            self.core = VioFallback((self.core or core).camera, self.config, self.geometry)
            # keep what belongs to the new timeline: edge results for frames around this one, IMU up to it
            self._edges.keep_window(jump.keep_from_ns, jump.keep_to_ns)
            self._take_imu()
            keep = (self._imu_t >= jump.keep_from_ns) & (self._imu_t <= jump.keep_to_ns)
            self._imu_t, self._imu_g, self._imu_a = self._imu_t[keep], self._imu_g[keep], self._imu_a[keep]
            return self.core

    def _edge_observation(self, stamp: int) -> EdgeObservation | None:
        """The edge tracker's result for the frame stamped ``stamp``, waiting up to edge_wait_s while the
        tracker has not reached this frame yet; None if it never came."""
        take = self._take_inputs if self._inbox is not None else None  # the worker receives the results itself
        found = self._edges.wait(stamp, float(self.edge_wait_s), lambda: self._worker.stop_requested, take)
        if found.status_missing:
            self.count("edge_status_missing")
        if found.skipped:
            self.count("edge_frames_skipped")  # the tracker dropped it unprocessed: not tracked, no waiting
        return found.observation

    def _feed_imu(self, core: VioFallback, upto_ns: int | None = None) -> None:
        """Queued IMU samples into the core, in the order they came (all, or those before the first one
        stamped after ``upto_ns``)."""
        self._take_imu()
        t = self._imu_t
        n = len(t)
        if upto_ns is not None:
            later = np.flatnonzero(t > upto_ns)
            n = int(later[0]) if len(later) else n
        if n == 0:
            return
        rejected = core.add_imu_many(t[:n], self._imu_g[:n], self._imu_a[:n])
        if rejected:
            self.count("imu_rejected", rejected)
        self._imu_t, self._imu_g, self._imu_a = t[n:], self._imu_g[n:], self._imu_a[n:]

    def _pose_only(self, core: VioFallback, msg: Image) -> None:
        """A frame the worker fell behind on: its EDGE-mode pose without the front end, or dropped."""
        stamp = stamp_to_ns(msg.header.stamp)
        self._feed_imu(core, stamp)
        edge = self._edge_observation(stamp)
        out = core.pose_only(stamp, edge)
        if out is None:
            self.count("frames_dropped")
            return
        self.count("frames_pose_only")
        self._publish(core, out, msg, edge)

    def _frame(self, core: VioFallback, msg: Image) -> None:
        stamp = stamp_to_ns(msg.header.stamp)
        self._feed_imu(core)
        pred = core.predict(stamp)
        if pred is not None and core.arbiter.source == C.POSE_SOURCE_VIO:
            self.pub_pred.publish(pose_cov_stamped_cdr(pred[0], pred[1], stamp, C.FRAME_SLOPE))
        img = image_to_array(msg, topic=self._image_topic)
        if img.size == 0:
            raise ConversionError(f"{self._image_topic}: empty image {msg.width}x{msg.height}: no pixels to track")
        if msg.encoding.lower().startswith("bgr") and img.ndim == 3:
            img = img[:, :, 2::-1]
        img = grey_for_core(img)
        edge = self._edge_observation(stamp)
        was_edge = core.arbiter.source == C.POSE_SOURCE_EDGE
        early = core.begin(stamp, edge)
        if early is None:  # VIO / NONE: the visual update on this frame's features comes first
            self._front_rate.ran(stamp)
            self._publish(core, core.finish(img), msg, edge)
            return
        # EDGE mode: the pose does not depend on this frame's KLT: publish it now (the overlay waits for
        # it), then run the front end for the landmarks, unless it ran less than 1 / edge_frontend_max_hz
        # ago (not on a re-lock: the frame after a VIO / NONE one always gets it)
        if self._front_rate.skip(stamp, was_edge):
            core.skip_front_end()
            self.count("frontend_skipped")
            self._publish(core, early, msg, edge, frontend="skipped")
            return
        self._front_rate.ran(stamp)
        self._publish(core, early, msg, edge)
        n_flags = len(early.pose.flags)
        if self._front is not None:
            self._front_idle.clear()
            self._front_jobs.put((core, img, n_flags))
        else:
            self._finish(core, img, n_flags)

    def _finish(self, core: VioFallback, img: np.ndarray, n_flags: int) -> None:
        """The EDGE-mode rest of a frame after its pose went out: front end and landmark bookkeeping."""
        out = core.finish(img)
        self._last_stats = out.stats
        for f in out.pose.flags[n_flags:]:  # front-end flags (DARK, LOW_TEXTURE) found after publishing
            self.count(f"flag_{f.lower()}")
        self.set_status("vio_ms", f"{out.ms:.1f}")

    def _front_work(self) -> None:
        set_native_name()
        why = set_thread_nice(self.frontend_nice)
        if why is not None:
            self.get_logger().warning(
                f"frontend_nice {self.frontend_nice} not applied ({why}); running at normal priority"
            )
        while True:
            job = self._front_jobs.get()
            if job is None:
                return
            try:
                self._finish(*job)
            except RockARError as exc:
                self.problem("bad_image", f"{self._image_topic}: {exc}")
            except Exception as exc:  # keep the node alive; counted and logged
                self.problem("vio_error", f"VIO front end failed on a frame: {exc!r}")
            finally:
                self._front_idle.set()

    def _publish(
        self,
        core: VioFallback,
        out: FallbackOutput,
        msg: Image,
        edge: EdgeObservation | None,
        frontend: str | None = None,
    ) -> None:
        """The frame's pose, odometry and status; ``edge`` is the tracker's result for it (its inlier ratio)."""
        p = out.pose
        stamp = stamp_to_ns(msg.header.stamp)
        # the early EDGE-mode output has no front-end counts yet: report the last complete frame's
        stats = out.stats if out.frontend_done else self._last_stats
        if out.frontend_done:
            self._last_stats = out.stats
        if p.source != C.POSE_SOURCE_NONE or out.odom is not None:
            cov = _finite_cov(p.covariance)
            self.pub_pose.publish(pose_cov_stamped_cdr(p.T_slope_camera, cov, stamp, C.FRAME_SLOPE))
        if out.odom is not None:
            ocov = _finite_cov(out.odom_covariance)
            self.pub_odom.publish(odometry_cdr(out.odom, stamp, C.FRAME_ODOM, C.FRAME_CAMERA, ocov))
        sp = float(np.sqrt(max(np.max(np.diag(p.covariance)[:3]), 0.0)))
        sr = float(np.rad2deg(np.sqrt(max(np.max(np.diag(p.covariance)[3:]), 0.0))))
        arb = core.arbiter
        inliers = edge.inlier_ratio if edge is not None else float("nan")
        kv = {
            "source": p.source,
            "inlier_ratio": f"{inliers:.4f}",
            "time_since_edge_s": f"{p.time_since_edge_s:.3f}",
            "since_lock_s": f"{p.time_since_edge_s:.3f}",
            "relock": str(p.relock).lower(),
            "jump_m": f"{arb.last_jump_m:.4f}",
            "jump_deg": f"{arb.last_jump_deg:.3f}",
            "flags": ",".join(p.flags),
            "sigma_position_m": f"{sp:.4f}",
            "sigma_rotation_deg": f"{sr:.3f}",
            "landmarks_in_view": stats.landmarks_in_view,
            "pnp_inliers": stats.pnp_inliers,
            "features": stats.features,
            "vio_ms": f"{out.ms:.2f}",
            "pose_ms": f"{out.pose_ms:.2f}",
            "frontend": frontend or ("done" if out.frontend_done else "after_publish"),
            "reason": p.reason,
            "calibration": self._calibration,
        }
        # online refinement (online_calibration): the filter's extrinsic rotation change and time offset
        kv.update({k: f"{v:.3f}" for k, v in core.vio.calibration_state().items()})
        level = _LEVEL.get(p.source, _WARN)
        values = [(k, str(v)) for k, v in kv.items()]
        st = StatusCdr(level, self._status_name, p.reason, msg.header.frame_id, values)
        self.pub_status.publish(diagnostic_array_cdr(stamp, [st]))
        self.count(f"frames_{p.source.lower()}")
        for f in p.flags:
            self.count(f"flag_{f.lower()}")
        if p.relock:
            self.get_logger().info(f"edge re-lock: correction {p.jump_m:.3f} m / {p.jump_deg:.2f} deg")
        self.set_status("source", p.source)
        self.set_status("since_lock_s", f"{p.time_since_edge_s:.2f}")
        self.set_status("vio_ms", f"{out.ms:.1f}")
        self.set_status("pose_ms", f"{out.pose_ms:.1f}")

    def destroy_node(self) -> None:
        with self._lock:
            self._worker.stop_requested = True
        if self._inbox is not None:
            self._inbox.wake()  # out of its wait set at once
        self._worker.stop()
        if self._front is not None:
            self._front_jobs.put(None)
            self._front.join(timeout=2.0)
        if self._inputs_node is not None:
            self._imu_sub = None
            self._inbox = None
            self._inputs_node.destroy_node()
            self._inputs_node = None
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    pin_blas_threads()
    return run_node(VioFallbackNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
