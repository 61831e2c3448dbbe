"""A simulated UAV photogrammetry survey of a true synthetic site (issue 23 §2).

The office never has the rock, only what a UAV survey made of it.  :func:`simulate_survey` turns a
true site (any :class:`~rock_sim.site.Site`, e.g. from :mod:`.dfn`) into those products:

- **dense cloud** — rays from simulated UAV stations (a grid in front of the face) are cast into the
  true mesh with Open3D's ``RaycastingScene``, so the density falls with range and view angle, and
  whatever no station sees (behind occluders, under overhangs) is a hole.  A point survives dense
  matching with probability ``cos(view angle)`` (none beyond ``max_view_angle_deg``).  The surface is
  smoothed over ``edge_smoothing_m`` (an MVS patch: edges come out rounded), then each point is
  displaced along its ray by Gaussian noise whose standard deviation grows linearly with range from
  ``noise_min_m`` (at the nearest station range) to ``noise_max_m`` (at the farthest);
- **mesh** — Open3D screened Poisson reconstruction of that cloud (normals oriented to the stations),
  its low-density skirt cropped, then quadric decimation to ``mesh_triangles`` (its edges are blunter
  than the rock's); vertex colours from the cloud;
- **texture** — as photogrammetry software textures its mesh from the photos: the true rock is rendered
  from every station (the flight day's sun ``flight_sun_dir`` with its cast shadows, not the field
  session's), the mesh gets a UV atlas (xatlas, deterministic: :func:`uv_atlas`), and each texel takes the colour of
  the photo that sees its point most frontally (a depth test against the photo's depth map, the point
  mapped back through the georeferencing error, since the photos were taken of the real rock).  So the
  texture shows the rock's sharp edges, and the flight day's shadows, on a mesh whose geometry is blunt;
  texels no photo sees keep the cloud's vertex colours;
- **georeferencing error** — a similarity applied to both: ``p' = s R p + t`` with ``|t| =
  translation_m`` along a random direction, ``R`` a rotation of ``rotation_deg`` about a random axis
  and ``s = 1 ± scale_error``.

Everything is seeded and written to ``survey.json`` (``format_version`` 1): the error model, the exact
transform, the stations and the realised figures (noise RMS, points, coverage).  Ground truth per point
(true position before noise and georeferencing, true facet) is in ``survey_truth.npz``, never in the
products themselves.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import open3d as o3d
import xatlas
from numpy.typing import NDArray
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from rock_geometry.errors import ConfigError, FormatVersionError
from rock_sim.site import Site
from rock_sim.site_io import _write_ply, load_site

FORMAT_VERSION = 1
KIND = "rockar_sim_survey"
META_FILE = "survey.json"
CLOUD_FILE = "cloud.ply"
MESH_FILE = "mesh.ply"  # untextured (vertex colours), when texture_size is 0
OBJ_FILE = "mesh.obj"  # textured: + mesh.mtl + mesh_texture.jpg
MTL_FILE = "mesh.mtl"
TEXTURE_FILE = "mesh_texture.jpg"
TRUTH_FILE = "survey_truth.npz"


class SurveyError(ConfigError):
    """Invalid survey configuration or directory."""


@dataclass
class SurveyErrorModel:
    """The survey's error model (lengths in metres, angles in degrees).

    Attributes:
        seed: seeds every random draw of the survey.
        standoff_m: horizontal distance of the UAV stations from the face.
        station_rows, station_cols: grid of stations (rows in height, columns along the face).
        station_heights_frac: lowest / highest station height as a fraction of the face height.
        angular_step_deg: angle between neighbouring rays of a station (density: standoff x step).
        max_view_angle_deg: beyond this angle between ray and surface normal nothing is matched.
        edge_smoothing_m: radius of the surface smoothing (MVS patch) that rounds edges.
        noise_min_m, noise_max_m: range noise std at the nearest / farthest station range.
        translation_m, rotation_deg, scale_error: georeferencing error magnitudes.
        poisson_depth: octree depth of the Poisson reconstruction.
        density_crop_quantile: Poisson vertices of lower density than this quantile are cropped.
        mesh_triangles: target triangle count after decimation.
        texture_size: side of the square texture atlas [texel] (0: no texture, vertex colours only).
        photo_width, photo_height, photo_focal_px: the UAV camera that textures the mesh.
        flight_sun_dir: direction towards the sun on the flight day (slope frame).
        output_spacing_m: the delivered cloud keeps one point per voxel of this size (0: all points); the
            mesh is reconstructed from the dense cloud first.  Only a delivery size: real dense clouds are
            thinned the same way before they are shared.
    """

    seed: int = 0
    standoff_m: float = 9.0
    station_rows: int = 2
    station_cols: int = 4
    station_heights_frac: tuple[float, float] = (0.7, 1.3)
    angular_step_deg: float = 0.12
    max_view_angle_deg: float = 80.0
    edge_smoothing_m: float = 0.03
    noise_min_m: float = 0.01
    noise_max_m: float = 0.03
    translation_m: float = 0.04
    rotation_deg: float = 0.1
    scale_error: float = 0.001
    poisson_depth: int = 9
    density_crop_quantile: float = 0.04
    mesh_triangles: int = 40000
    output_spacing_m: float = 0.0
    texture_size: int = 2048
    photo_width: int = 1600
    photo_height: int = 1200
    photo_focal_px: float = 1400.0
    flight_sun_dir: tuple[float, float, float] = (0.45, -0.55, 0.70)


def _validate(m: SurveyErrorModel) -> None:
    if m.station_rows < 1 or m.station_cols < 1:
        raise SurveyError(f"SurveyErrorModel: station_rows/cols must be >= 1, got {m.station_rows}x{m.station_cols}")
    if not 0.01 <= m.angular_step_deg <= 2.0:
        raise SurveyError(f"SurveyErrorModel.angular_step_deg={m.angular_step_deg} outside [0.01, 2]")
    if not 0 <= m.noise_min_m <= m.noise_max_m <= 0.5:
        raise SurveyError(f"SurveyErrorModel: need 0 <= noise_min_m <= noise_max_m <= 0.5, got {m}")
    if not 0 < m.max_view_angle_deg < 90:
        raise SurveyError(f"SurveyErrorModel.max_view_angle_deg={m.max_view_angle_deg} outside (0, 90)")
    if not 0.0 <= m.output_spacing_m <= 0.5:
        raise SurveyError(f"SurveyErrorModel.output_spacing_m={m.output_spacing_m} outside [0, 0.5] m")
    if m.texture_size not in (0, 512, 1024, 2048, 4096):
        raise SurveyError(f"SurveyErrorModel.texture_size={m.texture_size}: choose 0 (none), 512, 1024, 2048 or 4096")
    if m.standoff_m <= 0.5:
        raise SurveyError(f"SurveyErrorModel.standoff_m={m.standoff_m} must exceed 0.5 m")


def georef_transform(m: SurveyErrorModel) -> NDArray[np.float64]:
    """The 4x4 similarity ``p' = s R p + t`` of the model's georeferencing error (seeded)."""
    rng = np.random.default_rng([int(m.seed), 71])
    d = rng.normal(size=3)
    t = m.translation_m * d / np.linalg.norm(d)
    ax = rng.normal(size=3)
    R = Rotation.from_rotvec(math.radians(m.rotation_deg) * ax / np.linalg.norm(ax)).as_matrix()
    s = 1.0 + m.scale_error * (1.0 if rng.uniform() < 0.5 else -1.0)
    T = np.eye(4)
    T[:3, :3] = s * R
    T[:3, 3] = t
    return T


def stations(site: Site, m: SurveyErrorModel) -> NDArray[np.float64]:
    """(S, 3) UAV station positions [m], slope frame: a grid in front of the face, above its foot."""
    e = site.frame.e_w
    hdir = np.array([e[0], e[1], 0.0])
    hdir /= np.linalg.norm(hdir)
    along = np.array([-hdir[1], hdir[0], 0.0])
    c = site.tir_corners.mean(axis=0)
    H = float(site.spec.height_m)
    W = float(site.spec.width_m)
    lo, hi = m.station_heights_frac
    zs = np.linspace(lo * H, hi * H, m.station_rows) if m.station_rows > 1 else np.array([0.5 * (lo + hi) * H])
    xs = np.linspace(-0.4 * W, 0.4 * W, m.station_cols) if m.station_cols > 1 else np.zeros(1)
    base = np.array([c[0], c[1], 0.0]) + m.standoff_m * hdir
    return np.array([base + x * along + np.array([0.0, 0.0, z]) for z in zs for x in xs])


def _station_rays(site: Site, st: NDArray[np.float64], step_deg: float) -> NDArray[np.float32]:
    """Rays (N, 6) from station ``st`` covering the site's bounding box at ``step_deg`` spacing."""
    V = site.vertices
    d = V - st
    az = np.arctan2(d[:, 1], d[:, 0])
    az0 = float(np.median(az))
    az = (az - az0 + np.pi) % (2 * np.pi) - np.pi + az0
    el = np.arctan2(d[:, 2], np.linalg.norm(d[:, :2], axis=1))
    step = math.radians(step_deg)
    A, E = np.meshgrid(np.arange(az.min(), az.max(), step), np.arange(el.min(), el.max(), step))
    dirs = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1).reshape(-1, 3)
    rays = np.empty((len(dirs), 6), np.float32)
    rays[:, :3] = st
    rays[:, 3:] = dirs
    return rays


def _corner_colours(site: Site, prim: NDArray[np.int64], bary: NDArray[np.float32]) -> NDArray[np.uint8]:
    uv = site.uv[prim]  # (N, 3, 2)
    b1, b2 = bary[:, 0:1], bary[:, 1:2]
    st = (1 - b1 - b2) * uv[:, 0] + b1 * uv[:, 1] + b2 * uv[:, 2]
    H, W = site.texture.shape[:2]
    x = np.clip((st[:, 0] * W).astype(np.int64), 0, W - 1)
    y = np.clip(((1.0 - st[:, 1]) * H).astype(np.int64), 0, H - 1)
    colours: NDArray[np.uint8] = site.texture[y, x]
    return colours


def thin_indices(xyz: NDArray[np.float64], spacing_m: float) -> NDArray[np.int64]:
    """Sorted indices keeping the first point of every ``spacing_m`` voxel (all when ``spacing_m`` is 0)."""
    if spacing_m <= 0 or len(xyz) == 0:
        return np.arange(len(xyz), dtype=np.int64)
    cells = np.floor((xyz - xyz.min(axis=0)) / spacing_m).astype(np.int64)
    _, first = np.unique(cells, axis=0, return_index=True)
    return np.sort(first).astype(np.int64)


def look_at(eye: NDArray[np.float64], target: NDArray[np.float64]) -> NDArray[np.float64]:
    """``T_slope_camera`` (OpenCV axes: x right, y down, z forward) at ``eye`` looking at ``target``, z up."""
    z = np.asarray(target, np.float64) - np.asarray(eye, np.float64)
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-9:
        raise SurveyError(f"look_at: the view from {eye} to {target} is vertical; tilt the station")
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, eye
    return T


#: gutter between the atlas's charts [texel of xatlas's packing, before the scaling of :func:`uv_atlas`]:
#: bilinear lookups at a chart border stay on the chart
ATLAS_PADDING_TEXELS = 3


def uv_atlas(vertices: NDArray[np.float64], faces: NDArray[np.int64], size: int) -> NDArray[np.float64]:
    """Per-corner texture coordinates (F, 3, 2) in [0, 1] of a UV atlas of the mesh for a ``size`` texture.

    xatlas charts and packs the mesh (``ATLAS_PADDING_TEXELS`` apart); the result depends only on the mesh,
    so the same survey gives the same texture.  (Open3D's ``compute_uvatlas`` wraps Microsoft UVAtlas, which
    seeds its choices from ``std::random_device``: its atlas, and so the texture and the template built from
    it, changed from run to run.)  The packed atlas, whose sides xatlas sizes near ``size``, is scaled
    uniformly into the square.
    """
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise SurveyError(f"uv_atlas: expected (F, 3) triangles, got shape {f.shape}")
    atlas = xatlas.Atlas()
    atlas.add_mesh(np.asarray(vertices, np.float32), f.astype(np.uint32))
    pack = xatlas.PackOptions()
    pack.resolution = int(size)
    pack.padding = ATLAS_PADDING_TEXELS
    pack.bilinear = True
    atlas.generate(chart_options=xatlas.ChartOptions(), pack_options=pack)
    if atlas.atlas_count != 1:
        raise SurveyError(f"uv_atlas: xatlas packed the mesh into {atlas.atlas_count} atlases, expected 1")
    vmap, idx, uvs = atlas[0]
    if idx.shape != f.shape or not np.array_equal(np.asarray(vmap)[idx], f):
        raise SurveyError("uv_atlas: xatlas changed the mesh's triangles")
    w, h = float(atlas.width), float(atlas.height)
    scale = np.array([w, h]) / max(w, h)
    uv: NDArray[np.float64] = np.asarray(uvs, np.float64)[idx] * scale
    return uv


def _rasterize_atlas(uv: NDArray[np.float64], size: int) -> NDArray[np.int32]:
    """(size, size) triangle index per texel of a UV atlas (-1: gutter); row 0 is v = 1 (OBJ convention)."""
    import cv2

    img = np.full((size, size), -1, np.int32)
    px = np.empty_like(uv)
    px[..., 0] = uv[..., 0] * size - 0.5
    px[..., 1] = (1.0 - uv[..., 1]) * size - 0.5
    fixed = np.round(px * 16).astype(np.int32)  # 4 fractional bits
    for i in range(len(fixed)):
        cv2.fillPoly(img, [fixed[i]], int(i), lineType=cv2.LINE_8, shift=4)
    return img


def _bilinear(img: NDArray[np.uint8], u: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
    """Bilinear samples (N, C) of ``img`` at pixel coordinates (u, v) inside the image."""
    H, W = img.shape[:2]
    u0 = np.clip(np.floor(u).astype(np.int64), 0, W - 2)
    v0 = np.clip(np.floor(v).astype(np.int64), 0, H - 2)
    fu, fv = (u - u0)[:, None], (v - v0)[:, None]
    f = img.astype(np.float64)
    top = f[v0, u0] * (1 - fu) + f[v0, u0 + 1] * fu
    bottom = f[v0 + 1, u0] * (1 - fu) + f[v0 + 1, u0 + 1] * fu
    out: NDArray[np.float64] = top * (1 - fv) + bottom * fv
    return out


def texture_from_photos(
    site: Site,
    vertices: NDArray[np.float64],
    faces: NDArray[np.int64],
    uv: NDArray[np.float64],
    vertex_rgb: NDArray[np.uint8],
    T_georef: NDArray[np.float64],
    m: SurveyErrorModel,
) -> tuple[NDArray[np.uint8], dict[str, Any]]:
    """The texture atlas of the survey mesh (``vertices`` in the survey frame, per-corner ``uv`` (F, 3, 2)).

    Each texel is the colour, in the most frontal station photo that sees it, of its point mapped back
    into the rock's frame; unseen texels keep the vertex colours.  Returns the (S, S, 3) RGB image and
    figures (share of texels from photos, photos).
    """
    import cv2

    from rock_susceptibility.template.render import SiteRenderer

    S = int(m.texture_size)
    tri = _rasterize_atlas(uv, S)
    rows, cols = np.nonzero(tri >= 0)
    t_id = tri[rows, cols]
    # barycentric coordinates of the texel centres in their UV triangle
    p_uv = np.stack([(cols + 0.5) / S, 1.0 - (rows + 0.5) / S], axis=1)
    a, b, c = uv[t_id, 0], uv[t_id, 1], uv[t_id, 2]
    v0, v1, v2 = b - a, c - a, p_uv - a
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    den = np.where(np.abs(den) < 1e-18, 1e-18, den)
    w1 = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
    w2 = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
    w = np.clip(np.stack([1.0 - w1 - w2, w1, w2], axis=1), 0.0, 1.0)
    w /= w.sum(axis=1, keepdims=True)
    fv = faces[t_id]
    p = np.einsum("nk,nkj->nj", w, vertices[fv])
    col = np.einsum("nk,nkj->nj", w, vertex_rgb[fv].astype(np.float64))
    # into the rock's frame: the photos were taken of the real rock
    A, t = T_georef[:3, :3], T_georef[:3, 3]
    q = np.linalg.solve(A, (p - t).T).T
    e1 = vertices[faces[:, 1]] - vertices[faces[:, 0]]
    e2 = vertices[faces[:, 2]] - vertices[faces[:, 0]]
    fn = np.cross(e1, e2)
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-12)
    n_true = fn[t_id] @ (A / np.cbrt(np.linalg.det(A)))  # R^T n: back into the rock's frame
    renderer = SiteRenderer.from_site(site)
    W, H, f = int(m.photo_width), int(m.photo_height), float(m.photo_focal_px)
    K = np.array([[f, 0.0, W / 2 - 0.5], [0.0, f, H / 2 - 0.5], [0.0, 0.0, 1.0]])
    face_c = site.tir_corners.mean(axis=0)
    best = np.full(len(q), -np.inf)
    out = col.copy()
    sts = stations(site, m)
    for st in sts:
        target = np.array([st[0], face_c[1], 0.45 * float(site.spec.height_m)])
        T = look_at(st, target)
        photo = renderer.render(K, W, H, T, sun_dir=m.flight_sun_dir, noise=False, shadows=True)
        cam = (q - T[:3, 3]) @ T[:3, :3]
        z = cam[:, 2]
        ok = z > 0.1
        u = np.where(ok, K[0, 0] * cam[:, 0] / np.where(ok, z, 1.0) + K[0, 2], -1.0)
        v = np.where(ok, K[1, 1] * cam[:, 1] / np.where(ok, z, 1.0) + K[1, 2], -1.0)
        ok &= (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
        ui, vi = np.clip(np.round(u).astype(np.int64), 0, W - 1), np.clip(np.round(v).astype(np.int64), 0, H - 1)
        ok &= np.abs(photo.depth[vi, ui] - z) < 0.08 + 0.01 * z  # not hidden (the mesh is within a few cm)
        ray = (T[:3, 3] - q) / np.maximum(np.linalg.norm(T[:3, 3] - q, axis=1, keepdims=True), 1e-9)
        score = np.where(ok, np.abs(np.einsum("ij,ij->i", ray, n_true)), -np.inf)
        better = score > best
        if better.any():
            sample = _bilinear(photo.rgb, u[better], v[better])
            out[better] = sample
            best[better] = score[better]
    tex = np.zeros((S, S, 3), np.uint8)
    tex[rows, cols] = np.clip(out + 0.5, 0, 255).astype(np.uint8)
    # bleed the charts into their gutters so that bilinear lookups at chart borders stay on the rock
    empty = tri < 0
    for _ in range(4):
        grown = cv2.dilate(tex, np.ones((3, 3), np.uint8))
        tex[empty] = grown[empty]
        empty &= ~(grown.max(axis=2) > 0)
    stats = {
        "texture_size": S,
        "texels": len(q),
        "texels_from_photos_fraction": float(np.isfinite(best).mean()),
        "photos": len(sts),
        "photo_size": [W, H],
        "photo_focal_px": f,
        "flight_sun_dir": list(m.flight_sun_dir),
    }
    return tex, stats


def simulate_survey(site: Site, model: SurveyErrorModel | None = None) -> dict[str, Any]:
    """The survey products of ``site`` under ``model``.

    Returns a dict with ``cloud_xyz`` (N, 3), ``cloud_rgb``, ``cloud_normal``, ``mesh`` (Open3D
    ``TriangleMesh``), ``truth_xyz`` (N, 3) the exact surface point of each survey point, ``truth_facet``
    (N,), ``station_of`` (N,), ``T_georef`` (4x4) and ``meta`` (the JSON-ready metadata).
    """
    m = model if model is not None else SurveyErrorModel()
    _validate(m)
    rng = np.random.default_rng([int(m.seed), 72])
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(site.vertices.astype(np.float32)),  # type: ignore[call-overload]  # open3d stubs
        o3d.core.Tensor(site.faces.astype(np.uint32)),  # type: ignore[call-overload]
    )
    fn = site.face_normals
    sts = stations(site, m)
    P_l, F_l, S_l, R_l, D_l, B_l = [], [], [], [], [], []
    for si, st in enumerate(sts):
        rays = _station_rays(site, st, m.angular_step_deg)
        hit = scene.cast_rays(o3d.core.Tensor(rays))  # type: ignore[call-overload]  # open3d's stubs have no ndarray overload
        t = hit["t_hit"].numpy()
        ok = np.isfinite(t)
        prim = hit["primitive_ids"].numpy()[ok].astype(np.int64)
        bary = hit["primitive_uvs"].numpy()[ok]
        d = rays[ok, 3:].astype(np.float64)
        n = fn[prim]
        cosv = np.abs(np.einsum("ij,ij->i", n, d))
        keep = (cosv > math.cos(math.radians(m.max_view_angle_deg))) & (rng.uniform(size=len(cosv)) < cosv)
        P_l.append(st + d[keep] * t[ok][keep, None])
        F_l.append(prim[keep])
        S_l.append(np.full(int(keep.sum()), si, np.int32))
        R_l.append(t[ok][keep].astype(np.float64))
        D_l.append(d[keep])
        B_l.append(bary[keep])
    truth = np.concatenate(P_l)
    prim = np.concatenate(F_l)
    station_of = np.concatenate(S_l)
    rng_r = np.concatenate(R_l)
    ray_d = np.concatenate(D_l)
    if len(truth) < 100:
        raise SurveyError(f"simulate_survey: only {len(truth)} points seen from {len(sts)} stations; check the site")
    # MVS-like smoothing: each point moves to the Gaussian-weighted mean of its neighbours (rounds edges)
    tree = cKDTree(truth)
    smooth = truth
    if m.edge_smoothing_m > 0:
        sig = m.edge_smoothing_m / 2.0
        dist, idx = tree.query(truth, k=24, distance_upper_bound=m.edge_smoothing_m)
        w = np.where(np.isfinite(dist), np.exp(-(dist**2) / (2 * sig * sig)), 0.0)
        idx = np.minimum(idx, len(truth) - 1)
        smooth = np.einsum("nk,nkj->nj", w, truth[idx]) / w.sum(axis=1, keepdims=True)
    r_lo, r_hi = float(rng_r.min()), float(rng_r.max())
    frac = np.clip((rng_r - r_lo) / max(r_hi - r_lo, 1e-9), 0.0, 1.0)
    sigma = m.noise_min_m + (m.noise_max_m - m.noise_min_m) * frac
    eps = rng.normal(size=len(sigma)) * sigma
    noisy = smooth + eps[:, None] * ray_d
    # normals (oriented to the station that saw the point) and the georeferencing similarity
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(noisy))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.08, max_nn=30))
    nrm = np.asarray(pcd.normals)
    flip = np.einsum("ij,ij->i", nrm, sts[station_of] - noisy) < 0
    nrm[flip] *= -1
    T = georef_transform(m)
    xyz = noisy @ T[:3, :3].T + T[:3, 3]
    Rn = T[:3, :3] / np.cbrt(np.linalg.det(T[:3, :3]))
    nrm_g = nrm @ Rn.T
    facet_of = site.face_facet[prim]
    rgb = _corner_colours(site, prim, np.concatenate(B_l))
    # mesh: screened Poisson, crop the low-density skirt, decimate
    pg = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    pg.normals = o3d.utility.Vector3dVector(nrm_g)
    pg.colors = o3d.utility.Vector3dVector(rgb.astype(np.float64) / 255.0)
    # one thread: the multi-threaded solver is not deterministic
    mesh, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pg, depth=int(m.poisson_depth), n_threads=1)
    density = np.asarray(dens)
    mesh.remove_vertices_by_mask(density < np.quantile(density, m.density_crop_quantile))
    # Poisson closes the surface far from the data: keep only what lies near the cloud
    vd, _ = cKDTree(xyz).query(np.asarray(mesh.vertices), k=1)
    mesh.remove_vertices_by_mask(vd > 0.1)
    if len(mesh.triangles) > m.mesh_triangles:
        mesh = mesh.simplify_quadric_decimation(int(m.mesh_triangles))
    mesh.remove_unreferenced_vertices()
    mesh.compute_vertex_normals()
    uv = texture = None
    tex_stats: dict[str, Any] = {}
    if m.texture_size > 0:
        mv = np.asarray(mesh.vertices)
        mf = np.asarray(mesh.triangles).astype(np.int64)
        uv = uv_atlas(mv, mf, int(m.texture_size))
        vrgb = np.clip(np.asarray(mesh.vertex_colors) * 255.0 + 0.5, 0, 255).astype(np.uint8)
        texture, tex_stats = texture_from_photos(site, mv, mf, uv, vrgb, T, m)
    noise_rms = float(np.sqrt(np.mean(eps**2)))
    n_dense = len(xyz)
    keep = thin_indices(xyz, m.output_spacing_m)
    xyz, nrm_g, truth, eps = xyz[keep], nrm_g[keep], truth[keep], eps[keep]
    rgb, facet_of, station_of = rgb[keep], facet_of[keep], station_of[keep]
    meta = {
        "format_version": FORMAT_VERSION,
        "kind": KIND,
        "error_model": asdict(m),
        "georef": {
            "T": T.tolist(),
            "translation_m": float(np.linalg.norm(T[:3, 3])),
            "rotation_deg": float(m.rotation_deg),
            "scale": float(np.cbrt(np.linalg.det(T[:3, :3]))),
            "convention": "p_survey = T @ p_true (similarity s R p + t, slope frame)",
        },
        "stations": sts.tolist(),
        "realised": {
            "points": len(xyz),
            "points_dense": n_dense,
            "noise_rms_m": noise_rms,
            "noise_sigma_range_m": [float(sigma.min()), float(sigma.max())],
            "range_m": [r_lo, r_hi],
            "mesh_vertices": len(mesh.vertices),
            "mesh_triangles": len(mesh.triangles),
            "facets_seen_fraction": float(len(np.unique(facet_of)) / max(len(site.facets), 1)),
            "texture": tex_stats or None,
        },
        "files": {"cloud": CLOUD_FILE, "mesh": MESH_FILE if texture is None else OBJ_FILE, "truth": TRUTH_FILE},
    }
    return {
        "cloud_xyz": xyz,
        "cloud_rgb": rgb,
        "cloud_normal": nrm_g.astype(np.float32),
        "mesh": mesh,
        "mesh_uv": uv,
        "mesh_texture": texture,
        "truth_xyz": truth,
        "truth_facet": facet_of.astype(np.int32),
        "station_of": station_of,
        "noise_m": eps,
        "T_georef": T,
        "meta": meta,
    }


def _write_textured_obj(d: Path, mesh: Any, uv: NDArray[np.float64], texture: NDArray[np.uint8]) -> None:
    """``mesh.obj`` (vertices, per-corner texture coordinates shared where equal) + ``mesh.mtl`` + JPEG texture."""
    import cv2

    V = np.asarray(mesh.vertices)
    F = np.asarray(mesh.triangles).astype(np.int64)
    key = np.concatenate([F.reshape(-1, 1).astype(np.float64), np.round(uv.reshape(-1, 2) * 2**20)], axis=1)
    vt_keys, vt_of_corner = np.unique(key, axis=0, return_inverse=True)
    vt = vt_keys[:, 1:] / 2**20
    ft = vt_of_corner.reshape(-1, 3) + 1
    fv = F + 1
    lines = ["# RockAR simulated UAV survey: Poisson mesh textured from the flight's photos", f"mtllib {MTL_FILE}"]
    lines += [f"v {x:.5f} {y:.5f} {z:.5f}" for x, y, z in V]
    lines += [f"vt {a:.6f} {b:.6f}" for a, b in vt]
    lines.append("usemtl survey")
    lines += [f"f {a}/{ta} {b}/{tb} {c}/{tc}" for (a, b, c), (ta, tb, tc) in zip(fv, ft, strict=True)]
    (d / OBJ_FILE).write_text("\n".join(lines) + "\n")
    (d / MTL_FILE).write_text(
        f"# RockAR survey material\nnewmtl survey\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nillum 1\nmap_Kd {TEXTURE_FILE}\n"
    )
    if not cv2.imwrite(str(d / TEXTURE_FILE), cv2.cvtColor(texture, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85]):
        raise SurveyError(f"could not write {d / TEXTURE_FILE}")


def save_survey(survey: dict[str, Any], out: str | Path, truth_dir: str | Path | None = None) -> Path:
    """Write ``cloud.ply`` (the site cloud layout, facet_id = -1), ``mesh.ply``, ``survey_truth.npz`` and
    ``survey.json`` into ``out``."""
    d = Path(out)
    d.mkdir(parents=True, exist_ok=True)
    n = len(survey["cloud_xyz"])
    _write_ply(
        d / CLOUD_FILE,
        survey["cloud_xyz"].astype(np.float32),
        survey["cloud_rgb"],
        survey["cloud_normal"],
        np.full(n, -1, np.int32),
    )
    if survey.get("mesh_texture") is not None:
        _write_textured_obj(d, survey["mesh"], survey["mesh_uv"], survey["mesh_texture"])
    elif not o3d.io.write_triangle_mesh(str(d / MESH_FILE), survey["mesh"]):  # type: ignore[arg-type]  # stubs: PathLike
        raise SurveyError(f"could not write {d / MESH_FILE}")
    np.savez_compressed(
        d / TRUTH_FILE,
        format_version=FORMAT_VERSION,
        truth_xyz=survey["truth_xyz"].astype(np.float32),
        truth_facet=survey["truth_facet"],
        station_of=survey["station_of"],
        T_georef=survey["T_georef"],
    )
    meta = dict(survey["meta"])
    if truth_dir is not None:
        meta["truth_dir"] = str(truth_dir)
    (d / META_FILE).write_text(json.dumps(meta, indent=1))
    return d


def load_survey_meta(directory: str | Path) -> dict[str, Any]:
    """``survey.json`` of a survey directory; FormatVersionError on a bad version."""
    p = Path(directory) / META_FILE
    if not p.is_file():
        raise SurveyError(f"{p}: missing; write a survey with `rockar sim survey --truth DIR --out DIR`")
    meta = json.loads(p.read_text())
    if meta.get("format_version") != FORMAT_VERSION:
        raise FormatVersionError(
            f"{p}: unsupported format_version {meta.get('format_version')!r}; this reader knows {FORMAT_VERSION}"
        )
    if meta.get("kind") != KIND:
        raise SurveyError(f"{p}: kind {meta.get('kind')!r} is not {KIND!r}")
    out: dict[str, Any] = meta
    return out


def run_survey(truth_dir: str | Path, out: str | Path, model: SurveyErrorModel) -> dict[str, Any]:
    """Load the true site at ``truth_dir``, simulate its survey, write it to ``out``; returns the metadata."""
    site = load_site(truth_dir)
    sv = simulate_survey(site, model)
    save_survey(sv, out, truth_dir)
    meta: dict[str, Any] = sv["meta"]
    return meta
