"""The fracture-network (DFN) site generator (issue 23 §1): realised spacing, joint-face labels, formats."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest

from rock_sim.dfn import (
    default_dfn_spec,
    generate_dfn_site,
    generate_planes,
    point_mechanisms,
    realised_spacing,
)
from rock_sim.geometry import FaceFrame
from rock_sim.site_io import load_site, save_site
from rock_sim.site_spec import SiteError
from rock_susceptibility.orientation import dip_dipdir_to_normal
from rock_susceptibility.template.render import SiteRenderer


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4, 5])
def test_configured_mean_spacing_is_realised_on_scanlines(seed: int) -> None:
    """Within ±10 % on every set with >= 30 planes on each scanline (the issue's criterion)."""
    spec = default_dfn_spec(seed)
    for s in spec.joint_sets:
        s.spacing_m *= 0.25  # enough planes along every set normal in a small volume
    fr = FaceFrame.from_outward_normal(dip_dipdir_to_normal(spec.face_dip_deg, spec.face_dip_direction_deg))
    planes = generate_planes(spec, fr, np.array([[-6.0, 0.0, -4.0], [6.0, 10.0, 3.0]]))
    checked = 0
    for k, s in enumerate(spec.joint_sets):
        r = realised_spacing(planes, k, fr)
        assert len(r["scanlines"]) == 5
        if r["planes_per_scanline_min"] < 30:
            continue
        checked += 1
        assert abs(r["mean_spacing_m"] / s.spacing_m - 1.0) <= 0.10, (k, r["mean_spacing_m"], s.spacing_m)
    assert checked >= 2, "the test volume must give at least two sets with 30 planes per scanline"


def test_exponential_and_lognormal_shapes_differ() -> None:
    """Same mean, different shape: the exponential's median is well below its mean, the log-normal's less so."""
    spec = default_dfn_spec(0)
    for s in spec.joint_sets:
        s.spacing_m = 0.3
    spec.joint_sets[0].spacing_distribution = "exponential"
    spec.joint_sets[1].spacing_distribution = "lognormal"
    spec.joint_sets[1].spacing_cv = 0.3
    fr = FaceFrame.from_outward_normal(dip_dipdir_to_normal(75.0, 180.0))
    planes = generate_planes(spec, fr, np.array([[-10.0, 0.0, -8.0], [10.0, 12.0, 6.0]]))
    r_exp = realised_spacing(planes, 0, fr)
    r_log = realised_spacing(planes, 1, fr)
    # theory: exponential (shifted 5 cm) ~0.72, log-normal cv 0.3 ~0.96; plane scatter widens both a little
    assert r_exp["median_spacing_m"] / r_exp["mean_spacing_m"] < 0.8
    assert r_log["median_spacing_m"] / r_log["mean_spacing_m"] > 0.82


@pytest.fixture(scope="module")
def sites() -> dict:
    out = {}
    for seed in (0, 3):
        for fs in (None, 0):
            spec = default_dfn_spec(seed, face_set=fs, width_m=6.0, height_m=5.0)
            for s in spec.joint_sets:
                s.spacing_m *= 0.6
            out[seed, fs] = generate_dfn_site(spec)
    return out


def test_exposed_faces_are_joint_faces_on_their_planes(sites: dict) -> None:
    for site in sites.values():
        planes = site.ground_truth["dfn"]["planes"]
        total = sum(f.area_m2 for f in site.facets)
        joint_area = 0.0
        for f in site.facets:
            if f.set_id < 0:
                assert f.kind in ("talus", "residue", "step")
                continue
            assert f.kind == "joint"
            pl = planes[f.plane_id]
            assert pl["set_id"] == f.set_id
            np.testing.assert_allclose(f.normal, pl["normal"], atol=1e-12)
            tri = np.flatnonzero(site.face_facet == f.id)
            v = site.vertices[site.faces[tri]].reshape(-1, 3)
            assert np.abs(v @ np.asarray(pl["normal"]) - pl["offset"]).max() < 1e-6
            joint_area += f.area_m2
        dfn = site.ground_truth["dfn"]
        assert dfn["gap_area_fraction"] < 0.01  # no surface behind a missed cell worth speaking of
        assert dfn["step_area_fraction"] < 0.01  # walls closing steps left by cells thinner than the grid
        assert joint_area / total > 0.8  # the rest is the talus apron
        assert any(f.overhang for f in site.facets)


def test_face_set_forms_most_of_the_face(sites: dict) -> None:
    """With ``face_set=0`` the envelope is parallel to J1 (and J1 fully persistent), which then holds the
    largest exposed area, more than on the same seed with an oblique face.  Not a guarantee: at the default
    10 x 8 m size it holds on 4 of seeds 0-5 (docs/METHOD.md)."""
    for seed in (0, 3):
        fracs = [s["exposed_area_fraction"] for s in sites[seed, 0].ground_truth["dfn"]["sets"]]
        fracs_oblique = [s["exposed_area_fraction"] for s in sites[seed, None].ground_truth["dfn"]["sets"]]
        assert int(np.argmax(fracs)) == 0
        assert fracs[0] > 0.35
        assert fracs[0] > fracs_oblique[0] + 0.05


def test_ground_truth_records_realised_quantities_and_loads(sites: dict, tmp_path: Path) -> None:
    site = sites[0, None]
    for s in site.ground_truth["dfn"]["sets"]:
        assert s["spacing"]["mean_spacing_m"] > 0 and s["spacing"]["median_spacing_m"] > 0
        assert 0.0 <= s["persistence_probability"] <= 0.98
        if s["exposed_facets"]:
            assert s["trace_length_m"]["mean"] > 0
    bits = point_mechanisms(site)
    assert bits.shape == (len(site.cloud_xyz),) and bits.max() <= 7
    save_site(site, tmp_path / "s")
    back = load_site(tmp_path / "s")
    assert len(back.faces) == len(site.faces)
    assert back.ground_truth["dfn"]["counts"] == site.ground_truth["dfn"]["counts"]
    r = SiteRenderer.from_site(back)
    K = back.camera_K.copy()
    K[:2] *= 0.25
    res = r.render(K, 160, 120, back.T_slope_camera_init, noise=False)
    assert np.isfinite(res.depth[40:80, 40:120]).mean() > 0.95


def test_weathered_edges_are_rounded_into_the_rock() -> None:
    r = 0.04
    spec = default_dfn_spec(1, width_m=4.0, height_m=3.5, weathering_radius_m=r, make_cloud=False)
    for s in spec.joint_sets:
        s.spacing_m *= 0.6
    sharp = generate_dfn_site(replace(spec, weathering_radius_m=0.0))
    site = generate_dfn_site(spec)
    dfn = site.ground_truth["dfn"]
    moved = np.zeros(len(site.faces), bool)
    moved[dfn["weathered_face_ids"]] = True
    assert 0.01 < dfn["weathered_area_fraction"] < 0.3
    assert dfn["weathered_folded_area_fraction"] < 0.005
    planes = dfn["planes"]
    for f in site.facets:  # the rest stays exactly on its plane
        if f.set_id < 0:
            continue
        tri = np.flatnonzero((site.face_facet == f.id) & ~moved)
        v = site.vertices[site.faces[tri]].reshape(-1, 3)
        if len(v):
            assert np.abs(v @ np.asarray(planes[f.plane_id]["normal"]) - planes[f.plane_id]["offset"]).max() < 1e-6
    # the rounded surface lies inside the sharp one, by at most a fillet's depth
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(sharp.vertices.astype(np.float32)), o3d.core.Tensor(sharp.faces.astype(np.uint32))
    )
    vm = np.unique(site.faces[moved])
    pts = site.vertices[vm]
    d = scene.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()
    assert d.max() < 1.5 * r and np.quantile(d, 0.9) > 5e-4  # (the vertices of moved triangles: not all moved)
    w_round = site.frame.to_face(pts)[:, 2]
    hit = scene.cast_rays(
        o3d.core.Tensor(
            np.column_stack([pts + 0.5 * site.frame.e_w, np.tile(-site.frame.e_w, (len(pts), 1))]).astype(np.float32)
        )
    )["t_hit"].numpy()
    ok = np.isfinite(hit)
    w_sharp = w_round[ok] + 0.5 - hit[ok]
    assert np.mean(w_round[ok] <= w_sharp + 1e-6) > 0.97


def test_weathering_radius_is_bounded() -> None:
    with pytest.raises(SiteError, match="weathering_radius_m"):
        generate_dfn_site(default_dfn_spec(0, weathering_radius_m=0.2))


def test_a_site_that_shows_its_back_is_rebuilt_deeper_then_refused() -> None:
    spec = default_dfn_spec(0, width_m=3.0, height_m=2.5, make_cloud=False)
    site = generate_dfn_site(spec)
    assert site.ground_truth["dfn"]["model_depth_used_m"] == spec.model_depth_m
    with pytest.raises(SiteError, match="shows the back"):
        generate_dfn_site(spec, max_gap_fraction=-1.0)
