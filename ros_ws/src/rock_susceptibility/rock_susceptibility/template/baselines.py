"""ALL and CENTER baseline templates (paper §3.1, figure 15).

Both take the mesh edges visible from the initial pose that a model-based tracker
would extract with the paper's two parameters:

- **normal threshold** (crease angle, ``normal_threshold_deg`` [deg]): an inner edge
  whose two faces' normals differ by at least this angle;
- **Laplace threshold** (``laplace_mm`` [mm]): an occluding contour (one face towards
  the camera, the other away, or a mesh border) where the rendered depth just beyond
  the edge jumps by at least this much.

ALL keeps every such edge in the field of view; CENTER only those whose midpoint
projects into the central ``center_fraction`` of the image (width and height).
Visibility is a depth test against the rendered z-depth.  Connected edges are
chained and simplified (Douglas–Peucker) like the Pro-SP contours.

Both tests read face normals.  On a surveyed mesh (a Poisson surface of a noisy cloud,
triangles a few centimetres across) two neighbouring triangles of one flat face differ
by 8° in the median and by 30° on one edge in twenty, so the per-triangle test marks
noise all over the faces (issue 29: the chain's ALL / CENTER never initialised, while
the same strategies on the exact mesh tracked).  The normals are therefore first
denoised at the mesh's own resolution by bilateral normal filtering
(:func:`filter_normals`, Zheng et al. 2011): each face normal becomes the area- and
distance-weighted mean of the normals within ``normal_filter_edges`` median mesh edges,
weighted down where they differ by more than ``normal_filter_sigma_deg`` — a flat noisy
face becomes flat, a crease between two faces stays sharp.  ``normal_filter_edges: 0``
is the per-triangle test.
"""

from __future__ import annotations

import itertools
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from rock_susceptibility.template.geometry import MeshTopology, chain_edges, douglas_peucker
from rock_susceptibility.template.prosp import EdgeSet
from rock_susceptibility.template.views import project_points

__all__ = ["BaselineParams", "extract_baseline", "filter_normals"]


@dataclass
class BaselineParams:
    """Knobs of the ALL / CENTER extraction."""

    laplace_mm: float = 12.0
    normal_threshold_deg: float = 30.0
    center_fraction: float = 0.5
    depth_tol_m: float = 0.03
    simplify_tol_m: float = 0.01
    min_polyline_m: float = 0.0
    normal_filter_edges: float = 3.0
    normal_filter_sigma_deg: float = 15.0
    normal_filter_iterations: int = 2

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None) -> BaselineParams:
        d = dict(d or {})
        return cls(**{k: d[k] for k in cls.__dataclass_fields__ if k in d})


def _sample_depth(depth: NDArray[np.floating[Any]], uv: NDArray[np.float64]) -> NDArray[np.float64]:
    h, w = depth.shape
    u = np.clip(np.rint(uv[:, 0]).astype(np.int64), 0, w - 1)
    v = np.clip(np.rint(uv[:, 1]).astype(np.int64), 0, h - 1)
    return depth[v, u].astype(np.float64)


def filter_normals(
    vertices: NDArray[np.float64],
    faces: NDArray[np.int64],
    normals: NDArray[np.floating[Any]],
    radius_m: float,
    sigma_deg: float,
    iterations: int,
    faces_of_interest: NDArray[np.int64] | None = None,
) -> NDArray[np.float64]:
    """Bilateral filtering of face normals (F, 3): ``iterations`` passes of ``n_i <- normalise(sum_j a_j w_s w_r n_j)``
    over the faces ``j`` whose centroids lie within ``radius_m`` [m] of face ``i``'s, with ``a_j`` the face area,
    ``w_s = exp(-d^2 / (2 (radius_m / 2)^2))`` and ``w_r = exp(-|n_i - n_j|^2 / (2 s^2))``, ``s = 2 sin(sigma / 2)``
    (the chord of ``sigma_deg``).  Only the faces within ``iterations`` radii of ``faces_of_interest`` (all: None) are
    filtered; the rest keep their normals.  Degenerate faces ((0, 0, 0) normals) stay (0, 0, 0)."""
    n = np.asarray(normals, np.float64).copy()
    if radius_m <= 0 or iterations <= 0 or len(faces) == 0:
        return n
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    c = v[f].mean(axis=1)
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    tree = cKDTree(c)
    if faces_of_interest is None:
        rows = np.arange(len(f))
    else:  # the faces whose filtered normal reaches the faces of interest after `iterations` passes
        near = tree.query_ball_point(c[np.unique(faces_of_interest)], (iterations + 1) * radius_m)
        rows = np.unique(np.concatenate([np.asarray(x, np.int64) for x in near])) if len(near) else np.zeros(0, int)
    if len(rows) == 0:
        return n
    pairs = tree.query_ball_point(c[rows], radius_m)
    cnt = np.fromiter((len(p) for p in pairs), np.int64, len(pairs))
    ii = np.repeat(rows, cnt)
    jj = np.concatenate([np.asarray(p, np.int64) for p in pairs])
    d2 = np.einsum("ij,ij->i", c[ii] - c[jj], c[ii] - c[jj])
    w_s = area[jj] * np.exp(-d2 / (2.0 * (0.5 * radius_m) ** 2))
    s = 2.0 * np.sin(np.radians(sigma_deg) / 2.0)
    valid = np.linalg.norm(n, axis=1) > 0.5
    for _ in range(int(iterations)):
        dn = n[ii] - n[jj]
        w = w_s * np.exp(-np.einsum("ij,ij->i", dn, dn) / (2.0 * s * s)) * valid[jj]
        acc = np.zeros((len(n), 3))
        np.add.at(acc, ii, w[:, None] * n[jj])
        norm = np.linalg.norm(acc[rows], axis=1, keepdims=True)
        upd = valid[rows, None] & (norm > 1e-12)
        n[rows] = np.where(upd, acc[rows] / np.where(norm > 1e-12, norm, 1.0), n[rows])
    return n


def extract_baseline(
    vertices: NDArray[np.float64],
    faces: NDArray[np.int64],
    topo: MeshTopology,
    K: NDArray[np.float64],
    width: int,
    height: int,
    T_slope_camera: NDArray[np.float64],
    depth: NDArray[np.floating[Any]],
    kind: str,
    params: BaselineParams,
) -> EdgeSet:
    """ALL (``kind="ALL"``) or CENTER edges visible from ``T_slope_camera``; ``depth`` rendered with ``K``."""
    v = np.asarray(vertices, dtype=np.float64)
    e = topo.edges
    a, b = v[e[:, 0]], v[e[:, 1]]
    mid = 0.5 * (a + b)
    uv, z = project_points(mid, T_slope_camera, K)
    inside = (z > 0.05) & (uv[:, 0] >= 0) & (uv[:, 0] <= width - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= height - 1)
    if kind.upper() == "CENTER":
        f = float(params.center_fraction)
        lo_u, hi_u = (1 - f) / 2 * width, (1 + f) / 2 * width
        lo_v, hi_v = (1 - f) / 2 * height, (1 + f) / 2 * height
        inside &= (uv[:, 0] >= lo_u) & (uv[:, 0] <= hi_u) & (uv[:, 1] >= lo_v) & (uv[:, 1] <= hi_v)
    idx = np.flatnonzero(inside)
    if len(idx) == 0:
        return EdgeSet.empty()
    dz = _sample_depth(depth, uv[idx])
    visible = z[idx] <= dz + params.depth_tol_m + 0.01 * z[idx]
    idx = idx[visible]
    cam = T_slope_camera[:3, 3]
    fa, fb = topo.edge_faces[idx, 0], topo.edge_faces[idx, 1]
    normals = np.asarray(topo.normals, np.float64)
    if params.normal_filter_edges > 0 and len(idx):
        med = float(np.median(np.linalg.norm(v[e[:, 1]] - v[e[:, 0]], axis=1)))
        near = np.concatenate([fa[fa >= 0], fb[fb >= 0]])
        normals = filter_normals(
            v,
            faces,
            normals,
            params.normal_filter_edges * med,
            params.normal_filter_sigma_deg,
            params.normal_filter_iterations,
            near,
        )
    na = normals[np.maximum(fa, 0)]
    nb = normals[np.maximum(fb, 0)]
    view = cam - mid[idx]
    front_a = (fa >= 0) & (np.einsum("ij,ij->i", na, view) > 0)
    front_b = (fb >= 0) & (np.einsum("ij,ij->i", nb, view) > 0)
    crease = (fa >= 0) & (fb >= 0) & (np.einsum("ij,ij->i", na, nb) <= np.cos(np.radians(params.normal_threshold_deg)))
    crease &= front_a | front_b
    occluding = front_a ^ front_b
    # depth jump just beyond the edge, away from the front face
    jump_ok = np.zeros(len(idx), dtype=bool)
    occ = np.flatnonzero(occluding)
    if len(occ):
        front_face = np.where(front_a[occ], fa[occ], fb[occ])
        fc = v[faces[front_face]].mean(axis=1)
        uv_f, _ = project_points(fc, T_slope_camera, K)
        uv_m = uv[idx[occ]]
        d2 = uv_m - uv_f
        d2 /= np.maximum(np.linalg.norm(d2, axis=1, keepdims=True), 1e-9)
        beyond = _sample_depth(depth, uv_m + 3.0 * d2)
        jump = np.where(np.isfinite(beyond), beyond - z[idx[occ]], np.inf)
        jump_ok[occ] = jump >= params.laplace_mm / 1000.0
    keep = crease | jump_ok
    sel = idx[keep]
    if len(sel) == 0:
        return EdgeSet.empty()
    en = np.full((len(sel), 2, 3), np.nan)
    en[:, 0] = np.where(
        (topo.edge_faces[sel, 0] >= 0)[:, None], normals[np.maximum(topo.edge_faces[sel, 0], 0)], np.nan
    )
    en[:, 1] = np.where(
        (topo.edge_faces[sel, 1] >= 0)[:, None], normals[np.maximum(topo.edge_faces[sel, 1], 0)], np.nan
    )
    key = {tuple(x): i for i, x in enumerate(e[sel].tolist())}
    segs, nrms = [], []
    for path in chain_edges(e[sel]):
        pts = v[path]
        eidx = np.array([key[tuple(sorted((int(p), int(q))))] for p, q in itertools.pairwise(path)])
        if np.linalg.norm(np.diff(pts, axis=0), axis=1).sum() < params.min_polyline_m:
            continue
        kept = douglas_peucker(pts, params.simplify_tol_m)
        for i, j in itertools.pairwise(kept):
            n = en[eidx[i:j]]
            # per side mean normal over the run (sides may swap along a chain: align to the first)
            ref = n[0]
            flip = np.nan_to_num(np.einsum("mk,k->m", n[:, 0], np.nan_to_num(ref[0]))) < 0
            n = np.where(flip[:, None, None], n[:, ::-1], n)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # a side without faces stays NaN
                mean = np.nanmean(n, axis=0)
            norm = np.linalg.norm(mean, axis=1, keepdims=True)
            mean = np.where(norm > 1e-9, mean / np.where(norm > 1e-9, norm, 1), np.nan)
            segs.append([pts[i], pts[j]])
            nrms.append(mean)
    if not segs:
        return EdgeSet.empty()
    return EdgeSet(np.asarray(segs), np.asarray(nrms), np.full(len(segs), -1, dtype=np.int64), np.zeros(0, np.int64))
