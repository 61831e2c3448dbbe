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
"""

from __future__ import annotations

import itertools
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rock_susceptibility.template.geometry import MeshTopology, chain_edges, douglas_peucker
from rock_susceptibility.template.prosp import EdgeSet
from rock_susceptibility.template.views import project_points

__all__ = ["BaselineParams", "extract_baseline"]


@dataclass
class BaselineParams:
    """Knobs of the ALL / CENTER extraction."""

    laplace_mm: float = 12.0
    normal_threshold_deg: float = 30.0
    center_fraction: float = 0.5
    depth_tol_m: float = 0.03
    simplify_tol_m: float = 0.01
    min_polyline_m: float = 0.0

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None) -> BaselineParams:
        d = dict(d or {})
        return cls(**{k: d[k] for k in cls.__dataclass_fields__ if k in d})


def _sample_depth(depth: NDArray[np.floating[Any]], uv: NDArray[np.float64]) -> NDArray[np.float64]:
    h, w = depth.shape
    u = np.clip(np.rint(uv[:, 0]).astype(np.int64), 0, w - 1)
    v = np.clip(np.rint(uv[:, 1]).astype(np.int64), 0, h - 1)
    return depth[v, u].astype(np.float64)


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
    na = topo.normals[np.maximum(fa, 0)]
    nb = topo.normals[np.maximum(fb, 0)]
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
        (topo.edge_faces[sel, 0] >= 0)[:, None], topo.normals[np.maximum(topo.edge_faces[sel, 0], 0)], np.nan
    )
    en[:, 1] = np.where(
        (topo.edge_faces[sel, 1] >= 0)[:, None], topo.normals[np.maximum(topo.edge_faces[sel, 1], 0)], np.nan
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
