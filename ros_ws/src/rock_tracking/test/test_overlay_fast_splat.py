"""The overlay's fast splat paths (issue 28 §2): the branch-free 16-pixel blocks against a scalar reference
(wide splats spanning several blocks, splats at the raster's right edge that run into the row padding), plain
arrays against padded rasters, and the occluder depth pass at half resolution against the full-resolution one."""

from __future__ import annotations

import numpy as np

from rock_msgs_py import rosenv

rosenv.apply()

from rock_geometry.camera import PinholeCamera  # noqa: E402
from rock_tracking.overlay import OverlayConfig, OverlayRenderer  # noqa: E402
from rock_tracking.overlay.splat import BLOCK, build_index, raster, splat  # noqa: E402

CAM = PinholeCamera(64, 48, [[60.0, 0.0, 31.5], [0.0, 60.0, 23.5], [0.0, 0.0, 1.0]], [-0.05, 0.01, 0.0, 0.0, 0.0])


def scalar_splat(P: np.ndarray, cam: PinholeCamera, size_m: float, min_px: float, max_px: float, bounds: np.ndarray):
    """One fragment at a time, float32 sprite depths Z + (Z / (fx r)) d^2 as the kernel computes them."""
    H, W = cam.height, cam.width
    z = np.full((H, W), np.inf, np.float32)
    idx = np.full((H, W), -1, np.int64)
    uv = cam.project(P.astype(np.float64))
    for i, (X, Y, Z) in enumerate(P.astype(np.float64)):
        if not (0.1 < Z < 1000.0 and bounds[0] <= X / Z <= bounds[1] and bounds[2] <= Y / Z <= bounds[3]):
            continue
        r = min(max(0.5 * size_m * cam.fx / Z, 0.5 * min_px), 0.5 * max_px)
        u, v = uv[i]
        k = np.float32(Z / (cam.fx * r))
        for vv in range(max(int(np.ceil(v - r)), 0), min(int(np.floor(v + r)), H - 1) + 1):
            for uu in range(max(int(np.ceil(u - r)), 0), min(int(np.floor(u + r)), W - 1) + 1):
                du, dv = np.float32(uu - u), np.float32(vv - v)
                zf = np.float32(Z) + dv * dv * k + du * du * k
                if zf < z[vv, uu]:
                    z[vv, uu], idx[vv, uu] = zf, i
    return z, idx


def test_blocks_match_a_scalar_splat_for_wide_and_edge_splats() -> None:
    rng = np.random.default_rng(11)
    n = 500
    # depths 1.5-8 m and 0.5 m splats: 4-20 px wide rows (up to two blocks); a quarter of them at the right edge
    P = np.column_stack([rng.uniform(-0.6, 0.6, n), rng.uniform(-0.45, 0.45, n), rng.uniform(1.5, 8.0, n)])
    P[: n // 4, 0] = 0.5 * P[: n // 4, 2]  # u near the last column
    P = P.astype(np.float32)
    bounds = np.array([-0.7, 0.7, -0.5, 0.5])
    index = build_index(P, points_per_chunk=64)
    zr, ir = scalar_splat(index.points, CAM, 0.5, 1.0, 40.0, bounds)
    widths = np.minimum(0.5 * CAM.fx / index.points[:, 2].astype(float), 40.0)  # splat diameters [px]
    assert widths.max() > BLOCK and widths.min() < BLOCK  # rows of one block and of two
    args = (index, np.arange(index.n_chunks), np.eye(4), CAM.K, CAM.D, bounds, 0.1, 1000.0, 0.5, 1.6, 1.0, 40.0)
    zp, ip = raster(CAM.height, CAM.width, np.float32, np.inf), raster(CAM.height, CAM.width, np.int32, -1)
    splat(*args, zp, ip)
    assert np.isfinite(zp[:, -1]).sum() > 20  # splats ran into the padding of the last column
    np.testing.assert_array_equal(np.isfinite(zp), np.isfinite(zr))
    np.testing.assert_allclose(zp[np.isfinite(zp)], zr[np.isfinite(zr)], rtol=1e-5)
    assert np.mean(ip == ir) > 0.999  # float32 ties may go either way
    # plain (unpadded) arrays go through a padded copy: the same result
    zq, iq = np.full((CAM.height, CAM.width), np.inf, np.float32), np.full((CAM.height, CAM.width), -1, np.int32)
    splat(*args, zq, iq)
    np.testing.assert_array_equal(zq, zp)
    np.testing.assert_array_equal(iq, ip)


def _two_planes(half_res: bool) -> tuple[OverlayRenderer, np.ndarray, np.ndarray, np.ndarray]:
    """A drawn plane at 10 m and an occluding plane at 6 m over the left half of a 320x240 view."""
    cam = PinholeCamera(320, 240, [[300.0, 0.0, 159.5], [0.0, 300.0, 119.5], [0.0, 0.0, 1.0]], np.zeros(5))
    rng = np.random.default_rng(5)

    def grid(x0: float, x1: float, y0: float, y1: float, z: float, step: float) -> np.ndarray:
        g = np.stack(np.meshgrid(np.arange(x0, x1, step), np.arange(y0, y1, step)), -1).reshape(-1, 2)
        g += rng.uniform(-0.25 * step, 0.25 * step, g.shape)
        return np.column_stack([g, np.full(len(g), z)])

    far, near = grid(-6, 6, -4.5, 4.5, 10.0, 0.05), grid(-4, 0, -3, 3, 6.0, 0.03)
    cfg = OverlayConfig(layers=["planar"], threshold=0.0, legend=False, status_line=False)
    r = OverlayRenderer(cam, cfg, half_res_occluder=half_res)
    r.set_layer("planar", far, values=np.ones(len(far)))
    r.set_layer("joint_sets", near, values=np.zeros(len(near)))
    z, idx = r.splat_layer("planar", np.eye(4))
    occ = r.occluder_depth(np.eye(4))
    assert occ is not None
    return r, z, idx, occ


def test_half_resolution_occluder_hides_the_same_rock_to_within_a_pixel() -> None:
    _, _, full, occ_full = _two_planes(False)
    r, _, half, occ_half = _two_planes(True)
    assert occ_full.shape == (240, 320) and occ_half.shape == (120, 160)  # a quarter of the depth pass's pixels
    # the occluding plane's silhouette: x = 0 at 6 m -> column 159.5; rows -3..3 m -> 19.5 .. 219.5
    cols = np.arange(320)
    for idx in (full, half):
        hidden = idx[40:200, :150] >= 0
        assert hidden.mean() < 0.002  # behind the near plane: not drawn
        assert (idx[40:200, 170:] >= 0).mean() > 0.99  # beside it: drawn
    differ = full != half
    far_from_edge = np.abs(cols - 159.5) > 4
    assert not differ[40:200][:, far_from_edge].any()  # away from the silhouette, the very same points
    assert differ.mean() < 0.01
    # a drawn pixel's fragment is never behind the occluder floor of either resolution
    rows = np.arange(240)
    floor = occ_half[rows[:, None] // 2, cols[None, :] // 2] * 1.02 + 0.05
    assert not ((half >= 0) & (floor < 9.0)).any()
    out = r.render(np.zeros((240, 320, 3), np.uint8), np.eye(4))
    assert out[40:200, :150].max() == 0 and out[40:200, 170:300].any()
