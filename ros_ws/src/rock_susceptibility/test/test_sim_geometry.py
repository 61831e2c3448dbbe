"""Tests of the exact height-field arrangement (rock_sim.geometry) against brute force."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import Delaunay

from rock_sim.geometry import (
    FaceFrame,
    build_arrangement,
    clip,
    conforming_mesh,
    face_components,
    poly_area,
    subtract_convex,
)


def _random_scene(seed: int):
    rng = np.random.default_rng(seed)
    domain = (0.0, 0.0, 6.0, 5.0)
    g = np.stack(np.meshgrid(np.linspace(0, 6, 4), np.linspace(0, 5, 4)), -1).reshape(-1, 2)
    inner = (g[:, 0] > 0) & (g[:, 0] < 6) & (g[:, 1] > 0) & (g[:, 1] < 5)
    g[inner] += rng.uniform(-0.4, 0.4, (inner.sum(), 2))
    w = rng.normal(0, 0.1, len(g))
    tri = Delaunay(g).simplices
    planes = []
    tin_plane = []
    for a, b, c in tri:
        A = np.array([[g[a, 0], g[a, 1], 1], [g[b, 0], g[b, 1], 1], [g[c, 0], g[c, 1], 1]])
        planes.append(np.linalg.solve(A, [w[a], w[b], w[c]]))
        tin_plane.append(len(planes) - 1)
    blocks = []
    for _ in range(8):
        cu, cv = rng.uniform(0.5, 5.5), rng.uniform(0.5, 4.5)
        P = rng.uniform(0.2, 0.6)
        bl = []
        for k in range(rng.integers(3, 6)):
            ang = 2 * np.pi * k / 5 + rng.uniform(-0.3, 0.3)
            slope = rng.uniform(0.5, 2.5)
            a, b = -slope * np.cos(ang), -slope * np.sin(ang)  # height falls away from the centre
            c = P - a * cu - b * cv
            planes.append(np.array([a, b, c]))
            bl.append(len(planes) - 1)
        blocks.append(bl)
    # a block sharing one plane with the previous block (a persistent joint bounding both)
    blocks.append([blocks[-1][0], *blocks[-2][1:]])
    return np.array(planes), g, tri, np.array(tin_plane), blocks, domain


def _brute_height(abc, tin_pts, tin_tri, tin_plane, blocks, uv):
    """f(u, v) = max(TIN, max_B min_k L_k), evaluated point by point (the obvious way)."""
    out = np.empty(len(uv))
    for n, (u, v) in enumerate(uv):
        best = -np.inf
        for t, (a, b, c) in enumerate(tin_tri):
            A, B, C = tin_pts[a], tin_pts[b], tin_pts[c]
            m = np.array([B - A, C - A]).T
            l1, l2 = np.linalg.solve(m, np.array([u, v]) - A)
            if l1 >= -1e-12 and l2 >= -1e-12 and l1 + l2 <= 1 + 1e-12:
                pa, pb, pc = abc[tin_plane[t]]
                best = pa * u + pb * v + pc
                break
        for bl in blocks:
            best = max(best, min(abc[k, 0] * u + abc[k, 1] * v + abc[k, 2] for k in bl))
        out[n] = best
    return out


def _mesh_height(mesh, uv):
    """Height of the triangulated mesh at (u, v) and the plane of the triangle hit."""
    P = mesh.uv[mesh.faces]
    A, B, C = P[:, 0], P[:, 1], P[:, 2]
    v0, v1 = B - A, C - A
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    h = np.full(len(uv), np.nan)
    plane = np.full(len(uv), -1)
    for n, (u, v) in enumerate(uv):
        qa, qb = u - A[:, 0], v - A[:, 1]
        l1 = (qa * v1[:, 1] - v1[:, 0] * qb) / den
        l2 = (v0[:, 0] * qb - qa * v0[:, 1]) / den
        inside = np.flatnonzero((l1 >= -1e-9) & (l2 >= -1e-9) & (l1 + l2 <= 1 + 1e-9))
        if len(inside):
            f = inside[0]
            wa, wb, wc = mesh.w[mesh.faces[f]]
            h[n] = wa + l1[f] * (wb - wa) + l2[f] * (wc - wa)
            plane[n] = mesh.face_plane[f]
    return h, plane


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_arrangement_matches_brute_force(seed):
    abc, pts, tri, tin_plane, blocks, domain = _random_scene(seed)
    arr = build_arrangement(abc, pts, tri, tin_plane, blocks, domain)
    mesh = conforming_mesh(arr, abc)
    # the pieces tile the domain exactly
    assert abs(sum(poly_area(p) for p in arr.pieces) - 30.0) < 1e-9
    rng = np.random.default_rng(100 + seed)
    uv = np.column_stack([rng.uniform(0, 6, 1500), rng.uniform(0, 5, 1500)])
    ref = _brute_height(abc, pts, tri, tin_plane, blocks, uv)
    got, plane = _mesh_height(mesh, uv)
    assert np.isfinite(got).all()
    assert np.abs(got - ref).max() < 1e-9
    # the label is the active plane: its height equals the envelope there
    lab_h = abc[plane, 0] * uv[:, 0] + abc[plane, 1] * uv[:, 1] + abc[plane, 2]
    assert np.abs(lab_h - ref).max() < 1e-9
    # conforming: every interior edge is shared by exactly two triangles
    F = mesh.faces
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    uniq, cnt = np.unique(e, axis=0, return_counts=True)
    assert cnt.max() == 2
    ends = mesh.uv[uniq[cnt == 1]]
    on_border = (np.abs(ends[..., 0]) < 1e-9) | (np.abs(ends[..., 0] - 6) < 1e-9)
    on_border |= (np.abs(ends[..., 1]) < 1e-9) | (np.abs(ends[..., 1] - 5) < 1e-9)
    assert on_border.all()
    # facets: edge-connected faces of one plane; no two adjacent facets share a plane
    comp = face_components(F, mesh.face_plane)
    fplane = np.zeros(comp.max() + 1, int)
    fplane[comp] = mesh.face_plane
    tri_of_edge = {}
    for f, (a, b, c) in enumerate(F):
        for x, y in ((a, b), (b, c), (c, a)):
            tri_of_edge.setdefault((min(x, y), max(x, y)), []).append(f)
    for fs in tri_of_edge.values():
        if len(fs) == 2 and comp[fs[0]] != comp[fs[1]]:
            assert fplane[comp[fs[0]]] != fplane[comp[fs[1]]]


def test_clip_and_subtract_small_cases():
    sq = [(0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0)]
    half = clip(sq, (1.0, 0.0, -1.0))  # keep u >= 1
    assert abs(poly_area(half) - 2.0) < 1e-12
    assert clip(sq, (1.0, 0.0, -5.0)) == []
    # square minus the quadrant u > 1, v > 1 leaves 3 units of area, in convex pieces
    parts = subtract_convex([sq], [(1.0, 0.0, -1.0), (0.0, 1.0, -1.0)])
    assert abs(sum(poly_area(p) for p in parts) - 3.0) < 1e-12
    assert all(poly_area(p) > 0 for p in parts)
    # subtracting a disjoint set keeps the piece whole (no needless splitting)
    assert subtract_convex([sq], [(1.0, 0.0, -3.0), (0.0, 1.0, 0.0)]) == [sq]


def test_face_frame_round_trip():
    n = np.array([0.0, -np.sin(np.radians(75)), np.cos(np.radians(75))])
    fr = FaceFrame.from_outward_normal(n)
    assert np.allclose(fr.e_u, [1, 0, 0]) and np.allclose(np.cross(fr.e_u, fr.e_v), fr.e_w)
    p = np.random.default_rng(0).normal(size=(10, 3))
    assert np.allclose(fr.to_face(fr.to_slope(p)), p)
    a, b, c = fr.height_coeffs(n, 0.5)
    assert abs(a) < 1e-12 and abs(b) < 1e-12 and abs(c - 0.5) < 1e-12
    with pytest.raises(ValueError, match="not visible"):
        fr.height_coeffs(-n, 0.0)
