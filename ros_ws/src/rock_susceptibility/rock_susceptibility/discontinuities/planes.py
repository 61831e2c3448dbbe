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

``merge_rms_ratio`` adds a test on the clusters' own planes (not the set axis): a candidate pair merges only
when the plane fitted to the union of the two clusters (total least squares, from their summed moments)
has an rms residual at most ``merge_rms_ratio`` times the pooled rms of the two clusters about their own
planes.  The set-axis test alone accepts planes of one set that are a few degrees apart (their spread
along the set axis σ grows with their extent), so adjacent block faces of one set became one "plane";
two pieces of one plane pass (their union is as flat as they are), two planes tilted or offset against
each other fail.  Pairs are merged greedily, best-fitting first, and every merge re-tests the union of
the groups formed so far (no chaining of tolerances).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, QhullError, cKDTree

from rock_susceptibility.orientation import normal_to_dip_dipdir

CHUNK = 200_000

Vec = NDArray[np.float64]
Labels = NDArray[np.signedinteger[Any]]
"""Integer labels or indices (int32 from DBSCAN, int64 from numpy index functions)."""


def kth_neighbour_eps(
    xyz: NDArray[np.float64], k: int = 4, n_std: float = 2.0, sample: int = 200_000, seed: int = 0
) -> float:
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


def dbscan(xyz: NDArray[np.float64], eps: float, min_pts: int = 4, max_neighbours: int = 16) -> NDArray[np.int32]:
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


def set_frame(axis: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation (3, 3) whose rows are (u, v, w): w = set axis, u = strike (horizontal), v = w × u (up-dip)."""
    w = np.asarray(axis, dtype=np.float64)
    w = w / np.linalg.norm(w)
    u = np.cross([0.0, 0.0, 1.0], w)
    if np.linalg.norm(u) < 1e-9:
        u = np.array([1.0, 0.0, 0.0])
    u = u / np.linalg.norm(u)
    v = np.cross(w, u)
    return np.stack([u, v, w])


def _cluster_moments(
    local: NDArray[np.float64], lab: Labels, good: Labels
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Per cluster in ``good``: point count (K,), coordinate sums (K, 3) and second moments (K, 3, 3)."""
    nlab = int(lab.max()) + 1
    m = lab >= 0
    lab_m = lab[m]
    pts = local[m]
    cnt = np.bincount(lab_m, minlength=nlab)[good].astype(np.float64)
    s1 = np.stack([np.bincount(lab_m, weights=pts[:, a], minlength=nlab)[good] for a in range(3)], axis=1)
    s2 = np.empty((len(good), 3, 3))
    for a in range(3):
        for b in range(a, 3):
            v = np.bincount(lab_m, weights=pts[:, a] * pts[:, b], minlength=nlab)[good]
            s2[:, a, b] = v
            s2[:, b, a] = v
    return cnt, np.asarray(s1, dtype=np.float64), s2


def _plane_rms(cnt: NDArray[np.float64], s1: NDArray[np.float64], s2: NDArray[np.float64]) -> NDArray[np.float64]:
    """rms distance [m] of point groups to their own total-least-squares plane, from their moments."""
    c = np.asarray(cnt, dtype=np.float64)
    mean = s1 / c[..., None]
    cov = s2 / c[..., None, None] - mean[..., :, None] * mean[..., None, :]
    lam = np.linalg.eigvalsh(cov)[..., 0]
    return np.asarray(np.sqrt(np.maximum(lam, 0.0)), dtype=np.float64)


def _greedy_coplanar_merge(
    pairs: NDArray[np.int64],
    cnt: NDArray[np.float64],
    s1: NDArray[np.float64],
    s2: NDArray[np.float64],
    max_ratio: float,
    each_member: bool = False,
) -> Labels:
    """Merge candidate ``pairs`` of clusters whose union stays flat (see module doc, ``merge_rms_ratio``).

    Pairs are visited by increasing union/pooled rms ratio; each merge joins the current groups only when
    the union of those groups passes the test again, and with ``each_member`` only when each of the two groups'
    rms about the union's plane passes it as well.  Returns the group label of every cluster (K,).
    """
    k = len(cnt)
    parent = np.arange(k)
    if len(pairs) == 0:
        return parent
    i, j = pairs[:, 0], pairs[:, 1]
    own = _plane_rms(cnt, s1, s2)
    pooled = np.sqrt((cnt[i] * own[i] ** 2 + cnt[j] * own[j] ** 2) / (cnt[i] + cnt[j]))
    union = _plane_rms(cnt[i] + cnt[j], s1[i] + s1[j], s2[i] + s2[j])
    ratio = union / np.maximum(pooled, 1e-12)
    g_cnt, g_s1, g_s2 = cnt.copy(), s1.copy(), s2.copy()
    g_own = own.copy()

    def root(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = int(parent[x])
        return x

    for q in np.argsort(ratio, kind="stable"):
        if ratio[q] > max_ratio:
            break
        a, b = root(int(i[q])), root(int(j[q]))
        if a == b:
            continue
        n = g_cnt[a] + g_cnt[b]
        u1, u2 = g_s1[a] + g_s1[b], g_s2[a] + g_s2[b]
        u_rms = float(_plane_rms(np.array([n]), u1[None], u2[None])[0])
        p_rms = np.sqrt((g_cnt[a] * g_own[a] ** 2 + g_cnt[b] * g_own[b] ** 2) / n)
        if u_rms > max_ratio * max(p_rms, 1e-12):
            continue
        if each_member:
            # the union's rms is the larger group's: a small piece off its plane barely moves it, so each group
            # must lie on the union's plane too (its rms about that plane within the same bound)
            c_u, n_u = _moment_plane(n, u1, u2)
            worst = max(_rms_about(g_cnt[x], g_s1[x], g_s2[x], c_u, n_u) for x in (a, b))
            if worst > max_ratio * max(p_rms, 1e-12):
                continue
        if g_cnt[a] < g_cnt[b]:
            a, b = b, a
        parent[b] = a
        g_cnt[a], g_s1[a], g_s2[a] = n, u1, u2
        g_own[a] = u_rms
    return np.array([root(x) for x in range(k)])


def _moment_plane(
    cnt: float, s1: NDArray[np.float64], s2: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(centroid, unit normal) of the total-least-squares plane of a point group given by its moments."""
    c = s1 / cnt
    cov = s2 / cnt - c[:, None] * c[None, :]
    return c, np.linalg.eigh(cov)[1][:, 0]


def _rms_about(
    cnt: float, s1: NDArray[np.float64], s2: NDArray[np.float64], c: NDArray[np.float64], n: NDArray[np.float64]
) -> float:
    """rms distance [m] of a point group (its moments) to the plane through ``c`` with unit normal ``n``."""
    cn = float(c @ n)
    msq = float(n @ s2 @ n) / cnt - 2.0 * cn * float(s1 @ n) / cnt + cn * cn
    return math.sqrt(max(msq, 0.0))


def _fit_plane(pts: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """(centroid, unit normal, rms distance [m]) of the total-least-squares plane of ``pts`` (M, 3)."""
    c = pts.mean(axis=0)
    q = pts - c
    lam, vec = np.linalg.eigh(q.T @ q / len(q))
    return c, vec[:, 0], float(np.sqrt(max(lam[0], 0.0)))


def split_nonplanar(
    pts: NDArray[np.float64],
    normals: NDArray[np.floating[Any]],
    max_rms: float,
    eps: float,
    *,
    min_pts: int = 4,
    min_cluster_points: int = 10,
    normal_scale: float = 1.0,
    max_depth: int = 4,
    gain: float = 0.7,
) -> NDArray[np.int32]:
    """Split one DBSCAN cluster that is not one plane into planar pieces (labels (M,), -1 = dropped).

    A cluster whose rms distance to its own plane exceeds ``max_rms`` [m] is bisected: the points are
    divided by their local normals (sign of the deviation along the main axis of the normals' scatter in
    the tangent plane), then re-assigned to the nearer of the two fitted planes (10 rounds, "2-planes
    k-means"); each half is split again into its DBSCAN-connected parts (``eps``, ``min_pts``; parts
    smaller than ``min_cluster_points`` are dropped) and the parts are bisected again while they are too
    rough, at most ``max_depth`` levels.  A bisection is kept only when the point-weighted rms of the two
    halves is below ``gain`` times the rms of the cluster (else the cluster stays whole: one curved surface).

    Args:
        pts: (M, 3) points in the set frame [m] (unscaled); ``normals`` their (M, 3) local normals.
        normal_scale: scale of the third coordinate for the connectivity DBSCAN (as in clustering).
    """
    labels = np.zeros(len(pts), dtype=np.int32)
    pts = np.asarray(pts, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    todo = [(np.arange(len(pts)), 0)]
    out: list[Labels] = []
    while todo:
        idx, depth = todo.pop()
        _c, n, rms = _fit_plane(pts[idx])
        if rms <= max_rms or depth >= max_depth or len(idx) < 2 * min_cluster_points:
            out.append(idx)
            continue
        v = nrm[idx] * np.where(nrm[idx] @ n < 0, -1.0, 1.0)[:, None]
        dev = v - np.outer(v @ n, n)
        dev -= dev.mean(axis=0)
        _, _, vt = np.linalg.svd(dev[: min(len(dev), 50_000)], full_matrices=False)
        side = dev @ vt[0] > 0
        ok = True
        for _ in range(10):
            if side.sum() < min_cluster_points or (~side).sum() < min_cluster_points:
                ok = False
                break
            ca, na, _ = _fit_plane(pts[idx[side]])
            cb, nb, _ = _fit_plane(pts[idx[~side]])
            new = np.abs((pts[idx] - ca) @ na) < np.abs((pts[idx] - cb) @ nb)
            if np.array_equal(new, side):
                break
            side = new
        if not ok or side.sum() < min_cluster_points or (~side).sum() < min_cluster_points:
            out.append(idx)
            continue
        ra, rb = _fit_plane(pts[idx[side]])[2], _fit_plane(pts[idx[~side]])[2]
        if (side.sum() * ra**2 + (~side).sum() * rb**2) / len(idx) > (gain * rms) ** 2:
            out.append(idx)
            continue
        for half in (idx[side], idx[~side]):
            sub = dbscan(pts[half] * np.array([1.0, 1.0, normal_scale]), eps, min_pts)
            for lab_k in range(int(sub.max()) + 1 if (sub >= 0).any() else 0):
                part = half[sub == lab_k]
                if len(part) >= min_cluster_points:
                    todo.append((part, depth + 1))
    labels[:] = -1
    out.sort(key=lambda a: int(a.min()))
    for k, idx in enumerate(out):
        labels[idx] = k
    return labels


def _union_find_merge(n: int, pairs: NDArray[np.int64]) -> Labels:
    if len(pairs) == 0:
        return np.arange(n)
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, comp = connected_components(g, directed=False)
    return np.asarray(comp)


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
    normal: NDArray[np.floating[Any]]
    dip_deg: float
    dip_direction_deg: float
    area_m2: float
    extent_dip_m: float
    extent_strike_m: float
    d_m: float
    sigma_m: float
    uv_box: tuple[float, float, float, float]
    dominant: bool = False
    support_points: int = 0  # points on its exposure (:func:`exposure_points`); 0 = not counted: its own points

    @property
    def points(self) -> int:
        return int(len(self.point_index))

    @property
    def exposure(self) -> int:
        """Points on the plane's exposure: its own, plus the free points around it when counted."""
        return max(self.points, self.support_points)


def plane_geometry(
    xyz: NDArray[np.float64], outward: NDArray[np.floating[Any]] | None
) -> tuple[NDArray[np.float64], NDArray[np.float64], float, float, float, float]:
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
    a, b, area = dip_strike_area(q, n)
    rms = float(np.sqrt(np.mean((q @ n) ** 2)))
    return c, n, area, float(np.ptp(a)), float(np.ptp(b)), rms


def dip_strike_area(
    q: NDArray[np.float64], n: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """In-plane coordinates [m] of ``q`` (points relative to the plane's centroid) along the dip and the strike of
    the plane with unit normal ``n`` (either sign), and the area [m²] of their convex hull (0 if degenerate)."""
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
    return a, b, area


def _split_clusters(
    local: NDArray[np.float64],
    local_normals: NDArray[np.floating[Any]],
    lab: Labels,
    nlab: int,
    ratio: float,
    min_points: int,
    eps: float,
    min_pts: int,
    min_cluster_points: int,
    normal_scale: float,
) -> Labels:
    """Relabel ``lab`` with the clusters that are not one plane split (see ``split_rms_ratio``)."""
    counts = np.bincount(lab[lab >= 0], minlength=nlab)
    big = np.flatnonzero(counts >= max(min_points, 2 * min_cluster_points))
    if len(big) == 0:
        return lab
    cnt, s1, s2 = _cluster_moments(local, lab, big)
    rms = _plane_rms(cnt, s1, s2)
    max_rms = ratio * float(np.median(rms))
    out = lab.copy()
    nxt = nlab
    order = np.argsort(lab, kind="stable")
    starts = np.searchsorted(lab[order], big)
    for ci, st, r in zip(big, starts, rms):
        if r <= max_rms:
            continue
        members = order[st : st + counts[ci]]
        sub = split_nonplanar(
            local[members],
            local_normals[members],
            max_rms,
            eps,
            min_pts=min_pts,
            min_cluster_points=min_cluster_points,
            normal_scale=normal_scale,
        )
        if sub.max() <= 0:
            out[members[sub < 0]] = -1
            continue
        out[members] = np.where(sub == 0, ci, np.where(sub > 0, nxt + sub - 1, -1))
        nxt += int(sub.max())
    return out


def make_plane(
    xyz: NDArray[np.float64],
    normals: NDArray[np.floating[Any]],
    point_index: NDArray[np.int64],
    rot: NDArray[np.float64],
    set_index: int,
) -> Plane:
    """A :class:`Plane` from its points (M, 3) [m], their outward normals, cloud indices and the set frame."""
    c, n, area, ext_dip, ext_strike, _ = plane_geometry(xyz, normals)
    dip, dd = normal_to_dip_dipdir(n)
    loc = xyz @ rot.T
    return Plane(
        set_index=set_index,
        point_index=np.asarray(point_index).astype(np.int64),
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


def exposure_points(
    planes: list[Plane],
    xyz: NDArray[np.floating[Any]],
    free: NDArray[np.bool_],
    radius_m: float,
    tolerance_m: float,
    below: int,
    max_rings: int = 100,
    core_k: float = 2.0,
    *,
    normals: NDArray[np.floating[Any]] | None = None,
    other_axes: NDArray[np.floating[Any]] | None = None,
    own: NDArray[np.bool_] | None = None,
) -> None:
    """Count, for each plane under ``below`` points, the points on its exposure (``support_points``, in place).

    A cluster is the core of a plane's exposure: the points at its border (normals fitted across the edge,
    pulled off the set's cone or left as DBSCAN noise) and the thinly sampled parts of it that DBSCAN leaves
    as noise or as crumbs are missing from it, and on a small plane they are a large part of it.  The
    exposure is the cluster grown over the ``free`` points (on no plane of ``below`` points or more, of any
    set) that lie within ``tolerance_m`` of the cluster's fitted plane (or of its own rms when larger),
    ring by ring: a free point within ``radius_m`` of the cluster or of a point already taken joins, for at
    most ``max_rings`` rings.  The cluster must hold at least 1 / ``core_k`` of what the rings grow it to (the
    core of a plane's exposure; a crumb of edge points grows over far more free points than it holds), else its
    count stays its own.  Only counted: no point changes plane.  Planes of ``below`` points or more keep
    ``support_points`` 0 (their own count).

    With the local ``normals`` (N, 3) and the ``other_axes`` (K, 3) of the other sets, a point whose normal
    lies nearer one of those axes than the plane's fitted normal does not join the rings: it lies on another
    set's plane where that plane meets this one, within the tolerance of both near their intersection line
    (on the fracture-network sites such points were half to nine tenths of what the rings took, and a
    66-76-point plane counted 106-138).  With ``own`` (N,), the points carrying the set's label, the free ones
    within the tolerance of the fitted plane and within the cluster's largest extent of it join too, connected
    or not, each for the plane (of ``planes``) whose cluster lies nearest it: the plane's thinly sampled parts,
    which DBSCAN leaves as noise more than ``radius_m`` apart (a crumb beside a big plane would take the big
    plane's noise otherwise).
    """
    small = [p for p in planes if p.points < below]
    cand = np.flatnonzero(free)
    if not small or not len(cand) or not radius_m > 0:
        return
    pts = np.asarray(xyz, np.float64)
    tree = cKDTree(pts[cand])
    nrm = None if normals is None else np.asarray(normals, np.float64)[cand]
    oth = None if other_axes is None else np.asarray(other_axes, np.float64).reshape(-1, 3)
    near_other = None
    if nrm is not None and oth is not None and len(oth):
        near_other = np.abs(nrm @ oth.T).max(axis=1)
    own_c = None if own is None else np.asarray(own, bool)[cand]
    nearest_plane = None
    if own_c is not None and own_c.any():
        # each of the set's free points belongs to the plane whose cluster lies nearest it
        members = [np.asarray(q.point_index, np.int64) for q in planes]
        tag = np.repeat(np.arange(len(planes)), [len(m) for m in members])
        if len(tag):
            near_pt = cKDTree(pts[np.concatenate(members)]).query(pts[cand[own_c]])[1]
            nearest_plane = np.full(len(cand), -1, np.int64)
            nearest_plane[own_c] = tag[near_pt]
    for i, p in enumerate(planes):
        if p.points >= below:
            continue
        own_pts = pts[p.point_index]
        n = np.asarray(p.normal, np.float64)
        tol = max(tolerance_m, float(np.sqrt(np.mean(((own_pts - p.centroid) @ n) ** 2))))
        taken = np.isin(cand, p.point_index)  # the plane's own crumbs are not counted twice
        n_own_free = int(taken.sum())
        front = own_pts
        for _ in range(max_rings):
            hits = tree.query_ball_point(front, radius_m)
            near = np.unique(np.concatenate([np.asarray(h, np.int64) for h in hits]))
            near = near[~taken[near]]
            near = near[np.abs((pts[cand[near]] - p.centroid) @ n) <= tol]
            if near_other is not None and nrm is not None:  # another set's plane: never taken, never a ring
                near = near[near_other[near] <= np.abs(nrm[near] @ n)]
            if not len(near):
                break
            taken[near] = True
            front = pts[cand[near]]
        if p.points + int(taken.sum()) - n_own_free > core_k * p.points:
            # the cluster is the core of a plane's exposure, most of it; a crumb (edge points of other planes, a
            # crease) that touches more free points than it holds is not counted
            p.support_points = p.points
            continue
        if own_c is not None:
            on = np.flatnonzero(own_c & ~taken)
            if nearest_plane is not None:
                on = on[nearest_plane[on] == i]
            on = on[np.abs((pts[cand[on]] - p.centroid) @ n) <= tol]
            if len(on):
                reach = max(float(p.extent_dip_m), float(p.extent_strike_m))
                d = cKDTree(own_pts).query(pts[cand[on]], distance_upper_bound=reach)[0]
                taken[on[np.isfinite(d)]] = True
        p.support_points = p.points + int(taken.sum()) - n_own_free


def absorb_border_points(
    xyz: NDArray[np.float64],
    normals: NDArray[np.floating[Any]],
    planes: list[Plane],
    free: NDArray[np.bool_],
    axes: NDArray[np.float64],
    radius_m: float,
    rms_k: float = 2.5,
    iterations: int = 3,
) -> int:
    """Complete structural planes with the free points along their borders (in place).

    The k-NN neighbourhood of a point near a plane's edge reaches across the edge, so those points have a
    large η (not coplanar) or a blended normal and drop out of the plane: every plane loses a border band
    about one neighbourhood wide, its point count (and so the dominant-plane count) is biased low.  In each
    of ``iterations`` rounds every ``free`` point within ``radius_m`` of a plane point joins that plane when
    its distance to the plane's own fitted plane is at most ``rms_k`` times the plane's rms residual.

    Args:
        xyz: (N, 3) cloud [m]; ``normals`` (N, 3) local normals; ``free`` (N,) points that may be taken
            (not on any plane); ``axes`` (S, 3) set axes (frames of the planes' offsets).
    Returns:
        number of points absorbed; ``planes`` are rebuilt with their new members and ``free`` is updated.
    """
    if not planes or radius_m <= 0 or iterations <= 0:
        return 0
    owner = np.full(len(xyz), -1, dtype=np.int64)
    for i, p in enumerate(planes):
        owner[p.point_index] = i
    geom = []
    for p in planes:
        q = xyz[p.point_index] - p.centroid
        geom.append((p.centroid, p.normal, float(np.sqrt(np.mean((q @ p.normal) ** 2)))))
    cen = np.array([g[0] for g in geom])
    nrm = np.array([g[1] for g in geom])
    tol = rms_k * np.array([g[2] for g in geom])
    total = 0
    added: list[list[NDArray[np.float64]]] = [[] for _ in planes]
    for _ in range(iterations):
        cand = np.flatnonzero(free)
        taken = np.flatnonzero(owner >= 0)
        if len(cand) == 0 or len(taken) == 0:
            break
        tree = cKDTree(xyz[taken])
        d, j = tree.query(xyz[cand], k=1, distance_upper_bound=radius_m, workers=2)
        near = np.isfinite(d)
        cand, pl = cand[near], owner[taken[j[near]]]
        dist = np.abs(np.einsum("ij,ij->i", xyz[cand] - cen[pl], nrm[pl]))
        ok = dist <= tol[pl]
        if not ok.any():
            break
        cand, pl = cand[ok], pl[ok]
        owner[cand] = pl
        free[cand] = False
        total += len(cand)
        order = np.argsort(pl, kind="stable")
        bounds = np.searchsorted(pl[order], np.arange(len(planes) + 1))
        for i in range(len(planes)):
            if bounds[i + 1] > bounds[i]:
                added[i].append(cand[order[bounds[i] : bounds[i + 1]]])
    for i, p in enumerate(planes):
        if not added[i]:
            continue
        idx = np.concatenate([p.point_index, *added[i]])
        planes[i] = make_plane(xyz[idx], normals[idx], idx, set_frame(axes[p.set_index]), p.set_index)
    return total


def cluster_set_planes(
    xyz: NDArray[np.float64],
    normals: NDArray[np.floating[Any]],
    point_index: NDArray[np.int64],
    axis: NDArray[np.float64],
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
    merge_rms_ratio: float | None = None,
    split_rms_ratio: float | None = None,
    split_min_points: int = 100,
    chain_split_k: float | None = None,
    chain_split_parts: bool = False,
    merge_each_member: bool = False,
    cache: dict[str, Any] | None = None,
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
        merge_rms_ratio: also require the union of two clusters to fit one plane with an rms residual at
            most this multiple of their pooled own-plane rms (module doc); None or 0 = set-axis test only (DSE).
        merge_each_member: with ``merge_rms_ratio``, each of the two clusters' rms about the union's plane must
            pass the same bound (the union's rms is the larger cluster's: a small plane offset from a large one
            would pass on the union alone).
        chain_split_k: before the merge, cut clusters that chain several planes (:func:`split_chained`), with a
            RANSAC threshold of this multiple of the set's plane noise (median own-plane rms of its clusters of
            ``split_min_points`` points or more); None or 0 = off.
        split_rms_ratio: before the merge, clusters of at least ``split_min_points`` points whose rms about
            their own plane exceeds this multiple of the median rms of those clusters are split into planar
            pieces (:func:`split_nonplanar`: DBSCAN chains adjacent block faces of one set, a few degrees
            apart, into one cluster); None or 0 = off.
        cache: a dict kept between calls on the same points, axis and DBSCAN settings: the first call
            stores eps and the DBSCAN labels in it, later calls reuse them (only the merge / split differ).

    Returns:
        (planes, eps used).
    """
    if len(xyz) < max(min_pts, min_cluster_points):
        return [], float("nan")
    rot = set_frame(axis)
    local = xyz @ rot.T
    eps, lab = _dbscan_cached(local, eps, eps_k, eps_n_std, min_pts, normal_scale, cache)
    if merge_gap_m is None and merge_gap_eps is not None:
        merge_gap_m = float(merge_gap_eps) * float(eps)
    nlab = int(lab.max()) + 1 if (lab >= 0).any() else 0
    if nlab == 0:
        return [], float(eps)
    if chain_split_k:
        # the split depends only on the DBSCAN labels and these parameters: a re-clustering of the set with the
        # same cache (the planes stage's own-plane pass) reuses it (seeded RANSAC: the same labels)
        args = (float(chain_split_k), split_min_points, float(eps), min_pts, min_cluster_points, normal_scale)
        key = (*args, chain_split_parts)
        if cache is not None and cache.get("chain_key") == key and cache.get("chain_src") is lab:
            lab = cache["chain_lab"]
        else:
            src = lab
            lab = _split_chained_clusters(local, lab, nlab, *args, part_cut=chain_split_parts)
            if cache is not None:
                cache.update(chain_key=key, chain_src=src, chain_lab=lab)
        nlab = int(lab.max()) + 1 if (lab >= 0).any() else 0
        if nlab == 0:
            return [], float(eps)
    if split_rms_ratio:
        lab = _split_clusters(
            local,
            normals @ rot.T,
            lab,
            nlab,
            float(split_rms_ratio),
            split_min_points,
            float(eps),
            min_pts,
            min_cluster_points,
            normal_scale,
        )
        nlab = int(lab.max()) + 1 if (lab >= 0).any() else 0
        if nlab == 0:
            return [], float(eps)
    counts = np.bincount(lab[lab >= 0], minlength=nlab)
    good = np.flatnonzero(counts >= min_cluster_points)
    if len(good) == 0:
        return [], float(eps)
    pairs_arr = _coplanar_pairs(local[:, 2], lab, good, nlab, merge_k)
    if merge_gap_m is not None and len(pairs_arr):
        pairs_arr = _pairs_within_gap(local, lab, good, pairs_arr, merge_gap_m)
    if merge_rms_ratio:
        cnt_g, s1_g, s2_g = _cluster_moments(local, lab, good)
        comp = _greedy_coplanar_merge(pairs_arr, cnt_g, s1_g, s2_g, float(merge_rms_ratio), merge_each_member)
        comp = np.unique(comp, return_inverse=True)[1]
    else:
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
        planes.append(make_plane(xyz[members], normals[members], np.asarray(point_index)[members], rot, set_index))
    planes.sort(key=lambda p: (-p.points, p.d_m))
    return planes, float(eps)


def _split_chained_clusters(
    local: Vec,
    lab: Labels,
    nlab: int,
    k: float,
    min_points: int,
    eps: float,
    min_pts: int,
    min_cluster_points: int,
    normal_scale: float,
    part_cut: bool = False,
) -> Labels:
    """:func:`split_chained` with a RANSAC threshold of ``k`` x the median own-plane rms of the set's clusters of
    at least ``min_points`` points (the noise of this cloud on planes of this set)."""
    counts = np.bincount(lab[lab >= 0], minlength=nlab)
    big = np.flatnonzero(counts >= max(min_points, 2 * min_cluster_points))
    if len(big) == 0:
        return lab
    cnt, s1, s2 = _cluster_moments(local, lab, big)
    noise = float(np.median(_plane_rms(cnt, s1, s2)))
    return split_chained(
        local,
        lab,
        k * noise,
        eps,
        min_pts=min_pts,
        min_cluster_points=min_cluster_points,
        normal_scale=normal_scale,
        part_min_points=min_points if part_cut else 0,
    )


def _dbscan_cached(
    local: Vec,
    eps: float | None,
    eps_k: int,
    eps_n_std: float,
    min_pts: int,
    normal_scale: float,
    cache: dict[str, Any] | None,
) -> tuple[float, NDArray[np.int32]]:
    """DBSCAN eps [m] and labels of the set-frame points, from ``cache`` when it holds them."""
    if cache is not None and "lab" in cache and len(cache["lab"]) == len(local):
        return float(cache["eps"]), cache["lab"]
    if eps is None:
        eps = kth_neighbour_eps(local, eps_k, eps_n_std)
    lab = dbscan(local * np.array([1.0, 1.0, normal_scale]), float(eps), min_pts)
    if cache is not None:
        cache["eps"], cache["lab"] = float(eps), lab
    return float(eps), lab


def _coplanar_pairs(
    w_all: Vec, lab: NDArray[np.int32], good: NDArray[np.int64], nlab: int, merge_k: float
) -> NDArray[np.int64]:
    """DSE's co-planar pairs (indices into ``good``): |Di − Dj| ≤ merge_k (σi + σj) along the set axis."""
    sel = np.isin(lab, good)
    lab_s = lab[sel]
    w = w_all[sel]
    cnt = np.bincount(lab_s, minlength=nlab)[good].astype(np.float64)
    dm = np.bincount(lab_s, weights=w, minlength=nlab)[good] / cnt
    d2 = np.bincount(lab_s, weights=w * w, minlength=nlab)[good] / cnt
    sig = np.sqrt(np.maximum(d2 - dm * dm, 0.0))
    # sort by D, compare all pairs within a window of plausible |ΔD|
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
    return np.array(pairs, dtype=np.int64).reshape(-1, 2)


def _pairs_within_gap(
    local: Vec, lab: NDArray[np.int32], good: NDArray[np.int64], pairs: NDArray[np.int64], gap_m: float
) -> NDArray[np.int64]:
    """The pairs whose clusters come within ``gap_m`` [m] of each other in the plane (u, v)."""
    trees: dict[int, cKDTree] = {}
    order_c = np.argsort(lab, kind="stable")
    lab_sorted = lab[order_c]
    c_start = np.searchsorted(lab_sorted, good)
    c_end = np.searchsorted(lab_sorted, good, side="right")

    def members(ci: int) -> NDArray[np.int64]:
        return order_c[c_start[ci] : c_end[ci]]

    def tree(ci: int) -> cKDTree:
        if ci not in trees:
            trees[ci] = cKDTree(local[members(ci), :2])
        return trees[ci]

    keep_pairs = []
    for i, j in pairs:
        d, _ = tree(int(i)).query(local[members(int(j)), :2], k=1, distance_upper_bound=gap_m)
        if np.isfinite(d).any():
            keep_pairs.append((i, j))
    return np.array(keep_pairs, dtype=np.int64).reshape(-1, 2)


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


def scanline_positions(
    planes: list[Plane],
    axis: NDArray[np.float64],
    coplanar_m: float = 0.05,
    coplanar_deg: float = 2.0,
    origin: NDArray[np.float64] | None = None,
    window_deg: float = 20.0,
    window_k: float = 0.0,
    window_min_deg: float = 10.0,
    narrow: NDArray[np.bool_] | None = None,
) -> NDArray[np.float64]:
    """Positions [m] of the set's distinct planes on a scanline along ``axis`` (sorted).

    ISRM-style scanline: each plane, extended with its *own* fitted normal, crosses the line
    ``origin + t · axis`` (``origin`` = the point-weighted centroid of the planes) at
    ``t = n · (c − origin) / (n · axis)``.  The offset of a plane's centroid along the set axis (``d_m``) is not
    its position: a plane a few degrees off the set mean has a different ``d_m`` at each of its pieces.  Pieces of
    one surface (DBSCAN cuts a plane at holes and edges) count once: two planes are the same surface when each
    centroid lies within ``coplanar_m + L · tan(coplanar_deg)`` of the other's plane (``L`` the distance between
    the centroids: a normal error of ``coplanar_deg`` grows with it); a group's position is the point-weighted
    mean of its members' positions.  Planes more than ``window_deg`` off the axis are left out (extended to the
    line, a steeply tilted piece lands anywhere); with ``window_k`` > 0 so are those more than ``window_k`` x the
    set's own angular spread off it, and more than ``window_min_deg``: a piece tilted far beyond its set's scatter
    is an edge fragment or a misassigned patch, not another joint (the floor keeps a real plane a few degrees off a
    set that happens to be tight).  The spread is the larger of two: the point-weighted rms angle of the planes
    within ``window_deg`` (the big planes' scatter), and the rms angle of the *other* pieces within that first
    window, each piece one sample (the set's scatter as joints: one big plane near the axis makes the first one
    small; a piece past the first window does not widen the second).
    ``narrow`` (P,) marks pieces that may join a surface but not link two (:func:`_surface_groups`).
    """
    a = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    dev = _deviation_deg(planes, a)
    keep = dev <= window_deg
    if window_k > 0 and keep.any():
        own = max(window_k * set_spread_deg(planes, a, window_deg), window_min_deg)
        keep &= dev <= np.maximum(own, window_k * _others_rms_deg(dev, keep & (dev <= own)))
    planes = [p for p, k in zip(planes, keep) if k]
    if not planes:
        return np.zeros(0)
    c = np.array([p.centroid for p in planes], dtype=np.float64)
    n = np.array([p.normal for p in planes], dtype=np.float64)
    n = n * np.where(n @ a < 0, -1.0, 1.0)[:, None]
    w = np.array([p.points for p in planes], dtype=np.float64)
    o = (c * w[:, None]).sum(axis=0) / w.sum() if origin is None else np.asarray(origin, dtype=np.float64)
    t = np.einsum("ij,ij->i", n, c - o) / (n @ a)
    same = same_surface(c, n, coplanar_m, coplanar_deg)
    comp = _surface_groups(same, w, None if narrow is None else np.asarray(narrow, dtype=bool)[keep])
    pos = np.bincount(comp, weights=w * t) / np.bincount(comp, weights=w)
    return np.sort(pos)


def _surface_groups(
    same: NDArray[np.bool_], size: NDArray[np.float64], narrow: NDArray[np.bool_] | None
) -> NDArray[np.int64]:
    """(P,) group of each plane: the connected components of ``same`` (pieces of one surface), where a ``narrow``
    piece links no two pieces: it joins the group of the largest other piece it is the same surface as (or stays
    alone).  A strip along the edge between two planes lies within the tolerance of both; transitively it chained
    them into one position (a 115-point strip between two J1 planes 1.1 m apart on a surveyed site)."""
    link = same.copy()
    if narrow is not None and narrow.any():
        link[narrow, :] = False
        link[:, narrow] = False
        np.fill_diagonal(link, True)
    group = np.asarray(connected_components(coo_matrix(link.astype(np.int8)), directed=False)[1], dtype=np.int64)
    if narrow is not None:
        for i in np.flatnonzero(narrow):
            cand = np.flatnonzero(same[i] & ~narrow)
            if len(cand):
                group[i] = group[cand[np.argmax(size[cand])]]
    return np.asarray(np.unique(group, return_inverse=True)[1], dtype=np.int64)


def _others_rms_deg(dev: NDArray[np.float64], within: NDArray[np.bool_]) -> NDArray[np.float64]:
    """(P,) for each plane, the rms of the ``within`` planes' deviations ``dev`` [deg] but its own, each plane one
    sample (0 when no other plane is within)."""
    d2 = np.where(within, dev**2, 0.0)
    n = int(within.sum()) - within.astype(np.int64)
    return np.asarray(np.sqrt(np.where(n > 0, (d2.sum() - d2) / np.maximum(n, 1), 0.0)), dtype=np.float64)


def _deviation_deg(planes: list[Plane], axis: NDArray[np.float64]) -> NDArray[np.float64]:
    """(P,) angle [deg] between each plane's fitted normal and the unit ``axis`` (axial: either sign)."""
    cos_a = np.array([abs(float(np.asarray(p.normal, dtype=np.float64) @ axis)) for p in planes], dtype=np.float64)
    return np.asarray(np.degrees(np.arccos(np.minimum(cos_a, 1.0))), dtype=np.float64)


def set_spread_deg(planes: list[Plane], axis: NDArray[np.float64], window_deg: float = 20.0) -> float:
    """A set's own angular spread [deg]: the point-weighted rms angle between ``axis`` and the fitted normals of the
    planes within ``window_deg`` of it (NaN when none is)."""
    a = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    dev = _deviation_deg(planes, a)
    keep = dev <= window_deg
    if not keep.any():
        return float("nan")
    w = np.array([p.points for p in planes], dtype=np.float64)[keep]
    return math.sqrt(float((w * dev[keep] ** 2).sum() / w.sum()))


def narrow_set_planes(
    strips: list[Plane], xyz: NDArray[np.floating[Any]], axis: NDArray[np.float64], max_off_deg: float
) -> list[Plane]:
    """The edge strips (:func:`edge_strips`) that are narrow exposures of one of the set's own planes, each with the
    normal it can be given: perpendicular to its long axis and nearest the set ``axis``.

    A strip narrower than its points' normal neighbourhoods fixes only its long direction (the first principal
    axis of its points); its tilt about that direction is the rounded section's, not the plane's.  A strip of one
    of the set's planes runs within that plane, so its long axis lies within the plane's own deviation of the set's
    mean plane (the plane through the origin normal to ``axis``): here within ``max_off_deg``.  A rounded crease
    between two planes runs along their intersection, whose direction is unrelated to this set's plane (on the
    surveyed chain sites, a 223-point crease strip along another set's plane lay 7.7 deg off a set scattering
    5.3 deg; a 385-point strip that is one true plane's whole 0.12 m wide exposure lay 1.6 deg off).
    """
    a = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    sin_max = math.sin(math.radians(max_off_deg))
    out: list[Plane] = []
    for p in strips:
        q = np.asarray(xyz, dtype=np.float64)[p.point_index]
        if len(q) < 3:
            continue
        q = q - q.mean(axis=0)
        long = np.linalg.svd(q[: min(len(q), 200_000)], full_matrices=False)[2][0]
        if abs(float(long @ a)) > sin_max:  # the long axis leaves the set's plane: a crease, not a plane of the set
            continue
        n = a - float(a @ long) * long
        n = n / np.linalg.norm(n)
        if float(n @ np.asarray(p.normal, dtype=np.float64)) < 0:
            n = -n
        out.append(replace(p, normal=n))
    return out


def creases_between_other_sets(
    strips: list[Plane],
    xyz: NDArray[np.floating[Any]],
    planes: list[Plane],
    set_index: int,
    radius_m: float,
    min_points: int,
    min_share: float,
) -> NDArray[np.bool_]:
    """(P,) True for the edge strips that run between planes of two other sets: within ``radius_m`` [m] of their
    points lie points of ``planes`` (of ``min_points`` or more) of at least two sets other than ``set_index``, each
    set with at least ``min_share`` x the strip's point count.  A rounded crease touches the two planes it rounds
    along its whole length; when neither is this set's, the strip is their edge, whatever its direction.  Stray
    contacts of a third set are few (on the chain sites at most 0.17 x a strip's points, the sides 0.37-3.2 x)."""
    out = np.zeros(len(strips), dtype=bool)
    if not strips or radius_m <= 0:
        return out
    owner = np.full(len(xyz), -1, dtype=np.int64)
    for p in planes:
        if p.set_index != set_index and p.points >= min_points:
            owner[p.point_index] = p.set_index
    taken = np.flatnonzero(owner >= 0)
    if len(taken) == 0:
        return out
    pts = np.asarray(xyz, dtype=np.float64)  # once: a float32 cloud would be copied again for every strip
    tree = cKDTree(pts[taken])
    for i, p in enumerate(strips):
        near = tree.query_ball_point(pts[p.point_index], radius_m)
        hit = np.unique(np.concatenate([np.asarray(n, dtype=np.int64) for n in near]))
        if len(hit) == 0:
            continue
        _, cnt = np.unique(owner[taken[hit]], return_counts=True)
        out[i] = int(np.count_nonzero(cnt >= min_share * p.points)) >= 2
    return out


def same_surface(
    centroids: NDArray[np.float64], normals: NDArray[np.float64], coplanar_m: float, coplanar_deg: float
) -> NDArray[np.bool_]:
    """(P, P) True where two planes are pieces of one surface (the scanline's co-planarity test).

    Planes i and j are one surface when each centroid lies within ``coplanar_m + L · tan(coplanar_deg)`` [m] of the
    other's plane, ``L`` the distance between the centroids (a normal error of ``coplanar_deg`` grows with it).

    Args:
        centroids: (P, 3) plane centroids [m].
        normals: (P, 3) unit plane normals (either sign).
        coplanar_m: offset tolerance [m].
        coplanar_deg: normal tolerance [deg].
    """
    c = np.asarray(centroids, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    diff = c[None, :, :] - c[:, None, :]  # diff[i, j] = c_j - c_i
    dist_ij = np.abs(np.einsum("ik,ijk->ij", n, diff))  # c_j from plane i
    tol = coplanar_m + np.linalg.norm(diff, axis=2) * math.tan(math.radians(coplanar_deg))
    return np.asarray(np.maximum(dist_ij, dist_ij.T) <= tol)


def neighbourhood_radius(xyz: NDArray[np.floating[Any]], k: int, seed: int = 0, sample: int = 3_000) -> float:
    """Median distance [m] from a point to its ``k``-th nearest neighbour: the radius of the neighbourhoods the local
    normals were fitted on (seeded sample of ``sample`` query points)."""
    n = len(xyz)
    if n <= k:
        return float("nan")
    q = xyz if n <= sample else xyz[np.random.default_rng(seed).choice(n, sample, replace=False)]
    d, _ = cKDTree(xyz).query(q, k=k + 1)
    return float(np.median(d[:, -1]))


def plane_width_m(xyz: NDArray[np.floating[Any]]) -> float:
    """Width [m] of a cluster across its long in-plane axis: sqrt(12) x the second principal standard deviation (the
    full width of a uniform strip)."""
    if len(xyz) < 3:
        return 0.0
    q = np.asarray(xyz, dtype=np.float64)
    q = q - q.mean(axis=0)
    sv = np.linalg.svd(q[: min(len(q), 200_000)], compute_uv=False) / math.sqrt(min(len(q), 200_000))
    return float(math.sqrt(12.0) * sv[1])


def edge_strips(
    planes: list[Plane],
    xyz: NDArray[np.floating[Any]],
    axis: NDArray[np.float64],
    min_width_m: float,
    max_deg: float,
) -> NDArray[np.bool_]:
    """(P,) True for the clusters that are edge strips, not planes of the set: narrower than ``min_width_m`` (every
    point's normal neighbourhood then straddles the crease it lies on) and with a fitted normal more than
    ``max_deg`` off the set ``axis`` (a strip's fitted plane is the rounded crease's, between two sets).

    On the surveyed fracture-network sites (3 cm edge smoothing) such strips, 135-540 points along the crease
    between another set's plane and its neighbour, 12-27 deg off the axis, took 1-4 extra positions on the
    scanline and halved the spacing of the set (docs/validation/discontinuities.md).
    """
    a = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    cos_max = math.cos(math.radians(max_deg))
    out = np.zeros(len(planes), dtype=bool)
    for i, p in enumerate(planes):
        if abs(float(np.asarray(p.normal, dtype=np.float64) @ a)) < cos_max:
            out[i] = plane_width_m(xyz[p.point_index]) < min_width_m
    return out


def nearer_other_set(
    planes: list[Plane], axis: NDArray[np.float64], other_axes: NDArray[np.float64]
) -> NDArray[np.bool_]:
    """(P,) True for the clusters whose fitted normal lies nearer (axially) one of ``other_axes`` (K, 3) than the set
    ``axis``: their points joined the set one by one by their local normals, but the plane they make is another
    set's (a rough or rounded plane of a set 20-30 deg away; on a surveyed fracture-network site, three such
    1.1-1.6 k-point clusters 19-20 deg off J1 and 2 deg off J3 took positions on J1's scanline)."""
    out = np.zeros(len(planes), dtype=bool)
    oth = np.asarray(other_axes, dtype=np.float64).reshape(-1, 3)
    if not len(planes) or not len(oth):
        return out
    a = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    oth = oth / np.linalg.norm(oth, axis=1, keepdims=True)
    n = np.array([np.asarray(p.normal, dtype=np.float64) for p in planes])
    own = np.abs(n @ a)
    best_other = np.abs(n @ oth.T).max(axis=1)
    out[:] = best_other > own
    return out


def spacing_scanline(
    planes: list[Plane],
    axis: NDArray[np.float64],
    coplanar_m: float = 0.05,
    coplanar_deg: float = 2.0,
    window_deg: float = 20.0,
    window_k: float = 0.0,
    window_min_deg: float = 10.0,
    narrow: NDArray[np.bool_] | None = None,
) -> tuple[float, float, int]:
    """Scanline spacing [m] of a set: (mean, median) of the gaps between its distinct planes' positions on a
    scanline along ``axis`` (:func:`scanline_positions`), and the number of distinct planes.

    Every gap counts, however small: the positions are already distinct surfaces (pieces of one are grouped), and
    two planes a few degrees apart can cross the line centimetres apart.  Dropping such a gap but keeping both
    planes gave neither one plane nor two (a surveyed fracture-network site: two J4 planes 3 cm apart on the line,
    +32 %)."""
    pos = scanline_positions(
        planes,
        axis,
        coplanar_m,
        coplanar_deg,
        window_deg=window_deg,
        window_k=window_k,
        window_min_deg=window_min_deg,
        narrow=narrow,
    )
    g = np.diff(pos)
    if len(g) == 0:
        return float("nan"), float("nan"), len(pos)
    return float(g.mean()), float(np.median(g)), len(pos)


def ransac_plane(pts: NDArray[np.float64], threshold: float, iterations: int = 200, seed: int = 0) -> NDArray[np.bool_]:
    """Inliers (M,) of the best plane through ``pts`` (M, 3) by RANSAC: the plane of three random points with the
    most points within ``threshold`` [m], refitted (total least squares) on its inliers once.  Seeded."""
    rng = np.random.default_rng(seed)
    best = np.zeros(len(pts), dtype=bool)
    if len(pts) < 3:
        return best
    sample = pts if len(pts) <= 20_000 else pts[rng.choice(len(pts), 20_000, replace=False)]
    best_count = -1
    best_plane = (pts[0], np.array([0.0, 0.0, 1.0]))
    for _ in range(iterations):
        a, b, c = sample[rng.choice(len(sample), 3, replace=False)]
        n = np.cross(b - a, c - a)
        norm = float(np.linalg.norm(n))
        if norm < 1e-12:
            continue
        n /= norm
        count = int(np.sum(np.abs((sample - a) @ n) <= threshold))
        if count > best_count:
            best_count, best_plane = count, (a, n)
    a, n = best_plane
    best = np.abs((pts - a) @ n) <= threshold
    if best.sum() >= 3:
        c, n2, _ = _fit_plane(pts[best])
        best = np.abs((pts - c) @ n2) <= threshold
    return best


def split_chained(
    local: NDArray[np.float64],
    lab: Labels,
    threshold: float,
    eps: float,
    *,
    min_pts: int = 4,
    min_cluster_points: int = 10,
    normal_scale: float = 1.0,
    keep_share: float = 0.9,
    max_depth: int = 3,
    seed: int = 0,
    part_min_points: int = 0,
) -> Labels:
    """Split DBSCAN clusters that chain several planes (set frame ``local``; labels in and out, -1 = noise).

    DBSCAN joins two planes of a set where they meet (a few degrees apart, their points within eps).  A cluster
    whose RANSAC plane (:func:`ransac_plane`, ``threshold`` [m]) holds less than ``keep_share`` of it is cut: the
    inliers' and the rest's DBSCAN-connected parts become clusters (parts under ``min_cluster_points`` are
    noise), and each part is tested again, at most ``max_depth`` levels.  With ``part_min_points`` > 0 a cluster
    whose RANSAC plane holds ``keep_share`` or more is still cut when its outliers hold a DBSCAN-connected part of
    ``part_min_points`` or more: a plane of its own chained to a much larger one (a small plane is a few percent of
    the large plane it meets).  Only those parts leave (each tested again); the inliers and the smaller outlier
    parts (roughness, border points) stay one cluster.
    """
    out = np.full(len(lab), -1, dtype=np.int64)
    nxt = 0
    scale = np.array([1.0, 1.0, normal_scale])
    todo = [(np.flatnonzero(lab == c), 0) for c in range(int(lab.max()) + 1 if (lab >= 0).any() else 0)]
    while todo:
        idx, depth = todo.pop()
        if len(idx) < min_cluster_points:
            continue
        inl = ransac_plane(local[idx], threshold, seed=seed + nxt) if len(idx) >= 2 * min_cluster_points else None
        if inl is not None and depth < max_depth and inl.mean() >= keep_share and part_min_points > 0:
            parts = _large_parts(local[idx[~inl]] * scale, eps, min_pts, part_min_points)
            if parts:
                rest = np.ones(len(idx), dtype=bool)
                for part in parts:
                    sel = np.flatnonzero(~inl)[part]
                    rest[sel] = False
                    todo.append((idx[sel], depth + 1))
                out[idx[rest]] = nxt
                nxt += 1
                continue
        if inl is None or depth >= max_depth or inl.mean() >= keep_share:
            out[idx] = nxt
            nxt += 1
            continue
        for part in (idx[inl], idx[~inl]):
            sub = dbscan(local[part] * scale, eps, min_pts)
            for k in range(int(sub.max()) + 1 if (sub >= 0).any() else 0):
                todo.append((part[sub == k], depth + 1))
    return out


def _large_parts(pts: NDArray[np.float64], eps: float, min_pts: int, min_points: int) -> list[NDArray[np.int64]]:
    """Indices of the DBSCAN-connected parts of ``pts`` (scaled set frame) with at least ``min_points`` points."""
    if len(pts) < min_points:
        return []
    sub = dbscan(pts, eps, min_pts)
    if not (sub >= 0).any():
        return []
    cnt = np.bincount(sub[sub >= 0])
    return [np.flatnonzero(sub == k) for k in np.flatnonzero(cnt >= min_points)]
