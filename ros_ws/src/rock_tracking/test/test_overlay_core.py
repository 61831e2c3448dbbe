"""Overlay core: projection vs an independent oracle, splatting vs a slow reference, culling, occlusion
against the synthetic renderer's depth, registration against its face ids, thresholds, banners."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from rock_msgs_py import rosenv

rosenv.apply()

from rock_geometry.camera import PinholeCamera  # noqa: E402
from rock_geometry.pose import invert  # noqa: E402
from rock_sim.overlay_scene import oblique_pose, site_camera, site_layers, small_site  # noqa: E402
from rock_tracking.overlay import OverlayConfig, OverlayError, OverlayRenderer, PoseStatus  # noqa: E402
from rock_tracking.overlay.splat import build_index, splat  # noqa: E402


@pytest.fixture(scope="module")
def site():
    return small_site(seed=3)


@pytest.fixture(scope="module")
def scene(site):
    """Half-size camera with distortion, an oblique pose (blocks hide parts of the face) and its render."""
    from rock_susceptibility.template.render import SiteRenderer

    cam = site_camera(site, 0.5)
    T = oblique_pose(site, 35.0, 2.5)
    res = SiteRenderer.from_site(site).render(cam.K, cam.width, cam.height, T, dist=cam.D, noise=False)
    return cam, T, res


def _renderer(cam, site, layers=("joint_sets",), **cfg):
    r = OverlayRenderer(cam, OverlayConfig(layers=list(layers), **cfg))
    for name, layer in site_layers(site).items():
        r.set_layer(name, layer["xyz"], values=layer["values"])
    return r


def reference_splat(P, T_cs, cam, size_m, min_px, max_px, bounds):
    """Slow, obviously correct z-buffer splat: per point, project with cv2.projectPoints, fill its square with
    fragments of depth Z + (splat world radius) * (d / r)^2."""
    H, W = cam.height, cam.width
    z = np.full((H, W), np.inf, np.float32)
    idx = np.full((H, W), -1, np.int64)
    Pc = P.astype(np.float64) @ T_cs[:3, :3].T + T_cs[:3, 3]
    rvec, _ = cv2.Rodrigues(T_cs[:3, :3])
    uv, _ = cv2.projectPoints(P.astype(np.float64), rvec, T_cs[:3, 3], cam.K, cam.D)
    uv = uv.reshape(-1, 2)
    for i in range(len(P)):
        X, Y, Z = Pc[i]
        if not (0.1 < Z < 1000.0):
            continue
        x, y = X / Z, Y / Z
        if not (bounds[0] <= x <= bounds[1] and bounds[2] <= y <= bounds[3]):
            continue
        r = min(max(0.5 * size_m * cam.fx / Z, 0.5 * min_px), 0.5 * max_px)
        u, v = uv[i]
        for vv in range(int(np.ceil(v - r)), int(np.floor(v + r)) + 1):
            for uu in range(int(np.ceil(u - r)), int(np.floor(u + r)) + 1):
                zf = np.float32(Z + ((uu - u) ** 2 + (vv - v) ** 2) * r * Z / cam.fx / r**2)  # depth sprite
                if 0 <= uu < W and 0 <= vv < H and zf < z[vv, uu]:
                    z[vv, uu] = zf
                    idx[vv, uu] = i
    return z, idx


def test_projection_matches_independent_oracle_with_gt_pose(site, scene) -> None:
    cam, T, _ = scene
    r = _renderer(cam, site)
    layer = site_layers(site)["joint_sets"]
    _, idx = r.splat_layer("joint_sets", T)
    drawn = np.unique(idx[idx >= 0])
    assert drawn.size > 1000
    uv = r.project_layer("joint_sets", T)[drawn]
    Tcs = invert(T)
    rvec, _ = cv2.Rodrigues(Tcs[:3, :3])
    ref, _ = cv2.projectPoints(layer["xyz"][drawn].astype(np.float64), rvec, Tcs[:3, 3], cam.K, cam.D)
    err = np.linalg.norm(uv - ref.reshape(-1, 2), axis=1)
    assert err.max() <= 1e-6  # the sub-pixel position the splat is centred on
    # and the pixel a point is drawn on (smallest splat) is within half a pixel of its true projection
    r1 = OverlayRenderer(cam, OverlayConfig(layers=["planar"], point_size_m=1e-6, min_point_px=1.0, threshold=0.0))
    centred = drawn[cam.in_image(uv, margin=0.5)]  # (a splat can reach into the image from just outside)
    pts = layer["xyz"][centred[:: max(1, centred.size // 200)]]
    for p in pts[:200]:
        r1.set_layer("planar", p[None, :], values=[1.0])
        _, one = r1.splat_layer("planar", T)
        vv, uu = np.nonzero(one == 0)
        assert vv.size == 1
        ref1, _ = cv2.projectPoints(p[None, :].astype(np.float64), rvec, Tcs[:3, 3], cam.K, cam.D)
        assert abs(uu[0] - ref1[0, 0, 0]) <= 0.5 + 1e-9 and abs(vv[0] - ref1[0, 0, 1]) <= 0.5 + 1e-9


def test_splat_kernel_matches_slow_reference() -> None:
    rng = np.random.default_rng(5)
    cam = PinholeCamera(
        80, 60, [[70.0, 0.0, 39.5], [0.0, 72.0, 29.5], [0.0, 0.0, 1.0]], [-0.1, 0.03, 0.001, -0.002, 0.0]
    )
    P = np.column_stack([rng.uniform(-3, 3, 800), rng.uniform(-2, 2, 800), rng.uniform(1.0, 9.0, 800)])
    P = P.astype(np.float32)
    T_sc = np.eye(4)
    T_sc[:3, 3] = [0.1, -0.2, -0.5]  # camera pose in the "slope" frame
    T_cs = invert(T_sc)
    r = OverlayRenderer(
        cam, OverlayConfig(layers=["planar"], point_size_m=0.12, min_point_px=1.0, max_point_px=9.0, lod_px=0.0)
    )
    r.set_layer("planar", P, values=np.ones(len(P)))
    z, idx = r.splat_layer("planar", T_sc)
    zr, ir = reference_splat(P, T_cs, cam, 0.12, 1.0, 9.0, r._bounds)
    assert np.isfinite(z).sum() > 500
    np.testing.assert_array_equal(np.isfinite(z), np.isfinite(zr))
    np.testing.assert_allclose(z[np.isfinite(z)], zr[np.isfinite(zr)], rtol=1e-5)
    assert np.mean(idx == ir) > 0.999  # ties of equal float32 depth may pick either point


def test_frustum_culling_loses_nothing_and_skips_chunks(site) -> None:
    cam = site_camera(site, 0.5)
    T = np.array(site.T_slope_camera_init, float)
    T[:3, 3] += T[:3, :3] @ np.array([0.0, 0.0, 3.0])  # closer: only a part of the site in view
    layer = site_layers(site)["joint_sets"]
    r = OverlayRenderer(cam, OverlayConfig(layers=["joint_sets"], lod_px=0.0))
    r.set_layer("joint_sets", layer["xyz"], values=layer["values"])
    z, idx = r.splat_layer("joint_sets", T)
    index = r.layers["joint_sets"].index
    out = r.render(np.zeros((cam.height, cam.width, 3), np.uint8), T)
    assert out.shape == (cam.height, cam.width, 3)
    assert 0 < r.info.visible_chunks["joint_sets"] < index.n_chunks
    # brute force: every chunk
    zb = np.full(z.shape, np.inf, np.float32)
    ib = np.full(z.shape, -1, np.int32)
    cfg = r.config
    splat(
        index,
        np.arange(index.n_chunks),
        invert(T),
        cam.K,
        cam.D,
        r._bounds,
        cfg.near_m,
        cfg.far_m,
        cfg.point_size_m,
        cfg.auto_size_factor,
        cfg.min_point_px,
        cfg.max_point_px,
        zb,
        ib,
    )
    np.testing.assert_array_equal(z, zb)
    np.testing.assert_array_equal(idx, np.where(ib >= 0, index.order[np.maximum(ib, 0)], -1))


def test_drawn_points_lie_on_the_visible_surface(site, scene) -> None:
    """Against the renderer's depth: the point drawn at a pixel is the visible rock there (not a hidden facet)."""
    cam, T, res = scene
    r = _renderer(cam, site)
    z, idx = r.splat_layer("joint_sets", T)
    both = np.isfinite(z) & np.isfinite(res.depth)
    rel = np.abs(z[both] - res.depth[both]) / res.depth[both]
    assert both.sum() > 5000
    assert np.mean(rel < 0.03) > 0.97
    # registration: the facet of the drawn point is the facet the renderer sees at that pixel
    ff = np.where(res.face_id >= 0, np.asarray(site.face_facet)[np.maximum(res.face_id, 0)], -1).astype(np.float32)
    m = (idx >= 0) & (ff >= 0)
    agree = np.zeros_like(m)
    agree[m] = np.asarray(site.cloud_facet)[idx[m]] == ff[m]
    k5 = np.ones((5, 5), np.uint8)
    border = cv2.dilate(ff, k5) != cv2.erode(ff, k5)  # within 2 px of a facet border (splats overlap there)
    assert agree[m].mean() > 0.85
    assert agree[m & ~border].mean() > 0.98


def test_points_on_hidden_facets_are_not_drawn(site) -> None:
    """Points of facets hidden behind nearer blocks (per the renderer's depth) leave no fragment in front of it."""
    from rock_susceptibility.template.render import SiteRenderer

    assert site.spec.hole_fraction == 0.0  # cloud holes would let far rock show through, rightly
    cam = site_camera(site, 0.5)
    T = oblique_pose(site, 35.0, 2.5)
    res = SiteRenderer.from_site(site).render(cam.K, cam.width, cam.height, T, dist=cam.D, noise=False)
    layer = site_layers(site)["joint_sets"]
    P = layer["xyz"]
    T_cs = invert(T)
    uv = cam.project_world(P, T_cs)
    Zc = (P.astype(np.float64) @ T_cs[:3, :3].T + T_cs[:3, 3])[:, 2]
    inside = cam.in_image(uv)
    iu = np.clip(np.round(uv[:, 0]), 0, cam.width - 1).astype(int)
    iv = np.clip(np.round(uv[:, 1]), 0, cam.height - 1).astype(int)
    d = np.where(inside, res.depth[iv, iu], np.nan)
    hidden = inside & np.isfinite(d) & (Zc > d * 1.1 + 0.3)
    assert hidden.sum() > 200, "the oblique view must hide some facets"

    def behind(z: np.ndarray, idx: np.ndarray) -> int:
        """Drawn pixels whose fragment lies behind the rendered surface at that very pixel."""
        m = (idx >= 0) & np.isfinite(res.depth)
        return int(np.count_nonzero(z[m] > res.depth[m] * 1.05 + 0.1))

    # a layer made of hidden points only ...
    r = OverlayRenderer(cam, OverlayConfig(layers=["planar"], threshold=0.0, occlusion="all"))
    r.set_layer("planar", P[hidden], values=np.ones(int(hidden.sum())))
    z_free, idx_free = r.splat_layer("planar", T)
    n_free = behind(z_free, idx_free)
    assert n_free > 200  # without occluders they would be drawn in front of the rock (the test can fail)
    # ... is hidden by the rest of the map (the joint-set cloud of the whole surface) ...
    r.set_layer("joint_sets", P, values=layer["values"])
    z_occ, idx_occ = r.splat_layer("planar", T)
    assert behind(z_occ, idx_occ) <= 0.03 * n_free  # a few silhouette pixels between sparse edge splats
    # ... or by the renderer's depth map
    r.remove_layer("joint_sets")
    z_d, idx_d = r.splat_layer("planar", T, depth=res.depth)
    assert behind(z_d, idx_d) == 0
    # and the full map drawn over the scene puts no point behind the visible rock
    r2 = OverlayRenderer(cam, OverlayConfig(layers=["joint_sets"]))
    r2.set_layer("joint_sets", P, values=layer["values"])
    z_all, idx_all = r2.splat_layer("joint_sets", T)
    assert behind(z_all, idx_all) <= 0.005 * np.count_nonzero(idx_all >= 0)


def test_occluders_that_the_drawn_layer_covers_cost_no_second_depth_pass(site) -> None:
    """The map layers share most points: with one drawn layer, only occluder points away from it are
    splatted in the separate depth pass, and the image equals the one made with every occluder."""
    from rock_sim.overlay_scene import sample_surface

    cam = site_camera(site, 0.5)
    T = oblique_pose(site)
    xyz, _ = sample_surface(site, 60_000, seed=3)
    # the planar layer has values on part of the surface (feasible zones are whole facets, here the left 70 %)
    feasible = xyz[:, 0] < np.quantile(xyz[:, 0], 0.7)
    frame = np.zeros((cam.height, cam.width, 3), np.uint8)
    images = {}
    for occ_layers in ("same", "superset"):
        r = OverlayRenderer(cam, OverlayConfig(layers=["planar"], threshold=0.0, occlusion="all"))
        r.set_layer("planar", xyz[feasible], values=np.ones(int(feasible.sum())))
        r.set_layer(
            "joint_sets",
            xyz[feasible] if occ_layers == "same" else xyz,
            values=np.zeros(int(feasible.sum()) if occ_layers == "same" else len(xyz)),
        )
        images[occ_layers] = r.render(frame, T)
        residual = r._merged[1].n_points if r._merged is not None else 0
        if occ_layers == "same":
            assert r.occluder_depth(T) is None  # nothing to add to the planar layer's own z-buffer
        else:
            assert 0.8 * (~feasible).sum() < residual <= (~feasible).sum()  # ~ the 30 % without a value
    # the extra occluders of the superset hide some planar points behind them, never more than a few %
    drawn = {k: np.count_nonzero(v[: cam.height - 12].any(axis=2)) for k, v in images.items()}
    assert 0.9 * drawn["same"] <= drawn["superset"] <= drawn["same"]


def test_background_occluder_build_never_stalls_a_frame(site) -> None:
    """In the live node the merged occluder is built in a thread after a layer change; frames drawn
    meanwhile use the drawn layer's own occlusion, and once it is built the result is the same as a
    renderer that builds it on the spot."""
    from rock_sim.overlay_scene import sample_surface

    cam = site_camera(site, 0.5)
    T = oblique_pose(site)
    xyz, _ = sample_surface(site, 60_000, seed=4)
    part = xyz[:, 0] < np.quantile(xyz[:, 0], 0.6)
    frame = np.zeros((cam.height, cam.width, 3), np.uint8)
    out = {}
    for bg in (False, True):
        r = OverlayRenderer(cam, OverlayConfig(layers=["planar"], threshold=0.0), background_occluder=bg)
        r.set_layer("planar", xyz[part], values=np.ones(int(part.sum())))
        r.set_layer("joint_sets", xyz, values=np.zeros(len(xyz)))
        first = r.occluder_depth(T)
        if bg:
            assert first is None  # not built yet: nothing waits for it
            assert r._building is not None
            r._building.join(timeout=60)
        out[bg] = r.render(frame, T)
    np.testing.assert_array_equal(out[True], out[False])


def test_the_occluder_can_be_built_before_the_first_frame(site) -> None:
    """prepare_occluder (the node calls it at start-up, before it takes camera frames) builds the merged
    occluder the first frame would otherwise start; that frame then has it and starts no build."""
    from rock_sim.overlay_scene import sample_surface

    cam = site_camera(site, 0.5)
    T = oblique_pose(site)
    xyz, _ = sample_surface(site, 60_000, seed=4)
    part = xyz[:, 0] < np.quantile(xyz[:, 0], 0.6)
    r = OverlayRenderer(cam, OverlayConfig(layers=["planar"], threshold=0.0), background_occluder=True)
    r.set_layer("planar", xyz[part], values=np.ones(int(part.sum())))
    r.set_layer("joint_sets", xyz, values=np.zeros(len(xyz)))
    assert r._merged is None
    r.prepare_occluder()
    assert r._building is not None  # started in the background
    r._building.join(timeout=60)
    assert r.prepare_occluder() and r._merged is not None
    building = r._building
    assert r.occluder_depth(T) is not None  # the first frame has it
    assert r._building is building  # and started nothing


def test_level_of_detail_draws_fewer_points_and_keeps_the_surface_closed(site) -> None:
    from rock_sim.overlay_scene import sample_surface

    cam = site_camera(site, 0.5)
    T = np.asarray(site.T_slope_camera_init, float)
    xyz, _ = sample_surface(site, 400_000, seed=2)  # ~0.5 px apart on this 320x240 view
    cov = {}
    n_in = {}
    for lod in (0.0, 1.5):
        r = OverlayRenderer(cam, OverlayConfig(layers=["planar"], threshold=0.0, lod_px=lod))
        r.set_layer("planar", xyz, values=np.ones(len(xyz)))
        out = r.render(np.zeros((cam.height, cam.width, 3), np.uint8), T)
        cov[lod] = out[: cam.height - 12].any(axis=2)
        n_in[lod] = r.info.points_in_view["planar"]
    assert n_in[1.5] < 0.5 * n_in[0.0]
    assert np.mean(cov[1.5][cov[0.0]]) > 0.97  # the same pixels are covered


def test_large_cameras_splat_the_map_on_a_smaller_raster_and_look_the_same(site) -> None:
    """map_max_width_px: a 1280x960 view splats on a 640x480 raster (a quarter of the fragments) and the
    upsampled map covers the same pixels, with the same colours, as the full-size splat."""
    cam = site_camera(site, 2.0)
    T = oblique_pose(site, 20.0, 1.0)
    img = np.full((cam.height, cam.width, 3), 90, np.uint8)
    outs, rasters = {}, {}
    for mw in (0, 640):
        r = _renderer(cam, site, layers=("joint_sets", "planar", "template_edges"), map_max_width_px=mw)
        r.set_layer("template_edges", site.edge_segments()[0])
        outs[mw] = r.render(img, T, PoseStatus("EDGE", 0.8, 2.0))
        rasters[mw] = r.splat_layer("planar", T)[1].shape
        edges = r.info.edges_drawn
        assert edges > 0 and r.info.pixels_drawn["planar"] > 0
    assert rasters == {0: (cam.height, cam.width), 640: (cam.height // 2, cam.width // 2)}
    assert outs[640].shape == img.shape
    body = slice(40, cam.height - 40)  # leave out the legend / status strips (drawn alike)
    a, b = (outs[mw][body].astype(np.int16) for mw in (0, 640))
    drawn_a, drawn_b = (np.abs(x - 90).sum(axis=2) > 0 for x in (a, b))
    iou = np.count_nonzero(drawn_a & drawn_b) / np.count_nonzero(drawn_a | drawn_b)
    assert iou > 0.99
    both = drawn_a & drawn_b
    assert np.median(np.abs(a - b).max(axis=2)[both]) <= 2  # the same colours where both draw
    # differences only along set borders (0.9 %; the raster one row off gives 2.3 %)
    assert np.mean(np.abs(a - b).max(axis=2)[both] > 40) < 0.015


def test_map_raster_follows_config_changes(site) -> None:
    cam = site_camera(site, 2.0)
    r = _renderer(cam, site, layers=("planar",))
    T = oblique_pose(site, 20.0, 1.0)
    assert r.splat_layer("planar", T)[0].shape == (480, 640)
    r.set_config(r.config.replace(map_max_width_px=320))
    assert r.map_camera.width == 320 and r.splat_layer("planar", T)[0].shape == (240, 320)
    r.set_config(r.config.replace(map_max_width_px=0))
    assert r.map_camera is r.camera
    with pytest.raises(OverlayError, match="map_max_width_px"):
        OverlayConfig(map_max_width_px=8)


def test_detail_halves_the_raster_and_full_detail_comes_back_unchanged(site) -> None:
    """set_detail(0.5) (the node's dynamic resolution): the map is splatted on a raster half as wide, covers the
    same pixels of the full-size image; back at 1.0 the overlay is bit for bit the one of a fresh renderer."""
    cam = site_camera(site, 1.0)
    T = oblique_pose(site, 20.0, 1.0)
    img = np.full((cam.height, cam.width, 3), 90, np.uint8)
    r = _renderer(cam, site, layers=("planar",))
    full = r.render(img, T, PoseStatus("EDGE", 0.8, 2.0))
    assert r.info.raster_px == (cam.width, cam.height)
    r.set_detail(0.5)
    half = r.render(img, T, PoseStatus("EDGE", 0.8, 2.0))
    assert r.info.raster_px == (cam.width // 2, cam.height // 2) and half.shape == img.shape
    body = slice(40, cam.height - 40)  # without the legend / status strips
    drawn_full, drawn_half = (np.abs(x[body].astype(np.int16) - 90).sum(axis=2) > 0 for x in (full, half))
    iou = np.count_nonzero(drawn_full & drawn_half) / np.count_nonzero(drawn_full | drawn_half)
    assert iou > 0.97
    raster = r.map_camera
    r.set_detail(1.0)
    assert np.array_equal(r.render(img, T, PoseStatus("EDGE", 0.8, 2.0)), full)
    r.set_detail(0.5)
    assert r.map_camera is raster  # the half-size raster is kept, not built again
    with pytest.raises(OverlayError, match="detail"):
        r.set_detail(0.0)


def test_variable_density_gets_local_splat_sizes() -> None:
    from rock_tracking.overlay.splat import build_index, chunk_spacing

    rng = np.random.default_rng(1)
    dense = np.column_stack([rng.uniform(0, 4, 40000), rng.uniform(0, 4, 40000), np.zeros(40000)])
    sparse = np.column_stack([rng.uniform(10, 14, 2500), rng.uniform(0, 4, 2500), np.zeros(2500)])
    idx = build_index(np.vstack([dense, sparse]), points_per_chunk=500)
    sp = chunk_spacing(idx)
    cx = idx.lo[:, 0]
    # Poisson points of density rho: the 4th neighbour lies ~ sqrt(4 / (pi rho)) away
    np.testing.assert_allclose(np.median(sp[cx < 4]), np.sqrt(4 / (np.pi * 2500)), rtol=0.25)
    np.testing.assert_allclose(np.median(sp[cx >= 10]), np.sqrt(4 / (np.pi * 156.25)), rtol=0.25)


def test_splat_size_scales_with_depth() -> None:
    cam = PinholeCamera(200, 200, [[100.0, 0, 99.5], [0, 100.0, 99.5], [0, 0, 1]])
    r = OverlayRenderer(cam, OverlayConfig(layers=["planar"], point_size_m=0.2, min_point_px=1, max_point_px=64))
    r.set_layer("planar", [[-0.25, 0.0, 2.0], [0.5, 0.0, 4.0]], values=[1.0, 1.0])  # u = 87 and 112 exactly
    _, idx = r.splat_layer("planar", np.eye(4))
    w_near = np.ptp(np.nonzero(idx == 0)[1]) + 1
    w_far = np.ptp(np.nonzero(idx == 1)[1]) + 1
    assert w_near == 11 and w_far == 5  # radius 0.1 m * 100 px / 2 m = 5 px -> centres u +- 5; 2.5 px at 4 m


def test_threshold_hides_but_still_occludes() -> None:
    cam = PinholeCamera(64, 64, [[60.0, 0, 31.5], [0, 60.0, 31.5], [0, 0, 1]])
    near = np.column_stack(
        [np.linspace(-0.2, 0.2, 40).repeat(40), np.tile(np.linspace(-0.2, 0.2, 40), 40), np.full(1600, 2.0)]
    )
    far = near.copy()
    far[:, 2] = 4.0
    far[:, :2] *= 8.0  # +-1.6 m at 4 m: +-24 px around the centre, the near rock covers +-6 px
    cfg = OverlayConfig(
        layers=["planar"], threshold=0.5, alpha=1.0, point_size_m=0.1, lod_px=0.0, legend=False, status_line=False
    )
    r = OverlayRenderer(cam, cfg)
    r.set_layer("planar", np.vstack([near, far]), values=np.r_[np.full(1600, 0.1), np.full(1600, 0.9)])
    img = np.zeros((64, 64, 3), np.uint8)
    out = r.render(img, np.eye(4))
    centre = out[28:36, 28:36]
    assert not centre.any(), "the low-susceptibility near rock is not drawn and hides the far high zone"
    ring = out[12:16, 12:52]
    assert ring.all(), "the far zone around the near rock is drawn"


def test_untrusted_pose_draws_banner_not_map(site, scene) -> None:
    cam, T, res = scene
    r = _renderer(cam, site, layers=("planar", "template_edges"))
    r.set_layer("template_edges", site.edge_segments()[0])
    good = r.render(res.rgb, T, PoseStatus("EDGE", 0.9, 1.0))
    assert r.info.drawn and not r.info.problem
    for pose, status, why in (
        (np.full((4, 4), np.nan), PoseStatus("EDGE"), "NaN"),
        (T, PoseStatus("NONE"), "NONE"),
        (None, PoseStatus("EDGE"), "no pose"),
        (T, PoseStatus("VIO", position_std_m=2.0), "uncertain"),
    ):
        r.set_config(r.config.replace(max_position_std_m=0.5))
        out = r.render(res.rgb, pose, status)
        assert not r.info.drawn and why in r.info.problem
        top = slice(0, int(cam.height * 0.3))  # above the banner: the plain image, no map
        np.testing.assert_array_equal(out[top], res.rgb[top])
        assert not np.array_equal(out, res.rgb)  # the banner is there
    assert not np.array_equal(good[: int(cam.height * 0.3)], res.rgb[: int(cam.height * 0.3)])


def test_several_layers_legend_and_determinism(site, scene) -> None:
    cam, T, res = scene
    r = _renderer(cam, site, layers=("joint_sets", "planar", "template_edges"))
    r.set_layer("template_edges", site.edge_segments()[0])
    a = r.render(res.rgb, T, PoseStatus("EDGE", 0.8, 2.0))
    assert r.info.pixels_drawn["joint_sets"] > 0 and r.info.pixels_drawn["planar"] > 0 and r.info.edges_drawn > 0
    kinds = [e.kind for e in r.legend_entries()]
    assert kinds == ["bar", "sets", "line"]
    labels = r.legend_entries()[1].labels
    assert labels[0] == "J1" and len(labels) == len(site.joint_sets)
    b = r.render(res.rgb, T, PoseStatus("EDGE", 0.8, 2.0))
    np.testing.assert_array_equal(a, b)


def test_bad_input_errors_name_the_problem(site) -> None:
    cam = site_camera(site, 0.5)
    with pytest.raises(OverlayError, match="unknown layer"):
        OverlayConfig(layers=["bogus"])
    with pytest.raises(OverlayError, match="alpha"):
        OverlayConfig(alpha=1.5)
    with pytest.raises(OverlayError, match="colormap"):
        OverlayConfig(colormap="no_such_map")
    with pytest.raises(OverlayError, match="unknown overlay option"):
        OverlayConfig.from_dict({"alpah": 0.5})
    r = OverlayRenderer(cam, OverlayConfig())
    with pytest.raises(OverlayError, match="NaN"):
        r.set_layer("planar", [[0.0, 0.0, np.nan]], values=[1.0])
    with pytest.raises(OverlayError, match="values"):
        r.set_layer("planar", [[0.0, 0.0, 1.0]], values=[1.0, 2.0])
    with pytest.raises(OverlayError, match="uint8 RGB"):
        r.render(np.zeros((10, 10, 3), np.uint8), np.eye(4))
    r.set_layer("planar", np.zeros((0, 3)), values=np.zeros(0))
    r.render(np.zeros((cam.height, cam.width, 3), np.uint8), np.eye(4))
    assert any("empty" in w for w in r.info.warnings)
    idx = build_index(np.zeros((0, 3)))
    assert idx.n_chunks == 0
