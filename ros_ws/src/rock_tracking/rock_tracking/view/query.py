"""Tap to query: what is the rock at this pixel? (issue 22, field view item 5).

``SiteQuery.load(site_dir)`` loads a directory written by ``rockar prepare all`` (its
``discontinuities/joint_sets.json`` + ``segmented_cloud.ply``, the ``susceptibility/`` layers through
:func:`rock_susceptibility.kin_outputs.load_layers`, and the site mesh named in
``template/template.json``, or given explicitly).  ``SiteQuery.query(T_slope_camera, camera, u, v)``:

1. undistorts the pixel (u, v) [px] with the camera model (:class:`rock_geometry.camera.PinholeCamera`)
   and casts its ray from the camera centre into the site mesh (Embree, :class:`rock_geometry.raycast.RayCaster`
   through :class:`rock_tracking.vio.geometry.SiteGeometry`): the first hit is the point in the ``slope`` frame,
   its distance along the ray is the answer's ``distance_m``;
2. takes the analysed points (the segmented cloud) within ``max_gap_m`` of the hit, ``k`` at most, and
   votes (inverse-distance weights) for the joint set and the structural plane; the dip / dip direction
   are the plane's (``joint_sets.json``), or the nearest point's own when it belongs to no plane;
3. the susceptibility index of each mechanism (planar / wedge / toppling) is the nearest layer point's,
   within ``max_gap_m``.

A pixel outside the image or a ray that misses the mesh gives ``None``; a hit far from every analysed
point (a hole in the survey) gives a result with ``set_id`` / ``plane_id`` / susceptibility ``None``.
The nearest points come from :class:`rock_geometry.neighbours.RadiusGrid` (numpy: the field view loads no
scipy). Pure: numpy and Embree; no rclpy.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rock_geometry.camera import PinholeCamera
from rock_geometry.errors import ConfigError, RockARError
from rock_geometry.neighbours import RadiusGrid

__all__ = ["MECHANISMS", "QueryResult", "SiteQuery", "find_site_files"]

F64 = NDArray[np.float64]
MECHANISMS = ("planar", "wedge", "toppling")


@dataclass(frozen=True)
class QueryResult:
    """The answer for one pixel.

    Attributes:
        u_px, v_px: the queried pixel (raw, distorted image) [px].
        point: (3,) hit point in the ``slope`` frame [m].
        distance_m: distance from the camera centre to the hit along the ray [m].
        set_id: detected joint set ("J1", ...) or None (no set / no analysed point near).
        plane_id: detected structural plane ("P7", ...) or None.
        dip_deg, dip_direction_deg: orientation [deg] of the plane, or of the nearest analysed point when it
            belongs to no plane (``orientation_of`` says which); None without an analysed point near.
        susceptibility: {mechanism: index or None} for planar / wedge / toppling.
        nearest_m: distance from the hit to the nearest analysed point [m] (inf: none within reach).
        origin: (3,) georeferenced offset of the slope frame [m] (survey coordinate = point + origin).
    """

    u_px: float
    v_px: float
    point: F64
    distance_m: float
    set_id: str | None
    plane_id: str | None
    dip_deg: float | None
    dip_direction_deg: float | None
    orientation_of: str | None
    susceptibility: dict[str, float | None]
    nearest_m: float
    origin: F64 = field(default_factory=lambda: np.zeros(3))

    def label(self) -> str:
        """A short one-line label, e.g. ``J2 P14 46/178 · 7.9 m · planar 0.62``."""
        parts = [self.set_id or "no set"]
        if self.plane_id:
            parts.append(self.plane_id)
        if self.dip_deg is not None and self.dip_direction_deg is not None:
            parts.append(f"{self.dip_deg:.0f}/{self.dip_direction_deg:03.0f}")
        text = " ".join(parts) + f" · {self.distance_m:.1f} m"
        sus = [(k, v) for k, v in self.susceptibility.items() if v is not None]
        if sus:
            k, v = max(sus, key=lambda kv: kv[1])
            text += f" · {k} {v:.2f}"
        return text

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable mapping (the field view sends it to the page)."""
        return {
            "u_px": self.u_px,
            "v_px": self.v_px,
            "point": [float(x) for x in self.point],
            "survey_point": [float(x) for x in self.point + self.origin],
            "distance_m": self.distance_m,
            "set_id": self.set_id,
            "plane_id": self.plane_id,
            "dip_deg": self.dip_deg,
            "dip_direction_deg": self.dip_direction_deg,
            "orientation_of": self.orientation_of,
            "susceptibility": dict(self.susceptibility),
            "nearest_m": self.nearest_m if math.isfinite(self.nearest_m) else None,
            "label": self.label(),
        }


def find_site_files(site_dir: str | Path) -> dict[str, Path]:
    """The files of a prepared site (``rockar prepare all --out site_dir``) a query needs.

    Keys ``joint_sets``, ``segmented`` (discontinuities stage), ``susceptibility`` (the stage directory),
    ``template`` (may be absent). Raises ConfigError naming what is missing and how to make it.
    """
    d = Path(site_dir).expanduser()
    if not d.is_dir():
        raise ConfigError(f"prepared site {d}: no such directory; create it with `rockar prepare all --out {d}`")
    out = {
        "joint_sets": d / "discontinuities" / "joint_sets.json",
        "segmented": d / "discontinuities" / "segmented_cloud.ply",
        "susceptibility": d / "susceptibility",
        "template": d / "template" / "template.json",
    }
    for key in ("joint_sets", "segmented"):
        if not out[key].is_file():
            raise ConfigError(f"prepared site {d}: {out[key]} is missing; run `rockar prepare all --out {d}`")
    if not (out["susceptibility"] / "susceptibility.json").is_file():
        raise ConfigError(f"prepared site {d}: no susceptibility/ stage; run `rockar prepare all --out {d}`")
    return out


def _index(label: str, prefix: str) -> int | None:
    """``"J3"`` -> 2 (the segmented cloud's 0-based ids); None for another shape."""
    if isinstance(label, str) and label.startswith(prefix) and label[len(prefix) :].isdigit():
        return int(label[len(prefix) :]) - 1
    return None


class SiteQuery:
    """Ray cast + nearest analysed points over one prepared site (see the module docstring).

    Args:
        vertices, faces: the site mesh in the slope frame [m].
        xyz: (N, 3) analysed points [m]; set_index / plane_index: (N,) 0-based ids (-1 none); dip / dip_dir:
            (N,) per-point orientation [deg].
        set_names: id of each set index ("J1", ...); planes: {plane index: {"id", "set_id", "dip_deg",
            "dip_direction_deg"}}.
        layers: {mechanism: ((M, 3) points [m], (M,) susceptibility index)}.
        origin: (3,) georeferenced offset [m].
        max_gap_m: analysed points farther than this from the hit are not used [m].
        k: largest number of analysed points voting for set / plane.
        max_range_m: hits farther than this are ignored [m].
        set_orientations: (dip, dip direction) [deg] of each set index (for display and matching).
    """

    def __init__(
        self,
        vertices: ArrayLike,
        faces: ArrayLike,
        xyz: ArrayLike,
        set_index: ArrayLike,
        plane_index: ArrayLike,
        dip: ArrayLike,
        dip_dir: ArrayLike,
        set_names: list[str],
        planes: Mapping[int, Mapping[str, Any]],
        layers: Mapping[str, tuple[ArrayLike, ArrayLike]],
        origin: ArrayLike = (0.0, 0.0, 0.0),
        *,
        max_gap_m: float = 0.15,
        k: int = 12,
        max_range_m: float = 500.0,
        set_orientations: list[tuple[float, float]] | None = None,
    ) -> None:
        # Imported on use: the field view serves its page before the site is loaded in the background
        # (SiteGeometry's Embree import takes ~0.15 s of CPU; it was Open3D's 1.1-1.9 s before issue 28).
        from rock_tracking.vio.geometry import SiteGeometry

        if not (max_gap_m > 0 and k >= 1 and max_range_m > 0):
            raise ConfigError(f"SiteQuery: need max_gap_m > 0, k >= 1, max_range_m > 0; got {max_gap_m}, {k}")
        self.geometry = SiteGeometry(
            np.asarray(vertices, np.float64), np.asarray(faces), None, max_range_m=max_range_m, min_incidence_cos=0.0
        )
        self.xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
        n = len(self.xyz)
        self.set_index = np.asarray(set_index, np.int32).reshape(n)  # ids: int32 (half the memory of int64)
        self.plane_index = np.asarray(plane_index, np.int32).reshape(n)
        self.dip = np.asarray(dip, np.float64).reshape(n)
        self.dip_dir = np.asarray(dip_dir, np.float64).reshape(n)
        if n == 0:
            raise ConfigError("SiteQuery: the analysed cloud is empty; re-run `rockar prepare all`")
        self.tree = RadiusGrid(self.xyz, max_gap_m)
        self.set_names = list(set_names)
        self.set_orientations = list(set_orientations or [])
        self.planes = dict(planes)
        self.layers: dict[str, tuple[RadiusGrid, NDArray[Any]]] = {}
        for mech, (pts, val) in layers.items():
            grid = RadiusGrid(pts, max_gap_m)  # a layer file's float32 points stay float32 (no float64 copy)
            if len(grid):
                self.layers[mech] = (grid, np.asarray(val).reshape(len(grid)))
        self.origin = np.asarray(origin, np.float64).reshape(3)
        self.max_gap_m = float(max_gap_m)
        self.k = int(k)
        # Embree builds its BVH on the first cast (35 ms of CPU for the demo site, over 400 ms on a loaded tablet):
        # one ray now, while the site loads in the background, so the first tap is as fast as the others
        self.geometry.cast(np.zeros(3), np.array([[0.0, 0.0, 1.0]]))

    # --- loading -------------------------------------------------------------------------
    @classmethod
    def load(cls, site_dir: str | Path, mesh: str | Path | None = None, **kwargs: Any) -> SiteQuery:
        """A query over ``rockar prepare all --out site_dir``; ``mesh``: the site mesh (default: the one the
        template stage used, ``template/template.json`` ``params.source.mesh``). kwargs as for the class."""
        # Imported on use, like SiteGeometry: these readers take about 0.9-1.2 s to import (measured).
        from rock_geometry.raycast import read_triangles
        from rock_susceptibility.cloud_io import read_cloud, read_mesh
        from rock_susceptibility.discontinuities.sets_file import load_joint_sets
        from rock_susceptibility.kin_outputs import load_layers

        files = find_site_files(site_dir)
        js = load_joint_sets(files["joint_sets"])
        origin = np.asarray(js["origin"], np.float64)
        if mesh is None:
            mesh = _template_mesh(files["template"])
        if mesh is None:
            raise ConfigError(
                f"prepared site {site_dir}: no site mesh known (no template stage naming one); pass the mesh "
                "(e.g. site.obj) explicitly"
            )
        if Path(mesh).suffix.lower() == ".obj":
            # only the triangles: rock_geometry's own OBJ reader, without trimesh, its texture and PIL (the
            # field view node was ~150 MB heavier with read_mesh; an OBJ carries no stored origin, so its
            # vertices are file coordinates)
            file_xyz, faces = read_triangles(mesh)
            vertices = file_xyz - origin
        else:
            m = read_mesh(mesh)
            # file coordinate = vertex + mesh origin; local to the joint-set frame = file coordinate - its origin
            vertices, faces = m.vertices + (np.asarray(m.origin, np.float64) - origin), m.faces
        seg = read_cloud(files["segmented"])
        shift = np.asarray(seg.origin, np.float64) - origin
        need = [f for f in ("set_id", "plane_id", "dip", "dip_direction") if f not in seg.fields]
        if need:
            raise ConfigError(f"{files['segmented']}: fields {need} missing; re-run `rockar prepare all --force`")
        set_names = [str(s["id"]) for s in js["joint_sets"]]
        by_index = {_index(n, "J"): n for n in set_names}
        names = [by_index.get(i, set_names[i]) for i in range(len(set_names))]
        planes: dict[int, dict[str, Any]] = {}
        for i, p in enumerate(js["planes"]):
            idx = _index(str(p["id"]), "P")
            planes[i if idx is None else idx] = p
        layers_raw, _summary = load_layers(files["susceptibility"], list(MECHANISMS))
        layers = {name: (lay["xyz"], lay["susceptibility"]) for name, lay in layers_raw.items()}
        return cls(
            vertices,
            faces,
            seg.xyz + shift,
            seg.fields["set_id"],
            seg.fields["plane_id"],
            seg.fields["dip"],
            seg.fields["dip_direction"],
            names,
            planes,
            layers,
            origin,
            set_orientations=[(float(s["dip_deg"]), float(s["dip_direction_deg"])) for s in js["joint_sets"]],
            **kwargs,
        )

    # --- queries -------------------------------------------------------------------------
    def cast(self, T_slope_camera: ArrayLike, camera: PinholeCamera, uv: ArrayLike) -> tuple[F64, F64]:
        """Hit points (N, 3) [m, slope] (NaN where the ray misses or the pixel is outside the image) and
        distances along the rays (N,) [m] (inf there) of pixels ``uv`` (N, 2) [px]."""
        T = np.asarray(T_slope_camera, np.float64).reshape(4, 4)
        if not np.all(np.isfinite(T)):
            raise RockARError("SiteQuery: the camera pose has NaN / inf; no query without a pose")
        px = np.asarray(uv, np.float64).reshape(-1, 2)
        inside = camera.in_image(px)
        xy = camera.undistort_points(np.where(inside[:, None], px, [[camera.cx, camera.cy]]))
        d = np.column_stack([xy, np.ones(len(xy))]) @ T[:3, :3].T
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        t, _cos = self.geometry.cast(T[:3, 3], d)
        t = np.where(inside, t, np.inf)
        X = T[:3, 3] + np.where(np.isfinite(t), t, np.nan)[:, None] * d
        return X, t

    def warm_up(self, camera: PinholeCamera) -> None:
        """Run one pixel of ``camera`` through :meth:`query`, so the first tap pays no one-off cost: numba loads
        the undistortion kernel of a distorted camera from its cache on first use (0.3 s of CPU, over 1 s on a
        loaded tablet, measured by ``rockar bench view``).  The pose is the identity: a miss is fine."""
        self.query(np.eye(4), camera, camera.cx, camera.cy)

    def query_pixels(self, T_slope_camera: ArrayLike, camera: PinholeCamera, uv: ArrayLike) -> list[QueryResult | None]:
        """:meth:`query` for many pixels ``uv`` (N, 2) [px] at once."""
        px = np.asarray(uv, np.float64).reshape(-1, 2)
        X, t = self.cast(T_slope_camera, camera, px)
        hit = np.isfinite(t)
        out: list[QueryResult | None] = [None] * len(px)
        if not hit.any():
            return out
        Xh = X[hit]
        dist, idx = self.tree.query(Xh, k=self.k)
        dist, idx = np.asarray(dist).reshape(len(Xh), -1), np.asarray(idx).reshape(len(Xh), -1)
        sus: dict[str, tuple[F64, NDArray[np.int64]]] = {}
        for mech, (tree, _val) in self.layers.items():
            dm, im = tree.query(Xh, k=1)
            sus[mech] = (np.asarray(dm), np.asarray(im))
        for j, i in enumerate(np.flatnonzero(hit)):
            out[i] = self._answer(
                px[i], Xh[j], float(t[i]), dist[j], idx[j], {m: (s[0][j], s[1][j]) for m, s in sus.items()}
            )
        return out

    def query(self, T_slope_camera: ArrayLike, camera: PinholeCamera, u_px: float, v_px: float) -> QueryResult | None:
        """The rock at pixel (u, v) [px] of a frame taken at ``T_slope_camera`` (camera -> slope) with
        ``camera``; None when the pixel is outside the image or its ray misses the site."""
        return self.query_pixels(T_slope_camera, camera, [[u_px, v_px]])[0]

    def _answer(
        self, uv: F64, X: F64, t: float, dist: F64, idx: NDArray[np.int64], sus: dict[str, tuple[Any, Any]]
    ) -> QueryResult:
        ok = np.isfinite(dist)
        susceptibility: dict[str, float | None] = dict.fromkeys(MECHANISMS)
        for mech, (dm, im) in sus.items():
            if np.isfinite(dm):
                susceptibility[mech] = float(self.layers[mech][1][int(im)])
        if not ok.any():
            return QueryResult(
                float(uv[0]), float(uv[1]), X, t, None, None, None, None, None, susceptibility, math.inf, self.origin
            )
        d, i = dist[ok], idx[ok]
        w = 1.0 / (d + 0.25 * self.max_gap_m)
        set_idx = _vote(self.set_index[i], w)
        in_set = self.set_index[i] == set_idx
        plane_idx = _vote(self.plane_index[i][in_set], w[in_set]) if set_idx >= 0 else -1
        set_id = self.set_names[set_idx] if 0 <= set_idx < len(self.set_names) else None
        plane = self.planes.get(plane_idx) if plane_idx >= 0 else None
        if plane is not None:
            dip, ddir, of = float(plane["dip_deg"]), float(plane["dip_direction_deg"]), "plane"
            plane_id: str | None = str(plane["id"])
        else:
            dip, ddir, of, plane_id = float(self.dip[i[0]]), float(self.dip_dir[i[0]]), "point", None
        return QueryResult(
            float(uv[0]), float(uv[1]), X, t, set_id, plane_id, dip, ddir, of, susceptibility, float(d[0]), self.origin
        )


def _vote(labels: NDArray[np.signedinteger[Any]], weights: F64) -> int:
    """The label with the largest summed weight (ties: the smallest label)."""
    if len(labels) == 0:
        return -1
    u, inv = np.unique(labels, return_inverse=True)
    return int(u[int(np.argmax(np.bincount(inv, weights=weights)))])


def _template_mesh(template_json: Path) -> Path | None:
    """The mesh the template stage read (``params.source.mesh`` of template.json), if it still exists."""
    if not template_json.is_file():
        return None
    try:
        doc = json.loads(template_json.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    src = (doc.get("params") or {}).get("source") or {}
    p = src.get("mesh")
    if not p:
        return None
    path = Path(p)
    if not path.is_absolute():
        path = template_json.parent / path
    return path if path.is_file() else None
