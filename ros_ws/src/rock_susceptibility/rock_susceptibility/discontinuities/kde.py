"""Axial kernel density of poles on the sphere (step (ii) of DSE, done on the sphere instead of the plane).

DSE (Riquelme et al. 2014) estimates the pole density with a planar KDE on the stereographic projection, so
a sub-vertical set whose poles straddle the primitive circle shows up as two half-peaks on opposite sides
of the net.  Here the density is computed on the unit sphere with an **axial Fisher (Watson-like) kernel**

    f(x) = 1/W · Σ_i w_i · κ / (2π (1 − e^{−2κ})) · ½ [e^{κ (x·p_i − 1)} + e^{κ (−x·p_i − 1)}]

so ±p are the same orientation and a pole near the primitive circle adds density to both "sides": a
sub-vertical set is one peak.  κ is the concentration (angular bandwidth ≈ 1/√κ rad; κ = 100 → 5.7°).
Densities are reported in multiples of the uniform density (MUD, 4π f).

For speed the poles are first binned on a near-uniform Fibonacci grid of the lower hemisphere (≈ 1°
cells), the kernel is summed over the bins, and peaks are refined on the binned poles by axial mean shift.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree


def fibonacci_hemisphere(n: int) -> NDArray[np.float64]:
    """(n, 3) near-uniform unit vectors on the lower hemisphere (z ≤ 0), including points on the primitive circle."""
    i = np.arange(n, dtype=np.float64) + 0.5
    z = -i / n  # uniform in z ∈ (-1, 0) → uniform area
    r = np.sqrt(np.clip(1.0 - z * z, 0.0, 1.0))
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def to_lower(v: NDArray[np.floating[Any]]) -> NDArray[np.float64]:
    """Axial vectors folded to the lower hemisphere (z ≤ 0)."""
    v = np.asarray(v, dtype=np.float64)
    return np.where(v[..., 2:3] > 0, -v, v)


@numba.njit(parallel=True, cache=True)
def _kernel_sum(
    x: NDArray[np.float64], c: NDArray[np.float64], w: NDArray[np.float64], kappa: float, cut: float
) -> NDArray[np.float64]:
    out = np.zeros(x.shape[0])
    for i in numba.prange(x.shape[0]):
        acc = 0.0
        for j in range(c.shape[0]):
            d = x[i, 0] * c[j, 0] + x[i, 1] * c[j, 1] + x[i, 2] * c[j, 2]
            ad = abs(d)
            if ad >= cut:
                acc += w[j] * 0.5 * (np.exp(kappa * (ad - 1.0)) + np.exp(-kappa * (ad + 1.0)))
        out[i] = acc
    return out


class BinnedPoles:
    """Poles (axial unit vectors) counted on a Fibonacci hemisphere grid of ``n_bins`` cells."""

    def __init__(
        self, poles: NDArray[np.floating[Any]], n_bins: int = 20000, weights: NDArray[np.floating[Any]] | None = None
    ) -> None:
        grid = fibonacci_hemisphere(n_bins)
        p = to_lower(poles)
        tree = cKDTree(np.vstack([grid, -grid]))
        _, idx = tree.query(p, k=1, workers=2)
        bins = np.asarray(idx) % n_bins
        w = np.ones(len(p)) if weights is None else np.asarray(weights, dtype=np.float64)
        counts = np.bincount(bins, weights=w, minlength=n_bins)
        keep = counts > 0
        self.centres: NDArray[np.float64] = grid[keep]
        self.counts: NDArray[np.float64] = np.asarray(counts[keep], dtype=np.float64)
        self.total: float = float(counts.sum())

    def density(self, x: NDArray[np.float64], kappa: float) -> NDArray[np.float64]:
        """Axial Fisher-kernel density at unit vectors ``x`` (M, 3) in multiples of uniform density (MUD).

        Bins where the kernel is below e^-30 of its peak are skipped (relative error < 1e-12).
        """
        x = np.ascontiguousarray(np.asarray(x, dtype=np.float64).reshape(-1, 3))
        norm = kappa / (2.0 * np.pi * (1.0 - np.exp(-2.0 * kappa))) * 4.0 * np.pi / max(self.total, 1e-300)
        if len(x) == 0 or len(self.centres) == 0:
            return np.zeros(len(x))
        cut = max(-1.0, 1.0 - 30.0 / kappa)
        out = _kernel_sum(x, np.ascontiguousarray(self.centres), np.ascontiguousarray(self.counts), float(kappa), cut)
        return np.asarray(out * norm, dtype=np.float64)

    def mean_shift(
        self, axis: NDArray[np.float64], kappa: float, cone_deg: float, iters: int = 20
    ) -> NDArray[np.float64]:
        """Axial mean shift from ``axis`` using kernel-weighted bins within ``cone_deg``; returns a unit axis."""
        a = np.asarray(axis, dtype=np.float64)
        a = a / np.linalg.norm(a)
        cmin = np.cos(np.radians(cone_deg))
        for _ in range(iters):
            d = self.centres @ a
            ad = np.abs(d)
            sel = ad >= cmin
            if not sel.any():
                break
            p = self.centres[sel] * np.sign(d[sel])[:, None]
            w = self.counts[sel] * np.exp(kappa * (ad[sel] - 1.0))
            t = (p * w[:, None]).T @ p
            _, v = np.linalg.eigh(t)
            new = v[:, -1]
            if new @ a < 0:
                new = -new
            if np.degrees(np.arccos(np.clip(new @ a, -1, 1))) < 1e-3:
                a = new
                break
            a = new
        return a


def axial_angle_deg(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Angle [deg] in [0, 90] between axes ``a`` (…, 3) and ``b`` (…, 3), sign-blind."""
    d = np.abs(np.sum(np.asarray(a, dtype=np.float64) * np.asarray(b, dtype=np.float64), axis=-1))
    return np.asarray(np.degrees(np.arccos(np.clip(d, 0.0, 1.0))), dtype=np.float64)


def find_peaks(
    grid: NDArray[np.float64],
    dens: NDArray[np.float64],
    min_separation_deg: float = 30.0,
    max_peaks: int = 10,
    neighbour_deg: float = 4.0,
) -> list[int]:
    """Indices of local density maxima on a hemisphere ``grid``, strongest first, ≥ ``min_separation_deg`` apart.

    Neighbourhoods are axial (a node near the primitive circle neighbours nodes on the opposite side).
    """
    both = np.vstack([grid, -grid])
    tree = cKDTree(both)
    r = 2.0 * np.sin(np.radians(neighbour_deg) / 2.0)
    nbrs = tree.query_ball_point(grid, r)
    n = len(grid)
    is_peak = np.zeros(n, dtype=bool)
    for i, lst in enumerate(nbrs):
        j = np.asarray(lst, dtype=np.int64) % n
        j = j[j != i]
        if dens[i] > 0 and (len(j) == 0 or dens[i] >= dens[j].max()):
            is_peak[i] = True
    cand = np.flatnonzero(is_peak)
    cand = cand[np.argsort(-dens[cand], kind="stable")]
    chosen: list[int] = []
    for c in cand:
        if all(axial_angle_deg(grid[c], grid[o]) >= min_separation_deg for o in chosen):
            chosen.append(int(c))
        if len(chosen) >= max_peaks:
            break
    return chosen
