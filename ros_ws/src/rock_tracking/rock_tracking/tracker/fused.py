"""Compiled tracking stage: sites, moving-edge search and robust fit per pyramid level, no per-site Python.

One stage of the coarse-to-fine loop (:meth:`EdgeTracker._measure`) is three numba calls on
preallocated buffers (:class:`StageBuffers`):

- :func:`sample_sites_nb`: back-face culling, frustum clipping, site sampling and the image /
  field / occlusion tests of :func:`.projection.sample_sites`, with occlusion read from an
  :class:`OcclusionCache`;
- :func:`search_edges_nb`: the 1-D oriented-gradient search of :func:`.moving_edges.search_edges`
  (the 3x3 Sobel derivatives taken only where it samples, interpolated exactly instead of
  ``cv2.remap``'s 1/32 px fixed point of whole-image Sobel passes);
- :func:`fit_stage_nb`: the IRLS of :func:`.robust.fit_pose` (the same ``_irls_nb``), its
  covariance, the pixel trust region and the inlier / outlier classification.

The fit is a separate kernel so that a frame without matched edges never reaches (nor compiles)
the robust solve.  The tests check each kernel against the NumPy / OpenCV path on the same inputs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numba
import numpy as np
from numpy.typing import NDArray

from rock_tracking.tracker.moving_edges import SiteState
from rock_tracking.tracker.projection import OcclusionTester, TrackerModel
from rock_tracking.tracker.robust import _irls_nb, _line_residuals_nb, _tukey_nb

F64 = NDArray[np.float64]

OK = np.int8(SiteState.OK)
NO_CONTRAST = np.int8(SiteState.NO_CONTRAST)
THRESHOLD = np.int8(SiteState.THRESHOLD)
OUTLIER = np.int8(SiteState.OUTLIER)
OCCLUDED = np.int8(SiteState.OCCLUDED)
OUT_OF_IMAGE = np.int8(SiteState.OUT_OF_IMAGE)

#: length of a cell of the occlusion cache along a model edge [m] (each cell holds the depth test of its
#: centre; an edge has 1..:data:`OCCLUSION_MAX_CELLS` cells)
OCCLUSION_CELL_M = 0.04
OCCLUSION_MAX_CELLS = 256
#: an edge's cells are recomputed when the camera centre has moved more than this fraction of its distance
#: to the model since they were computed (occlusion depends on the camera centre only, not on its
#: orientation; at 3 % an occluder 1 m in front of a target 6 m away moves its shadow by about 3 cm)
OCCLUSION_REFRESH_FRACTION = 0.03


class OcclusionCache:
    """Occlusion of fixed points along every model edge as seen from a camera centre, refreshed per edge.

    Edge ``e`` has cells ``start[e]:start[e + 1]`` of ``occ`` (uint8, 1 = the cell centre is behind the
    surface by the :class:`OcclusionTester` ray cast) computed from ``centers[e]`` (NaN: never).  The
    sites kernel reports the visible edges whose centre is stale; :meth:`refresh` recasts just those.
    """

    def __init__(self, model: TrackerModel, tester: OcclusionTester) -> None:
        a, b = model.segments[:, 0], model.segments[:, 1]
        length = np.linalg.norm(b - a, axis=1)
        cells = np.clip(np.ceil(length / OCCLUSION_CELL_M), 1, OCCLUSION_MAX_CELLS).astype(np.int64)
        self.start = np.concatenate([[0], np.cumsum(cells)]).astype(np.int64)
        edge = np.repeat(np.arange(model.n_edges), cells)
        s = (np.arange(int(cells.sum())) - self.start[edge] + 0.5) / cells[edge]
        self.points = a[edge] + s[:, None] * (b - a)[edge]
        self.centroid = model.segments.reshape(-1, 3).mean(axis=0)
        self.tester = tester
        self.occ = np.zeros(int(cells.sum()), np.uint8)
        self.centers = np.full((model.n_edges, 3), np.nan)
        self.stale = np.zeros(model.n_edges, np.uint8)
        self.rays = 0
        self._follow: tuple[OcclusionCache, NDArray[np.intp], NDArray[np.intp]] | None = None

    def refresh(self, camera_center: F64) -> None:
        """Recast the cells of the edges flagged in ``stale`` from ``camera_center`` [m, slope frame]."""
        edges = np.flatnonzero(self.stale)
        if edges.size == 0:
            return
        idx = np.concatenate([np.arange(self.start[e], self.start[e + 1]) for e in edges])
        self.occ[idx] = self.tester.occluded(self.points[idx], camera_center)
        self.centers[edges] = camera_center
        self.stale[:] = 0
        self.rays += int(idx.size)

    def follow(self, other: OcclusionCache, edge_map: NDArray[np.intp]) -> None:
        """Take the cells of ``other``'s edges ``edge_map[e]`` for this cache's edges ``e`` (the same segments:
        the same cells), then :meth:`sync` copies them: the cache starts warm where ``other`` was cast."""
        src = [np.arange(other.start[k], other.start[k + 1]) for k in edge_map]
        idx = np.concatenate(src) if src else np.zeros(0, np.int64)
        if idx.size != self.occ.size:
            raise ValueError(f"occlusion cache: {idx.size} cells in the mapped edges, {self.occ.size} here")
        self._follow = (other, idx, edge_map)
        self.sync()

    def sync(self) -> None:
        """Copy the followed cache's cells and their camera centres (see :meth:`follow`); no-op otherwise."""
        if self._follow is not None:
            other, idx, edge_map = self._follow
            self.occ[:] = other.occ[idx]
            self.centers[:] = other.centers[edge_map]


class StageBuffers:
    """Preallocated per-site arrays for up to ``capacity`` sites (reused by every stage and frame)."""

    def __init__(self, capacity: int, hypotheses: int = 1) -> None:
        n = max(int(capacity), 1)
        self.capacity = n
        self.P = np.zeros((n, 3))
        self.Q = np.zeros((n, 3))
        self.edge = np.zeros(n, np.int64)
        self.uv = np.zeros((n, 2))
        self.normal = np.zeros((n, 2))
        self.state = np.zeros(n, np.int8)
        self.x = np.zeros((n, 2))
        self.offset = np.zeros(n)
        self.strength = np.zeros(n)
        self.flags = np.zeros(n, np.int8)  # per site: 1 = a line pair's midpoint, 2 = sub-pixel at its clamp
        self.cand = np.zeros((n, hypotheses))  # per site: its hypotheses' offsets (acquisition, coarse levels)
        self.ncand = np.zeros(n, np.int64)
        self.work = np.zeros((n, 3, 3))  # fit scratch: gathered P, Q, x of the matched sites
        self.resid = np.zeros(n)
        self.weight = np.zeros(n)


@dataclass
class StageFit:
    """Outcome of :func:`fit_stage`: pose, covariance, iterations, fit flag, last-stage statistics."""

    T_camera_slope: F64
    covariance: F64
    iterations: int
    ok: bool
    n_visible: int
    n_ok: int
    residual_px: float


# --- sites -------------------------------------------------------------------------------------------
@numba.njit(cache=True, nogil=True, inline="always")
def _project1(X, Y, Z, cam, min_depth):  # type: ignore[no-untyped-def]  # pragma: no cover - numba
    """Distorted pixel (u, v) of a camera-frame point; NaN when Z <= min_depth (as PinholeCamera.project)."""
    if not min_depth < Z:
        return np.nan, np.nan
    x = X / Z
    y = Y / Z
    x2, y2, xy = x * x, y * y, x * y
    r2 = x2 + y2
    k1, k2, p1, p2, k3 = cam[5], cam[6], cam[7], cam[8], cam[9]
    rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * rad + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x2)
    yd = y * rad + p1 * (r2 + 2.0 * y2) + 2.0 * p2 * xy
    return cam[0] * xd + cam[1] * yd + cam[2], cam[3] * yd + cam[4]


@numba.njit(cache=True, nogil=True)
def sample_sites_nb(  # type: ignore[no-untyped-def]  # pragma: no cover - numba
    seg,
    fn,
    R,
    t,
    cam,
    min_depth,
    width,
    height,
    bounds,
    z_near,
    step,
    margin,
    max_per_edge,
    rmax2,
    use_occ,
    occ,
    occ_start,
    occ_centers,
    stale,
    refresh_fraction,
    centroid,
    P,
    Q,
    edge,
    uv,
    normal,
    state,
):
    """:func:`.projection.sample_sites` into the buffers; returns the number of sites (stops at capacity).

    With ``use_occ``, occlusion comes from the :class:`OcclusionCache` arrays ``occ``, ``occ_start``,
    ``occ_centers``; a visible edge whose cells were computed further than ``refresh_fraction`` of the
    distance to ``centroid`` away is flagged in ``stale`` (its sites are left OK: refresh and call again).
    """
    cap = P.shape[0]
    cx = -(R[0, 0] * t[0] + R[1, 0] * t[1] + R[2, 0] * t[2])
    cy = -(R[0, 1] * t[0] + R[1, 1] * t[1] + R[2, 1] * t[2])
    cz = -(R[0, 2] * t[0] + R[1, 2] * t[1] + R[2, 2] * t[2])
    xmin, xmax, ymin, ymax = bounds[0], bounds[1], bounds[2], bounds[3]
    ddx, ddy, ddz = cx - centroid[0], cy - centroid[1], cz - centroid[2]
    refresh2 = refresh_fraction * refresh_fraction * (ddx * ddx + ddy * ddy + ddz * ddz)
    fa = np.empty(5)
    fb = np.empty(5)
    n = 0
    for e in range(seg.shape[0]):
        ax, ay, az = seg[e, 0, 0], seg[e, 0, 1], seg[e, 0, 2]
        bx, by, bz = seg[e, 1, 0], seg[e, 1, 1], seg[e, 1, 2]
        # back-face culling (front_facing_edges)
        vx, vy, vz = cx - 0.5 * (ax + bx), cy - 0.5 * (ay + by), cz - 0.5 * (az + bz)
        has_any = False
        facing = False
        for k in range(2):
            dot = fn[e, k, 0] * vx + fn[e, k, 1] * vy + fn[e, k, 2] * vz
            if np.isfinite(dot):
                has_any = True
                if dot > 0.0:
                    facing = True
        if has_any and not facing:
            continue
        # frustum clipping (clip_to_frustum, Liang-Barsky)
        Xa = R[0, 0] * ax + R[0, 1] * ay + R[0, 2] * az + t[0]
        Ya = R[1, 0] * ax + R[1, 1] * ay + R[1, 2] * az + t[1]
        Za = R[2, 0] * ax + R[2, 1] * ay + R[2, 2] * az + t[2]
        Xb = R[0, 0] * bx + R[0, 1] * by + R[0, 2] * bz + t[0]
        Yb = R[1, 0] * bx + R[1, 1] * by + R[1, 2] * bz + t[1]
        Zb = R[2, 0] * bx + R[2, 1] * by + R[2, 2] * bz + t[2]
        fa[0], fa[1], fa[2], fa[3], fa[4] = Za - z_near, Xa - xmin * Za, xmax * Za - Xa, Ya - ymin * Za, ymax * Za - Ya
        fb[0], fb[1], fb[2], fb[3], fb[4] = Zb - z_near, Xb - xmin * Zb, xmax * Zb - Xb, Yb - ymin * Zb, ymax * Zb - Yb
        t0, t1 = 0.0, 1.0
        out = False
        for k in range(5):
            d = fb[k] - fa[k]
            if d > 0:
                t0 = max(t0, -fa[k] / d)
            elif d < 0:
                t1 = min(t1, -fa[k] / d)
            elif fa[k] < 0:
                out = True
        if out or not t1 > t0:
            continue
        dx, dy, dz = bx - ax, by - ay, bz - az
        Ax, Ay, Az = ax + t0 * dx, ay + t0 * dy, az + t0 * dz
        Bx, By, Bz = ax + t1 * dx, ay + t1 * dy, az + t1 * dz
        ua, va = _project1(
            R[0, 0] * Ax + R[0, 1] * Ay + R[0, 2] * Az + t[0],
            R[1, 0] * Ax + R[1, 1] * Ay + R[1, 2] * Az + t[1],
            R[2, 0] * Ax + R[2, 1] * Ay + R[2, 2] * Az + t[2],
            cam,
            min_depth,
        )
        ub, vb = _project1(
            R[0, 0] * Bx + R[0, 1] * By + R[0, 2] * Bz + t[0],
            R[1, 0] * Bx + R[1, 1] * By + R[1, 2] * Bz + t[1],
            R[2, 0] * Bx + R[2, 1] * By + R[2, 2] * Bz + t[2],
            cam,
            min_depth,
        )
        length = np.sqrt((ub - ua) ** 2 + (vb - va) ** 2)
        if not np.isfinite(length):
            length = 0.0
        if length < 0.5 * step:
            continue
        count = min(max(int(np.floor(length / step + 1e-9)), 1), max_per_edge)  # +1e-9: as projection.sample_sites
        Dx, Dy, Dz = Bx - Ax, By - Ay, Bz - Az
        half = 0.5 / count
        fresh = False
        if use_occ:
            ex, ey, ez = cx - occ_centers[e, 0], cy - occ_centers[e, 1], cz - occ_centers[e, 2]
            fresh = ex * ex + ey * ey + ez * ez <= refresh2  # False for NaN (never computed)
            if not fresh:
                stale[e] = 1
        c0 = occ_start[e]
        n_cells = occ_start[e + 1] - c0
        for k in range(count):
            if n >= cap:
                return n
            tt = (k + 0.5) / count
            px, py, pz = Ax + tt * Dx, Ay + tt * Dy, Az + tt * Dz
            qx, qy, qz = px + half * Dx, py + half * Dy, pz + half * Dz
            Xp = R[0, 0] * px + R[0, 1] * py + R[0, 2] * pz + t[0]
            Yp = R[1, 0] * px + R[1, 1] * py + R[1, 2] * pz + t[1]
            Zp = R[2, 0] * px + R[2, 1] * py + R[2, 2] * pz + t[2]
            u, v = _project1(Xp, Yp, Zp, cam, min_depth)
            uq, vq = _project1(
                R[0, 0] * qx + R[0, 1] * qy + R[0, 2] * qz + t[0],
                R[1, 0] * qx + R[1, 1] * qy + R[1, 2] * qz + t[1],
                R[2, 0] * qx + R[2, 1] * qy + R[2, 2] * qz + t[2],
                cam,
                min_depth,
            )
            tx, ty = uq - u, vq - v
            tl = np.sqrt(tx * tx + ty * ty)
            ok_t = np.isfinite(tl) and tl > 1e-9
            if ok_t:
                tx, ty = tx / tl, ty / tl
            P[n, 0], P[n, 1], P[n, 2] = px, py, pz
            Q[n, 0], Q[n, 1], Q[n, 2] = qx, qy, qz
            edge[n] = e
            uv[n, 0] = u if np.isfinite(u) else 0.0
            uv[n, 1] = v if np.isfinite(v) else 0.0
            normal[n, 0], normal[n, 1] = -ty, tx
            xn, yn = Xp / Zp, Yp / Zp
            inside = (
                u >= -0.5 + margin
                and u <= width - 0.5 - margin
                and v >= -0.5 + margin
                and v <= height - 0.5 - margin
                and ok_t
                and xn * xn + yn * yn < rmax2
                and Zp > z_near
            )
            if not inside:
                state[n] = OUT_OF_IMAGE
            elif fresh:
                # parameter of the site along the full model edge -> its occlusion cell
                s = t0 + tt * (t1 - t0)
                c = min(max(int(s * n_cells), 0), n_cells - 1)
                state[n] = OCCLUDED if occ[c0 + c] else OK
            else:
                state[n] = OK
            n += 1
    return n


# --- moving-edge search ---------------------------------------------------------------------------
@dataclass
class GrayLevel:
    """One pyramid level without derivative images: ``gray`` (uint8) and ``src``, the image the search
    differentiates (level 0 blurred when ``blur_sigma_px`` > 0, else ``gray`` itself)."""

    gray: NDArray[np.uint8]
    src: NDArray[np.uint8]


def gray_pyramid(
    gray: NDArray[np.uint8], levels: int, blur_sigma: float = 0.0, buffers: dict[int, NDArray[np.uint8]] | None = None
) -> list[GrayLevel]:
    """:func:`.moving_edges.build_pyramid` without the whole-image Sobel passes (the search kernel takes the
    3x3 Sobel derivatives only where it samples, with the same values).

    ``buffers``: level -> image the pyramid reuses from frame to frame (filled on first use).
    """
    img: NDArray[Any] = np.ascontiguousarray(gray, dtype=np.uint8)
    out: list[GrayLevel] = []
    for lev in range(levels):
        if lev > 0:
            shape = ((img.shape[0] + 1) // 2, (img.shape[1] + 1) // 2)
            buf = None if buffers is None else buffers.get(lev)
            if buf is None or buf.shape != shape:
                buf = np.empty(shape, np.uint8)
                if buffers is not None:
                    buffers[lev] = buf
            img = cv2.pyrDown(img, dst=buf)
        src: NDArray[Any] = cv2.GaussianBlur(img, (0, 0), blur_sigma) if (lev == 0 and blur_sigma > 0) else img
        out.append(GrayLevel(img, src))
    return out


@numba.njit(cache=True, nogil=True, inline="always")
def _sobel(img, y, x, h, w):  # type: ignore[no-untyped-def]  # pragma: no cover - numba
    """Raw 3x3 Sobel (dx, dy) of a uint8 image at (y, x), border reflected like cv2's default (REFLECT_101)."""
    xm = x - 1 if x > 0 else 1
    xp = x + 1 if x < w - 1 else w - 2
    ym = y - 1 if y > 0 else 1
    yp = y + 1 if y < h - 1 else h - 2
    a, b, c = np.int32(img[ym, xm]), np.int32(img[ym, x]), np.int32(img[ym, xp])
    d, f = np.int32(img[y, xm]), np.int32(img[y, xp])
    g, k, m = np.int32(img[yp, xm]), np.int32(img[yp, x]), np.int32(img[yp, xp])
    return (c - a) + 2 * (f - d) + (m - g), (g - a) + 2 * (k - b) + (m - c)


@numba.njit(cache=True, nogil=True, inline="always")
def _sobel_quad(img, y0, x0, h, w):  # type: ignore[no-untyped-def]  # pragma: no cover - numba
    """:func:`_sobel` at the four pixels (y0 | y0 + 1, x0 | x0 + 1), from the 16 pixels of their 4x4 patch
    (the four 3x3 stencils overlap; 16 reads instead of 32).  Returns dx00, dy00, dx01, dy01, dx10, dy10,
    dx11, dy11 (first digit: row offset, second: column offset).  Needs 1 <= x0 <= w - 2, 1 <= y0 <= h - 2.
    """
    xa, xb, xc = x0 - 1, x0 + 1, x0 + 2 if x0 + 2 < w else w - 2  # REFLECT_101 past the right / bottom edge
    ya, yb, yc = y0 - 1, y0 + 1, y0 + 2 if y0 + 2 < h else h - 2
    if xb > w - 1:
        xb = w - 2
    if yb > h - 1:
        yb = h - 2
    # rows ya, y0, yb, yc; horizontal differences at columns x0 (xb - xa) and x0 + 1 (xc - x0)
    ha0 = np.int32(img[ya, xb]) - np.int32(img[ya, xa])
    ha1 = np.int32(img[ya, xc]) - np.int32(img[ya, x0])
    h00 = np.int32(img[y0, xb]) - np.int32(img[y0, xa])
    h01 = np.int32(img[y0, xc]) - np.int32(img[y0, x0])
    hb0 = np.int32(img[yb, xb]) - np.int32(img[yb, xa])
    hb1 = np.int32(img[yb, xc]) - np.int32(img[yb, x0])
    hc0 = np.int32(img[yc, xb]) - np.int32(img[yc, xa])
    hc1 = np.int32(img[yc, xc]) - np.int32(img[yc, x0])
    # vertical differences at rows y0 (yb - ya) and y0 + 1 (yc - y0), columns xa, x0, xb, xc
    va0 = np.int32(img[yb, xa]) - np.int32(img[ya, xa])
    v00 = np.int32(img[yb, x0]) - np.int32(img[ya, x0])
    vb0 = np.int32(img[yb, xb]) - np.int32(img[ya, xb])
    vc0 = np.int32(img[yb, xc]) - np.int32(img[ya, xc])
    va1 = np.int32(img[yc, xa]) - np.int32(img[y0, xa])
    v01 = np.int32(img[yc, x0]) - np.int32(img[y0, x0])
    vb1 = np.int32(img[yc, xb]) - np.int32(img[y0, xb])
    vc1 = np.int32(img[yc, xc]) - np.int32(img[y0, xc])
    return (
        ha0 + 2 * h00 + hb0,
        va0 + 2 * v00 + vb0,
        ha1 + 2 * h01 + hb1,
        v00 + 2 * vb0 + vc0,
        h00 + 2 * hb0 + hc0,
        va1 + 2 * v01 + vb1,
        h01 + 2 * hb1 + hc1,
        v01 + 2 * vb1 + vc1,
    )


@numba.njit(cache=True, nogil=True, inline="always")
def _subpix(resp, idx, m):  # type: ignore[no-untyped-def]  # pragma: no cover - numba
    """Parabola vertex offset in [-0.5, 0.5] around resp[idx] (0 at the ends), as moving_edges._subpixel."""
    if idx <= 0 or idx >= m - 1:
        return 0.0
    rl, r0, rr = resp[idx - 1], resp[idx], resp[idx + 1]
    den = rl - 2.0 * r0 + rr
    if not den < -1e-6:
        return 0.0
    return min(max(0.5 * (rl - rr) / den, -0.5), 0.5)


@numba.njit(cache=True, nogil=True, inline="always")
def _log_contrast(resp, grey, j, m, eps):  # type: ignore[no-untyped-def]  # pragma: no cover - numba
    """``|g.n| / I`` at sample ``j``, ``I`` the mean grey level of its two neighbours (the flank's middle,
    whatever the sampling phase: the grey level at the sample itself moves along the flank with it)."""
    lo, hi = (j - 1 if j > 0 else j), (j + 1 if j < m - 1 else j)
    return resp[j] / (0.5 * (grey[lo] + grey[hi]) + eps)


@numba.njit(cache=True, nogil=True, inline="always")
def _climb(resp, signed, idx, m):  # type: ignore[no-untyped-def]  # pragma: no cover - numba
    """From ``idx`` uphill on ``resp`` through samples of the same polarity to a local maximum."""
    sb = np.sign(signed[idx])
    while True:
        nxt = idx
        if idx > 0 and resp[idx - 1] > resp[nxt] and np.sign(signed[idx - 1]) == sb:
            nxt = idx - 1
        if idx < m - 1 and resp[idx + 1] > resp[nxt] and np.sign(signed[idx + 1]) == sb:
            nxt = idx + 1
        if nxt == idx:
            return idx
        idx = nxt


@numba.njit(cache=True, nogil=True, inline="always")
def _hypotheses(resp, valid, m, search_range, best, jb, off, floor, cand, ncand, i):  # type: ignore[no-untyped-def]  # pragma: no cover - numba
    """Site ``i``'s hypotheses into ``cand[i]`` / ``ncand[i]``: ``off`` (the chosen candidate), then the other
    valid local maxima of ``resp`` of at least ``floor``, strongest first (not the chosen peak ``best`` nor
    the line-pair partner ``jb``, nor their neighbours)."""
    kmax = cand.shape[1]
    cand[i, 0] = off
    nc = 1
    score = np.empty(kmax)
    for j in range(m if kmax > 1 else 0):
        if not valid[j] or resp[j] < floor or abs(j - best) < 2 or (jb >= 0 and abs(j - jb) < 2):
            continue
        if (j > 0 and resp[j - 1] > resp[j]) or (j < m - 1 and resp[j + 1] >= resp[j]):
            continue  # not a local maximum (a plateau counts once, at its left end)
        # insertion into the strongest-first list cand[i, 1:nc]
        if nc == kmax and resp[j] <= score[nc - 1]:
            continue
        k = nc if nc < kmax else kmax - 1
        while k > 1 and score[k - 1] < resp[j]:
            if k < kmax:
                cand[i, k] = cand[i, k - 1]
                score[k] = score[k - 1]
            k -= 1
        cand[i, k] = (j - search_range) + _subpix(resp, j, m)
        score[k] = resp[j]
        nc = min(nc + 1, kmax)
    ncand[i] = nc


@numba.njit(cache=True, nogil=True)
def search_edges_nb(  # type: ignore[no-untyped-def]  # pragma: no cover - numba
    src,
    grad_scale,
    n,
    uv,
    normal,
    state,
    search_range,
    contrast,
    cos_t,
    nearest_ratio,
    line_pair_px,
    line_pair_ratio,
    dark_only,
    x,
    offset,
    strength,
    pair_log_eps=0.0,
    flags=None,
    climb=False,
    cand=None,
    ncand=None,
    cand_ratio=0.0,
):
    """:func:`.moving_edges.search_edges` in place on the first ``n`` sites (``state`` updated); returns
    the number of matched (OK) sites.

    ``src`` (H, W) uint8: the level image; its Sobel derivatives are taken at the four pixels around
    each sample and interpolated bilinearly (``grad_scale`` turns them into grey levels / px).
    ``pair_log_eps`` > 0: a line pair's two peaks are compared by their log-contrast ``|g.n| / (I + eps)``
    (``I`` the mean bilinear grey level of the samples either side of the peak) instead of ``|g.n|``.
    ``climb``: the chosen sample, and a line pair's partner, first move uphill on ``|g.n|`` (same polarity)
    to their local maximum, so that the sub-pixel parabola is fitted at a peak, not on its flank (where it
    sits at its ±0.5 clamp).  ``flags``
    (int8, optional): per site, bit 0 = took a line pair's midpoint, bit 1 = the parabola sat at its clamp.
    ``cand`` (N, K) / ``ncand`` (N,) (optional): per matched site its hypotheses, offsets along the normal
    [px]: the chosen one first (``offset``), then the other local maxima of ``|g.n|`` that pass the
    candidate tests and are at least ``cand_ratio`` of the strongest, strongest first, at most K in all
    (no line pairing for those).
    """
    h, w = src.shape
    m = 2 * search_range + 1
    resp = np.empty(m)
    signed = np.empty(m)
    cos2 = cos_t * cos_t if cos_t > 0 else 0.0
    valid = np.zeros(m, np.bool_)
    grey = np.empty(m)
    log_pair = pair_log_eps > 0.0
    matched = 0
    for i in range(n):
        x[i, 0], x[i, 1] = uv[i, 0], uv[i, 1]
        offset[i] = 0.0
        strength[i] = 0.0
        if flags is not None:
            flags[i] = 0
        if state[i] != OK:
            continue
        u0, v0, nx, ny = uv[i, 0], uv[i, 1], normal[i, 0], normal[i, 1]
        ue0, ue1 = u0 - search_range * nx, u0 + search_range * nx
        ve0, ve1 = v0 - search_range * ny, v0 + search_range * ny
        if min(ue0, ue1) < 1.0 or max(ue0, ue1) > w - 2.0 or min(ve0, ve1) < 1.0 or max(ve0, ve1) > h - 2.0:
            state[i] = OUT_OF_IMAGE
            continue
        max_mag2 = 0.0
        best_score = -1.0
        for j in range(m):
            k = j - search_range
            px, py = u0 + k * nx, v0 + k * ny
            # bilinear samples of both Sobel images (the line is inside: px, py >= 1, no negative index)
            x0, y0 = int(px), int(py)
            ax, ay = px - x0, py - y0
            w00, w01, w10, w11 = (1.0 - ax) * (1.0 - ay), ax * (1.0 - ay), (1.0 - ax) * ay, ax * ay
            dx00, dy00, dx01, dy01, dx10, dy10, dx11, dy11 = _sobel_quad(src, y0, x0, h, w)
            g0 = (w00 * dx00 + w01 * dx01 + w10 * dx10 + w11 * dx11) * grad_scale
            g1 = (w00 * dy00 + w01 * dy01 + w10 * dy10 + w11 * dy11) * grad_scale
            sg = g0 * nx + g1 * ny
            r = abs(sg)
            mg2 = g0 * g0 + g1 * g1
            signed[j], resp[j] = sg, r
            if log_pair:
                grey[j] = (
                    w00 * np.float64(src[y0, x0])
                    + w01 * np.float64(src[y0, x0 + 1])
                    + w10 * np.float64(src[y0 + 1, x0])
                    + w11 * np.float64(src[y0 + 1, x0 + 1])
                )
            valid[j] = r >= contrast and r * r >= cos2 * mg2  # |g.n| >= cos(t) |g|
            max_mag2 = max(max_mag2, mg2)
            if valid[j] and r > best_score:
                best_score = r
        best = -1
        if nearest_ratio < 1.0:
            # among candidates within nearest_ratio of the strongest, the one nearest the prediction
            best_near = -1.0
            for j in range(m):
                if valid[j] and resp[j] >= nearest_ratio * best_score:
                    sc = 1.0 + search_range - abs(j - search_range)
                    if sc > best_near:
                        best_near, best = sc, j
        else:
            for j in range(m):
                if valid[j] and (best < 0 or resp[j] > resp[best]):
                    best = j
        if best < 0:
            state[i] = THRESHOLD if max_mag2 >= contrast * contrast else NO_CONTRAST
            continue
        jb = -1
        r0 = resp[best]
        if climb:
            best = _climb(resp, signed, best, m)
        sub = _subpix(resp, best, m)
        off = (best - search_range) + sub
        fl = 2 if abs(sub) >= 0.5 else 0
        if line_pair_px > 0:
            # a thin dark / bright line gives two opposite-polarity peaks a few px apart: take the midpoint
            sb = np.sign(signed[best])
            for j in range(m):
                dk = abs(j - best)
                if not (valid[j] and np.sign(signed[j]) == -sb and dk >= 1.5 and dk <= line_pair_px):
                    continue
                if dark_only and np.sign(j - best) != -sb:
                    continue
                if jb < 0 or resp[j] > resp[jb]:
                    jb = j
            if jb >= 0:
                if climb:
                    jb = _climb(resp, signed, jb, m)
                if log_pair:
                    # compare the two flanks' log-contrast |d ln I / dn| = |g.n| / I: a band of lower reflectance
                    # between a lit and a shaded face has flanks of similar log-contrast, not of equal grey steps
                    pair = _log_contrast(resp, grey, jb, m, pair_log_eps) >= line_pair_ratio * _log_contrast(
                        resp, grey, best, m, pair_log_eps
                    )
                else:
                    pair = resp[jb] >= line_pair_ratio * resp[best]
                if pair:
                    off = 0.5 * (off + (jb - search_range) + _subpix(resp, jb, m))
                    fl |= 1
        if flags is not None:
            flags[i] = fl
        if cand is not None:
            _hypotheses(
                resp,
                valid,
                m,
                search_range,
                best,
                jb if line_pair_px > 0 else -1,
                off,
                cand_ratio * best_score,
                cand,
                ncand,
                i,
            )
        offset[i] = off
        strength[i] = r0
        x[i, 0] = u0 + off * nx
        x[i, 1] = v0 + off * ny
        matched += 1
    return matched


# --- robust fit ---------------------------------------------------------------------------------------
@numba.njit(cache=True, nogil=True)
def fit_stage_nb(  # type: ignore[no-untyped-def]  # pragma: no cover - numba
    T0,
    n,
    P,
    Q,
    x,
    state,
    edge,
    edge_w,
    cam,
    min_depth,
    max_iterations,
    sigma_min,
    lm_lambda,
    stop_px,
    max_step,
    rho_max,
    min_fit,
    max_disp_px,
    last,
    outlier_weight,
    inlier_max_px,
    min_sites,
    work,
    resid,
    weight,
    T_out,
    cov_out,
    cand=None,
    ncand=None,
    normal=None,
    uv=None,
):
    """IRLS on the OK sites, trust region, and (``last``) the OUTLIER marks; fills ``T_out``, ``cov_out``.

    Returns (iterations, ok, n_visible, n_ok, residual_px); ``n_visible`` / ``n_ok`` only when ``last``.
    ``rho_max``: the IRLS step extrapolation bound (:func:`.robust._irls_nb`; 0 = off).  ``edge`` (N,): each
    site's model edge; ``edge_w`` (M,): the edges' weights in the fit (:attr:`.TrackerModel.edge_weight`).
    ``cand`` / ``ncand`` (:func:`search_edges_nb`'s hypotheses) with the sites' ``uv`` and ``normal``: each site's
    point is re-associated at every IRLS iteration with its hypothesis nearest the model line.
    """
    T_out[:, :] = T0
    cov_out[:, :] = np.nan
    nm = 0
    for i in range(n):
        if state[i] == OK:
            work[nm, 0, :] = P[i]
            work[nm, 1, :] = Q[i]
            work[nm, 2, 0], work[nm, 2, 1] = x[i, 0], x[i, 1]
            work[nm, 2, 2] = edge_w[edge[i]]
            nm += 1
    it = 0
    ok = False
    rms = np.nan
    if nm >= min_fit and nm >= 6:
        Pm = np.ascontiguousarray(work[:nm, 0, :])
        Qm = np.ascontiguousarray(work[:nm, 1, :])
        xm = np.ascontiguousarray(work[:nm, 2, :2])
        pw = np.ascontiguousarray(work[:nm, 2, 2])
        if cand is not None:
            K = cand.shape[1]
            xk = np.empty((nm, K, 2))
            nk = np.empty(nm, np.int64)
            j = 0
            for i in range(n):
                if state[i] == OK:
                    nk[j] = ncand[i]
                    for k in range(ncand[i]):
                        xk[j, k, 0] = uv[i, 0] + cand[i, k] * normal[i, 0]
                        xk[j, k, 1] = uv[i, 1] + cand[i, k] * normal[i, 1]
                    j += 1
            T, it, ok = _irls_nb(
                T0, Pm, Qm, xm, pw, cam, max_iterations, sigma_min, lm_lambda, stop_px, max_step, rho_max, xk, nk
            )
        else:
            T, it, ok = _irls_nb(
                T0, Pm, Qm, xm, pw, cam, max_iterations, sigma_min, lm_lambda, stop_px, max_step, rho_max
            )
        # final residuals, weights and covariance: only the last stage reports them (a coarser stage's
        # normal equations were just solved by the IRLS, so they are not singular there)
        r = np.zeros(nm)
        w = np.zeros(nm)
        cov = np.full((6, 6), np.nan)
        if last:
            R1 = np.ascontiguousarray(T[:3, :3])
            t1 = np.ascontiguousarray(T[:3, 3])
            r, J = _line_residuals_nb(R1, t1, Pm, Qm, xm, cam)
            w, _ = _tukey_nb(r, sigma_min)
            wp = w * pw
            H = J.T @ (J * wp.reshape(-1, 1))
            sw = 0.0
            s2 = 0.0
            for i in range(nm):
                sw += wp[i]
                s2 += wp[i] * r[i] * r[i]
            s2 /= max(sw - 6.0, 1.0)
            det = np.linalg.det(H)
            if det != 0.0 and np.isfinite(det):
                cov = s2 * np.linalg.inv(H)
            else:
                ok = False
        if ok:
            # trust region in pixels: the fit may not move the model further than the search could see
            disp = np.empty(nm)
            for i in range(nm):
                X, Y, Z = Pm[i, 0], Pm[i, 1], Pm[i, 2]
                u1, v1 = _project1(
                    T[0, 0] * X + T[0, 1] * Y + T[0, 2] * Z + T[0, 3],
                    T[1, 0] * X + T[1, 1] * Y + T[1, 2] * Z + T[1, 3],
                    T[2, 0] * X + T[2, 1] * Y + T[2, 2] * Z + T[2, 3],
                    cam,
                    min_depth,
                )
                u0, v0 = _project1(
                    T0[0, 0] * X + T0[0, 1] * Y + T0[0, 2] * Z + T0[0, 3],
                    T0[1, 0] * X + T0[1, 1] * Y + T0[1, 2] * Z + T0[1, 3],
                    T0[2, 0] * X + T0[2, 1] * Y + T0[2, 2] * Z + T0[2, 3],
                    cam,
                    min_depth,
                )
                disp[i] = np.sqrt((u1 - u0) ** 2 + (v1 - v0) ** 2)
            med = np.median(disp)
            if not (np.isfinite(med) and med <= max_disp_px):
                ok = False
        if ok:
            T_out[:, :] = T
        if last and ok:
            cov_out[:, :] = cov
            j = 0
            se, ng = 0.0, 0
            for i in range(n):
                if state[i] == OK:
                    if w[j] < outlier_weight or abs(r[j]) > inlier_max_px:
                        state[i] = OUTLIER
                    else:
                        se += r[j] * r[j]
                        ng += 1
                    resid[j], weight[j] = r[j], w[j]
                    j += 1
            rms = np.sqrt(se / ng) if ng > 0 else np.nan
    if last and not ok:
        for i in range(n):
            if state[i] == OK:
                state[i] = OUTLIER
    n_vis = 0
    n_ok = 0
    if last:
        for i in range(n):
            if state[i] <= OUTLIER:
                n_vis += 1
            if state[i] == OK:
                n_ok += 1
    return it, ok, n_vis, n_ok, rms
