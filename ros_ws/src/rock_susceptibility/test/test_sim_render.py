"""Tests of the ray-cast renderer (rock_susceptibility.template.render) against the site's ground truth."""

from __future__ import annotations

import logging
import math

import cv2
import numpy as np
import pytest

from rock_sim.dfn import default_dfn_spec, generate_dfn_site
from rock_susceptibility.template.render import RenderError, SiteRenderer


@pytest.fixture(scope="module")
def site():
    return generate_dfn_site(default_dfn_spec(5, width_m=9.0, height_m=7.0, texel_m=0.02, make_cloud=False))


@pytest.fixture(scope="module")
def renderer(site):
    return SiteRenderer.from_site(site)


def _project(K, T_slope_camera, pts):
    """Pinhole projection (no distortion) of slope points -> pixels (N, 2), camera z (N,)."""
    Tinv = np.linalg.inv(T_slope_camera)
    pc = pts @ Tinv[:3, :3].T + Tinv[:3, 3]
    uv = np.stack([K[0, 0] * pc[:, 0] / pc[:, 2] + K[0, 2], K[1, 1] * pc[:, 1] / pc[:, 2] + K[1, 2]], axis=1)
    return uv, pc[:, 2]


def _side_pose(site, dx=0.8, yaw_deg=6.0):
    T = site.T_slope_camera_init.copy()
    a = math.radians(yaw_deg)
    Rz = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    T[:3, :3] = Rz @ T[:3, :3]
    T[:3, 3] += [dx, 0.3, 0.4]
    return T


def test_deterministic(site, renderer):
    K, (w, h) = site.camera_K, site.camera_size
    a = renderer.render(K, w, h, site.T_slope_camera_init, rng=np.random.default_rng(3))
    b = renderer.render(K, w, h, site.T_slope_camera_init, rng=np.random.default_rng(3))
    c = renderer.render(K, w, h, site.T_slope_camera_init, rng=np.random.default_rng(4))
    assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth) and np.array_equal(a.face_id, b.face_id)
    assert not np.array_equal(a.rgb, c.rgb)
    assert np.array_equal(a.face_id, c.face_id)
    assert a.rgb.shape == (h, w, 3) and a.rgb.dtype == np.uint8
    assert a.depth.dtype == np.float32 and a.face_id.dtype == np.int32


def _edge_errors(site, lab, depth, K, T):
    """For samples along visible two-sided sharp GT edges projected with pose T: how far [px] pixels of
    the two facets reach across the projected edge line (<= 0: perfectly separated)."""
    h, w = lab.shape
    segs, pairs, normals = site.edge_segments()
    cam = T[:3, 3]
    cosang = np.einsum("ij,ij->i", normals[:, 0], np.nan_to_num(normals[:, 1]))
    errs = []
    for (a, b), (fa, fb), (na, nb), c in zip(segs, pairs, normals, cosang):
        if fb < 0 or c > math.cos(math.radians(20)):
            continue
        mid = 0.5 * (a + b)
        if (na @ (mid - cam)) >= 0 or (nb @ (mid - cam)) >= 0:
            continue  # one facet faces away: a silhouette, not a two-sided edge
        (pa, pb), _ = _project(K, T, np.array([a, b]))
        L = np.linalg.norm(pb - pa)
        if L < 12:
            continue
        d = (pb - pa) / L
        nrm2 = np.array([-d[1], d[0]])
        for s in np.linspace(0.2, 0.8, max(2, int(L / 6))):
            p3 = a + s * (b - a)
            (uv,), (z,) = _project(K, T, p3[None])
            iu, iv = int(round(uv[0])), int(round(uv[1]))
            if not (2 <= iu < w - 2 and 2 <= iv < h - 2):
                continue
            win_d = depth[iv - 1 : iv + 2, iu - 1 : iu + 2]
            if np.min(np.abs(win_d - z)) > 0.01 * z:
                continue  # occluded
            ys, xs = np.mgrid[iv - 1 : iv + 2, iu - 1 : iu + 2]
            win = lab[iv - 1 : iv + 2, iu - 1 : iu + 2].ravel()
            sd = (np.stack([xs.ravel(), ys.ravel()], 1) - uv) @ nrm2  # signed distance to the edge [px]
            in_a, in_b = win == fa, win == fb
            if not in_a.any() or not in_b.any():
                continue
            sign = 1.0 if sd[in_a].mean() > sd[in_b].mean() else -1.0
            errs.append(max(float(np.max(-sign * sd[in_a])), float(np.max(sign * sd[in_b]))))
    return np.array(errs)


@pytest.mark.parametrize("pose", ["init", "side"])
def test_rendered_edges_land_on_projected_ground_truth(site, renderer, pose):
    """Every visible sharp facet edge separates the two facets' pixels to within 1 px of its projection."""
    K, (w, h) = site.camera_K, site.camera_size
    T = site.T_slope_camera_init if pose == "init" else _side_pose(site)
    res = renderer.render(K, w, h, T, noise=False)
    lab = np.where(res.face_id >= 0, site.face_facet[np.maximum(res.face_id, 0)], -1)
    errs = _edge_errors(site, lab, res.depth, K, T)
    assert len(errs) >= 150, len(errs)
    assert errs.max() <= 1.0, errs.max()
    # the check can fail: the same render judged against a pose 4 px off (a 0.4° yaw) is rejected
    a = math.radians(4.0 * 180 / math.pi / K[0, 0])
    Ry = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    T_off = T.copy()
    T_off[:3, :3] = T[:3, :3] @ Ry
    errs_off = _edge_errors(site, lab, res.depth, K, T_off)
    assert len(errs_off) > 20 and errs_off.max() > 1.0


def test_depth_matches_the_labelled_plane(site, renderer):
    K, (w, h) = site.camera_K, site.camera_size
    T = _side_pose(site, dx=-0.5, yaw_deg=-4)
    res = renderer.render(K, w, h, T, noise=False)
    rng = np.random.default_rng(0)
    hit = np.flatnonzero(res.face_id.ravel() >= 0)
    assert len(hit) > 0.5 * w * h
    pick = rng.choice(hit, 500, replace=False)
    v, u = np.unravel_index(pick, (h, w))
    ray_c = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(len(u))], axis=1)
    ray_w = ray_c @ T[:3, :3].T
    fac = site.face_facet[res.face_id.ravel()[pick]]
    n = site.facet_normals[fac]
    p0 = np.array([f.point for f in site.facets])[fac]
    z_true = np.einsum("ij,ij->i", p0 - T[:3, 3], n) / np.einsum("ij,ij->i", ray_w, n)
    z = res.depth.ravel()[pick]
    assert np.allclose(z, z_true, rtol=1e-4, atol=1e-4)


def test_lens_distortion_maps_points_to_their_facet(site, renderer):
    K, (w, h) = site.camera_K, site.camera_size
    D = np.array([-0.28, 0.09, 0.001, -0.0005, -0.01])
    T = site.T_slope_camera_init
    res = renderer.render(K, w, h, T, dist=D, noise=False)
    und = renderer.render(K, w, h, T, noise=False)
    # the distorted image is not the undistorted one
    assert (res.face_id != und.face_id).mean() > 0.05
    # triangle centroids lie inside their facet, at least a third of the triangle's smallest height
    # from its boundary; project them with OpenCV's plumb_bob model and look up the label there
    Tinv = np.linalg.inv(T)
    rvec, _ = cv2.Rodrigues(Tinv[:3, :3])
    tri = site.vertices[site.faces]
    cen = tri.mean(axis=1)
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    longest = np.max(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2), axis=1)
    margin_m = area2 / longest / 3.0
    pc = cen @ Tinv[:3, :3].T + Tinv[:3, 3]
    margin_px = K[0, 0] * margin_m / np.maximum(pc[:, 2], 1e-3) * 0.7  # distortion shrinks the periphery
    facing = np.einsum("ij,ij->i", site.face_normals, cen - T[:3, 3]) < 0
    cand = np.flatnonzero((margin_px > 2.0) & (pc[:, 2] > 0.5) & facing)
    px, _ = cv2.projectPoints(cen[cand], rvec, Tinv[:3, 3], K, D)
    px = px.reshape(-1, 2)
    tot = ok = 0
    for k, (uu, vv) in zip(cand, px):
        iu, iv = int(round(uu)), int(round(vv))
        if not (0 <= iu < w and 0 <= iv < h) or res.face_id[iv, iu] < 0:
            continue
        if abs(res.depth[iv, iu] - pc[k, 2]) > 2e-3 * pc[k, 2]:
            continue  # occluded (the centroid's depth differs from the visible surface's)
        tot += 1
        ok += int(site.face_facet[res.face_id[iv, iu]] == site.face_facet[k])
    assert tot >= 30
    assert ok == tot


def test_illuminance_controls_brightness_noise_and_shadows(site, renderer):
    K, (w, h) = site.camera_K, site.camera_size
    T = site.T_slope_camera_init
    hi = renderer.render(K, w, h, T, illuminance_lux=6650, rng=np.random.default_rng(0))
    lo = renderer.render(K, w, h, T, illuminance_lux=141, rng=np.random.default_rng(0))
    lo2 = renderer.render(K, w, h, T, illuminance_lux=141, rng=np.random.default_rng(1))
    hi2 = renderer.render(K, w, h, T, illuminance_lux=6650, rng=np.random.default_rng(1))
    rock = hi.face_id >= 0
    assert lo.rgb[rock].mean() < 0.7 * hi.rgb[rock].mean()
    noise_lo = np.std(lo.rgb.astype(float) - lo2.rgb.astype(float))
    noise_hi = np.std(hi.rgb.astype(float) - hi2.rgb.astype(float))
    assert noise_lo > 1.5 * noise_hi
    # contrast (std of the rock pixels relative to their mean) falls with the light
    clean_hi = renderer.render(K, w, h, T, illuminance_lux=6650, noise=False)
    clean_lo = renderer.render(K, w, h, T, illuminance_lux=141, noise=False)
    g_hi = clean_hi.rgb[rock].astype(float).mean(axis=1)
    g_lo = clean_lo.rgb[rock].astype(float).mean(axis=1)
    assert g_lo.std() / g_lo.mean() < g_hi.std() / g_hi.mean()
    # cast shadows: a low sun from the east or the west darkens pixels that plain Lambert shading would light
    # (which side shadows more depends on the relief: on this DFN face the west sun, the east one hardly);
    # shadows never brighten a pixel
    shadowed = []
    for sun in ((0.9, -0.3, 0.3), (-0.9, -0.3, 0.3)):
        sh = renderer.render(K, w, h, T, sun_dir=sun, noise=False)
        ns = renderer.render(K, w, h, T, sun_dir=sun, noise=False, shadows=False)
        darker = sh.rgb.astype(int).sum(axis=2) < ns.rgb.astype(int).sum(axis=2) - 10
        shadowed.append(darker[rock].mean())
        assert (sh.rgb.astype(int) <= ns.rgb.astype(int)).all()
    assert 0.01 < max(shadowed) < 0.7, shadowed


def test_sky_ground_blur_and_fallbacks(site, renderer, caplog):
    K, (w, h) = site.camera_K, site.camera_size
    T = site.T_slope_camera_init.copy()
    T[:3, 3] += [0.0, -25.0, 0.0]  # far back: the cliff, the sky above it and the ground below it
    res = renderer.render(K, w, h, T, noise=False)
    miss = res.face_id < 0
    assert np.isinf(res.depth[miss]).all() and np.isfinite(res.depth[~miss]).all()
    top = res.rgb[:5][miss[:5]].astype(float)
    assert len(top) and top.mean() > 80 and (top[:, 2] > top[:, 0]).all()  # bright blue-ish sky
    bottom = res.rgb[-5:][miss[-5:]].astype(float)
    assert len(bottom) and 20 < bottom.mean() < 200 and np.abs(bottom.mean(0) - top.mean(0)).sum() > 30
    # motion blur removes high-frequency energy
    sharp = renderer.render(K, w, h, site.T_slope_camera_init, noise=False)
    blur = renderer.render(K, w, h, site.T_slope_camera_init, noise=False, motion_blur_px=9.0)
    gx = lambda im: np.abs(np.diff(im.astype(float).mean(axis=2), axis=1)).mean()  # noqa: E731
    assert gx(blur.rgb) < 0.7 * gx(sharp.rgb)
    assert np.array_equal(blur.face_id, sharp.face_id)
    # vertex colours and the flat fallback
    vc = np.full((len(site.vertices), 3), 150, np.uint8)
    r2 = SiteRenderer(site.vertices, site.faces, vertex_colors=vc)
    assert r2.render(K, w, h, site.T_slope_camera_init, noise=False).rgb.mean() > 20
    with caplog.at_level(logging.WARNING):
        r3 = SiteRenderer(site.vertices, site.faces)
    assert "flat" in caplog.text
    assert r3.render(K, w, h, site.T_slope_camera_init, noise=False).rgb.std() > 3


def test_bad_input_is_rejected(site, renderer):
    K, (w, h) = site.camera_K, site.camera_size
    with pytest.raises(RenderError, match="4x4"):
        renderer.render(K, w, h, np.eye(3))
    with pytest.raises(RenderError, match="illuminance"):
        renderer.render(K, w, h, site.T_slope_camera_init, illuminance_lux=0)
    with pytest.raises(RenderError, match="faces"):
        SiteRenderer(site.vertices, np.array([[0, 1, len(site.vertices)]]))
    with pytest.raises(RenderError, match="uv"):
        SiteRenderer(site.vertices, site.faces, texture=site.texture, uv=np.zeros((3, 3, 2)))


@pytest.mark.parametrize("lux", [6650.0, 141.0])
def test_compiled_shading_matches_numpy_reference(site, renderer, lux):
    """The numba kernels compute the same image as the plain numpy path (mesh, ground, sky, shadows)."""
    K, (w, h) = site.camera_K, site.camera_size
    T = site.T_slope_camera_init.copy()
    T[:3, 3] += [1.0, -9.0, 0.0]  # cliff, ground and sky in view
    a = renderer.render(K, w, h, T, noise=False, illuminance_lux=lux, backend="numba")
    b = renderer.render(K, w, h, T, noise=False, illuminance_lux=lux, backend="numpy")
    assert np.array_equal(a.face_id, b.face_id) and np.array_equal(a.depth, b.depth)
    d = np.abs(a.rgb.astype(int) - b.rgb.astype(int))
    assert d.max() <= 2 and d.mean() < 0.05  # OpenCV's fixed-point bilinear vs exact bilinear
    with pytest.raises(RenderError, match="backend"):
        renderer.render(K, w, h, T, backend="opengl")
    vc = np.random.default_rng(0).integers(0, 255, (len(site.vertices), 3)).astype(np.uint8)
    r2 = SiteRenderer(site.vertices, site.faces, vertex_colors=vc)
    a2 = r2.render(K, w, h, T, noise=False, backend="numba")
    b2 = r2.render(K, w, h, T, noise=False, backend="numpy")
    assert np.abs(a2.rgb.astype(int) - b2.rgb.astype(int)).max() <= 1
