"""Tap to query (:mod:`rock_tracking.view.query`) against the ground truth of the committed site ``bags/site``.

The maps are prepared from the committed survey (``bags/survey``), which is misregistered from the rock by
its georeferencing error, so a tap is asked at the camera's pose in the survey's frame
(:func:`rock_sim.session.model_frame_pose`), as the tablet's tracker reports it, and the map points are
mapped back into the rock's frame for the truth lookups.  Detected sets and planes are matched to
ground-truth ids first (Hungarian); a pixel's truth is the facet the site renderer shows there, pixels
within 3 px of another facet left out.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.ndimage import maximum_filter, minimum_filter

from conftest import REPO
from rock_geometry.camera import PinholeCamera
from rock_geometry.errors import ConfigError, RockARError

SITE = REPO / "bags" / "site"
SURVEY = REPO / "bags" / "survey"
pytestmark = pytest.mark.skipif(not (SITE / "ground_truth.json").is_file(), reason="bags/site is not committed")


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    from tests.support.prepared_site import prepared_committed_site

    return prepared_committed_site(tmp_path_factory)


@pytest.fixture(scope="module")
def sq(prepared):
    from rock_tracking.view.query import SiteQuery

    return SiteQuery.load(prepared)


@pytest.fixture(scope="module")
def truth():
    gt = json.loads((SITE / "ground_truth.json").read_text())
    face_facet = np.load(SITE / "mesh_labels.npz")["face_facet"]
    return gt, face_facet


@pytest.fixture(scope="module")
def georef() -> np.ndarray:
    """The survey's georeferencing error ``p_survey = S p_true`` (4x4 similarity)."""
    from rock_sim.survey import load_survey_meta

    return np.asarray(load_survey_meta(SURVEY)["georef"]["T"], np.float64)


def gt_plane_key(facet: dict) -> tuple[int, int] | None:
    return (int(facet["set_id"]), int(facet["plane_id"])) if facet["set_id"] >= 0 else None


@pytest.fixture(scope="module")
def id_maps(sq, truth, georef):
    """{gt set index: detected set id}, {detected plane id: gt (set, plane)}."""
    import open3d as o3d

    from rock_sim.site_io import load_site
    from rock_susceptibility.discontinuities.evaluate import match_sets

    gt, face_facet = truth
    sets = match_sets(sq.set_orientations, [(s["dip_deg"], s["dip_direction_deg"]) for s in gt["joint_sets"]])
    set_map = {t: sq.set_names[d] for t, d in sets.pairs}
    # planes by overlap: ground-truth plane of each analysed point = the facet of its nearest mesh face
    site = load_site(SITE)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.asarray(site.vertices, np.float32)), o3d.core.Tensor(np.asarray(site.faces, np.uint32))
    )
    xyz_true = np.linalg.solve(georef[:3, :3], (sq.xyz - georef[:3, 3]).T).T  # survey frame -> the rock's
    prim = scene.compute_closest_points(o3d.core.Tensor(xyz_true.astype(np.float32)))["primitive_ids"].numpy()
    keys = [gt_plane_key(gt["facets"][int(face_facet[f])]) for f in prim]
    gt_keys = sorted({k for k in keys if k is not None})
    det = sorted({int(p) for p in sq.plane_index if p >= 0})
    gi, di = {k: i for i, k in enumerate(gt_keys)}, {p: i for i, p in enumerate(det)}
    counts = np.zeros((len(gt_keys), len(det)))
    for k, p in zip(keys, sq.plane_index):
        if k is not None and p >= 0:
            counts[gi[k], di[int(p)]] += 1
    # a joint plane of the fracture network crops out in several places, each a plane of its own for the
    # analysis: every detected plane maps to the true plane most of its points lie on (many to one)
    plane_map = {
        sq.planes[det[j]]["id"]: gt_keys[int(np.argmax(counts[:, j]))] for j in range(len(det)) if counts[:, j].any()
    }
    return set_map, plane_map


def test_tapped_pixels_give_the_matched_set_and_plane_and_the_distance(sq, truth, id_maps, georef):
    from rock_sim.session import model_frame_pose
    from rock_sim.site_io import load_site
    from rock_susceptibility.template.render import SiteRenderer

    gt, face_facet = truth
    set_map, plane_map = id_maps
    assert len(set_map) == len(gt["joint_sets"])  # every set found (seed 7 at 5 cm: all four)
    cam = PinholeCamera.from_yaml(SITE / "camera.yaml")
    T = np.asarray(gt["init_pose"]["T_slope_camera"], np.float64)
    # a camera 1.5 m to the side, turned 8° (yaw about the slope's z): not the template's pose
    c, s = math.cos(math.radians(8)), math.sin(math.radians(8))
    T2 = T.copy()
    T2[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ T[:3, :3]
    T2[:3, 3] += [1.5, 0.3, 0.2]
    renderer = SiteRenderer.from_site(load_site(SITE))
    rng = np.random.default_rng(3)
    for pose in (T, T2):
        res = renderer.render(cam.K, cam.width, cam.height, pose, dist=cam.D, noise=False)
        facet = np.where(res.face_id >= 0, face_facet[np.maximum(res.face_id, 0)], -1)
        interior = (maximum_filter(facet, 7) == facet) & (minimum_filter(facet, 7) == facet) & (facet >= 0)
        in_set = interior & (np.array([f["set_id"] for f in gt["facets"]])[np.maximum(facet, 0)] >= 0)
        vs, us = np.nonzero(in_set)
        pick = rng.choice(len(us), 300, replace=False)
        uv = np.column_stack([us[pick], vs[pick]]).astype(np.float64)
        answers = sq.query_pixels(model_frame_pose(georef, pose), cam, uv)
        scale = float(np.cbrt(np.linalg.det(georef[:3, :3])))
        n_set = n_plane = n_answered = n_planes_asked = 0
        errs: list[float] = []
        n_hole = 0
        for (u, v), a in zip(uv, answers):
            if a is None:  # a hole of the survey (behind an occluder, under a roof): nothing to answer
                n_hole += 1
                continue
            f = gt["facets"][int(facet[int(v), int(u)])]
            # distance along the ray = z-depth x |ray| / z of the ray (the renderer gives z-depth)
            xy = cam.undistort_points([[u, v]])[0]
            errs.append(a.distance_m - scale * res.depth[int(v), int(u)] * math.hypot(1.0, *xy))
            if a.set_id is None:
                continue
            n_answered += 1
            n_set += a.set_id == set_map.get(int(f["set_id"]))
            key = gt_plane_key(f)
            if key in plane_map.values():
                n_planes_asked += 1
                n_plane += plane_map.get(a.plane_id) == key
        # the distance along the ray, as the survey's map gives it (its noise is 1-3 cm, smoothed over 3 cm)
        assert np.abs(errs).max() <= 0.02, np.percentile(np.abs(errs), [50, 90, 100])
        assert n_hole <= 0.02 * len(uv), n_hole  # a survey hole here and there
        assert n_answered >= 0.8 * len(uv), n_answered  # analysed points near most hits
        assert n_set >= 0.95 * n_answered, (n_set, n_answered)
        assert n_planes_asked >= 0.5 * n_answered
        assert n_plane >= 0.9 * n_planes_asked, (n_plane, n_planes_asked)


def test_answer_fields_and_misses(sq, truth):
    gt, _ = truth
    cam = PinholeCamera.from_yaml(SITE / "camera.yaml")
    T = np.asarray(gt["init_pose"]["T_slope_camera"], np.float64)
    a = sq.query(T, cam, cam.cx, cam.cy)
    assert a is not None
    d = a.to_dict()
    json.dumps(d)  # serialisable
    assert set(d["susceptibility"]) == {"planar", "wedge", "toppling"}
    assert all(v is None or 0.0 <= v <= 1.0 for v in d["susceptibility"].values())
    assert a.label().endswith(tuple("0123456789")) or "·" in a.label()
    # the camera centre + distance x unit ray lands on the point
    assert np.linalg.norm(a.point - T[:3, 3]) == pytest.approx(a.distance_m, rel=1e-6)
    # outside the image, or looking away from the cliff: no answer
    assert sq.query(T, cam, -5.0, 10.0) is None
    assert sq.query(T, cam, cam.width + 1.0, 10.0) is None
    T_away = T.copy()
    T_away[:3, :3] = T[:3, :3] @ np.diag([-1.0, 1.0, -1.0])  # turned 180° about the camera's y axis
    assert sq.query(T_away, cam, cam.cx, cam.cy) is None
    with pytest.raises(RockARError, match="NaN"):
        sq.query(np.full((4, 4), np.nan), cam, 1.0, 1.0)


def test_load_names_what_is_missing(tmp_path):
    from rock_tracking.view.query import SiteQuery

    with pytest.raises(ConfigError, match="prepare all"):
        SiteQuery.load(tmp_path / "nothing")
    (tmp_path / "discontinuities").mkdir()
    with pytest.raises(ConfigError, match=r"joint_sets.json is missing"):
        SiteQuery.load(tmp_path)


def test_load_reads_an_obj_site_without_its_texture(prepared, monkeypatch):
    """The field view node loads the site for its taps: an OBJ mesh is read by rock_geometry's triangle reader,
    not by ``read_mesh`` (trimesh with the texture image: 72 MB more in the node, measured on the demo site)."""
    import rock_susceptibility.cloud_io as cloud_io
    from rock_tracking.view.query import SiteQuery

    def no_read_mesh(*a, **k):
        raise AssertionError("read_mesh (trimesh + texture) called for an OBJ site mesh")

    monkeypatch.setattr(cloud_io, "read_mesh", no_read_mesh)
    q = SiteQuery.load(prepared)
    assert q.geometry.n_faces > 0


def test_the_field_view_s_site_colours_and_warm_up_load_no_numba(prepared):
    """What the field view node does besides serving frames (load the site, warm the tap query with a distorted
    camera, the legend's colours) loads no numba / LLVM (94 MB resident in the node when the overlay package
    imported its renderer), no matplotlib, no Open3D, and (issue 28 §2) no OpenCV (the legend's colours come
    from overlay.palette), no scipy (the nearest points from RadiusGrid), no trimesh or PIL (the binary PLYs
    read with numpy): Embree for the ray cast is its one heavy library."""
    import json as _json
    import subprocess
    import sys

    code = (
        "import json, sys\nimport numpy as np\n"
        "from rock_geometry.camera import PinholeCamera\n"
        "from rock_tracking.nodes.field_view import _colors\n"
        "from rock_tracking.overlay.palette import LAYER_TITLES, joint_set_colors\n"
        "from rock_tracking.view.query import SiteQuery\n"
        f"q = SiteQuery.load({str(prepared)!r})\n"
        "K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])\n"
        "q.warm_up(PinholeCamera(640, 480, K, np.array([-0.1, 0.02, 0.0, 0.0, 0.0])))\n"
        "assert _colors('viridis') and len(joint_set_colors(4)) == 4 and LAYER_TITLES\n"
        "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    loaded = set(_json.loads(out.stdout.strip().splitlines()[-1]))
    assert not {"numba", "llvmlite", "matplotlib", "open3d", "cv2", "scipy", "trimesh", "PIL"} & loaded, sorted(loaded)
    assert "embreex" in loaded  # the one heavy library it uses: the ray cast
