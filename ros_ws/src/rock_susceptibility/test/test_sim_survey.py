"""The simulated UAV survey (issue 23 §2): it differs from the truth by the configured amounts."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
from scipy.spatial import cKDTree

from rock_geometry.errors import FormatVersionError
from rock_sim.dfn import default_dfn_spec, generate_dfn_site
from rock_sim.survey import (
    SurveyErrorModel,
    load_survey_meta,
    save_survey,
    simulate_survey,
    uv_atlas,
)

MODEL = SurveyErrorModel(
    seed=3, angular_step_deg=0.35, poisson_depth=7, mesh_triangles=8000, translation_m=0.05, texture_size=512
)


@pytest.fixture(scope="module")
def site_and_survey():  # type: ignore[no-untyped-def]
    spec = default_dfn_spec(0, n_sets=5, width_m=6.0, height_m=5.0, make_cloud=False)
    for s in spec.joint_sets:
        s.spacing_m *= 0.6
    site = generate_dfn_site(spec)
    return site, simulate_survey(site, MODEL)


def _scene(site):  # type: ignore[no-untyped-def]
    scene = o3d.t.geometry.RaycastingScene()
    V, F = site.vertices.astype(np.float32), site.faces.astype(np.uint32)
    scene.add_triangles(o3d.core.Tensor(V), o3d.core.Tensor(F))
    return scene


def _umeyama(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Least-squares similarity dst ~ s R src + t (Umeyama 1991)."""
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - ms, dst - md
    U, S, Vt = np.linalg.svd(b.T @ a / len(src))
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(U @ Vt))
    R = U @ D @ Vt
    s = float(np.trace(np.diag(S) @ D) / (a**2).sum(axis=1).mean())
    T = np.eye(4)
    T[:3, :3] = s * R
    T[:3, 3] = md - s * R @ ms
    return T


def test_georeferencing_error_is_recovered_from_correspondences(site_and_survey) -> None:  # type: ignore[no-untyped-def]
    _, sv = site_and_survey
    T = sv["T_georef"]
    assert abs(np.linalg.norm(T[:3, 3]) - 0.05) < 1e-9
    s_true = float(np.cbrt(np.linalg.det(T[:3, :3])))
    assert abs(abs(s_true - 1.0) - MODEL.scale_error) < 1e-9
    Te = _umeyama(sv["truth_xyz"], sv["cloud_xyz"])
    assert np.linalg.norm(Te[:3, 3] - T[:3, 3]) < 0.005
    s_est = float(np.cbrt(np.linalg.det(Te[:3, :3])))
    assert abs(s_est - s_true) < 2e-4
    R_rel = (Te[:3, :3] / s_est) @ (T[:3, :3] / s_true).T
    ang = np.degrees(np.arccos(np.clip((np.trace(R_rel) - 1) / 2, -1, 1)))
    assert ang < 0.02
    # and the survey is off the truth by about the configured rotation (~0.1° -> mm over metres)
    R_true = T[:3, :3] / s_true
    assert abs(np.degrees(np.arccos((np.trace(R_true) - 1) / 2)) - MODEL.rotation_deg) < 1e-6


def test_noise_rms_matches_the_model_and_grows_with_range(site_and_survey) -> None:  # type: ignore[no-untyped-def]
    site, sv = site_and_survey
    Ti = np.linalg.inv(sv["T_georef"])
    back = sv["cloud_xyz"] @ Ti[:3, :3].T + Ti[:3, 3]
    # distance to the true surface, measured independently of the simulator's own bookkeeping
    scene = _scene(site)
    d = scene.compute_distance(o3d.core.Tensor(back.astype(np.float32))).numpy()
    lo, hi = MODEL.noise_min_m, MODEL.noise_max_m
    rms = float(np.sqrt(np.mean(d**2)))
    # noise along the ray projects onto the surface normal by cos(view angle) <= 1; smoothing adds a little
    assert 0.6 * lo < rms < 1.1 * hi
    assert abs(sv["meta"]["realised"]["noise_rms_m"] - rms) / rms < 0.6
    rng_m = np.linalg.norm(sv["truth_xyz"] - np.asarray(sv["meta"]["stations"])[sv["station_of"]], axis=1)
    near = rng_m < np.quantile(rng_m, 0.2)
    far = rng_m > np.quantile(rng_m, 0.8)
    assert np.sqrt(np.mean(sv["noise_m"][far] ** 2)) > 1.5 * np.sqrt(np.mean(sv["noise_m"][near] ** 2))


def test_holes_under_overhanging_roofs(site_and_survey) -> None:  # type: ignore[no-untyped-def]
    site, sv = site_and_survey
    Ti = np.linalg.inv(sv["T_georef"])
    tree = cKDTree(sv["cloud_xyz"] @ Ti[:3, :3].T + Ti[:3, 3])
    rng = np.random.default_rng(0)
    fn = site.face_normals
    tri = site.vertices[site.faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    holes = {}
    for name, sel in (("roof", fn[:, 2] < -0.5), ("other", fn[:, 2] >= -0.5)):
        assert sel.any(), f"the test site must have {name} faces"
        idx = rng.choice(np.flatnonzero(sel), 20000, p=area[sel] / area[sel].sum())
        a, b = rng.uniform(size=(2, 20000))
        m = a + b > 1
        a[m], b[m] = 1 - a[m], 1 - b[m]
        P = tri[idx, 0] + a[:, None] * (tri[idx, 1] - tri[idx, 0]) + b[:, None] * (tri[idx, 2] - tri[idx, 0])
        holes[name] = float((tree.query(P)[0] > 0.05).mean())
    assert holes["roof"] > 0.03
    assert holes["roof"] > 5 * holes["other"]


def test_mesh_is_reconstructed_blunter_and_decimated(site_and_survey) -> None:  # type: ignore[no-untyped-def]
    site, sv = site_and_survey
    mesh = sv["mesh"]
    assert 0 < len(mesh.triangles) <= MODEL.mesh_triangles
    Ti = np.linalg.inv(sv["T_georef"])
    V = np.asarray(mesh.vertices) @ Ti[:3, :3].T + Ti[:3, 3]
    scene = _scene(site)
    d = scene.compute_distance(o3d.core.Tensor(V.astype(np.float32))).numpy()
    assert np.median(d) < 0.03  # it is the rock ...
    assert np.quantile(d, 0.95) > 0.01  # ... but not the exact polyhedron


def test_metadata_roundtrip_and_version(site_and_survey, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    _, sv = site_and_survey
    d = save_survey(sv, tmp_path / "sv", "truth")
    meta = load_survey_meta(d)
    assert meta["error_model"]["seed"] == MODEL.seed
    np.testing.assert_allclose(np.asarray(meta["georef"]["T"]), sv["T_georef"])
    assert (d / "cloud.ply").is_file() and (d / "mesh.obj").is_file() and meta["files"]["mesh"] == "mesh.obj"
    bad = json.loads((d / "survey.json").read_text())
    bad["format_version"] = 99
    (d / "survey.json").write_text(json.dumps(bad))
    with pytest.raises(FormatVersionError, match="format_version"):
        load_survey_meta(d)


def test_mesh_is_textured_from_the_flight_photos(site_and_survey, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    from rock_susceptibility.cloud_io import read_mesh

    _site, sv = site_and_survey
    tex = sv["meta"]["realised"]["texture"]
    assert tex["texture_size"] == 512 and tex["photos"] == MODEL.station_rows * MODEL.station_cols
    assert tex["texels_from_photos_fraction"] > 0.6  # the rest: seen by no photo, vertex colours
    d = save_survey(sv, tmp_path / "sv")
    mesh = read_mesh(d / "mesh.obj", origin=np.zeros(3))
    assert mesh.texture is not None and mesh.texture.shape[:2] == (512, 512) and mesh.uv is not None
    assert len(mesh.faces) == len(sv["mesh"].triangles)
    # the photos carry the rock's detail (texture, shading, shadows): more contrast than the vertex colours
    vc = np.asarray(sv["mesh"].vertex_colors)
    img = mesh.texture.astype(float) / 255.0
    used = img.max(axis=2) > 0
    assert img[used].std() > 1.2 * vc.std()


def test_survey_is_deterministic(site_and_survey) -> None:  # type: ignore[no-untyped-def]
    site, sv = site_and_survey
    model = SurveyErrorModel(**{**MODEL.__dict__, "texture_size": 0})
    again = simulate_survey(site, model)
    np.testing.assert_array_equal(np.asarray(again["mesh"].vertices), np.asarray(sv["mesh"].vertices))
    np.testing.assert_array_equal(again["cloud_xyz"], sv["cloud_xyz"])


def test_texture_atlas_is_deterministic(site_and_survey) -> None:  # type: ignore[no-untyped-def]
    """The survey's UV atlas depends only on its mesh: computed again it is identical (issue 29: Open3D's
    ``compute_uvatlas`` seeds from ``std::random_device``, so the texture and the template built on it changed)."""
    _site, sv = site_and_survey
    V = np.asarray(sv["mesh"].vertices)
    F = np.asarray(sv["mesh"].triangles).astype(np.int64)
    again = uv_atlas(V, F, MODEL.texture_size)
    np.testing.assert_array_equal(again, sv["mesh_uv"])
    assert again.shape == (len(F), 3, 2) and again.min() >= 0.0 and again.max() <= 1.0
