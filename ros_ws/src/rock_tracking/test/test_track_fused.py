"""Compiled tracking stage (tracker.fused) against the NumPy / OpenCV path on the same inputs (block scene, seeded)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from rock_geometry.camera import PinholeCamera
from rock_geometry.pose import invert, se3_exp
from rock_sim.tracker_scene import BlockRenderer, block_scene, edge_contrast
from rock_tracking.tracker import EdgeTracker, SiteState, TrackerConfig
from rock_tracking.tracker.fused import (
    OCCLUSION_REFRESH_FRACTION,
    OcclusionCache,
    StageBuffers,
    fit_stage_nb,
    gray_pyramid,
    sample_sites_nb,
    search_edges_nb,
)
from rock_tracking.tracker.moving_edges import build_pyramid, search_edges
from rock_tracking.tracker.projection import (
    OcclusionTester,
    TrackerModel,
    _field_radius2,
    _view_bounds,
    sample_sites,
)
from rock_tracking.tracker.robust import AITKEN_RHO_MAX, camera_vector, fit_pose
from rock_tracking.tracker.supervisor import Measurement, pose_delta
from rock_tracking.tracker.tracker import search_mode_args, search_peak_args, site_step, stop_px

CAM = PinholeCamera(320, 240, np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]]), [-0.1, 0.02, 0, 0, 0])


def _scene(seed: int) -> tuple[Any, BlockRenderer, TrackerModel]:
    sc = block_scene(seed)
    tpl = sc.template(CAM, kind="PRO_SP", edges=edge_contrast(sc) >= 15.0)
    return sc, BlockRenderer(sc), TrackerModel.from_template(tpl)


def _poses(T_sc: np.ndarray, rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """T_camera_slope near a T_slope_camera (up to 0.4 m, 8 deg): partly clipped and culled views."""
    return [
        se3_exp(np.r_[rng.uniform(-0.4, 0.4, 3), np.deg2rad(rng.uniform(-8, 8, 3))]) @ invert(T_sc) for _ in range(n)
    ]


def _kernel_sites(
    model: TrackerModel,
    cam: PinholeCamera,
    T: np.ndarray,
    step: float,
    margin: float,
    cache: OcclusionCache | None = None,
) -> tuple[StageBuffers, int]:
    buf = StageBuffers(model.n_edges * 200)
    R, t = np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3])
    m = model.n_edges
    occ = (
        (cache.occ, cache.start, cache.centers, cache.stale)
        if cache
        else (np.zeros(1, np.uint8), np.zeros(m + 1, np.int64), np.zeros((m, 3)), np.zeros(m, np.uint8))
    )
    centroid = model.segments.reshape(-1, 3).mean(axis=0)
    args = (
        model.segments,
        model.face_normals,
        R,
        t,
        camera_vector(cam),
        cam.min_depth,
        cam.width,
        cam.height,
        _view_bounds(cam),
        0.05,
        step,
        margin,
        200,
        _field_radius2(cam),
        cache is not None,
        *occ,
        OCCLUSION_REFRESH_FRACTION,
        centroid,
        buf.P,
        buf.Q,
        buf.edge,
        buf.uv,
        buf.normal,
        buf.state,
    )
    n = sample_sites_nb(*args)
    if cache is not None and cache.stale.any():
        cache.refresh(-R.T @ t)
        n = sample_sites_nb(*args)
        assert not cache.stale.any()
    return buf, n


@pytest.mark.parametrize("seed", [0, 2])
def test_sites_kernel_matches_sample_sites(seed: int) -> None:
    sc, _, model = _scene(seed)
    for T in _poses(sc.T_slope_camera_init, np.random.default_rng(seed), 12):
        ref = sample_sites(model, CAM, T, 7.0, 8.0, 200, None)
        buf, n = _kernel_sites(model, CAM, T, 7.0, 8.0)
        assert n == ref.n
        np.testing.assert_array_equal(buf.edge[:n], ref.edge)
        np.testing.assert_array_equal(buf.state[:n], ref.state)
        np.testing.assert_allclose(buf.P[:n], ref.P, atol=1e-12)
        np.testing.assert_allclose(buf.Q[:n], ref.Q, atol=1e-12)
        np.testing.assert_allclose(buf.uv[:n], ref.uv, atol=1e-9)
        ok = ref.state == SiteState.OK
        np.testing.assert_allclose(buf.normal[:n][ok], ref.normal[ok], atol=1e-9)


def test_occlusion_cache_agrees_with_the_ray_cast_per_site() -> None:
    sc, _, model = _scene(1)
    tester = OcclusionTester(model.patch_vertices, model.patch_faces)  # type: ignore[arg-type]
    cache = OcclusionCache(model, tester)
    rng = np.random.default_rng(5)
    agree, occluded, total = 0, 0, 0
    T0 = invert(sc.T_slope_camera_init)
    for k in range(10):
        # a slow walk: the cache is recomputed only when the camera centre moved far enough
        T = se3_exp(np.r_[0.03 * k, 0.01 * k, 0.0, 0.0, np.deg2rad(0.4 * k), 0.0]) @ T0
        T = se3_exp(np.r_[rng.normal(0, 0.005, 3), rng.normal(0, 0.001, 3)]) @ T
        ref = sample_sites(model, CAM, T, 5.0, 5.0, 200, tester)
        buf, n = _kernel_sites(model, CAM, T, 5.0, 5.0, cache)
        assert n == ref.n
        vis = ref.state != SiteState.OUT_OF_IMAGE
        np.testing.assert_array_equal(buf.state[:n] == SiteState.OUT_OF_IMAGE, ~vis)
        agree += int(np.sum(buf.state[:n][vis] == ref.state[vis]))
        occluded += int(np.sum(ref.state[vis] == SiteState.OCCLUDED))
        total += int(vis.sum())
    assert occluded > 0.05 * total  # the scene does occlude (blocks stand out of the wall)
    assert agree >= 0.97 * total
    assert cache.rays < 10 * cache.points.shape[0]  # not recomputed on every frame


@pytest.mark.parametrize("seed", [0, 3])
@pytest.mark.parametrize("line_pair_px, nearest", [(0.0, 1.0), (6.0, 1.0), (6.0, 0.5)])
@pytest.mark.parametrize("log_eps, climb", [(0.0, False), (2.0, True)])
def test_search_kernel_matches_search_edges(
    seed: int, line_pair_px: float, nearest: float, log_eps: float, climb: bool
) -> None:
    sc, ren, model = _scene(seed)
    rng = np.random.default_rng(seed)
    img = ren.render(CAM, sc.T_slope_camera_init, rng=rng)
    lev = build_pyramid(img if img.ndim == 2 else img[:, :, 0], 1, 0.0)[0]
    T = _poses(sc.T_slope_camera_init, rng, 1)[0]
    sites = sample_sites(model, CAM, T, 3.0, 8.0, 200, None)
    ref = search_edges(
        lev, sites.uv, sites.normal, sites.state, 6, 3.0, 20.0, nearest, line_pair_px, 0.5, True, log_eps, climb
    )
    n = sites.n
    st = sites.state.copy()
    x, off, strength = np.zeros((n, 2)), np.zeros(n), np.zeros(n)
    search_edges_nb(
        lev.gray,
        lev.grad_scale,
        n,
        sites.uv,
        sites.normal,
        st,
        6,
        3.0,
        float(np.cos(np.deg2rad(20.0))),
        nearest,
        line_pair_px,
        0.5,
        True,
        x,
        off,
        strength,
        log_eps,
        None,
        climb,
    )
    # cv2.remap samples the Sobel images at 1/32 px and rounds to integers: borderline sites may differ
    assert np.mean(st == ref.state) > 0.97
    both = (st == SiteState.OK) & (ref.state == SiteState.OK)
    assert both.sum() > 50
    d = np.abs(off[both] - ref.offset[both])
    assert np.median(d) < 0.05 and np.mean(d < 0.3) > 0.95  # a near-tie of two peaks may flip
    np.testing.assert_allclose(x[both], sites.uv[both] + off[both, None] * sites.normal[both], atol=1e-12)
    np.testing.assert_array_equal(x[st != SiteState.OK], sites.uv[st != SiteState.OK])


def test_pyramid_without_sobel_images_keeps_the_levels() -> None:
    img = np.random.default_rng(0).integers(0, 255, (121, 163)).astype(np.uint8)
    for blur in (0.0, 1.2):
        ref, new = build_pyramid(img, 3, blur), gray_pyramid(img, 3, blur)
        for a, b in zip(ref, new):
            np.testing.assert_array_equal(a.gray, b.gray)
        assert new[0].src is new[0].gray if blur == 0 else not np.array_equal(new[0].src, new[0].gray)


def test_fit_kernel_matches_fit_pose_trust_region_and_outliers() -> None:
    rng = np.random.default_rng(3)
    n = 150
    T_true = se3_exp([0.1, -0.2, 0.3, 0.05, -0.02, 0.01])
    Pc = np.c_[rng.uniform(-2, 2, (n, 2)), 5.0 + rng.uniform(-0.5, 0.5, n)]
    P = (Pc - T_true[:3, 3]) @ T_true[:3, :3]
    d = rng.normal(size=(n, 3))
    Q = P + 0.05 * d / np.linalg.norm(d, axis=1, keepdims=True)
    x = CAM.project(Pc) + rng.normal(0, 0.4, (n, 2))
    x[:12] += 9.0  # outliers
    state = np.where(rng.random(n) < 0.1, SiteState.NO_CONTRAST, SiteState.OK).astype(np.int8)
    T0 = se3_exp([0.02, 0.01, -0.03, 0.004, 0.0, -0.003]) @ T_true
    m = np.flatnonzero(state == SiteState.OK)
    ref = fit_pose(CAM, T0, P[m], Q[m], x[m], 10, 0.5)
    T_out, cov = np.empty((4, 4)), np.empty((6, 6))
    st = state.copy()
    work, resid, weight = np.zeros((n, 3, 3)), np.zeros(n), np.zeros(n)
    edge, ones = np.zeros(n, np.int64), np.ones(1)  # one model edge of weight 1: fit_pose's unweighted IRLS
    it, ok, n_vis, n_ok, rms = fit_stage_nb(
        T0,
        n,
        P,
        Q,
        x,
        st,
        edge,
        ones,
        camera_vector(CAM),
        CAM.min_depth,
        10,
        0.5,
        1e-3,
        0.01,
        0.5,
        AITKEN_RHO_MAX,
        12,
        10.0,
        True,
        0.5,
        2.0,
        20,
        work,
        resid,
        weight,
        T_out,
        cov,
    )
    assert ok and ref.ok and it == ref.iterations
    np.testing.assert_allclose(T_out, ref.T_camera_slope, atol=1e-12)
    np.testing.assert_allclose(cov, ref.covariance, rtol=1e-9, atol=1e-15)
    bad = (ref.weights < 0.5) | (np.abs(ref.residuals) > 2.0)
    expect = state.copy()
    expect[m[bad]] = SiteState.OUTLIER
    np.testing.assert_array_equal(st, expect)
    assert n_ok == int(np.sum(~bad)) and n_vis == n
    assert abs(rms - np.sqrt(np.mean(ref.residuals[~bad] ** 2))) < 1e-12
    # a coarser stage (last=False): the same pose, no covariance, no outlier marks, no counts
    st1, T1, cov1 = state.copy(), np.empty((4, 4)), np.empty((6, 6))
    args = (camera_vector(CAM), CAM.min_depth, 10, 0.5, 1e-3, 0.01, 0.5, AITKEN_RHO_MAX, 12, 10.0, False, 0.5, 2.0, 20)
    it1, ok1, nv1, nk1, _ = fit_stage_nb(T0, n, P, Q, x, st1, edge, ones, *args, work, resid, weight, T1, cov1)
    assert ok1 and it1 == it and (nv1, nk1) == (0, 0)
    np.testing.assert_allclose(T1, ref.T_camera_slope, atol=1e-12)
    assert np.all(np.isnan(cov1))
    np.testing.assert_array_equal(st1, state)
    # trust region: a fit that moves the model further than the search could see is refused
    st2 = state.copy()
    _, ok2, _, _, _ = fit_stage_nb(
        se3_exp([0.3, 0, 0, 0, 0, 0]) @ T_true,
        n,
        P,
        Q,
        x,
        st2,
        edge,
        ones,
        camera_vector(CAM),
        CAM.min_depth,
        10,
        0.5,
        1e-3,
        0.01,
        0.5,
        AITKEN_RHO_MAX,
        12,
        10.0,
        True,
        0.5,
        2.0,
        20,
        work,
        resid,
        weight,
        T_out,
        cov,
    )
    assert not ok2 and np.all(np.isnan(cov))
    assert np.all(st2[state == SiteState.OK] == SiteState.OUTLIER)
    # edge weights: the same weight on every edge is the unweighted fit; a heavier edge pulls the pose to its sites
    half = (np.arange(n) >= n // 2).astype(np.int64)
    xs = x.copy()
    xs[n // 2 :, 0] += 1.0  # the second edge's sites 1 px to the right
    fits = {}
    for w in ((3.0, 3.0), (1.0, 1.0), (1.0, 4.0)):
        st3, T3, cov3 = state.copy(), np.empty((4, 4)), np.empty((6, 6))
        fit_stage_nb(T0, n, P, Q, xs, st3, half, np.array(w), *args, work, resid, weight, T3, cov3)
        fits[w] = T3
    np.testing.assert_allclose(fits[(3.0, 3.0)], fits[(1.0, 1.0)], atol=1e-9)
    two = m[m >= n // 2]  # the second edge's OK sites: how far their matched points are from the fitted model
    off = {w: float(np.mean(np.abs(xs[two] - CAM.project(P[two] @ T[:3, :3].T + T[:3, 3])))) for w, T in fits.items()}
    assert off[(1.0, 4.0)] < off[(1.0, 1.0)] - 0.01


def _measure_reference(
    trk: EdgeTracker, levels: list[Any], T_start: np.ndarray, stages: list[tuple[int, int]]
) -> Measurement:
    """The tracker's former NumPy / OpenCV stage loop (sample_sites, search_edges, fit_pose), as the oracle."""
    cfg = trk.config
    T = T_start.copy()
    iters = 0
    cov = np.full((6, 6), np.nan)
    states, uv = np.zeros(0, np.int8), np.zeros((0, 2))
    ratio, n_vis, n_ok, resid, fit_ok = 0.0, 0, 0, float("nan"), False
    for si, (lev, search_range) in enumerate(stages):
        cam = trk._cam(lev)
        step = site_step(cfg.sample_step_px, lev)
        sites = sample_sites(trk.model, cam, T, step, search_range + 2.0, cfg.max_sites_per_edge, trk._occ)
        sr = search_edges(
            levels[lev],
            sites.uv,
            sites.normal,
            sites.state,
            search_range,
            trk._contrast,
            cfg.normal_threshold_deg,
            cfg.peak_nearest_ratio,
            cfg.line_pair_px * 0.5**lev,
            cfg.line_pair_ratio,
            cfg.line_pair_polarity == "dark",
            *search_mode_args(cfg),
            *search_peak_args(cfg),
        )
        m = np.flatnonzero(sr.state == SiteState.OK)
        if m.size >= max(12, cfg.min_sites // 2):
            fit = fit_pose(
                cam, T, sites.P[m], sites.Q[m], sr.x[m], cfg.max_iterations, cfg.sigma_min_px, stop_px=stop_px(lev)
            )
        else:
            fit = fit_pose(cam, T, sites.P[:0], sites.Q[:0], sr.x[:0])
        iters += fit.iterations
        if fit.ok:
            R0, t0, R1, t1 = T[:3, :3], T[:3, 3], fit.T_camera_slope[:3, :3], fit.T_camera_slope[:3, 3]
            Pm = sites.P[m]
            disp = np.linalg.norm(cam.project(Pm @ R1.T + t1) - cam.project(Pm @ R0.T + t0), axis=1)
            if not np.isfinite(np.median(disp)) or np.median(disp) > 1.5 * search_range + 1.0:
                fit.ok = False
        if fit.ok:
            T = fit.T_camera_slope
        if si == len(stages) - 1:
            states, uv = sr.state.copy(), sites.uv
            if fit.ok:
                bad = (fit.weights < cfg.outlier_weight) | (np.abs(fit.residuals) > cfg.inlier_max_px)
                states[m[bad]] = SiteState.OUTLIER
                cov = fit.covariance
                good = ~bad
                resid = float(np.sqrt(np.mean(fit.residuals[good] ** 2))) if np.any(good) else float("nan")
            else:
                states[m] = SiteState.OUTLIER
            n_vis = int(np.count_nonzero(states <= SiteState.OUTLIER))
            n_ok = int(np.count_nonzero(states == SiteState.OK))
            ratio = n_ok / n_vis if n_vis >= cfg.min_sites else 0.0
            fit_ok = fit.ok
    return Measurement(T, cov, ratio, n_vis, n_ok, iters, states, uv, resid, fit_ok)


@pytest.mark.parametrize("seed", [0, 1])
def test_compiled_stages_match_the_python_path_frame_by_frame(seed: int) -> None:
    """One coarse-to-fine measurement from up to 0.4 m / 8 deg off: the same sites and inliers, the same
    pose up to the discrete flips of borderline sites, and the same distance to the truth on average."""
    sc, ren, model = _scene(seed)
    rng = np.random.default_rng(20 + seed)
    trk = EdgeTracker(model, CAM, TrackerConfig())
    err_new, err_ref = [], []
    for k, T in enumerate(_poses(sc.T_slope_camera_init, rng, 6)):
        T_true = invert(se3_exp(np.r_[rng.normal(0, 0.02, 3), rng.normal(0, 0.003, 3)]) @ T)
        img = ren.render(CAM, T_true, rng=rng)
        gray = img if img.ndim == 2 else img[:, :, 0]
        trk._contrast = 4.0
        stages = [(1, 6), (0, 6)]
        new = trk._measure(gray_pyramid(gray, 2, 0.0), T, stages)
        ref = _measure_reference(trk, build_pyramid(gray, 2, 0.0), T, stages)
        assert new.fit_ok and ref.fit_ok, k
        # the fine stage samples its sites at each path's own coarse-stage pose (they may differ by the flips
        # below), so an edge whose projected length is at a whole number of steps can give one site more
        n_new, n_ref = len(new.site_states), len(ref.site_states)
        assert abs(n_new - n_ref) <= max(2, 0.01 * n_ref), (k, n_new, n_ref)
        if n_new == n_ref:
            assert np.mean(new.site_states == ref.site_states) > 0.9
        else:
            ok_new, ok_ref = np.mean(new.site_states == SiteState.OK), np.mean(ref.site_states == SiteState.OK)
            assert abs(ok_new - ok_ref) < 0.05, (k, ok_new, ok_ref)
        assert abs(new.inlier_ratio - ref.inlier_ratio) < 0.05
        dt, dr = pose_delta(invert(new.T_camera_slope), invert(ref.T_camera_slope))
        assert dt < 0.02 and dr < 0.2, (k, dt, dr)
        err_new.append(pose_delta(invert(new.T_camera_slope), T_true)[0])
        err_ref.append(pose_delta(invert(ref.T_camera_slope), T_true)[0])
    assert np.mean(err_new) < 1.3 * np.mean(err_ref) + 0.002
