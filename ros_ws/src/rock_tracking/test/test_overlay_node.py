"""overlay_renderer node, in process: callbacks fed directly (no discovery), publications captured.

Checks the node's contract: stamp-matched overlays, bad input (no camera_info, unsupported encoding,
empty layer, NaN pose) counted in diagnostics with the plain image + banner still published, and
runtime parameter changes validated.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from rock_msgs_py import rosenv

rosenv.apply()

import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402

from rock_geometry.camera import PinholeCamera  # noqa: E402
from rock_msgs_py.camera_msgs import camera_to_info  # noqa: E402
from rock_msgs_py.image import array_to_image, cdr_to_image, compressed_to_array, image_to_array  # noqa: E402
from rock_msgs_py.pointcloud import map_cloud_to_msg  # noqa: E402
from rock_msgs_py.pose_msgs import matrix_to_pose_cov_stamped, ns_to_stamp  # noqa: E402
from tests.support.domains import domain_id_for  # noqa: E402

W, H = 160, 120
CAM = PinholeCamera(W, H, [[150.0, 0, 79.5], [0, 150.0, 59.5], [0, 0, 1]])
STAMP = 1_000_000_000


@pytest.fixture
def node():
    os.environ["ROS_DOMAIN_ID"] = str(domain_id_for(__name__))
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    rclpy.init()
    from rock_tracking.nodes.overlay_renderer import OverlayRendererNode

    n = OverlayRendererNode(
        parameter_overrides=[
            Parameter("max_wait_s", value=0.0),
            Parameter("layers", value=["planar"]),
            Parameter("threshold", value=0.0),
        ]
    )
    n.published = []
    n.published_jpeg = []
    n.pub.publish = lambda m: n.published.append(cdr_to_image(m))  # the node publishes serialized bytes
    n.pub_jpeg.publish = n.published_jpeg.append
    n.pub.get_subscription_count = lambda: 1  # a viewer is connected to each
    n.pub_jpeg.get_subscription_count = lambda: 1
    try:
        yield n
    finally:
        n.destroy_node()
        rclpy.try_shutdown()


def image_msg(stamp: int, value: int = 90, encoding: str = "rgb8") -> Image:
    return array_to_image(np.full((H, W, 3), value, np.uint8), encoding, stamp=stamp, frame_id="camera_optical")


def plane_layer() -> object:
    """A 3 x 2 m wall of points 5 m in front of the camera (slope frame = camera frame)."""
    u, v = np.meshgrid(np.linspace(-1.5, 1.5, 150), np.linspace(-1.0, 1.0, 100))
    xyz = np.column_stack([u.ravel(), v.ravel(), np.full(u.size, 5.0)]).astype(np.float32)
    return map_cloud_to_msg(xyz, None, "slope", STAMP, susceptibility=np.linspace(0, 1, len(xyz), dtype=np.float32))


def status_msg(stamp: int, source: str) -> DiagnosticArray:
    d = DiagnosticArray()
    d.header.stamp = ns_to_stamp(stamp)
    d.status = [
        DiagnosticStatus(
            name="pose",
            values=[
                KeyValue(key="source", value=source),
                KeyValue(key="inlier_ratio", value="0.8"),
                KeyValue(key="since_lock_s", value="2.0"),
            ],
        )
    ]
    return d


def pose_msg(stamp: int, T: np.ndarray) -> object:
    return matrix_to_pose_cov_stamped(T, np.eye(6) * 1e-4, stamp, "slope")


def counters(n) -> dict[str, str]:
    return {kv.key: kv.value for kv in n.diagnostics_message().status[0].values}


def test_missing_camera_info_publishes_plain_image_with_banner(node) -> None:
    node.on_image(image_msg(STAMP))
    node.flush()
    assert len(node.published) == 1
    out = image_to_array(node.published[0])
    assert node.published[0].header.stamp == ns_to_stamp(STAMP)
    assert not np.all(out == 90)  # banner drawn
    assert np.all(out[:20] == 90)  # otherwise the plain image
    assert int(counters(node)["missing_camera_info"]) >= 1
    assert node.diagnostics_message().status[0].level == DiagnosticStatus.WARN
    jpeg = compressed_to_array(node.published_jpeg[0])
    assert jpeg.shape == (H, W, 3)


def test_nothing_is_encoded_or_serialised_without_a_subscriber(node) -> None:
    node.pub.get_subscription_count = lambda: 0
    node.pub_jpeg.get_subscription_count = lambda: 0
    node.on_image(image_msg(STAMP))
    node.flush()
    assert node.published == [] and node.published_jpeg == []
    assert int(counters(node)["frames_out"]) == 1  # the frame was still handled
    node.pub_jpeg.get_subscription_count = lambda: 1  # a recorder of the JPEG only
    node.on_image(image_msg(STAMP + 33_000_000))
    node.flush()
    assert node.published == [] and len(node.published_jpeg) == 1


def test_frames_the_pose_pipeline_calls_none_are_shown_at_once(node) -> None:
    """Source NONE comes as a status without a camera_pose: the frame is published right away with
    the map hidden, not held for max_wait_s (which would hold every newer frame behind it too)."""
    node.on_camera_info(camera_to_info(CAM, STAMP))
    node.on_layer("planar", plane_layer())
    node.wait_layers()  # indexed in the node's worker thread
    node.matcher.max_wait_ns = 10**12  # nothing may come out by timing out
    node.on_image(image_msg(STAMP, 90))
    node.on_image(image_msg(STAMP + 33_000_000, 91))
    assert node.published == []
    node.on_pose_status(status_msg(STAMP, "NONE"))
    assert [m.header.stamp for m in node.published] == [ns_to_stamp(STAMP)]
    out = image_to_array(node.published[0])
    assert np.any(out != 90)  # the "pose not trusted" banner, no map
    assert not np.any(np.all(out[70:85, 60:100] != 90, axis=2))  # the wall is not drawn
    node.on_pose_status(status_msg(STAMP + 33_000_000, "EDGE"))  # a status without NONE releases nothing
    assert len(node.published) == 1
    node.on_pose(pose_msg(STAMP + 33_000_000, np.eye(4)))
    assert len(node.published) == 2 and int(counters(node).get("no_pose", 0)) == 0


def test_stamp_matched_overlay_and_nan_pose(node) -> None:
    node.on_camera_info(camera_to_info(CAM, STAMP))
    node.on_layer("planar", plane_layer())
    node.wait_layers()  # indexed in the node's worker thread
    node.on_pose_status(status_msg(STAMP, "EDGE"))
    # two frames, poses arrive late and out of order (no timeouts in this test)
    node.matcher.max_wait_ns = 10**12
    node.matcher.reorder_wait_ns = 10**12
    node.on_image(image_msg(STAMP, 90))
    node.on_image(image_msg(STAMP + 33_000_000, 91))
    assert node.published == []
    from geometry_msgs.msg import PoseWithCovarianceStamped

    bad = PoseWithCovarianceStamped()
    bad.header.stamp = ns_to_stamp(STAMP + 33_000_000)
    bad.pose.pose.position.x = float("nan")
    bad.pose.pose.orientation.w = 1.0
    node.on_pose(bad)  # the newer frame's pose first, and it is NaN
    assert node.published == []  # frame 1 waits for frame 0's pose (order kept)
    node.on_pose(pose_msg(STAMP, np.eye(4)))
    assert [m.header.stamp for m in node.published] == [ns_to_stamp(STAMP), ns_to_stamp(STAMP + 33_000_000)]
    good, hidden = (image_to_array(m) for m in node.published)
    centre = (slice(70, 85), slice(60, 100))  # the wall covers rows 30..89; the banner rows 36..68
    assert np.all(np.any(good[centre] != 90, axis=2))  # the map is drawn
    assert np.all(hidden[centre] == 91)  # NaN pose: no map (the banner is lower down)
    c = counters(node)
    assert int(c["nan_pose"]) >= 1 and int(c["overlays_drawn"]) == 1 and int(c["match_matched"]) == 2
    # where a frame's CPU time goes (diagnostics cpu_ms_<stage>, means per full-detail frame), and the start-up
    stages = {k: float(v) for k, v in c.items() if k.startswith("cpu_ms_")}
    parts = [k for k in stages if k.startswith("cpu_ms_render_")]
    assert {"cpu_ms_render_splat", "cpu_ms_render_blend", "cpu_ms_encode", "cpu_ms_frame"} <= set(stages)
    assert all(v >= 0.0 for v in stages.values()) and stages["cpu_ms_frame"] > 0.0
    assert sum(stages[k] for k in parts) <= stages["cpu_ms_render"] <= stages["cpu_ms_frame"]
    assert float(c["first_overlay_s"]) > 0.0


def test_compressed_frames_are_decoded_and_bad_ones_reported(node) -> None:
    """image_transport compressed (the replay graph): the JPEG / PNG frames are decoded to rgb8 and drawn on
    like raw ones; an undecodable one is published plain at the camera's size with a banner and counted."""
    from sensor_msgs.msg import CompressedImage

    from rock_msgs_py.image import array_to_compressed

    node.on_camera_info(camera_to_info(CAM, STAMP))
    node.on_layer("planar", plane_layer())
    node.wait_layers()  # indexed in the node's worker thread
    node.on_pose_status(status_msg(STAMP, "EDGE"))
    node.matcher.max_wait_ns = 10**12
    c = array_to_compressed(np.full((H, W, 3), 90, np.uint8), fmt="png", encoding="rgb8")
    c.header.stamp = ns_to_stamp(STAMP)
    node.on_compressed("/camera/image_raw/compressed", c)
    node.on_pose(pose_msg(STAMP, np.eye(4)))
    assert len(node.published) == 1
    out = image_to_array(node.published[0])
    assert out.shape == (H, W, 3) and np.mean(np.all(out == 90, axis=2)) > 0.3  # the decoded frame ...
    assert np.all(np.any(out[70:85, 60:100] != 90, axis=2))  # ... with the map drawn on it
    bad = CompressedImage(format="jpeg", data=b"not a jpeg")
    bad.header.stamp = ns_to_stamp(STAMP + 33_000_000)
    node.on_compressed("/camera/image_raw/compressed", bad)
    node.on_pose(pose_msg(STAMP + 33_000_000, np.eye(4)))
    assert len(node.published) == 2
    plain = image_to_array(node.published[1])
    assert plain.shape == (H, W, 3) and np.any(plain != plain[0, 0])  # the banner on a grey frame
    c = counters(node)
    assert int(c["bad_image"]) == 1 and int(c["frames_in"]) == 2 and int(c["overlays_drawn"]) == 1
    assert "/camera/image_raw/compressed" in node.diagnostics_message().status[0].message


def test_unsupported_encoding_and_empty_layer_are_reported(node) -> None:
    node.on_camera_info(camera_to_info(CAM, STAMP))
    node.on_layer(
        "planar",
        map_cloud_to_msg(np.zeros((0, 3), np.float32), None, "slope", STAMP, susceptibility=np.zeros(0, np.float32)),
    )
    node.wait_layers()  # indexed in the node's worker thread
    msg = array_to_image(np.zeros((H, W), np.float32), "32FC1", stamp=STAMP)
    node.on_image(msg)
    node.on_pose(pose_msg(STAMP, np.eye(4)))
    node.on_image(image_msg(STAMP + 1))
    node.on_pose(pose_msg(STAMP + 1, np.eye(4)))
    assert len(node.published) == 2
    assert node.published[0].encoding == "rgb8"  # a grey frame with the banner instead of nothing
    plain = image_to_array(node.published[1])
    assert not np.all(plain[:6] == 90)  # the warning strip about the empty layer
    assert np.all(plain[72:105, :60] == 90)  # otherwise the plain image (banner: rows 36..68)
    c = counters(node)
    assert int(c["bad_encoding"]) >= 1
    assert int(c["empty_layer"]) >= 1


def test_runtime_parameters_are_validated_and_applied(node) -> None:
    node.on_camera_info(camera_to_info(CAM, STAMP))
    res = node.set_parameters([Parameter("alpha", value=0.9), Parameter("layers", value=["joint_sets", "planar"])])
    assert all(r.successful for r in res)
    assert node.config.alpha == 0.9 and node.renderer.config.layers == ["joint_sets", "planar"]
    for name, value in (("alpha", 2.0), ("layers", ["bogus"]), ("colormap", "no_such_map"), ("max_point_px", 0.6)):
        (r,) = node.set_parameters([Parameter(name, value=value)])
        assert not r.successful and r.reason, (name, value)
    assert node.config.alpha == 0.9


def test_yaml_defaults_match_the_declared_parameters(node) -> None:
    """config/overlay_renderer.yaml documents every parameter with the node's default value."""
    from pathlib import Path

    import yaml

    path = Path(__file__).resolve().parents[1] / "config" / "overlay_renderer.yaml"
    params = yaml.safe_load(path.read_text())["overlay_renderer"]["ros__parameters"]
    ros_own = {"use_sim_time", "start_type_description_service"}
    declared = {name: p.value for name, p in node._parameters.items() if name not in ros_own}
    declared.update({"max_wait_s": 0.5, "layers": ["planar"], "threshold": 0.05})  # the fixture overrides these
    assert set(params) == set(declared)
    for name, value in params.items():
        assert declared[name] == value, name


def test_image_encodings_are_converted_to_rgb() -> None:
    from rock_tracking.nodes.overlay_renderer import to_rgb8
    from rock_tracking.overlay import OverlayError

    rgb = np.random.default_rng(0).integers(0, 256, (H, W, 3), dtype=np.uint8)
    np.testing.assert_array_equal(to_rgb8(array_to_image(rgb, "rgb8"), "t"), rgb)
    np.testing.assert_array_equal(to_rgb8(array_to_image(rgb[..., ::-1].copy(), "bgr8"), "t"), rgb)
    rgba = np.dstack([rgb, np.full((H, W), 7, np.uint8)])
    np.testing.assert_array_equal(to_rgb8(array_to_image(rgba, "rgba8"), "t"), rgb)
    mono = rgb[..., 0].copy()
    np.testing.assert_array_equal(to_rgb8(array_to_image(mono, "mono8"), "t"), np.dstack([mono] * 3))
    m16 = mono.astype(np.uint16) << 8
    np.testing.assert_array_equal(to_rgb8(array_to_image(m16, "mono16"), "t"), np.dstack([mono] * 3))
    with pytest.raises(OverlayError, match="not supported"):
        to_rgb8(array_to_image(np.zeros((H, W), np.float32), "32FC1"), "camera/image_raw")


def test_camera_frames_are_taken_once_the_enabled_layers_are_indexed(node) -> None:
    """Layers are indexed on arrival (before camera_info); frames are subscribed once the enabled ones are in,
    without waiting for the merged occluder of the others, built meanwhile in its thread (a restarted renderer
    shows the map sooner); without the layers the node subscribes after layer_wait_s."""
    node.layer_wait_s = 5.0  # wait for the layers (the default, 0, takes frames at once)
    node._subscribe_images_when_ready()
    assert node._image_sub is None  # 'planar' is enabled and has not come
    node.on_layer("planar", plane_layer())
    node.on_layer("wedge", plane_layer())  # another layer: the merged occluder is wedge minus planar
    node.wait_layers()  # indexed in the node's worker thread
    assert "planar" in node.renderer.layers  # indexed without camera_info
    node._subscribe_images_when_ready()
    assert node._image_sub is not None and node.renderer._building is not None  # the build runs on its own
    node.on_camera_info(camera_to_info(CAM, STAMP))
    node.on_pose_status(status_msg(STAMP, "EDGE"))
    node.matcher.max_wait_ns = 10**12  # (the fixture times frames out at once)
    node.on_image(image_msg(STAMP))
    node.on_pose(pose_msg(STAMP, np.eye(4)))
    assert len(node.published) == 1 and int(counters(node)["overlays_drawn"]) == 1
    node.renderer._building.join(timeout=60)
    assert node.renderer._merged is not None
    node.on_image(image_msg(STAMP + 33_333_333))
    node.on_pose(pose_msg(STAMP + 33_333_333, np.eye(4)))
    assert len(node.published) == 2 and not node.renderer.info.occluder_pending
    assert int(counters(node).get("frames_occluder_pending", "0")) <= 1  # only a frame drawn during the build


def test_without_layers_frames_are_taken_after_the_wait(node) -> None:
    node.layer_wait_s = 0.0
    node._subscribe_images_when_ready()
    assert node._image_sub is not None


def test_an_overlay_over_its_budget_halves_the_map_raster(node) -> None:
    """adaptive_detail: frames that cost more than render_budget of the camera period switch the renderer to a
    raster half as wide (counted, in diagnostics); with adaptive_detail off it stays at full size."""
    from rock_tracking.overlay.detail import DetailController

    node.on_camera_info(camera_to_info(CAM, STAMP))
    node.on_layer("planar", plane_layer())
    node.wait_layers()  # indexed in the node's worker thread
    node.on_pose_status(status_msg(STAMP, "EDGE"))
    node.matcher.max_wait_ns = 10**12  # every frame waits for its pose
    node.detail = DetailController(budget=0.5, settle_frames=3)

    def run(frames: int, start: int, extra_ms: float) -> None:
        for k in range(frames):
            stamp = start + k * 33_333_333
            # as if decoding this frame had cost that much CPU time (and wall time): over the render budget
            node._busy_ms = node._busy_cpu_ms = extra_ms
            node.on_image(image_msg(stamp))
            node.on_pose(pose_msg(stamp, np.eye(4)))

    run(8, STAMP, 0.0)  # 3 warm-up frames, then 5 cheap ones
    assert node.renderer.detail == 1.0 and counters(node)["map_detail"] == "1.0"
    run(20, STAMP + 8 * 33_333_333, 40.0)  # 40 ms per frame of a 33 ms period (the budget: a ~1 s average)
    assert node.renderer.detail == 0.5 and node.renderer.info.raster_px == (W // 2, H // 2)  # the last frame
    c = counters(node)
    assert c["map_detail"] == "0.5" and int(c["detail_switches"]) == 1 and int(c["frames_low_detail"]) >= 1
    out = image_to_array(node.published[-1])
    assert out.shape == (H, W, 3) and np.all(np.any(out[70:85, 60:100] != 90, axis=2))  # the map is still drawn
    node.set_parameters([Parameter("adaptive_detail", value=False)])
    assert node.renderer.detail == 1.0 and counters(node)["map_detail"] == "1.0"
    run(10, STAMP + 28 * 33_333_333, 40.0)
    assert node.renderer.detail == 1.0 and int(counters(node)["detail_switches"]) == 1


def test_layers_are_indexed_off_the_executor_and_frames_keep_the_layer_they_have(node, monkeypatch) -> None:
    """A layer's index is built in the node's worker thread: while it builds (here: held), the callback has
    returned, diagnostics go out and frames are drawn with the layer the renderer already has; the new one is
    installed between two frames, once finished."""
    import threading

    from rock_tracking.nodes.overlay_renderer import LayerIndexer

    node.on_camera_info(camera_to_info(CAM, STAMP))
    node.on_pose_status(status_msg(STAMP, "EDGE"))
    node.matcher.max_wait_ns = 10**12
    node.on_layer("planar", plane_layer())
    assert node.wait_layers(60)
    old = node.renderer.layers["planar"]
    release, started = threading.Event(), threading.Event()
    real = LayerIndexer._run

    def held(self: LayerIndexer) -> None:
        started.set()
        assert release.wait(60)
        real(self)

    monkeypatch.setattr(LayerIndexer, "_run", held)
    node.on_layer("planar", plane_layer())  # the map server restarted and re-sent it
    assert started.wait(10) and node._indexer.pending() == {"planar"}
    node.on_image(image_msg(STAMP))
    node.on_pose(pose_msg(STAMP, np.eye(4)))
    assert len(node.published) == 1 and node.renderer.layers["planar"] is old  # drawn with the layer it had
    assert np.all(np.any(image_to_array(node.published[0])[70:85, 60:100] != 90, axis=2))  # the map is there
    assert node.diagnostics_message().status[0].values  # the status is live meanwhile
    release.set()
    assert node.wait_layers(60) and not node._indexer.pending()
    assert node.renderer.layers["planar"] is not old and int(counters(node)["layers_indexed"]) == 2
    assert float(counters(node)["planar_index_cpu_ms"]) >= 0.0


def test_frames_are_taken_after_the_warm_up_without_waiting_for_the_layers(node) -> None:
    """layer_wait_s 0 (the default): the camera subscription does not wait for the map; the first frames are
    shown plain with a note until the layers are in, then with the map (diagnostics first_map_overlay_s)."""
    assert node.layer_wait_s == 0.0
    node._subscribe_images_when_ready()
    assert node._image_sub is not None
    node.on_camera_info(camera_to_info(CAM, STAMP))
    node.on_pose_status(status_msg(STAMP, "EDGE"))
    node.matcher.max_wait_ns = 10**12
    node.on_image(image_msg(STAMP))
    node.on_pose(pose_msg(STAMP, np.eye(4)))
    plain = image_to_array(node.published[0])
    assert np.all(plain[70:85, 60:100] == 90) and not np.all(plain[:6] == 90)  # no map, the note strip
    assert "first_map_overlay_s" not in counters(node)
    node.on_layer("planar", plane_layer())
    node.wait_layers()
    node.on_image(image_msg(STAMP + 33_333_333))
    node.on_pose(pose_msg(STAMP + 33_333_333, np.eye(4)))
    assert np.all(np.any(image_to_array(node.published[1])[70:85, 60:100] != 90, axis=2))
    assert float(counters(node)["first_map_overlay_s"]) > 0.0


def test_a_layer_the_worker_cannot_index_is_counted(node) -> None:
    node._indexer.submit("planar", np.zeros((10, 3), np.float32), np.zeros(3, np.float32))  # 3 values, 10 points
    assert node.wait_layers(60)
    c = counters(node)
    assert int(c["bad_layer"]) == 1 and "planar" not in node.renderer.layers
    assert "layer planar" in node.diagnostics_message().status[0].message


def test_an_adopted_layer_draws_exactly_like_set_layer() -> None:
    """The hand-over (a layer built by another renderer's set_layer, installed with adopt_layer) leaves the
    renderer as set_layer would: the same overlay pixels, and caches invalidated by the change."""
    from rock_tracking.nodes.overlay_renderer import _PLACEHOLDER_CAMERA, _LiveRenderer
    from rock_tracking.overlay import OverlayConfig, OverlayRenderer, PoseStatus

    rng = np.random.default_rng(0)
    xyz = rng.uniform([-1.5, -1.0, 4.5], [1.5, 1.0, 5.5], (5000, 3)).astype(np.float32)
    vals = rng.random(5000).astype(np.float32)
    cfg = OverlayConfig(layers=["planar"], threshold=0.0)
    direct, live = OverlayRenderer(CAM, cfg), _LiveRenderer(CAM, cfg)
    frame = np.full((H, W, 3), 90, np.uint8)
    st = PoseStatus(source="EDGE")
    live.render(frame.copy(), np.eye(4), st)  # a frame drawn before the layer came (caches filled)
    direct.set_layer("planar", xyz, values=vals)
    live.adopt_layer(OverlayRenderer(_PLACEHOLDER_CAMERA).set_layer("planar", xyz, values=vals))
    a, b = direct.render(frame.copy(), np.eye(4), st), live.render(frame.copy(), np.eye(4), st)
    assert np.any(a != 90)
    np.testing.assert_array_equal(a, b)


def test_a_frame_that_waited_past_max_frame_age_in_the_queue_is_not_drawn(node) -> None:
    """A frame received by the middleware over max_frame_age_s (0.25 s) before its callback (the renderer fell
    behind) is counted under frames_stale and not drawn; a fresh one, or one without a receipt time, is."""
    import time

    old = {"received_timestamp": time.time_ns() - 2_000_000_000}
    node.on_image(image_msg(STAMP), old)
    node.flush()
    assert node.published == []
    assert int(counters(node)["frames_stale"]) == 1
    node.on_image(image_msg(STAMP + 33_000_000), {"received_timestamp": time.time_ns() - 10_000_000})
    node.on_image(image_msg(STAMP + 66_000_000), {"received_timestamp": 0})  # unknown: drawn
    node.flush()
    assert [m.header.stamp for m in node.published] == [
        ns_to_stamp(STAMP + 33_000_000),
        ns_to_stamp(STAMP + 66_000_000),
    ]
    assert int(counters(node)["frames_stale"]) == 1
    assert int(counters(node)["frames_in"]) == 3


def test_a_repeated_camera_info_is_skipped_and_a_changed_one_is_taken(node) -> None:
    """camera_info comes with every frame: the same message again leaves the camera (and the renderer's rasters)
    as they are; one that differs in K, D or the size replaces it."""
    node.on_camera_info(camera_to_info(CAM, STAMP))
    cam = node.camera
    assert cam is not None and node.renderer.camera is cam
    node.on_camera_info(camera_to_info(CAM, STAMP + 33_333_333))  # only the stamp differs
    assert node.camera is cam and node.renderer.camera is cam
    for changed in (
        PinholeCamera(W, H, [[155.0, 0, 79.5], [0, 155.0, 59.5], [0, 0, 1]]),  # another focal length
        PinholeCamera(W, H, [[155.0, 0, 79.5], [0, 155.0, 59.5], [0, 0, 1]], [-0.1, 0.01, 0.0, 0.0, 0.0]),  # D
        PinholeCamera(2 * W, 2 * H, [[310.0, 0, 159.5], [0, 310.0, 119.5], [0, 0, 1]]),  # the size
    ):
        node.on_camera_info(camera_to_info(changed, STAMP))
        assert node.camera == changed and node.renderer.camera == changed
    bad = camera_to_info(CAM, STAMP)
    bad.k = np.zeros(9)  # not calibrated: reported, the camera kept
    node.on_camera_info(bad)
    assert node.camera.width == 2 * W and int(counters(node).get("bad_camera_info", "0")) >= 1
