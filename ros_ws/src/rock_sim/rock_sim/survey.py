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
MESH_FILE = "mesh.ply"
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
    mesh, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pg, depth=int(m.poisson_depth))
    density = np.asarray(dens)
    mesh.remove_vertices_by_mask(density < np.quantile(density, m.density_crop_quantile))
    # Poisson closes the surface far from the data: keep only what lies near the cloud
    vd, _ = cKDTree(xyz).query(np.asarray(mesh.vertices), k=1)
    mesh.remove_vertices_by_mask(vd > 0.1)
    if len(mesh.triangles) > m.mesh_triangles:
        mesh = mesh.simplify_quadric_decimation(int(m.mesh_triangles))
    mesh.remove_unreferenced_vertices()
    mesh.compute_vertex_normals()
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
        },
        "files": {"cloud": CLOUD_FILE, "mesh": MESH_FILE, "truth": TRUTH_FILE},
    }
    return {
        "cloud_xyz": xyz,
        "cloud_rgb": rgb,
        "cloud_normal": nrm_g.astype(np.float32),
        "mesh": mesh,
        "truth_xyz": truth,
        "truth_facet": facet_of.astype(np.int32),
        "station_of": station_of,
        "noise_m": eps,
        "T_georef": T,
        "meta": meta,
    }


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
    if not o3d.io.write_triangle_mesh(str(d / MESH_FILE), survey["mesh"]):  # type: ignore[arg-type]  # stubs: PathLike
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
