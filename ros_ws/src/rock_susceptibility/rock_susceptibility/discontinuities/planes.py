"""Step (iii) of DSE: DBSCAN clusters per joint set → structural planes, and set spacing / persistence.

DBSCAN (Ester et al. 1996) is implemented on scipy's k-d tree: a point is *core* when at least ``min_pts``
points (itself included) lie within ``eps``; core points within ``eps`` of each other are connected
(connected components of a sparse graph) and border points join the cluster of their nearest core point.
For speed the neighbour search is limited to the ``max_neighbours`` nearest points, which gives the exact
core test when ``max_neighbours ≥ min_pts`` and the same clusters except in pathological cases (two cores
within eps that are not among each other's nearest ``max_neighbours`` and have no chain of nearer cores).

Clustering runs in the set frame (u, v in the plane, w along the set axis) with w scaled by
``normal_scale`` (1 = plain 3-D DBSCAN like DSE; > 1 separates parallel steps of the same set).  ``eps`` is
DSE's default: mean + 2·std of the 4th-nearest-neighbour distances of the set's points.

Co-planar clusters are merged as in DSE: with D = mean of w and σ = its std per cluster, clusters i, j
merge when |Di − Dj| / (σi + σj) ≤ ``merge_k`` (2); ``merge_gap_m`` (or ``merge_gap_eps`` × eps) also
requires the two clusters to come within that in-plane distance — without it (DSE behaviour) distant
facets that happen to be co-planar within the roughness become one "plane", which inflates areas and
undercounts planes on rough clouds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, QhullError, cKDTree

from ..orientation import normal_to_dip_dipdir

CHUNK = 200_000


def kth_neighbour_eps(xyz: NDArray, k: int = 4, n_std: float = 2.0, sample: int = 200_000, seed: int = 0) -> float:
    """DSE's DBSCAN eps [m]: mean + n_std·std of the distance to the k-th nearest neighbour (self excluded)."""
    pts = np.asarray(xyz, dtype=np.float64)
    if len(pts) <= k:
        return float("nan")
    tree = cKDTree(pts)
    q = pts
    if len(pts) > sample:
        q = pts[np.random.default_rng(seed).choice(len(pts), sample, replace=False)]
    d, _ = tree.query(q, k=k + 1, workers=2)
    dk = d[:, k]
    return float(dk.mean() + n_std * dk.std())


def dbscan(xyz: NDArray, eps: float, min_pts: int = 4, max_neighbours: int = 16) -> NDArray[np.int32]:
    """DBSCAN labels (N,) int32, -1 = noise; clusters numbered 0… by decreasing size (ties: first point)."""
    pts = np.ascontiguousarray(xyz, dtype=np.float64)
    n = len(pts)
    labels = np.full(n, -1, dtype=np.int32)
    if n == 0:
        return labels
    kk = int(min(max(max_neighbours, min_pts), n))
    tree = cKDTree(pts)
    idx_all = np.empty((n, kk), dtype=np.int32)
    dist_all = np.empty((n, kk), dtype=np.float32)
    for s in range(0, n, CHUNK):
        d, i = tree.query(pts[s : s + CHUNK], k=kk, distance_upper_bound=eps, workers=2)
        d = np.asarray(d).reshape(-1, kk)
        i = np.asarray(i).reshape(-1, kk)
        i[~np.isfinite(d)] = -1
        idx_all[s : s + CHUNK] = i
        dist_all[s : s + CHUNK] = np.where(np.isfinite(d), d, np.inf)
    valid = idx_all >= 0
    core = valid.sum(axis=1) >= min_pts
    rows = np.repeat(np.arange(n, dtype=np.int32), kk)
    cols = idx_all.reshape(-1)
    ok = valid.reshape(-1) & core[rows] & core[np.where(cols >= 0, cols, 0)]
    r, c = rows[ok], cols[ok]
    g = coo_matrix((np.ones(len(r), dtype=np.int8), (r, c)), shape=(n, n)).tocsr()
    _, comp = connected_components(g, directed=False)
    core_idx = np.flatnonzero(core)
    if len(core_idx) == 0:
        return labels
    labels[core_idx] = comp[core_idx]
    # border points: nearest core neighbour within eps
    border = np.flatnonzero(~core)
    if len(border):
        nb = idx_all[border]
        nd = dist_all[border].copy()
        is_core = np.where(nb >= 0, core[np.where(nb >= 0, nb, 0)], False)
        nd[~is_core] = np.inf
        best = np.argmin(nd, axis=1)
        has = np.isfinite(nd[np.arange(len(border)), best])
        labels[border[has]] = comp[nb[has, best[has]]]
    # renumber by decreasing size
    lab = labels[labels >= 0]
    uniq, inv, counts = np.unique(lab, return_inverse=True, return_counts=True)
    first = np.full(len(uniq), n, dtype=np.int64)
    np.minimum.at(first, inv, np.flatnonzero(labels >= 0))
    order = np.lexsort((first, -counts))
    rank = np.empty(len(uniq), dtype=np.int32)
    rank[order] = np.arange(len(uniq), dtype=np.int32)
    labels[labels >= 0] = rank[inv]
    return labels


def set_frame(axis: NDArray) -> NDArray:
    """Rotation (3, 3) whose rows are (u, v, w): w = set axis, u = strike (horizontal), v = w × u (up-dip)."""
    w = np.asarray(axis, dtype=np.float64)
    w = w / np.linalg.norm(w)
    u = np.cross([0.0, 0.0, 1.0], w)
    if np.linalg.norm(u) < 1e-9:
        u = np.array([1.0, 0.0, 0.0])
    u = u / np.linalg.norm(u)
    v = np.cross(w, u)
    return np.stack([u, v, w])


def _union_find_merge(n: int, pairs: NDArray) -> NDArray:
    if len(pairs) == 0:
        return np.arange(n)
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, comp = connected_components(g, directed=False)
    return comp


@dataclass
class Plane:
    """One structural plane (slope frame, metres).

    ``normal`` is the outward unit normal (sign of the mean of the points' outward normals); ``d_m`` is the
    offset along the set axis (``axis · centroid``) used for spacing; ``uv_box`` the (umin, umax, vmin, vmax)
    box in the set frame used for the non-persistent spacing.
    """

    set_index: int
    point_index: NDArray[np.int64]
    centroid: NDArray[np.float64]
    normal: NDArray[np.float64]
    dip_deg: float
    dip_direction_deg: float
    area_m2: float
    extent_dip_m: float
    extent_strike_m: float
    d_m: float
    sigma_m: float
    uv_box: tuple[float, float, float, float]
    dominant: bool = False

    @property
    def points(self) -> int:
        return int(len(self.point_index))


def plane_geometry(xyz: NDArray, outward: NDArray | None) -> tuple[NDArray, NDArray, float, float, float, float]:
    """(centroid, unit normal, area [m²] of the in-plane convex hull, extent along dip, along strike, rms [m])."""
    c = xyz.mean(axis=0)
    q = xyz - c
    _, _, vt = np.linalg.svd(q[: min(len(q), 200_000)], full_matrices=False)
    n = vt[2]
    if outward is not None:
        if float(np.sum(outward @ n)) < 0:
            n = -n
    elif n[2] < 0:
        n = -n
    nu = n if n[2] >= 0 else -n
    dip_vec = np.array([0.0, 0.0, -1.0]) - (-nu[2]) * nu
    if np.linalg.norm(dip_vec) < 1e-9:
        dip_vec = np.array([0.0, 1.0, 0.0])
    dip_vec /= np.linalg.norm(dip_vec)
    strike = np.cross(nu, dip_vec)
    a = q @ dip_vec
    b = q @ strike
    area = 0.0
    if len(q) >= 3:
        try:
            area = float(ConvexHull(np.c_[a, b]).volume)
        except QhullError:
            area = 0.0
    rms = float(np.sqrt(np.mean((q @ n) ** 2)))
    return c, n, area, float(np.ptp(a)), float(np.ptp(b)), rms


def cluster_set_planes(
    xyz: NDArray,
    normals: NDArray,
    point_index: NDArray,
    axis: NDArray,
    set_index: int,
    *,
    eps: float | None = None,
    eps_k: int = 4,
    eps_n_std: float = 2.0,
    min_pts: int = 4,
    normal_scale: float = 1.0,
    min_cluster_points: int = 10,
    merge_k: float = 2.0,
    merge_gap_m: float | None = None,
    merge_gap_eps: float | None = None,
) -> tuple[list[Plane], float]:
    """Structural planes of one set: DBSCAN → co-planar merge → plane geometry.

    Args:
        xyz: (M, 3) points of the set [m]; ``normals`` their (M, 3) outward normals; ``point_index`` their
            (M,) indices in the full cloud.
        axis: set axis (3,).
        eps: DBSCAN radius [m]; default DSE's mean + eps_n_std·std of the eps_k-th neighbour distance.
        min_cluster_points: clusters smaller than this are dropped (noise).
        merge_gap_m / merge_gap_eps: co-planar clusters merge only when some of their points are within this
            in-plane distance [m] (or this multiple of eps); both None = DSE (co-planar anywhere).

    Returns:
        (planes, eps used).
    """
    if len(xyz) < max(min_pts, min_cluster_points):
        return [], float("nan")
    rot = set_frame(axis)
    local = xyz @ rot.T
    if eps is None:
        eps = kth_neighbour_eps(local, eps_k, eps_n_std)
    scaled = local * np.array([1.0, 1.0, normal_scale])
    if merge_gap_m is None and merge_gap_eps is not None:
        merge_gap_m = float(merge_gap_eps) * float(eps)
    lab = dbscan(scaled, float(eps), min_pts)
    nlab = int(lab.max()) + 1 if (lab >= 0).any() else 0
    if nlab == 0:
        return [], float(eps)
    counts = np.bincount(lab[lab >= 0], minlength=nlab)
    good = np.flatnonzero(counts >= min_cluster_points)
    if len(good) == 0:
        return [], float(eps)
    sel = np.isin(lab, good)
    lab_s = lab[sel]
    w = local[sel, 2]
    cnt = np.bincount(lab_s, minlength=nlab)[good].astype(np.float64)
    dm = np.bincount(lab_s, weights=w, minlength=nlab)[good] / cnt
    d2 = np.bincount(lab_s, weights=w * w, minlength=nlab)[good] / cnt
    sig = np.sqrt(np.maximum(d2 - dm * dm, 0.0))
    # co-planar merge: sort by D, compare all pairs within a window of plausible |ΔD|
    order = np.argsort(dm)
    pairs = []
    smax = float(sig.max()) if len(sig) else 0.0
    for a_i in range(len(order)):
        i = order[a_i]
        for b_i in range(a_i + 1, len(order)):
            j = order[b_i]
            if dm[j] - dm[i] > merge_k * (sig[i] + smax):
                break
            if abs(dm[j] - dm[i]) <= merge_k * (sig[i] + sig[j]):
                pairs.append((i, j))
    pairs_arr = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    if merge_gap_m is not None and len(pairs_arr):
        trees = {}

        def _tree(ci: int) -> cKDTree:
            if ci not in trees:
                trees[ci] = cKDTree(local[lab == good[ci], :2])
            return trees[ci]

        keep_pairs = []
        for i, j in pairs_arr:
            d, _ = _tree(int(i)).query(local[lab == good[j], :2], k=1, distance_upper_bound=merge_gap_m)
            if np.isfinite(d).any():
                keep_pairs.append((i, j))
        pairs_arr = np.array(keep_pairs, dtype=np.int64).reshape(-1, 2)
    comp = _union_find_merge(len(good), pairs_arr)
    cluster_to_plane = np.full(nlab, -1, dtype=np.int64)
    cluster_to_plane[good] = comp
    plane_lab = np.where(lab >= 0, cluster_to_plane[np.maximum(lab, 0)], -1)
    planes: list[Plane] = []
    order_p = np.argsort(plane_lab, kind="stable")
    sorted_lab = plane_lab[order_p]
    starts = np.searchsorted(sorted_lab, np.arange(comp.max() + 1 if len(comp) else 0))
    ends = np.searchsorted(sorted_lab, np.arange(comp.max() + 1 if len(comp) else 0), side="right")
    for s, e in zip(starts, ends):
        if e <= s:
            continue
        members = order_p[s:e]
        pts = xyz[members]
        c, n, area, ext_dip, ext_strike, _ = plane_geometry(pts, normals[members])
        dip, dd = normal_to_dip_dipdir(n)
        loc = local[members]
        planes.append(
            Plane(
                set_index=set_index,
                point_index=np.asarray(point_index)[members].astype(np.int64),
                centroid=c,
                normal=n,
                dip_deg=float(dip),
                dip_direction_deg=float(dd),
                area_m2=area,
                extent_dip_m=ext_dip,
                extent_strike_m=ext_strike,
                d_m=float(loc[:, 2].mean()),
                sigma_m=float(loc[:, 2].std()),
                uv_box=(float(loc[:, 0].min()), float(loc[:, 0].max()), float(loc[:, 1].min()), float(loc[:, 1].max())),
            )
        )
    planes.sort(key=lambda p: (-p.points, p.d_m))
    return planes, float(eps)


def spacing_full(planes: list[Plane], min_gap_m: float = 0.0) -> tuple[float, float]:
    """Full-persistence spacing [m]: (mean, median) of the gaps between successive planes sorted along the axis.

    Every plane is treated as infinitely persistent; gaps ≤ ``min_gap_m`` are ignored (duplicates).
    """
    if len(planes) < 2:
        return float("nan"), float("nan")
    d = np.sort([p.d_m for p in planes])
    g = np.diff(d)
    g = g[g > min_gap_m]
    if len(g) == 0:
        return float("nan"), float("nan")
    return float(g.mean()), float(np.median(g))


def spacing_nonpersistent(planes: list[Plane], min_gap_m: float = 0.0) -> tuple[float, float]:
    """Non-persistent spacing [m]: per plane, the gap to the nearest plane along +axis whose (u, v) box overlaps.

    Returns (mean, median) over the planes that have such a neighbour (NaN if none).
    """
    gaps = []
    for i, p in enumerate(planes):
        best = np.inf
        for j, q in enumerate(planes):
            if i == j or q.d_m <= p.d_m + min_gap_m:
                continue
            ou = min(p.uv_box[1], q.uv_box[1]) - max(p.uv_box[0], q.uv_box[0])
            ov = min(p.uv_box[3], q.uv_box[3]) - max(p.uv_box[2], q.uv_box[2])
            if ou > 0 and ov > 0:
                best = min(best, q.d_m - p.d_m)
        if np.isfinite(best):
            gaps.append(best)
    if not gaps:
        return float("nan"), float("nan")
    return float(np.mean(gaps)), float(np.median(gaps))
