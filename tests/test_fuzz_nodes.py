"""Hypothesis fuzz of every node's subscribed callbacks, in process, through the whole callback path.

Each node is built here and its callbacks are called directly (raw CDR for raw subscriptions), then the
worker's per-frame path runs in this thread. Per node: no exception escapes, the problems are counted in
diagnostics, RSS grows < 50 MB, and a good frame afterwards is processed. Budgets are bounded and
derandomised. The decoders alone: test_fuzz_decoding.py.
"""

from __future__ import annotations

import array
import os
import time
from collections import deque
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rock_msgs_py import rosenv

rosenv.apply()

import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from geometry_msgs.msg import Point, PoseWithCovarianceStamped  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from rclpy.subscription import Subscription  # noqa: E402
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, Imu, PointCloud2, PointField  # noqa: E402
from visualization_msgs.msg import Marker  # noqa: E402

from rock_msgs_py import contract as C  # noqa: E402
from rock_msgs_py.camera_msgs import camera_to_info  # noqa: E402
from rock_msgs_py.image import array_to_image, cdr_to_image  # noqa: E402
from rock_msgs_py.pose_msgs import ns_to_stamp  # noqa: E402
from tests.support.fault_kit import block_frames, raw_cdr, rss_mb, small_camera, write_block_template  # noqa: E402

FUZZ = settings(max_examples=40, derandomize=True, deadline=None, suppress_health_check=list(HealthCheck))
T0 = 1_700_000_000_000_000_000
RSS_LIMIT_MB = 50.0

# --- strategies ----------------------------------------------------------------------------------
SIDES = st.one_of(st.integers(0, 48), st.sampled_from([100_000, 65_535, 2**31 - 1, 2**32 - 1]))
ENCODINGS = st.sampled_from(["rgb8", "bgr8", "mono8", "mono16", "rgba8", "bgra8", "yuv422", "32FC1", "", "8UC3"])
FLOATS = st.floats(allow_nan=True, allow_infinity=True, width=64)


@st.composite
def image_msgs(draw: Any) -> Image:
    """An Image whose header (size, step, encoding, byte order) need not agree with its data."""
    w, h = draw(SIDES), draw(SIDES)
    enc = draw(ENCODINGS)
    step = draw(st.one_of(st.just(min(w, 64) * 3), st.integers(0, 200), st.sampled_from([2**32 - 1, 300_000])))
    n = draw(st.one_of(st.integers(0, 2048), st.just(min(step * h, 20_000))))
    msg = Image(width=w, height=h, encoding=enc, step=step, is_bigendian=draw(st.integers(0, 1)))
    msg.header.stamp = ns_to_stamp(T0 + draw(st.integers(0, 10**9)))
    msg.header.frame_id = draw(st.sampled_from(["camera_optical", "", "x" * 200]))
    msg.data = array.array("B", bytes([draw(st.integers(0, 255))]) * n)
    return msg


@st.composite
def image_cdr(draw: Any) -> bytes:
    """The CDR bytes of a lying Image, truncated / corrupted, or random bytes."""
    data = raw_cdr(draw(image_msgs()))
    kind = draw(st.sampled_from(["as_is", "cut", "flip", "random"]))
    if kind == "cut":
        return data[: draw(st.integers(0, len(data)))]
    if kind == "flip":
        b = bytearray(data)
        for pos, val in draw(st.lists(st.tuples(st.integers(0, len(b) - 1), st.integers(0, 255)), max_size=6)):
            b[pos] = val
        return bytes(b)
    if kind == "random":
        return draw(st.binary(max_size=256))
    return data


@st.composite
def camera_infos(draw: Any) -> CameraInfo:
    msg = CameraInfo(width=draw(SIDES), height=draw(SIDES))
    msg.distortion_model = draw(st.sampled_from(["plumb_bob", "equidistant", "", "rational_polynomial", "?"]))
    msg.k = [draw(st.one_of(FLOATS, st.just(100.0))) for _ in range(9)]
    msg.d = draw(st.lists(st.floats(-2, 2), max_size=9))
    msg.binning_x = draw(st.sampled_from([0, 0, 1, 2]))
    return msg


@st.composite
def poses(draw: Any) -> PoseWithCovarianceStamped:
    m = PoseWithCovarianceStamped()
    m.header.stamp = ns_to_stamp(T0 + draw(st.integers(0, 10**9)))
    m.header.frame_id = draw(st.sampled_from(["slope", "", "odom"]))
    p = m.pose.pose
    p.position.x, p.position.y, p.position.z = (draw(FLOATS) for _ in range(3))
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = (draw(FLOATS) for _ in range(4))
    m.pose.covariance = [draw(FLOATS) for _ in range(36)]
    return m


@st.composite
def diagnostic_arrays(draw: Any) -> DiagnosticArray:
    keys = st.sampled_from(["source", "state", "inlier_ratio", "since_lock_s", "x", ""])
    vals = st.one_of(
        st.sampled_from(["EDGE", "VIO", "NONE", "TRACKING", "LOST", "SKIPPED", "nan", "inf"]), st.text(max_size=8)
    )
    statuses = []
    for _ in range(draw(st.integers(0, 2))):
        values = [KeyValue(key=draw(keys), value=draw(vals)) for _ in range(draw(st.integers(0, 4)))]
        statuses.append(DiagnosticStatus(name="s", values=values))
    arr = DiagnosticArray(status=statuses)
    arr.header.stamp = ns_to_stamp(T0 + draw(st.integers(0, 10**9)))
    return arr


@st.composite
def clouds(draw: Any) -> PointCloud2:
    names = draw(st.lists(st.sampled_from(["x", "y", "z", "rgb", "susceptibility", "set_id"]), max_size=6))
    fields = [
        PointField(
            name=nm, offset=draw(st.integers(0, 40)), datatype=draw(st.integers(0, 9)), count=draw(st.integers(0, 2))
        )
        for nm in names
    ]
    width = draw(st.one_of(st.integers(0, 30), st.sampled_from([50_000_000, 2**32 - 1])))
    point_step = draw(st.integers(0, 48))
    msg = PointCloud2(
        height=draw(st.integers(0, 2)),
        width=width,
        fields=fields,
        point_step=point_step,
        row_step=(point_step * width) % 2**32,
        is_dense=draw(st.booleans()),
        is_bigendian=draw(st.booleans()),
    )
    msg.header.frame_id = draw(st.sampled_from(["slope", "", "map"]))
    msg.data = array.array("B", draw(st.binary(max_size=600)))
    return msg


@st.composite
def markers(draw: Any) -> Marker:
    m = Marker(type=draw(st.sampled_from([Marker.LINE_LIST, Marker.LINE_LIST, Marker.SPHERE, 99])))
    m.header.frame_id = draw(st.sampled_from(["slope", "", "map"]))
    m.points = [Point(x=draw(FLOATS), y=draw(FLOATS), z=draw(FLOATS)) for _ in range(draw(st.integers(0, 7)))]
    return m


@st.composite
def imus(draw: Any) -> Imu:
    m = Imu()
    m.header.stamp = ns_to_stamp(T0 + draw(st.integers(-(10**11), 10**9)))
    m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = (draw(FLOATS) for _ in range(3))
    m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = (draw(FLOATS) for _ in range(3))
    return m


@st.composite
def compressed(draw: Any) -> CompressedImage:
    """Random bytes, a real JPEG / PNG cut short, or one whose header claims 60000 x 60000 px."""
    import cv2

    kind = draw(st.sampled_from(["random", "jpeg", "png", "jpeg_bomb", "png_bomb"]))
    img = np.full((16, 24, 3), 120, np.uint8)
    if kind == "random":
        data = draw(st.binary(max_size=300))
    elif kind in ("jpeg", "png"):
        data = cv2.imencode(".jpg" if kind == "jpeg" else ".png", img)[1].tobytes()
        data = data[: draw(st.integers(0, len(data)))]
    elif kind == "jpeg_bomb":  # SOF0 height / width rewritten
        data = bytearray(cv2.imencode(".jpg", img)[1].tobytes())
        i = data.find(b"\xff\xc0")
        data[i + 5 : i + 9] = (60000).to_bytes(2, "big") * 2
        data = bytes(data)
    else:
        data = bytearray(cv2.imencode(".png", img)[1].tobytes())
        data[16:24] = (60000).to_bytes(4, "big") * 2
        data = bytes(data)
    msg = CompressedImage(format=draw(st.sampled_from(["jpeg", "png", "rgb8; jpeg compressed bgr8", ""])))
    msg.header.stamp = ns_to_stamp(T0 + draw(st.integers(0, 10**9)))
    msg.data = array.array("B", data)
    return msg


# --- harness ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def context() -> Iterator[Any]:
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=200 + os.getpid() % 30)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


def subscription(node: Any, topic: str) -> Any:
    """The node's subscription on ``topic`` (its resolved name ends with it), or its private inputs node's
    (vio_fallback: received by its worker, not by an executor)."""
    inputs = getattr(node, "_inputs_node", None)
    subs = list(node.subscriptions) + (list(inputs.subscriptions) if inputs is not None else [])
    for sub in subs:
        if sub.topic_name.endswith("/" + topic):
            return sub
    raise AssertionError(f"{node.get_name()} has no subscription on {topic}: {[s.topic_name for s in subs]}")


def deliver(node: Any, topic: str, payload: Any) -> None:
    """What the executor does for a message on ``topic``: call the subscription's callback with it (its
    serialized bytes for a raw subscription)."""
    sub = subscription(node, topic)
    msg = raw_cdr(payload) if sub.raw and not isinstance(payload, bytes) else payload
    if sub._callback_type == Subscription.CallbackType.WithMessageInfo:
        now = time.time_ns()  # a message received just now, as rmw's MessageInfo says
        sub.callback(msg, {"source_timestamp": now, "received_timestamp": now})
    else:
        sub.callback(msg)


class TakenImu:
    """Stands in for the vio_fallback's IMU subscription, which its worker takes from (no executor, no
    callback): ``put`` queues a message as its serialized bytes."""

    msg_type = Imu

    def __init__(self) -> None:
        self.queue: deque[bytes] = deque()
        self.handle = self

    def put(self, msg: Any) -> None:
        self.queue.append(msg if isinstance(msg, bytes) else raw_cdr(msg))

    def __enter__(self) -> TakenImu:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def take_message(self, msg_type: Any, raw: bool) -> tuple[bytes, None] | None:
        return (self.queue.popleft(), None) if self.queue else None


def problems(node: Any) -> int:
    return sum(v for k, v in node._counters.items() if not k.startswith(("frames_", "match_", "poses_")))


class RssWatch:
    """Resident memory [MB] at the start, and its growth since."""

    def __init__(self) -> None:
        self.start = rss_mb()

    def growth(self) -> float:
        return rss_mb() - self.start


# --- overlay_renderer ------------------------------------------------------------------------------
CAM = small_camera()


@pytest.fixture(scope="module")
def overlay(context: Any) -> Iterator[Any]:
    from rock_tracking.nodes.overlay_renderer import OverlayRendererNode

    params = [
        Parameter("max_wait_s", value=0.0),
        Parameter("layer_wait_s", value=0.0),
        Parameter("layers", value=["planar", "template_edges"]),
    ]
    n = OverlayRendererNode(context=context, parameter_overrides=params)
    assert n._warm_done.wait(300)  # its warm-up thread (its memory is not the fuzz's)
    n._subscribe_images_when_ready()  # layer_wait_s 0: subscribes to the camera now (no timer runs here)
    n.published = []
    n.pub.publish = n.published.append  # serialized rgb8 bytes
    n.pub_jpeg.publish = lambda m: None
    n.pub.get_subscription_count = lambda: 1
    n.pub_jpeg.get_subscription_count = lambda: 1
    n.rss = RssWatch()
    try:
        yield n
    finally:
        n.destroy_node()


def _good_overlay_frame(node: Any, stamp: int) -> None:
    deliver(node, C.TOPIC_CAMERA_INFO, camera_to_info(CAM, stamp, C.FRAME_CAMERA))
    deliver(
        node,
        C.TOPIC_IMAGE,
        raw_cdr(array_to_image(np.full((CAM.height, CAM.width, 3), 90, np.uint8), "rgb8", stamp, C.FRAME_CAMERA)),
    )
    node.flush()


@pytest.mark.parametrize("camera_first", [False, True])
def test_overlay_known_crashers(overlay: Any, camera_first: bool) -> None:
    """A 0x0 image crashed draw_banner (cv2.putText); a 100000x100000 header with 1 KB of data made the node
    allocate 27.9 GiB for the stand-in frame.  Both are counted, shown as a bounded grey frame, and the next
    good frame is drawn."""
    if camera_first:
        deliver(overlay, C.TOPIC_CAMERA_INFO, camera_to_info(CAM, T0, C.FRAME_CAMERA))
    before = overlay.counter("bad_image_size")
    base = T0 + (1 + camera_first) * 10**10  # later than any frame shown before (older ones are dropped)
    for i, (w, h, n) in enumerate([(0, 0, 0), (100_000, 100_000, 1000), (0, 5, 0)]):
        msg = Image(width=w, height=h, encoding="rgb8", step=w * 3)
        msg.header.stamp = ns_to_stamp(base + i)
        msg.data = array.array("B", bytes(n))
        overlay.published.clear()
        rss = rss_mb()
        deliver(overlay, C.TOPIC_IMAGE, raw_cdr(msg))
        overlay.flush()
        assert rss_mb() - rss < 50, "the stand-in frame was sized by the header, not by the message"
        (out,) = [cdr_to_image(b) for b in overlay.published]
        assert out.width * out.height <= max(CAM.width * CAM.height, 64 * 48)
    assert overlay.counter("bad_image_size") == before + 3
    overlay.published.clear()
    _good_overlay_frame(overlay, base + 10**9)
    (out,) = [cdr_to_image(b) for b in overlay.published]
    assert (out.width, out.height) == (CAM.width, CAM.height)


@FUZZ
@given(data=st.data())
def test_overlay_survives_any_input_on_every_subscription(overlay: Any, data: st.DataObject) -> None:
    topic, payload = data.draw(
        st.one_of(
            st.tuples(st.just(C.TOPIC_IMAGE), image_cdr()),
            st.tuples(st.just(C.TOPIC_CAMERA_INFO), camera_infos()),
            st.tuples(st.just(C.TOPIC_CAMERA_POSE), poses()),
            st.tuples(st.just(C.TOPIC_CAMERA_POSE_STATUS), diagnostic_arrays()),
            st.tuples(st.sampled_from(sorted(C.MAP_LAYERS.values())), clouds()),
            st.tuples(st.just(C.TOPIC_TEMPLATE_EDGES), markers()),
        )
    )
    deliver(overlay, topic, payload)
    overlay.flush()


def test_overlay_compressed_path_survives_any_input(context: Any) -> None:
    """``image_transport: compressed``: random bytes, cut JPEG / PNG, and headers claiming 60000x60000 px."""
    from rock_tracking.nodes.overlay_renderer import OverlayRendererNode

    params = [
        Parameter("max_wait_s", value=0.0),
        Parameter("layer_wait_s", value=0.0),
        Parameter("image_transport", value="compressed"),
    ]
    n = OverlayRendererNode(context=context, parameter_overrides=params)
    try:
        assert n._warm_done.wait(300)  # its warm-up thread (its memory is not the decoder's)
        n._subscribe_images_when_ready()
        sent: list[bytes] = []
        n.pub.publish = sent.append
        n.pub.get_subscription_count = lambda: 1
        rss = rss_mb()

        @FUZZ
        @given(msg=compressed())
        def run(msg: CompressedImage) -> None:
            deliver(n, C.TOPIC_IMAGE_COMPRESSED, msg)
            n.flush()

        run()
        assert rss_mb() - rss < RSS_LIMIT_MB
        assert n.counter("bad_image") > 0
        sent.clear()
        import cv2

        good = CompressedImage(format="jpeg")
        good.header.stamp = ns_to_stamp(T0 + 5 * 10**9)
        good.data = array.array("B", cv2.imencode(".jpg", np.full((CAM.height, CAM.width, 3), 90, np.uint8))[1])
        deliver(n, C.TOPIC_CAMERA_INFO, camera_to_info(CAM, T0, C.FRAME_CAMERA))
        deliver(n, C.TOPIC_IMAGE_COMPRESSED, good)
        n.flush()
        assert [(v.width, v.height) for v in map(cdr_to_image, sent)] == [(CAM.width, CAM.height)]
    finally:
        n.destroy_node()


def test_overlay_after_the_fuzz_still_draws_and_memory_stayed_bounded(overlay: Any) -> None:
    """Runs after the fuzz above (same node): problems were counted, memory is bounded, good frames shown."""
    assert problems(overlay) > 0
    assert overlay.rss.growth() < RSS_LIMIT_MB, f"RSS grew {overlay.rss.growth():.0f} MB"
    overlay.published.clear()
    _good_overlay_frame(overlay, T0 + 50 * 10**9)
    (out,) = [cdr_to_image(b) for b in overlay.published]
    assert (out.width, out.height, out.encoding) == (CAM.width, CAM.height, "rgb8")


# --- edge_tracker ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tracker(context: Any, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    from rock_tracking.nodes.edge_tracker import EdgeTrackerNode

    scene, tpl = write_block_template(tmp_path_factory.mktemp("tpl") / "template.json", CAM)
    n = EdgeTrackerNode(
        context=context,
        parameter_overrides=[Parameter("template_path", value=str(tpl)), Parameter("debug_image", value=False)],
    )
    n._worker.stop()  # the per-frame path runs in this thread (drain), not concurrently
    assert n._warm_done.wait(300)  # its warm-up thread, then what the executor does after it (none runs here)
    n._subscribe_inputs()
    n.frames = block_frames(scene, CAM, 1)
    n.status = []
    n.pub_status.publish = lambda b: n.status.append(deserialize_message(b, DiagnosticArray))  # it publishes CDR
    n.pub_pose.publish = lambda m: None
    n.rss = RssWatch()
    try:
        yield n
    finally:
        n.destroy_node()


def _drain_tracker(node: Any) -> None:
    """What the worker does with the queued frames."""
    while node._queue:
        msg = node._queue.popleft()
        if node.tracker is not None:
            node.handle_frame(node.tracker, msg)


@FUZZ
@given(data=st.data())
def test_edge_tracker_survives_any_input_on_every_subscription(tracker: Any, data: st.DataObject) -> None:
    topic, payload = data.draw(
        st.one_of(
            st.tuples(st.just(C.TOPIC_IMAGE), image_cdr()),
            st.tuples(st.just(C.TOPIC_CAMERA_INFO), camera_infos()),
            st.tuples(st.just(C.TOPIC_PREDICTED_POSE), poses()),
        )
    )
    if topic == C.TOPIC_IMAGE and tracker.tracker is None:
        deliver(tracker, C.TOPIC_CAMERA_INFO, camera_to_info(CAM, T0, C.FRAME_CAMERA))
    deliver(tracker, topic, payload)
    _drain_tracker(tracker)


def test_edge_tracker_after_the_fuzz_still_tracks(tracker: Any) -> None:
    assert problems(tracker) > 0
    assert tracker.rss.growth() < RSS_LIMIT_MB
    tracker.status.clear()
    deliver(tracker, C.TOPIC_CAMERA_INFO, camera_to_info(CAM, T0, C.FRAME_CAMERA))
    deliver(tracker, C.TOPIC_IMAGE, raw_cdr(array_to_image(tracker.frames[0], "mono8", T0 + 7, C.FRAME_CAMERA)))
    _drain_tracker(tracker)
    (st_,) = tracker.status
    assert {kv.key: kv.value for kv in st_.status[0].values}["state"] in ("TRACKING", "WAITING_FOR_INIT", "LOST")


# --- vio_fallback ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def vio(context: Any, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    from rock_tracking.nodes.vio_fallback import VioFallbackNode

    scene, _ = write_block_template(tmp_path_factory.mktemp("tpl") / "template.json", CAM)
    n = VioFallbackNode(
        context=context, parameter_overrides=[Parameter("edge_wait_s", value=0.0), Parameter("frontend_nice", value=0)]
    )
    n._worker.stop()
    assert n._warm_done.wait(300)  # its warm-up thread, then what the executor does after it (none runs here)
    n._subscribe_inputs()
    n.imu_taken = n._imu_sub = TakenImu()
    n.frames = block_frames(scene, CAM, 1)
    n.status = []
    n.pub_status.publish = lambda b: n.status.append(deserialize_message(b, DiagnosticArray))  # it publishes CDR
    for pub in (n.pub_pose, n.pub_odom, n.pub_pred):
        pub.publish = lambda m: None
    n.rss = RssWatch()
    try:
        yield n
    finally:
        n.destroy_node()


def _drain_vio(node: Any) -> None:
    """What the worker does with the mailbox."""
    msg, node._mailbox = node._mailbox, None
    behind = list(node._behind)
    node._behind.clear()
    if msg is not None and node.core is not None:
        node.handle_frame(node.core, msg, behind)


@FUZZ
@given(data=st.data())
def test_vio_fallback_survives_any_input_on_every_subscription(vio: Any, data: st.DataObject) -> None:
    topic, payload = data.draw(
        st.one_of(
            st.tuples(st.just(C.TOPIC_IMAGE), image_cdr()),
            st.tuples(st.just(C.TOPIC_CAMERA_INFO), camera_infos()),
            st.tuples(st.just(C.TOPIC_IMU), imus()),
            st.tuples(st.just(C.TOPIC_EDGE_POSE), poses()),
            st.tuples(st.just(C.TOPIC_EDGE_STATUS), diagnostic_arrays()),
        )
    )
    if topic == C.TOPIC_IMAGE and vio.core is None:
        deliver(vio, C.TOPIC_CAMERA_INFO, camera_to_info(CAM, T0, C.FRAME_CAMERA))
    if topic == C.TOPIC_IMU:
        vio.imu_taken.put(payload)  # the worker takes it with the next frame
    else:
        deliver(vio, topic, payload)
    _drain_vio(vio)


def test_vio_fallback_after_the_fuzz_still_reports_poses(vio: Any) -> None:
    assert problems(vio) > 0
    assert vio.rss.growth() < RSS_LIMIT_MB
    vio.status.clear()
    deliver(vio, C.TOPIC_CAMERA_INFO, camera_to_info(CAM, T0, C.FRAME_CAMERA))
    deliver(vio, C.TOPIC_IMAGE, raw_cdr(array_to_image(vio.frames[0], "mono8", T0 + 3 * 10**9, C.FRAME_CAMERA)))
    _drain_vio(vio)
    assert len(vio.status) == 1, " ".join(f"{k}={v}" for k, v in sorted(vio._counters.items()))
    assert vio.status[0].status[0].values[0].key == "source"


def test_vio_fallback_restarts_a_core_no_frame_gets_through(vio: Any) -> None:
    """A core left in a state every frame fails on (NaN in the filter: integrated impossible IMU samples did
    this before they were rejected) is replaced after FAILED_FRAMES_RESTART frames; the next frame is
    processed instead of the VIO staying down for good."""
    from rock_geometry.errors import ConversionError
    from rock_tracking.nodes.vio_fallback import FAILED_FRAMES_RESTART

    broken = vio.core

    def fail(*_: Any) -> None:
        raise ConversionError("rotation matrix contains NaN or inf")

    broken.predict = fail
    restarts = vio.counter("vio_restarts")
    for k in range(FAILED_FRAMES_RESTART):
        deliver(vio, C.TOPIC_IMAGE, raw_cdr(array_to_image(vio.frames[0], "mono8", T0 + (5 + k) * 10**9, "cam")))
        _drain_vio(vio)
    assert vio.core is not broken and vio.counter("vio_restarts") == restarts + 1
    vio.status.clear()
    deliver(vio, C.TOPIC_IMAGE, raw_cdr(array_to_image(vio.frames[0], "mono8", T0 + 9 * 10**9, "cam")))
    _drain_vio(vio)
    assert len(vio.status) == 1


def test_impossible_imu_samples_are_rejected_and_counted(vio: Any) -> None:
    from sensor_msgs.msg import Imu

    before = vio.counter("bad_imu")
    for gyro, accel in [((6.7e16, 0.0, 0.0), (0.0, 0.0, 9.81)), ((0.0, 0.0, 0.0), (0.0, 4.7e16, 9.81))]:
        m = Imu()
        m.header.stamp = ns_to_stamp(T0 + 10 * 10**9)
        m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = gyro
        m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = accel
        n = len(vio._imu_t)
        vio.imu_taken.put(m)
        vio._take_imu()  # what the worker does on its next frame (or after 0.1 s without one)
        assert len(vio._imu_t) == n
    assert vio.counter("bad_imu") == before + 2


@pytest.mark.parametrize("which", ["tracker", "vio"])
def test_an_empty_image_is_a_counted_bad_image_for_the_pose_nodes(which: str, request: pytest.FixtureRequest) -> None:
    node = request.getfixturevalue(which)
    drain = _drain_tracker if which == "tracker" else _drain_vio
    deliver(node, C.TOPIC_CAMERA_INFO, camera_to_info(CAM, T0, C.FRAME_CAMERA))
    errors = {k: node.counter(k) for k in ("bad_image", "tracker_error", "vio_error")}
    msg = Image(width=0, height=0, encoding="mono8", step=0)
    msg.header.stamp = ns_to_stamp(T0 + 20 * 10**9)
    deliver(node, C.TOPIC_IMAGE, raw_cdr(msg))
    drain(node)
    assert {k: node.counter(k) - v for k, v in errors.items()} == {"bad_image": 1, "tracker_error": 0, "vio_error": 0}


# --- raw nodes: bag_recorder, topic_monitor ----------------------------------------------------------
@FUZZ
@given(blobs=st.lists(st.one_of(st.binary(max_size=300), image_cdr()), min_size=1, max_size=8))
def test_raw_nodes_take_any_bytes(raw_nodes: Any, blobs: list[bytes]) -> None:
    _rec, cb, mon = raw_nodes
    for b in blobs:
        cb(b, {"received_timestamp": T0, "source_timestamp": T0})
        mon._on_msg(mon.topic, b)


@pytest.fixture(scope="module")
def raw_nodes(context: Any, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    from rock_tracking.nodes.recorder import BagRecorder
    from rock_tracking.nodes.topic_monitor import TopicMonitor

    out = tmp_path_factory.mktemp("bag") / "bag"
    rec = BagRecorder(
        context=context,
        parameter_overrides=[Parameter("output", value=str(out)), Parameter("topics", value=["/fuzz/image"])],
    )
    rec.core.add_topic("/fuzz/image", "sensor_msgs/msg/Image", C.QOS_RELIABLE)
    cb = rec._callback_for("/fuzz/image")
    mon = TopicMonitor(context=context)
    mon.topic = "/fuzz/image"
    mon.arrivals[mon.topic], mon.latency[mon.topic] = deque(maxlen=100), deque(maxlen=100)
    mon.has_header[mon.topic] = True
    core = rec.core  # destroy_node closes the bag and clears rec.core
    try:
        yield rec, cb, mon
    finally:
        mon.destroy_node()
        rec.destroy_node()
        from rock_tracking.bag import open_bag

        with open_bag(out) as b:  # every byte string was recorded as it came
            assert sum(1 for _ in b.messages()) == core.stats.received


def test_vio_fallback_inputs_are_off_the_executor(vio: Any) -> None:
    """vio_fallback's executor node has no input subscription: camera frames, camera_info, the IMU and the edge
    tracker's results belong to its private inputs node, whose callbacks its worker runs (WorkerInbox)."""
    topics = (C.TOPIC_IMAGE, C.TOPIC_CAMERA_INFO, C.TOPIC_IMU, C.TOPIC_EDGE_POSE, C.TOPIC_EDGE_STATUS)
    assert not [s.topic_name for s in vio.subscriptions if s.topic_name.endswith(topics)]
    assert sorted(
        t for t in topics if any(s.topic_name.endswith("/" + t) for s in vio._inputs_node.subscriptions)
    ) == sorted(topics)
    assert [s.topic_name for s in vio._inbox.subscriptions][-1].endswith("/" + C.TOPIC_IMAGE)  # frames last


def test_vio_fallback_worker_counts_an_inbox_error_and_ends_once_stopped(vio: Any) -> None:
    """An rcl error while the worker takes its inputs is counted (vio_error), not raised (the worker lives on);
    when the node is being destroyed or the context is shut down, the worker ends instead."""

    class Broken:
        def take(self, timeout_s: float) -> int:
            raise RuntimeError("rcl wait set failed")

    real, stopped = vio._inbox, vio._worker.stop_requested
    vio._inbox, vio._worker.stop_requested = Broken(), False
    try:
        before = vio.counter("vio_error")
        assert vio._take_inputs(0.0) == 0
        assert vio.counter("vio_error") == before + 1 and not vio._worker.stop_requested
        vio._worker.stop_requested = True
        assert vio._take_inputs(0.0) == 0 and vio.counter("vio_error") == before + 1
    finally:
        vio._inbox, vio._worker.stop_requested = real, stopped
