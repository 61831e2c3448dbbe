"""VGSI: visual-geometric synthetic images along a horizontal camera path (paper §2.4, figure 11).

At each camera position the textured mesh is rendered, Canny edges are detected,
and the dominant structural planes are drawn coloured by joint set (their mesh
faces, see :func:`rock_susceptibility.template.planes.assign_faces`, so occlusion
is exact).  The synthetic image is the Canny edges over the planes.

Scores per position, following the paper's three criteria for *visually prominent
edges*:

1. ``c1`` — coincidence: the share of Canny edge pixels that lie within
   ``support_px`` of a sharp boundary of a dominant plane (the rest is clutter from
   small planes, rough surface, texture and shadows).
2. ``c2`` — detectability: the share of the boundary length of non-grazing dominant
   planes (view angle ≤ ``max_view_angle_deg``) that has Canny support within
   ``support_px``.
3. ``c3`` — extractability: the share of plane boundary length that is geometrically
   sharp — a crease (normal change ≥ ``crease_deg``) or a depth jump ≥
   ``laplace_mm`` — so it is a contour of the plane's patch, not a blunt rounded edge.

A dominant plane is *prominent* in a view when it covers ≥ ``min_plane_frac`` of the
image, is seen at ≤ ``max_view_angle_deg``, ≥ ``min_support`` of its boundary is both
supported and sharp, and that supported sharp boundary is at least ``min_boundary_frac``
of (W + H) long (a long trace, not a fragment cut by the image frame).  The position score is
``c1 × Σ_prominent sqrt(L_p / (W + H))`` with ``L_p`` a plane's supported sharp boundary
length [px]: it grows with the number and size of sharply bounded planes, the square
root favouring many planes over one long outline (the paper prefers views with many
prominent planes, figure 11a, over one dominant plane, 11c), and falls with clutter
(``c1``).  That is the *paper score* (``ViewScore.features["paper_score"]``).

Observability (issue 29 §4): the tracker measures each template edge only along its image normal, so a view
whose outlines are all parallel leaves the motion along them unobserved however long they are, and one whose
outlines bunch in the centre leaves the roll weak.  The position score is the paper score times
``(obs_lambda_min_img / obs_lambda_iso) ** obs_exponent`` (:func:`combine_score`): the smallest eigenvalue of
the image-plane pose information (sideways, up-down, roll; :func:`edge_information`) per supported sharp
outline pixel of the prominent planes, relative to evenly spread edges of every direction.  The exponent 1/2
is not fitted: it makes the factor scale like ``1 / sigma`` of the worst-observed direction, the square-root
law by which the paper score grows with outline length.  ``obs_exponent`` 0 gives the paper score.
:func:`view_features` also reports the full 6-DoF information, the edges' direction spread, their contrast
against the photo texture, clutter and the mean view angle; ``rockar bench chain --vgsi-only`` measures how
each predicts the tracked inlier ratio (docs/METHOD.md).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, TypeVar

import cv2
import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from rock_susceptibility.template.geometry import sample_segments
from rock_susceptibility.template.planes import StructuralPlane
from rock_susceptibility.template.views import MeshView, ViewRender, project_points

__all__ = [
    "PlaneScore",
    "VgsiParams",
    "VgsiResult",
    "ViewScore",
    "analyse_view",
    "compose_synthetic",
    "set_colour",
    "sweep",
]

_OFFSETS = [(-2, 0), (2, 0), (0, -2), (0, 2), (-2, -2), (2, 2), (-2, 2), (2, -2)]

ScalarT = TypeVar("ScalarT", bound=np.generic)


@dataclass
class VgsiParams:
    """Knobs of the VGSI scoring (pixel values refer to the full-resolution design camera)."""

    render_scale: float = 0.5
    canny_low: int = 40
    canny_high: int = 110
    blur_px: int = 3
    support_px: float = 2.0
    crease_deg: float = 20.0
    laplace_mm: float = 12.0
    max_view_angle_deg: float = 75.0
    min_plane_frac: float = 0.003
    min_support: float = 0.5
    min_boundary_frac: float = 0.2
    obs_exponent: float = 0.5

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None) -> VgsiParams:
        d = dict(d or {})
        known = {k: d[k] for k in cls.__dataclass_fields__ if k in d}
        return cls(**known)


@dataclass
class PlaneScore:
    """One dominant plane in one view; lengths in pixels of the rendered (scaled) image."""

    plane_id: int
    set_id: str
    pixels: int
    view_angle_deg: float
    boundary_px: int
    supported_frac: float
    sharp_frac: float
    good_px: int  # supported and sharp boundary pixels
    prominent: bool
    anchor: tuple[int, int]  # (u, v) label position in the scaled image


@dataclass
class ViewScore:
    """Scores of one camera position (see the module docstring)."""

    position_m: float
    T_slope_camera: NDArray[np.float64]
    c1: float
    c2: float
    c3: float
    score: float
    n_dominant: int
    n_prominent: int
    canny_px: int
    planes: list[PlaneScore] = field(default_factory=list)
    shading: str = ""
    render_s: float = 0.0
    features: dict[str, float] = field(default_factory=dict)  # diagnostics: see :func:`view_features`

    @property
    def prominent_ids(self) -> list[int]:
        return [p.plane_id for p in self.planes if p.prominent]


@dataclass
class VgsiResult:
    """The sweep: a :class:`ViewScore` per position, the chosen index and the per-view images for the report."""

    views: list[ViewScore]
    best: int
    images: list[dict[str, NDArray[np.float64]]] = field(default_factory=list)

    @property
    def chosen(self) -> ViewScore:
        return self.views[self.best]

    def numbering(self) -> dict[int, int]:
        """Plane id -> the number shown in the synthetic images (1..N over planes prominent anywhere)."""
        ids = sorted({pid for v in self.views for pid in v.prominent_ids})
        return {pid: i + 1 for i, pid in enumerate(ids)}


_SET_COLOURS = [
    (230, 25, 75),
    (60, 180, 75),
    (0, 130, 200),
    (245, 130, 48),
    (145, 30, 180),
    (70, 240, 240),
    (240, 50, 230),
    (210, 245, 60),
]


def set_colour(set_index: int) -> tuple[int, int, int]:
    """RGB colour of joint set J<set_index> (J1 red, J2 green, J3 blue, J4 orange, J5 purple, J6 cyan...)."""
    return _SET_COLOURS[(max(int(set_index), 1) - 1) % len(_SET_COLOURS)]


def _shift(a: NDArray[ScalarT], dy: int, dx: int, fill: Any) -> NDArray[ScalarT]:
    out = np.empty_like(a)
    out[...] = fill
    h, w = a.shape[:2]
    ys, yd = (slice(0, h - dy), slice(dy, h)) if dy >= 0 else (slice(-dy, h), slice(0, h + dy))
    xs, xd = (slice(0, w - dx), slice(dx, w)) if dx >= 0 else (slice(-dx, w), slice(0, w + dx))
    out[yd, xd] = a[ys, xs]
    return out


def sharpness_map(
    depth: NDArray[np.floating[Any]], normal_img: NDArray[np.floating[Any]], crease_deg: float, laplace_m: float
) -> NDArray[np.bool_]:
    """Pixels (H, W) within 2 px of a crease or a depth discontinuity (the paper's two thresholds).

    Crease: the face normal changes by ≥ ``crease_deg`` to a pixel 2 px away.  Depth discontinuity:
    the discrete Laplacian of z-depth along a direction, ``|z(x+o) + z(x-o) - 2 z(x)|`` with ``|o|`` = 2 px,
    is ≥ ``laplace_m`` [m] (a tilted plane has zero Laplacian however oblique), or one side has no surface.
    """
    cos_c = np.cos(np.radians(crease_deg))
    finite = np.isfinite(depth)
    d = np.where(finite, depth, 0.0).astype(np.float64)
    has_n = np.linalg.norm(normal_img, axis=2) > 0
    sharp = np.zeros(depth.shape, dtype=bool)
    for dy, dx in _OFFSETS:
        nn = _shift(normal_img, dy, dx, 0.0)
        dots = np.einsum("hwk,hwk->hw", normal_img, nn)
        sharp |= (dots < cos_c) & has_n & finite & (np.linalg.norm(nn, axis=2) > 0)
    inside = np.ones(depth.shape, dtype=bool)
    for dy, dx in _OFFSETS[::2]:  # one of each opposite pair
        fp, fm = _shift(finite, dy, dx, False), _shift(finite, -dy, -dx, False)
        ip, im = _shift(inside, dy, dx, False), _shift(inside, -dy, -dx, False)
        dp, dm = _shift(d, dy, dx, 0.0), _shift(d, -dy, -dx, 0.0)
        lap = np.abs(dp + dm - 2.0 * d)
        sharp |= finite & fp & fm & (lap >= laplace_m)
        sharp |= finite & ((ip & ~fp) | (im & ~fm))  # a silhouette against the sky
    return sharp


def _view_maps(
    view: ViewRender,
    face_plane: NDArray[np.int64],
    face_normals: NDArray[np.float64],
    params: VgsiParams,
    sup_px: float,
) -> tuple[
    NDArray[np.bool_], NDArray[np.int64], NDArray[np.bool_], NDArray[np.bool_], NDArray[np.bool_], NDArray[np.float32]
]:
    """Per pixel (H, W): Canny edges, plane label (-2 sky, -1 no plane), sharp, edge-supported, plane boundary
    and the blurred grey image's gradient magnitude [grey levels / px]."""
    h, w = view.face_id.shape
    gray = cv2.cvtColor(view.rgb, cv2.COLOR_RGB2GRAY)
    if params.blur_px > 1:
        k = int(params.blur_px) | 1
        gray = cv2.GaussianBlur(gray, (k, k), 0)
    edges = cv2.Canny(gray, params.canny_low, params.canny_high) > 0
    grad = cv2.magnitude(cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3)) / 8.0
    fid = view.face_id
    hit = fid >= 0
    label = np.full(fid.shape, -2, dtype=np.int64)
    label[hit] = face_plane[fid[hit]]
    normal_img = np.zeros((h, w, 3))
    normal_img[hit] = face_normals[fid[hit]]
    sharp = sharpness_map(view.depth, normal_img, params.crease_deg, params.laplace_mm / 1000.0)
    dist_to_edge = cv2.distanceTransform((~edges).astype(np.uint8), cv2.DIST_L2, 3)
    supported = dist_to_edge <= sup_px
    # boundary pixels: label differs from a 4-neighbour
    diff = np.zeros(label.shape, dtype=bool)
    for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        diff |= _shift(label, dy, dx, -99) != label
    diff[0, :] = diff[-1, :] = diff[:, 0] = diff[:, -1] = False  # image frame is not a boundary
    return edges, label, sharp, supported, diff, np.asarray(grad, np.float32)


def _view_cosine(
    mask: NDArray[np.bool_],
    depth: NDArray[np.floating[Any]],
    K: NDArray[np.float64],
    T_slope_camera: NDArray[np.float64],
    normal: NDArray[np.floating[Any]],
) -> float:
    """|cos| of the angle between the plane normal and the ray to the plane's visible pixels (≤ 200 sampled)."""
    vv, uu = np.nonzero(mask)
    sel = np.linspace(0, len(vv) - 1, min(len(vv), 200)).astype(int)
    zz = depth[vv[sel], uu[sel]]
    pts_c = np.stack([(uu[sel] - K[0, 2]) / K[0, 0] * zz, (vv[sel] - K[1, 2]) / K[1, 1] * zz, zz], axis=1)
    pts_s = pts_c @ T_slope_camera[:3, :3].T + T_slope_camera[:3, 3]
    ray = pts_s.mean(axis=0) - T_slope_camera[:3, 3]
    return abs(float(ray @ normal)) / max(float(np.linalg.norm(ray)), 1e-9)


def mask_normals(mask: NDArray[np.bool_]) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Unit image normal (u, v components, (H, W) each) of a region's outline: the gradient of the blurred mask."""
    m = cv2.GaussianBlur(mask.astype(np.float32), (5, 5), 0)
    gu = cv2.Sobel(m, cv2.CV_32F, 1, 0, ksize=3)
    gv = cv2.Sobel(m, cv2.CV_32F, 0, 1, ksize=3)
    n = np.sqrt(gu * gu + gv * gv)
    n[n < 1e-6] = np.inf
    return np.asarray(gu / n, np.float32), np.asarray(gv / n, np.float32)


def edge_information(
    uv: NDArray[np.float64],
    normals: NDArray[np.float64],
    depth: NDArray[np.float64],
    K: NDArray[np.float64],
    distance_m: float | None = None,
) -> NDArray[np.float64]:
    """Mean Fisher information (6, 6) of the pose per edge pixel, for edge measurements along their normals.

    An edge pixel at ``uv`` (N, 2) [px] with image normal ``normals`` (N, 2) and z-depth ``depth`` (N,) [m] measures
    only the displacement along its normal (the aperture problem: a moving edge sees nothing along itself).  Its
    Jacobian row is ``n^T d(pixel)/d(xi)`` for a small camera-frame twist ``xi = (t / distance, omega)``; pixel
    displacements are taken in focal-length units and the translation in units of the mean distance
    (``distance_m``, default the mean depth), so both blocks are in radians.  The smallest eigenvalue is the
    worst-observed pose direction: it is 0 when all edges are parallel (the motion along them is invisible).
    """
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    nrm = np.asarray(normals, np.float64).reshape(-1, 2)
    z = np.asarray(depth, np.float64).reshape(-1)
    ok = np.isfinite(z) & (z > 0) & np.isfinite(nrm).all(axis=1) & (np.hypot(nrm[:, 0], nrm[:, 1]) > 1e-6)
    uv, nrm, z = uv[ok], nrm[ok], z[ok]
    if len(z) == 0:
        return np.zeros((6, 6))
    fx, fy = float(K[0, 0]), float(K[1, 1])
    x = (uv[:, 0] - K[0, 2]) / fx  # normalised image coordinates
    y = (uv[:, 1] - K[1, 2]) / fy
    d = float(np.mean(z)) if distance_m is None else float(distance_m)
    # the normal in normalised coordinates (pixels scale by fx, fy)
    nx, ny = nrm[:, 0] * fx, nrm[:, 1] * fy
    nn = np.hypot(nx, ny)
    nx, ny = nx / nn, ny / nn
    iz = d / z
    # d(x, y)/dt (t in units of d) and d(x, y)/domega (left perturbation X' = X + omega x X + t)
    rows = np.stack(
        [
            nx * iz,
            ny * iz,
            -(nx * x + ny * y) * iz,
            -nx * x * y - ny * (1 + y * y),
            nx * (1 + x * x) + ny * x * y,
            -nx * y + ny * x,
        ],
        axis=1,
    )
    return np.asarray(rows.T @ rows / len(rows), np.float64)


def isotropic_information(K: NDArray[np.float64], width: int, height: int) -> float:
    """Smallest eigenvalue of the image-plane information (sideways, up-down, roll) per outline pixel for edges
    of every direction spread evenly over a ``width`` x ``height`` image with intrinsics ``K``:
    ``min(1/2, mean(x^2 + y^2) / 2)`` in normalised coordinates (the reference that makes
    ``obs_lambda_min_img`` unit-free; it does not change with the render scale)."""
    x = (np.arange(int(width), dtype=np.float64) - K[0, 2]) / K[0, 0]
    y = (np.arange(int(height), dtype=np.float64) - K[1, 2]) / K[1, 1]
    return float(min(0.5, 0.5 * (np.mean(x * x) + np.mean(y * y))))


def view_features(
    good: NDArray[np.bool_],
    nrm_u: NDArray[np.float32],
    nrm_v: NDArray[np.float32],
    label: NDArray[np.int64],
    edges: NDArray[np.bool_],
    grad: NDArray[np.float32],
    near_boundary: NDArray[np.bool_],
    depth: NDArray[np.floating[Any]],
    K: NDArray[np.float64],
) -> dict[str, float]:
    """Diagnostics of one view from the supported sharp outline pixels ``good`` of its prominent planes.

    ``obs_lambda_min`` / ``obs_logdet``: the smallest eigenvalue and log-determinant of
    :func:`edge_information` (the pose's observability, per edge pixel); ``obs_cond``: the condition number;
    ``obs_lambda_min_img``: the smallest eigenvalue of its image-plane block (sideways, up-down, roll), and
    ``obs_lambda_iso`` that of evenly spread edges of every direction (:func:`isotropic_information`);
    ``dir_spread``: 1 - the length of the mean doubled-angle unit vector of the edge normals (0: all parallel,
    1: every direction alike); ``edge_px_frac``: those pixels per (W + H); ``contrast_ratio``: the median grey
    gradient on them over the median on the rock away from outlines (the edges against the photo texture);
    ``clutter_density``: the share of rock pixels away from outlines that are Canny edges; ``rock_frac``: the
    image share showing rock.
    """
    h, w = label.shape
    vv, uu = np.nonzero(good)
    feats: dict[str, float] = {"edge_px_frac": len(vv) / float(w + h), "rock_frac": float((label > -2).mean())}
    feats["obs_lambda_iso"] = isotropic_information(K, w, h)
    rock_in = (label > -2) & ~near_boundary
    g_in = grad[rock_in]
    g_med_in = float(np.median(g_in)) if g_in.size else float("nan")
    feats["clutter_density"] = float(edges[rock_in].mean()) if rock_in.any() else float("nan")
    if len(vv) < 6:
        feats.update(
            {
                "obs_lambda_min": 0.0,
                "obs_lambda_min_img": 0.0,
                "obs_logdet": 6.0 * np.log(1e-30),
                "obs_cond": 1e30,
                "dir_spread": 0.0,
            }
        )
        feats["contrast_ratio"] = float("nan")
        return feats
    nu, nv = nrm_u[vv, uu].astype(np.float64), nrm_v[vv, uu].astype(np.float64)
    has = (np.hypot(nu, nv) > 1e-6) & np.isfinite(depth[vv, uu])  # a 1-px sliver's blurred mask may be flat
    vv, uu, nu, nv = vv[has], uu[has], nu[has], nv[has]
    if len(vv) < 6:
        feats.update({"obs_lambda_min": 0.0, "obs_lambda_min_img": 0.0, "obs_logdet": 6.0 * np.log(1e-30)})
        feats.update({"obs_cond": 1e30, "dir_spread": 0.0, "contrast_ratio": float("nan")})
        return feats
    H = edge_information(np.stack([uu, vv], axis=1), np.stack([nu, nv], axis=1), depth[vv, uu], K)
    ev = np.linalg.eigvalsh(H)
    lam_min = max(float(ev[0]), 0.0)
    feats["obs_lambda_min"] = lam_min
    feats["obs_logdet"] = float(np.sum(np.log(np.maximum(ev, 1e-30))))
    feats["obs_cond"] = float(ev[-1] / max(lam_min, 1e-30))
    ix = [0, 1, 5]  # the image-plane motions: sideways, up-down, roll about the optical axis
    feats["obs_lambda_min_img"] = max(float(np.linalg.eigvalsh(H[np.ix_(ix, ix)])[0]), 0.0)
    ang2 = 2.0 * np.arctan2(nv, nu)
    feats["dir_spread"] = 1.0 - float(np.hypot(np.mean(np.cos(ang2)), np.mean(np.sin(ang2))))
    g_b = float(np.median(grad[vv, uu]))
    feats["contrast_ratio"] = g_b / max(g_med_in, 1e-3) if np.isfinite(g_med_in) else float("nan")
    return feats


def combine_score(paper: float, feats: dict[str, float], params: VgsiParams) -> float:
    """The position score: the paper's score times ``(obs_lambda_min_img / obs_lambda_iso) ** obs_exponent``.

    ``obs_lambda_min_img`` is the smallest eigenvalue of the image-plane information (sideways, up-down, roll
    about the optical axis) per supported sharp outline pixel of the prominent planes, ``obs_lambda_iso`` the
    same for edges of every direction spread evenly over the image: the factor is 0 when all outlines are
    parallel (the motion along them is unobservable) or bunched at the centre (roll), about 1 for a well spread
    outline.  With the exponent 1/2 it scales like ``1 / sigma`` of the worst-observed direction, the square-root
    law by which the paper's score grows with the supported outline length.  ``obs_exponent`` 0: the paper score.
    """
    if params.obs_exponent == 0.0:
        return float(paper)
    lam = max(float(feats.get("obs_lambda_min_img", 0.0)), 0.0)
    iso = float(feats.get("obs_lambda_iso", 0.0))
    if not np.isfinite(lam) or not iso > 0:
        return 0.0
    return float(paper) * float((lam / iso) ** float(params.obs_exponent))


def analyse_view(
    view: ViewRender,
    face_plane: NDArray[np.int64],
    face_normals: NDArray[np.float64],
    planes: dict[int, StructuralPlane],
    K: NDArray[np.float64],
    T_slope_camera: NDArray[np.float64],
    params: VgsiParams,
    position_m: float = 0.0,
) -> tuple[ViewScore, dict[str, NDArray[Any]]]:
    """Score one rendered view (``K`` is the intrinsics of the rendered image)."""
    h, w = view.face_id.shape
    sup_px = max(1.0, params.support_px * params.render_scale)
    edges, label, sharp, supported, diff, grad = _view_maps(view, face_plane, face_normals, params, sup_px)
    min_px = max(20, int(params.min_plane_frac * h * w))
    cos_graze = np.cos(np.radians(params.max_view_angle_deg))
    plane_scores: list[PlaneScore] = []
    ids, counts = np.unique(label[label >= 0], return_counts=True)
    good_boundary = np.zeros(label.shape, dtype=bool)  # sharp boundary pixels of dominant planes
    total_b = total_sup = total_sharp = 0
    total_b_ng = total_sup_ng = 0
    prom_good = np.zeros(label.shape, dtype=bool)  # supported sharp boundary pixels of prominent planes
    nrm_u = np.zeros(label.shape, dtype=np.float32)  # their boundary normal in the image (unit, per plane)
    nrm_v = np.zeros(label.shape, dtype=np.float32)
    graze_w = graze_sum = 0.0
    for pid, cnt in zip(ids.tolist(), counts.tolist()):
        if cnt < min_px or pid not in planes:
            continue
        pl = planes[pid]
        mask = label == pid
        bnd = mask & diff
        nb = int(bnd.sum())
        cosv = _view_cosine(mask, view.depth, K, T_slope_camera, pl.normal)
        view_angle = float(np.degrees(np.arccos(np.clip(cosv, 0.0, 1.0))))
        sup_b = bnd & supported
        sharp_b = bnd & sharp
        good = sup_b & sharp
        good_boundary |= sharp_b
        nsup, nsharp, ngood = int(sup_b.sum()), int(sharp_b.sum()), int(good.sum())
        total_b += nb
        total_sup += nsup
        total_sharp += nsharp
        if cosv >= cos_graze:
            total_b_ng += nb
            total_sup_ng += nsup
        dt = cv2.distanceTransform(np.pad(mask, 1).astype(np.uint8), cv2.DIST_L2, 3)[1:-1, 1:-1]
        ay, ax = np.unravel_index(int(np.argmax(dt)), dt.shape)
        prominent = bool(
            cosv >= cos_graze
            and nb > 0
            and ngood / nb >= params.min_support
            and ngood >= params.min_boundary_frac * (w + h)
        )
        if prominent:
            gu, gv = mask_normals(mask)
            prom_good |= good
            nrm_u[good], nrm_v[good] = gu[good], gv[good]
            graze_sum += ngood * view_angle
            graze_w += ngood
        plane_scores.append(
            PlaneScore(
                plane_id=int(pid),
                set_id=pl.set_id,
                pixels=int(cnt),
                view_angle_deg=view_angle,
                boundary_px=nb,
                supported_frac=nsup / nb if nb else 0.0,
                sharp_frac=nsharp / nb if nb else 0.0,
                good_px=ngood,
                prominent=prominent,
                anchor=(int(ax), int(ay)),
            )
        )
    near_boundary = cv2.dilate(good_boundary.astype(np.uint8), np.ones((3, 3), np.uint8), iterations=int(round(sup_px)))
    n_edges = int(edges.sum())
    c1 = float((edges & (near_boundary > 0)).sum() / n_edges) if n_edges else 0.0
    c2 = total_sup_ng / total_b_ng if total_b_ng else 0.0
    c3 = total_sharp / total_b if total_b else 0.0
    # concave in each plane's share: n planes with boundary L/n each score sqrt(n) times one plane with L
    paper = c1 * sum(np.sqrt(p.good_px / float(w + h)) for p in plane_scores if p.prominent)
    feats = view_features(prom_good, nrm_u, nrm_v, label, edges, grad, near_boundary > 0, view.depth, K)
    feats["paper_score"] = float(paper)
    feats["view_angle_deg_mean"] = graze_sum / graze_w if graze_w else float("nan")
    score = combine_score(paper, feats, params)
    vs = ViewScore(
        position_m=float(position_m),
        T_slope_camera=np.asarray(T_slope_camera, dtype=np.float64),
        c1=c1,
        c2=float(c2),
        c3=float(c3),
        score=float(score),
        n_dominant=len(plane_scores),
        n_prominent=sum(p.prominent for p in plane_scores),
        canny_px=n_edges,
        planes=plane_scores,
        shading=view.shading,
        features=feats,
    )
    return vs, {"rgb": view.rgb, "edges": edges, "label": label}


def segment_gradient_support(
    segments: NDArray[np.float64],
    rgb: NDArray[np.uint8],
    depth: NDArray[np.floating[Any]],
    K: NDArray[np.float64],
    T_slope_camera: NDArray[np.float64],
    radius_px: float = 2.0,
    canny: tuple[int, int] = (40, 110),
    blur_px: int = 3,
    depth_tol_m: float = 0.05,
    step_m: float = 0.01,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per segment (M,): visible length [m] and the part of it with a Canny edge within ``radius_px`` [m].

    Samples every ``step_m`` along each segment; a sample is visible when in front of the camera, inside
    the image and not behind the rendered surface (``depth`` z-depth within ``depth_tol_m`` + 1 %).
    """
    h, w = depth.shape
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    if blur_px > 1:
        gray = cv2.GaussianBlur(gray, (int(blur_px) | 1,) * 2, 0)
    edges = cv2.Canny(gray, canny[0], canny[1]) > 0
    dist = cv2.distanceTransform((~edges).astype(np.uint8), cv2.DIST_L2, 5)
    segs = np.asarray(segments, dtype=np.float64)
    m = len(segs)
    if m == 0:
        return np.zeros(0), np.zeros(0)
    lengths = np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1)
    counts = np.maximum(1, np.ceil(lengths / step_m).astype(np.int64))
    owner = np.repeat(np.arange(m), counts)
    pts, wlen = sample_segments(segs, step_m)
    uv, z = project_points(pts, T_slope_camera, K)
    ok = (z > 0.05) & (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
    ui = np.clip(np.rint(uv[:, 0]).astype(int), 0, w - 1)
    vi = np.clip(np.rint(uv[:, 1]).astype(int), 0, h - 1)
    near = np.zeros(len(pts), dtype=bool)  # an edge pixel may show either side: test a small window
    for dy in (-2, 0, 2):
        for dx in (-2, 0, 2):
            d = depth[np.clip(vi + dy, 0, h - 1), np.clip(ui + dx, 0, w - 1)]
            near |= z <= d + depth_tol_m + 0.01 * z
    vis = ok & near
    sup = vis & (dist[vi, ui] <= radius_px)
    vis_len = np.bincount(owner, weights=wlen * vis, minlength=m)
    sup_len = np.bincount(owner, weights=wlen * sup, minlength=m)
    return vis_len.astype(np.float64), sup_len.astype(np.float64)


def compose_synthetic(
    images: dict[str, NDArray[np.float64]],
    vs: ViewScore,
    planes: dict[int, StructuralPlane],
    numbering: dict[int, int],
) -> NDArray[np.uint8]:
    """Figure-11-like panel (RGB uint8): Canny (top left), planes by set (top right), synthetic image (bottom)."""
    edges, label = images["edges"], images["label"]
    h, w = label.shape
    plane_img = np.full((h, w, 3), 255, dtype=np.uint8)
    plane_img[label == -1] = (215, 215, 215)
    plane_img[label == -2] = (245, 245, 255)
    for pid in np.unique(label[label >= 0]).tolist():
        pl = planes.get(pid)
        if pl is not None:
            plane_img[label == pid] = set_colour(pl.set_index)
    canny_img = np.full((h, w, 3), 255, dtype=np.uint8)
    canny_img[edges] = 0
    synth = plane_img.copy()
    synth[edges] = 0
    for ps in vs.planes:
        if ps.prominent and ps.plane_id in numbering:
            txt = str(numbering[ps.plane_id])
            org = (max(0, ps.anchor[0] - 6 * len(txt)), min(h - 2, ps.anchor[1] + 6))
            cv2.putText(synth, txt, org, cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 3, cv2.LINE_AA)
            cv2.putText(synth, txt, org, cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    sets = sorted({planes[p].set_index for p in np.unique(label[label >= 0]).tolist() if p in planes})
    for i, si in enumerate(sets):  # legend: joint set colours
        y0 = h - 14 * (len(sets) - i) - 4
        cv2.rectangle(synth, (6, y0), (16, y0 + 10), set_colour(si), -1)
        cv2.putText(synth, f"J{si}", (20, y0 + 10), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    top = np.concatenate([cv2.resize(canny_img, (w // 2, h // 2)), cv2.resize(plane_img, (w - w // 2, h // 2))], axis=1)
    out = np.concatenate([top, synth], axis=0)
    cv2.putText(
        out,
        f"{vs.position_m:+.1f} m  score {vs.score:.3f}  prominent {vs.n_prominent}",
        (6, h // 2 + 18),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.5,
        (20, 20, 20),
        1,
        cv2.LINE_AA,
    )
    return out


def sweep(
    mesh_view: MeshView,
    face_plane: NDArray[np.int64],
    planes: dict[int, StructuralPlane],
    K: NDArray[np.float64],
    width: int,
    height: int,
    positions: NDArray[np.float64],
    poses: list[NDArray[np.float64]],
    params: VgsiParams,
    keep_images: bool = True,
    progress: bool = True,
    sun_dir: Any = None,
) -> VgsiResult:
    """Render and score every position; the best is the highest score (ties: nearest the midpoint)."""
    s = params.render_scale
    Ks = np.asarray(K, dtype=np.float64).copy()
    Ks[:2] *= s
    Ks[0, 2] = (K[0, 2] + 0.5) * s - 0.5
    Ks[1, 2] = (K[1, 2] + 0.5) * s - 0.5
    ws, hs = max(16, int(round(width * s))), max(16, int(round(height * s)))
    views: list[ViewScore] = []
    images: list[dict[str, NDArray[np.float64]]] = []
    kw = {} if sun_dir is None else {"sun_dir": sun_dir}
    for pos, T in tqdm(list(zip(positions, poses)), desc="VGSI", unit="pos", disable=not progress, leave=False):
        t0 = time.perf_counter()
        r = mesh_view.render(Ks, ws, hs, T, **kw)
        vs, img = analyse_view(r, face_plane, mesh_view.normals, planes, Ks, T, params, float(pos))
        vs.render_s = time.perf_counter() - t0
        views.append(vs)
        if keep_images:
            images.append(img)
    scores = np.array([v.score for v in views])
    order = np.lexsort((np.abs(np.asarray(positions, dtype=float)), -scores))
    return VgsiResult(views=views, best=int(order[0]), images=images)
