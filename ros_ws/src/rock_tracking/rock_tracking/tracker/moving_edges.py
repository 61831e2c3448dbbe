"""Moving-edge search: a 1-D search along each site's normal for the strongest oriented gradient.

Equivalent to ViSP's vpMe oriented masks: the response at a search point is the image
gradient projected on the site's normal (the derivative across the expected edge),
computed from Sobel images sampled bilinearly along all search lines at once
(``cv2.remap``).  A candidate must have contrast (``|g . n| >= contrast_threshold``,
grey levels per px — VisionLib's "Laplace threshold") and the expected orientation
(``|g . n| >= cos(normal_threshold) * |g|`` — VisionLib's "normal threshold").  The
strongest candidate wins; its offset is refined to sub-pixel by a parabola.

Every site carries a reason-coded :class:`SiteState`.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from rock_geometry.camera import PinholeCamera

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]


class SiteState(IntEnum):
    """Why a site is (not) used; the debug image colours and diagnostics count these."""

    OK = 0  #: matched to an image edge and kept by the robust fit
    NO_CONTRAST = 1  #: no gradient above the contrast threshold along the search line
    THRESHOLD = 2  #: gradients present but none with the expected orientation
    OUTLIER = 3  #: matched, but rejected by the robust (Tukey) weights after the fit
    OCCLUDED = 4  #: behind the template / mesh surface
    OUT_OF_IMAGE = 5  #: the site or its search line is outside the image


@dataclass
class GradientLevel:
    """One pyramid level: the grey image and its Sobel derivatives.

    ``gx``, ``gy`` are int16 raw Sobel 3x3 responses; ``gx * grad_scale`` is the
    derivative in grey levels / px (integer storage keeps the whole-image work in
    OpenCV's fast 8/16-bit paths; the search interpolates and scales only its samples).
    """

    gray: NDArray[Any]  # uint8
    gx: NDArray[Any]  # int16
    gy: NDArray[Any]  # int16
    scale: float  # level size / full size (1, 0.5, 0.25, ...)
    grad_scale: float = 0.125


def build_pyramid(gray: NDArray[np.uint8], levels: int, blur_sigma: float = 0.0) -> list[GradientLevel]:
    """Gaussian pyramid (``cv2.pyrDown``) of a uint8 grey image with derivative images per level.

    ``blur_sigma`` [px] smooths level 0 before differentiation (coarser levels are already
    smoothed by pyrDown).
    """
    img: NDArray[Any] = np.ascontiguousarray(gray, dtype=np.uint8)
    out: list[GradientLevel] = []
    scale = 1.0
    for lev in range(levels):
        if lev > 0:
            img = cv2.pyrDown(img)
            scale *= 0.5
        src = cv2.GaussianBlur(img, (0, 0), blur_sigma) if (lev == 0 and blur_sigma > 0) else img
        gx = cv2.Sobel(src, cv2.CV_16S, 1, 0, ksize=3)
        gy = cv2.Sobel(src, cv2.CV_16S, 0, 1, ksize=3)
        out.append(GradientLevel(gray=img, gx=gx, gy=gy, scale=scale))
    return out


def pyramid_camera(camera: PinholeCamera, level: int) -> PinholeCamera:
    """The camera of pyramid ``level`` of :func:`build_pyramid` (0 = ``camera`` itself).

    ``cv2.pyrDown`` centres output pixel ``i`` on input pixel ``2 i`` (its 5-tap kernel is
    symmetric about it), so with pixel centres at integer coordinates the principal point
    scales as ``c' = c * 0.5**level`` — not ``(c + 0.5) * f - 0.5``, which is the
    convention of an area / bilinear resize (:meth:`PinholeCamera.scaled`) and would put the
    level's model 0.25 px (level 1) to 0.44 px (level 3) off the image.  Focal lengths and
    skew scale by ``0.5**level``; the size is pyrDown's ``(n + 1) // 2`` per level.
    """
    if level < 0:
        raise ValueError(f"pyramid level must be >= 0, got {level}")
    if level == 0:
        return camera
    f = 0.5**level
    cam = camera.scaled(f)
    cam.K[0, 2] = camera.K[0, 2] * f
    cam.K[1, 2] = camera.K[1, 2] * f
    if cam.P is not None and camera.P is not None:
        cam.P[0, 2] = camera.P[0, 2] * f
        cam.P[1, 2] = camera.P[1, 2] * f
    w, h = camera.width, camera.height
    for _ in range(level):
        w, h = (w + 1) // 2, (h + 1) // 2
    cam.width, cam.height = max(1, w), max(1, h)
    return cam


def _subpixel(resp: F32, idx: NDArray[np.intp], rows: NDArray[np.intp]) -> F32:
    """Parabola vertex offset in [-0.5, 0.5] around ``resp[rows, idx]`` (0 at the ends of the line)."""
    m = resp.shape[1]
    bl = np.clip(idx - 1, 0, m - 1)
    br = np.clip(idx + 1, 0, m - 1)
    r0, rl, rr = resp[rows, idx], resp[rows, bl], resp[rows, br]
    den = rl - 2.0 * r0 + rr
    interior = (idx > 0) & (idx < m - 1) & (den < -1e-6)
    with np.errstate(divide="ignore", invalid="ignore"):
        sub = np.where(interior, 0.5 * (rl - rr) / den, 0.0)
    return np.clip(sub, -0.5, 0.5).astype(np.float32)


def _climb(resp: F32, signed: F32, idx: NDArray[np.intp], rows: NDArray[np.intp]) -> NDArray[np.intp]:
    """From ``resp[rows, idx]`` uphill through samples of the same polarity to a local maximum (per row)."""
    m = resp.shape[1]
    idx = idx.copy()
    sb = np.sign(signed[rows, idx])
    for _ in range(m):
        cur = resp[rows, idx]
        lo, hi = np.clip(idx - 1, 0, m - 1), np.clip(idx + 1, 0, m - 1)
        up_lo = (idx > 0) & (resp[rows, lo] > cur) & (np.sign(signed[rows, lo]) == sb)
        up_hi = (
            (idx < m - 1) & (resp[rows, hi] > np.where(up_lo, resp[rows, lo], cur)) & (np.sign(signed[rows, hi]) == sb)
        )
        nxt = np.where(up_hi, hi, np.where(up_lo, lo, idx))
        if np.array_equal(nxt, idx):
            break
        idx = nxt
    return idx


def _log_contrast(resp: F32, grey: F32, idx: NDArray[np.intp], rows: NDArray[np.intp], eps: float) -> F32:
    """``|g.n| / I`` at ``idx``, ``I`` the mean grey level of the two neighbouring samples (clamped at the ends)."""
    m = resp.shape[1]
    lo, hi = np.clip(idx - 1, 0, m - 1), np.clip(idx + 1, 0, m - 1)
    return np.asarray(resp[rows, idx] / (0.5 * (grey[rows, lo] + grey[rows, hi]) + eps), dtype=np.float32)


@dataclass
class SearchResult:
    """Per site: matched image point ``x`` (N, 2) [px], signed offset along the normal [px],
    response ``strength`` [grey levels / px] and the new ``state``."""

    x: F64
    offset: F64
    strength: F64
    state: NDArray[np.int8]


def search_edges(
    level: GradientLevel,
    uv: F64,
    normal: F64,
    state: NDArray[np.int8],
    search_range: int,
    contrast_threshold: float,
    normal_threshold_deg: float,
    nearest_ratio: float = 1.0,
    line_pair_px: float = 0.0,
    line_pair_ratio: float = 0.5,
    line_pair_dark_only: bool = False,
    pair_log_eps: float = 0.0,
    climb: bool = False,
) -> SearchResult:
    """Search ±``search_range`` px along ``normal`` from ``uv`` for every site whose state is OK.

    Sites already OUT_OF_IMAGE / OCCLUDED keep their state; a search line that leaves the
    image makes the site OUT_OF_IMAGE.  Returns matched points and new states
    (OK / NO_CONTRAST / THRESHOLD).  ``nearest_ratio`` < 1 picks, among candidates at
    least that fraction of the strongest response, the one nearest the predicted edge
    (1 = always the strongest, ViSP's rule).  ``line_pair_px`` > 0: when an opposite-polarity
    candidate at least ``line_pair_ratio`` as strong lies 2..``line_pair_px`` px from the
    chosen one, the site is a thin line and its position is the midpoint of the pair;
    ``line_pair_dark_only``: only a dark line (falling, then rising grey level along the search
    line) pairs, not a bright one.
    """
    n = uv.shape[0]
    x = uv.astype(np.float64).copy()
    offset = np.zeros(n)
    strength = np.zeros(n)
    st = state.copy()
    act = np.flatnonzero(st == SiteState.OK)
    if act.size == 0:
        return SearchResult(x, offset, strength, st)
    k = np.arange(-search_range, search_range + 1, dtype=np.float32)
    u0 = uv[act, 0].astype(np.float32)
    v0 = uv[act, 1].astype(np.float32)
    nx = normal[act, 0].astype(np.float32)
    ny = normal[act, 1].astype(np.float32)
    mapx = u0[:, None] + k[None, :] * nx[:, None]
    mapy = v0[:, None] + k[None, :] * ny[:, None]
    h, w = level.gx.shape
    inside = (
        (mapx.min(axis=1) >= 1.0)
        & (mapx.max(axis=1) <= w - 2.0)
        & (mapy.min(axis=1) >= 1.0)
        & (mapy.max(axis=1) <= h - 2.0)
    )
    gs = np.float32(level.grad_scale)
    gx = cv2.remap(level.gx, mapx, mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float32) * gs
    gy = cv2.remap(level.gy, mapx, mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float32) * gs
    resp = np.abs(gx * nx[:, None] + gy * ny[:, None])
    mag = np.sqrt(gx * gx + gy * gy)
    cos_t = np.float32(np.cos(np.deg2rad(normal_threshold_deg)))
    valid = (resp >= contrast_threshold) & (resp >= cos_t * mag)
    score = np.where(valid, resp, -1.0)
    if nearest_ratio < 1.0:
        # among candidates within nearest_ratio of the strongest one, take the one nearest the prediction
        strong = valid & (resp >= nearest_ratio * score.max(axis=1, keepdims=True))
        score = np.where(strong, 1.0 + search_range - np.abs(k)[None, :], -1.0)
    best = np.argmax(score, axis=1)
    rows = np.arange(act.size)
    found = valid[rows, best]
    has_contrast = mag.max(axis=1) >= contrast_threshold
    r0 = resp[rows, best]
    signed = gx * nx[:, None] + gy * ny[:, None]
    if climb:
        best = _climb(resp, signed, best, rows)
    off = k[best] + _subpixel(resp, best, rows)
    if line_pair_px > 0:
        # a thin dark / bright line (a joint trace along a crease) gives two gradient peaks of opposite
        # polarity a few px apart: the edge is midway between them, not at the stronger one
        sb = np.sign(signed[rows, best])
        dk = np.abs(k[None, :] - k[best][:, None])
        opp = valid & (np.sign(signed) == -sb[:, None]) & (dk >= 1.5) & (dk <= line_pair_px)
        if line_pair_dark_only:
            # a dark line: the grey level falls into it, then rises out of it along the search direction
            # (a bright ridge between two edges, e.g. a narrow lit face, is not a trace)
            opp &= np.sign(k[None, :] - k[best][:, None]) == -sb[:, None]
        j = np.argmax(np.where(opp, resp, -1.0), axis=1)
        has = found & opp[rows, j]
        if climb:
            j = _climb(resp, signed, j, rows)
        if pair_log_eps > 0:
            grey: F32 = np.asarray(
                cv2.remap(level.gray.astype(np.float32), mapx, mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE),
                dtype=np.float32,
            )
            a = _log_contrast(resp, grey, j, rows, pair_log_eps)
            paired = has & (a >= line_pair_ratio * _log_contrast(resp, grey, best, rows, pair_log_eps))
        else:
            paired = has & (resp[rows, j] >= line_pair_ratio * resp[rows, best])
        off = np.where(paired, 0.5 * (off + k[j] + _subpixel(resp, j, rows)), off)
    new_state = np.where(found, SiteState.OK, np.where(has_contrast, SiteState.THRESHOLD, SiteState.NO_CONTRAST))
    new_state = np.where(inside, new_state, SiteState.OUT_OF_IMAGE).astype(np.int8)
    st[act] = new_state
    offset[act] = np.where(found, off, 0.0)
    strength[act] = np.where(found, r0, 0.0)
    x[act, 0] = uv[act, 0] + offset[act] * normal[act, 0]
    x[act, 1] = uv[act, 1] + offset[act] * normal[act, 1]
    return SearchResult(x=x, offset=offset, strength=strength, state=st)
