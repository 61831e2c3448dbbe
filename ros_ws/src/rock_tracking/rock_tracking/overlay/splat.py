"""Chunked spatial index, frustum culling and z-buffer splatting (C kernels, one core).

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

The loops are C (``_splat.c``, the extension ``rock_tracking.overlay._splat``; issue 28 §2: the renderer
process loads no numba / LLVM): the wrappers here check the arrays' dtypes, shapes and layout and pass them
through the buffer protocol; the kernels run without the GIL.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from rock_geometry.native import load
from rock_tracking.overlay.config import OverlayError

if TYPE_CHECKING:
    from rock_geometry.camera import PinholeCamera
    from rock_tracking.overlay import _splat as _C  # its stub, _splat.pyi
else:
    _C = load("rock_tracking.overlay._splat")  # the C extension, or an error naming the build command

F32 = NDArray[np.float32]
I64 = NDArray[np.int64]

#: pixels of a splat row rasterised at once (``_splat.c``, ``splat_row_blocks``; ``BLOCK`` there too): most rows
#: are 7-9 pixels wide
BLOCK = 16
#: chunks whose splats are all narrower than this [px] (small splats, level of detail) are rasterised one pixel at
#: a time: a 16-pixel block would be mostly idle lanes (-13 % on 5 M points; ``NARROW`` in ``_splat.c``)
NARROW = 5.0


def _c_in(a: Any, dtype: type[np.generic], shape: tuple[int | None, ...], name: str) -> NDArray[Any]:
    """``a`` as a C-contiguous array of ``dtype`` (a copy only where it is not one) of ``shape`` (None: any
    length), for a kernel to read; :class:`OverlayError` naming ``name`` when the shape does not fit."""
    arr = np.ascontiguousarray(a, dtype=dtype)
    if arr.ndim != len(shape) or any(n is not None and n != m for n, m in zip(shape, arr.shape, strict=True)):
        want = "(" + ", ".join("N" if n is None else str(n) for n in shape) + ")"
        raise OverlayError(f"{name}: needs shape {want}, got {arr.shape}")
    return arr


def _c_out(a: Any, dtype: type[np.generic], shape: tuple[int | None, ...], name: str) -> NDArray[Any]:
    """``a`` itself, for a kernel to write in place: :class:`OverlayError` naming ``name`` unless it is a
    writable, C-contiguous array of ``dtype`` and ``shape``."""
    want = f"{name}: needs a writable C-contiguous {np.dtype(dtype)} array of shape {shape}"
    if not isinstance(a, np.ndarray):
        raise OverlayError(f"{want}, got {type(a).__name__}")
    fits = a.ndim == len(shape) and all(n is None or n == m for n, m in zip(shape, a.shape, strict=True))
    if not (fits and a.dtype == dtype and a.flags.c_contiguous and a.flags.writeable):
        layout = "C-contiguous" if a.flags.c_contiguous else "strided"
        raise OverlayError(f"{want}, got {a.dtype} {a.shape} ({layout}{'' if a.flags.writeable else ', read-only'})")
    return a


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


def chunk_spacing(index: ChunkIndex, samples: int = 24) -> NDArray[np.float64]:
    """Typical point spacing [m] of every chunk: the median distance to the 4th nearest neighbour of up to
    ``samples`` of its points (a random subset: chunks are shuffled).

    On a grid the 4th neighbour is one grid step away; the nearest one would underestimate a jittered
    grid by ~30 % and leave gaps between splats.  Per chunk, so clouds of varying density (SfM) get
    splats and a level of detail that fit them locally.  The neighbours are searched within the chunk (a
    brute force in C over its ~2000 points, the distances a KD-tree of the chunk gives, without loading
    scipy in the live renderer): a sample's neighbours are exact when they lie closer than the walls of its
    grid cell, so only such samples count (all of them if none qualifies, an overestimate).  Chunks with
    fewer than 5 points take the median of the others.  Also stored as ``index.spacing``.
    """
    C = index.n_chunks
    med = np.full(C, np.nan)
    S = max(int(samples), 1)
    fifth = np.full((C, S), np.nan)
    P = _c_in(index.points, np.float32, (None, 3), "chunk_spacing: index.points")
    start = _c_in(index.start, np.int64, (C,), "chunk_spacing: index.start")
    end = _c_in(index.end, np.int64, (C,), "chunk_spacing: index.end")
    # out[c, j]: the distance from the j-th point of chunk c to its 5th nearest point of the chunk (itself the
    # first), brute force in float64; NaN where the chunk has fewer than 5 points or j points
    _C.fifth_nearest(P, len(P), start, end, C, fifth, int(samples), S)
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


def first_per_voxel(xyz: NDArray[np.floating], h: float) -> NDArray[np.int64]:
    """Sorted indices of the first of ``xyz`` (N, 3) [m] in every occupied voxel of edge ``h`` [m] (the grid's
    corner at the points' minimum): ``np.unique(keys, return_index=True)`` of the voxel keys, built one axis at
    a time so that the transient memory is a few (N,) arrays, not (N, 3) int64 ones (the renderer's merged
    occluder thins ~0.5 M points at start-up; every byte of that peak is resident in the node)."""
    n = len(xyz)
    if n == 0:
        return np.zeros(0, np.int64)
    lo = xyz.min(axis=0)
    key = np.zeros(n, np.int64)
    for c in range(3):
        cell = np.floor((xyz[:, c] - lo[c]) / h).astype(np.int64)
        key *= int(cell.max()) + 1
        key += cell
        del cell
    order = np.argsort(key, kind="stable")
    ks = key[order]
    del key
    first = np.ones(n, np.bool_)
    np.not_equal(ks[1:], ks[:-1], out=first[1:])
    return np.sort(order[first])


#: points of ``near_any``'s query side converted and looked up per block (bounds its transient memory)
NEAR_ANY_BLOCK = 1 << 16


def near_any(points: NDArray[np.floating], others: NDArray[np.floating], h: float) -> NDArray[np.bool_]:
    """For each of ``points`` (N, 3): whether a point of ``others`` (M, 3) lies closer than ``h`` [m] (the test of
    ``cKDTree(others).query(points, distance_upper_bound=h)`` giving a finite distance; a hash grid of cell
    ``h`` in C, no scipy).  ``points`` are converted and looked up :data:`NEAR_ANY_BLOCK` at a time."""
    Q = np.asarray(points)
    if Q.ndim != 2 or Q.shape[1] != 3:
        raise OverlayError(f"near_any: points: needs shape (N, 3), got {Q.shape}")
    B = _c_in(others, np.float64, (None, 3), "near_any: others")
    out = np.zeros(len(Q), np.bool_)
    if len(Q) == 0 or len(B) == 0 or not h > 0:
        return out
    # min / max are exact in any float type, and floor((x - origin) / h) grows with x: the points' extreme
    # cells are those of their extremes
    origin = np.minimum(Q.min(axis=0).astype(np.float64), B.min(axis=0)) - h
    cb = np.floor((B - origin) / h).astype(np.int64)
    cp_max = np.floor((Q.max(axis=0).astype(np.float64) - origin) / h).astype(np.int64)
    dims = np.maximum(cb.max(axis=0), cp_max) + 3  # one empty cell beyond the last on each side
    keys = (cb[:, 0] * dims[1] + cb[:, 1]) * dims[2] + cb[:, 2]
    order = np.argsort(keys, kind="stable")
    # per point: a point of B closer than h in the 3 x 3 cells around its own in x and y, 3 in z
    # (the sorted keys' runs base - 1 .. base + 1), squared distances in float64
    Bs = np.ascontiguousarray(B[order])
    ks = keys[order]
    del cb, keys, order
    hit = out.view(np.uint8)
    for i in range(0, len(Q), NEAR_ANY_BLOCK):
        P = _c_in(Q[i : i + NEAR_ANY_BLOCK], np.float64, (None, 3), "near_any: points")
        cp = np.ascontiguousarray(np.floor((P - origin) / h).astype(np.int64))
        _C.near_any(ks, Bs, len(Bs), P, cp, len(P), float(h), int(dims[1]), int(dims[2]), hit[i : i + len(P)])
    return out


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
    C = index.n_chunks
    out = np.empty(C, np.int64)
    zmin = np.empty(C, np.float64)
    T = _c_in(T_camera_slope, np.float64, (4, 4), "visible_chunks: T_camera_slope")
    # a chunk is culled when all 8 corners of its box lie outside one of the 6 planes (near, far, the 4 sides)
    m = _C.visible_chunks(
        _c_in(index.lo, np.float64, (C, 3), "visible_chunks: index.lo"),
        _c_in(index.hi, np.float64, (C, 3), "visible_chunks: index.hi"),
        C,
        np.ascontiguousarray(T[:3, :3]),
        np.ascontiguousarray(T[:3, 3]),
        _c_in(bounds, np.float64, (4,), "visible_chunks: bounds"),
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
    box = _c_out(box, np.int64, (4,), "splat: box")
    pz, pi = _padded(zbuf), _padded(ibuf)
    copy = pz is None or pi is None or zbuf.dtype != np.float32 or ibuf.dtype != np.int32
    if pz is None or pi is None or copy:
        zb: F32 = np.full((H, W + BLOCK), np.inf, np.float32)
        ib: NDArray[np.int32] = np.full((H, W + BLOCK), -1, np.int32)
        zb[:, :W] = zbuf
        ib[:, :W] = ibuf
    else:
        zb, ib = pz, pi
    zb = _c_out(zb, np.float32, (H, None), "splat: zbuf")
    ib = _c_out(ib, np.int32, zb.shape, "splat: ibuf")
    if occluder is not None:
        shift = occluder_shift((H, W), occluder.shape)
        po = _padded(occluder)  # a raster() view: its padded base, no copy
        occ = po if po is not None and po.dtype == np.float32 else _c_in(occluder, np.float32, (None, None), "occluder")
        # zbuf[v, u] = occ[v >> shift, u >> shift] (1 + rel) + off for u < W, in float32 (inf stays inf)
        _C.occluder_floor(zb, H, zb.shape[1], occ, occ.shape[0], occ.shape[1], shift, float(occ_rel), float(occ_abs), W)
    spacing = index.spacing if index.spacing is not None else chunk_spacing(index)
    if isinstance(vis, tuple):
        ids, zmin = vis
    else:
        ids, zmin, lod_px = np.asarray(vis, np.int64), np.full(len(vis), near, np.float64), 0.0
    C = index.n_chunks
    P = _c_in(index.points, np.float32, (None, 3), "splat: index.points")
    start = _c_in(index.start, np.int64, (C,), "splat: index.start")
    end = _c_in(index.end, np.int64, (C,), "splat: index.end")
    spacing = _c_in(spacing, np.float64, (C,), "splat: index.spacing")
    ids = _c_in(ids, np.int64, (None,), "splat: chunk ids")
    zmin = _c_in(zmin, np.float64, ids.shape, "splat: chunk depths")
    T = _c_in(T_camera_slope, np.float64, (4, 4), "splat: T_camera_slope")
    R, t = np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3])
    K = _c_in(K, np.float64, (3, 3), "splat: K")
    D = _c_in(D, np.float64, (5,), "splat: D")
    bounds = _c_in(bounds, np.float64, (4,), "splat: bounds")
    lod = float(lod_px)
    size = (float(size_m), float(size_factor), 0.5 * float(min_px), 0.5 * float(max_px))
    # per chunk: its widest splat (at its nearest corner) narrower than NARROW px, rasterised one pixel at a time
    narrow = np.zeros(len(ids), np.bool_)
    _C.narrow_chunks(start, end, C, ids, len(ids), zmin, spacing, lod, float(K[0, 0]), *size, narrow.view(np.uint8))
    n_in = 0
    for part, flag in ((~narrow, False), (narrow, True)):
        if not part.any():
            continue
        sel, zsel = np.ascontiguousarray(ids[part]), np.ascontiguousarray(zmin[part])
        n_in += int(
            _C.splat(
                P, len(P), start, end, C, sel, len(sel), zsel, spacing, lod, R, t, K, D, bounds,
                float(near), float(far), *size, zb, ib, H, zb.shape[1], W, box, flag,
            )
        )  # fmt: skip
    if copy:
        zbuf[...] = zb[:, :W]
        ibuf[...] = ib[:, :W]
    return n_in


def project_points(
    camera: PinholeCamera, points: NDArray[np.floating], T_camera_world: NDArray[np.float64] | None = None
) -> NDArray[np.float64]:
    """Pixels ``(N, 2)`` of ``points`` (N, 3) float32 / float64 (world frame, or the camera's when
    ``T_camera_world`` is None), NaN where Z <= ``camera.min_depth``: the values of
    :meth:`~rock_geometry.camera.PinholeCamera.project_world` (its plumb_bob arithmetic, operation for operation)
    from the C kernels, so the renderer never runs the camera's numba kernels (it projects thousands of probe and
    edge points per frame, where the camera model would load numba)."""
    P = np.asarray(points)
    P = _c_in(P, np.float32 if P.dtype == np.float32 else np.float64, (None, 3), "project_points: points")
    T = np.eye(4) if T_camera_world is None else _c_in(T_camera_world, np.float64, (4, 4), "project_points: T")
    if not np.all(np.isfinite(T)):
        raise OverlayError(f"project_points: T_camera_world must be finite:\n{T}")
    out = np.empty((len(P), 2))
    K = _c_in(camera.K, np.float64, (3, 3), "project_points: K")
    D = _c_in(camera.D, np.float64, (5,), "project_points: D")
    R, t = np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3])
    _C.project(P, len(P), P.dtype == np.float32, R, t, K, D, float(camera.min_depth), out)
    return out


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
    keep = _c_in(keep, np.uint16, (None,), "blend: keep")
    pre = _c_in(pre, np.uint16, (len(keep), 3), "blend: pre")
    out = _c_out(out, np.uint8, (H, W, 3), "blend: out")
    rh, rw = ibuf.shape[:2]
    # the kernels read the raster's rows in place: a raster() view through its padded base (row stride), else
    # a C-contiguous int32 array (a copy only where it is not one)
    base = _padded(ibuf) if ibuf.dtype == np.int32 else None
    ib = base if base is not None else _c_in(ibuf, np.int32, (rh, rw), "blend: ibuf")
    stride = ib.shape[1]
    # out[v, u] = (keep[i] out[v, u] + pre[i]) >> 8 where i >= 0 is the raster's point at (v, u), keep[i] < 256
    identity = ibuf.shape == (H, W) and bool(np.all(rows == np.arange(H)) and np.all(cols == np.arange(W)))
    if identity:  # the raster is the image: no index maps to read
        return int(_C.blend_direct(out, H, W, ib, stride, pre, keep, len(keep), v0, v1, u0, u1))
    double = (2 * rh, 2 * rw) == (H, W) and bool(
        np.all(rows == np.arange(H) // 2) and np.all(cols == np.arange(W) // 2)
    )
    if double:  # the image is twice the raster (1280x720 on 640x360, a halved raster): 2 x 2 output blocks
        # the output ranges above are whole 2 x 2 blocks: v0 = 2 r0, v1 = 2 r1 (the same for the columns);
        # each raster pixel's tables are read once for its 2 x 2 output pixels
        return int(_C.blend_double(out, ib, rh, rw, stride, pre, keep, len(keep), v0 // 2, v1 // 2, u0 // 2, u1 // 2))
    return int(_C.blend(out, H, W, ib, rh, rw, stride, pre, keep, len(keep), rows, cols, v0, v1, u0, u1))
