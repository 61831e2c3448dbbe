"""Dominant structural planes for the template and their mesh faces (paper §2.4).

A *dominant structural plane* is a discontinuity plane large enough relative to
the Tracking Initialization Rectangle (paper: point count ≥ 1500 on an evenly
subsampled cloud).  Planes come from ``joint_sets.json`` (issue 4's format) and,
for their outlines, from the segmented cloud (``plane_id`` per point).

Mesh faces are assigned to a plane when they are *near the plane* (distance of the
face centroid to the fitted plane ≤ ``dist_tol`` [m]), *parallel to it* (normal
angle ≤ ``angle_tol_deg``) and *inside its cluster's outline* (a point of that
plane's cluster within ``radius`` [m] of the face centroid).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from rock_geometry.errors import FormatVersionError
from rock_geometry.template import TemplateError
from rock_susceptibility.cloud_io import read_cloud

__all__ = [
    "StructuralPlane",
    "assign_faces",
    "grow_patches",
    "load_planes",
    "planes_from_site",
    "select_dominant",
]


@dataclass
class StructuralPlane:
    """A structural plane: ``id``, joint set ``set_id`` (e.g. "J2"), ``centroid`` (3,) [m] and unit ``normal``
    (3,) in the mesh's local slope frame, ``points`` count, ``area_m2``, ``dominant`` flag (None = unknown),
    and optionally its cluster points ``cloud`` (N, 3) [m]."""

    id: int
    set_id: str
    centroid: NDArray[np.float64]
    normal: NDArray[np.floating[Any]]
    points: int = 0
    area_m2: float = 0.0
    dominant: bool | None = None
    cloud: NDArray[np.float64] | None = None

    @property
    def set_index(self) -> int:
        """Joint set number (J3 -> 3; 0 when unknown)."""
        digits = "".join(ch for ch in str(self.set_id) if ch.isdigit())
        return int(digits) if digits else 0


def load_planes(
    joint_sets_path: str | Path,
    segmented_cloud: str | Path | None = None,
    mesh_origin: NDArray[np.float64] | None = None,
) -> list[StructuralPlane]:
    """Planes from ``joint_sets.json`` (format_version 1), with cluster points from the segmented cloud if given.

    Coordinates are shifted into the mesh's local frame (``local = file - mesh_origin``) using the
    ``origin`` stored with each input.
    """
    p = Path(joint_sets_path)
    try:
        doc = json.loads(p.read_text())
    except FileNotFoundError as exc:
        raise TemplateError(f"{p}: joint sets file not found; run `rockar prepare discontinuities` first") from exc
    except json.JSONDecodeError as exc:
        raise TemplateError(f"{p}: not valid JSON ({exc})") from exc
    version = doc.get("format_version") if isinstance(doc, dict) else None
    if version != 1:
        raise FormatVersionError(f"{p}: joint sets format_version {version!r} is not supported (expected 1)")
    js_origin = np.asarray(doc.get("origin", [0.0, 0.0, 0.0]), dtype=np.float64)
    m_origin = js_origin if mesh_origin is None else np.asarray(mesh_origin, dtype=np.float64)
    shift = js_origin - m_origin
    planes: list[StructuralPlane] = []
    for i, pl in enumerate(doc.get("planes", [])):
        try:
            n = np.asarray(pl["normal"], dtype=np.float64)
            c = np.asarray(pl["centroid"], dtype=np.float64) + shift
        except (KeyError, TypeError, ValueError) as exc:
            raise TemplateError(f"{p}: plane #{i} lacks a numeric centroid / normal ({exc})") from exc
        nn = np.linalg.norm(n)
        if nn < 1e-9 or not np.all(np.isfinite(c)):
            raise TemplateError(f"{p}: plane #{i} has a zero normal or non-finite centroid")
        planes.append(
            StructuralPlane(
                id=_plane_number(pl.get("id", i), p),
                set_id=str(pl.get("set_id", "")),
                centroid=c,
                normal=n / nn,
                points=int(pl.get("points", 0) or 0),
                area_m2=float(pl.get("area_m2", 0.0) or 0.0),
                dominant=pl.get("dominant"),
            )
        )
    if segmented_cloud is not None:
        cloud = read_cloud(segmented_cloud)
        if "plane_id" not in cloud.fields:
            raise TemplateError(
                f"{segmented_cloud}: segmented cloud has no plane_id field; use the segmented_cloud.ply "
                "written by `rockar prepare discontinuities`"
            )
        pid = np.asarray(cloud.fields["plane_id"]).astype(np.int64)
        xyz = cloud.xyz + (np.asarray(cloud.origin, dtype=np.float64) - m_origin)
        order = np.argsort(pid, kind="stable")
        ids, starts = np.unique(pid[order], return_index=True)
        ends = np.append(starts[1:], len(order))
        by_id = {int(k): order[s:e] for k, s, e in zip(ids, starts, ends)}
        for pl in planes:
            idx = by_id.get(pl.id)
            if idx is not None:
                pl.cloud = xyz[idx]
                if pl.points == 0:
                    pl.points = len(idx)
    return planes


def _plane_number(value: Any, src: Path) -> int:
    """Plane id as the segmented cloud's integer ``plane_id``: "P1" -> 0 (issue 4's naming), ints as they are."""
    if isinstance(value, (int, np.integer)):
        return int(value)
    text = str(value).strip()
    if text[:1] in ("P", "p") and text[1:].isdigit():
        return int(text[1:]) - 1
    try:
        return int(text)
    except ValueError as exc:
        raise TemplateError(f"{src}: plane id {value!r} is neither an integer nor 'P<n>'") from exc


def planes_from_site(site: Any, min_area_m2: float = 0.0, spacing: float | None = None) -> list[StructuralPlane]:
    """Ground-truth joint facets of a synthetic site as structural planes (tests and benches without
    issue 4's output).

    Cluster points are the site's cloud points of each facet (``site.cloud_facet``); ``points`` is the
    point count a cloud subsampled to ``spacing`` [m] (default the site's point spacing) would give.
    Non-joint facets (``set_id`` -1: the rough base, irregular fractures) are not structural planes.
    """
    spacing = float(spacing or getattr(getattr(site, "spec", None), "point_spacing_m", 0.03) or 0.03)
    cxyz = np.asarray(getattr(site, "cloud_xyz", np.zeros((0, 3))), dtype=np.float64)
    cfac = np.asarray(getattr(site, "cloud_facet", np.zeros(0)), dtype=np.int64)
    order = np.argsort(cfac, kind="stable")
    ids, starts = np.unique(cfac[order], return_index=True)
    ends = np.append(starts[1:], len(order))
    by_id = {int(k): order[a:b] for k, a, b in zip(ids, starts, ends)}
    out: list[StructuralPlane] = []
    for k, fac in enumerate(site.facets):
        set_id = int(_get(fac, "set_id", -1))
        area = float(_get(fac, "area_m2", 0.0))
        if set_id < 0 or area < min_area_m2:
            continue
        fid = int(_get(fac, "id", k))
        idx = by_id.get(fid)
        pts = cxyz[idx] if idx is not None and len(idx) else None
        if pts is None:
            poly = np.asarray(_get(fac, "polygon"), dtype=np.float64).reshape(-1, 3)
            pts = poly if len(poly) else None
        n = np.asarray(_get(fac, "normal"), dtype=np.float64)
        c = np.asarray(_get(fac, "point"), dtype=np.float64)
        out.append(
            StructuralPlane(
                id=fid,
                set_id=f"J{set_id + 1}",
                centroid=c,
                normal=n / np.linalg.norm(n),
                points=int(round(area / spacing**2)),
                area_m2=area,
                dominant=None,
                cloud=pts,
            )
        )
    return out


def _get(obj: Any, key: str, default: Any = None) -> Any:
    if isinstance(obj, dict):
        return obj.get(key, default)
    return getattr(obj, key, default)


def select_dominant(
    planes: list[StructuralPlane],
    min_points: int | None = None,
    min_area_m2: float | None = None,
) -> list[StructuralPlane]:
    """Dominant planes: the ``dominant`` flag when the file has it and no threshold is given, else
    ``points ≥ min_points`` and ``area_m2 ≥ min_area_m2`` (each threshold only if given)."""
    if min_points is None and min_area_m2 is None:
        flagged = [p for p in planes if p.dominant is not None]
        if flagged:
            return [p for p in planes if p.dominant]
        return list(planes)
    return [
        p
        for p in planes
        if (min_points is None or p.points >= min_points) and (min_area_m2 is None or p.area_m2 >= min_area_m2)
    ]


def assign_faces(
    vertices: NDArray[np.float64],
    faces: NDArray[np.int64],
    normals: NDArray[np.floating[Any]],
    planes: list[StructuralPlane],
    dist_tol: float = 0.05,
    angle_tol_deg: float = 20.0,
    radius: float = 0.15,
) -> NDArray[np.int64]:
    """Plane id per mesh face (F,) (-1 none): near, parallel to, and inside the outline of one of ``planes``.

    Without cluster points (``plane.cloud`` None) the outline test is replaced by a disc of the plane's
    area around its centroid.  A face matching several planes takes the one nearest in distance.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    cent = v[f].mean(axis=1)
    out = np.full(len(f), -1, dtype=np.int64)
    best = np.full(len(f), np.inf)
    cos_tol = np.cos(np.radians(angle_tol_deg))
    for pl in planes:
        d = (cent - pl.centroid) @ pl.normal
        cand = np.flatnonzero((np.abs(d) <= dist_tol) & (np.abs(normals @ pl.normal) >= cos_tol))
        if len(cand) == 0 and pl.cloud is None:
            continue
        if pl.cloud is not None and len(pl.cloud):
            # inside the outline (a cluster point within radius) and near the plane *locally*: the offset
            # along the normal to the nearest cluster points, robust to a slightly tilted plane fit
            lo, hi = pl.cloud.min(axis=0) - radius, pl.cloud.max(axis=0) + radius
            in_box = np.all((cent >= lo) & (cent <= hi), axis=1)
            cand_all = np.flatnonzero(in_box & (np.abs(normals @ pl.normal) >= cos_tol))
            k = min(4, len(pl.cloud))
            dist, nn = cKDTree(pl.cloud).query(cent[cand_all], k=k, distance_upper_bound=radius)
            dist, nn = dist.reshape(len(cand_all), k), nn.reshape(len(cand_all), k)
            ok = np.isfinite(dist[:, 0])
            cand = cand_all[ok]
            q = np.where(np.isfinite(dist[ok])[..., None], pl.cloud[np.minimum(nn[ok], len(pl.cloud) - 1)], np.nan)
            local = np.nanmean(q, axis=1)
            d_local = (cent[cand] - local) @ pl.normal
            # and near the fitted plane globally (a neighbouring, nearly parallel facet is not)
            near = (np.abs(d_local) <= dist_tol) & (np.abs((cent[cand] - pl.centroid) @ pl.normal) <= dist_tol)
            cand, d_local = cand[near], d_local[near]
            d = np.full(len(f), np.inf)
            d[cand] = d_local
        else:
            r = np.sqrt(max(pl.area_m2, 1e-6) / np.pi) * 1.2
            inplane = cent[cand] - pl.centroid
            inplane -= np.outer(inplane @ pl.normal, pl.normal)
            cand = cand[np.linalg.norm(inplane, axis=1) <= r]
        dd = np.abs(d[cand])
        better = dd < best[cand]
        out[cand[better]] = pl.id
        best[cand[better]] = dd[better]
    return out


def grow_patches(
    face_plane: NDArray[np.int64],
    edge_faces: NDArray[np.int64],
    vertices: NDArray[np.float64],
    faces: NDArray[np.int64],
    normals: NDArray[np.floating[Any]],
    planes: list[StructuralPlane],
    max_dist_m: float = 0.4,
    smooth_deg: float = 10.0,
    angle_tol_deg: float = 20.0,
) -> NDArray[np.int64]:
    """Grow each plane's faces across smooth neighbours up to its crease edges.

    The clusters of a discontinuity analysis stop short of the plane's real edges (k-NN local planes are
    not coplanar there), so the faces inside a cluster's outline miss a strip along each edge.  A free
    face joins plane ``p`` when it shares an edge with a face of ``p``, its normal is within
    ``smooth_deg`` of that neighbour's and within ``angle_tol_deg`` of the plane's, and its centroid is
    within ``max_dist_m`` of the plane's cluster points (or of the faces assigned before growing).
    Growth stops at creases, so contour edges land on the intersection lines.
    """
    out = face_plane.copy()
    if max_dist_m <= 0 or not (out >= 0).any():
        return out
    cent = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)].mean(axis=1)
    cos_s = np.cos(np.radians(smooth_deg))
    cos_t = np.cos(np.radians(angle_tol_deg))
    by_id = {p.id: p for p in planes}
    # reach: faces within max_dist_m of each plane's seed faces
    reach = np.full(len(out), -1, dtype=np.int64)
    for pid in np.unique(out[out >= 0]).tolist():
        pl = by_id.get(pid)
        seeds = cent[out == pid] if pl is None or pl.cloud is None or not len(pl.cloud) else pl.cloud
        lo, hi = seeds.min(axis=0) - max_dist_m, seeds.max(axis=0) + max_dist_m
        free = np.flatnonzero((out < 0) & np.all((cent >= lo) & (cent <= hi), axis=1))
        if not len(free):
            continue
        dist, _ = cKDTree(seeds).query(cent[free], k=1, distance_upper_bound=max_dist_m)
        ok = free[np.isfinite(dist)]
        if pl is not None:
            ok = ok[np.abs(normals[ok] @ pl.normal) >= cos_t]
        reach[ok] = np.where(reach[ok] < 0, pid, -2)  # -2: within reach of two planes -> left out
    a, b = edge_faces[:, 0], edge_faces[:, 1]
    inner = (a >= 0) & (b >= 0)
    a, b = a[inner], b[inner]
    smooth = np.einsum("ij,ij->i", normals[a], normals[b]) >= cos_s
    a, b = a[smooth], b[smooth]
    for _ in range(200):
        fa, fb = out[a], out[b]
        grow_b = (fa >= 0) & (fb < 0) & (reach[b] == fa)
        grow_a = (fb >= 0) & (fa < 0) & (reach[a] == fb)
        if not grow_a.any() and not grow_b.any():
            break
        out[b[grow_b]] = fa[grow_b]
        out[a[grow_a]] = fb[grow_a]
    return out


def fill_label_holes(
    face_plane: NDArray[np.int64],
    edge_faces: NDArray[np.int64],
    face_area: NDArray[np.float64],
    max_hole_m2: float = 0.5,
    majority_passes: int = 2,
) -> NDArray[np.int64]:
    """Close the holes a noisy mesh leaves in each plane's faces (photogrammetry meshes, issue 29).

    On a reconstructed mesh the face normals scatter by several degrees, so the normal test of
    :func:`assign_faces` leaves single faces and small islands unassigned inside a plane's patch; each
    hole adds a boundary that is neither a crease nor an image edge, and a plane that is one face of the
    rock looks like a sieve.  Two rules, neither of which moves a face from one plane to another:

    - *majority*: a free face with at least two of its three edge neighbours on one plane joins it
      (``majority_passes`` times; fills notches, leaves straight boundaries alone);
    - *enclosed*: a connected group of free faces whose every neighbour belongs to one plane, with an
      area of at most ``max_hole_m2``, joins that plane.
    """
    out = face_plane.copy()
    a, b = edge_faces[:, 0], edge_faces[:, 1]
    inner = (a >= 0) & (b >= 0)
    a, b = a[inner], b[inner]
    n = len(out)
    for _ in range(max(0, majority_passes)):
        # for every free face, the labels of its neighbours (at most 3 inner edges)
        la, lb = out[a], out[b]
        pairs = np.concatenate([np.stack([b, la], 1)[(lb < 0) & (la >= 0)], np.stack([a, lb], 1)[(la < 0) & (lb >= 0)]])
        if not len(pairs):
            break
        uniq, counts = np.unique(pairs, axis=0, return_counts=True)
        win = uniq[counts >= 2]
        if not len(win):
            break
        out[win[:, 0]] = win[:, 1]
    # enclosed free components
    free = out < 0
    ff = free[a] & free[b]
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    g = coo_matrix((np.ones(int(ff.sum())), (a[ff], b[ff])), shape=(n, n))
    _, comp = connected_components(g, directed=False)
    comp = np.where(free, comp, -1)
    # neighbour labels of each free component across the component's border
    border = free[a] != free[b]
    fa_, lab_ = (
        np.where(free[a[border]], a[border], b[border]),
        np.where(free[a[border]], out[b[border]], out[a[border]]),
    )
    c_of = comp[fa_]
    if len(c_of):
        keyed = np.unique(np.stack([c_of, lab_], 1), axis=0)
        cid, n_labels = np.unique(keyed[:, 0], return_counts=True)
        single = cid[n_labels == 1]
        label_of = dict(zip(keyed[:, 0].tolist(), keyed[:, 1].tolist(), strict=True))
        area = np.bincount(comp[free], weights=face_area[free], minlength=int(comp.max()) + 1)
        # a free component touching the mesh border is not enclosed
        on_border = np.zeros(len(area), bool)
        border_faces = np.concatenate([edge_faces[~inner][:, 0], edge_faces[~inner][:, 1]])
        border_faces = border_faces[border_faces >= 0]
        on_border[comp[border_faces][comp[border_faces] >= 0]] = True
        for c in single.tolist():
            if area[c] <= max_hole_m2 and not on_border[c]:
                out[comp == c] = label_of[c]
    return out
