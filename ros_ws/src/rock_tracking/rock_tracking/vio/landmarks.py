"""Landmark map in the ``slope`` frame: tracks anchored at their first view, triangulated by parallax.

A KLT track gets an *anchor* the first time it is seen with a trustworthy pose: the
camera centre ``c`` [m, slope] and the unit ray ``d`` (slope frame) through the
feature.  When a later ray of the same track differs from the anchor ray by at least
``min_parallax_deg`` (rotation alone does not change a ray's direction in the slope
frame, only translation does), the two rays are intersected (midpoint method).
While the edge tracker gives metric poses the landmarks carry its scale; while
the target is out of view new landmarks are triangulated from the VIO's own poses
and inherit their uncertainty (``sigma_m``).  A landmark seen with a larger
parallax from an edge-tracked pose is re-triangulated.

With a known site model (:mod:`.geometry`) a track can instead get an *absolute* point,
ray cast onto the mesh from a trustworthy pose (:meth:`LandmarkMap.set_absolute`): it is
never re-triangulated; repeated casts from edge-tracked poses are averaged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["LandmarkMap", "triangulate_midpoint"]

F64 = NDArray[np.float64]


def triangulate_midpoint(c1: F64, d1: F64, c2: F64, d2: F64) -> tuple[F64, F64, F64]:
    """Midpoints of closest approach of rays ``c1 + s d1`` and ``c2 + t d2`` (all (N,3), d unit).

    Returns (points (N,3), s (N,), t (N,)): the distances along each ray [m]; NaN for
    (near-)parallel rays.
    """
    w0 = c1 - c2
    a = np.einsum("ij,ij->i", d1, d1)
    b = np.einsum("ij,ij->i", d1, d2)
    c = np.einsum("ij,ij->i", d2, d2)
    d = np.einsum("ij,ij->i", d1, w0)
    e = np.einsum("ij,ij->i", d2, w0)
    den = a * c - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        den = np.where(den > 1e-12, den, np.nan)
        s = (b * e - c * d) / den
        t = (a * e - b * d) / den
    X = 0.5 * ((c1 + s[:, None] * d1) + (c2 + t[:, None] * d2))
    return X, s, t


@dataclass
class _Store:
    anchor_c: F64
    anchor_d: F64
    anchor_sigma: F64
    X: F64
    sigma: F64
    parallax: F64
    last_seen: NDArray[np.int64]
    from_edge: NDArray[np.bool_]
    absolute: NDArray[np.bool_]
    n_cast: NDArray[np.int64]
    strikes: NDArray[np.int64]


_FIELDS = (
    "anchor_c",
    "anchor_d",
    "anchor_sigma",
    "X",
    "sigma",
    "parallax",
    "last_seen",
    "from_edge",
    "absolute",
    "n_cast",
    "strikes",
)


class LandmarkMap:
    """Anchors and 3-D points per track id (arrays indexed through an id -> row dict)."""

    def __init__(self, min_parallax_deg: float = 1.5, max_landmarks: int = 400, pixel_sigma_rad: float = 2e-3) -> None:
        self.min_cos = float(np.cos(np.deg2rad(min_parallax_deg)))
        self.max_landmarks = int(max_landmarks)
        self.pixel_sigma = float(pixel_sigma_rad)
        # track id of each row; rows are found by a binary search over the ids sorted once per change
        self._ids = np.zeros(0, np.int64)
        self._order: NDArray[np.int64] | None = None
        n = 0
        self._s = _Store(
            np.zeros((n, 3)),
            np.zeros((n, 3)),
            np.zeros(n),
            np.full((n, 3), np.nan),
            np.full(n, np.inf),
            np.zeros(n),
            np.zeros(n, np.int64),
            np.zeros(n, bool),
            np.zeros(n, bool),
            np.zeros(n, np.int64),
            np.zeros(n, np.int64),
        )
        self.frame = 0

    def __len__(self) -> int:
        return int(np.count_nonzero(np.isfinite(self._s.X[:, 0])))

    def clear(self) -> None:
        """Forget everything."""
        self.__init__(float(np.rad2deg(np.arccos(self.min_cos))), self.max_landmarks, self.pixel_sigma)  # type: ignore[misc]

    def drop_non_metric(self) -> int:
        """Forget the points triangulated from VIO poses (after a re-lock they are in a drifted frame);
        returns how many were dropped."""
        bad = np.isfinite(self._s.X[:, 0]) & ~self._s.from_edge
        self._s.X[bad] = np.nan
        self._s.sigma[bad] = np.inf
        self._s.parallax[bad] = 0.0
        self._s.absolute[bad] = False
        self._s.n_cast[bad] = 0
        return int(bad.sum())

    def _find(self, ids: NDArray[np.int64]) -> NDArray[np.int64]:
        """Rows of ``ids`` (-1 where unknown)."""
        ids = np.asarray(ids, dtype=np.int64)
        if len(self._ids) == 0 or len(ids) == 0:
            return np.full(len(ids), -1, np.int64)
        if self._order is None:
            self._order = np.argsort(self._ids, kind="stable")
        srt = self._ids[self._order]
        pos = np.minimum(np.searchsorted(srt, ids), len(srt) - 1)
        rows: NDArray[np.int64] = np.where(srt[pos] == ids, self._order[pos], -1)
        return rows

    def _rows(self, ids: NDArray[np.int64]) -> NDArray[np.int64]:
        """Rows of ``ids``, appending empty rows for unknown ids."""
        ids = np.asarray(ids, dtype=np.int64)
        rows = self._find(ids)
        missing = rows < 0
        if np.any(missing):
            new, first = np.unique(ids[missing], return_index=True)
            new = new[np.argsort(first, kind="stable")]  # in the order they came
            m = len(new)
            self._ids = np.concatenate([self._ids, new])
            self._order = None
            s = self._s
            s.anchor_c = np.vstack([s.anchor_c, np.full((m, 3), np.nan)])
            s.anchor_d = np.vstack([s.anchor_d, np.full((m, 3), np.nan)])
            s.anchor_sigma = np.concatenate([s.anchor_sigma, np.full(m, np.inf)])
            s.X = np.vstack([s.X, np.full((m, 3), np.nan)])
            s.sigma = np.concatenate([s.sigma, np.full(m, np.inf)])
            s.parallax = np.concatenate([s.parallax, np.zeros(m)])
            s.last_seen = np.concatenate([s.last_seen, np.zeros(m, np.int64)])
            s.from_edge = np.concatenate([s.from_edge, np.zeros(m, bool)])
            s.absolute = np.concatenate([s.absolute, np.zeros(m, bool)])
            s.n_cast = np.concatenate([s.n_cast, np.zeros(m, np.int64)])
            s.strikes = np.concatenate([s.strikes, np.zeros(m, np.int64)])
            rows = self._find(ids)
        return rows

    def lookup(self, ids: NDArray[np.int64]) -> tuple[NDArray[np.bool_], F64, F64]:
        """(has_point mask (N,), points (N,3) [m, slope], 1-σ [m]) for track ``ids``."""
        rows = self._find(ids)
        known = rows >= 0
        X = np.full((len(rows), 3), np.nan)
        sig = np.full(len(rows), np.inf)
        X[known] = self._s.X[rows[known]]
        sig[known] = self._s.sigma[rows[known]]
        return np.isfinite(X[:, 0]), X, sig

    def observe(
        self,
        ids: NDArray[np.int64],
        xy: F64,
        T_slope_camera: F64,
        pose_sigma_m: float,
        from_edge: bool,
        *,
        allow_new: bool = True,
    ) -> int:
        """Add the observations of one frame seen from ``T_slope_camera`` (4x4); returns new points.

        ``xy``: (N,2) undistorted normalised coordinates; ``pose_sigma_m``: 1-σ of the camera
        position [m]; ``from_edge``: the pose is edge-tracked (metric, trustworthy).
        ``allow_new=False`` only re-uses existing anchors (pose too uncertain to anchor).
        """
        self.frame += 1
        if len(ids) == 0:
            return 0
        rows = self._rows(np.asarray(ids, dtype=np.int64))
        s = self._s
        R, c = T_slope_camera[:3, :3], T_slope_camera[:3, 3]
        d = np.column_stack([xy, np.ones(len(xy))]) @ R.T
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        s.last_seen[rows] = self.frame
        no_anchor = ~np.isfinite(s.anchor_c[rows, 0])
        if allow_new and np.any(no_anchor):
            r = rows[no_anchor]
            s.anchor_c[r] = c
            s.anchor_d[r] = d[no_anchor]
            s.anchor_sigma[r] = pose_sigma_m
        has = np.isfinite(s.anchor_c[rows, 0]) & ~no_anchor
        cosang = np.einsum("ij,ij->i", s.anchor_d[rows], d)
        par = np.arccos(np.clip(cosang, -1.0, 1.0))
        tri = has & (cosang < self.min_cos) & ~s.absolute[rows]
        # only (re-)triangulate when the parallax grew clearly, or the point is new
        fresh = ~np.isfinite(s.X[rows, 0])
        better = from_edge & (par > 1.5 * s.parallax[rows])
        tri &= fresh | better
        n_new = 0
        if np.any(tri):
            r = rows[tri]
            X, s1, s2 = triangulate_midpoint(s.anchor_c[r], s.anchor_d[r], np.tile(c, (len(r), 1)), d[tri])
            ok = np.isfinite(s1) & (s1 > 0.2) & (s2 > 0.2) & (s2 < 200.0)
            if np.any(ok):
                r, X, p, s2 = r[ok], X[ok], par[tri][ok], s2[ok]
                # depth 1-σ from the ray angle noise over the parallax, plus the poses' own uncertainty
                sig = np.sqrt((s2 * self.pixel_sigma / np.sin(p)) ** 2 + s.anchor_sigma[r] ** 2 + pose_sigma_m**2)
                n_new = int(np.count_nonzero(fresh[tri][ok]))
                s.X[r] = X
                s.sigma[r] = sig
                s.parallax[r] = p
                s.from_edge[r] = from_edge & np.isfinite(s.anchor_sigma[r])
        self._prune()
        return n_new

    def absolute_mask(self, ids: NDArray[np.int64]) -> NDArray[np.bool_]:
        """(N,) True where the track has an absolute (ray-cast) point."""
        rows = self._find(ids)
        if len(rows) == 0:
            return np.zeros(0, bool)
        r = np.maximum(rows, 0)
        out: NDArray[np.bool_] = (rows >= 0) & self._s.absolute[r] & np.isfinite(self._s.X[r, 0])
        return out

    def set_absolute(self, ids: NDArray[np.int64], X: F64, sigma_m: F64, from_edge: bool) -> int:
        """Give tracks ``ids`` the ray-cast points ``X`` (N,3) [m, slope] with 1-σ ``sigma_m`` (N,) [m].

        Rows with NaN are skipped.  A track that already has an absolute point from an
        edge-tracked pose averages a new edge cast into it (running mean; σ is the smallest
        cast σ, since successive edge-pose errors are correlated); VIO casts never overwrite a point.
        A triangulated point is replaced.  Returns the number of tracks that got a first point.
        """
        ids = np.asarray(ids, dtype=np.int64)
        X = np.asarray(X, dtype=np.float64).reshape(-1, 3)
        sig = np.asarray(sigma_m, dtype=np.float64).reshape(-1)
        ok = np.all(np.isfinite(X), axis=1) & np.isfinite(sig)
        if not np.any(ok):
            return 0
        ids, X, sig = ids[ok], X[ok], sig[ok]
        rows = self._rows(ids)
        s = self._s
        had = s.absolute[rows] & np.isfinite(s.X[rows, 0])
        new = ~had
        r = rows[new]
        s.X[r] = X[new]
        s.sigma[r] = sig[new]
        s.absolute[r] = True
        s.from_edge[r] = from_edge
        s.n_cast[r] = 1
        s.strikes[r] = 0
        s.last_seen[r] = self.frame
        if from_edge:
            upd = had & s.from_edge[rows]
            r = rows[upd]
            n = s.n_cast[r].astype(np.float64)
            s.X[r] = (s.X[r] * n[:, None] + X[upd]) / (n[:, None] + 1.0)
            s.sigma[r] = np.minimum(s.sigma[r], sig[upd])  # edge-pose errors are correlated over frames
            s.n_cast[r] += 1
        self._prune()
        return int(new.sum())

    def move(self, ids: NDArray[np.int64], X: F64, sigma_m: F64 | None = None) -> None:
        """Move the absolute points of tracks ``ids`` to ``X`` (N,3) [m] (and set their 1-σ ``sigma_m`` (N,)
        [m] if given): the sliding window's estimates (:class:`~rock_tracking.vio.window.CloneWindow`).
        Tracks without an absolute point (struck, pruned) are left alone."""
        ids = np.asarray(ids, dtype=np.int64)
        if len(ids) == 0:
            return
        rows = self._find(ids)
        s = self._s
        ok = rows >= 0
        ok[ok] = s.absolute[rows[ok]] & np.isfinite(s.X[rows[ok], 0])
        s.X[rows[ok]] = np.asarray(X, dtype=np.float64).reshape(-1, 3)[ok]
        if sigma_m is not None:
            s.sigma[rows[ok]] = np.asarray(sigma_m, dtype=np.float64).reshape(-1)[ok]

    def forget(self, ids: NDArray[np.int64]) -> None:
        """Drop the points of tracks ``ids`` (their anchors stay): a later cast may place them again."""
        rows = self._find(np.asarray(ids, dtype=np.int64))
        r = rows[rows >= 0]
        s = self._s
        s.X[r] = np.nan
        s.sigma[r] = np.inf
        s.absolute[r] = False
        s.n_cast[r] = 0
        s.strikes[r] = 0

    def strike(self, ids: NDArray[np.int64], outlier: NDArray[np.bool_], max_strikes: int = 3) -> int:
        """Count PnP outliers per absolute landmark (inliers reset the count); a landmark that is an
        outlier ``max_strikes`` times in a row is forgotten (a silhouette corner, a wrong cast).
        Returns the number forgotten."""
        rows = self._rows(np.asarray(ids, dtype=np.int64))
        s = self._s
        out = np.asarray(outlier, bool)
        s.strikes[rows[~out]] = 0
        s.strikes[rows[out]] += 1
        bad = rows[s.strikes[rows] >= max_strikes]
        s.X[bad] = np.nan
        s.sigma[bad] = np.inf
        s.absolute[bad] = False
        s.n_cast[bad] = 0
        s.strikes[bad] = 0
        return len(bad)

    def _prune(self) -> None:
        """Keep at most ``max_landmarks`` rows (least recently seen go first)."""
        n = len(self._s.anchor_c)
        limit = 2 * self.max_landmarks
        if n <= limit:
            return
        order = np.argsort(-self._s.last_seen, kind="stable")[: self.max_landmarks]
        keep = np.sort(order)
        self._ids = self._ids[keep]
        self._order = None
        s = self._s
        for name in _FIELDS:
            setattr(s, name, getattr(s, name)[keep])
