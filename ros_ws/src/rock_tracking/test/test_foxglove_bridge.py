"""Foxglove bridge: a protocol client sees the channels, subscribes and decodes what the graph sends.

Core tests (no ROS graph): the SDK server of :class:`FoxgloveBridge` on a free loopback port, a client that
speaks ``foxglove.websocket.v1`` (:mod:`foxglove_client`), every message decoded from the advertised schema
and compared with what was logged; the token relay of the remote mode.  The node's own test (ROS graph)
is at the end.
"""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from foxglove_client import FoxgloveClient
from websockets.exceptions import InvalidStatus

from conftest import stop_process
from rock_geometry.errors import ConfigError, ConversionError
from rock_geometry.pose import se3_exp
from rock_tracking.foxglove import FoxgloveBridge, TokenRelay, plan_binding
from rock_tracking.foxglove import convert as fc

T0 = 1_700_000_000_123_456_789


def _cloud(n: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "xyz": rng.normal(0, 20, (n, 3)).astype(np.float32),
        "rgb": rng.integers(0, 256, (n, 3), dtype=np.uint8),
        "set_id": rng.integers(-1, 4, n).astype(np.float32),
    }


def _unpack_cloud(msg) -> dict[str, np.ndarray]:
    """PointCloud protobuf -> field arrays, through the offsets and types the message declares."""
    types = {1: np.uint8, 7: np.float32, 8: np.float64, 6: np.int32}
    dt = np.dtype(
        {
            "names": [f.name for f in msg.fields],
            "formats": [types[f.type] for f in msg.fields],
            "offsets": [f.offset for f in msg.fields],
            "itemsize": msg.point_stride,
        }
    )
    return np.frombuffer(msg.data, dtype=dt)


def _wait(client: FoxgloveClient, bridge: FoxgloveBridge, topics: list[str], timeout: float = 10.0) -> None:
    end = time.monotonic() + timeout
    while not all(client.messages.get(t) for t in topics):
        if time.monotonic() > end:
            raise AssertionError(f"no messages on {[t for t in topics if not client.messages.get(t)]}")
        bridge.poll()
        client.pump(0.05)


def test_client_subscribes_and_decodes_every_kind() -> None:
    pytest.importorskip("rclpy")
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.serialization import deserialize_message, serialize_message

    from rock_tracking.bag.msgdef import message_definition

    bridge = FoxgloveBridge(port=0)
    try:
        # latched things logged before anyone connects: a late client must still get them
        cloud = _cloud(500, seed=3)
        bridge.log("/rock/map/joint_sets", "cloud", fc.point_cloud(cloud, T0, "slope"), T0, latched=True)
        segs = np.random.default_rng(4).normal(0, 5, (7, 2, 3))
        bridge.log("/rock/template/edges", "scene", fc.scene_lines(segs, T0, "slope"), T0, latched=True)
        origin = np.array([244398.125, 6010935.5, 112.25])
        static = fc.frame_transforms([("survey", "slope", fc.survey_transform(origin))], T0)
        bridge.log("/tf_static", "tf", static, T0, latched=True)
        for topic, kind in [("/rock/camera_pose", "pose"), ("/tf", "tf"), ("/rock/overlay/image/compressed", "image")]:
            bridge.advertise(topic, kind)
        diag = DiagnosticArray(status=[DiagnosticStatus(name="/edge_tracker", message="ok", level=b"\x00")])
        cdr = serialize_message(diag)
        bridge.log_cdr(
            "/diagnostics",
            "diagnostic_msgs/msg/DiagnosticArray",
            message_definition("diagnostic_msgs/msg/DiagnosticArray"),
            cdr,
            T0,
        )

        client = FoxgloveClient(f"ws://127.0.0.1:{bridge.port}/")
        topics = [
            "/rock/map/joint_sets",
            "/rock/template/edges",
            "/tf_static",
            "/rock/camera_pose",
            "/tf",
            "/rock/overlay/image/compressed",
            "/diagnostics",
        ]
        client.wait_channels(topics)
        assert client.server_info is not None and client.server_info["name"] == "rockar"
        client.subscribe(topics)
        # wait for the server to register the subscriptions (the latched re-send needs them)
        end = time.monotonic() + 10
        while not all(bridge.subscribed(t) for t in topics[:3]) and time.monotonic() < end:
            client.pump(0.02)
        T = se3_exp(np.array([0.3, -0.2, 0.1, 12.0, -3.5, 40.25]))
        jpeg = bytes(range(256)) * 3
        t1 = T0 + 33_000_000
        _wait_live = time.monotonic() + 10
        while not all(client.messages.get(t) for t in topics) and time.monotonic() < _wait_live:
            bridge.log("/rock/camera_pose", "pose", fc.pose_in_frame(T, t1, "slope"), t1)
            bridge.log("/tf", "tf", fc.frame_transforms([("slope", "camera_optical", T)], t1), t1)
            bridge.log(
                "/rock/overlay/image/compressed",
                "image",
                fc.compressed_image(jpeg, t1, "camera_optical", "rgb8; jpeg compressed bgr8"),
                t1,
            )
            bridge.log_cdr("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", "", cdr, t1)
            bridge.poll()
            client.pump(0.05)
        _wait(client, bridge, topics, timeout=1.0)

        # maps: every point, its colour and its set, at the declared offsets
        got = _unpack_cloud(client.decode(topics[0], client.messages[topics[0]][-1][1]))
        assert {"red", "green", "blue", "alpha", "set_id"} <= set(got.dtype.names)
        np.testing.assert_array_equal(np.stack([got["x"], got["y"], got["z"]], 1), cloud["xyz"])
        np.testing.assert_array_equal(np.stack([got["red"], got["green"], got["blue"]], 1), cloud["rgb"])
        np.testing.assert_array_equal(got["set_id"], cloud["set_id"])
        # template edges: one LINE_LIST with the segment end points
        scene = client.decode(topics[1], client.messages[topics[1]][-1][1])
        line = scene.entities[0].lines[0]
        pts = np.array([[p.x, p.y, p.z] for p in line.points])
        np.testing.assert_allclose(pts, segs.reshape(-1, 3), atol=0)
        assert scene.entities[0].frame_id == "slope" and line.type == 2  # LINE_LIST
        # static TF survey -> slope: the origin in float64
        st = client.decode(topics[2], client.messages[topics[2]][-1][1]).transforms[0]
        assert (st.parent_frame_id, st.child_frame_id) == ("survey", "slope")
        assert (st.translation.x, st.translation.y, st.translation.z) == tuple(origin)
        # pose and live TF equal the logged T_slope_camera
        from rock_geometry.pose import quat_to_matrix

        pose = client.decode(topics[3], client.messages[topics[3]][-1][1])
        tf = client.decode(topics[4], client.messages[topics[4]][-1][1]).transforms[0]
        for p, q in [(pose.pose.position, pose.pose.orientation), (tf.translation, tf.rotation)]:
            M = np.eye(4)
            M[:3, :3] = quat_to_matrix([q.x, q.y, q.z, q.w])
            M[:3, 3] = [p.x, p.y, p.z]
            np.testing.assert_allclose(M, T, atol=1e-12)
        assert (tf.parent_frame_id, tf.child_frame_id) == ("slope", "camera_optical")
        log_time, _payload = client.messages[topics[3]][-1]
        assert log_time == t1 and pose.timestamp.seconds * 10**9 + pose.timestamp.nanos == t1
        img = client.decode(topics[5], client.messages[topics[5]][-1][1])
        assert img.data == jpeg and img.format == "jpeg" and img.frame_id == "camera_optical"
        # diagnostics: the ROS message itself, schema ros2msg, payload CDR, as rosbridge-style viewers expect
        ch = client.channels["/diagnostics"]
        assert (ch["encoding"], ch["schemaName"], ch["schemaEncoding"]) == (
            "cdr",
            "diagnostic_msgs/msg/DiagnosticArray",
            "ros2msg",
        )
        back = deserialize_message(client.messages["/diagnostics"][-1][1], DiagnosticArray)
        assert back.status[0].name == "/edge_tracker"
        client.close()
    finally:
        bridge.stop()


def test_conversions_reject_bad_input() -> None:
    with pytest.raises(Exception, match="NaN"):
        fc.pose_in_frame(np.full((4, 4), np.nan), T0, "slope")
    with pytest.raises(ConversionError, match="xyz"):
        fc.point_cloud({"xyz": np.zeros((3, 2))}, T0, "slope")
    with pytest.raises(ConversionError, match="format"):
        fc.compressed_image(b"x", T0, "c", "tiff")
    with pytest.raises(ConversionError, match="origin"):
        fc.survey_transform([1.0, np.inf, 0.0])


def test_read_origin(tmp_path: Path) -> None:
    from rock_tracking.nodes.foxglove_bridge import read_origin

    assert read_origin("") is None
    (tmp_path / "susceptibility.json").write_text(json.dumps({"origin": [1.5, 2.25, -3.0]}))
    assert read_origin(str(tmp_path)).tolist() == [1.5, 2.25, -3.0]  # a directory: its output JSON
    (tmp_path / "x.json").write_text("{}")
    with pytest.raises(ConfigError, match="no 'origin'"):
        read_origin(str(tmp_path / "x.json"))
    with pytest.raises(ConfigError, match="cannot read"):
        read_origin(str(tmp_path / "missing.json"))


def test_port_in_use_is_a_clear_error() -> None:
    first = FoxgloveBridge(port=0)
    try:
        with pytest.raises(ConfigError, match=f"127.0.0.1:{first.port}.*port parameter"):
            FoxgloveBridge(port=first.port)
    finally:
        first.stop()


def test_loopback_unless_the_remote_switch(tmp_path: Path) -> None:
    b = plan_binding({}, 8765, "0.0.0.0", str(tmp_path / "token"))
    assert (b.sdk_host, b.sdk_port, b.remote, b.token) == ("127.0.0.1", 8765, False, "")
    assert not (tmp_path / "token").exists()  # no token made while nothing is remote
    r = plan_binding({"ROCKAR_REMOTE": "1"}, 8765, "0.0.0.0", str(tmp_path / "token"))
    assert (r.sdk_host, r.sdk_port, r.relay_host, r.relay_port) == ("127.0.0.1", 0, "0.0.0.0", 8765)
    assert len(r.token) >= 16 and (tmp_path / "token").read_text().strip() == r.token
    assert (tmp_path / "token").stat().st_mode & 0o077 == 0
    assert plan_binding({"ROS_STATIC_PEERS": "10.0.0.2"}, 1, "0.0.0.0", str(tmp_path / "token")).token == r.token
    with pytest.raises(ConfigError, match="at least 16"):
        plan_binding({"ROCKAR_REMOTE": "1", "ROCKAR_FOXGLOVE_TOKEN": "short"}, 1, "0.0.0.0", "")


def test_token_relay_refuses_without_the_token() -> None:
    bridge = FoxgloveBridge(port=0)
    token = "t" * 10 + "-secret-0123456789"
    relay = TokenRelay("127.0.0.1", 0, bridge.port, token)
    try:
        for url in (f"ws://127.0.0.1:{relay.port}/", f"ws://127.0.0.1:{relay.port}/?token=wrong-{token}"):
            with pytest.raises(InvalidStatus) as err:
                FoxgloveClient(url)
            assert err.value.response.status_code == 401
        assert relay.rejected == 2
        bridge.advertise("/rock/camera_pose", "pose")
        for kwargs, url in [
            ({}, f"ws://127.0.0.1:{relay.port}/?token={token}"),
            ({"additional_headers": {"Authorization": f"Bearer {token}"}}, f"ws://127.0.0.1:{relay.port}/"),
        ]:
            client = FoxgloveClient(url, **kwargs)
            client.wait_channels(["/rock/camera_pose"])
            client.subscribe(["/rock/camera_pose"])
            end = time.monotonic() + 10
            while not client.messages.get("/rock/camera_pose") and time.monotonic() < end:
                bridge.log("/rock/camera_pose", "pose", fc.pose_in_frame(np.eye(4), T0, "slope"), T0)
                client.pump(0.05)
            assert client.decode("/rock/camera_pose", client.messages["/rock/camera_pose"][0][1]).frame_id == "slope"
            client.close()
    finally:
        relay.stop()
        bridge.stop()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _connect(port: int, proc: subprocess.Popen[str], timeout: float = 30.0) -> FoxgloveClient:
    end = time.monotonic() + timeout
    while True:
        try:
            return FoxgloveClient(f"ws://127.0.0.1:{port}/")
        except OSError:
            if proc.poll() is not None or time.monotonic() > end:
                raise
            time.sleep(0.1)


@pytest.mark.graph
def test_node_serves_the_graph(spawn, ros_probe, tmp_path: Path) -> None:
    """The node in its own process: pose, /tf, /tf_static, a latched map layer and diagnostics reach a client."""
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from sensor_msgs.msg import CompressedImage, Image, PointCloud2

    from rock_msgs_py import contract as C
    from rock_msgs_py.image import array_to_compressed, array_to_image
    from rock_msgs_py.node_base import to_qos
    from rock_msgs_py.pointcloud import map_cloud_to_msg
    from rock_msgs_py.pose_msgs import matrix_to_pose_cov_stamped

    origin = [500123.25, 4400321.5, 1234.125]
    (tmp_path / "template.json").write_text(json.dumps({"format_version": 1, "origin": origin}))
    port = _free_port()
    proc = spawn(
        [
            sys.executable,
            "-m",
            "rock_tracking.nodes.foxglove_bridge",
            "--ros-args",
            "-p",
            f"port:={port}",
            "-p",
            f"origin_file:={tmp_path / 'template.json'}",
        ]
    )
    cloud = _cloud(300, seed=5)
    sus = np.linspace(0, 1, 300, dtype=np.float32)
    node = ros_probe.node
    pub_map = node.create_publisher(PointCloud2, C.TOPIC_MAP_PLANAR, to_qos(C.QOS_LATCHED))
    pub_map.publish(map_cloud_to_msg(cloud["xyz"], cloud["rgb"], susceptibility=sus))
    pub_pose = node.create_publisher(PoseWithCovarianceStamped, C.TOPIC_CAMERA_POSE, to_qos(C.QOS_RELIABLE))
    pub_img = node.create_publisher(Image, C.TOPIC_IMAGE, to_qos(C.QOS_STREAM))
    pub_overlay = node.create_publisher(CompressedImage, C.TOPIC_OVERLAY_COMPRESSED, to_qos(C.QOS_STREAM))
    frame = np.zeros((48, 64, 3), np.uint8)
    frame[:, :32] = (200, 30, 30)
    tf_static = None
    try:  # the workspace-built tf2_msgs: the bridge forwards /tf_static too (camera_optical -> imu)
        from geometry_msgs.msg import TransformStamped
        from tf2_msgs.msg import TFMessage

        tf_static = node.create_publisher(TFMessage, C.TOPIC_TF_STATIC, to_qos(C.QOS_TF_STATIC))
        imu = TransformStamped(child_frame_id=C.FRAME_IMU)
        imu.header.frame_id = C.FRAME_CAMERA
        imu.transform.translation.x, imu.transform.rotation.w = 0.025, 1.0
        tf_static.publish(TFMessage(transforms=[imu]))
    except ImportError:
        pass
    client = _connect(port, proc)
    try:
        topics = [
            "/rock/camera_pose",
            "/tf",
            "/tf_static",
            "/rock/map/planar",
            "/diagnostics",
            "/camera/image_raw",
            "/rock/overlay/image/compressed",
        ]
        client.wait_channels(topics, timeout=30)
        client.subscribe(topics)
        T = se3_exp(np.array([0.1, 0.2, -0.3, 4.0, 5.0, 6.0]))
        end = time.monotonic() + 30
        while not all(client.messages.get(t) for t in topics) and time.monotonic() < end:
            pub_pose.publish(matrix_to_pose_cov_stamped(T, np.eye(6) * 1e-4, T0, C.FRAME_SLOPE))
            pub_img.publish(array_to_image(frame, "rgb8", T0, C.FRAME_CAMERA))
            pub_overlay.publish(array_to_compressed(frame, "jpeg", 90, "rgb8", T0, C.FRAME_CAMERA))
            client.pump(0.1)
            static_frames = (
                [
                    (t.parent_frame_id, t.child_frame_id)
                    for t in client.decode("/tf_static", client.messages["/tf_static"][-1][1]).transforms
                ]
                if client.messages.get("/tf_static")
                else []
            )
            if tf_static is not None and len(static_frames) < 2:
                client.messages.pop("/tf", None)  # keep waiting for the forwarded static transform
        assert all(client.messages.get(t) for t in topics), {t: len(client.messages.get(t, [])) for t in topics}
        if tf_static is not None:
            assert sorted(static_frames) == [("camera_optical", "imu"), ("survey", "slope")]
        got = _unpack_cloud(client.decode("/rock/map/planar", client.messages["/rock/map/planar"][-1][1]))
        np.testing.assert_array_equal(got["susceptibility"], sus)
        np.testing.assert_array_equal(np.stack([got["red"], got["green"], got["blue"]], 1), cloud["rgb"])
        (st,) = [
            t
            for t in client.decode("/tf_static", client.messages["/tf_static"][-1][1]).transforms
            if (t.parent_frame_id, t.child_frame_id) == ("survey", "slope")
        ]
        assert [st.translation.x, st.translation.y, st.translation.z] == origin
        tf = client.decode("/tf", client.messages["/tf"][-1][1]).transforms[0]
        assert client.messages["/tf"][-1][0] == T0
        np.testing.assert_allclose([tf.translation.x, tf.translation.y, tf.translation.z], T[:3, 3], atol=1e-12)
        # camera frames JPEG-encoded by the bridge, overlay JPEGs passed on: both decode to the frame drawn
        import cv2

        for topic in ("/camera/image_raw", "/rock/overlay/image/compressed"):
            img = client.decode(topic, client.messages[topic][-1][1])
            assert img.format == "jpeg" and img.frame_id == C.FRAME_CAMERA
            rgb = cv2.cvtColor(cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
            assert rgb.shape == frame.shape and np.abs(rgb.astype(int) - frame).mean() < 4
    finally:
        client.close()
    assert stop_process(proc) == 0


@pytest.mark.graph
def test_node_remote_switch_needs_the_token(spawn, ros_env, tmp_path: Path) -> None:
    """ROCKAR_REMOTE=1: the node listens through the token relay (bound to loopback here) and refuses others."""
    from rock_msgs_py import rosenv

    profile = tmp_path / "profile.xml"  # the loopback DDS profile as the user's own: no UDP beyond loopback
    shutil.copy(rosenv.PROFILE_FILE, profile)
    token = "remote-token-0123456789abcdef"
    env = {
        **ros_env,
        "ROCKAR_REMOTE": "1",
        "ROCKAR_FOXGLOVE_TOKEN": token,
        "FASTRTPS_DEFAULT_PROFILES_FILE": str(profile),
    }
    port = _free_port()
    proc = spawn(
        [
            sys.executable,
            "-m",
            "rock_tracking.nodes.foxglove_bridge",
            "--ros-args",
            "-p",
            f"port:={port}",
            "-p",
            "remote_bind:=127.0.0.1",
        ],
        env=env,
    )
    end = time.monotonic() + 30
    while True:  # until the relay listens: then a token-less upgrade is refused with 401
        try:
            FoxgloveClient(f"ws://127.0.0.1:{port}/")
            raise AssertionError("the relay accepted a connection without the token")
        except InvalidStatus as err:
            assert err.response.status_code == 401
            break
        except OSError:
            assert proc.poll() is None and time.monotonic() < end, "the node did not start listening"
            time.sleep(0.1)
    client = FoxgloveClient(f"ws://127.0.0.1:{port}/?token={token}")
    try:
        client.wait_channels(["/rock/camera_pose", "/tf"], timeout=20)
        assert client.server_info is not None and client.server_info["name"] == "rockar"
    finally:
        client.close()
    assert stop_process(proc) == 0


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))
