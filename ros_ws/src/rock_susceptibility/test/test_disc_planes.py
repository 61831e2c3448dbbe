"""Structural planes (DSE step iii): DBSCAN vs a textbook oracle, plane geometry, co-planar merge, spacing."""

from __future__ import annotations

import numpy as np
import pytest

from rock_susceptibility.discontinuities.planes import (
    cluster_set_planes,
    dbscan,
    kth_neighbour_eps,
    plane_geometry,
    set_frame,
    spacing_full,
    spacing_nonpersistent,
)
from rock_susceptibility.discontinuities.synth import patch_cloud
from rock_susceptibility.orientation import dip_dipdir_to_normal


def _reference_dbscan(x: np.ndarray, eps: float, min_pts: int) -> np.ndarray:
    """Textbook DBSCAN (Ester et al. 1996) with brute-force neighbourhoods."""
    n = len(x)
    d = np.sqrt(((x[:, None, :] - x[None, :, :]) ** 2).sum(-1))
    nbrs = [np.flatnonzero(d[i] <= eps) for i in range(n)]
    core = np.array([len(nb) >= min_pts for nb in nbrs])
    labels = np.full(n, -1)
    c = 0
    for i in range(n):
        if labels[i] != -1 or not core[i]:
            continue
        labels[i] = c
        stack = [i]
        while stack:
            j = stack.pop()
            for q in nbrs[j]:
                if labels[q] == -1:
                    labels[q] = c
                    if core[q]:
                        stack.append(q)
        c += 1
    return labels


def _same_partition(a: np.ndarray, b: np.ndarray) -> bool:
    if not np.array_equal(a == -1, b == -1):
        return False
    pairs = set(zip(a[a >= 0].tolist(), b[b >= 0].tolist()))
    return len(pairs) == len(set(a[a >= 0].tolist())) == len(set(b[b >= 0].tolist()))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dbscan_matches_textbook_oracle(seed: int) -> None:
    rng = np.random.default_rng(seed)
    blobs = [rng.normal(c, 0.15, (80, 3)) for c in ([0, 0, 0], [2, 0, 0], [0, 2, 1])]
    line = np.c_[np.linspace(4, 6, 60), np.zeros(60), np.zeros(60)]
    noise = rng.uniform(-2, 8, (30, 3))
    x = np.concatenate(blobs + [line, noise])
    fast = dbscan(x, eps=0.2, min_pts=4, max_neighbours=64)
    ref = _reference_dbscan(x, 0.2, 4)
    assert _same_partition(fast, ref)
    counts = np.bincount(fast[fast >= 0])
    assert np.all(np.diff(counts) <= 0)  # numbered by decreasing size


def test_eps_auto_is_mean_plus_two_std() -> None:
    rng = np.random.default_rng(3)
    x = rng.uniform(0, 1, (500, 3))
    from scipy.spatial import cKDTree

    d, _ = cKDTree(x).query(x, k=5)
    assert kth_neighbour_eps(x, 4, 2.0) == pytest.approx(d[:, 4].mean() + 2 * d[:, 4].std())


def test_plane_geometry_of_a_rectangle() -> None:
    dip, dd = 60.0, 135.0
    n = dip_dipdir_to_normal(dip, dd)
    rot = set_frame(n)  # rows u (strike), v (up-dip), w
    g = np.stack(np.meshgrid(np.linspace(0, 4, 81), np.linspace(0, 2, 41), indexing="ij"), -1).reshape(-1, 2)
    xyz = g[:, :1] * rot[0] + g[:, 1:] * rot[1] + [5, 5, 5]
    c, nn, area, ext_dip, ext_strike, rms = plane_geometry(xyz, np.tile(n, (len(xyz), 1)))
    assert area == pytest.approx(8.0, rel=1e-6)
    assert ext_strike == pytest.approx(4.0, rel=1e-6) and ext_dip == pytest.approx(2.0, rel=1e-6)
    assert nn @ n == pytest.approx(1.0) and rms < 1e-9
    np.testing.assert_allclose(c, [5, 5, 5] + 2 * rot[0] + 1 * rot[1], atol=1e-9)


def test_coplanar_clusters_merge_parallel_ones_do_not() -> None:
    rng = np.random.default_rng(4)
    n = dip_dipdir_to_normal(70, 20)
    rot = set_frame(n)

    def patch(u0: float, w: float) -> np.ndarray:
        uv = rng.uniform(0, 1, (1500, 2)) * [1.5, 1.5] + [u0, 0]
        return uv[:, :1] * rot[0] + uv[:, 1:] * rot[1] + (w + rng.normal(0, 0.004, (1500, 1))) * rot[2]

    xyz = np.concatenate([patch(0, 0), patch(3, 0), patch(0, 0.3)])  # 1 & 2 co-planar, 3 parallel 30 cm off
    normals = np.tile(n, (len(xyz), 1))
    planes, eps = cluster_set_planes(xyz, normals, np.arange(len(xyz)), n, 0)
    assert len(planes) == 2 and eps > 0
    sizes = sorted(p.points for p in planes)
    assert 1485 <= sizes[0] <= 1500 and 2970 <= sizes[1] <= 3000  # a few isolated random points are noise
    # with an in-plane gap limit the separated co-planar patches stay apart
    planes_gap, _ = cluster_set_planes(xyz, normals, np.arange(len(xyz)), n, 0, merge_gap_m=0.5)
    assert len(planes_gap) == 3


def test_spacing_on_patch_cloud() -> None:
    pc = patch_cloud([(70, 40, 0.9)], planes_per_set=6, seed=5)
    n = dip_dipdir_to_normal(70, 40)
    planes, _ = cluster_set_planes(pc.xyz, np.tile(n, (len(pc.xyz), 1)), np.arange(len(pc.xyz)), n, 0)
    assert len(planes) == 6
    mean, median = spacing_full(planes)
    assert mean == pytest.approx(0.9, rel=0.02) and median == pytest.approx(0.9, rel=0.02)
    npm, _ = spacing_nonpersistent(planes)
    assert npm >= mean - 1e-9  # non-persistent gaps skip planes that do not overlap
