"""Model side of the edge tracker: template edges -> visible 3-D sites -> image primitives.

ViSP's mbt split: this module turns the 3-D edge template and a camera pose into
*sites* (points sampled along the visible projected edges, each with its image
position and the image normal of the projected edge).  The moving-edge search
(:mod:`.moving_edges`) and the robust pose fit (:mod:`.robust`) work on sites.

Frames: the template lives in the ``slope`` frame [m]; poses are ``T_camera_slope``
(maps slope coordinates into ``camera_optical``; ViSP's cMo) inside the tracker.
No rclpy here.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rock_geometry.camera import PinholeCamera
from rock_geometry.errors import ConfigError, FormatVersionError, RockARError
from rock_geometry.raycast import RayCaster

F64 = NDArray[np.float64]


class TemplateError(RockARError, ValueError):
    """An edge template cannot be used by the tracker (bad shapes, no edges, bad pose)."""


#: two template edges whose end points agree to this [m] (in either order) are one model edge
DUPLICATE_EDGE_TOL_M = 1e-6


def merge_duplicate_edges(
    segments: F64, face_normals: F64, tol_m: float = DUPLICATE_EDGE_TOL_M
) -> tuple[NDArray[np.intp], F64, F64]:
    """Indices of the unique edges of ``segments`` (M, 2, 3) [m], their merged ``face_normals`` (K, 2, 3) and how
    many times each is listed (K,).

    A template made of several faces' outlines lists an edge shared by two faces once per face, the second
    time reversed (the Pro-SP template does). Kept twice, every shared edge gets two sets of sites with the same
    measurements: it counts double in the pose fit and the inlier ratio, and costs twice the search and fit
    time. An edge whose end points match an earlier edge's within ``tol_m`` [m], in either order, is dropped;
    its finite face normals fill the kept edge's NaN slots (an edge is front-facing when either face is).
    """
    key = np.round(np.asarray(segments, np.float64) / tol_m).astype(np.int64)  # (M, 2, 3) integer grid
    first: dict[tuple[int, ...], tuple[int, int]] = {}  # end-point key -> (kept edge, its position in keep)
    keep: list[int] = []
    owner: list[int] = []  # per listed edge: the position of its kept edge
    fn = np.array(face_normals, dtype=np.float64, copy=True)
    for e in range(key.shape[0]):
        a, b = tuple(key[e, 0]), tuple(key[e, 1])
        k = a + b if a <= b else b + a
        hit = first.get(k)
        if hit is None:
            first[k] = (e, len(keep))
            owner.append(len(keep))
            keep.append(e)
            continue
        j, pos = hit
        owner.append(pos)
        for n in fn[e]:  # the dropped copy's faces complete the kept edge's
            if not np.all(np.isfinite(n)):
                continue
            slots = fn[j]
            if any(np.all(np.isfinite(m)) and np.allclose(m, n, atol=1e-9) for m in slots):
                continue
            empty = [s for s in range(2) if not np.all(np.isfinite(slots[s]))]
            if empty:
                fn[j, empty[0]] = n
    idx = np.asarray(keep, dtype=np.intp)
    return idx, fn[idx], np.bincount(np.asarray(owner, dtype=np.intp), minlength=idx.size).astype(np.float64)


def as_camera(camera: Any, source: str = "camera") -> PinholeCamera:
    """A :class:`PinholeCamera` from a camera object, a template ``camera`` dict or None-safe input.

    Accepts a ``PinholeCamera`` (returned as is), or a mapping with ``width``,
    ``height``, ``K`` (3x3) and optional ``D`` / ``distortion_model`` (the template
    file layout).  Raises :class:`ConfigError` naming ``source`` otherwise.
    """
    if isinstance(camera, PinholeCamera):
        return camera
    if isinstance(camera, dict):
        try:
            return PinholeCamera(
                width=int(camera["width"]),
                height=int(camera["height"]),
                K=np.asarray(camera["K"], dtype=np.float64),
                D=np.asarray(camera.get("D", np.zeros(5)), dtype=np.float64),
                distortion_model=camera.get("distortion_model", "plumb_bob"),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"{source}: camera needs width, height, K (3x3) and optional D: {exc}") from exc
    if all(hasattr(camera, a) for a in ("width", "height", "K")):
        return PinholeCamera(width=camera.width, height=camera.height, K=camera.K, D=getattr(camera, "D", np.zeros(5)))
    raise ConfigError(f"{source}: expected a PinholeCamera or a camera dict, got {type(camera).__name__}")


@dataclass
class TrackerModel:
    """The 3-D edge model the tracker aligns, in the slope frame.

    ``segments`` (M, 2, 3) [m]: edge end points; ``face_normals`` (M, 2, 3): outward
    unit normals of the faces on either side of each edge (NaN rows where an edge has
    no face on that side); ``plane_ids`` (M,); ``T_slope_camera_init`` (4, 4): the
    predefined initial pose; ``patch_vertices`` (V, 3) / ``patch_faces`` (F, 3): an
    optional surface for the occlusion test; ``kind``: template kind label; ``listed``: when the
    template listed some edges more than once (see :meth:`from_template`), the model with the template's
    own edge list, which the acquisition stages use; ``edge_weight`` (M,): each edge's weight in the pose fit
    (default 1; a merged edge: how many times the template listed it).
    """

    segments: F64
    face_normals: F64
    T_slope_camera_init: F64
    plane_ids: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    patch_vertices: F64 | None = None
    patch_faces: NDArray[np.int64] | None = None
    listed: TrackerModel | None = None
    edge_weight: F64 = field(default_factory=lambda: np.zeros(0))
    camera: PinholeCamera | None = None
    kind: str = "UNKNOWN"
    source: str = "<memory>"

    def __post_init__(self) -> None:
        seg = np.asarray(self.segments, dtype=np.float64)
        if seg.ndim != 3 or seg.shape[1:] != (2, 3) or seg.shape[0] == 0:
            raise TemplateError(f"{self.source}: segments must be (M, 2, 3) with M > 0, got shape {seg.shape}")
        if not np.all(np.isfinite(seg)):
            raise TemplateError(f"{self.source}: segments contain NaN / inf; rebuild the template")
        fn = np.asarray(self.face_normals, dtype=np.float64)
        if fn.shape != seg.shape:
            raise TemplateError(
                f"{self.source}: face_normals must have the shape of segments {seg.shape}, got {fn.shape}"
            )
        T = np.asarray(self.T_slope_camera_init, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise TemplateError(f"{self.source}: T_slope_camera_init must be a finite 4x4, got shape {T.shape}")
        self.segments, self.face_normals, self.T_slope_camera_init = seg, fn, T
        pid = np.asarray(self.plane_ids, dtype=np.int64).reshape(-1)
        self.plane_ids = pid if pid.size == seg.shape[0] else np.full(seg.shape[0], -1, dtype=np.int64)
        ew = np.asarray(self.edge_weight, dtype=np.float64).reshape(-1)
        ew = np.ones(seg.shape[0]) if ew.size == 0 else ew
        if ew.shape != (seg.shape[0],) or not np.all(np.isfinite(ew)) or np.any(ew < 0):
            raise TemplateError(f"{self.source}: edge_weight must be (M,) finite and >= 0, got shape {ew.shape}")
        self.edge_weight = ew
        if self.patch_vertices is not None and self.patch_faces is not None:
            self.patch_vertices = np.asarray(self.patch_vertices, dtype=np.float64).reshape(-1, 3)
            self.patch_faces = np.asarray(self.patch_faces, dtype=np.int64).reshape(-1, 3)
            if self.patch_faces.size == 0:
                self.patch_vertices = self.patch_faces = None
        else:
            self.patch_vertices = self.patch_faces = None

    @property
    def n_edges(self) -> int:
        return int(self.segments.shape[0])

    @classmethod
    def from_template(cls, template: Any, source: str | None = None) -> TrackerModel:
        """Adapt an ``EdgeTemplate`` (rock_geometry.template) or a template dict.

        Reads ``segments``, ``face_normals``, ``plane_ids``, ``T_slope_camera_init``,
        ``camera``, ``patches`` (``{"vertices", "faces"}`` or an object with those
        attributes) and ``kind``.  An edge the template lists more than once (a Pro-SP template lists an
        edge shared by two of its faces once per face) is kept once, with both faces' normals
        (:func:`merge_duplicate_edges`); ``listed`` then keeps the template's own list.  A
        :class:`TrackerModel` is returned unchanged.
        """
        if isinstance(template, TrackerModel):
            return template

        def get(name: str, default: Any = None) -> Any:
            if isinstance(template, dict):
                return template.get(name, default)
            return getattr(template, name, default)

        src = source or str(get("source", None) or get("path", None) or "<template>")
        patches = get("patches")
        pv = pf = None
        if patches is not None:
            if isinstance(patches, dict):
                pv, pf = patches.get("vertices"), patches.get("faces")
            else:
                pv, pf = getattr(patches, "vertices", None), getattr(patches, "faces", None)
            if pv is not None and len(pv) == 0:
                pv = pf = None
        cam = get("camera")
        kind = get("kind", "UNKNOWN")
        kind = getattr(kind, "value", kind)
        segments = get("segments")
        if segments is None:
            raise TemplateError(f"{src}: template has no 'segments'")
        normals = get("face_normals")
        if normals is None:
            normals = np.full(np.shape(segments), np.nan)
        model = cls(
            segments=np.asarray(segments, dtype=np.float64),
            face_normals=np.asarray(normals, dtype=np.float64),
            T_slope_camera_init=np.asarray(get("T_slope_camera_init"), dtype=np.float64),
            plane_ids=np.asarray(get("plane_ids", []), dtype=np.int64),
            patch_vertices=None if pv is None else np.asarray(pv, dtype=np.float64),
            patch_faces=None if pf is None else np.asarray(pf, dtype=np.int64),
            camera=None if cam is None else as_camera(cam, f"{src}: camera"),
            kind=str(kind),
            source=src,
        )
        keep, fn, times = merge_duplicate_edges(model.segments, model.face_normals)
        if keep.size < model.n_edges:  # an edge listed once per adjacent face is one model edge
            listed = dataclasses.replace(model)
            model.segments, model.face_normals, model.plane_ids = model.segments[keep], fn, model.plane_ids[keep]
            model.edge_weight = times * model.edge_weight[keep]  # ... that weighs in the fit as its copies did
            model.listed = listed
        return model


def load_tracker_model(path: str | Path) -> TrackerModel:
    """Load a ``template.json`` for the tracker.

    Uses ``rock_geometry.template.load_template`` when that module is
    installed; otherwise reads format_version 1 (docs/ARCHITECTURE.md) directly.
    Raises :class:`FormatVersionError` / :class:`TemplateError` naming the file.
    """
    p = Path(path)
    try:
        from rock_geometry.template import load_template
    except ImportError:
        load_template = None  # type: ignore[assignment]
    if load_template is not None:
        return TrackerModel.from_template(load_template(p), source=str(p))
    if p.is_dir():
        p = p / "template.json"
    try:
        data = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise TemplateError(f"{p}: cannot read the template ({exc}); build it with 'rockar prepare template'") from exc
    version = data.get("format_version")
    if version != 1:
        raise FormatVersionError(f"{p}: template format_version {version!r} is not supported (expected 1)")
    return TrackerModel.from_template(data, source=str(p))


# --- visibility ----------------------------------------------------------------------------------
def camera_center_slope(T_camera_slope: F64) -> F64:
    """Camera centre in the slope frame [m] from ``T_camera_slope``."""
    R, t = T_camera_slope[:3, :3], T_camera_slope[:3, 3]
    return -R.T @ t


def front_facing_edges(model: TrackerModel, T_camera_slope: F64) -> NDArray[np.bool_]:
    """Back-face culling per edge: False where every adjacent face looks away from the camera.

    A face looks at the camera when ``n . (c - m) > 0`` (outward normal n, camera
    centre c, edge midpoint m).  Edges without any face normal (both NaN) are kept.
    """
    c = camera_center_slope(T_camera_slope)
    mid = model.segments.mean(axis=1)  # (M, 3)
    view = c[None, :] - mid  # (M, 3)
    dots = np.einsum("mkj,mj->mk", model.face_normals, view)  # (M, 2), NaN where no face
    has = np.isfinite(dots)
    facing = has & (np.nan_to_num(dots, nan=-1.0) > 0.0)
    return np.asarray(facing.any(axis=1) | ~has.any(axis=1), dtype=np.bool_)


class OcclusionTester:
    """Depth test of slope-frame points against a triangle surface (:class:`rock_geometry.raycast.RayCaster`).

    A point is occluded when the ray from the camera centre towards it hits the surface
    more than ``max(abs_tol_m, rel_tol * distance)`` before reaching it.
    """

    def __init__(self, vertices: F64, faces: NDArray[np.int64], rel_tol: float = 0.02, abs_tol_m: float = 0.02):
        self._caster = RayCaster(vertices, faces, source="OcclusionTester (the template's surface)")
        self.rel_tol = float(rel_tol)
        self.abs_tol_m = float(abs_tol_m)

    def occluded(self, points_slope: F64, camera_center: F64) -> NDArray[np.bool_]:
        """Boolean (N,) mask of occluded points (slope frame [m])."""
        if points_slope.shape[0] == 0:
            return np.zeros(0, dtype=bool)
        d = points_slope - camera_center[None, :]
        dist = np.linalg.norm(d, axis=1)
        dirs = d / np.maximum(dist, 1e-12)[:, None]
        hit = self._caster.cast(camera_center, dirs).t
        tol = np.maximum(self.abs_tol_m, self.rel_tol * dist)
        return np.asarray(hit < dist - tol, dtype=np.bool_)


# --- sites ---------------------------------------------------------------------------------------
@dataclass
class Sites:
    """Points sampled along the visible projected model edges.

    ``P`` (N, 3) slope-frame site points [m]; ``Q`` (N, 3) a second point on the same
    edge, a short way along it (defines the local projected line); ``edge`` (N,) edge
    index; ``uv`` (N, 2) projection of P [px]; ``normal`` (N, 2) unit image normal of the
    projected edge at the site; ``state`` (N,) :class:`~.moving_edges.SiteState` codes.
    """

    P: F64
    Q: F64
    edge: NDArray[np.int64]
    uv: F64
    normal: F64
    state: NDArray[np.int8]

    @property
    def n(self) -> int:
        return int(self.P.shape[0])


def _clip_near(A: F64, B: F64, za: F64, zb: F64, z_near: float) -> tuple[F64, F64, NDArray[np.bool_]]:
    """Clip 3-D segments (slope frame, camera depths za, zb) to depth > z_near."""
    keep = (za > z_near) | (zb > z_near)
    A2, B2 = A.copy(), B.copy()
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (z_near - za) / (zb - za)
    fa = (za <= z_near) & keep
    fb = (zb <= z_near) & keep
    A2[fa] = A[fa] + t[fa, None] * (B[fa] - A[fa])
    B2[fb] = A[fb] + t[fb, None] * (B[fb] - A[fb])
    return A2, B2, keep


_FIELD_CACHE: dict[tuple[Any, ...], float] = {}
_BOUNDS_CACHE: dict[tuple[Any, ...], F64] = {}


def _view_bounds(camera: PinholeCamera, expand: float = 0.05) -> F64:
    """(xmin, xmax, ymin, ymax) of normalised (undistorted) coordinates covering the image, cached.

    The bounding box of the undistorted image border, widened by ``expand`` of its size:
    every visible point lies inside, so segments can be clipped to it before sampling.
    """
    key = (camera.width, camera.height, tuple(camera.K.ravel()), tuple(camera.D), expand)
    if key not in _BOUNDS_CACHE:
        w, h = camera.width - 0.5, camera.height - 0.5
        s = np.linspace(0.0, 1.0, 33)
        border = np.concatenate(
            [
                np.c_[-0.5 + s * (w + 0.5), np.full_like(s, -0.5)],
                np.c_[-0.5 + s * (w + 0.5), np.full_like(s, h)],
                np.c_[np.full_like(s, -0.5), -0.5 + s * (h + 0.5)],
                np.c_[np.full_like(s, w), -0.5 + s * (h + 0.5)],
            ]
        )
        xy = camera.undistort_points(border)
        xy = xy[np.all(np.isfinite(xy), axis=1)]
        if xy.shape[0] < 4:  # distortion does not invert: fall back to the pinhole box
            xy = (border - camera.K[:2, 2]) / np.diag(camera.K)[:2]
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        pad = expand * (hi - lo)
        _BOUNDS_CACHE[key] = np.array([lo[0] - pad[0], hi[0] + pad[0], lo[1] - pad[1], hi[1] + pad[1]])
    return _BOUNDS_CACHE[key]


def clip_to_frustum(A: F64, B: F64, R: F64, t: F64, bounds: F64, z_near: float) -> tuple[F64, F64, NDArray[np.bool_]]:
    """Clip slope-frame segments A→B (N, 3) to the camera's view frustum (Liang–Barsky).

    Frustum: z > z_near and xmin <= x/z <= xmax, ymin <= y/z <= ymax in camera_optical
    (``bounds`` from :func:`_view_bounds`).  Returns the clipped end points and a mask of
    segments with a visible part.
    """
    Ac, Bc = A @ R.T + t, B @ R.T + t
    xmin, xmax, ymin, ymax = bounds

    # constraints g . p + c >= 0 as (N, 5) values at A and B
    def g(P: F64) -> F64:
        x, y, z = P[:, 0], P[:, 1], P[:, 2]
        return np.stack([z - z_near, x - xmin * z, xmax * z - x, y - ymin * z, ymax * z - y], axis=1)

    fa, fb = g(Ac), g(Bc)
    d = fb - fa
    t0 = np.zeros(A.shape[0])
    t1 = np.ones(A.shape[0])
    with np.errstate(divide="ignore", invalid="ignore"):
        tc = -fa / d
    enter = d > 0  # f grows along the segment: constraint becomes satisfied at tc
    leave = d < 0
    t0 = np.maximum(t0, np.where(enter, tc, 0.0).max(axis=1))
    t1 = np.minimum(t1, np.where(leave, tc, 1.0).min(axis=1))
    parallel_out = np.any((d == 0) & (fa < 0), axis=1)
    keep = (t1 > t0) & ~parallel_out
    D = B - A
    return A + t0[:, None] * D, A + t1[:, None] * D, keep


def _field_radius2(camera: PinholeCamera) -> float:
    """1.5 x the squared normalised radius of the image corners (cached per calibration).

    Points beyond it are outside the calibrated field, where the distortion polynomial may fold back.
    """
    key = (camera.width, camera.height, tuple(camera.K.ravel()), tuple(camera.D))
    if key not in _FIELD_CACHE:
        w, h = camera.width - 1, camera.height - 1
        c = camera.undistort_points(np.array([[0, 0], [w, 0], [0, h], [w, h]], dtype=np.float64))
        _FIELD_CACHE[key] = float(np.max(np.sum(c**2, axis=1)) * 1.5) if np.all(np.isfinite(c)) else float("inf")
    return _FIELD_CACHE[key]


def sample_sites(
    model: TrackerModel,
    camera: PinholeCamera,
    T_camera_slope: F64,
    sample_step_px: float,
    margin_px: float,
    max_sites_per_edge: int = 200,
    occlusion: OcclusionTester | None = None,
    z_near: float = 0.05,
) -> Sites:
    """Sample sites every ``sample_step_px`` [px] along the front-facing projected edges.

    Edges are clipped to depth > ``z_near`` [m]; sites whose search line would leave the
    image (``margin_px`` from the border) are OUT_OF_IMAGE, sites behind the occlusion
    surface OCCLUDED, the rest OK (to be searched).  Spacing is uniform in 3-D along each
    edge with the count set by the projected length.
    """
    from rock_tracking.tracker.moving_edges import SiteState  # local: avoid an import cycle

    R, t = T_camera_slope[:3, :3], T_camera_slope[:3, 3]
    vis = np.flatnonzero(front_facing_edges(model, T_camera_slope))
    A, B, keep = clip_to_frustum(model.segments[vis, 0], model.segments[vis, 1], R, t, _view_bounds(camera), z_near)
    vis, A, B = vis[keep], A[keep], B[keep]
    empty = Sites(
        np.zeros((0, 3)),
        np.zeros((0, 3)),
        np.zeros(0, np.int64),
        np.zeros((0, 2)),
        np.zeros((0, 2)),
        np.zeros(0, np.int8),
    )
    if vis.size == 0:
        return empty
    ends = camera.project(np.concatenate([A, B]) @ R.T + t)
    ua, ub = ends[: vis.size], ends[vis.size :]
    length = np.linalg.norm(ub - ua, axis=1)
    length = np.where(np.isfinite(length), length, 0.0)
    # +1e-9: a length at a whole number of steps gives the same count here and in the compiled kernel
    count = np.clip(np.floor(length / sample_step_px + 1e-9).astype(np.int64), 0, max_sites_per_edge)
    count = np.where(length >= 0.5 * sample_step_px, np.maximum(count, 1), 0)
    total = int(count.sum())
    if total == 0:
        return empty
    seg = np.repeat(np.arange(vis.size), count)
    first = np.cumsum(count) - count
    k = np.arange(total) - np.repeat(first, count)
    tt = (k + 0.5) / np.repeat(count, count)
    D = B[seg] - A[seg]
    P = A[seg] + tt[:, None] * D
    Q = P + (0.5 / np.repeat(count, count))[:, None] * D  # half a site spacing further along the edge
    Pc, Qc = P @ R.T + t, Q @ R.T + t
    uvq = camera.project(np.concatenate([Pc, Qc]))
    uv, uq = uvq[:total], uvq[total:]
    tang = uq - uv
    tl = np.linalg.norm(tang, axis=1)
    ok_t = np.isfinite(tl) & (tl > 1e-9)
    tang = tang / np.where(ok_t, tl, 1.0)[:, None]
    normal = np.stack([-tang[:, 1], tang[:, 0]], axis=1)
    state = np.full(total, SiteState.OK, dtype=np.int8)
    # out of image: the search line must stay inside; also reject points outside the calibrated field
    xy = Pc[:, :2] / Pc[:, 2:3]
    rmax2 = _field_radius2(camera)
    inside = camera.in_image(uv, margin=margin_px) & ok_t & (np.sum(xy**2, axis=1) < rmax2) & (Pc[:, 2] > z_near)
    state[~inside] = SiteState.OUT_OF_IMAGE
    if occlusion is not None and np.any(inside):
        idx = np.flatnonzero(inside)
        occ = occlusion.occluded(P[idx], camera_center_slope(T_camera_slope))
        state[idx[occ]] = SiteState.OCCLUDED
    return Sites(P=P, Q=Q, edge=vis[seg], uv=np.nan_to_num(uv), normal=normal, state=state)


def project_edges(model: TrackerModel, camera: PinholeCamera, T_camera_slope: F64, step_px: float = 4.0) -> list[F64]:
    """Polylines (each (K, 2) [px]) of the front-facing edges at a pose, for drawing (curved by distortion)."""
    R, t = T_camera_slope[:3, :3], T_camera_slope[:3, 3]
    out: list[F64] = []
    vis = np.flatnonzero(front_facing_edges(model, T_camera_slope))
    A, B = model.segments[vis, 0], model.segments[vis, 1]
    za, zb = A @ R[2] + t[2], B @ R[2] + t[2]
    A, B, keep = _clip_near(A, B, za, zb, 0.05)
    for a, b in zip(A[keep], B[keep]):
        ends = camera.project(np.stack([a, b]) @ R.T + t)
        n = int(np.clip(np.nan_to_num(np.linalg.norm(ends[1] - ends[0])) / step_px, 1, 100))
        s = np.linspace(0.0, 1.0, n + 1)[:, None]
        pts = camera.project((a + s * (b - a)) @ R.T + t)
        if np.all(np.isfinite(pts)):
            out.append(pts)
    return out
