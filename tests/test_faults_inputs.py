"""Issue 10 §4: malformed input on every subscribed topic of a node running as its own process.

Good input until the node works, then each kind of bad input (typed messages that lie, raw CDR that does
not deserialise), re-published until the node's diagnostics counter moves, then good input again: no
crash, the problem counted, the job still done.
"""

from __future__ import annotations

import array
import math
import re
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from conftest import wait_until
from rock_msgs_py.camera_msgs import camera_to_info
from tests.support.fault_kit import (
    block_frames,
    diag_count,
    diag_values,
    node_cmd,
    raw_cdr,
    small_camera,
    write_block_template,
)

pytestmark = pytest.mark.graph

T0 = 1_700_000_000_000_000_000  # first image stamp [ns]
PERIOD = 33_333_333  # [ns]


def pump(publish: Callable[[], None], done: Callable[[], Any], proc: Any, timeout: float = 20.0, period=0.15) -> Any:
    """Call ``publish`` every ``period`` s until ``done()`` is truthy; fail if the node process ends."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"node died (exit {proc.returncode}):\n{proc.stdout.read()}"
        publish()
        t_next = time.monotonic() + period
        while time.monotonic() < t_next:
            value = done()
            if value:
                return value
            time.sleep(0.02)
    pytest.fail(f"condition not met within {timeout} s: {getattr(done, '__name__', done)}")


def image(w: int, h: int, encoding: str, stamp: int, data: bytes, step: int) -> Any:
    from sensor_msgs.msg import Image

    from rock_msgs_py.pose_msgs import ns_to_stamp

    msg = Image(height=h, width=w, encoding=encoding, step=step)
    msg.header.stamp = ns_to_stamp(stamp)
    msg.header.frame_id = "camera_optical"
    msg.data = array.array("B", data)
    return msg


def pose_msg(stamp: int, position: tuple[float, float, float], quat=(0.0, 0.0, 0.0, 1.0), frame: str = "slope") -> Any:
    from geometry_msgs.msg import PoseWithCovarianceStamped

    from rock_msgs_py.pose_msgs import ns_to_stamp

    m = PoseWithCovarianceStamped()
    m.header.stamp = ns_to_stamp(stamp)
    m.header.frame_id = frame
    m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z = position
    (m.pose.pose.orientation.x, m.pose.pose.orientation.y, m.pose.pose.orientation.z, m.pose.pose.orientation.w) = quat
    m.pose.covariance = [0.01 if i % 7 == 0 else 0.0 for i in range(36)]
    return m


def wait_subscribed(pubs: list[Any], proc: Any, timeout: float = 40.0) -> None:
    def ok() -> bool:
        assert proc.poll() is None, f"node died (exit {proc.returncode}):\n{proc.stdout.read()}"
        return all(p.get_subscription_count() > 0 for p in pubs)

    wait_until(ok, timeout=timeout)


class Stamps:
    """Fresh image stamps [ns], strictly increasing unless told otherwise."""

    def __init__(self, start: int = T0) -> None:
        self.t = start

    def next(self) -> int:
        self.t += PERIOD
        return self.t


# ------------------------------------------------------------------------------------------------
# overlay_renderer: camera/image_raw, camera/camera_info, rock/camera_pose(/status), rock/map/*, template
# ------------------------------------------------------------------------------------------------
@pytest.fixture
def overlay(ros_probe, spawn):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from sensor_msgs.msg import CameraInfo, Image, PointCloud2
    from visualization_msgs.msg import Marker

    from rock_msgs_py import contract as C
    from rock_msgs_py.node_base import to_qos

    proc = spawn(node_cmd("rock_tracking.nodes.overlay_renderer", {"max_wait_s": 0.3, "publish_compressed": False}))
    n = ros_probe.node
    sensor, reliable, latched = to_qos(C.QOS_SENSOR), to_qos(C.QOS_RELIABLE), to_qos(C.QOS_LATCHED)
    pubs = {
        "image": n.create_publisher(Image, C.TOPIC_IMAGE, sensor),
        "info": n.create_publisher(CameraInfo, C.TOPIC_CAMERA_INFO, sensor),
        "pose": n.create_publisher(PoseWithCovarianceStamped, C.TOPIC_CAMERA_POSE, reliable),
        "status": n.create_publisher(DiagnosticArray, C.TOPIC_CAMERA_POSE_STATUS, reliable),
        "planar": n.create_publisher(PointCloud2, C.TOPIC_MAP_PLANAR, latched),
        "joint_sets": n.create_publisher(PointCloud2, C.TOPIC_MAP_JOINT_SETS, latched),
        "edges": n.create_publisher(Marker, C.TOPIC_TEMPLATE_EDGES, latched),
    }
    out = ros_probe.subscribe(C.TOPIC_OVERLAY, Image)
    diags = ros_probe.subscribe("/diagnostics", DiagnosticArray, qos=50)
    wait_subscribed([pubs["image"], pubs["info"], pubs["pose"], pubs["planar"], pubs["edges"]], proc)
    return proc, pubs, out, diags


def _good_frame(pubs: dict, cam: Any, stamp: int) -> None:
    from rock_msgs_py import contract as C
    from rock_msgs_py.image import array_to_image

    rgb = np.full((cam.height, cam.width, 3), 90, np.uint8)
    rgb[::8] = 200  # stripes, so the plain image is recognisable
    pubs["info"].publish(camera_to_info(cam, stamp, C.FRAME_CAMERA))
    pubs["image"].publish(array_to_image(rgb, "rgb8", stamp, C.FRAME_CAMERA))


def _out_stamps(out: list) -> set[int]:
    from rock_msgs_py.pose_msgs import stamp_to_ns

    return {stamp_to_ns(m.header.stamp) for m in list(out)}


def test_overlay_survives_malformed_input_on_every_topic(overlay, ros_probe) -> None:
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from sensor_msgs.msg import PointCloud2, PointField
    from visualization_msgs.msg import Marker

    from rock_msgs_py.pointcloud import map_cloud_to_msg

    proc, pubs, out, diags = overlay
    cam = small_camera()
    st = Stamps()
    node = "overlay_renderer"
    count = lambda key: diag_count(diags, node, key)  # noqa: E731

    def good_until_published() -> int:
        stamps: list[int] = []

        def pub() -> None:
            stamps.append(st.next())
            _good_frame(pubs, cam, stamps[-1])

        pump(pub, lambda: _out_stamps(out) & set(stamps), proc)
        return len(out)

    good_until_published()
    plain = out[-1]
    assert (plain.width, plain.height, plain.encoding) == (cam.width, cam.height, "rgb8")

    # --- camera/image_raw: wrong encoding, truncated data, step too small, size != camera_info
    w, h = cam.width, cam.height
    bad_images = [
        ("bad_encoding", 1, lambda s: image(w, h, "yuv422_yuy2", s, bytes(w * h * 2), w * 2)),
        ("bad_encoding", 2, lambda s: image(w, h, "rgb8", s, bytes(w * h * 3 // 2), w * 3)),  # truncated
        ("bad_encoding", 3, lambda s: image(w, h, "rgb8", s, bytes(w * h * 2), w * 2)),  # step < width * 3
        ("size_mismatch", 1, lambda s: image(2 * w, 2 * h, "rgb8", s, bytes(4 * w * h * 3), 2 * w * 3)),
    ]
    for key, n_expected, make in bad_images:
        stamps: list[int] = []

        def pub(make=make, stamps=stamps) -> None:
            stamps.append(st.next())
            pubs["image"].publish(make(stamps[-1]))

        pump(pub, lambda key=key, n=n_expected: count(key) >= n, proc)
        # the bad frame is still shown (with a banner), not swallowed
        wait_until(lambda stamps=stamps: _out_stamps(out) & set(stamps), timeout=10)

    # --- raw CDR that does not deserialise (a typed subscriber cannot even see it)
    good_cdr = raw_cdr(image(w, h, "rgb8", st.next(), bytes(w * h * 3), w * 3))
    rng = np.random.default_rng(0)
    for blob in (good_cdr[: len(good_cdr) // 3], good_cdr[:20], rng.integers(0, 256, 64, dtype=np.uint8).tobytes()):
        pubs["image"].publish(blob)
        pubs["info"].publish(blob[:40])
    assert proc.poll() is None

    # --- camera/camera_info: an all-zero K
    bad_info = camera_to_info(cam, st.t, "camera_optical")
    bad_info.k = [0.0] * 9
    pump(lambda: pubs["info"].publish(bad_info), lambda: count("bad_camera_info") >= 1, proc)

    # --- rock/camera_pose: NaN position, inf position, zero quaternion (all for real frames)
    bad_poses = [
        ((math.nan, 0.0, 0.0), (0, 0, 0, 1.0)),
        ((0.0, math.inf, 0.0), (0, 0, 0, 1.0)),
        ((0.0, 0.0, 0.0), (0, 0, 0, 0.0)),
    ]
    for i, (pos, quat) in enumerate(bad_poses):
        s = st.next()
        _good_frame(pubs, cam, s)
        pump(
            lambda s=s, pos=pos, quat=quat: pubs["pose"].publish(pose_msg(s, pos, quat)),
            lambda i=i: count("nan_pose") >= i + 1,
            proc,
        )
    # pose status with no statuses, and with garbage values
    pubs["status"].publish(DiagnosticArray())
    junk = DiagnosticArray(status=[DiagnosticStatus(name="arbiter", values=[KeyValue(key="inlier_ratio", value="x")])])
    pubs["status"].publish(junk)

    # --- map layers: empty, claims 50 M points with 16 bytes of data, NaN points, a wrong field set
    empty = map_cloud_to_msg(np.zeros((0, 3)), np.zeros((0, 3), np.uint8), susceptibility=np.zeros(0))
    pump(lambda: pubs["planar"].publish(empty), lambda: count("empty_layer") >= 1, proc)
    huge = PointCloud2(height=1, width=50_000_000, point_step=16, row_step=16 * 50_000_000, is_dense=True)
    huge.fields = [
        PointField(name=k, offset=4 * i, datatype=PointField.FLOAT32, count=1)
        for i, k in enumerate(["x", "y", "z", "susceptibility"])
    ]
    huge.data = array.array("B", bytes(16))
    pump(lambda: pubs["planar"].publish(huge), lambda: count("bad_layer") >= 1, proc)
    nan_xyz = np.array([[0.0, 0.0, 5.0], [np.nan, 0.0, 5.0], [0.0, np.inf, 5.0]])
    nan_cloud = map_cloud_to_msg(nan_xyz, None, susceptibility=np.ones(3, np.float32))
    pump(lambda: pubs["planar"].publish(nan_cloud), lambda: count("nan_points") >= 1, proc)
    no_field = map_cloud_to_msg(np.zeros((4, 3)), None, something_else=np.ones(4, np.float32))
    pump(lambda: pubs["joint_sets"].publish(no_field), lambda: count("bad_layer") >= 2, proc)

    # --- template edges: odd LINE_LIST, wrong marker type
    from geometry_msgs.msg import Point

    odd = Marker(type=Marker.LINE_LIST, points=[Point(x=0.0, y=0.0, z=1.0)] * 3)
    pump(lambda: pubs["edges"].publish(odd), lambda: count("bad_layer") >= 3, proc)
    sphere = Marker(type=Marker.SPHERE)
    pump(lambda: pubs["edges"].publish(sphere), lambda: count("bad_layer") >= 4, proc)

    # --- stamps: a duplicate and one older than what was already shown are counted, not shown
    s_dup = st.next()
    _good_frame(pubs, cam, s_dup)
    wait_until(lambda: s_dup in _out_stamps(out), timeout=10)
    shown = len(out)
    pump(lambda: _good_frame(pubs, cam, s_dup - 5 * PERIOD), lambda: count("match_stale_frames") >= 1, proc)

    # diagnostics name the problem and the level is WARN
    vals = diag_values(diags, node)
    assert int(vals["_level"]) >= int.from_bytes(DiagnosticStatus.WARN, "little"), vals
    assert vals["frames_in"] and int(vals["frames_in"]) >= 10

    # --- and it keeps doing its job: fresh good frames are published
    good_until_published()
    assert len(out) > shown
    assert proc.poll() is None


def test_overlay_takes_a_real_cloud_of_two_million_points(overlay) -> None:
    """A real (not just claimed) 2 M-point layer (32 MB) is loaded and the overlay keeps publishing."""
    from rock_msgs_py.pointcloud import map_cloud_to_msg

    proc, pubs, out, diags = overlay
    cam = small_camera()
    rng = np.random.default_rng(1)
    n = 2_000_000
    xyz = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-2, 2, n), rng.uniform(5, 8, n)]).astype(np.float32)
    big = map_cloud_to_msg(xyz, None, susceptibility=rng.uniform(0, 1, n).astype(np.float32))
    pubs["planar"].publish(big)
    wait_until(lambda: diag_values(diags, "overlay_renderer").get("planar_points") == str(n), timeout=40)
    st = Stamps()
    stamps: list[int] = []

    def pub() -> None:
        stamps.append(st.next())
        _good_frame(pubs, cam, stamps[-1])
        pubs["pose"].publish(pose_msg(stamps[-1], (0.0, 0.0, 0.0)))

    pump(pub, lambda: _out_stamps(out) & set(stamps), proc, timeout=40, period=0.5)
    # the map was drawn on a frame (not only the plain image published): the counter comes with the next
    # diagnostics report (once a second)
    wait_until(lambda: diag_count(diags, "overlay_renderer", "overlays_drawn") >= 1, timeout=10)
    assert proc.poll() is None


def test_overlay_recovers_after_a_clock_jump_backwards(overlay) -> None:
    proc, pubs, out, _diags = overlay
    cam = small_camera()
    st = Stamps()
    stamps: list[int] = []

    def pub() -> None:
        stamps.append(st.next())
        _good_frame(pubs, cam, stamps[-1])

    pump(pub, lambda: _out_stamps(out) & set(stamps), proc)
    st.t -= 100 * 10**9  # the tablet's clock is stepped back 100 s (NTP, GPS time fix)
    stamps.clear()
    pump(pub, lambda: _out_stamps(out) & set(stamps), proc, timeout=6)


def test_overlay_diagnoses_a_wrong_frame_id(overlay) -> None:
    from rock_msgs_py.pointcloud import map_cloud_to_msg

    _proc, pubs, _out, diags = overlay
    cam = small_camera()
    pubs["planar"].publish(map_cloud_to_msg(np.ones((5, 3)), None, frame_id="map", susceptibility=np.ones(5)))
    s = Stamps().next()
    _good_frame(pubs, cam, s)
    pubs["pose"].publish(pose_msg(s, (0.0, 0.0, 0.0), frame="odom"))
    # a counter such as ``wrong_frame_id`` (any key naming the frame id problem); the layer is not loaded
    wait_until(
        lambda: any(re.search("frame_id|wrong_frame", k) for k in diag_values(diags, "overlay_renderer")), timeout=5
    )


# ------------------------------------------------------------------------------------------------
# edge_tracker: camera/image_raw, camera/camera_info, rock/vio/predicted_pose
# ------------------------------------------------------------------------------------------------
def test_edge_tracker_survives_malformed_input(tmp_path: Path, ros_probe, spawn) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from sensor_msgs.msg import CameraInfo, Image

    from rock_msgs_py import contract as C
    from rock_msgs_py.image import array_to_image
    from rock_msgs_py.node_base import to_qos
    from rock_msgs_py.pose_msgs import stamp_to_ns

    cam = small_camera()
    scene, tpl = write_block_template(tmp_path / "template.json", cam)
    frames = block_frames(scene, cam, 2)
    proc = spawn(node_cmd("rock_tracking.nodes.edge_tracker", {"template_path": str(tpl), "debug_image": False}))
    n = ros_probe.node
    sensor, reliable = to_qos(C.QOS_SENSOR), to_qos(C.QOS_RELIABLE)
    p_img = n.create_publisher(Image, C.TOPIC_IMAGE, sensor)
    p_info = n.create_publisher(CameraInfo, C.TOPIC_CAMERA_INFO, sensor)
    p_pred = n.create_publisher(PoseWithCovarianceStamped, C.TOPIC_PREDICTED_POSE, reliable)
    status = ros_probe.subscribe(C.TOPIC_EDGE_STATUS, DiagnosticArray, qos=reliable)
    diags = ros_probe.subscribe("/diagnostics", DiagnosticArray, qos=50)
    wait_subscribed([p_img, p_info, p_pred], proc, timeout=60)
    st = Stamps()
    count = lambda key: diag_count(diags, "edge_tracker", key)  # noqa: E731

    def good_until_status() -> None:
        sent: list[int] = []

        def pub() -> None:
            sent.append(st.next())
            p_info.publish(camera_to_info(cam, sent[-1], C.FRAME_CAMERA))
            p_img.publish(array_to_image(frames[len(sent) % 2], "mono8", sent[-1], C.FRAME_CAMERA))

        pump(pub, lambda: {stamp_to_ns(m.header.stamp) for m in list(status)} & set(sent), proc, timeout=40)

    good_until_status()
    w, h = cam.width, cam.height
    cases = [
        (1, lambda s: image(w, h, "yuv422_yuy2", s, bytes(w * h * 2), w * 2)),
        (2, lambda s: image(w, h, "mono8", s, bytes(w * h // 2), w)),  # truncated
        (3, lambda s: image(w, h, "rgb8", s, bytes(w * h * 2), w * 2)),  # step < width * 3
        (4, lambda s: image(2 * w, 2 * h, "mono8", s, bytes(4 * w * h), 2 * w)),  # != camera_info size
    ]
    for n_expected, make in cases:
        pump(
            lambda make=make: p_img.publish(make(st.next())),
            lambda n=n_expected: count("bad_image") + count("tracker_error") >= n,
            proc,
        )

    bad_info = camera_to_info(cam, st.t, C.FRAME_CAMERA)
    bad_info.k = [0.0] * 9
    pump(lambda: p_info.publish(bad_info), lambda: count("bad_camera_info") >= 1, proc)
    for i, pos in enumerate([(math.nan, 0.0, 0.0), (0.0, 0.0, -math.inf)]):
        pump(
            lambda pos=pos: p_pred.publish(pose_msg(st.t, pos)), lambda i=i: count("bad_predicted_pose") >= i + 1, proc
        )

    # raw CDR that does not deserialise
    cdr = raw_cdr(array_to_image(frames[0], "mono8", st.next(), C.FRAME_CAMERA))
    for blob in (cdr[: len(cdr) // 2], cdr[:24], bytes(range(64))):
        p_img.publish(blob)
        p_info.publish(blob)
        p_pred.publish(blob[:30])

    # stamps: duplicated, out of order, a jump back by 100 s: still tracked frame by frame
    base = st.t
    for s in (base, base, base - 3 * PERIOD, base - 100 * 10**9):
        p_info.publish(camera_to_info(cam, s, C.FRAME_CAMERA))
        p_img.publish(array_to_image(frames[0], "mono8", s, C.FRAME_CAMERA))
        time.sleep(0.1)
    st.t = base - 100 * 10**9
    good_until_status()  # after the jump back too
    assert proc.poll() is None
    processed = [s for s in status if s.status[0].values[0].value != C.EDGE_STATE_SKIPPED]
    kv = {v.key: v.value for v in processed[-1].status[0].values}
    assert kv["state"] in ("TRACKING", "WAITING_FOR_INIT", "LOST") and int(kv["sites"]) >= 0


# ------------------------------------------------------------------------------------------------
# vio_fallback: camera/image_raw, camera/camera_info, imu/data_raw, rock/edge/pose, rock/edge/status
# ------------------------------------------------------------------------------------------------
def _imu(stamp: int, gyro=(0.0, 0.0, 0.0), accel=(0.0, 0.0, 9.81)) -> Any:
    from sensor_msgs.msg import Imu

    from rock_msgs_py.pose_msgs import ns_to_stamp

    m = Imu()
    m.header.stamp = ns_to_stamp(stamp)
    m.header.frame_id = "imu"
    m.orientation_covariance[0] = -1.0
    m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = gyro
    m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = accel
    return m


def test_vio_fallback_survives_malformed_input(tmp_path: Path, ros_probe, spawn) -> None:
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from sensor_msgs.msg import CameraInfo, Image, Imu

    from rock_msgs_py import contract as C
    from rock_msgs_py.image import array_to_image
    from rock_msgs_py.node_base import to_qos
    from rock_msgs_py.pose_msgs import ns_to_stamp, stamp_to_ns

    cam = small_camera()
    scene, _ = write_block_template(tmp_path / "template.json", cam)
    frames = block_frames(scene, cam, 2)
    proc = spawn(node_cmd("rock_tracking.nodes.vio_fallback", {"edge_wait_s": 0.01}))
    n = ros_probe.node
    sensor, reliable = to_qos(C.QOS_SENSOR), to_qos(C.QOS_RELIABLE)
    p_img = n.create_publisher(Image, C.TOPIC_IMAGE, sensor)
    p_info = n.create_publisher(CameraInfo, C.TOPIC_CAMERA_INFO, sensor)
    p_imu = n.create_publisher(Imu, C.TOPIC_IMU, to_qos(C.QOS_IMU))
    p_epose = n.create_publisher(PoseWithCovarianceStamped, C.TOPIC_EDGE_POSE, reliable)
    p_estat = n.create_publisher(DiagnosticArray, C.TOPIC_EDGE_STATUS, reliable)
    status = ros_probe.subscribe(C.TOPIC_CAMERA_POSE_STATUS, DiagnosticArray, qos=reliable)
    diags = ros_probe.subscribe("/diagnostics", DiagnosticArray, qos=50)
    wait_subscribed([p_img, p_info, p_imu, p_epose, p_estat], proc, timeout=60)
    st = Stamps()
    count = lambda key: diag_count(diags, "vio_fallback", key)  # noqa: E731

    def edge_status(stamp: int, state: str | None = "LOST") -> DiagnosticArray:
        values = [KeyValue(key="state", value=state)] if state else [KeyValue(key="inlier_ratio", value="0.1")]
        arr = DiagnosticArray(status=[DiagnosticStatus(name="edge_tracker/tracking", values=values)])
        arr.header.stamp = ns_to_stamp(stamp)
        return arr

    def good_until_status() -> None:
        sent: list[int] = []

        def pub() -> None:
            sent.append(st.next())
            for k in range(4):
                p_imu.publish(_imu(sent[-1] - PERIOD + k * PERIOD // 4))
            p_info.publish(camera_to_info(cam, sent[-1], C.FRAME_CAMERA))
            p_img.publish(array_to_image(frames[len(sent) % 2], "mono8", sent[-1], C.FRAME_CAMERA))
            p_estat.publish(edge_status(sent[-1]))

        pump(pub, lambda: {stamp_to_ns(m.header.stamp) for m in list(status)} & set(sent), proc, timeout=40)

    good_until_status()
    w, h = cam.width, cam.height
    for i, make in enumerate(
        [
            lambda s: image(w, h, "yuv422_yuy2", s, bytes(w * h * 2), w * 2),
            lambda s: image(w, h, "mono8", s, bytes(w * h // 2), w),  # truncated
            lambda s: image(2 * w, 2 * h, "mono8", s, bytes(4 * w * h), 2 * w),  # != camera_info size
        ]
    ):
        pump(
            lambda make=make: p_img.publish(make(st.next())),
            lambda i=i: count("bad_image") + count("vio_error") >= i + 1,
            proc,
        )
    bad_info = camera_to_info(cam, st.t, C.FRAME_CAMERA)
    bad_info.k = [0.0] * 9
    pump(lambda: p_info.publish(bad_info), lambda: count("bad_camera_info") >= 1, proc)
    pump(lambda: p_imu.publish(_imu(st.t, gyro=(math.nan, 0.0, 0.0))), lambda: count("bad_imu") >= 1, proc)
    pump(lambda: p_imu.publish(_imu(st.t, accel=(0.0, math.inf, 0.0))), lambda: count("bad_imu") >= 2, proc)
    pump(lambda: p_epose.publish(pose_msg(st.t, (math.nan, 0.0, 0.0))), lambda: count("bad_edge_pose") >= 1, proc)
    pump(lambda: p_estat.publish(edge_status(st.t, None)), lambda: count("bad_edge_status") >= 1, proc)
    cdr = raw_cdr(_imu(st.t))
    for blob in (cdr[: len(cdr) // 2], cdr[:10], bytes(range(80))):
        p_imu.publish(blob)
        p_img.publish(blob)
        p_estat.publish(blob)
    # IMU stamps out of order / duplicated / jumping back: rejected and counted, not integrated
    good_until_status()
    mark = len(diags)  # a diagnostics report made after the last good frame: the baseline
    wait_until(lambda: any(x.name.endswith("vio_fallback") for a in list(diags)[mark:] for x in a.status), timeout=5)
    rejected = count("imu_rejected")
    for s in (st.t, st.t, st.t - 5 * PERIOD, st.t - 100 * 10**9):
        p_imu.publish(_imu(s))

    def frame_only() -> None:  # frames drain the IMU queue (no new IMU samples here)
        s = st.next()
        p_info.publish(camera_to_info(cam, s, C.FRAME_CAMERA))
        p_img.publish(array_to_image(frames[0], "mono8", s, C.FRAME_CAMERA))
        p_estat.publish(edge_status(s))

    pump(frame_only, lambda: count("imu_rejected") > rejected, proc)
    good_until_status()
    assert proc.poll() is None


# ------------------------------------------------------------------------------------------------
# bag_recorder + topic_monitor (raw subscriptions: nothing is deserialised) and bag_player
# ------------------------------------------------------------------------------------------------
def test_raw_nodes_record_and_replay_undecodable_messages_verbatim(tmp_path: Path, ros_probe, spawn) -> None:
    """Raw CDR that no typed subscriber can parse is counted by the monitor, recorded as it is, and
    replayed as it is; a typed subscriber of the replay gets exactly the decodable messages."""
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import Image

    from rock_msgs_py import contract as C
    from rock_msgs_py.image import array_to_image
    from rock_msgs_py.node_base import to_qos
    from rock_tracking.bag import open_bag

    bag = tmp_path / "bag"
    rec = spawn(node_cmd("rock_tracking.nodes.recorder", {"output": str(bag), "topics": ["/fault/image"]}))
    mon = spawn(node_cmd("rock_tracking.nodes.topic_monitor", {"topics": ["/fault/image"]}))
    reliable = to_qos(C.QOS_RELIABLE)
    pub = ros_probe.node.create_publisher(Image, "/fault/image", reliable)
    diags = ros_probe.subscribe("/diagnostics", DiagnosticArray, qos=50)
    good = [raw_cdr(array_to_image(np.full((4, 6), i, np.uint8), "mono8", T0 + i, "cam")) for i in range(5)]
    rng = np.random.default_rng(3)
    junk = [b"\x00\x01\x00", good[0][: len(good[0]) // 2], rng.integers(0, 256, 40, dtype=np.uint8).tobytes()]
    sent = [good[0], junk[0], good[1], junk[1], good[2], junk[2], good[3], good[4]]
    # the recorder subscribes once it sees a publisher; the monitor once it sees the topic
    wait_until(lambda: rec.poll() is None and mon.poll() is None and pub.get_subscription_count() >= 2, timeout=40)
    # best effort: the monitor drops what arrives before its side has matched the publisher too
    wait_until(lambda: diag_values(diags, "topic_monitor").get("/fault/image.publishers") == "1", timeout=20)
    for data in sent:
        pub.publish(data)
        time.sleep(0.02)
    wait_until(lambda: diag_count(diags, "topic_monitor", "/fault/image.count") >= len(sent), timeout=15)
    wait_until(lambda: diag_values(diags, "bag_recorder").get("received") == str(len(sent)), timeout=15)
    assert rec.poll() is None and mon.poll() is None
    from conftest import stop_process

    assert stop_process(rec) == 0
    with open_bag(bag) as b:
        recorded = [m.data for m in b.messages()]
    # byte for byte, in order (DDS pads a serialized payload to a multiple of 4 bytes)
    padded = [d + bytes(-len(d) % 4) for d in sent]
    assert recorded == padded

    topic = "/fault/replayed"
    typed = ros_probe.subscribe(topic, Image, qos=reliable)
    raw = ros_probe.subscribe(topic + "_raw", Image, qos=reliable, raw=True)
    remap = [f"/fault/image:={topic}"]
    play = spawn(node_cmd("rock_tracking.nodes.player", {"bag": str(bag), "wait_for_subscribers": 1, "remap": remap}))
    wait_until(lambda: len(typed) >= len(good) or play.poll() is not None, timeout=30)
    assert play.wait(timeout=30) == 0
    # only the decodable messages reach a typed subscriber; the rest are dropped there, silently
    assert [bytes(m.data) for m in typed] == [bytes([i]) * 24 for i in range(len(good))]
    play2 = spawn(
        node_cmd(
            "rock_tracking.nodes.player",
            {"bag": str(bag), "wait_for_subscribers": 1, "remap": [f"/fault/image:={topic}_raw"]},
        )
    )
    wait_until(lambda: len(raw) >= len(sent) or play2.poll() is not None, timeout=30)
    assert play2.wait(timeout=30) == 0
    assert [bytes(r) for r in raw] == padded  # a raw subscriber gets the replay verbatim
