"""Type stub of the C extension built from ``_splat.c`` (the overlay renderer's kernels; see that file).

Every array is C-contiguous with the dtype named (checked by the wrappers in ``splat.py``, the sizes again in C);
the kernels write only the arrays named ``out`` / ``zbuf`` / ``ibuf`` / ``box`` / ``zmin``.
"""

from typing import Any

from numpy.typing import NDArray

Array = NDArray[Any]

def fifth_nearest(P: Array, N: int, start: Array, end: Array, C: int, out: Array, samples: int, S: int) -> None:
    """P (N, 3) float32, start / end (C,) int64, out (C, S) float64."""

def near_any(
    keys: Array, B: Array, M: int, P: Array, cells: Array, N: int, h: float, ny: int, nz: int, out: Array
) -> None:
    """keys (M,) int64 sorted, B (M, 3) float64, P (N, 3) float64, cells (N, 3) int64, out (N,) uint8."""

def visible_chunks(
    lo: Array, hi: Array, C: int, R: Array, t: Array, bounds: Array, near: float, far: float, out: Array, zmin: Array
) -> int:
    """lo / hi (C, 3) float64, R (3, 3), t (3,), bounds (4,) float64; out (C,) int64, zmin (C,) float64."""

def narrow_chunks(
    start: Array,
    end: Array,
    C: int,
    vis: Array,
    nv: int,
    zmin: Array,
    spacing: Array,
    lod_px: float,
    fx: float,
    size_m: float,
    size_factor: float,
    min_r: float,
    max_r: float,
    out: Array,
) -> None:
    """vis (nv,) int64, zmin (nv,) float64, spacing (C,) float64, out (nv,) uint8."""

def splat(
    P: Array,
    N: int,
    start: Array,
    end: Array,
    C: int,
    vis: Array,
    nv: int,
    zmin: Array,
    spacing: Array,
    lod_px: float,
    R: Array,
    t: Array,
    K: Array,
    D: Array,
    bounds: Array,
    near: float,
    far: float,
    size_m: float,
    size_factor: float,
    min_r: float,
    max_r: float,
    zbuf: Array,
    ibuf: Array,
    H: int,
    Wp: int,
    W: int,
    box: Array,
    narrow: bool,
) -> int:
    """zbuf (H, Wp) float32 / ibuf (H, Wp) int32 with Wp >= W + BLOCK - 1; box (4,) int64; returns points in view."""

def occluder_floor(
    zbuf: Array, H: int, Wp: int, occ: Array, Ho: int, Wo: int, shift: int, rel: float, off: float, W: int
) -> None:
    """zbuf (H, Wp) float32, occ (Ho, Wo) float32."""

def blend(
    out: Array,
    H: int,
    W: int,
    ibuf: Array,
    ih: int,
    iw: int,
    istride: int,
    pre: Array,
    keep: Array,
    n_points: int,
    rows: Array,
    cols: Array,
    v0: int,
    v1: int,
    u0: int,
    u1: int,
) -> int:
    """out (H, W, 3) uint8, ibuf int32 rows of istride, pre (n, 3) / keep (n,) uint16, rows (H,) / cols (W,) int64."""

def blend_direct(
    out: Array,
    H: int,
    W: int,
    ibuf: Array,
    istride: int,
    pre: Array,
    keep: Array,
    n_points: int,
    v0: int,
    v1: int,
    u0: int,
    u1: int,
) -> int:
    """:func:`blend` where the raster is the image (H x W, rows of istride)."""

def blend_double(
    out: Array,
    ibuf: Array,
    ih: int,
    iw: int,
    istride: int,
    pre: Array,
    keep: Array,
    n_points: int,
    r0: int,
    r1: int,
    c0: int,
    c1: int,
) -> int:
    """:func:`blend` where the image is (2 ih, 2 iw); r0..r1 / c0..c1 are raster rows / columns."""

def project(
    P: Array, N: int, single: bool, R: Array, t: Array, K: Array, D: Array, min_depth: float, out: Array
) -> None:
    """P (N, 3) float32 (single) or float64, out (N, 2) float64."""
