"""rock_geometry.neighbours.RadiusGrid answers as scipy's cKDTree with a distance upper bound does."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from rock_geometry.errors import ConfigError
from rock_geometry.neighbours import RadiusGrid


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_radius_grid_matches_ckdtree(seed: int, dtype: type) -> None:
    rng = np.random.default_rng(seed)
    # a clustered cloud (dense patches and empty space) with a georeferenced-looking offset
    centres = rng.uniform(-20, 20, (15, 3))
    pts = (centres[rng.integers(0, 15, 4000)] + rng.normal(0, 0.4, (4000, 3)) + [300.0, -50.0, 12.0]).astype(dtype)
    X = np.concatenate([pts[:200].astype(np.float64) + rng.normal(0, 0.1, (200, 3)), rng.uniform(250, 350, (50, 3))])
    radius = 0.15 + 0.1 * seed
    grid = RadiusGrid(pts, radius)
    assert grid.points.dtype == dtype and len(grid) == 4000
    p64 = pts.astype(np.float64)
    tree = cKDTree(p64)
    for k in (1, 12):
        d, i = grid.query(X, k=k)
        dr, ir = tree.query(X, k=k, distance_upper_bound=radius)
        assert d.shape == dr.shape and i.shape == ir.shape
        np.testing.assert_allclose(d, dr, rtol=1e-12, atol=1e-12)
        found = np.isfinite(dr)
        np.testing.assert_array_equal(i[~found], len(pts))
        # the points found are at those distances (one may swap with another at exactly the same distance)
        rows = np.nonzero(found)[0]
        np.testing.assert_allclose(np.linalg.norm(p64[i[found]] - X[rows], axis=1), dr[found], rtol=1e-12)
    one_d, _ = grid.query(X[0], k=3)
    ref_d, _ = tree.query(X[0], k=3, distance_upper_bound=radius)
    assert one_d.shape == (3,)
    np.testing.assert_allclose(one_d, ref_d)


def test_radius_grid_edges() -> None:
    grid = RadiusGrid(np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]), 0.5)
    d, i = grid.query([[0.2, 0.0, 0.0], [np.nan, 0.0, 0.0], [0.0, 0.0, 0.6], [50.0, 50.0, 50.0]], k=2)
    np.testing.assert_allclose(d[0], [0.2, np.inf])
    np.testing.assert_array_equal(i[:, 0], [0, 2, 2, 2])  # NaN, out of reach, far outside the grid: none
    empty = RadiusGrid(np.zeros((0, 3)), 0.5)
    assert len(empty) == 0 and empty.query([0.0, 0.0, 0.0])[1] == 0
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ConfigError, match="radius"):
            RadiusGrid(np.zeros((1, 3)), bad)
    with pytest.raises(ConfigError, match="NaN"):
        RadiusGrid(np.array([[0.0, np.inf, 0.0]]), 1.0)
    with pytest.raises(ConfigError, match="k must"):
        grid.query([0.0, 0.0, 0.0], k=0)


@pytest.mark.parametrize("extent_m", [50.0, 2000.0])
def test_radius_grid_keys_are_int32_when_they_fit_and_int64_beyond(extent_m: float) -> None:
    """8 bytes a point of index where the grid's cells number under 2**31 (a site), int64 keys beyond (a
    corridor at a fine radius): the same neighbours either way."""
    rng = np.random.default_rng(4)
    pts = rng.uniform(0.0, extent_m, (3000, 3))
    X = np.concatenate([pts[:100] + rng.normal(0, 0.2, (100, 3)), rng.uniform(0.0, extent_m, (20, 3))])
    grid = RadiusGrid(pts, 0.5)
    assert grid._keys_sorted.dtype == (np.int32 if extent_m < 1000 else np.int64)
    d, i = grid.query(X, k=2)
    dr, _ = cKDTree(pts).query(X, k=2, distance_upper_bound=0.5)
    np.testing.assert_allclose(d, dr, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(i[~np.isfinite(dr)], len(pts))
