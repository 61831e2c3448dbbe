"""Moving-edge search: vectorised search vs a slow per-site reference, sub-pixel accuracy, states."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from rock_tracking.tracker.moving_edges import SiteState, build_pyramid, search_edges


def _bilinear(img: np.ndarray, x: float, y: float) -> float:
    x0, y0 = math.floor(x), math.floor(y)
    ax, ay = x - x0, y - y0
    return float(
        (1 - ax) * (1 - ay) * img[y0, x0]
        + ax * (1 - ay) * img[y0, x0 + 1]
        + (1 - ax) * ay * img[y0 + 1, x0]
        + ax * ay * img[y0 + 1, x0 + 1]
    )


def _reference(level, uv, normal, rng_px, contrast, normal_deg, tol=0.15):
    """Obvious loop: for each site and each offset, project the gradient on the normal.

    Returns (state, integer offset, borderline) per site; borderline sites have a
    decisive quantity within ``tol`` of a threshold or a near-tie between peaks (the
    vectorised code samples int16 gradients, so such sites may legitimately differ).
    """
    h, w = level.gx.shape
    out = []
    cos_t = math.cos(math.radians(normal_deg))
    for (u, v), (nx, ny) in zip(uv, normal):
        pts = [(u + k * nx, v + k * ny) for k in range(-rng_px, rng_px + 1)]
        if any(px < 1 or px > w - 2 or py < 1 or py > h - 2 for px, py in pts):
            out.append((SiteState.OUT_OF_IMAGE, 0.0, False))
            continue
        samples = []
        for k, (px, py) in zip(range(-rng_px, rng_px + 1), pts):
            gx = _bilinear(level.gx.astype(float), px, py) * level.grad_scale
            gy = _bilinear(level.gy.astype(float), px, py) * level.grad_scale
            resp, mag = abs(gx * nx + gy * ny), math.hypot(gx, gy)
            valid = resp >= contrast and resp >= cos_t * mag
            near = abs(resp - contrast) < tol or abs(resp - cos_t * mag) < tol
            samples.append((k, resp, mag, valid, near))
        max_mag = max(m for _, _, m, _, _ in samples)
        cands = sorted((r, k) for k, r, _, v, _ in samples if v)
        best = cands[-1][0] if cands else 0.0
        border = abs(max_mag - contrast) < tol
        border |= any(nr and r >= best - tol for _, r, _, _, nr in samples)
        border |= len(cands) > 1 and cands[-1][0] - cands[-2][0] < tol
        if not cands:
            out.append((SiteState.THRESHOLD if max_mag >= contrast else SiteState.NO_CONTRAST, 0.0, border))
        else:
            out.append((SiteState.OK, float(cands[-1][1]), border))
    return out


def _edge_image(angle_deg: float, offset: float, size: int = 120, blur: float = 1.2, seed: int = 0) -> np.ndarray:
    """A blurred straight step edge through the image centre shifted by ``offset`` px along its normal."""
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float64)
    c = (size - 1) / 2
    a = math.radians(angle_deg)
    n = np.array([math.cos(a), math.sin(a)])
    d = (xx - c) * n[0] + (yy - c) * n[1] - offset
    img = 60 + 120 * 0.5 * (1 + np.vectorize(math.erf)(d / (blur * math.sqrt(2))))
    img += np.random.default_rng(seed).normal(0, 1.0, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


@pytest.mark.parametrize("seed", range(3))
def test_vectorised_search_matches_reference(seed: int) -> None:
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.integers(0, 255, (90, 110)).astype(np.uint8), (0, 0), 2.0)
    img[30:60, 40:80] = 220  # a box with strong edges
    lev = build_pyramid(img, 1, 0.0)[0]
    n = 300
    uv = np.c_[rng.uniform(-3, 113, n), rng.uniform(-3, 93, n)]
    ang = rng.uniform(0, 2 * np.pi, n)
    normal = np.c_[np.cos(ang), np.sin(ang)]
    state = np.zeros(n, np.int8)
    res = search_edges(lev, uv, normal, state, 4, 3.0, 40.0)
    ref = _reference(lev, uv, normal, 4, 3.0, 40.0)
    ref_state = np.array([s for s, _, _ in ref])
    clear = ~np.array([b for _, _, b in ref])
    assert clear.sum() > 150
    np.testing.assert_array_equal(res.state[clear], ref_state[clear])
    ok = (ref_state == SiteState.OK) & clear
    assert ok.sum() > 20
    # integer peak of the reference == rounded vectorised offset (sub-pixel refinement stays within +-0.5)
    np.testing.assert_allclose(res.offset[ok], np.array([o for _, o, _ in ref])[ok], atol=0.5 + 1e-6)


@pytest.mark.parametrize("angle", [0.0, 30.0, 77.0])
@pytest.mark.parametrize("true_offset", [-2.3, 0.0, 1.6])
def test_subpixel_offset_of_a_step_edge(angle: float, true_offset: float) -> None:
    img = _edge_image(angle, true_offset)
    lev = build_pyramid(img, 1, 0.0)[0]
    a = math.radians(angle)
    n = np.array([math.cos(a), math.sin(a)])
    t = np.array([-n[1], n[0]])
    c = (img.shape[0] - 1) / 2
    uv = np.array([[c, c]]) + np.linspace(-30, 30, 13)[:, None] * t
    res = search_edges(lev, uv, np.tile(n, (13, 1)), np.zeros(13, np.int8), 5, 5.0, 30.0)
    assert np.all(res.state == SiteState.OK)
    assert np.median(np.abs(res.offset - true_offset)) < 0.15


def test_states_no_contrast_threshold_out_of_image() -> None:
    flat = np.full((80, 80), 128, np.uint8)
    lev = build_pyramid(flat, 1, 0.0)[0]
    r = search_edges(lev, np.array([[40.0, 40.0]]), np.array([[1.0, 0.0]]), np.zeros(1, np.int8), 4, 3.0, 30.0)
    assert r.state[0] == SiteState.NO_CONTRAST
    # a vertical edge (gradient along x) searched with a vertical normal: contrast, wrong orientation
    img = _edge_image(0.0, 0.0, size=80)
    lev = build_pyramid(img, 1, 0.0)[0]
    c = 39.5
    r = search_edges(lev, np.array([[c, c]]), np.array([[0.0, 1.0]]), np.zeros(1, np.int8), 4, 3.0, 30.0)
    assert r.state[0] == SiteState.THRESHOLD
    r = search_edges(lev, np.array([[2.0, c]]), np.array([[1.0, 0.0]]), np.zeros(1, np.int8), 4, 3.0, 30.0)
    assert r.state[0] == SiteState.OUT_OF_IMAGE
    # states set before the search (occluded) are kept
    r = search_edges(
        lev, np.array([[c, c]]), np.array([[1.0, 0.0]]), np.array([SiteState.OCCLUDED], np.int8), 4, 3.0, 30.0
    )
    assert r.state[0] == SiteState.OCCLUDED


def test_pyramid_levels_and_gradient_units() -> None:
    ramp = np.tile(np.arange(64, dtype=np.uint8) * 2, (48, 1))  # 2 grey levels / px along x
    levels = build_pyramid(ramp, 3, 0.0)
    assert [lv.gray.shape for lv in levels] == [(48, 64), (24, 32), (12, 16)]
    assert abs(float(np.median(levels[0].gx[5:-5, 5:-5])) * levels[0].grad_scale - 2.0) < 1e-4
    assert abs(float(np.median(levels[0].gy[5:-5, 5:-5]))) < 1e-4


@pytest.mark.parametrize("center", [-1.3, 0.4, 2.0])
def test_thin_dark_line_is_located_at_its_centre(center: float) -> None:
    """A 2 px dark line (a joint trace on a crease): the strongest-gradient rule is 1 px off, pairing is not."""
    size = 80
    xx = np.mgrid[0:size, 0:size][1].astype(np.float64)
    c = (size - 1) / 2 + center
    prof = 150 - 90 * np.exp(-0.5 * ((xx - c) / 0.9) ** 2)  # Gaussian dark line, true centre at x = c
    img = np.clip(prof + np.random.default_rng(0).normal(0, 0.5, prof.shape), 0, 255).astype(np.uint8)
    lev = build_pyramid(img, 1, 0.0)[0]
    uv = np.c_[np.full(9, (size - 1) / 2), np.linspace(20, 60, 9)]
    nrm = np.tile([1.0, 0.0], (9, 1))
    plain = search_edges(lev, uv, nrm, np.zeros(9, np.int8), 5, 5.0, 30.0)
    paired = search_edges(lev, uv, nrm, np.zeros(9, np.int8), 5, 5.0, 30.0, line_pair_px=3.0)
    assert np.all(paired.state == SiteState.OK)
    assert np.median(np.abs(paired.offset - center)) < 0.2
    assert np.median(np.abs(plain.offset - center)) > 0.6  # the single-peak rule lands on a flank
    dark = search_edges(lev, uv, nrm, np.zeros(9, np.int8), 5, 5.0, 30.0, line_pair_px=3.0, line_pair_dark_only=True)
    np.testing.assert_array_equal(dark.offset, paired.offset)  # a dark line pairs in the dark-only mode too
    # a bright line (a narrow lit ridge between two edges) pairs only when any polarity may
    bright = build_pyramid((300 - img.astype(np.int32)).clip(0, 255).astype(np.uint8), 1, 0.0)[0]
    any_pol = search_edges(bright, uv, nrm, np.zeros(9, np.int8), 5, 5.0, 30.0, line_pair_px=3.0)
    dark_only = search_edges(
        bright, uv, nrm, np.zeros(9, np.int8), 5, 5.0, 30.0, line_pair_px=3.0, line_pair_dark_only=True
    )
    assert np.median(np.abs(any_pol.offset - center)) < 0.2
    assert np.median(np.abs(dark_only.offset - center)) > 0.6
    # a plain step edge has no opposite-polarity partner: pairing leaves it alone
    step = _edge_image(0.0, 0.7)
    lev = build_pyramid(step, 1, 0.0)[0]
    a = search_edges(lev, uv + [0.5, 0.0], nrm, np.zeros(9, np.int8), 5, 5.0, 30.0)
    b = search_edges(lev, uv + [0.5, 0.0], nrm, np.zeros(9, np.int8), 5, 5.0, 30.0, line_pair_px=3.0)
    np.testing.assert_array_equal(a.offset, b.offset)


@pytest.mark.parametrize("level", [1, 2, 3])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pyramid_camera_matches_pyrdown_pixel_centres(level: int, seed: int) -> None:
    """A point's pixel in the level camera lands where build_pyramid's level shows its full-res pixel.

    The image is a ramp I = u (then I = v): each pyramid level samples the full-resolution
    coordinate it came from, so interpolating it at the level camera's projection of a 3-D
    point must give the point's full-resolution u (v).
    """
    from rock_geometry.camera import PinholeCamera
    from rock_tracking.tracker.moving_edges import pyramid_camera

    rng = np.random.default_rng(seed)
    w, h = 640, 480
    cam = PinholeCamera(
        w,
        h,
        np.array([[525.0, 0.0, 319.5 + rng.uniform(-5, 5)], [0.0, 525.0, 239.5 + rng.uniform(-5, 5)], [0.0, 0.0, 1.0]]),
    )
    lc = pyramid_camera(cam, level)
    P = np.column_stack([rng.uniform(-0.4, 0.4, 50), rng.uniform(-0.3, 0.3, 50), rng.uniform(2.0, 8.0, 50)])
    uv0, uvl = cam.project(P), lc.project(P)
    for axis in (0, 1):
        ramp = np.broadcast_to(
            np.arange(w if axis == 0 else h, dtype=np.float32)[None if axis == 0 else slice(None)].reshape(
                (1, w) if axis == 0 else (h, 1)
            ),
            (h, w),
        ).copy()
        img = ramp
        for _ in range(level):
            img = cv2.pyrDown(img)
        assert img.shape == (lc.height, lc.width)
        got = cv2.remap(img, uvl[:, 0].astype(np.float32)[None], uvl[:, 1].astype(np.float32)[None], cv2.INTER_LINEAR)[
            0
        ]
        np.testing.assert_allclose(got, uv0[:, axis], atol=2e-3)
    assert pyramid_camera(cam, 0) is cam
    with pytest.raises(ValueError, match="level"):
        pyramid_camera(cam, -1)
