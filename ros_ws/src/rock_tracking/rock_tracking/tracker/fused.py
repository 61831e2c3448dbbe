"""Compiled tracking stage: sites, moving-edge search and robust fit per pyramid level, no per-site Python.

One stage of the coarse-to-fine loop (:meth:`EdgeTracker._measure`) is three calls of the C kernels
(``_kernels.c`` beside this file, :mod:`rock_tracking.tracker._kernels`) on preallocated buffers
(:class:`StageBuffers`):

- :func:`sample_sites_nb`: back-face culling, frustum clipping, site sampling and the image /
  field / occlusion tests of :func:`.projection.sample_sites`, with occlusion read from an
  :class:`OcclusionCache`;
- :func:`search_edges_nb`: the 1-D oriented-gradient search of :func:`.moving_edges.search_edges`
  (the 3x3 Sobel derivatives taken only where it samples, interpolated exactly instead of
  ``cv2.remap``'s 1/32 px fixed point of whole-image Sobel passes);
- :func:`fit_stage_nb`: the IRLS of :func:`.robust.fit_pose` (the same ``_irls_nb``), its
  covariance, the pixel trust region and the inlier / outlier classification.

The kernels were numba functions until issue 28 §2 (numba and LLVM cost the tracker process ~150 MB of
resident memory); the C port keeps their operation order, so it gives the same bits (``_nb``: the names the
callers and tests know).  The wrappers below keep the numba kernels' signatures; the C side checks every
array's dtype, shape, C-contiguity and writability (a ``TypeError`` / ``ValueError`` naming the argument) and
releases the GIL in its loops.  The tests check each kernel against the NumPy / OpenCV path on the same inputs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
from numpy.typing import NDArray

from rock_geometry import native
from rock_tracking.tracker.moving_edges import SiteState
from rock_tracking.tracker.projection import OcclusionTester, TrackerModel

if TYPE_CHECKING:  # its stub, _kernels.pyi
    from rock_tracking.tracker import _kernels as _k
else:
    _k = native.load("rock_tracking.tracker._kernels")
if tuple(SiteState) != (_k.OK, _k.NO_CONTRAST, _k.THRESHOLD, _k.OUTLIER, _k.OCCLUDED, _k.OUT_OF_IMAGE):
    raise ImportError("rock_tracking.tracker._kernels: its site states are not moving_edges.SiteState's")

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
def sample_sites_nb(
    seg: F64,
    fn: F64,
    R: F64,
    t: F64,
    cam: F64,
    min_depth: float,
    width: int,
    height: int,
    bounds: F64,
    z_near: float,
    step: float,
    margin: float,
    max_per_edge: int,
    rmax2: float,
    use_occ: bool,
    occ: NDArray[np.uint8],
    occ_start: NDArray[np.int64],
    occ_centers: F64,
    stale: NDArray[np.uint8],
    refresh_fraction: float,
    centroid: F64,
    P: F64,
    Q: F64,
    edge: NDArray[np.int64],
    uv: F64,
    normal: F64,
    state: NDArray[np.int8],
) -> int:
    """:func:`.projection.sample_sites` into the buffers; returns the number of sites (stops at capacity).

    ``seg`` / ``fn`` (M, 2, 3): the model edges and their two faces' normals (NaN: none); ``R``, ``t``: the
    pose; ``cam``: :func:`.robust.camera_vector`; ``bounds``: the normalised view bounds (xmin, xmax, ymin,
    ymax).  Each edge is culled (back-facing), clipped to the view frustum and ``z_near``, and sampled every
    ``step`` px (at most ``max_per_edge`` sites); a site is OUT_OF_IMAGE within ``margin`` px of the border or
    beyond the field radius² ``rmax2``.  With ``use_occ``, occlusion comes from the :class:`OcclusionCache`
    arrays ``occ``, ``occ_start``, ``occ_centers``; a visible edge whose cells were computed further than
    ``refresh_fraction`` of the distance to ``centroid`` away is flagged in ``stale`` (its sites are left OK:
    refresh and call again).  Buffers ``P``, ``Q``, ``edge``, ``uv``, ``normal``, ``state`` (capacity rows).
    """
    return int(
        _k.sample_sites(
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
        )
    )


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


def search_edges_nb(
    src: NDArray[np.uint8],
    grad_scale: float,
    n: int,
    uv: F64,
    normal: F64,
    state: NDArray[np.int8],
    search_range: int,
    contrast: float,
    cos_t: float,
    nearest_ratio: float,
    line_pair_px: float,
    line_pair_ratio: float,
    dark_only: bool,
    x: F64,
    offset: F64,
    strength: F64,
    pair_log_eps: float = 0.0,
    flags: NDArray[np.int8] | None = None,
    climb: bool = False,
    cand: F64 | None = None,
    ncand: NDArray[np.int64] | None = None,
    cand_ratio: float = 0.0,
) -> int:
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
    return int(
        _k.search_edges(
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
            pair_log_eps,
            flags,
            climb,
            cand,
            ncand,
            cand_ratio,
        )
    )


# --- robust fit ---------------------------------------------------------------------------------------
def fit_stage_nb(
    T0: F64,
    n: int,
    P: F64,
    Q: F64,
    x: F64,
    state: NDArray[np.int8],
    edge: NDArray[np.int64],
    edge_w: F64,
    cam: F64,
    min_depth: float,
    max_iterations: int,
    sigma_min: float,
    lm_lambda: float,
    stop_px: float,
    max_step: float,
    rho_max: float,
    min_fit: int,
    max_disp_px: float,
    last: bool,
    outlier_weight: float,
    inlier_max_px: float,
    min_sites: int,
    work: F64,
    resid: F64,
    weight: F64,
    T_out: F64,
    cov_out: F64,
    cand: F64 | None = None,
    ncand: NDArray[np.int64] | None = None,
    normal: F64 | None = None,
    uv: F64 | None = None,
) -> tuple[int, bool, int, int, float]:
    """IRLS on the OK sites, trust region, and (``last``) the OUTLIER marks; fills ``T_out``, ``cov_out``.

    Returns (iterations, ok, n_visible, n_ok, residual_px); ``n_visible`` / ``n_ok`` only when ``last``.
    ``rho_max``: the IRLS step extrapolation bound (:func:`.robust._irls_nb`; 0 = off).  ``edge`` (N,): each
    site's model edge; ``edge_w`` (M,): the edges' weights in the fit (:attr:`.TrackerModel.edge_weight`).
    ``cand`` / ``ncand`` (:func:`search_edges_nb`'s hypotheses) with the sites' ``uv`` and ``normal``: each site's
    point is re-associated at every IRLS iteration with its hypothesis nearest the model line.
    """
    return _k.fit_stage(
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
        cand,
        ncand,
        normal,
        uv,
    )
