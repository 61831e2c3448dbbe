"""Mesh topology, chaining, Douglas-Peucker and distances against slow reference implementations."""

from __future__ import annotations

import numpy as np
import pytest

from rock_susceptibility.template.geometry import (
    MeshTopology,
    chain_edges,
    douglas_peucker,
    point_segment_distance,
    sample_segments,
)


def _grid(n: int = 5):
    xs, ys = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float), indexing="ij")
    V = np.stack([xs.ravel(), ys.ravel(), np.zeros(n * n)], axis=1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return V, F


def test_topology_matches_bruteforce():
    V, F = _grid(5)
    topo = MeshTopology.from_mesh(V, F)
    ref: dict[tuple[int, int], list[int]] = {}
    for fi, f in enumerate(F.tolist()):
        for a, b in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0])):
            ref.setdefault((min(a, b), max(a, b)), []).append(fi)
    assert len(topo.edges) == len(ref)
    for e, ef in zip(topo.edges.tolist(), topo.edge_faces.tolist()):
        faces = ref[tuple(e)]
        assert sorted(x for x in ef if x >= 0) == sorted(faces)
    # face_edges point back to edges made of the face's vertices
    for fi in range(len(F)):
        for k in topo.face_edges[fi]:
            assert set(topo.edges[k]) <= set(F[fi].tolist())
    assert np.allclose(np.abs(topo.normals[:, 2]), 1.0)
    assert np.nanmax(topo.dihedral_deg()) < 1e-6


def test_patch_boundary_of_a_square():
    V, F = _grid(5)  # 4x4 cells
    topo = MeshTopology.from_mesh(V, F)
    cent = V[F].mean(axis=1)
    in_patch = (cent[:, 0] > 1) & (cent[:, 0] < 3) & (cent[:, 1] > 1) & (cent[:, 1] < 3)
    bnd, io = topo.patch_boundary(in_patch)
    assert len(bnd) == 8  # a 2x2-cell square has 8 unit boundary edges
    assert in_patch[io[:, 0]].all() and not in_patch[io[:, 1]].any()
    paths = chain_edges(topo.edges[bnd])
    assert len(paths) == 1 and paths[0][0] == paths[0][-1] and len(paths[0]) == 9


def test_chain_edges_open_and_closed():
    edges = np.array([[0, 1], [1, 2], [2, 3], [10, 11], [11, 12], [12, 10]])
    paths = chain_edges(edges)
    as_sets = sorted(tuple(p.tolist()) for p in paths)
    assert (0, 1, 2, 3) in as_sets or (3, 2, 1, 0) in as_sets
    loops = [p for p in paths if p[0] == p[-1]]
    assert len(loops) == 1 and sorted(loops[0][:-1].tolist()) == [10, 11, 12]
    assert sum(len(p) - 1 for p in paths) == len(edges)  # every edge once


def _rdp_reference(p: np.ndarray, tol: float) -> list[int]:
    """Textbook recursive Ramer-Douglas-Peucker."""

    def rec(i: int, j: int) -> list[int]:
        if j <= i + 1:
            return [i, j]
        dmax, k = -1.0, -1
        for m in range(i + 1, j):
            a, b = p[i], p[j]
            ab = b - a
            t = np.clip(np.dot(p[m] - a, ab) / max(np.dot(ab, ab), 1e-300), 0, 1)
            d = np.linalg.norm(p[m] - (a + t * ab))
            if d > dmax:
                dmax, k = d, m
        if dmax > tol:
            return rec(i, k)[:-1] + rec(k, j)
        return [i, j]

    return rec(0, len(p) - 1)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_douglas_peucker_matches_reference(seed):
    rng = np.random.default_rng(seed)
    p = np.cumsum(rng.normal(size=(60, 3)) * [1, 1, 0.2], axis=0)
    for tol in (0.1, 0.5, 2.0):
        assert douglas_peucker(p, tol).tolist() == _rdp_reference(p, tol)
    # straight line collapses to its ends; kept points stay within tol
    line = np.linspace([0, 0, 0], [1, 2, 3], 20) + rng.normal(0, 1e-4, (20, 3))
    assert douglas_peucker(line, 1e-2).tolist() == [0, 19]


def test_douglas_peucker_closed_loop_keeps_shape():
    t = np.linspace(0, 2 * np.pi, 41)
    loop = np.stack([np.cos(t), np.sin(t), np.zeros_like(t)], 1)
    loop[-1] = loop[0]
    keep = douglas_peucker(loop, 0.05)
    assert keep[0] == 0 and keep[-1] == 40 and len(keep) >= 8


def test_point_segment_distance_and_sampling():
    a, b = np.array([0.0, 0, 0]), np.array([2.0, 0, 0])
    pts = np.array([[1, 1, 0], [-1, 0, 0], [3, 0, 4], [0.5, 0, 0]], float)
    np.testing.assert_allclose(point_segment_distance(pts, a, b), [1, 1, np.hypot(1, 4), 0])
    segs = np.array([[[0, 0, 0], [1, 0, 0]], [[0, 0, 0], [0, 0.25, 0]]], float)
    p, w = sample_segments(segs, 0.1)
    assert len(p) == 10 + 3
    np.testing.assert_allclose(w.sum(), 1.25)
