"""Nearest points within a fixed radius, on numpy alone (no scipy): a uniform grid of sorted cell keys.

:class:`RadiusGrid` answers what ``scipy.spatial.cKDTree(points).query(X, k, distance_upper_bound=radius)``
answers for a radius fixed when the grid is built: the ``k`` nearest points closer than ``radius`` to each
query point, nearest first, with ``inf`` / ``len(points)`` where fewer are that close.  Built for few queries
over a large, static cloud (the field view's tap query: one pixel per tap), where loading scipy.spatial
(~41 MB resident and ~0.5 s of import, measured) and a tree per cloud costs more than it gains.

The grid's cells are ``radius`` wide, so every point closer than ``radius`` lies in the 27 cells around the
query's own; the grid holds the points' cell keys sorted and the order that sorts them, each int32 when it
fits (int64 otherwise): 8 bytes a point besides the points.  Equal distances are ordered by point index.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rock_geometry.errors import ConfigError

__all__ = ["RadiusGrid"]

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

_OFFSETS = np.stack(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1], indexing="ij"), axis=-1).reshape(-1, 3)


class RadiusGrid:
    """Points ``(N, 3)`` [m] indexed for neighbours closer than ``radius`` [m] (see the module docstring).

    The points are kept as given when they are float32 or float64 and C-contiguous (no copy: do not change them);
    float32 points (a layer file's) stay float32, and distances are computed in float64 either way."""

    def __init__(self, points: ArrayLike, radius: float) -> None:
        if not (np.isfinite(radius) and radius > 0):
            raise ConfigError(f"RadiusGrid: the radius must be a positive number of metres, got {radius}")
        a = np.asarray(points)
        self.points: NDArray[np.floating[Any]] = np.ascontiguousarray(
            a.reshape(-1, 3) if a.dtype in (np.float32, np.float64) else a.astype(np.float64).reshape(-1, 3)
        )
        if not np.all(np.isfinite(self.points)):
            raise ConfigError("RadiusGrid: the points have NaN / inf coordinates")
        self.radius = float(radius)
        n = len(self.points)
        if n == 0:
            self._lo = np.zeros(3)
            self._dims = np.ones(3, np.int64)
        else:
            self._lo = self.points.min(axis=0)
            self._dims = np.floor((self.points.max(axis=0) - self._lo) / self.radius).astype(np.int64) + 1
        n_cells = float(np.prod(self._dims.astype(np.float64)))
        if n_cells >= 2.0**62:
            raise ConfigError(f"RadiusGrid: {self._dims.tolist()} cells of {radius} m do not fit one int64 key")
        keys = self._keys(self._cells(self.points))
        index_type = np.int32 if n < 2**31 else np.int64
        self._order = np.argsort(keys, kind="stable").astype(index_type)
        self._key_type = np.int32 if n_cells < 2.0**31 else np.int64
        self._keys_sorted: NDArray[np.signedinteger[Any]] = keys[self._order].astype(self._key_type)

    def __len__(self) -> int:
        return len(self.points)

    def _cells(self, X: NDArray[np.floating[Any]]) -> I64:
        return np.floor((X - self._lo) / self.radius).astype(np.int64)

    def _keys(self, cells: I64) -> I64:
        d = self._dims
        keys: I64 = (cells[..., 0] * d[1] + cells[..., 1]) * d[2] + cells[..., 2]
        return keys

    def query(self, X: ArrayLike, k: int = 1) -> tuple[F64, I64]:
        """Distances and indices of the ``k`` nearest points closer than ``radius`` to each point of ``X``
        (``(M, 3)``, or ``(3,)`` for one): ``(M, k)`` arrays nearest first (``(M,)`` when ``k`` is 1), padded
        with ``inf`` and ``len(self)``, as ``cKDTree.query(X, k, distance_upper_bound=radius)`` gives them."""
        k = int(k)
        if k < 1:
            raise ConfigError(f"RadiusGrid.query: k must be at least 1, got {k}")
        Xa = np.asarray(X, np.float64)
        one = Xa.ndim == 1
        Xq = Xa.reshape(-1, 3)
        n = len(self.points)
        dist = np.full((len(Xq), k), np.inf)
        idx = np.full((len(Xq), k), n, np.int64)
        finite = np.all(np.isfinite(Xq), axis=1)
        if n and finite.any():
            cells = self._cells(np.where(finite[:, None], Xq, self._lo))[:, None, :] + _OFFSETS  # (M, 27, 3)
            inside = np.all((cells >= 0) & (cells < self._dims), axis=2) & finite[:, None]
            keys = self._keys(np.where(inside[..., None], cells, 0)).astype(self._key_type)
            lo = np.searchsorted(self._keys_sorted, keys, side="left")
            hi = np.where(inside, np.searchsorted(self._keys_sorted, keys, side="right"), lo)
            for m in np.flatnonzero(finite):
                spans = [self._order[a:b] for a, b in zip(lo[m], hi[m], strict=True) if b > a]
                if not spans:
                    continue
                cand = np.sort(np.concatenate(spans)).astype(np.int64)
                d = np.sqrt(np.sum((self.points[cand].astype(np.float64) - Xq[m]) ** 2, axis=1))
                near = d < self.radius
                cand, d = cand[near], d[near]
                best = np.argsort(d, kind="stable")[:k]
                dist[m, : len(best)] = d[best]
                idx[m, : len(best)] = cand[best]
        if k == 1:
            dist, idx = dist[:, 0], idx[:, 0]
        if one:
            return dist[0], idx[0]
        return dist, idx
