"""Projection and visibility: back-face culling, occlusion, near-plane clipping, site sampling, templates."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rock_geometry.camera import PinholeCamera
from rock_geometry.errors import FormatVersionError
from rock_geometry.pose import invert
from rock_sim.tracker_scene import block_scene, look_at_wall
from rock_tracking.tracker.moving_edges import SiteState
from rock_tracking.tracker.projection import (
    OcclusionTester,
    TemplateError,
    TrackerModel,
    front_facing_edges,
    load_tracker_model,
    sample_sites,
)

CAM = PinholeCamera(320, 240, np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]]))
NAN3 = [np.nan] * 3


def _model(segments, normals, T_init=None, **kw) -> TrackerModel:
    return TrackerModel(
        np.asarray(segments, float),
        np.asarray(normals, float),
        look_at_wall(0, 0, 5.0) if T_init is None else T_init,
        **kw,
    )


def test_back_face_culling() -> None:
    seg = [[[0, 0, 0], [1, 0, 0]]] * 4
    nrm = [
        [[0, -1, 0], [0, 0, 1]],  # one face towards the camera (at y = -5): visible
        [[0, 1, 0], [0, 1, 0]],  # both faces look away (+y): culled
        [NAN3, [0, 1, 0]],  # contour edge whose only face looks away: culled
        [NAN3, NAN3],  # no faces known: kept
    ]
    m = _model(seg, nrm)
    vis = front_facing_edges(m, invert(m.T_slope_camera_init))
    np.testing.assert_array_equal(vis, [True, False, False, True])


def test_sites_spacing_normals_and_out_of_image() -> None:
    # a horizontal 2 m edge at 5 m: 120 px long at f = 300 -> 12 sites at 10 px
    m = _model([[[-1, 0, 0], [1, 0, 0]], [[30, 0, 0], [31, 0, 0]]], [[[0, -1, 0], NAN3]] * 2)
    T = invert(m.T_slope_camera_init)
    s = sample_sites(m, CAM, T, 10.0, 5.0)
    first = s.edge == 0
    assert first.sum() == 12
    np.testing.assert_allclose(np.diff(s.uv[first, 0]), 10.0, atol=1e-6)
    np.testing.assert_allclose(np.abs(s.normal[first]), np.tile([0.0, 1.0], (12, 1)), atol=1e-9)
    assert np.all(s.state[first] == SiteState.OK)
    assert np.all(s.state[~first] == SiteState.OUT_OF_IMAGE)  # 30 m to the side: far outside


def test_edges_crossing_the_camera_plane_are_clipped() -> None:
    # an edge from 3 m in front of the camera to 3 m behind it: only the front part is sampled
    m = _model([[[0.2, -8.0, 0.0], [0.2, -2.0, 0.0]]], [[NAN3, NAN3]])
    T = invert(m.T_slope_camera_init)  # camera at y = -5
    s = sample_sites(m, CAM, T, 10.0, 5.0)
    depth = (s.P @ T[:3, :3].T + T[:3, 3])[:, 2]
    assert s.n > 0 and np.all(depth > 0.05)
    assert np.all(np.isfinite(s.uv))


def test_occlusion_against_patches() -> None:
    sc = block_scene(0, n_x=1, n_z=1)
    T = invert(look_at_wall(0.0, 0.0, 6.0, yaw_deg=0.0))
    occ = OcclusionTester(sc.vertices, sc.faces)
    cen = -T[:3, :3].T @ T[:3, 3]
    # points on the wall right behind the block's centre are hidden, front-face corners are not
    hidden = np.array([[0.0, 0.0, 0.0]])
    front = sc.segments[sc.face_normals[:, 0, 1] < -0.5][:, 0]  # front-face edges' first points
    assert occ.occluded(hidden, cen)[0]
    assert not np.any(occ.occluded(front, cen))
    m = TrackerModel.from_template(sc.template(CAM))
    s = sample_sites(m, CAM, T, 5.0, 5.0, occlusion=occ)
    assert np.any(s.state == SiteState.OCCLUDED) and np.any(s.state == SiteState.OK)


def test_template_errors_and_file_loading(tmp_path) -> None:
    with pytest.raises(TemplateError, match="segments must be"):
        _model(np.zeros((0, 2, 3)), np.zeros((0, 2, 3)))
    with pytest.raises(TemplateError, match="face_normals"):
        _model(np.zeros((2, 2, 3)), np.zeros((3, 2, 3)))
    sc = block_scene(1)
    doc = {
        "format_version": 1,
        "kind": "ALL",
        "segments": sc.segments.tolist(),
        "face_normals": np.where(np.isnan(sc.face_normals), None, sc.face_normals).tolist(),
        "plane_ids": sc.edge_block.tolist(),
        "T_slope_camera_init": sc.T_slope_camera_init.tolist(),
        "camera": {"width": 320, "height": 240, "K": CAM.K.tolist(), "D": [0, 0, 0, 0, 0]},
    }
    p = tmp_path / "template.json"
    p.write_text(json.dumps(doc))
    m = load_tracker_model(p)
    assert m.n_edges == sc.segments.shape[0] and m.camera is not None and m.camera.width == 320
    np.testing.assert_allclose(m.segments, sc.segments)
    doc["format_version"] = 99
    p.write_text(json.dumps(doc))
    with pytest.raises((FormatVersionError, TemplateError), match="version"):
        load_tracker_model(p)


def test_frustum_clipping_matches_dense_sampling() -> None:
    """Clipped segments == the span of densely sampled points that project inside the view bounds."""
    from rock_tracking.tracker.projection import _view_bounds, clip_to_frustum

    rng = np.random.default_rng(0)
    cam = PinholeCamera(320, 240, CAM.K, [-0.2, 0.05, 0.0, 0.0, 0.0])
    b = _view_bounds(cam)
    A = rng.uniform(-6, 6, (300, 3))
    B = rng.uniform(-6, 6, (300, 3))
    R, t = np.eye(3), np.zeros(3)
    A2, B2, keep = clip_to_frustum(A, B, R, t, b, 0.1)
    s = np.linspace(0, 1, 2001)
    for i in range(300):
        P = A[i] + s[:, None] * (B[i] - A[i])
        z = P[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            inside = (
                (z > 0.1)
                & (P[:, 0] / z >= b[0])
                & (P[:, 0] / z <= b[1])
                & (P[:, 1] / z >= b[2])
                & (P[:, 1] / z <= b[3])
            )
        if inside.sum() < 2:
            continue  # tangent cases: either answer is fine
        assert keep[i]
        lo, hi = s[inside].min(), s[inside].max()
        L = np.linalg.norm(B[i] - A[i])
        assert abs(np.linalg.norm(A2[i] - A[i]) / L - lo) < 1e-3
        assert abs(np.linalg.norm(B2[i] - A[i]) / L - hi) < 1e-3
    # the image corners are inside the bounds (nothing visible is clipped away)
    corners = cam.undistort_points(np.array([[0.0, 0.0], [319.0, 239.0]]))
    assert np.all(corners[:, 0] >= b[0]) and np.all(corners[:, 0] <= b[1])


def test_node_yaml_documents_every_parameter_with_the_core_defaults() -> None:
    """config/edge_tracker.yaml == TrackerConfig defaults, and every core parameter is in it."""
    import dataclasses
    from pathlib import Path

    import yaml

    from rock_msgs_py.paramspec import specs_of
    from rock_tracking.tracker import TrackerConfig

    path = Path(__file__).resolve().parents[1] / "config" / "edge_tracker.yaml"
    params = yaml.safe_load(path.read_text())["edge_tracker"]["ros__parameters"]
    specs = specs_of(TrackerConfig)
    assert {s.field for s in specs} == set(dataclasses.asdict(TrackerConfig()))
    defaults = {s.name: getattr(TrackerConfig(), s.field) for s in specs}  # ROS names (experimental.* too)
    for name, value in defaults.items():
        assert name in params, f"{name} missing from {path}"
        assert params[name] == value, f"{name}: yaml {params[name]!r} != default {value!r}"
    assert TrackerConfig.from_yaml(path) == TrackerConfig()
    text = path.read_text()
    for name in params:  # every parameter line carries a comment
        line = next(ln for ln in text.splitlines() if ln.strip().startswith(f"{name}:"))
        assert "#" in line, name


def test_an_edge_listed_once_per_face_is_one_model_edge() -> None:
    """A Pro-SP-style template lists an edge shared by two faces once per face (the second reversed): the
    tracker keeps it once, with both faces' normals, so its sites are neither sampled nor counted twice."""
    a, b, c = [-1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 1.0]
    down, toward = [0.0, 0.0, -1.0], [0.0, -1.0, 0.0]
    tpl = {
        "segments": [[a, b], [b, c], [b, a], [c, b]],
        # edge 0 and its reversed copy 2 carry the two faces in swapped slots; edge 1's copy 3 brings its
        # second face (a contour edge in one face's outline, a crease in the other's)
        "face_normals": [[toward, down], [toward, NAN3], [down, toward], [[1.0, 0.0, 0.0], toward]],
        "plane_ids": [3, 4, 5, 6],
        "T_slope_camera_init": look_at_wall(0, 0, 5.0),
    }
    m = TrackerModel.from_template(tpl)
    assert m.n_edges == 2
    np.testing.assert_array_equal(m.segments, np.asarray([[a, b], [b, c]]))
    np.testing.assert_array_equal(m.plane_ids, [3, 4])
    np.testing.assert_array_equal(m.edge_weight, [2.0, 2.0])  # in the fit, each weighs as its two copies did
    np.testing.assert_allclose(m.face_normals[0], [toward, down])
    np.testing.assert_allclose(m.face_normals[1], [toward, [1.0, 0.0, 0.0]])
    once = TrackerModel.from_template({**tpl, "segments": tpl["segments"][:2], "face_normals": m.face_normals})
    T = invert(m.T_slope_camera_init)
    s, s1 = sample_sites(m, CAM, T, 10.0, 5.0), sample_sites(once, CAM, T, 10.0, 5.0)
    assert s.uv.shape[0] == s1.uv.shape[0] > 0
    # the acquisition stages keep the template's own list (EdgeTracker._acq_edges); a list without repeats has none
    assert m.listed is not None and m.listed.n_edges == 4 and m.listed.listed is None and once.listed is None
    np.testing.assert_array_equal(m.listed.segments, np.asarray(tpl["segments"], float))
    # a model built directly keeps what it is given (the per-edge tests above rely on it)
    assert TrackerModel(np.asarray(tpl["segments"]), np.full((4, 2, 3), np.nan), look_at_wall(0, 0, 5.0)).n_edges == 4
