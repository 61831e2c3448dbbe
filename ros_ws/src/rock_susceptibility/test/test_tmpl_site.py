"""The issue's checks on the synthetic DFN site (``rock_sim.dfn``, seed 0): Pro-SP edges on the true facet
intersection lines, image gradient support from the chosen pose.  (VGSI's ranking of prominent / clutter /
single-plane regions is checked on the designed wall of test_tmpl_build.py: a DFN site has no such regions.)"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from rock_susceptibility.template.geometry import sample_segments
from rock_susceptibility.template.pipeline import build
from rock_susceptibility.template.planes import planes_from_site
from rock_susceptibility.template.views import MeshView, project_points
from rockar_tools.bench_template import edge_distances, weighted_median
from tests.support.sites import default_site


@pytest.fixture(scope="module")
def site():
    return default_site(0)


@pytest.fixture(scope="module")
def built(site):
    w, h = site.camera_size
    cfg = {
        "camera": {"width": int(w), "height": int(h), "K": np.asarray(site.camera_K).tolist()},
        "tir": {"corners": np.asarray(site.tir_corners).tolist(), "observer_distance_m": 6.0},
        "vgsi": {"positions": 3},
        "report": {"enabled": False},
    }
    planes = planes_from_site(site)
    return build(site.vertices, site.faces, planes, cfg, "pro_sp", texture=site.texture, uv=site.uv, progress=False)


def test_prosp_edges_on_ground_truth_lines(site, built):
    res = built
    t = res.template
    # a non-trivial template: several planes and many metres of edge (a DFN face has few, long joint traces:
    # 16 segments, 33.5 m on seed 0; the old generator's template had >= 20 short ones)
    assert len(set(t.plane_ids.tolist())) >= 3 and t.total_length >= 20.0
    gt, _, _ = site.edge_segments()
    d, w = edge_distances(t.segments, np.asarray(gt, dtype=np.float64))
    assert weighted_median(d, w) <= 0.02
    # and nearly all of the length, not just the median, is on them
    assert np.average(d <= 0.05, weights=w) >= 0.9


def _sobel_support(t, rgb, depth, K, T, radius_px=2, thr=12.0):
    """Independent oracle: Sobel gradient magnitude above ``thr`` [grey levels/px] within ``radius_px``."""
    g = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float64)
    g = cv2.GaussianBlur(g, (3, 3), 0)
    mag = np.hypot(cv2.Sobel(g, cv2.CV_64F, 1, 0, ksize=3), cv2.Sobel(g, cv2.CV_64F, 0, 1, ksize=3)) / 8.0
    strong = cv2.dilate((mag >= thr).astype(np.uint8), np.ones((2 * radius_px + 1,) * 2, np.uint8)) > 0
    pts, wl = sample_segments(t.segments, 0.01)
    uv, z = project_points(pts, T, K)
    h, w = depth.shape
    ui, vi = np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int)
    ok = (z > 0) & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    ui, vi = np.clip(ui, 0, w - 1), np.clip(vi, 0, h - 1)
    near = np.zeros(len(z), bool)
    for dy in (-2, 0, 2):
        for dx in (-2, 0, 2):
            near |= z <= depth[np.clip(vi + dy, 0, h - 1), np.clip(ui + dx, 0, w - 1)] + 0.05 + 0.01 * z
    vis = ok & near
    return float((wl * (vis & strong[vi, ui])).sum() / (wl * vis).sum()), float((wl * vis).sum())


def test_prosp_edges_have_gradient_support_from_chosen_pose(site, built):
    res = built
    t = res.template
    mv = MeshView(site.vertices, site.faces, texture=site.texture, uv=site.uv)
    r = mv.render(t.K, t.camera["width"], t.camera["height"], t.T_slope_camera_init)
    frac, vis_len = _sobel_support(t, r.rgb, r.depth, t.K, t.T_slope_camera_init)
    assert vis_len >= 0.8 * t.total_length
    assert frac >= 0.8
