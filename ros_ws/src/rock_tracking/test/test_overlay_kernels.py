"""The overlay's C kernels (rock_tracking/overlay/_splat.c) behind their wrappers: the camera model's projection
bit for bit, and wrong arrays turned into clear errors (never a write out of bounds)."""

from __future__ import annotations

import numpy as np
import pytest

from rock_geometry.camera import PinholeCamera
from rock_geometry.native import load
from rock_geometry.pose import so3_exp
from rock_tracking.overlay.config import OverlayError
from rock_tracking.overlay.splat import blend, blend_tables, build_index, project_points, raster, splat, visible_chunks

K = np.array([[300.0, 0.5, 159.5], [0.0, 305.0, 119.5], [0.0, 0.0, 1.0]])
CAM = PinholeCamera(320, 240, K, np.array([-0.12, 0.03, 0.001, -0.002, 0.004]))


def _pose(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = so3_exp(rng.uniform(-0.2, 0.2, 3))
    T[:3, 3] = rng.uniform(-0.5, 0.5, 3)
    return T


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_project_points_is_the_camera_model_bit_for_bit(dtype: type[np.floating]) -> None:
    """Below the camera's compiled-kernel threshold its numpy twin runs: the C projection gives the same bits,
    NaN behind the camera included (the renderer's probe and edge points no longer go through the camera)."""
    rng = np.random.default_rng(3)
    P = rng.uniform([-3.0, -3.0, -1.0], [3.0, 3.0, 8.0], (1500, 3)).astype(dtype)
    for seed in range(3):
        T = _pose(seed)
        np.testing.assert_array_equal(project_points(CAM, P, T), CAM.project_world(P, T))
    np.testing.assert_array_equal(project_points(CAM, P), CAM.project(P))
    assert np.isnan(project_points(CAM, P)[P[:, 2] <= 0]).all()


def _scene() -> tuple[object, np.ndarray]:
    rng = np.random.default_rng(0)
    xyz = rng.uniform([-1.0, -1.0, 4.0], [1.0, 1.0, 4.5], (5000, 3))
    index = build_index(xyz)
    return index, np.array([-0.6, 0.6, -0.45, 0.45])


def test_blend_refuses_an_output_it_cannot_write_in_place() -> None:
    ibuf = np.zeros((24, 32), np.int32)
    pre, keep = blend_tables(np.full((1, 3), 200, np.uint8), np.full(1, 128, np.uint16))
    strided = np.zeros((24, 64, 3), np.uint8)[:, ::2]
    with pytest.raises(OverlayError, match=r"blend: out.*C-contiguous.*strided"):
        blend(strided, ibuf, np.zeros((1, 3), np.uint8), np.zeros(1, np.uint16), tables=(pre, keep))
    frozen = np.zeros((24, 32, 3), np.uint8)
    frozen.setflags(write=False)
    with pytest.raises(OverlayError, match="read-only"):
        blend(frozen, ibuf, np.zeros((1, 3), np.uint8), np.zeros(1, np.uint16), tables=(pre, keep))
    out = np.zeros((24, 32, 3), np.uint8)
    assert blend(out, ibuf, np.zeros((1, 3), np.uint8), np.zeros(1, np.uint16), tables=(pre, keep)) == 24 * 32
    assert (out == (128 * 0 + 128 * 200 + 128) >> 8).all()


def test_blend_names_a_raster_pointing_past_its_tables() -> None:
    ibuf = np.full((8, 8), 5, np.int32)  # point 5 of a one-point table
    with pytest.raises(ValueError, match="name no point"):
        blend(np.zeros((8, 8, 3), np.uint8), ibuf, np.zeros((1, 3), np.uint8), np.full(1, 128, np.uint16))


def test_splat_refuses_a_box_it_cannot_grow_and_strided_rasters_go_through_a_copy() -> None:
    index, bounds = _scene()
    T = np.eye(4)
    vis = visible_chunks(index, T, bounds, 0.1, 50.0)  # type: ignore[arg-type]
    args = (T, CAM.K, CAM.D, bounds, 0.1, 50.0, 0.0, 1.5, 1.0, 12.0)
    z, i = raster(240, 320, np.float32, np.inf), raster(240, 320, np.int32, -1)
    with pytest.raises(OverlayError, match="splat: box"):
        splat(index, vis, *args, z, i, box=np.zeros(4, np.int32))  # type: ignore[arg-type]
    n = splat(index, vis, *args, z, i)  # type: ignore[arg-type]
    # the same splat into plain (unpadded, float64-free) arrays: a padded copy in and back, the same rasters
    z2, i2 = np.full((240, 320), np.inf, np.float32), np.full((240, 320), -1, np.int32)
    assert splat(index, vis, *args, z2, i2) == n > 0  # type: ignore[arg-type]
    np.testing.assert_array_equal(z2, z)
    np.testing.assert_array_equal(i2, i)


def test_the_kernels_check_sizes_against_their_buffers() -> None:
    """Called directly with a raster too small for the sizes it is told, a kernel raises instead of writing
    past the buffer."""
    kernels = load("rock_tracking.overlay._splat")
    zbuf = np.zeros((10, 10), np.float32)
    occ = np.zeros((10, 10), np.float32)
    with pytest.raises(ValueError, match="zbuf"):
        kernels.occluder_floor(zbuf, 10, 20, occ, 10, 10, 0, 0.0, 0.0, 10)
    with pytest.raises(ValueError, match="does not cover"):
        kernels.occluder_floor(zbuf, 10, 10, occ[:4], 4, 10, 0, 0.0, 0.0, 10)
    out = np.zeros((4, 2), np.float64)
    with pytest.raises(ValueError, match="points"):
        kernels.project(np.zeros((2, 3)), 4, False, np.eye(3), np.zeros(3), K, np.zeros(5), 1e-6, out)
