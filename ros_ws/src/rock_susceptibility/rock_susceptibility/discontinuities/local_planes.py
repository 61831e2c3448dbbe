"""Step (i) of DSE (paper §2.2; Riquelme et al. 2014): per-point local plane from the k nearest neighbours.

For every point the k nearest neighbours (plus the point) are fitted with PCA; the eigenvector of the
smallest eigenvalue is the local normal and the coplanarity η = λ3 / (λ1 + λ2 + λ3) ∈ [0, 1/3] measures how
flat the neighbourhood is (0 = perfectly planar).  Points with η ≤ ``eta_max`` are *coplanar* and take part
in the set analysis.

Outward orientation
-------------------
A PCA normal has no sign, and a cliff has no single "up" (overhang roofs face down, side walls face
sideways).  Normals are oriented in two scales:

1. A **large-scale surface normal field**: the cloud is reduced to voxel centroids of size
   ``coarse_radius / 2``; each centroid gets the PCA normal of the centroids within ``coarse_radius``,
   signed to agree with a global outward direction ``g``.  ``g`` is ``outward_hint`` when given (a vector
   pointing from the rock into the air, e.g. towards the UAV), else the smallest principal axis of the whole
   cloud signed so that g_z ≥ 0 (a slope face that dips less than 90° faces the sky).
2. Each point's local normal is signed to agree with ``g`` where the large-scale surface is within
   ``wrap_deg`` (60°) of ``g`` — exact for any facet less than 90° from ``g``, i.e. for every facet of a
   cliff that is a height field over its main face (overhang roofs included) — and with the large-scale
   normal of its voxel where the surface wraps further round (corners, ridges, the back of a pinnacle).

A per-point (N, 3) ``outward_hint`` skips both steps.  Limits: in wrapped regions, facets whose outward
normal is more than 90° from the large-scale normal are flipped; a main face that overhangs as a whole
(dip > 90°) needs ``outward_hint``.  Dip and dip direction do not depend on the
sign (:func:`rock_susceptibility.orientation.normal_to_dip_dipdir`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from rock_geometry.errors import ConfigError
from rock_susceptibility.orientation import normal_to_dip_dipdir

CHUNK = 200_000
"""Points per k-NN query chunk (bounds the memory of the neighbour arrays)."""


@dataclass
class LocalPlanes:
    """Per-point local planes (slope frame).

    Attributes:
        normal: (N, 3) float32 unit outward normals.
        dip_deg: (N,) float32 dip [deg].
        dip_direction_deg: (N,) float32 dip direction [deg], clockwise from north.
        eta: (N,) float32 coplanarity λ3 / (λ1 + λ2 + λ3).
        coplanar: (N,) bool, η ≤ eta_max.
    """

    normal: NDArray[np.float32]
    dip_deg: NDArray[np.float32]
    dip_direction_deg: NDArray[np.float32]
    eta: NDArray[np.float32]
    coplanar: NDArray[np.bool_]

    def __len__(self) -> int:
        return int(self.normal.shape[0])


@numba.njit(parallel=True, cache=True)
def _pca_normals(
    xyz: NDArray[np.float64], nbr: NDArray[np.int64], offset: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Normal (smallest-eigenvalue eigenvector) and η of each neighbourhood row of ``nbr``."""
    n, k = nbr.shape
    normals = np.empty((n, 3), dtype=np.float64)
    eta = np.empty(n, dtype=np.float64)
    for i in numba.prange(n):
        m0 = 0.0
        m1 = 0.0
        m2 = 0.0
        for j in range(k):
            q = nbr[i, j]
            m0 += xyz[q, 0] - offset[i, 0]
            m1 += xyz[q, 1] - offset[i, 1]
            m2 += xyz[q, 2] - offset[i, 2]
        m0 /= k
        m1 /= k
        m2 /= k
        c = np.zeros((3, 3))
        for j in range(k):
            q = nbr[i, j]
            a = xyz[q, 0] - offset[i, 0] - m0
            b = xyz[q, 1] - offset[i, 1] - m1
            d = xyz[q, 2] - offset[i, 2] - m2
            c[0, 0] += a * a
            c[0, 1] += a * b
            c[0, 2] += a * d
            c[1, 1] += b * b
            c[1, 2] += b * d
            c[2, 2] += d * d
        c[1, 0] = c[0, 1]
        c[2, 0] = c[0, 2]
        c[2, 1] = c[1, 2]
        w, v = np.linalg.eigh(c)
        s = w[0] + w[1] + w[2]
        eta[i] = max(w[0], 0.0) / s if s > 0 else 1.0
        normals[i, 0] = v[0, 0]
        normals[i, 1] = v[1, 0]
        normals[i, 2] = v[2, 0]
    return normals, eta


def pca_normals(
    xyz: NDArray[np.float64], k: int, *, workers: int = 2, chunk: int = CHUNK
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Unsigned PCA normals (N, 3) float64 and coplanarity η (N,) of the k nearest neighbours (+ the point)."""
    xyz = np.ascontiguousarray(xyz, dtype=np.float64)
    n = len(xyz)
    kk = min(k + 1, n)
    tree = cKDTree(xyz, leafsize=32, balanced_tree=False, compact_nodes=False)
    normals = np.empty((n, 3))
    eta = np.empty(n)
    for s in range(0, n, chunk):
        e = min(s + chunk, n)
        _, idx = tree.query(xyz[s:e], k=kk, workers=workers)
        idx = np.asarray(idx, dtype=np.int64).reshape(e - s, kk)
        normals[s:e], eta[s:e] = _pca_normals(xyz, idx, xyz[s:e])
    return normals, eta


def global_outward(
    xyz: NDArray[np.float64], hint: NDArray[np.float64] | None = None, rng_seed: int = 0
) -> NDArray[np.float64]:
    """Global outward direction (3,): ``hint`` normalised, else the cloud's smallest principal axis with z ≥ 0."""
    if hint is not None:
        return hint / np.linalg.norm(hint)
    rng = np.random.default_rng(rng_seed)
    sub = xyz[rng.choice(len(xyz), size=min(len(xyz), 200_000), replace=False)] if len(xyz) > 200_000 else xyz
    c = np.cov((sub - sub.mean(axis=0)).T)
    _, v = np.linalg.eigh(c)
    g = v[:, 0]
    return -g if g[2] < 0 else g


def coarse_normal_field(
    xyz: NDArray[np.float64], g: NDArray[np.float64], coarse_radius: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Large-scale outward normals: per point, the normal of its voxel's centroid neighbourhood (signed by ``g``).

    Returns:
        (N, 3) float64 large-scale outward normal per point, and the (V, 3) voxel centroids.
    """
    vox = coarse_radius / 2.0
    ijk = np.floor((xyz - xyz.min(axis=0)) / vox).astype(np.int64)
    _, inv, counts = np.unique(ijk, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    cent = np.zeros((len(counts), 3))
    np.add.at(cent, inv, xyz)
    cent /= counts[:, None]
    if len(cent) < 4:
        return np.tile(g, (len(xyz), 1)), cent
    tree = cKDTree(cent)
    kq = min(len(cent), 40)
    d, idx = tree.query(cent, k=kq)
    idx = np.asarray(idx).reshape(len(cent), kq)
    d = np.asarray(d).reshape(len(cent), kq)
    # restrict to the radius; keep at least 4 neighbours
    far = d > coarse_radius
    far[:, :4] = False
    idx = np.where(far, idx[:, :1], idx)
    cn, _ = _pca_normals(cent, idx.astype(np.int64), cent)
    flip = cn @ g < 0
    cn[flip] *= -1
    return cn[inv], cent


def local_planes(
    xyz: ArrayLike,
    k: int = 30,
    eta_max: float = 0.2,
    outward_hint: ArrayLike | None = None,
    *,
    coarse_radius: float | None = None,
    wrap_deg: float = 60.0,
    workers: int = 2,
) -> LocalPlanes:
    """Local plane per point: k-NN PCA normal (outward), dip / dip direction and coplanarity.

    Args:
        xyz: (N, 3) point coordinates [m] in the slope frame (x east, y north, z up).
        k: neighbours per point (DSE default 30).
        eta_max: coplanarity tolerance; points with η = λ3/(λ1+λ2+λ3) ≤ eta_max are coplanar (default 0.2).
        outward_hint: None, a (3,) vector pointing out of the rock (e.g. towards the survey viewpoint), or a
            (N, 3) per-point outward reference (see the module docstring for the orientation method).
        coarse_radius: radius [m] of the large-scale surface used to sign the normals; default
            max(1 m, 8 % of the cloud's bounding-box diagonal).
        wrap_deg: where the large-scale surface normal is more than this angle [deg] from the global outward
            direction, normals are signed by the large-scale normal instead of the global direction.
        workers: threads of the k-NN query.

    Returns:
        :class:`LocalPlanes`.
    """
    pts = np.ascontiguousarray(xyz, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ConfigError(f"local_planes: xyz must be (N, 3), got {pts.shape}")
    if len(pts) < 4:
        raise ConfigError(f"local_planes: need at least 4 points, got {len(pts)}")
    if not k >= 3:
        raise ConfigError(f"local_planes: k must be ≥ 3, got {k}")
    if not 0 < eta_max <= 1.0 / 3.0 + 1e-9:
        raise ConfigError(f"local_planes: eta_max must be in (0, 1/3], got {eta_max}")
    normals, eta = pca_normals(pts, k, workers=workers)
    hint = None if outward_hint is None else np.asarray(outward_hint, dtype=np.float64)
    if hint is not None and hint.shape == pts.shape:
        ref = hint
    else:
        if hint is not None and hint.shape != (3,):
            raise ConfigError(f"local_planes: outward_hint must be (3,) or {pts.shape}, got {hint.shape}")
        g = global_outward(pts, hint)
        if coarse_radius is None:
            diag = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))
            coarse_radius = max(1.0, 0.08 * diag)
        coarse, _ = coarse_normal_field(pts, g, float(coarse_radius))
        # height-field-like parts (large-scale surface within wrap_deg of g) are signed by g itself, which is
        # exact for facets up to 90° from g; where the surface wraps away (corners, ridges) use the coarse field
        wrapped = coarse @ g < np.cos(np.radians(wrap_deg))
        ref = np.where(wrapped[:, None], coarse, g[None, :])
    flip = np.einsum("ij,ij->i", normals, ref) < 0
    normals[flip] *= -1
    dip, dd = normal_to_dip_dipdir(normals)
    return LocalPlanes(
        normal=normals.astype(np.float32),
        dip_deg=dip.astype(np.float32),
        dip_direction_deg=dd.astype(np.float32),
        eta=eta.astype(np.float32),
        coplanar=eta <= eta_max,
    )
