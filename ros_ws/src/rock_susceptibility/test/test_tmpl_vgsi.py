"""VGSI building blocks: sharpness (crease / depth Laplacian), TIR derivation, camera path."""

from __future__ import annotations

import numpy as np
import pytest

from rock_geometry.template import TemplateError
from rock_susceptibility.template.tir import camera_path, main_slope_plane, tir_from_corners, tir_from_slope
from rock_susceptibility.template.vgsi import sharpness_map


def _sharp_reference(depth, normals, crease_deg, laplace_m):
    """Per-pixel loops: the obvious definition."""
    h, w = depth.shape
    out = np.zeros((h, w), bool)
    offs = [(-2, 0), (2, 0), (0, -2), (0, 2), (-2, -2), (2, 2), (-2, 2), (2, -2)]
    for y in range(h):
        for x in range(w):
            if not np.isfinite(depth[y, x]):
                continue
            for dy, dx in offs:
                yy, xx = y + dy, x + dx
                if 0 <= yy < h and 0 <= xx < w:
                    n0, n1 = normals[y, x], normals[yy, xx]
                    if np.linalg.norm(n0) > 0 and np.linalg.norm(n1) > 0 and n0 @ n1 < np.cos(np.radians(crease_deg)):
                        out[y, x] = True
                    if not np.isfinite(depth[yy, xx]):
                        out[y, x] = True
                ym, xm = y - dy, x - dx
                inside = 0 <= yy < h and 0 <= xx < w and 0 <= ym < h and 0 <= xm < w
                if inside and np.isfinite(depth[yy, xx]) and np.isfinite(depth[ym, xm]):
                    if abs(depth[yy, xx] + depth[ym, xm] - 2 * depth[y, x]) >= laplace_m:
                        out[y, x] = True
    return out


def test_sharpness_tilted_plane_is_smooth_step_and_crease_are_sharp():
    h, w = 20, 30
    _yy, xx = np.mgrid[0:h, 0:w].astype(float)
    depth = 5.0 + 0.05 * xx  # a strongly tilted plane: 5 cm per pixel, zero Laplacian
    normals = np.zeros((h, w, 3))
    normals[...] = [0.7, 0, -0.7]
    assert not sharpness_map(depth, normals, 20.0, 0.012).any()
    step = depth.copy()
    step[:, 15:] += 0.1  # a 10 cm depth jump
    s = sharpness_map(step, normals, 20.0, 0.012)
    assert s[:, 13:17].all() and not s[:, :10].any() and not s[:, 20:].any()
    crease = normals.copy()
    crease[:, 15:] = [0, 0, -1]  # 45 deg crease at equal depth
    s = sharpness_map(depth, crease, 20.0, 0.012)
    assert s[:, 13:17].all() and not s[:, :10].any()
    sky = depth.copy()
    sky[:8] = np.inf
    s = sharpness_map(sky, normals, 20.0, 0.012)
    assert s[8:10].all() and not s[12:].any() and not s[:8].any()


@pytest.mark.parametrize("seed", [0, 1])
def test_sharpness_matches_reference(seed):
    rng = np.random.default_rng(seed)
    h, w = 12, 14
    depth = 4 + rng.random((h, w)) * 0.05
    depth[rng.random((h, w)) < 0.1] = np.inf
    normals = rng.normal(size=(h, w, 3)) * 0.2 + [0, 0, -1]
    normals /= np.linalg.norm(normals, axis=2, keepdims=True)
    np.testing.assert_array_equal(
        sharpness_map(depth, normals, 15.0, 0.02), _sharp_reference(depth, normals, 15.0, 0.02)
    )


def _box_wall():
    # a vertical wall y = 0 facing -y, x in [-10, 10], z in [0, 6]
    xs, zs = np.meshgrid(np.linspace(-10, 10, 21), np.linspace(0, 6, 7), indexing="ij")
    V = np.stack([xs.ravel(), np.zeros(xs.size), zs.ravel()], 1)
    idx = np.arange(V.shape[0]).reshape(xs.shape)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return V, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def test_tir_from_slope_and_path():
    V, F = _box_wall()
    _c, n = main_slope_plane(V, F)
    np.testing.assert_allclose(n, [0, -1, 0], atol=1e-9)
    tir = tir_from_slope(V, F, width_m=8, height_m=4, observer_height_m=1.6, distance_m=7)
    np.testing.assert_allclose(tir.center, [0, 0, 2.0], atol=1e-9)  # max(1.6, 4/2) above the foot
    np.testing.assert_allclose(tir.T_slope_camera[:3, 3], [0, -7, 2.0], atol=1e-9)
    np.testing.assert_allclose(tir.T_slope_camera[:3, 2], [0, 1, 0], atol=1e-9)  # level, facing the wall
    np.testing.assert_allclose(tir.T_slope_camera[:3, 1], [0, 0, -1], atol=1e-9)  # image down = world down
    np.testing.assert_allclose(tir.right, [1, 0, 0], atol=1e-9)
    assert tir.width_m == pytest.approx(8) and tir.height_m == pytest.approx(4)
    s, poses = camera_path(tir, 21)
    assert len(s) == 21 and s[0] == -4 and s[10] == 0 and s[-1] == 4
    np.testing.assert_allclose(poses[20][:3, 3], [4, -7, 2.0], atol=1e-9)
    for T in poses:
        np.testing.assert_allclose(T[:3, :3], tir.T_slope_camera[:3, :3])
    s2, _ = camera_path(tir, step_m=1.5)
    np.testing.assert_allclose(s2, [-3, -1.5, 0, 1.5, 3])


def test_tir_from_corners_orders_and_errors():
    corners = [[3, 0, 4], [-3, 0, 0.5], [3, 0, 0.5], [-3, 0, 4]]  # shuffled
    tir = tir_from_corners(corners, 6.0, outward_hint=[0, -1, 0])
    np.testing.assert_allclose(tir.corners[0], [-3, 0, 0.5])
    np.testing.assert_allclose(tir.corners[2], [3, 0, 4])
    np.testing.assert_allclose(tir.T_slope_camera[:3, 3], [0, -6, 2.25])
    with pytest.raises(TemplateError, match="4 finite"):
        tir_from_corners([[0, 0, 0]], 6.0)
    flat = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    with pytest.raises(TemplateError, match=r"horizontal|vertical"):
        tir_from_corners(flat, 6.0)
