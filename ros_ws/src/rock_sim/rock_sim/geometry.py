"""Exact polyhedral height-field surfaces built from planes (pure Python + numpy, no ROS).

The synthetic cliff is a height field ``w = f(u, v)`` over the main-face frame
(``u`` along strike, ``v`` up the face, ``w`` out of the rock, see
:class:`FaceFrame`).  ``f`` is the upper envelope of a few *owners*:

- owner 0, the base TIN: a continuous piecewise-planar surface over a Delaunay
  triangulation (the rough, non-joint main face);
- owners 1.., convex rock blocks: ``f_B = min_k L_k`` where each ``L_k`` is the
  height function of one bounding plane (a joint plane or an irregular fracture).

So the rock is ``{w <= max(TIN, max_B min_k L_k)}``, a union of convex blocks on
a rough base.  Every region where one plane is active is computed *exactly* as a
union of convex polygons (half-plane clipping), so facet intersection lines are
exact, and the mesh is made conforming (shared vertices, no T-junctions) before
it is triangulated.  The clipping runs on small Python lists because numpy
overhead dominates for polygons of a handful of vertices.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, QhullError, cKDTree

Poly = list[tuple[float, float]]
HalfPlane = tuple[float, float, float]  # a*u + b*v + c >= 0 (normalised so that (a, b) is unit or zero)

_AREA_EPS = 1e-13  # [m^2] pieces smaller than this are dropped (below the weld scale)
_WELD_EPS = 1e-7  # [m] vertices closer than this are merged
_SAME_PLANE_EPS = 1e-12


@dataclass(frozen=True)
class FaceFrame:
    """Orthonormal frame of the main slope face, expressed in the slope frame.

    ``p = origin + u * e_u + v * e_v + w * e_w``; ``e_w`` is the outward normal of
    the main face, ``e_u`` is horizontal (to the right for an observer facing the
    face), ``e_v = e_w x e_u`` points up the face.
    """

    origin: NDArray[np.float64]
    e_u: NDArray[np.float64]
    e_v: NDArray[np.float64]
    e_w: NDArray[np.float64]

    @classmethod
    def from_outward_normal(cls, normal: NDArray[np.float64], origin: Sequence[float] = (0.0, 0.0, 0.0)) -> FaceFrame:
        """Frame of a face with outward unit ``normal`` (slope frame, not horizontal)."""
        n = np.asarray(normal, dtype=np.float64)
        n = n / np.linalg.norm(n)
        e_u = np.cross([0.0, 0.0, 1.0], n)
        e_u = e_u / np.linalg.norm(e_u)
        e_v = np.cross(n, e_u)
        return cls(np.asarray(origin, dtype=np.float64), e_u, e_v, n)

    @property
    def rotation(self) -> NDArray[np.float64]:
        """3x3 matrix whose columns are e_u, e_v, e_w (face -> slope rotation)."""
        return np.stack([self.e_u, self.e_v, self.e_w], axis=1)

    def to_slope(self, uvw: NDArray[np.float64]) -> NDArray[np.float64]:
        """Face coordinates (N, 3) [m] -> slope frame (N, 3) [m]."""
        return self.origin + np.asarray(uvw, dtype=np.float64) @ self.rotation.T

    def to_face(self, xyz: NDArray[np.float64]) -> NDArray[np.float64]:
        """Slope-frame points (N, 3) [m] -> face coordinates (N, 3) [m]."""
        return (np.asarray(xyz, dtype=np.float64) - self.origin) @ self.rotation

    def height_coeffs(self, normal: NDArray[np.float64], offset: float) -> tuple[float, float, float]:
        """Plane ``normal . p = offset`` (slope frame) as ``w = a u + b v + c``; needs ``normal . e_w > 0``."""
        n = np.asarray(normal, dtype=np.float64)
        nu, nv, nw = float(n @ self.e_u), float(n @ self.e_v), float(n @ self.e_w)
        if nw <= 1e-9:
            raise ValueError(f"plane normal {n} is not visible from the face side (n.e_w = {nw:.3g})")
        return -nu / nw, -nv / nw, (float(offset) - float(n @ self.origin)) / nw


# --------------------------------------------------------------------------- convex polygon clipping


def _hp(a: float, b: float, c: float) -> HalfPlane:
    s = (a * a + b * b) ** 0.5
    if s < _SAME_PLANE_EPS:
        return (0.0, 0.0, c)
    return (a / s, b / s, c / s)


def clip(poly: Poly, h: HalfPlane) -> Poly:
    """Part of the convex polygon ``poly`` where ``a u + b v + c >= 0`` (Sutherland–Hodgman, one edge)."""
    a, b, c = h
    n = len(poly)
    if n == 0:
        return poly
    vals = [a * p[0] + b * p[1] + c for p in poly]
    out: Poly = []
    for i in range(n):
        p = poly[i]
        vp = vals[i]
        j = i + 1 if i + 1 < n else 0
        vq = vals[j]
        if vp >= 0.0:
            out.append(p)
        if (vp >= 0.0) != (vq >= 0.0):
            q = poly[j]
            t = vp / (vp - vq)
            out.append((p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])))
    return out


def poly_area(poly: Poly) -> float:
    """Signed area (CCW positive) of a polygon [m^2]."""
    s = 0.0
    n = len(poly)
    for i in range(n):
        x0, y0 = poly[i]
        x1, y1 = poly[(i + 1) % n]
        s += x0 * y1 - x1 * y0
    return 0.5 * s


def _bbox(poly: Poly) -> tuple[float, float, float, float]:
    us = [p[0] for p in poly]
    vs = [p[1] for p in poly]
    return min(us), min(vs), max(us), max(vs)


def _overlap(b1: Sequence[float], b2: Sequence[float], pad: float = 1e-9) -> bool:
    return not (b1[2] < b2[0] - pad or b2[2] < b1[0] - pad or b1[3] < b2[1] - pad or b2[3] < b1[1] - pad)


def subtract_convex(pieces: list[Poly], q: Sequence[HalfPlane]) -> list[Poly]:
    """Convex pieces minus the convex set ``{all h in q: h >= 0}``, again as convex pieces."""
    out: list[Poly] = []
    for piece in pieces:
        # cheap tests first: separated by one half-plane -> untouched; inside all -> removed
        disjoint, inside = False, True
        for a, b, c in q:
            vmax = vmin = a * piece[0][0] + b * piece[0][1] + c
            for p in piece[1:]:
                val = a * p[0] + b * p[1] + c
                if val > vmax:
                    vmax = val
                elif val < vmin:
                    vmin = val
            if vmax <= 0.0:
                disjoint = True
                break
            if vmin < 0.0:
                inside = False
        if disjoint:
            out.append(piece)
            continue
        if inside:
            continue
        # split only pieces that really overlap q (a bounding-box overlap is not enough): this
        # keeps the arrangement from fragmenting
        inter = piece
        for h in q:
            inter = clip(inter, h)
            if len(inter) < 3:
                break
        if len(inter) < 3 or abs(poly_area(inter)) <= _AREA_EPS:
            out.append(piece)
            continue
        remainder: Poly | None = piece
        for h in q:
            assert remainder is not None  # the loop breaks where it becomes None
            a, b, c = h
            vals = [a * p[0] + b * p[1] + c for p in remainder]
            if max(vals) <= 0.0:  # entirely outside q: keep all of it
                out.append(remainder)
                remainder = None
                break
            if min(vals) >= 0.0:
                continue
            outside = clip(remainder, (-a, -b, -c))
            if len(outside) >= 3 and abs(poly_area(outside)) > _AREA_EPS:
                out.append(outside)
            remainder = clip(remainder, h)
            if len(remainder) < 3 or abs(poly_area(remainder)) <= _AREA_EPS:
                remainder = None
                break
        # whatever remains lies inside q and is removed
    return out


# --------------------------------------------------------------------------- arrangement


def _hull_halfplanes(polys: list[Poly]) -> list[HalfPlane]:
    """Half-planes (inside >= 0) of the convex hull of the vertices of ``polys`` (the footprint of a cell)."""
    pts = np.array([p for poly in polys for p in poly], dtype=np.float64)
    try:
        hull = ConvexHull(pts)
    except QhullError:  # degenerate footprint (collinear): no usable hull, the block competes unclipped
        return []
    ring = [tuple(map(float, pts[i])) for i in hull.vertices]  # CCW
    out = []
    for i in range(len(ring)):
        (x0, y0), (x1, y1) = ring[i], ring[(i + 1) % len(ring)]
        out.append(_hp(-(y1 - y0), x1 - x0, (y1 - y0) * x0 - (x1 - x0) * y0))
    return out


@dataclass
class Arrangement:
    """Result of :func:`build_arrangement`: convex pieces of the height field, each on one plane."""

    pieces: list[Poly]  # CCW polygons in (u, v) [m]
    piece_plane: list[int]  # index into the plane table of each piece


def build_arrangement(
    plane_abc: NDArray[np.float64],
    tin_points: NDArray[np.float64],
    tin_triangles: NDArray[np.int64],
    tin_plane: NDArray[np.int64],
    blocks: list[list[int]],
    domain: tuple[float, float, float, float],
    block_floors: list[list[int]] | None = None,
) -> Arrangement:
    """Exact regions of ``f = max(TIN, max_B min_{k in B} L_k)`` over the rectangular ``domain``.

    Args:
        plane_abc: (P, 3) height coefficients ``w = a u + b v + c`` of every plane.
        tin_points: (T, 2) TIN vertices (u, v) [m] covering the domain.
        tin_triangles: (K, 3) CCW vertex indices of the TIN triangles.
        tin_plane: (K,) plane index of each TIN triangle.
        blocks: per block, the plane indices that bound it (its height is their minimum).
        domain: (u_min, v_min, u_max, v_max) [m].
        block_floors: optional, per block, the plane indices that bound it from below (a convex cell of a
            fracture network): the block then exists only where its top is above every floor plane.

    Ties between owners go to the later owner (blocks after the TIN, later blocks first),
    so identical planes shared by two blocks do not produce overlapping pieces.
    """
    abc = [tuple(map(float, r)) for r in np.asarray(plane_abc, dtype=np.float64)]
    u0, v0, u1, v1 = domain
    rect: Poly = [(u0, v0), (u1, v0), (u1, v1), (u0, v1)]
    tin_pts = [(float(p[0]), float(p[1])) for p in tin_points]
    tin_tris: list[Poly] = []
    for tri in tin_triangles:
        poly = [tin_pts[int(i)] for i in tri]
        if poly_area(poly) < 0:
            poly = poly[::-1]
        tin_tris.append(poly)
    tin_bbox = [_bbox(t) for t in tin_tris]
    tin_edges: list[list[HalfPlane]] = []
    for t in tin_tris:
        hs = []
        for i in range(3):
            (x0, y0), (x1, y1) = t[i], t[(i + 1) % 3]
            hs.append(_hp(-(y1 - y0), x1 - x0, (y1 - y0) * x0 - (x1 - x0) * y0))
        tin_edges.append(hs)
    base_lo = min(
        abc[int(tin_plane[k])][0] * p[0] + abc[int(tin_plane[k])][1] * p[1] + abc[int(tin_plane[k])][2]
        for k, t in enumerate(tin_tris)
        for p in t
    )

    # candidate pieces: (owner, plane, polygon); owner 0 = TIN, owner b + 1 = block b
    cand: list[tuple[int, int, Poly]] = [(0, int(tin_plane[k]), t) for k, t in enumerate(tin_tris)]
    block_bbox: list[tuple[float, float, float, float] | None] = []
    block_hull: list[list[HalfPlane]] = []
    for b, planes in enumerate(blocks):
        cells = []
        floors = block_floors[b] if block_floors is not None else []
        for k in planes:
            ak, bk, ck = abc[k]
            poly = list(rect)
            for j in [*planes, *floors]:
                if j == k:
                    continue
                aj, bj, cj = abc[j]
                # upper planes: L_j >= L_k (k is the minimum); floors: L_k >= L_f (the top is above the floor)
                h = _hp(aj - ak, bj - bk, cj - ck) if j in planes else _hp(ak - aj, bk - bj, ck - cj)
                poly = clip(poly, h)
                if len(poly) < 3:
                    break
            if len(poly) >= 3:
                poly = clip(poly, _hp(ak, bk, ck - base_lo + 1e-6))
            if len(poly) >= 3 and poly_area(poly) > _AREA_EPS:
                cells.append((k, poly))
        if cells:
            bbs = [_bbox(p) for _, p in cells]
            block_bbox.append(
                (min(x[0] for x in bbs), min(x[1] for x in bbs), max(x[2] for x in bbs), max(x[3] for x in bbs))
            )
        else:
            block_bbox.append(None)
        block_hull.append(_hull_halfplanes([p for _, p in cells]) if floors and cells else [])
        cand.extend((b + 1, k, poly) for k, poly in cells)

    pieces: list[Poly] = []
    piece_plane: list[int] = []
    for owner, k, poly in cand:
        a, b_, c = abc[k]
        bb = _bbox(poly)
        parts = [poly]
        # the TIN as competitor (only for block pieces)
        if owner != 0:
            for ti, tb in enumerate(tin_bbox):
                if not parts:
                    break
                if not _overlap(bb, tb):
                    continue
                at, bt, ct = abc[int(tin_plane[ti])]
                q: list[HalfPlane] = [*tin_edges[ti], _hp(at - a, bt - b_, ct - c)]
                if q[-1][0] == 0.0 and q[-1][1] == 0.0 and q[-1][2] <= _SAME_PLANE_EPS:
                    continue  # identical plane: the block (later owner) wins
                parts = subtract_convex(parts, q)
        # the blocks as competitors
        for ob, planes in enumerate(blocks):
            if not parts:
                break
            o = ob + 1
            obb = block_bbox[ob]
            if o == owner or obb is None or not _overlap(bb, obb):
                continue
            q = []
            empty = False
            for j in planes:
                aj, bj, cj = abc[j]
                h = _hp(aj - a, bj - b_, cj - c)
                if h[0] == 0.0 and h[1] == 0.0 and abs(h[2]) <= _SAME_PLANE_EPS:
                    if o > owner:
                        continue  # tie won by the later owner: constraint always true
                    empty = True  # tie won by us: the competitor never exceeds us
                    break
                q.append(h)
            if empty:
                continue
            q.extend(block_hull[ob])  # a cell with floors competes only over its footprint
            if not q:
                parts = []
                break
            parts = subtract_convex(parts, q)
        for p in parts:
            if len(p) >= 3 and poly_area(p) > _AREA_EPS:
                pieces.append(p)
                piece_plane.append(k)
    return Arrangement(pieces, piece_plane)


# --------------------------------------------------------------------------- conforming mesh


@dataclass
class HeightMesh:
    """Conforming triangle mesh of an arrangement, in face coordinates."""

    uv: NDArray[np.float64]  # (V, 2) [m]
    w: NDArray[np.float64]  # (V,) [m]
    faces: NDArray[np.int32]  # (F, 3), CCW in (u, v) = outward winding
    face_plane: NDArray[np.int32]  # (F,) plane index


def _dedupe_ring(ring: list[int]) -> list[int]:
    out: list[int] = []
    for i in ring:
        if not out or out[-1] != i:
            out.append(i)
    while len(out) > 1 and out[0] == out[-1]:
        out.pop()
    return out


def conforming_mesh(arr: Arrangement, plane_abc: NDArray[np.float64]) -> HeightMesh:
    """Weld the pieces' vertices, insert T-junction vertices, triangulate each piece (centroid fan)."""
    abc = np.asarray(plane_abc, dtype=np.float64)
    counts = [len(p) for p in arr.pieces]
    flat = np.array([pt for p in arr.pieces for pt in p], dtype=np.float64)
    starts = np.concatenate([[0], np.cumsum(counts)])
    # weld
    tree = cKDTree(flat)
    pairs = tree.query_pairs(_WELD_EPS, output_type="ndarray")
    n = len(flat)
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)) if len(pairs) else None
    if g is not None:
        _, lab = connected_components(g, directed=False)
    else:
        lab = np.arange(n)
    # representative = first occurrence, relabelled in order of first occurrence (deterministic)
    _, first = np.unique(lab, return_index=True)
    order = np.argsort(first)
    remap = np.empty(len(first), dtype=np.int64)
    remap[order] = np.arange(len(first))
    vid = remap[lab]
    verts = flat[np.sort(first)]
    rings = [_dedupe_ring(list(vid[starts[i] : starts[i + 1]])) for i in range(len(counts))]

    # T-junctions: vertices lying inside some ring edge
    vtree = cKDTree(verts)
    e0 = np.array([r[i] for r in rings for i in range(len(r))], dtype=np.int64)
    e1 = np.array([r[(i + 1) % len(r)] for r in rings for i in range(len(r))], dtype=np.int64)
    pa, pb = verts[e0], verts[e1]
    mids = 0.5 * (pa + pb)
    half = 0.5 * np.linalg.norm(pb - pa, axis=1) + _WELD_EPS
    near = vtree.query_ball_point(mids, half)
    inserts: dict[tuple[int, int], list[int]] = {}
    for k, cand in enumerate(near):
        if len(cand) <= 2:
            continue
        a_, b_ = int(e0[k]), int(e1[k])
        d = pb[k] - pa[k]
        L2 = float(d @ d)
        if L2 <= 0:
            continue
        found = []
        for c in cand:
            if c in (a_, b_):
                continue
            r = verts[c] - pa[k]
            t = float(r @ d) / L2
            if t <= 1e-12 or t >= 1 - 1e-12:
                continue
            dist = abs(r[0] * d[1] - r[1] * d[0]) / L2**0.5
            if dist < _WELD_EPS:
                found.append((t, int(c)))
        if found:
            found.sort()
            inserts[(a_, b_)] = [c for _, c in found]

    uv_list = [tuple(v) for v in verts]
    faces: list[tuple[int, int, int]] = []
    face_plane: list[int] = []
    for ring, k in zip(rings, arr.piece_plane):
        if len(ring) < 3:
            continue
        full: list[int] = []
        for i in range(len(ring)):
            a_, b_ = ring[i], ring[(i + 1) % len(ring)]
            full.append(a_)
            full.extend(inserts.get((a_, b_), ()))
        full = _dedupe_ring(full)
        if len(full) < 3:
            continue
        if len(full) == 3:
            faces.append((full[0], full[1], full[2]))
            face_plane.append(k)
            continue
        cu = sum(uv_list[i][0] for i in full) / len(full)
        cv = sum(uv_list[i][1] for i in full) / len(full)
        ci = len(uv_list)
        uv_list.append((cu, cv))
        for i in range(len(full)):
            faces.append((ci, full[i], full[(i + 1) % len(full)]))
            face_plane.append(k)
    uv = np.array(uv_list, dtype=np.float64)
    faces_a = np.array(faces, dtype=np.int32)
    fp = np.array(face_plane, dtype=np.int32)
    # drop degenerate triangles (zero area in u, v) that collinear inserts may create
    p0, p1, p2 = uv[faces_a[:, 0]], uv[faces_a[:, 1]], uv[faces_a[:, 2]]
    area2 = (p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1]) - (p2[:, 0] - p0[:, 0]) * (p1[:, 1] - p0[:, 1])
    keep = area2 > 1e-14
    faces_a, fp = faces_a[keep], fp[keep]
    # heights: every vertex takes the height of the first face (plane) that uses it
    w = np.full(len(uv), np.nan)
    for col in range(3):
        idx = faces_a[:, col]
        val = abc[fp, 0] * uv[idx, 0] + abc[fp, 1] * uv[idx, 1] + abc[fp, 2]
        unset = np.isnan(w[idx])
        w[idx[unset]] = val[unset]
    used = ~np.isnan(w)
    if not used.all():  # compact unused vertices
        new = np.cumsum(used) - 1
        faces_a = new[faces_a].astype(np.int32)
        uv, w = uv[used], w[used]
    return HeightMesh(uv, w, faces_a, fp)


def face_components(faces: NDArray[np.int32], face_key: NDArray[np.int32]) -> NDArray[np.int64]:
    """Label faces by connected components of edge-adjacent faces with equal ``face_key``."""
    F = len(faces)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], axis=0)
    fid = np.tile(np.arange(F), 3)
    es = np.sort(e, axis=1)
    keyv = es[:, 0].astype(np.int64) * (int(es.max()) + 1) + es[:, 1]
    order = np.argsort(keyv, kind="stable")
    ks = keyv[order]
    same = ks[1:] == ks[:-1]
    fa, fb = fid[order][:-1][same], fid[order][1:][same]
    ok = face_key[fa] == face_key[fb]
    g = coo_matrix((np.ones(int(ok.sum())), (fa[ok], fb[ok])), shape=(F, F))
    _, lab = connected_components(g, directed=False)
    # relabel in order of first face (deterministic)
    _, first = np.unique(lab, return_index=True)
    order2 = np.argsort(first)
    remap = np.empty(len(first), dtype=np.int64)
    remap[order2] = np.arange(len(first))
    labels: NDArray[np.int64] = remap[lab]
    return labels


def boundary_loop(faces: NDArray[np.int32], uv: NDArray[np.float64]) -> list[int]:
    """Outer boundary (largest loop, CCW) of a connected set of CCW faces, collinear vertices removed."""
    directed = {}
    for a, b, c in faces:
        for x, y in ((a, b), (b, c), (c, a)):
            directed[(int(x), int(y))] = True
    nxt: dict[int, int] = {}
    for x, y in directed:
        if (y, x) not in directed:
            nxt[x] = y
    loops = []
    seen: set[int] = set()
    for s in sorted(nxt):
        if s in seen:
            continue
        loop = [s]
        seen.add(s)
        cur = nxt[s]
        guard = 0
        while cur != s and cur in nxt and guard < 100000:
            if cur in seen:
                break
            loop.append(cur)
            seen.add(cur)
            cur = nxt[cur]
            guard += 1
        if len(loop) >= 3:
            loops.append(loop)
    if not loops:
        return []
    best = max(loops, key=lambda lp: poly_area([tuple(uv[i]) for i in lp]))
    # remove collinear vertices
    out = []
    n = len(best)
    for i in range(n):
        p0, p1, p2 = uv[best[i - 1]], uv[best[i]], uv[best[(i + 1) % n]]
        d1, d2 = p1 - p0, p2 - p1
        cr = d1[0] * d2[1] - d1[1] * d2[0]
        if abs(cr) > 1e-9 * float(np.linalg.norm(d1) * np.linalg.norm(d2)):
            out.append(best[i])
    return out if len(out) >= 3 else best
