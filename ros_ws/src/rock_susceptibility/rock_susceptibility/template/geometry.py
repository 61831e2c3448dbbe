"""Mesh topology and polyline helpers for template extraction (pure numpy).

Conventions: ``vertices`` (V, 3) float64 [m] in the slope frame, ``faces`` (F, 3)
int vertex indices, counter-clockwise seen from outside (outward normal by the
right-hand rule).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "MeshTopology",
    "chain_edges",
    "douglas_peucker",
    "face_normals",
    "point_segment_distance",
    "polyline_to_segments",
    "sample_segments",
    "weld_vertices",
]


def face_normals(vertices: NDArray[np.float64], faces: NDArray[np.int64]) -> NDArray[np.float64]:
    """Unit outward normals (F, 3) of triangles (right-hand rule); degenerate faces get (0, 0, 0)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.where(norm > 1e-15, n / np.where(norm > 1e-15, norm, 1.0), 0.0)


def weld_vertices(
    vertices: NDArray[np.float64], faces: NDArray[np.int64], tol: float = 1e-6
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Merge vertices closer than ``tol`` [m] (grid rounding); faces keep their order.

    Meshes read from OBJ files with per-corner texture coordinates repeat a vertex for every UV
    seam (trimesh splits them), which cuts the mesh's connectivity; topology needs them merged.
    """
    v = np.asarray(vertices, dtype=np.float64)
    key = np.round(v / tol).astype(np.int64)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    return v[first], inv.ravel()[np.asarray(faces, dtype=np.int64)]


@dataclass
class MeshTopology:
    """Undirected edges of a triangle mesh and the (up to two) faces beside each.

    ``edges`` (E, 2) sorted vertex pairs; ``edge_faces`` (E, 2) face indices, -1 where
    the edge is on the mesh border (non-manifold edges keep their first two faces);
    ``face_edges`` (F, 3) edge index of face edges (v0v1, v1v2, v2v0).
    """

    edges: NDArray[np.int64]
    edge_faces: NDArray[np.int64]
    face_edges: NDArray[np.int64]
    normals: NDArray[np.floating[Any]]

    @classmethod
    def from_mesh(cls, vertices: NDArray[np.float64], faces: NDArray[np.int64]) -> MeshTopology:
        f = np.asarray(faces, dtype=np.int64)
        nf = len(f)
        half = np.stack([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]], axis=1).reshape(-1, 2)
        key = np.sort(half, axis=1)
        edges, inverse = np.unique(key, axis=0, return_inverse=True)
        inverse = inverse.ravel()
        face_of_half = np.repeat(np.arange(nf), 3)
        order = np.argsort(inverse, kind="stable")
        inv_sorted = inverse[order]
        first = np.ones(len(order), dtype=bool)
        first[1:] = inv_sorted[1:] != inv_sorted[:-1]
        # rank of each half edge within its group
        group_start = np.maximum.accumulate(np.where(first, np.arange(len(order)), 0))
        rank = np.arange(len(order)) - group_start
        edge_faces = np.full((len(edges), 2), -1, dtype=np.int64)
        keep = rank < 2
        edge_faces[inv_sorted[keep], rank[keep]] = face_of_half[order][keep]
        return cls(
            edges=edges.astype(np.int64),
            edge_faces=edge_faces,
            face_edges=inverse.reshape(nf, 3).astype(np.int64),
            normals=face_normals(vertices, f),
        )

    def dihedral_deg(self) -> NDArray[np.float64]:
        """Angle between the normals of the two faces of each edge (E,) [deg]; NaN on border edges."""
        a, b = self.edge_faces[:, 0], self.edge_faces[:, 1]
        ok = (a >= 0) & (b >= 0)
        out = np.full(len(a), np.nan)
        d = np.einsum("ij,ij->i", self.normals[a[ok]], self.normals[b[ok]])
        out[ok] = np.degrees(np.arccos(np.clip(d, -1.0, 1.0)))
        return out

    def patch_boundary(self, in_patch: NDArray[np.bool_]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Boundary edges of a face subset: edge ids and, per edge, (inside face, outside face or -1)."""
        fa, fb = self.edge_faces[:, 0], self.edge_faces[:, 1]
        ina = np.where(fa >= 0, in_patch[np.maximum(fa, 0)], False)
        inb = np.where(fb >= 0, in_patch[np.maximum(fb, 0)], False)
        bnd = np.flatnonzero(ina ^ inb)
        inside = np.where(ina[bnd], fa[bnd], fb[bnd])
        outside = np.where(ina[bnd], fb[bnd], fa[bnd])
        return bnd, np.stack([inside, outside], axis=1)


def chain_edges(edges: NDArray[np.int64]) -> list[NDArray[np.int64]]:
    """Chain undirected edges (E, 2) into vertex paths; a closed loop repeats its first vertex at the end.

    Paths break at vertices of degree != 2, so every edge appears in exactly one path.
    Deterministic for a given edge order.
    """
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    if len(edges) == 0:
        return []
    adj: dict[int, list[int]] = {}
    for i, (a, b) in enumerate(edges.tolist()):
        adj.setdefault(a, []).append(i)
        adj.setdefault(b, []).append(i)
    used = np.zeros(len(edges), dtype=bool)
    paths: list[NDArray[np.int64]] = []

    def walk(start_vertex: int, first_edge: int) -> list[int]:
        path = [start_vertex]
        v, e = start_vertex, first_edge
        while True:
            used[e] = True
            a, b = edges[e]
            v = int(b if a == v else a)
            path.append(v)
            if len(adj[v]) != 2:
                break
            nxt = [k for k in adj[v] if not used[k]]
            if not nxt:
                break
            e = nxt[0]
        return path

    # open chains first: start at vertices of degree != 2
    for v in sorted(adj):
        if len(adj[v]) != 2:
            for e in adj[v]:
                if not used[e]:
                    paths.append(np.asarray(walk(v, e), dtype=np.int64))
    for e in range(len(edges)):
        if not used[e]:
            paths.append(np.asarray(walk(int(edges[e, 0]), e), dtype=np.int64))
    return paths


def douglas_peucker(points: ArrayLike, tol: float) -> NDArray[np.int64]:
    """Indices of the points kept by Ramer–Douglas–Peucker simplification (3-D or 2-D), tolerance ``tol`` [m].

    The first and last points are always kept; a closed polyline (first == last) is split at
    its farthest point from the start so the loop keeps its shape.
    """
    p = np.asarray(points, dtype=np.float64)
    n = len(p)
    if n <= 2:
        return np.arange(n, dtype=np.int64)
    if np.allclose(p[0], p[-1]):
        far = int(np.argmax(np.linalg.norm(p - p[0], axis=1)))
        if far == 0 or far == n - 1:
            return np.array([0, n - 1], dtype=np.int64)
        a = douglas_peucker(p[: far + 1], tol)
        b = douglas_peucker(p[far:], tol) + far
        return np.concatenate([a, b[1:]])
    keep = np.zeros(n, dtype=bool)
    keep[0] = keep[-1] = True
    stack = [(0, n - 1)]
    while stack:
        i, j = stack.pop()
        if j <= i + 1:
            continue
        seg = p[i + 1 : j]
        d = point_segment_distance(seg, p[i], p[j])
        k = int(np.argmax(d))
        if d[k] > tol:
            keep[i + 1 + k] = True
            stack.append((i, i + 1 + k))
            stack.append((i + 1 + k, j))
    return np.flatnonzero(keep).astype(np.int64)


def point_segment_distance(points: ArrayLike, a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """Euclidean distance of points (N, D) to the segment(s) a–b ((D,) or broadcastable (N, D))."""
    p = np.asarray(points, dtype=np.float64)
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    ab = b - a
    denom = np.einsum("...i,...i->...", ab, ab)
    t = np.einsum("...i,...i->...", p - a, ab) / np.where(denom > 0, denom, 1.0)
    t = np.clip(np.where(denom > 0, t, 0.0), 0.0, 1.0)
    proj = a + t[..., None] * ab
    return np.asarray(np.linalg.norm(p - proj, axis=-1), dtype=np.float64)


def polyline_to_segments(points: NDArray[np.float64]) -> NDArray[np.float64]:
    """Consecutive point pairs (N-1, 2, D) of a polyline (N, D)."""
    p = np.asarray(points, dtype=np.float64)
    return np.stack([p[:-1], p[1:]], axis=1)


def sample_segments(segments: NDArray[np.float64], step: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Points along segments (M, 2, D) about every ``step`` [m] and the length each point stands for."""
    s = np.asarray(segments, dtype=np.float64)
    if len(s) == 0:
        return np.zeros((0, s.shape[-1] if s.ndim == 3 else 3)), np.zeros(0)
    lengths = np.linalg.norm(s[:, 1] - s[:, 0], axis=1)
    counts = np.maximum(1, np.ceil(lengths / step).astype(np.int64))
    seg_idx = np.repeat(np.arange(len(s)), counts)
    offs = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    t = (offs + 0.5) / counts[seg_idx]
    pts = s[seg_idx, 0] + t[:, None] * (s[seg_idx, 1] - s[seg_idx, 0])
    w = lengths[seg_idx] / counts[seg_idx]
    return pts, w
