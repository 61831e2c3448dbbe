"""Known site geometry for the VIO: ray casting KLT features onto the slope mesh (and its ground).

While a pose is trustworthy (edge-tracked, or a well-constrained VIO pose), a feature's ray
is cast into the site model: the first hit is the feature's *absolute* 3-D position in the
``slope`` frame, with no triangulation (so no parallax, no scale drift).  The model is the
site's triangle mesh (:class:`rock_geometry.raycast.RayCaster`, Embree) plus, optionally, the flat ground at the
foot of the slope (``z = ground_z`` in the slope frame, z up): looking away from the cliff a
hand-held camera mostly sees that ground.

A hit is rejected (NaN) when the ray misses, when it meets the surface at a grazing angle,
or at a depth discontinuity (a silhouette, where a corner is not a fixed 3-D point): the
depths of rays offset by ``edge_probe_rad`` around it must agree within
``discontinuity_ratio``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from rock_geometry.errors import ConfigError
from rock_geometry.raycast import RayCaster, read_triangles

__all__ = ["SiteGeometry"]

F64 = NDArray[np.float64]


class SiteGeometry:
    """Ray caster over the site mesh (+ optional ground plane); all coordinates in ``slope`` [m].

    ``vertices`` (V,3) [m], ``faces`` (F,3) vertex indices; ``ground_z``: height of the flat
    ground [m] (None = no ground); ``max_range_m``: hits farther than this are ignored [m];
    ``min_incidence_cos``: minimum |cos| between the ray and the surface normal [-].
    """

    def __init__(
        self,
        vertices: F64,
        faces: NDArray[np.integer],
        ground_z: float | None = None,
        *,
        max_range_m: float = 60.0,
        min_incidence_cos: float = 0.15,
    ) -> None:
        V = np.asarray(vertices, dtype=np.float64)
        Fc = np.asarray(faces)
        if V.size == 0 or Fc.size == 0 or not np.all(np.isfinite(V)):
            raise ConfigError(
                f"SiteGeometry: need finite vertices and faces, got {len(V.reshape(-1, 3))} vertices, "
                f"{len(Fc.reshape(-1, 3))} faces"
            )
        self._caster = RayCaster(V.reshape(-1, 3), Fc.reshape(-1, 3), source="SiteGeometry")
        self.ground_z = None if ground_z is None else float(ground_z)
        self.max_range_m = float(max_range_m)
        self.min_incidence_cos = float(min_incidence_cos)
        self.n_faces = self._caster.n_faces

    @classmethod
    def from_file(cls, path: str | Path, ground_z: float | None = 0.0, **kw: float) -> SiteGeometry:
        """Load a mesh file (``.obj`` / ``.ply`` / ...) in the slope frame; ``ground_z``: height of the flat
        ground [m] (the slope frame's z = 0 is the foot of the cliff in RockAR's sites), None = no ground."""
        p = Path(path).expanduser()
        if not p.is_file():
            raise ConfigError(f"site mesh {p}: no such file; give the site's mesh (e.g. site.obj) or leave it empty")
        V, Fc = read_triangles(p)
        return cls(V, Fc, None if ground_z is None else float(ground_z), **kw)

    def cast(self, origin: F64, dirs: F64) -> tuple[F64, F64]:
        """First hits of rays ``origin`` (3,) + t ``dirs`` (N,3, unit): (depth t (N,) [m] or inf,
        |cos incidence| (N,))."""
        t, cos, _ = self.cast_normals(origin, dirs)
        return t, cos

    def cast_normals(self, origin: F64, dirs: F64) -> tuple[F64, F64, F64]:
        """:meth:`cast` and the unit surface normals (N,3) at the hits (the ground's +z; 0 on a miss)."""
        o = np.asarray(origin, dtype=np.float64).reshape(3)
        d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
        n = len(d)
        if n == 0:
            return np.zeros(0), np.zeros(0), np.zeros((0, 3))
        hits = self._caster.cast(o, d)
        t = hits.t
        nrm = np.asarray(hits.normal, dtype=np.float64)
        cos = np.abs(np.einsum("ij,ij->i", nrm, d))
        if self.ground_z is not None:
            with np.errstate(divide="ignore", invalid="ignore"):
                tg = np.where(d[:, 2] < -1e-6, (self.ground_z - o[2]) / d[:, 2], np.inf)
            tg = np.where(tg > 0, tg, np.inf)
            g = tg < t
            t = np.where(g, tg, t)
            cos = np.where(g, np.abs(d[:, 2]), cos)
            nrm = np.where(g[:, None], np.array([0.0, 0.0, 1.0]), nrm)
        t = np.where(np.isfinite(t) & (t <= self.max_range_m), t, np.inf)
        return t, cos, nrm

    def points(
        self, T_slope_camera: F64, xy: F64, edge_probe_rad: float = 0.004, discontinuity_ratio: float = 0.05
    ) -> tuple[F64, F64, F64]:
        """Cast the features at undistorted normalised ``xy`` (N,2) from camera pose ``T_slope_camera``.
        (:meth:`points_normals` without the normals.)"""
        X, depth, cos, _ = self.points_normals(T_slope_camera, xy, edge_probe_rad, discontinuity_ratio)
        return X, depth, cos

    def points_normals(
        self, T_slope_camera: F64, xy: F64, edge_probe_rad: float = 0.004, discontinuity_ratio: float = 0.05
    ) -> tuple[F64, F64, F64, F64]:
        """Cast the features at undistorted normalised ``xy`` (N,2) from camera pose ``T_slope_camera``.

        Returns (points (N,3) [m, slope], NaN where rejected; depth along the ray (N,) [m];
        |cos incidence| (N,); unit surface normals (N,3)).  ``edge_probe_rad``: angular offset of the four
        probe rays [rad]; ``discontinuity_ratio``: largest relative depth spread of the probes [-].
        """
        T = np.asarray(T_slope_camera, dtype=np.float64)
        q = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        n = len(q)
        if n == 0:
            return np.zeros((0, 3)), np.zeros(0), np.zeros(0), np.zeros((0, 3))
        R, c = T[:3, :3], T[:3, 3]
        e = float(edge_probe_rad)
        offs = np.array([[0.0, 0.0], [e, 0.0], [-e, 0.0], [0.0, e], [0.0, -e]])
        qq = (q[None, :, :] + offs[:, None, :]).reshape(-1, 2)
        d = np.column_stack([qq, np.ones(len(qq))]) @ R.T
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        t, cos, nrm = self.cast_normals(c, d)
        t5 = t.reshape(5, n)
        t0 = t5[0]
        with np.errstate(invalid="ignore"):
            spread = (np.max(t5, axis=0) - np.min(t5, axis=0)) / t0
        ok = np.isfinite(t0) & np.all(np.isfinite(t5), axis=0) & (spread < discontinuity_ratio)
        cos0 = cos[:n]
        ok &= cos0 >= self.min_incidence_cos
        X = c + np.where(ok, t0, 0.0)[:, None] * d[:n]
        X[~ok] = np.nan
        return X, np.where(ok, t0, np.nan), cos0, nrm[:n]
