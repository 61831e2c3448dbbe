"""Field-view drawings of the overlay renderer (issue 22): guide ghost, anchored answers, notes, snapshots.

The pure core (:mod:`rock_tracking.overlay.annotations`) on constructed poses, then the node in process
(callbacks fed directly, as in test_overlay_node.py): the ghost shows while the pose source is not EDGE and
hides at lock; a tapped point and a note are drawn on each frame at the place *that frame's* pose puts them;
the snapshot service writes the last overlay and its sidecar.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from rock_msgs_py import rosenv

rosenv.apply()

import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from rock_geometry.camera import PinholeCamera  # noqa: E402
from rock_msgs_py.camera_msgs import camera_to_info  # noqa: E402
from rock_msgs_py.image import array_to_image, cdr_to_image, image_to_array  # noqa: E402
from rock_msgs_py.pose_msgs import matrix_to_pose_cov_stamped, ns_to_stamp  # noqa: E402
from rock_msgs_py.view_msgs import notes_to_marker_array, point_stamped  # noqa: E402
from rock_tracking.overlay.annotations import (  # noqa: E402
    GHOST_RGB,
    NOTE_RGB,
    QUERY_RGB,
    Anchor,
    GuideGhost,
    PointLabeler,
    draw_anchors,
)
from tests.support.domains import domain_id_for  # noqa: E402

W, H = 160, 120
CAM = PinholeCamera(W, H, [[152.0, 0, 79.5], [0, 152.0, 59.5], [0, 0, 1]])
STAMP = 2_000_000_000
DT = 33_000_000


def shifted(T: np.ndarray, dx_cam: float) -> np.ndarray:
    """``T`` moved ``dx_cam`` [m] along its own camera x axis (to the right)."""
    out = T.copy()
    out[:3, 3] += T[:3, 0] * dx_cam
    return out


def test_ghost_is_drawn_where_the_init_pose_projects_the_edges():
    seg = np.array([[[-1.0, -0.5, 5.0], [1.0, -0.5, 5.0]], [[-1.0, 0.5, 5.0], [1.0, 0.5, 5.0]]])
    ghost = GuideGhost(seg, np.eye(4))
    img = np.zeros((H, W, 3), np.uint8)
    assert ghost.draw(img, CAM) == 2
    for y in (-0.5, 0.5):
        u, v = CAM.project([[0.0, y, 5.0]])[0]
        assert img[int(round(v)) - 2 : int(round(v)) + 3, int(round(u))].max() > 100  # the line is there
    assert img[int(CAM.cy), :].max() == 0  # nothing between the two edges
    # edges behind the initial camera are not drawn
    assert GuideGhost(seg * [1, 1, -1], np.eye(4)).draw(np.zeros((H, W, 3), np.uint8), CAM) == 0


def test_anchors_follow_the_frame_pose():
    P = np.array([0.0, 0.0, 5.0])
    a = [Anchor(P, "J2 · planar 0.62", "query")]
    for dx in (0.0, 0.5, -0.4):
        img = np.zeros((H, W, 3), np.uint8)
        assert draw_anchors(img, CAM, shifted(np.eye(4), dx), a) == 1
        u = CAM.cx - CAM.fx * dx / 5.0  # the camera moved right: the point moves left on the image
        assert tuple(img[int(round(CAM.cy)), int(round(u))]) == QUERY_RGB
    behind = np.eye(4)
    behind[:3, :3] = np.diag([-1.0, 1.0, -1.0])
    assert draw_anchors(np.zeros((H, W, 3), np.uint8), CAM, behind, a) == 0


def test_point_labels_from_the_layers():
    lab = PointLabeler(max_gap_m=0.3)
    xyz = np.array([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]])
    lab.set_layer("joint_sets", xyz, [1, -1])
    lab.set_layer("planar", xyz, [0.62, 0.1])
    lab.set_layer("wedge", xyz, [0.2, 0.9])
    assert lab.label([0.1, 0.0, 0.0]) == "J2 · planar 0.62"
    assert lab.label([5.0, 0.1, 0.0]) == "wedge 0.90"
    assert lab.label([9.0, 0.0, 2.5]) == "z 2.5 m"


# --- the node, in process --------------------------------------------------------------------------
@pytest.fixture
def node(tmp_path):
    from tests.support.fault_kit import write_block_template

    scene, tpl = write_block_template(tmp_path / "template.json", CAM)
    os.environ["ROS_DOMAIN_ID"] = str(domain_id_for(__name__))
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    rclpy.init()
    from rock_tracking.nodes.overlay_renderer import OverlayRendererNode

    n = OverlayRendererNode(
        parameter_overrides=[
            Parameter("max_wait_s", value=0.0),
            Parameter("layers", value=["planar"]),
            Parameter("guide.template", value=str(tpl)),
            Parameter("snapshot.directory", value=str(tmp_path / "snaps")),
        ]
    )
    n.published = []
    n.pub.publish = lambda m: n.published.append(image_to_array(cdr_to_image(m)))
    n.pub.get_subscription_count = lambda: 1
    n.pub_jpeg.get_subscription_count = lambda: 0
    n.matcher.max_wait_ns = 10**12
    n.matcher.reorder_wait_ns = 10**12
    n.on_camera_info(camera_to_info(CAM, STAMP))
    n.scene = scene
    try:
        yield n
    finally:
        n.destroy_node()
        rclpy.try_shutdown()


def frame(n, stamp: int, source: str, T: np.ndarray) -> np.ndarray:
    """Feed one frame (grey 90), its status and pose; returns the published overlay."""
    d = DiagnosticArray()
    d.header.stamp = ns_to_stamp(stamp)
    d.status = [DiagnosticStatus(name="pose", values=[KeyValue(key="source", value=source)])]
    n.on_pose_status(d)
    n.on_image(array_to_image(np.full((H, W, 3), 90, np.uint8), "rgb8", stamp=stamp, frame_id="camera_optical"))
    n.on_pose(matrix_to_pose_cov_stamped(T, np.eye(6) * 1e-4, stamp, "slope"))
    return n.published[-1]


def ghost_share(out: np.ndarray, n) -> float:
    """Share of the template's segment midpoints (projected at the init pose) where the ghost colour shows."""
    T_cs = np.linalg.inv(n.scene.T_slope_camera_init)
    mid = n.scene.segments.mean(axis=1) @ T_cs[:3, :3].T + T_cs[:3, 3]
    uv = CAM.project(mid[mid[:, 2] > 0])
    uv = uv[CAM.in_image(uv, margin=25)]  # away from the warning strip and the status line
    hits = [np.abs(out[int(round(v)), int(round(u))].astype(int) - 90).max() > 40 for u, v in uv]
    return float(np.mean(hits)) if hits else 0.0


def test_the_ghost_shows_until_lock_and_hides_after(node):
    T0 = node.scene.T_slope_camera_init
    vio = frame(node, STAMP, "VIO", shifted(T0, 1.0))
    edge = frame(node, STAMP + DT, "EDGE", T0)
    assert ghost_share(vio, node) > 0.7
    assert ghost_share(edge, node) < 0.1
    assert int(node._counters["guide_frames"]) == 1
    node.set_parameters([Parameter("guide.enabled", value=False)])
    assert ghost_share(frame(node, STAMP + 2 * DT, "VIO", T0), node) < 0.1


def test_query_and_note_are_drawn_with_each_frames_pose_and_snapshot(node, tmp_path):
    T0 = node.scene.T_slope_camera_init
    P = (T0 @ [0.0, 0.0, 5.0, 1.0])[:3]  # 5 m ahead of the initial camera
    Q = (T0 @ [0.0, 0.8, 5.0, 1.0])[:3]  # ... and 0.8 m below it
    node._on_view_query(point_stamped(P))
    node._on_view_notes(notes_to_marker_array([("N1", Q, "open joint")]))
    for k, dx in enumerate((0.0, 0.5)):
        out = frame(node, STAMP + k * DT, "EDGE", shifted(T0, dx))
        u = int(round(CAM.cx - CAM.fx * dx / 5.0))
        assert tuple(out[int(round(CAM.cy)), u]) == QUERY_RGB
        assert tuple(out[int(round(CAM.cy + CAM.fy * 0.8 / 5.0)), u]) == NOTE_RGB
    assert GHOST_RGB != QUERY_RGB
    res = node._on_snapshot(Trigger.Request(), Trigger.Response())
    assert res.success, res.message
    png = cv2.cvtColor(cv2.imread(res.message), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(png, node.published[-1])
    side = json.loads(Path(res.message.replace(".png", ".json")).read_text())
    assert side["stamp_ns"] == STAMP + DT and side["pose_source"] == "EDGE" and side["layers"] == ["planar"]
    np.testing.assert_allclose(side["T_slope_camera"], shifted(T0, 0.5), atol=1e-12)
    # a point in another frame is refused and counted, the node keeps going
    bad = point_stamped(P, frame_id="odom")
    node._on_view_query(bad)
    assert int(node._counters["bad_query"]) == 1


def test_tapped_points_are_labelled_off_the_executor_thread(node):
    import time

    from rock_msgs_py.pointcloud import map_cloud_to_msg

    T0 = node.scene.T_slope_camera_init
    P = (T0 @ [0.0, 0.0, 5.0, 1.0])[:3]
    xyz = (P + np.random.default_rng(0).uniform(-0.5, 0.5, (2000, 3))).astype(np.float32)
    node.on_layer("planar", map_cloud_to_msg(xyz, None, "slope", STAMP, susceptibility=np.full(2000, 0.75, np.float32)))
    node.wait_layers()  # indexed in the node's worker thread
    node._on_view_query(point_stamped(P))
    assert node._queries[-1].label in ("…", "planar 0.75")  # the pin is there at once
    deadline = time.monotonic() + 20.0
    while node._queries[-1].label == "…" and time.monotonic() < deadline:
        time.sleep(0.01)
    assert node._queries[-1].label == "planar 0.75"
    node._on_view_query(point_stamped(P + [0.1, 0.0, 0.0]))  # trees built: labelled at once
    assert node._queries[-1].label == "planar 0.75"
    node.set_parameters([Parameter("view.max_queries", value=1)])
    assert len(node._queries) == 1
