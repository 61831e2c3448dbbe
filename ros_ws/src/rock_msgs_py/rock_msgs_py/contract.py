"""The RockAR interface contract: topic names, frame ids and QoS profiles.

Everything a node publishes or subscribes is named here, so any ROS 2 stack can
talk to the graph with standard message types only (DESIGN.md §3).

Topic names are *relative* (no leading slash) so a launch namespace and
remappings apply.  QoS profiles are plain descriptions (:class:`QosSpec`) so
this module never imports rclpy; :func:`rock_msgs_py.node_base.to_qos` turns
them into ``rclpy.qos.QoSProfile`` objects.

Frames (REP 103 / REP 145):

``slope``
    The SfM model frame: metres, x east, y north, z up, with a local origin
    (georeferenced coordinates minus ``origin``, recorded in every output).
``camera_optical``
    z forward, x right, y down.
``imu``
    The IMU body frame; the accelerometer reports specific force (m/s²,
    +9.81 on the up axis at rest).
``odom``
    The VIO frame: continuous, drifts, never jumps.
``survey``
    The georeferenced survey frame (e.g. UTM metres, x east, y north, z up): ``slope`` is ``survey``
    translated by the ``origin`` subtracted on load, so ``T_survey_slope`` is a pure translation.

TF (REP 105 style tree, published by ``tf_publisher``): ``survey -> slope`` and ``camera_optical -> imu``
on ``/tf_static``, ``slope -> camera_optical`` (the camera pose) on ``/tf``.

Transforms are named by their frames: ``T_slope_camera`` maps camera
coordinates into the slope frame (it *is* the camera pose in the slope frame).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

# --- frames -----------------------------------------------------------------
FRAME_SLOPE = "slope"
FRAME_CAMERA = "camera_optical"
FRAME_IMU = "imu"
FRAME_ODOM = "odom"
FRAME_SURVEY = "survey"

# --- sensor topics (standard names, remappable) ------------------------------
TOPIC_IMAGE = "camera/image_raw"  # sensor_msgs/Image
TOPIC_IMAGE_COMPRESSED = "camera/image_raw/compressed"  # sensor_msgs/CompressedImage
TOPIC_IMAGE_MONO = "camera/image_mono"  # sensor_msgs/Image mono8 (image_proc's name), from the bag player
TOPIC_CAMERA_INFO = "camera/camera_info"  # sensor_msgs/CameraInfo
TOPIC_IMU = "imu/data_raw"  # sensor_msgs/Imu
SERVICE_SET_CAMERA_INFO = "camera/set_camera_info"  # sensor_msgs/srv/SetCameraInfo (camera_info_manager's)

# --- ground truth (synthetic sessions only) ----------------------------------
TOPIC_GT_POSE = "rock/ground_truth/camera_pose"  # geometry_msgs/PoseStamped, T_slope_camera

# --- edge tracker --------------------------------------------------------------
TOPIC_EDGE_POSE = "rock/edge/pose"  # geometry_msgs/PoseWithCovarianceStamped, T_slope_camera
TOPIC_EDGE_STATUS = "rock/edge/status"  # diagnostic_msgs/DiagnosticArray


class TrackerState(StrEnum):
    """The edge tracker's state, the value of key ``state`` on ``rock/edge/status`` (a plain string there)."""

    WAITING_FOR_INIT = "WAITING_FOR_INIT"
    TRACKING = "TRACKING"
    LOST = "LOST"


#: rock/edge/status "state" of a frame the busy tracker dropped unprocessed (besides its own states
#: WAITING_FOR_INIT / TRACKING / LOST): the pose pipeline need not wait for its result
EDGE_STATE_SKIPPED = "SKIPPED"
TOPIC_EDGE_DEBUG = "rock/edge/debug_image"  # sensor_msgs/Image (rate-limited)

# --- VIO fallback / pose arbiter ------------------------------------------------
TOPIC_PREDICTED_POSE = "rock/vio/predicted_pose"  # PoseWithCovarianceStamped, for re-acquisition
TOPIC_VIO_ODOM = "rock/vio/odom"  # nav_msgs/Odometry in odom
TOPIC_CAMERA_POSE = "rock/camera_pose"  # PoseWithCovarianceStamped, the authoritative pose
TOPIC_CAMERA_POSE_STATUS = "rock/camera_pose/status"  # DiagnosticArray: source EDGE/VIO/NONE

# --- maps and template (latched) -------------------------------------------------
TOPIC_MAP_JOINT_SETS = "rock/map/joint_sets"  # PointCloud2: x y z rgb set_id
TOPIC_MAP_PLANAR = "rock/map/planar"  # PointCloud2: x y z rgb susceptibility
TOPIC_MAP_WEDGE = "rock/map/wedge"
TOPIC_MAP_TOPPLING = "rock/map/toppling"
MAP_LAYERS = {
    "joint_sets": TOPIC_MAP_JOINT_SETS,
    "planar": TOPIC_MAP_PLANAR,
    "wedge": TOPIC_MAP_WEDGE,
    "toppling": TOPIC_MAP_TOPPLING,
}
TOPIC_TEMPLATE_EDGES = "rock/template/edges"  # visualization_msgs/Marker LINE_LIST

# --- overlay ------------------------------------------------------------------------
TOPIC_OVERLAY = "rock/overlay/image"  # sensor_msgs/Image
TOPIC_OVERLAY_COMPRESSED = "rock/overlay/image/compressed"  # sensor_msgs/CompressedImage (JPEG)

# --- TF (tf2's absolute names: namespaces and remappings of a graph do not move them) -----------
TOPIC_TF = "/tf"  # tf2_msgs/TFMessage: slope -> camera_optical
TOPIC_TF_STATIC = "/tf_static"  # tf2_msgs/TFMessage, latched: survey -> slope, camera_optical -> imu
# --- field view (issue 22) ---------------------------------------------------------
TOPIC_VIEW_QUERY = "rock/view/query"  # geometry_msgs/PointStamped in slope: the tapped point (reliable)
TOPIC_VIEW_NOTES = "rock/view/notes"  # visualization_msgs/MarkerArray in slope: the field notes (latched)

# --- services (std_srvs, so any ROS 2 tool can call them) ---------------------------
SRV_RECORDER_RECORD = "rock/recorder/record"  # std_srvs/SetBool: true = start a new bag, false = stop writing
SRV_TRACKER_REINIT = "rock/tracker/reinit"  # std_srvs/Trigger: the edge tracker back to WAITING_FOR_INIT
SRV_OVERLAY_SNAPSHOT = "rock/overlay/snapshot"  # std_srvs/Trigger: PNG of the current overlay + JSON sidecar

# --- diagnostics -------------------------------------------------------------------
TOPIC_DIAGNOSTICS = "diagnostics"  # diagnostic_msgs/DiagnosticArray, one per node

# Pose sources reported by the arbiter (rock/camera_pose/status, key "source").
POSE_SOURCE_EDGE = "EDGE"
POSE_SOURCE_VIO = "VIO"
POSE_SOURCE_NONE = "NONE"


@dataclass(frozen=True)
class QosSpec:
    """A QoS profile described without rclpy.

    reliability: ``"reliable"`` or ``"best_effort"``;
    durability: ``"volatile"`` or ``"transient_local"``;
    depth: history depth (keep-last) [messages].
    """

    reliability: str
    durability: str
    depth: int

    def with_depth(self, depth: int) -> QosSpec:
        return QosSpec(self.reliability, self.durability, depth)


#: Camera and IMU streams (rclpy's qos_profile_sensor_data: best effort, volatile).
QOS_SENSOR = QosSpec("best_effort", "volatile", 5)
#: Image streams a node publishes (camera frames, overlays): reliable, keep-last.  A reliable publisher
#: matches best-effort subscribers too (the trackers take the latest frame, never waiting for repairs),
#: while a recorder or viewer that asks for reliable gets lost samples repaired from the writer's history
#: (depth 30 = 1 s at 30 Hz) instead of missing them when it falls behind for a moment.  Keep-last
#: never blocks the publisher.
QOS_STREAM = QosSpec("reliable", "volatile", 30)
#: IMU at 200 Hz wants a deeper queue than images (subscriptions).
QOS_IMU = QosSpec("best_effort", "volatile", 50)
#: ... and publishing it: reliable keep-last like :data:`QOS_STREAM` (1/4 s at 200 Hz).
QOS_IMU_STREAM = QosSpec("reliable", "volatile", 50)
#: Maps, templates, calibration-like data: latched for late subscribers.
QOS_LATCHED = QosSpec("reliable", "transient_local", 1)
#: Poses and status: reliable, small queue.
QOS_RELIABLE = QosSpec("reliable", "volatile", 10)
#: /tf as tf2_ros' TransformBroadcaster offers it (reliable, volatile, depth 100).
QOS_TF = QosSpec("reliable", "volatile", 100)
#: /tf_static as tf2_ros' StaticTransformBroadcaster offers it (reliable, transient local, depth 1: one
#: TFMessage with every static transform).
QOS_TF_STATIC = QosSpec("reliable", "transient_local", 1)
