"""Pro-SP: the prominent structural planes of the chosen view as the 3-D template (paper §2.4).

Each prominent plane becomes a separate patch: the mesh faces assigned to it
(:func:`~rock_susceptibility.template.planes.assign_faces`) whose centroids lie in
the chosen camera's view.  Template edges are the patch contours — mesh edges with
exactly one face in the patch — kept where they are real edges of the rock:

- not on the mesh border, and not where the face outside also belongs to the plane
  (the contour made by cutting the patch at the image frame);
- sharp: the outside face turns away from the plane by ≥ ``min_edge_angle_deg``
  (majority-filtered along the contour so one noisy face does not cut an edge).

Contours are chained into 3-D polylines, optionally snapped onto the crease line
(intersection of the plane with the local plane of the faces outside), simplified
by Douglas–Peucker (``simplify_tol_m``), and each segment carries the plane normal
(inside) and the mean normal of the outside faces, for visibility tests.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rock_susceptibility.template.geometry import MeshTopology, chain_edges, douglas_peucker
from rock_susceptibility.template.planes import StructuralPlane
from rock_susceptibility.template.views import project_points

__all__ = ["ContourParams", "EdgeSet", "extract_prosp", "faces_in_view", "patch_contours"]


@dataclass
class ContourParams:
    """Knobs of contour extraction: angles [deg], lengths [m]."""

    min_edge_angle_deg: float = 20.0
    simplify_tol_m: float = 0.01
    simplify_step_frac: float = 0.3
    simplify_max_m: float = 0.05
    min_polyline_m: float = 0.15
    majority_window: int = 5
    snap_to_crease: bool = True
    snap_max_m: float = 0.03
    snap_plane_max_m: float = 0.10
    view_margin_px: float = 0.0

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None) -> ContourParams:
        d = dict(d or {})
        return cls(**{k: d[k] for k in cls.__dataclass_fields__ if k in d})


@dataclass
class EdgeSet:
    """Template edges: ``segments`` (M, 2, 3) [m], ``normals`` (M, 2, 3) (NaN rows = no face), ``plane_ids`` (M,)."""

    segments: NDArray[np.float64]
    normals: NDArray[np.float64]
    plane_ids: NDArray[np.int64]
    patch_faces: NDArray[np.int64]  # mesh face ids of all patches

    @classmethod
    def empty(cls) -> EdgeSet:
        return cls(np.zeros((0, 2, 3)), np.zeros((0, 2, 3)), np.zeros(0, np.int64), np.zeros(0, np.int64))


def faces_in_view(
    vertices: NDArray[np.float64],
    faces: NDArray[np.int64],
    K: NDArray[np.float64],
    width: int,
    height: int,
    T_slope_camera: NDArray[np.float64],
    margin_px: float = 0.0,
) -> NDArray[np.bool_]:
    """(F,) True for faces whose centroid projects inside the image (in front of the camera)."""
    cent = vertices[faces].mean(axis=1)
    uv, z = project_points(cent, T_slope_camera, K)
    m = margin_px
    return (z > 0.05) & (uv[:, 0] >= -m) & (uv[:, 0] <= width - 1 + m) & (uv[:, 1] >= -m) & (uv[:, 1] <= height - 1 + m)


def _majority(flags: NDArray[np.bool_], window: int, closed: bool) -> NDArray[np.bool_]:
    if window <= 1 or len(flags) < 3:
        return flags
    k = int(window) | 1
    r = k // 2
    x = flags.astype(np.float64)
    xp = np.concatenate([x[-r:], x, x[:r]]) if closed and len(x) > r else np.pad(x, r, mode="edge")
    avg = np.convolve(xp, np.ones(k) / k, mode="valid")
    return avg > 0.5


def _snap(
    points: NDArray[np.float64],
    n_p: NDArray[np.floating[Any]],
    d_p: float,
    n_o: NDArray[np.float64],
    c_o: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Project points (N, 3) onto the line of planes (n_p, d_p) and (n_o (N, 3), through c_o (N, 3))."""
    d_o = np.einsum("ij,ij->i", n_o, c_o)
    out = points.copy()
    for i in range(len(points)):
        N = np.stack([n_p, n_o[i]])
        G = N @ N.T
        if abs(np.linalg.det(G)) < 1e-3:
            continue
        r = N @ points[i] - np.array([d_p, d_o[i]])
        out[i] = points[i] - N.T @ np.linalg.solve(G, r)
    return out


def patch_contours(
    vertices: NDArray[np.float64],
    faces: NDArray[np.int64],
    topo: MeshTopology,
    in_patch: NDArray[np.bool_],
    same_plane: NDArray[np.bool_],
    plane: StructuralPlane,
    params: ContourParams,
    face_plane: NDArray[np.int64] | None = None,
    planes: dict[int, StructuralPlane] | None = None,
) -> tuple[list[NDArray[np.float64]], list[NDArray[np.float64]]]:
    """Sharp contour polylines of one patch: per polyline the 3-D points (N, 3) and outside normals (N-1, 3).

    Snapping: where the faces outside a contour vertex belong to another structural plane
    (``face_plane`` / ``planes``), the vertex moves onto the intersection line of the two fitted planes
    (by at most ``snap_plane_max_m``): on a reconstructed mesh, whose edges are rounded and whose face
    normals scatter, that line is where the rock's edge is.  Elsewhere it moves onto the line of the plane
    and the outside faces' local plane (by at most ``snap_max_m``).
    """
    bnd, io = topo.patch_boundary(in_patch)
    if len(bnd) == 0:
        return [], []
    outside = io[:, 1]
    valid = outside >= 0
    valid &= ~np.where(outside >= 0, same_plane[np.maximum(outside, 0)], False)
    n_out = np.where(valid[:, None], topo.normals[np.maximum(outside, 0)], np.nan)
    cosang = np.abs(n_out @ plane.normal)
    sharp_raw = valid & (cosang <= np.cos(np.radians(params.min_edge_angle_deg)))
    edge_vs = topo.edges[bnd]
    # chain all boundary edges of the patch so that the majority filter runs along the contour
    key = {tuple(e): i for i, e in enumerate(edge_vs.tolist())}
    polylines: list[NDArray[np.float64]] = []
    normals_out: list[NDArray[np.float64]] = []
    d_p = float(plane.normal @ plane.centroid)
    cent = vertices[faces].mean(axis=1)
    for path in chain_edges(edge_vs):
        eidx = np.array([key[tuple(sorted((int(a), int(b))))] for a, b in itertools.pairwise(path)])
        closed = path[0] == path[-1]
        flags = _majority(sharp_raw[eidx], params.majority_window, closed) & valid[eidx]
        # runs of kept edges
        runs: list[tuple[int, int]] = []
        i = 0
        while i < len(flags):
            if flags[i]:
                j = i
                while j + 1 < len(flags) and flags[j + 1]:
                    j += 1
                runs.append((i, j))
                i = j + 1
            else:
                i += 1
        if closed and len(runs) > 1 and runs[0][0] == 0 and runs[-1][1] == len(flags) - 1:
            # merge the run across the loop's start
            a0, _a1 = runs.pop()
            _b0, b1 = runs.pop(0)
            runs.insert(0, (a0, b1 + len(flags)))
        for a, b in runs:
            e_run = np.array([eidx[k % len(eidx)] for k in range(a, b + 1)])
            v_run = [path[k % (len(path) - 1) if closed else k] for k in range(a, b + 2)]
            pts = vertices[np.asarray(v_run)].astype(np.float64)
            if len(e_run) == len(flags) and closed:
                pts[-1] = pts[0]
            no = n_out[e_run]
            if params.snap_to_crease:
                # per vertex: mean outside normal / centroid of the two adjacent run edges; a corner (the
                # outside faces turn) or a large move is left as it is
                n_prev, n_next = np.vstack([no[:1], no]), np.vstack([no, no[-1:]])
                w_n = n_prev + n_next
                oc = cent[outside[e_run]]
                w_c = 0.5 * (np.vstack([oc[:1], oc]) + np.vstack([oc, oc[-1:]]))
                w_n /= np.linalg.norm(w_n, axis=1, keepdims=True)
                corner = np.einsum("ij,ij->i", n_prev, n_next) < np.cos(np.radians(10.0))
                max_move = np.full(len(pts), params.snap_max_m)
                if face_plane is not None and planes:
                    q = face_plane[outside[e_run]]
                    q_prev, q_next = np.concatenate([q[:1], q]), np.concatenate([q, q[-1:]])
                    for j in np.flatnonzero((q_prev == q_next) & (q_prev >= 0) & (q_prev != plane.id)).tolist():
                        other = planes.get(int(q_prev[j]))
                        if other is not None and abs(float(other.normal @ plane.normal)) < 0.95:
                            w_n[j], w_c[j] = other.normal, other.centroid
                            corner[j] = False  # the line of two planes has no corner in it
                            max_move[j] = params.snap_plane_max_m
                snapped = _snap(pts, plane.normal, d_p, w_n, w_c)
                move = np.linalg.norm(snapped - pts, axis=1)
                ok = ~corner & (move <= max_move)
                pts = np.where(ok[:, None], snapped, pts)
            length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
            if length < params.min_polyline_m:
                continue
            polylines.append(pts)
            normals_out.append(no)
    return polylines, normals_out


def _fit_segment(pts: NDArray[np.float64]) -> list[NDArray[np.float64]]:
    """The least-squares line of a contour piece (N, 3), between the projections of its two ends."""
    if len(pts) < 3:
        return [pts[0], pts[-1]]
    c = pts.mean(axis=0)
    d = np.linalg.svd(pts - c, full_matrices=False)[2][0]
    return [c + ((pts[0] - c) @ d) * d, c + ((pts[-1] - c) @ d) * d]


def extract_prosp(
    vertices: NDArray[np.float64],
    faces: NDArray[np.int64],
    topo: MeshTopology,
    face_plane: NDArray[np.int64],
    planes: dict[int, StructuralPlane],
    prominent_ids: list[int],
    K: NDArray[np.float64],
    width: int,
    height: int,
    T_slope_camera: NDArray[np.float64],
    params: ContourParams,
) -> EdgeSet:
    """Pro-SP edges of the prominent planes in the chosen view."""
    in_view = faces_in_view(vertices, faces, K, width, height, T_slope_camera, params.view_margin_px)
    segs, nrms, pids, patch = [], [], [], []
    for pid in sorted(prominent_ids):
        same = face_plane == pid
        in_patch = same & in_view
        if not in_patch.any():
            continue
        pl = planes[pid]
        if (topo.normals[in_patch].sum(axis=0) @ pl.normal) < 0:  # outward like the mesh faces
            pl = StructuralPlane(
                pl.id, pl.set_id, pl.centroid, -pl.normal, pl.points, pl.area_m2, pl.dominant, pl.cloud
            )
        patch.append(np.flatnonzero(in_patch))
        polys, outs = patch_contours(vertices, faces, topo, in_patch, same, pl, params, face_plane, planes)
        for pts, no in zip(polys, outs):
            # a contour of a coarse or noisy mesh zigzags along its triangles: simplify at a tolerance that
            # grows with the contour's edge length (up to simplify_max_m), then fit each piece's line
            step = float(np.median(np.linalg.norm(np.diff(pts, axis=0), axis=1))) if len(pts) > 1 else 0.0
            tol = float(np.clip(params.simplify_step_frac * step, params.simplify_tol_m, params.simplify_max_m))
            keep = douglas_peucker(pts, tol)
            cum = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
            for a, b in itertools.pairwise(keep):
                seg_len = cum[b] - cum[a]
                if seg_len <= 1e-9:
                    continue
                w = np.linalg.norm(np.diff(pts[a : b + 1], axis=0), axis=1)
                n_o = (no[a:b] * w[:, None]).sum(axis=0)
                n_o = n_o / np.linalg.norm(n_o) if np.linalg.norm(n_o) > 1e-9 else np.full(3, np.nan)
                segs.append(_fit_segment(pts[a : b + 1]))
                nrms.append([pl.normal, n_o])
                pids.append(pid)
    if not segs:
        out = EdgeSet.empty()
        out.patch_faces = np.concatenate(patch) if patch else out.patch_faces
        return out
    return EdgeSet(
        np.asarray(segs, dtype=np.float64),
        np.asarray(nrms, dtype=np.float64),
        np.asarray(pids, dtype=np.int64),
        np.concatenate(patch),
    )
