"""VGSI ranking, Pro-SP accuracy and gradient support, ALL / CENTER baselines, bad input — on a tiny wall."""

from __future__ import annotations

import numpy as np
import pytest
from tmpl_fixtures import make_wall, wall_config

from rock_geometry.template import EdgeTemplate, TemplateError, load_template
from rock_susceptibility.template.pipeline import build
from rock_susceptibility.template.report import edge_gradient_support
from rock_susceptibility.template.views import MeshView
from rockar_tools.bench_template import edge_distances, weighted_median


@pytest.fixture(scope="module")
def wall():
    return make_wall(0)


@pytest.fixture(scope="module")
def prosp(wall):
    return build(
        wall.vertices,
        wall.faces,
        wall.planes,
        wall_config(-8.0),
        "pro_sp",
        vertex_colors=wall.vertex_colors,
        progress=False,
    )


def test_vgsi_ranks_prominent_above_clutter_and_single_plane(wall):
    cfg = wall_config(0.0, positions=3, path_length_m=16.0)
    res = build(wall.vertices, wall.faces, wall.planes, cfg, "pro_sp", vertex_colors=wall.vertex_colors, progress=False)
    by_pos = {v.position_m: v for v in res.vgsi.views}
    assert sorted(by_pos) == [-8.0, 0.0, 8.0]
    prom, clut, single = by_pos[-8.0], by_pos[0.0], by_pos[8.0]
    assert prom.score > 2 * max(clut.score, single.score, 1e-9)
    assert res.vgsi.chosen.position_m == -8.0
    assert prom.n_prominent >= 20
    assert single.n_prominent <= 1
    assert prom.c1 > clut.c1  # clutter: few Canny edges on dominant-plane boundaries


def test_prosp_edges_on_true_facet_lines(wall, prosp):
    t = prosp.template
    assert t.kind == "PRO_SP" and len(t) > 20
    d, w = edge_distances(t.segments, wall.gt_segments)
    assert weighted_median(d, w) <= 0.02
    assert np.percentile(d, 90) <= 0.05
    # every segment has the plane normal on the inside, outward (towards the observer, -y)
    assert np.isfinite(t.face_normals[:, 0]).all()
    assert (t.face_normals[:, 0, 1] < 0).all()
    assert set(t.plane_ids.tolist()) <= {p.id for p in wall.planes}
    assert t.patches is not None and len(t.patches["faces"]) > 100


def test_prosp_edges_have_gradient_support(wall, prosp):
    t = prosp.template
    mv = MeshView(wall.vertices, wall.faces, vertex_colors=wall.vertex_colors)
    r = mv.render(t.K, t.camera["width"], t.camera["height"], t.T_slope_camera_init)
    frac, vis_len = edge_gradient_support(t, r.rgb, r.depth, t.K, t.T_slope_camera_init, radius_px=2.0)
    assert vis_len > 0.5 * t.total_length
    assert frac >= 0.8
    # the check can fail: a template shifted by 10 cm sideways is not supported
    shifted = EdgeTemplate(
        t.kind, t.segments + [0.1, 0, 0], t.face_normals, t.plane_ids, t.T_slope_camera_init, t.camera
    )
    frac2, _ = edge_gradient_support(shifted, r.rgb, r.depth, t.K, t.T_slope_camera_init, radius_px=2.0)
    assert frac2 < 0.6


def test_build_is_deterministic(wall, prosp):
    again = build(
        wall.vertices,
        wall.faces,
        wall.planes,
        wall_config(-8.0),
        "pro_sp",
        vertex_colors=wall.vertex_colors,
        progress=False,
    )
    np.testing.assert_array_equal(again.template.segments, prosp.template.segments)
    np.testing.assert_array_equal(again.template.T_slope_camera_init, prosp.template.T_slope_camera_init)


def test_baselines_all_and_center(wall, prosp):
    kw = {"vertex_colors": wall.vertex_colors, "progress": False}
    all_ = build(wall.vertices, wall.faces, wall.planes, wall_config(-8.0), "all", **kw).template
    cen = build(wall.vertices, wall.faces, wall.planes, wall_config(-8.0), "center", **kw).template
    assert all_.kind == "ALL" and cen.kind == "CENTER"
    assert 0 < cen.total_length < all_.total_length
    # CENTER edges project into the central half of the image
    from rock_susceptibility.template.views import project_points

    uv, _ = project_points(cen.segments.mean(axis=1), cen.T_slope_camera_init, cen.K)
    assert (np.abs(uv[:, 0] - 319.5) <= 0.25 * 640 + 20).all()
    # the crease threshold matters: at 60 deg no sawtooth crease (about 35-60 deg) is left but silhouettes
    strict = build(
        wall.vertices, wall.faces, wall.planes, wall_config(-8.0, baseline={"normal_threshold_deg": 80.0}), "all", **kw
    ).template
    assert strict.total_length < 0.5 * all_.total_length


def test_no_dominant_planes_in_rectangle(wall):
    cfg = wall_config(0.0)  # the clutter region: only small planes
    with pytest.raises(TemplateError, match=r"no dominant structural planes.*lower"):
        build(wall.vertices, wall.faces, wall.planes, cfg, "pro_sp", vertex_colors=wall.vertex_colors, progress=False)
    with pytest.raises(TemplateError, match="another rectangle"):
        build(wall.vertices, wall.faces, [], wall_config(-8.0), "pro_sp", progress=False)


def test_mesh_without_texture_renders_flat(wall, tmp_path):
    res = build(
        wall.vertices,
        wall.faces,
        wall.planes,
        wall_config(-8.0, report_enabled=True),
        "pro_sp",
        out_dir=tmp_path,
        progress=False,
    )
    assert "flat shading" in res.shading
    assert len(res.template) > 20  # the shading alone shows the facets
    md = (tmp_path / "report.md").read_text()
    assert "flat shading" in md and "| position [m] |" in md
    assert (tmp_path / "report" / "template_overlay.png").exists()
    assert load_template(tmp_path).kind == "PRO_SP"


def test_unwelded_mesh_gives_the_same_template(wall, prosp):
    """OBJ meshes with per-corner UVs arrive with every vertex repeated per face; topology must not care."""
    V = wall.vertices[wall.faces].reshape(-1, 3)
    F = np.arange(len(V)).reshape(-1, 3)
    vc = wall.vertex_colors[wall.faces].reshape(-1, 3)
    res = build(V, F, wall.planes, wall_config(-8.0), "pro_sp", vertex_colors=vc, progress=False)
    assert len(res.template) == len(prosp.template)
    np.testing.assert_allclose(res.template.total_length, prosp.template.total_length, rtol=1e-9)


def test_assign_and_grow_reach_the_creases(wall):
    """Clusters that stop 0.25 m short of the creases (as k-NN local planes do) grow back exactly to them."""
    from rock_susceptibility.template.geometry import MeshTopology
    from rock_susceptibility.template.planes import StructuralPlane, assign_faces, grow_patches

    topo = MeshTopology.from_mesh(wall.vertices, wall.faces)
    cent = wall.vertices[wall.faces].mean(axis=1)
    shrunk = []
    for p in wall.planes[:50]:  # the prominent facets
        c = p.cloud
        lo, hi = c.min(axis=0), c.max(axis=0)
        keep = (c[:, 0] > lo[0] + 0.25) & (c[:, 0] < hi[0] - 0.25) & (c[:, 2] > lo[2] + 0.25) & (c[:, 2] < hi[2] - 0.25)
        shrunk.append(StructuralPlane(p.id, p.set_id, p.centroid, p.normal, p.points, p.area_m2, None, c[keep]))
    fp = assign_faces(wall.vertices, wall.faces, topo.normals, shrunk, 0.05, 12.0, 0.15)
    grown = grow_patches(fp, topo.edge_faces, wall.vertices, wall.faces, topo.normals, shrunk, 0.6, 10.0, 12.0)
    for p in wall.planes[:50:7]:
        xa, za = p.cloud[:, 0].min(), p.cloud[:, 2].min()
        truth = (np.floor((cent[:, 0] - xa) / 0.8 + 1e-9) == 0) & (np.floor((cent[:, 2] - za) / 1.0 + 1e-9) == 0)
        truth &= cent[:, 0] <= -4.0
        assert (fp == p.id).sum() < truth.sum()  # the shrunk outline misses the strip along the creases
        np.testing.assert_array_equal(grown == p.id, truth)
