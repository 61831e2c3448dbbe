"""Live TF (issue 26 part 1): the workspace tf2_msgs build, the tf_publisher node, the fallback without it,
and the player skipping topics it cannot load (part 3)."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation

from rock_geometry.errors import ConfigError
from rock_msgs_py import contract as C
from rock_msgs_py.node_base import to_qos
from rock_tracking import tf_frames
from rock_tracking.bag.msgdef import qos_to_yaml

STORE = get_typestore(Stores.ROS2_JAZZY)
T0 = 1_700_000_000_000_000_000
N_PLAYED = 12
ORIGIN = [244398.25, 6010935.5, 812.125]  # UTM-sized: float64 all the way


def _tf2_msgs() -> Any:
    try:
        import tf2_msgs.msg

        return tf2_msgs.msg
    except ImportError:
        status = Path(sys.prefix) / "share" / "rockar" / "tf2_msgs.status"
        why = status.read_text().strip() if status.is_file() else "no status file"
        pytest.skip(f"tf2_msgs was not built by the bootstrap ({why}); the fallback tests still run")


@pytest.fixture
def no_tf2_msgs(tmp_path: Path) -> str:
    """A PYTHONPATH entry under which ``import tf2_msgs`` fails, as on a machine without the build."""
    shadow = tmp_path / "no_tf2_msgs" / "tf2_msgs"
    shadow.mkdir(parents=True)
    (shadow / "__init__.py").write_text("raise ImportError('tf2_msgs is not built (test shadow)')\n")
    return str(shadow.parent)


def _random_rigid(rng: np.random.Generator) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T[:3, 3] = rng.normal(size=3) * 0.05
    return T


# ----------------------------------------------------------------------------- the build
def test_built_tf2_msgs_type_hashes_equal_the_jazzy_typestore() -> None:
    _tf2_msgs()
    from ament_index_python.packages import get_package_share_directory

    share = Path(get_package_share_directory("tf2_msgs"))
    for name in ("TFMessage", "TF2Error"):
        full = f"tf2_msgs/msg/{name}"
        hashes = json.loads((share / "msg" / f"{name}.json").read_text())["type_hashes"]
        built = next(h["hash_string"] for h in hashes if h["type_name"] == full)
        assert built == STORE.hash_rihs01(full), name
    # what the middleware advertises for the built type support
    import rclpy
    from tf2_msgs.msg import TFMessage

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=230)
    try:
        node = rclpy.create_node("tf_hash_probe", context=ctx)
        node.create_publisher(TFMessage, "/tf_hash_probe", 1)
        (info,) = node.get_publishers_info_by_topic("/tf_hash_probe")
        assert str(info.topic_type_hash) == STORE.hash_rihs01("tf2_msgs/msg/TFMessage")
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


# ------------------------------------------------------------------------------ the core
def test_frame_transforms_core() -> None:
    rng = np.random.default_rng(26)
    T = _random_rigid(rng)
    tr = tf_frames.camera_to_imu(T)
    assert (tr.parent, tr.child) == (C.FRAME_CAMERA, C.FRAME_IMU)
    np.testing.assert_allclose(tr.matrix(), T, atol=1e-12)
    s = tf_frames.survey_to_slope(ORIGIN)
    assert (s.parent, s.child, s.translation, s.rotation) == ("survey", "slope", tuple(ORIGIN), (0.0, 0.0, 0.0, 1.0))
    bad = T.copy()
    bad[0, 0] += 0.1
    with pytest.raises(ConfigError, match="rigid"):
        tf_frames.camera_to_imu(bad)
    with pytest.raises(ConfigError, match="16 numbers"):
        tf_frames.camera_to_imu([1.0, 0.0])
    with pytest.raises(ConfigError, match="finite"):
        tf_frames.survey_to_slope([0.0, float("nan"), 0.0])
    assert tf_frames.pose_transform("slope", (0.0, 0.0, float("nan")), (0.0, 0.0, 0.0, 1.0)) is None
    assert tf_frames.pose_transform("slope", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 2.0)) is None


def test_fallback_tf_cdr_equals_rclpy_serialization() -> None:
    """The typestore-written /tf of the fallback is byte-identical to what the built tf2_msgs serializes."""
    rng = np.random.default_rng(7)
    items = [(T0 + 5, tf_frames.camera_to_imu(_random_rigid(rng))), (T0, tf_frames.survey_to_slope(ORIGIN))]
    data = tf_frames.tf_message_cdr(items)
    msg = STORE.deserialize_cdr(data, tf_frames.TF_MSGTYPE)
    assert [t.child_frame_id for t in msg.transforms] == ["imu", "slope"]
    assert msg.transforms[1].transform.translation.x == ORIGIN[0]
    msgs = _tf2_msgs()
    from builtin_interfaces.msg import Time
    from rclpy.serialization import deserialize_message, serialize_message

    from rock_tracking.nodes.tf_publisher import to_transform_stamped

    ros = msgs.TFMessage()
    for stamp_ns, tr in items:
        sec, nsec = divmod(stamp_ns, 10**9)
        ros.transforms.append(to_transform_stamped(tr, Time(sec=sec, nanosec=nsec)))
    # same length and fields both ways (rclpy leaves its alignment padding bytes uninitialised)
    ours_by_rclpy = deserialize_message(data, msgs.TFMessage)
    assert len(serialize_message(ros)) == len(data)
    assert ours_by_rclpy == ros
    assert STORE.deserialize_cdr(serialize_message(ros), tf_frames.TF_MSGTYPE) == msg


def test_origin_from_template(tmp_path: Path) -> None:
    p = tmp_path / "template.json"
    p.write_text(json.dumps({"format_version": 1, "origin": ORIGIN}))
    assert tf_frames.origin_from_template(p).tolist() == ORIGIN
    p.write_text(json.dumps({"format_version": 2, "origin": ORIGIN}))
    with pytest.raises(ConfigError, match="format_version"):
        tf_frames.origin_from_template(p)


# ------------------------------------------------------------------------------ the graph
def _output(proc: Any) -> str:
    from conftest import stop_with_output

    return "".join(x or "" for x in stop_with_output(proc))


def _tf_node(extra: list[str]) -> list[str]:
    return [sys.executable, "-m", "rock_tracking.nodes.tf_publisher", "--ros-args", *extra]


@pytest.mark.graph
def test_tf_publisher_matches_the_pose_topic_and_calibration(
    tmp_path: Path, spawn: Any, ros_probe: Any, ros_process_env: dict[str, str]
) -> None:
    msgs = _tf2_msgs()
    import rclpy
    from geometry_msgs.msg import PoseWithCovarianceStamped

    template = tmp_path / "template.json"
    template.write_text(json.dumps({"format_version": 1, "origin": ORIGIN}))
    rng = np.random.default_rng(3)
    T_camera_imu = _random_rigid(rng)
    # the VIO owns the calibration: a stand-in node of that name offering its T_camera_imu parameter
    vio = rclpy.create_node("vio_fallback", context=ros_probe.context)
    vio.declare_parameter("T_camera_imu", [float(v) for v in T_camera_imu.ravel()])
    ros_probe.executor.add_node(vio)
    tf_box = ros_probe.subscribe(C.TOPIC_TF, msgs.TFMessage, to_qos(C.QOS_TF))
    static_box = ros_probe.subscribe(C.TOPIC_TF_STATIC, msgs.TFMessage, to_qos(C.QOS_TF_STATIC))
    pub = ros_probe.node.create_publisher(PoseWithCovarianceStamped, C.TOPIC_CAMERA_POSE, to_qos(C.QOS_RELIABLE))
    proc = spawn(_tf_node(["-p", f"template_path:={template}", "-p", "calibration_node:=vio_fallback"]))
    ros_probe.wait_for(lambda: pub.get_subscription_count() >= 1 or proc.poll() is not None, timeout=30)
    assert proc.poll() is None, proc.stdout.read()

    sent: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
    for i in range(20):
        T = _random_rigid(rng)
        T[:3, 3] += ORIGIN[:3] if i % 2 else 0.0  # large and small coordinates
        q = Rotation.from_matrix(T[:3, :3]).as_quat()
        msg = PoseWithCovarianceStamped()
        msg.header.frame_id = C.FRAME_SLOPE
        msg.header.stamp.sec, msg.header.stamp.nanosec = 1000 + i, 123456789
        p, o = msg.pose.pose.position, msg.pose.pose.orientation
        p.x, p.y, p.z = (float(v) for v in T[:3, 3])
        o.x, o.y, o.z, o.w = (float(v) for v in q)
        sent[(1000 + i, 123456789)] = (np.array([p.x, p.y, p.z]), np.array([o.x, o.y, o.z, o.w]))
        pub.publish(msg)
        if i == 0:  # until both ends have matched (discovery), repeat the first pose
            deadline = time.monotonic() + 30
            while not tf_box and time.monotonic() < deadline and proc.poll() is None:
                pub.publish(msg)
                time.sleep(0.05)
            assert tf_box, _output(proc)
        # one pose at a time: the node's pose subscription keeps a short history, and on a busy machine a
        # burst could overrun it before its callback runs (what is checked is each transform, not the burst)
        ros_probe.wait_for(lambda n=1000 + i: any(m.transforms[0].header.stamp.sec == n for m in tf_box), timeout=30)
    assert len({m.transforms[0].header.stamp.sec for m in tf_box}) == 20
    for m in tf_box:
        (t,) = m.transforms
        assert (t.header.frame_id, t.child_frame_id) == ("slope", "camera_optical")
        pos, quat = sent[(t.header.stamp.sec, t.header.stamp.nanosec)]
        tr, rot = t.transform.translation, t.transform.rotation
        np.testing.assert_allclose([tr.x, tr.y, tr.z], pos, rtol=0, atol=1e-9)
        np.testing.assert_allclose([rot.x, rot.y, rot.z, rot.w], quat, rtol=0, atol=1e-9)

    def static_complete() -> dict[str, Any] | None:
        if not static_box:
            return None
        frames = {t.child_frame_id: t for t in static_box[-1].transforms}
        return frames if {"slope", "imu"} <= set(frames) else None

    frames = ros_probe.wait_for(static_complete, timeout=20)
    s = frames["slope"]
    assert s.header.frame_id == "survey"
    assert [s.transform.translation.x, s.transform.translation.y, s.transform.translation.z] == ORIGIN
    imu = frames["imu"]
    assert imu.header.frame_id == "camera_optical"
    r, tr = imu.transform.rotation, imu.transform.translation
    got = tf_frames.FrameTransform("camera_optical", "imu", (tr.x, tr.y, tr.z), (r.x, r.y, r.z, r.w)).matrix()
    np.testing.assert_allclose(got, T_camera_imu, rtol=0, atol=1e-9)
    # a late subscriber still gets the latched static transforms
    late = ros_probe.subscribe("/tf_static", msgs.TFMessage, to_qos(C.QOS_TF_STATIC))
    ros_probe.wait_for(lambda: late, timeout=30)


# ------------------------------------------------------------------------------ the player
def _bag_with_tf(path: Path, n: int) -> None:
    pose_t = "geometry_msgs/msg/PoseStamped"
    T = STORE.types
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        from rosbags.rosbag2.metadata import parse_qos

        c_pose = w.add_connection(
            "/rock/ground_truth/camera_pose",
            pose_t,
            typestore=STORE,
            offered_qos_profiles=parse_qos(qos_to_yaml(C.QOS_RELIABLE)),
        )
        c_tf = w.add_connection(
            "/tf", tf_frames.TF_MSGTYPE, typestore=STORE, offered_qos_profiles=parse_qos(qos_to_yaml(C.QOS_TF))
        )
        for i in range(n):
            t = T0 + i * 100_000_000
            stamp = T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9)
            pose = T[pose_t](
                header=T["std_msgs/msg/Header"](stamp=stamp, frame_id="slope"),
                pose=T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](x=float(i), y=0.0, z=0.0),
                    orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                ),
            )
            w.write(c_pose, t, STORE.serialize_cdr(pose, pose_t))
            tr = tf_frames.FrameTransform("slope", "camera_optical", (float(i), 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
            w.write(c_tf, t + 1, tf_frames.tf_message_cdr([(t, tr)]))


@pytest.mark.graph
def test_player_skips_topics_it_cannot_load(
    tmp_path: Path, no_tf2_msgs: str, spawn: Any, ros_probe: Any, ros_env: dict[str, str]
) -> None:
    """A third-party bag with /tf played where tf2_msgs is missing: /tf is skipped (and named), the rest plays."""
    from geometry_msgs.msg import PoseStamped

    bag = tmp_path / "third_party"
    _bag_with_tf(bag, N_PLAYED)
    env = dict(ros_env, PYTHONPATH=f"{no_tf2_msgs}:{ros_env.get('PYTHONPATH', '')}")
    poses = ros_probe.subscribe("rock/ground_truth/camera_pose", PoseStamped, to_qos(C.QOS_RELIABLE))
    cmd = [
        sys.executable,
        "-m",
        "rock_tracking.nodes.player",
        "--ros-args",
        "-p",
        f"bag:={bag}",
        "-p",
        "wait_for_subscribers:=1",
        "-p",
        "start_delay_s:=0.3",
        "-p",
        "linger_s:=0.2",
    ]
    proc = spawn(cmd, env=env)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0, out
    ros_probe.wait_for(lambda: len(poses) == N_PLAYED, timeout=10)
    assert [p.pose.position.x for p in poses] == [float(i) for i in range(N_PLAYED)]
    assert "skipping 1 topic(s)" in out and "/tf" in out and "tf2_msgs/msg/TFMessage" in out


# ---------------------------------------------------------------------------- the fallback
@pytest.mark.graph
def test_fallback_recording_synthesises_tf_from_poses(
    tmp_path: Path, no_tf2_msgs: str, spawn: Any, ros_probe: Any, ros_env: dict[str, str]
) -> None:
    """No tf2_msgs anywhere (tf_publisher and recorder): the bag still gets /tf (= the poses, 1e-9) and
    /tf_static (survey -> slope, camera_optical -> imu from tf_publisher's parameters)."""
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rosbags.highlevel import AnyReader

    from conftest import stop_process

    env = dict(ros_env, PYTHONPATH=f"{no_tf2_msgs}:{ros_env.get('PYTHONPATH', '')}")
    rng = np.random.default_rng(11)
    T_ci = _random_rigid(rng)
    T_arg = "[" + ",".join(repr(float(v)) for v in T_ci.ravel()) + "]"
    origin_arg = "[" + ",".join(repr(v) for v in ORIGIN) + "]"
    tfp = spawn(
        _tf_node(["-p", "calibration_node:=''", "-p", f"T_camera_imu:={T_arg}", "-p", f"origin:={origin_arg}"]), env=env
    )
    bag = tmp_path / "fallback"
    rec = spawn(
        [
            sys.executable,
            "-m",
            "rock_tracking.nodes.recorder",
            "--ros-args",
            "-p",
            f"output:={bag}",
            "-p",
            "topics:=[rock/camera_pose, /tf, /tf_static]",
        ],
        env=env,
    )
    pub = ros_probe.node.create_publisher(PoseWithCovarianceStamped, C.TOPIC_CAMERA_POSE, to_qos(C.QOS_RELIABLE))
    from diagnostic_msgs.msg import DiagnosticArray

    diags = ros_probe.subscribe("diagnostics", DiagnosticArray, to_qos(C.QOS_RELIABLE))

    def recorder_value(key: str) -> str | None:  # the newest report of the key (its counts grow)
        for m in reversed(list(diags)):
            for st in m.status:
                if "bag_recorder" in st.name:
                    for kv in st.values:
                        if kv.key == key:
                            return kv.value
        return None

    # the recorder subscribes once it sees this publisher (tf_publisher without tf2_msgs subscribes nothing)
    ros_probe.wait_for(lambda: pub.get_subscription_count() >= 1 or rec.poll() is not None, timeout=30)
    assert rec.poll() is None, _output(rec)
    sent = {}
    for i in range(10):
        msg = PoseWithCovarianceStamped()
        msg.header.frame_id = "slope"
        msg.header.stamp.sec, msg.header.stamp.nanosec = 2000 + i, 5
        q = Rotation.random(random_state=rng).as_quat()
        p = rng.normal(size=3) * 100
        msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z = (float(v) for v in p)
        o = msg.pose.pose.orientation
        o.x, o.y, o.z, o.w = (float(v) for v in q)
        sent[2000 + i] = np.r_[p, q]
        pub.publish(msg)
    assert pub.wait_for_all_acked(rclpy_duration(10.0))
    # /tf_static comes from tf_publisher's parameter service; /tf from each recorded pose
    ros_probe.wait_for(lambda: recorder_value("tf_static_synthesised") and recorder_value("tf_synthesised") == "10")

    # tf_publisher stays up without tf2_msgs and says so (no /tf publisher); its 1 Hz diagnostics are waited for
    def tf_states() -> list[str]:
        return [
            kv.value
            for m in list(diags)
            for st in m.status
            if "tf_publisher" in st.name
            for kv in st.values
            if kv.key == "tf"
        ]

    tf_state = ros_probe.wait_for(tf_states, timeout=20)
    assert tf_state and tf_state[-1].startswith("unavailable") and "docs/tf.md" in tf_state[-1]
    assert not ros_probe.node.get_publishers_info_by_topic("/tf")
    assert stop_process(rec) == 0 and tfp.poll() is None
    with AnyReader([bag]) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert {"/rock/camera_pose", "/tf", "/tf_static"} <= set(conns)
        tfs = [reader.deserialize(d, c.msgtype) for c, _, d in reader.messages([conns["/tf"]])]
        static = [reader.deserialize(d, c.msgtype) for c, _, d in reader.messages([conns["/tf_static"]])]
    got = {}
    for m in tfs:
        (t,) = m.transforms
        assert (t.header.frame_id, t.child_frame_id) == ("slope", "camera_optical")
        tr, r = t.transform.translation, t.transform.rotation
        got[t.header.stamp.sec] = np.array([tr.x, tr.y, tr.z, r.x, r.y, r.z, r.w])
    assert set(got) == set(sent)
    for k, v in sent.items():
        np.testing.assert_allclose(got[k], v, rtol=0, atol=1e-9)
    frames = {t.child_frame_id: t for t in static[-1].transforms}
    s = frames["slope"].transform.translation
    assert [s.x, s.y, s.z] == ORIGIN and frames["slope"].header.frame_id == "survey"
    r, tr = frames["imu"].transform.rotation, frames["imu"].transform.translation
    got_T = tf_frames.FrameTransform("camera_optical", "imu", (tr.x, tr.y, tr.z), (r.x, r.y, r.z, r.w)).matrix()
    np.testing.assert_allclose(got_T, T_ci, rtol=0, atol=1e-9)


def rclpy_duration(seconds: float) -> Any:
    from rclpy.duration import Duration

    return Duration(seconds=seconds)


def test_tf_publisher_bytes_to_bytes_equal_rclpy() -> None:
    """The tf publisher's raw path: a pose's fields read from its CDR, and /tf written as CDR, agree with rclpy
    (and, padding included, with the typestore writer), for frame names of every length modulo the alignment."""
    msgs = _tf2_msgs()
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rclpy.serialization import deserialize_message, serialize_message

    from rock_tracking.nodes.tf_publisher import pose_cdr_fields, tf_message_cdr, to_transform_stamped

    rng = np.random.default_rng(11)
    for frame in ("", "s", "sl", "slo", "slope", "slope_frame_x"):
        pose = PoseWithCovarianceStamped()
        pose.header.stamp = Time(sec=1_700_000_123, nanosec=456_789)
        pose.header.frame_id = frame
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        p = rng.normal(size=3) * 10
        pose.pose.pose.position.x, pose.pose.pose.position.y, pose.pose.pose.position.z = map(float, p)
        o = pose.pose.pose.orientation
        o.x, o.y, o.z, o.w = map(float, q)
        pose.pose.covariance = [float(v) for v in rng.normal(size=36)]
        sec, nsec, got_frame, pos, rot = pose_cdr_fields(serialize_message(pose))
        assert (sec, nsec, got_frame) == (1_700_000_123, 456_789, frame)
        assert pos == tuple(p) and rot == tuple(q)
        tr = tf_frames.pose_transform(got_frame, pos, rot)
        assert tr is not None
        data = tf_message_cdr([(sec, nsec, tr)])
        ros = msgs.TFMessage(transforms=[to_transform_stamped(tr, pose.header.stamp)])
        assert deserialize_message(data, msgs.TFMessage) == ros
        assert len(data) == len(serialize_message(ros))
        assert data == tf_frames.tf_message_cdr([(sec * 10**9 + nsec, tr)])
    with pytest.raises(ValueError, match="CDR header"):
        pose_cdr_fields(b"\x01\x02")
    with pytest.raises(ValueError, match="truncated"):
        pose_cdr_fields(serialize_message(PoseWithCovarianceStamped())[:40])


def test_parameter_fetch_asks_again_when_a_reply_is_lost() -> None:
    """A GetParameters request whose reply never comes (DDS drops it when the service's reply writer has not
    matched the client yet) is dropped after ``answer_timeout_s`` and sent again; the answer to the second
    one is delivered once."""
    from rcl_interfaces.msg import ParameterType, ParameterValue
    from rcl_interfaces.srv import GetParameters

    from rock_tracking.nodes.tf_fallback import ParameterFetch

    class Future:
        def __init__(self) -> None:
            self.callbacks: list[Any] = []
            self.response: Any = None

        def add_done_callback(self, cb: Any) -> None:
            self.callbacks.append(cb)

        def result(self) -> Any:
            return self.response

        def complete(self, response: Any) -> None:
            self.response = response
            for cb in self.callbacks:
                cb(self)

    class Client:
        def __init__(self) -> None:
            self.sent: list[Future] = []
            self.removed: list[Future] = []

        def service_is_ready(self) -> bool:
            return True

        def call_async(self, request: Any) -> Future:
            self.sent.append(Future())
            return self.sent[-1]

        def remove_pending_request(self, future: Future) -> None:
            self.removed.append(future)

    class Timer:
        def cancel(self) -> None:
            self.cancelled = True

    class Node:
        def __init__(self) -> None:
            self.client, self.timer = Client(), Timer()

        def create_client(self, srv_type: Any, name: str) -> Client:
            assert srv_type is GetParameters and name == "tf_publisher/get_parameters"
            return self.client

        def create_timer(self, period: float, cb: Any) -> Timer:
            self.tick = cb
            return self.timer

    node, got = Node(), []
    ParameterFetch(node, "tf_publisher", ["origin"], got.append, retry_s=0.5, answer_timeout_s=1.5)
    node.tick()
    assert len(node.client.sent) == 1
    node.tick()
    node.tick()
    assert len(node.client.sent) == 1 and not node.client.removed  # still waiting (1.0 s < 1.5 s)
    node.tick()
    assert node.client.removed == node.client.sent[:1] and len(node.client.sent) == 2  # lost: asked again
    reply = GetParameters.Response(
        values=[ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=[1.0, 2.0, 3.0])]
    )
    node.client.sent[1].complete(reply)
    assert got == [{"origin": [1.0, 2.0, 3.0]}] and node.timer.cancelled
    node.tick()
    assert len(node.client.sent) == 2 and len(got) == 1
