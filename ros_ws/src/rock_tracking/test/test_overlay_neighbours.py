"""The overlay's scipy-free neighbour searches (rock_tracking.overlay.splat) against scipy's cKDTree."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from rock_tracking.overlay import splat
from rock_tracking.overlay.config import OverlayError
from rock_tracking.overlay.splat import build_index, chunk_spacing, first_per_voxel, near_any


def surface(n: int, seed: int) -> np.ndarray:
    """A jittered, wavy 8 x 6 m surface with a denser patch (float32 like the map layers)."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform([0.0, 0.0], [8.0, 6.0], (n, 2))
    xy[: n // 4] = rng.uniform([2.0, 2.0], [3.0, 3.0], (n // 4, 2))
    z = 0.3 * np.sin(xy[:, 0]) + 0.01 * rng.standard_normal(n)
    return np.column_stack([xy, z]).astype(np.float32)


def scipy_chunk_spacing(index, samples: int = 24) -> np.ndarray:  # type: ignore[no-untyped-def]
    """The former implementation: one cKDTree per chunk."""
    med = np.full(index.n_chunks, np.nan)
    for c in range(index.n_chunks):
        P = index.points[index.start[c] : index.end[c]]
        if len(P) < 5:
            continue
        Q = P[:samples].astype(np.float64)
        d4 = cKDTree(P).query(Q, k=5)[0][:, 4]
        cell_lo = index.origin + np.floor((Q[0] - index.origin) / index.cell_m) * index.cell_m
        wall = np.minimum(Q - cell_lo, cell_lo + index.cell_m - Q).min(axis=1)
        exact = d4 < wall
        if np.count_nonzero(exact) >= 3:
            d4 = d4[exact]
        d4 = d4[np.isfinite(d4) & (d4 > 0)]
        if d4.size:
            med[c] = float(np.median(d4))
    fallback = float(np.nanmedian(med)) if np.isfinite(med).any() else 0.05
    return np.where(np.isfinite(med), med, fallback)


def test_chunk_spacing_equals_the_kd_tree_one() -> None:
    for seed, n, per_chunk in ((0, 40_000, 2048), (1, 3_000, 64), (2, 700, 2048)):
        index = build_index(surface(n, seed), points_per_chunk=per_chunk)
        assert np.array_equal(chunk_spacing(index), scipy_chunk_spacing(index)), seed


def test_near_any_equals_a_kd_tree_query_with_an_upper_bound() -> None:
    rng = np.random.default_rng(3)
    B = surface(20_000, 4)
    P = np.concatenate([surface(30_000, 5), rng.uniform(-1.0, 9.0, (5_000, 3)).astype(np.float32)])
    for h in (0.01, 0.04, 0.3):
        d, _ = cKDTree(B).query(P, k=1, distance_upper_bound=h)
        want = np.isfinite(d)
        got = near_any(P, B, h)
        assert 0 < want.sum() < len(P) and np.array_equal(got, want), h
    assert not near_any(P, B[:0], 0.1).any() and near_any(P[:0], B, 0.1).shape == (0,)


def test_near_any_in_blocks_gives_what_one_block_gives(monkeypatch: pytest.MonkeyPatch) -> None:
    """The query points are converted and looked up a block at a time (its transient memory): blocks that cut
    the points anywhere, float32 or float64 points, give the kd-tree's answer."""
    rng = np.random.default_rng(6)
    B = surface(8_000, 7)
    P = np.concatenate([surface(9_000, 8), rng.uniform(-1.0, 9.0, (1_000, 3)).astype(np.float32)])
    want = np.isfinite(cKDTree(B).query(P, k=1, distance_upper_bound=0.05)[0])
    for block in (1, 999, 4096, 1 << 16):
        monkeypatch.setattr(splat, "NEAR_ANY_BLOCK", block)
        assert np.array_equal(near_any(P, B, 0.05), want), block
        assert np.array_equal(near_any(P.astype(np.float64), B, 0.05), want), block
    with pytest.raises(OverlayError, match="near_any: points"):
        near_any(P[:, :2], B, 0.05)


def test_first_per_voxel_is_np_unique_of_the_voxel_keys() -> None:
    """The merged occluder's thinning: the first point of every voxel, as np.unique(return_index) of the keys of
    the former (N, 3) int64 cell array gave it."""
    for seed, n, h in ((0, 30_000, 0.02), (1, 5_000, 0.5), (2, 1, 0.1), (3, 2_000, 100.0)):
        P = surface(n, seed) if n > 1 else np.zeros((1, 3), np.float32)
        ijk = np.floor((P - P.min(axis=0)) / h).astype(np.int64)
        dims = ijk.max(axis=0) + 1
        _, keep = np.unique((ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2], return_index=True)
        got = first_per_voxel(P, h)
        assert got.dtype == np.int64 and np.array_equal(got, np.sort(keep)), seed
    assert first_per_voxel(np.zeros((0, 3), np.float32), 0.1).shape == (0,)
