"""Chunked spatial index, frustum culling and z-buffer splatting (numba, one core).

The map cloud is sorted into chunks (cells of a regular grid in the slope frame); each chunk
keeps its axis-aligned bounding box.  Per frame, :func:`visible_chunks` tests every box
against the camera frustum (planes through the camera centre and the normalised image
bounds) so the splatting cost grows with the visible points, not with the map size.

:func:`splat` projects the points of the visible chunks with the plumb_bob model of
:class:`rock_geometry.camera.PinholeCamera` (the same formula, fused with the pose) and
rasterises each as a square of side ``size_m * fx / Z`` pixels (clamped), keeping per
pixel the nearest fragment (z-buffer).  Fragments are depth sprites: a fragment at pixel
distance ``d`` from the splat centre has depth ``Z + rw * d^2 / r^2`` (``r`` the splat radius
[px], ``rw`` the same in metres), so where splats of one surface overlap the nearest centre
wins, while rock nearer by more than a splat radius still hides what is behind it.  An
optional occluder depth map rejects fragments lying behind nearer rock.  Far, dense chunks
draw a uniform share of their points with wider splats (level of detail, ``lod_px``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from rock_tracking.overlay.config import OverlayError

F32 = NDArray[np.float32]
I64 = NDArray[np.int64]

#: pixels of a splat row rasterised at once (:func:`_splat_kernel`): most rows are 7-9 pixels wide
BLOCK = 16
#: chunks whose splats are all narrower than this [px] (small splats, level of detail) are rasterised one pixel at
#: a time: a 16-pixel block would be mostly idle lanes (-13 % on 5 M points)
NARROW = 5.0


@dataclass
class ChunkIndex:
    """Points sorted by grid cell: ``points`` (N, 3) float32 [m, slope], ``order`` (N,) the original index
    of each sorted point, chunk ``start`` / ``end`` (C,) ranges into ``points``, ``lo`` / ``hi`` (C, 3) boxes."""

    points: F32
    order: I64
    start: I64
    end: I64
    lo: NDArray[np.float64]
    hi: NDArray[np.float64]
    cell_m: float
    spacing: NDArray[np.float64] | None = None  # (C,) typical point spacing per chunk [m] (chunk_spacing)
    origin: NDArray[np.float64] | None = None  # corner of grid cell (0, 0, 0) [m]

    @property
    def n_points(self) -> int:
        return int(self.points.shape[0])

    @property
    def n_chunks(self) -> int:
        return int(self.start.shape[0])


def build_index(
    xyz: NDArray[np.floating], points_per_chunk: int = 2048, name: str = "layer", seed: int = 0
) -> ChunkIndex:
    """Sort ``xyz`` (N, 3) [m] into grid chunks of about ``points_per_chunk`` points (for a surface cloud).

    Inside a chunk the points are in a random order (seeded), so the first ``m`` of a chunk are a
    uniform subsample: far chunks draw only a prefix (:func:`splat`, ``lod_px``).

    The cell size is ``extent / sqrt(N / points_per_chunk)`` (a surface fills ~ (extent/cell)^2 cells).
    Non-finite rows raise :class:`OverlayError` naming ``name``.
    """
    P = np.ascontiguousarray(np.asarray(xyz, dtype=np.float32))
    if P.ndim != 2 or P.shape[1] != 3:
        raise OverlayError(f"{name}: points must have shape (N, 3), got {P.shape}")
    n = P.shape[0]
    if n == 0:
        z = np.zeros(0, np.int64)
        return ChunkIndex(P, z, z, z, np.zeros((0, 3)), np.zeros((0, 3)), 1.0)
    if not np.all(np.isfinite(P)):
        bad = int(np.count_nonzero(~np.isfinite(P).all(axis=1)))
        raise OverlayError(f"{name}: {bad} of {n} points are NaN / inf; drop them before set_layer")
    pmin = P.min(axis=0).astype(np.float64)
    extent = float((P.max(axis=0) - pmin).max())
    cell = max(extent / max(np.sqrt(n / max(points_per_chunk, 1)), 1.0), 1e-3)
    ijk = np.floor((P - pmin) / cell).astype(np.int64)
    dims = ijk.max(axis=0) + 1
    key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    # random order inside each chunk: any prefix of a chunk is a uniform subsample (level of detail)
    shuffle = np.random.default_rng(seed).random(n)
    order = np.lexsort((shuffle, key))
    ks = key[order]
    Ps = np.ascontiguousarray(P[order])
    bounds = np.flatnonzero(np.diff(ks)) + 1
    start = np.concatenate([[0], bounds]).astype(np.int64)
    end = np.concatenate([bounds, [n]]).astype(np.int64)
    lo = np.minimum.reduceat(Ps, start, axis=0).astype(np.float64)
    hi = np.maximum.reduceat(Ps, start, axis=0).astype(np.float64)
    return ChunkIndex(Ps, order.astype(np.int64), start, end, lo, hi, cell, origin=pmin)


@numba.njit(cache=True, nogil=True)
def _fifth_nearest(P, start, end, samples, out):  # type: ignore[no-untyped-def]  # pragma: no cover - numba
    """``out[c, j]``: distance [m] from the ``j``-th point of chunk ``c`` (j < ``samples``) to its 5th nearest
    point of the chunk, itself the first (its 4th neighbour), by brute force in float64 (NaN: no such sample)."""
    for c in range(start.shape[0]):
        s0, s1 = start[c], end[c]
        if s1 - s0 < 5:
            continue
        best = np.empty(5, np.float64)
        for j in range(min(samples, s1 - s0)):
            q0, q1, q2 = np.float64(P[s0 + j, 0]), np.float64(P[s0 + j, 1]), np.float64(P[s0 + j, 2])
            best[:] = np.inf
            for i in range(s0, s1):
                d0 = np.float64(P[i, 0]) - q0
                d1 = np.float64(P[i, 1]) - q1
                d2 = np.float64(P[i, 2]) - q2
                dd = d0 * d0 + d1 * d1 + d2 * d2
                if dd < best[4]:  # insert into the sorted five smallest
                    m = 4
                    while m > 0 and best[m - 1] > dd:
                        best[m] = best[m - 1]
                        m -= 1
                    best[m] = dd
            out[c, j] = np.sqrt(best[4])


def chunk_spacing(index: ChunkIndex, samples: int = 24) -> NDArray[np.float64]:
    """Typical point spacing [m] of every chunk: the median distance to the 4th nearest neighbour of up to
    ``samples`` of its points (a random subset: chunks are shuffled).

    On a grid the 4th neighbour is one grid step away; the nearest one would underestimate a jittered
    grid by ~30 % and leave gaps between splats.  Per chunk, so clouds of varying density (SfM) get
    splats and a level of detail that fit them locally.  The neighbours are searched within the chunk (a
    numba brute force over its ~2000 points, the distances a KD-tree of the chunk gives, without loading
    scipy in the live renderer): a sample's neighbours are exact when they lie closer than the walls of its
    grid cell, so only such samples count (all of them if none qualifies, an overestimate).  Chunks with
    fewer than 5 points take the median of the others.  Also stored as ``index.spacing``.
    """
    C = index.n_chunks
    med = np.full(C, np.nan)
    fifth = np.full((C, max(int(samples), 1)), np.nan)
    _fifth_nearest(index.points, index.start, index.end, int(samples), fifth)
    for c in range(C):
        n = min(int(index.end[c] - index.start[c]), int(samples))
        if index.end[c] - index.start[c] < 5:
            continue
        Q = index.points[index.start[c] : index.start[c] + n].astype(np.float64)
        d4 = fifth[c, :n]
        if index.origin is not None:
            cell_lo = index.origin + np.floor((Q[0] - index.origin) / index.cell_m) * index.cell_m
            wall = np.minimum(Q - cell_lo, cell_lo + index.cell_m - Q).min(axis=1)
            exact = d4 < wall
            if np.count_nonzero(exact) >= 3:
                d4 = d4[exact]
        d4 = d4[np.isfinite(d4) & (d4 > 0)]
        if d4.size:
            med[c] = float(np.median(d4))
    fallback = float(np.nanmedian(med)) if np.isfinite(med).any() else 0.05
    index.spacing = np.where(np.isfinite(med), med, fallback)
    return index.spacing


@numba.njit(cache=True, nogil=True)
def _near_any_kernel(keys, B, P, cells, origin, h, dims, out):  # type: ignore[no-untyped-def]  # pragma: no cover
    """``out[k]``: whether a point of ``B`` (sorted by grid cell ``keys``) lies closer than ``h`` to ``P[k]``
    (squared distances in float64); ``cells``: P's integer cells of size ``h`` from ``origin``."""
    ny, nz = dims[1], dims[2]
    h2 = h * h
    for k in range(P.shape[0]):
        p0, p1, p2 = np.float64(P[k, 0]), np.float64(P[k, 1]), np.float64(P[k, 2])
        cx, cy, cz = cells[k, 0], cells[k, 1], cells[k, 2]
        hit = False
        for dx in range(-1, 2):
            for dy in range(-1, 2):
                base = ((cx + dx) * ny + (cy + dy)) * nz + cz
                lo = np.searchsorted(keys, base - 1)
                hi = np.searchsorted(keys, base + 2)
                for i in range(lo, hi):
                    d0 = np.float64(B[i, 0]) - p0
                    d1 = np.float64(B[i, 1]) - p1
                    d2 = np.float64(B[i, 2]) - p2
                    if d0 * d0 + d1 * d1 + d2 * d2 < h2:
                        hit = True
                        break
                if hit:
                    break
            if hit:
                break
        out[k] = hit


def near_any(points: NDArray[np.floating], others: NDArray[np.floating], h: float) -> NDArray[np.bool_]:
    """For each of ``points`` (N, 3): whether a point of ``others`` (M, 3) lies closer than ``h`` [m] (the test of
    ``cKDTree(others).query(points, distance_upper_bound=h)`` giving a finite distance; a hash grid of cell
    ``h`` and numba, no scipy)."""
    P = np.ascontiguousarray(points)
    B = np.ascontiguousarray(others)
    out = np.zeros(len(P), np.bool_)
    if len(P) == 0 or len(B) == 0 or not h > 0:
        return out
    origin = np.minimum(P.min(axis=0), B.min(axis=0)).astype(np.float64) - h
    cb = np.floor((B - origin) / h).astype(np.int64)
    cp = np.floor((P - origin) / h).astype(np.int64)
    dims = np.maximum(cb.max(axis=0), cp.max(axis=0)) + 3  # one empty cell beyond the last on each side
    keys = (cb[:, 0] * dims[1] + cb[:, 1]) * dims[2] + cb[:, 2]
    order = np.argsort(keys, kind="stable")
    _near_any_kernel(keys[order], np.ascontiguousarray(B[order]), P, cp, origin, float(h), dims, out)
    return out


@numba.njit(cache=True, nogil=True)
def _visible_chunks(lo, hi, R, t, bounds, near, far, out, zmin):  # type: ignore[no-untyped-def]  # pragma: no cover
    """Indices of chunks whose box is not entirely outside one frustum plane (and the nearest corner depth of
    each, at least ``near``); returns the count."""
    xmin, xmax, ymin, ymax = bounds[0], bounds[1], bounds[2], bounds[3]
    m = 0
    for c in range(lo.shape[0]):
        # counts of corners outside each of the 6 planes
        o_near = 0
        o_far = 0
        o_l = 0
        o_r = 0
        o_t = 0
        o_b = 0
        zc = np.inf
        for k in range(8):
            px = hi[c, 0] if (k & 1) else lo[c, 0]
            py = hi[c, 1] if (k & 2) else lo[c, 1]
            pz = hi[c, 2] if (k & 4) else lo[c, 2]
            X = R[0, 0] * px + R[0, 1] * py + R[0, 2] * pz + t[0]
            Y = R[1, 0] * px + R[1, 1] * py + R[1, 2] * pz + t[1]
            Z = R[2, 0] * px + R[2, 1] * py + R[2, 2] * pz + t[2]
            zc = min(zc, Z)
            if near > Z:
                o_near += 1
            if far < Z:
                o_far += 1
            if xmin * Z > X:
                o_l += 1
            if xmax * Z < X:
                o_r += 1
            if ymin * Z > Y:
                o_t += 1
            if ymax * Z < Y:
                o_b += 1
        if o_near == 8 or o_far == 8 or o_l == 8 or o_r == 8 or o_t == 8 or o_b == 8:
            continue
        out[m] = c
        zmin[m] = max(zc, near)
        m += 1
    return m


@numba.njit(cache=True, nogil=True)
def _chunk_draw(n_c, spacing_c, zmin_j, size_m, size_factor, lod_px, fx):  # type: ignore[no-untyped-def]  # pragma: no cover
    """(points drawn, splat half-size x depth [px m]) of a chunk of ``n_c`` points nearest at ``zmin_j`` [m]."""
    half = 0.5 * (size_m if size_m > 0.0 else size_factor * spacing_c) * fx
    if lod_px > 0.0:
        # level of detail: where the points are denser than one per lod_px pixels, draw a prefix
        # (a uniform subsample) with proportionally larger splats
        s_px = spacing_c * fx / zmin_j
        f = (s_px / lod_px) ** 2
        m_c = int(np.ceil(f * n_c))
        if f < 0.5 and m_c < n_c:  # only where it at least halves the work (wider splats cost too)
            n_c = m_c
            # the subsample is a random (Poisson-like) set ~lod_px apart on the image: squares of side
            # 2.5 lod_px leave a share exp(-2.5^2) = 0.2 % of the pixels uncovered
            half = max(half / np.sqrt(f), 0.5 * 2.5 * lod_px * zmin_j)
    return n_c, half


@numba.njit(cache=True, nogil=True)
def _narrow_chunks(start, end, vis, zmin, spacing, lod_px, K, size_m, size_factor, min_r, max_r, out):  # type: ignore[no-untyped-def]  # pragma: no cover
    """``out[j]``: chunk ``vis[j]``'s widest splat (at its nearest corner) is narrower than :data:`NARROW` px."""
    fx = K[0, 0]
    for j in range(vis.shape[0]):
        c = vis[j]
        _, half = _chunk_draw(end[c] - start[c], spacing[c], zmin[j], size_m, size_factor, lod_px, fx)
        r = min(max(half / zmin[j], min_r), max_r)
        out[j] = 2.0 * r < NARROW


@numba.njit(cache=True, nogil=True)
def _splat_kernel(  # type: ignore[no-untyped-def]  # pragma: no cover - numba
    P,
    start,
    end,
    vis,
    zmin,
    spacing,
    lod_px,
    R,
    t,
    K,
    D,
    bounds,
    near,
    far,
    size_m,
    size_factor,
    min_r,
    max_r,
    zbuf,
    ibuf,
    W,
    box,
    narrow,
):
    """Z-buffer splatting of the points of chunks ``vis``; returns the number of points projected in view.
    ``zbuf`` / ``ibuf``: C-contiguous rasters whose rows hold at least ``W + BLOCK - 1`` pixels, of which the
    first ``W`` are the image (the rest is padding the branch-free blocks may read and write back unchanged).
    ``box`` (v0, v1, u0, u1): grown to hold every pixel a fragment was tested on (inclusive).  ``narrow`` None:
    rows in branch-free blocks; else (small splats) one pixel at a time (numba compiles each case on its own:
    the branch on ``narrow is None`` is pruned, so the block loop is vectorised as if the other did not exist)."""
    H = zbuf.shape[0]
    k1, k2, p1, p2, k3 = D[0], D[1], D[2], D[3], D[4]
    fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    xmin, xmax, ymin, ymax = bounds[0], bounds[1], bounds[2], bounds[3]
    one = np.float32(1.0)
    n_in = 0
    for j in range(vis.shape[0]):
        c = vis[j]
        n_c, half = _chunk_draw(end[c] - start[c], spacing[c], zmin[j], size_m, size_factor, lod_px, fx)
        for i in range(start[c], start[c] + n_c):
            px, py, pz = float(P[i, 0]), float(P[i, 1]), float(P[i, 2])
            Z = R[2, 0] * px + R[2, 1] * py + R[2, 2] * pz + t[2]
            if not (near < Z and far > Z):
                continue
            X = R[0, 0] * px + R[0, 1] * py + R[0, 2] * pz + t[0]
            Y = R[1, 0] * px + R[1, 1] * py + R[1, 2] * pz + t[1]
            x = X / Z
            y = Y / Z
            if x < xmin or x > xmax or y < ymin or y > ymax:
                continue  # outside the calibrated field: distortion could fold it into the image
            x2, y2, xy = x * x, y * y, x * y
            r2 = x2 + y2
            rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            xd = x * rad + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x2)
            yd = y * rad + p1 * (r2 + 2.0 * y2) + 2.0 * p2 * xy
            u = fx * xd + s * yd + cx
            v = fy * yd + cy
            r = half / Z
            if r < min_r:
                r = min_r
            elif r > max_r:
                r = max_r
            u0 = int(np.ceil(u - r))
            u1 = int(np.floor(u + r))
            v0 = int(np.ceil(v - r))
            v1 = int(np.floor(v + r))
            if u1 < 0 or v1 < 0 or u0 >= W or v0 >= H:
                continue
            n_in += 1
            if u0 < 0:
                u0 = 0
            if v0 < 0:
                v0 = 0
            if u1 >= W:
                u1 = W - 1
            if v1 >= H:
                v1 = H - 1
            if v0 < box[0]:
                box[0] = v0
            if v1 > box[1]:
                box[1] = v1
            if u0 < box[2]:
                box[2] = u0
            if u1 > box[3]:
                box[3] = u1
            # depth sprite: the fragment depth grows by the splat's world radius towards its rim, so on one
            # surface the point whose centre is nearest a pixel wins it (no bleeding across facet borders);
            # depths in float32, the z-buffer's own precision
            k = np.float32(Z / (fx * r))
            z32 = np.float32(Z)
            du0 = np.float32(u0 - u)
            dv = np.float32(v0 - v)
            ii = np.int32(i)
            if narrow is not None:
                for vv in range(v0, v1 + 1):
                    base = z32 + dv * dv * k
                    dv += one
                    zrow = zbuf[vv]
                    irow = ibuf[vv]
                    du = du0
                    for uu in range(u0, u1 + 1):
                        zf = base + du * du * k
                        du += one
                        if zf < zrow[uu]:
                            zrow[uu] = zf
                            irow[uu] = ii
                continue
            for vv in range(v0, v1 + 1):
                base = z32 + dv * dv * k
                dv += one
                zrow = zbuf[vv]
                irow = ibuf[vv]
                # BLOCK pixels at a time, branch-free (lanes past u1 write back what they read, into the row's
                # padding at the right edge): a fixed count LLVM vectorises, ~30 % faster than a loop over the
                # row's ~8 pixels with a conditional store
                ub = u0
                while ub <= u1:
                    nb = u1 - ub + 1
                    d0 = du0 + np.float32(ub - u0)
                    for q in range(BLOCK):
                        du = d0 + np.float32(q)
                        zf = base + du * du * k
                        zr = zrow[ub + q]
                        w = (zf < zr) and (q < nb)
                        zrow[ub + q] = zf if w else zr
                        irow[ub + q] = ii if w else irow[ub + q]
                    ub += BLOCK
    return n_in


@numba.njit(inline="always", nogil=True)
def _point(irow, u, keep):  # type: ignore[no-untyped-def]  # pragma: no cover - numba
    """(the point index ``irow[u]``, its blend factor ``keep[i]`` = 256 - a; 256, nothing to draw, for no point)."""
    i = irow[u]
    return i, (np.int32(keep[i]) if i >= 0 else np.int32(256))


@numba.njit(inline="always", nogil=True)
def _mix(row, u, ch, b, p):  # type: ignore[no-untyped-def]  # pragma: no cover - numba
    """row[u, ch] = (b row[u, ch] + p) >> 8: the integer blend of one channel (:func:`blend_tables`)."""
    row[u, ch] = np.uint8((b * np.int32(row[u, ch]) + p) >> 8)


@numba.njit(cache=True, nogil=True)
def _blend_kernel(out, ibuf, pre, keep, rows, cols, v0, v1, u0, u1):  # type: ignore[no-untyped-def]  # pragma: no cover
    """out[v, u] = (keep[i] out + pre[i]) >> 8 for v0 <= v < v1, u0 <= u < u1 where i = ibuf[rows[v], cols[u]] >= 0
    and keep[i] < 256 (:func:`blend_tables`: keep = 256 - a, pre = a rgb + 128); returns the pixels drawn.
    ``rows`` / ``cols`` map output pixels to ``ibuf`` pixels."""
    n = 0
    for v in range(v0, v1):
        irow = ibuf[rows[v]]
        orow = out[v]
        for u in range(u0, u1):
            i, b = _point(irow, cols[u], keep)
            if b >= 256:
                continue
            n += 1
            for ch in range(3):
                _mix(orow, u, ch, b, np.int32(pre[i, ch]))
    return n


@numba.njit(cache=True, nogil=True)
def _blend_direct_kernel(out, ibuf, pre, keep, v0, v1, u0, u1):  # type: ignore[no-untyped-def]  # pragma: no cover
    """:func:`_blend_kernel` where ``ibuf`` has ``out``'s size (the index maps are the identity)."""
    n = 0
    for v in range(v0, v1):
        irow = ibuf[v]
        orow = out[v]
        for u in range(u0, u1):
            i, b = _point(irow, u, keep)
            if b >= 256:
                continue
            n += 1
            for ch in range(3):
                _mix(orow, u, ch, b, np.int32(pre[i, ch]))
    return n


@numba.njit(cache=True, nogil=True)
def _blend_double_kernel(out, ibuf, pre, keep, r0, r1, c0, c1):  # type: ignore[no-untyped-def]  # pragma: no cover
    """:func:`_blend_kernel` where ``out`` is twice ``ibuf``'s size (output pixel (v, u) samples raster pixel
    (v // 2, u // 2)), for raster rows r0 <= r < r1 and columns c0 <= c < c1: each raster pixel's tables are read
    once for its 2 x 2 output pixels."""
    n = 0
    for r in range(r0, r1):
        irow = ibuf[r]
        top, bottom = out[2 * r], out[2 * r + 1]
        for c in range(c0, c1):
            i, b = _point(irow, c, keep)
            if b >= 256:
                continue
            n += 4
            u = 2 * c
            for ch in range(3):
                p = np.int32(pre[i, ch])
                _mix(top, u, ch, b, p)
                _mix(top, u + 1, ch, b, p)
                _mix(bottom, u, ch, b, p)
                _mix(bottom, u + 1, ch, b, p)
    return n


def upsample_map(n_out: int, n_in: int) -> I64:
    """Nearest-neighbour index map from ``n_out`` output pixels to ``n_in`` raster pixels along one axis:
    output pixel ``k`` takes the raster pixel whose area contains its centre, ``floor((k + 0.5) n_in / n_out)``
    (the pixel-centre convention of :meth:`rock_geometry.camera.PinholeCamera.scaled`)."""
    k: I64 = np.floor((np.arange(n_out) + 0.5) * (n_in / n_out)).astype(np.int64)
    return np.asarray(np.clip(k, 0, n_in - 1), dtype=np.int64)


def visible_chunks(
    index: ChunkIndex,
    T_camera_slope: NDArray[np.float64],
    bounds: NDArray[np.float64],
    near: float,
    far: float,
) -> tuple[I64, NDArray[np.float64]]:
    """Chunk ids whose bounding box meets the frustum ``bounds`` = (xmin, xmax, ymin, ymax) normalised [-],
    and the depth [m] of each one's nearest box corner (at least ``near``)."""
    out = np.empty(index.n_chunks, np.int64)
    zmin = np.empty(index.n_chunks, np.float64)
    m = _visible_chunks(
        index.lo,
        index.hi,
        np.ascontiguousarray(T_camera_slope[:3, :3]),
        np.ascontiguousarray(T_camera_slope[:3, 3]),
        bounds,
        float(near),
        float(far),
        out,
        zmin,
    )
    return out[:m], zmin[:m]


def raster(height: int, width: int, dtype: type[np.generic] | np.dtype[Any], fill: float) -> NDArray[Any]:
    """A ``(height, width)`` raster for :func:`splat`, filled with ``fill``: the left part of rows padded by
    :data:`BLOCK` pixels (the kernel's branch-free blocks run past a splat's last pixel)."""
    return np.full((int(height), int(width) + BLOCK), fill, dtype)[:, : int(width)]


def _padded(a: NDArray[Any]) -> NDArray[Any] | None:
    """The padded array ``a`` is the left part of (:func:`raster`), or None."""
    b = a.base
    if (
        isinstance(b, np.ndarray)
        and b.ndim == 2
        and b.flags.c_contiguous
        and b.dtype == a.dtype
        and b.shape[0] == a.shape[0]
        and b.shape[1] >= a.shape[1] + BLOCK - 1
        and a.strides == b.strides
        and a.ctypes.data == b.ctypes.data
    ):
        return b
    return None


@numba.njit(cache=True, nogil=True)
def _occluder_floor(zbuf, occ, shift, rel, off, W):  # type: ignore[no-untyped-def]  # pragma: no cover - numba
    """zbuf[v, u] = occ[v >> shift, u >> shift] (1 + rel) + off for u < W (inf stays inf)."""
    scale = np.float32(1.0 + rel)
    off32 = np.float32(off)
    for v in range(zbuf.shape[0]):
        orow = occ[v >> shift]
        zrow = zbuf[v]
        for u in range(W):
            zrow[u] = orow[u >> shift] * scale + off32


def splat(
    index: ChunkIndex,
    vis: tuple[I64, NDArray[np.float64]] | I64,
    T_camera_slope: NDArray[np.float64],
    K: NDArray[np.float64],
    D: NDArray[np.float64],
    bounds: NDArray[np.float64],
    near: float,
    far: float,
    size_m: float,
    size_factor: float,
    min_px: float,
    max_px: float,
    zbuf: F32,
    ibuf: NDArray[np.int32],
    occluder: F32 | None = None,
    occ_rel: float = 0.0,
    occ_abs: float = 0.0,
    lod_px: float = 0.0,
    box: I64 | None = None,
) -> int:
    """Splat the points of chunks ``vis`` into ``zbuf`` (sprite z-depth [m], inf = empty) and ``ibuf`` (sorted index).

    ``size_m``: splat diameter on the surface [m], or 0: ``size_factor`` x the chunk's point spacing
    (``index.spacing``, :func:`chunk_spacing`); ``min_px`` / ``max_px`` clamp the diameter [px].
    ``vis``: the output of :func:`visible_chunks` (or bare chunk ids: no level of detail).  ``lod_px`` > 0: a
    chunk whose point spacing [m] projects to less than ``lod_px / sqrt(2)`` pixels at its nearest corner
    draws only the share ``(spacing_px / lod_px)^2`` of its points (a random subset ~``lod_px``
    apart), with splats at least ``2.5 lod_px`` wide.  ``box``: an int64 array (v0, v1, u0, u1), grown in place
    to hold every raster pixel a fragment was tested on (inclusive; start it at (H, -1, W, -1)), e.g. for
    :func:`blend`.  Returns the number of points that fell into the image.

    ``occluder``: None, or the z-depth [m] of nearer rock (inf = none) on this raster or on one half as wide and
    high (``(H + 1) // 2, (W + 1) // 2``, :func:`occluder_shift`; sampled at ``(v // 2, u // 2)``).  Then
    ``zbuf`` is first *replaced* by the occluder's floor ``occ (1 + occ_rel) + occ_abs``, so a fragment is drawn
    where its sprite depth is nearer than the occluding rock with its slack; pixels without a fragment keep
    that floor (``ibuf`` untouched there).  ``zbuf`` / ``ibuf`` from :func:`raster` are used in place; other
    arrays go through a padded copy.
    """
    H, W = zbuf.shape
    if box is None:
        box = np.array([H, -1, W, -1], np.int64)
    pz, pi = _padded(zbuf), _padded(ibuf)
    copy = pz is None or pi is None or ibuf.dtype != np.int32
    if pz is None or pi is None or copy:
        zb: F32 = np.full((H, W + BLOCK), np.inf, np.float32)
        ib: NDArray[np.int32] = np.full((H, W + BLOCK), -1, np.int32)
        zb[:, :W] = zbuf
        ib[:, :W] = ibuf
    else:
        zb, ib = pz, pi
    if occluder is not None:
        shift = occluder_shift((H, W), occluder.shape)
        po = _padded(occluder)  # a raster() view: its padded base, no copy
        occ = po if po is not None else np.ascontiguousarray(occluder, dtype=np.float32)
        _occluder_floor(zb, occ, shift, float(occ_rel), float(occ_abs), W)
    spacing = index.spacing if index.spacing is not None else chunk_spacing(index)
    if isinstance(vis, tuple):
        ids, zmin = vis
    else:
        ids, zmin, lod_px = np.asarray(vis, np.int64), np.full(len(vis), near, np.float64), 0.0
    R, t = np.ascontiguousarray(T_camera_slope[:3, :3]), np.ascontiguousarray(T_camera_slope[:3, 3])
    args = (float(near), float(far), float(size_m), float(size_factor), 0.5 * float(min_px), 0.5 * float(max_px))
    narrow = np.zeros(len(ids), np.bool_)
    _narrow_chunks(
        index.start, index.end, ids, zmin, spacing, float(lod_px), K, args[2], args[3], args[4], args[5], narrow
    )
    n_in = 0
    for part, flag in ((~narrow, None), (narrow, 1)):  # both, even empty: the warm-up compiles both variants
        n_in += int(
            _splat_kernel(
                index.points,
                index.start,
                index.end,
                ids[part],
                zmin[part],
                spacing,
                float(lod_px),
                R,
                t,
                K,
                D,
                bounds,
                *args,
                zb,
                ib,
                W,
                box,
                flag,
            )
        )
    if copy:
        zbuf[...] = zb[:, :W]
        ibuf[...] = ib[:, :W]
    return n_in


def occluder_shift(raster: tuple[int, ...], occluder: tuple[int, ...]) -> int:
    """0 when an occluder depth raster of shape ``occluder`` has the splat raster's shape ``raster``, 1 when it
    is half as wide and high (``(H + 1) // 2, (W + 1) // 2``); anything else raises :class:`OverlayError`."""
    H, W = raster[0], raster[1]
    if tuple(occluder) == (H, W):
        return 0
    if tuple(occluder) == ((H + 1) // 2, (W + 1) // 2):
        return 1
    raise OverlayError(f"occluder depth is {tuple(occluder)}, the raster {(H, W)}: use its size or half of it")


def blend_weights(weight: NDArray[np.uint8], alpha: float) -> NDArray[np.uint16]:
    """Per-point blend factors 0..256 = round(alpha * weight / 255 * 256) for :func:`blend`."""
    return np.round(weight.astype(np.float32) * (float(alpha) * 256.0 / 255.0)).astype(np.uint16)


def blend_tables(rgb: NDArray[np.uint8], a256: NDArray[np.uint16]) -> tuple[NDArray[np.uint16], NDArray[np.uint16]]:
    """Per-point tables of :func:`blend`: ``pre`` (N, 3) = a256 * rgb + 128 and ``keep`` (N,) = 256 - a256 (the
    integer blend ``((256 - a) out + a rgb + 128) >> 8`` with the point's half precomputed)."""
    a = a256.astype(np.uint32)
    pre = (a[:, None] * rgb.astype(np.uint32) + 128).astype(np.uint16)
    return np.ascontiguousarray(pre), (256 - a).astype(np.uint16)


def blend(
    out: NDArray[np.uint8],
    ibuf: NDArray[np.int32],
    rgb: NDArray[np.uint8],
    a256: NDArray[np.uint16],
    rows: I64 | None = None,
    cols: I64 | None = None,
    box: I64 | None = None,
    tables: tuple[NDArray[np.uint16], NDArray[np.uint16]] | None = None,
) -> int:
    """Alpha-blend point colours ``rgb`` (N, 3) with per-point factors ``a256`` (:func:`blend_weights`) into
    ``out`` (H, W, 3) where ``ibuf`` >= 0, in place: ``((256 - a) out + a rgb + 128) >> 8``; returns the number
    of pixels changed.

    ``ibuf`` may be a smaller raster than ``out``: ``rows`` (H,) / ``cols`` (W,) give the ``ibuf`` row /
    column of every output row / column (:func:`upsample_map`); None = the same size.  ``box`` (v0, v1, u0, u1):
    the ``ibuf`` pixels that may hold a point (inclusive, :func:`splat`'s); only the output pixels that map into
    it are visited (None: all).  ``tables``: :func:`blend_tables` of ``rgb`` / ``a256`` if already computed."""
    H, W = out.shape[:2]
    rows = np.arange(H, dtype=np.int64) if rows is None else np.ascontiguousarray(rows, dtype=np.int64)
    cols = np.arange(W, dtype=np.int64) if cols is None else np.ascontiguousarray(cols, dtype=np.int64)
    fits = rows.shape == (H,) and cols.shape == (W,)
    if not fits or rows.max(initial=0) >= ibuf.shape[0] or cols.max(initial=0) >= ibuf.shape[1]:
        raise OverlayError(
            f"blend: index maps {rows.shape} / {cols.shape} do not fit output {out.shape[:2]} and raster {ibuf.shape}"
        )
    if box is None:
        v0, v1, u0, u1 = 0, H, 0, W
    else:  # the maps are non-decreasing: the output rows / columns that sample the box form one range each
        v0 = int(np.searchsorted(rows, box[0], side="left"))
        v1 = int(np.searchsorted(rows, box[1], side="right"))
        u0 = int(np.searchsorted(cols, box[2], side="left"))
        u1 = int(np.searchsorted(cols, box[3], side="right"))
        if v1 <= v0 or u1 <= u0:
            return 0
    pre, keep = tables if tables is not None else blend_tables(rgb, a256)
    identity = ibuf.shape == (H, W) and bool(np.all(rows == np.arange(H)) and np.all(cols == np.arange(W)))
    if identity:  # the raster is the image: no index maps to read
        return int(_blend_direct_kernel(out, ibuf, pre, keep, v0, v1, u0, u1))
    rh, rw = ibuf.shape[:2]
    double = (2 * rh, 2 * rw) == (H, W) and bool(
        np.all(rows == np.arange(H) // 2) and np.all(cols == np.arange(W) // 2)
    )
    if double:  # the image is twice the raster (1280x720 on 640x360, a halved raster): 2 x 2 output blocks
        # the output ranges above are whole 2 x 2 blocks: v0 = 2 r0, v1 = 2 r1 (the same for the columns)
        return int(_blend_double_kernel(out, ibuf, pre, keep, v0 // 2, v1 // 2, u0 // 2, u1 // 2))
    return int(_blend_kernel(out, ibuf, pre, keep, rows, cols, v0, v1, u0, u1))
