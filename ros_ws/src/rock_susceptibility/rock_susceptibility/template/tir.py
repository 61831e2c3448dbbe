"""Tracking Initialization Rectangle (TIR) and the VGSI camera path (paper §2.3, figure 8).

The paper's two hypotheses: (a) only a local, metre-scale part of the slope at
the altitude of a human observer is used to start tracking; (b) the initial camera
is roughly horizontal and faces the main slope surface.  The TIR is either given
in the slope frame (four corners) or derived from the main slope plane (a
least-squares plane through the mesh), the observer's eye height and distance.

Corner order: bottom-left, bottom-right, top-right, top-left as seen by the
observer facing the slope.  Positions along the camera path are signed distances
[m] from the midpoint, positive to the observer's right (the paper's "0.0 m").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rock_geometry.template import TemplateError
from rock_susceptibility.template.geometry import face_normals
from rock_susceptibility.template.views import horizontal_pose

__all__ = ["TIR", "camera_path", "main_slope_plane", "tir_from_config", "tir_from_corners", "tir_from_slope"]


@dataclass
class TIR:
    """The rectangle (``corners`` (4, 3) [m], slope frame), its outward unit ``normal`` (towards the observer),
    its ``center``, and the observer's level camera facing it (``T_slope_camera`` at path position 0.0 m)."""

    corners: NDArray[np.float64]
    normal: NDArray[np.floating[Any]]
    center: NDArray[np.float64]
    T_slope_camera: NDArray[np.float64]
    distance_m: float

    @property
    def width_m(self) -> float:
        return float(np.linalg.norm(self.corners[1] - self.corners[0]))

    @property
    def height_m(self) -> float:
        return float(np.linalg.norm(self.corners[3] - self.corners[0]))

    @property
    def right(self) -> NDArray[np.float64]:
        """Unit vector to the observer's right (camera x axis)."""
        return self.T_slope_camera[:3, 0].copy()


def main_slope_plane(vertices: ArrayLike, faces: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Area-weighted least-squares plane of a mesh: centroid (3,) and unit normal (3,) oriented like the
    area-weighted mean of the outward face normals (out of the rock)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    tri = v[f]
    cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cr, axis=1)
    if area.sum() <= 0:
        raise TemplateError("mesh has zero area; cannot fit the main slope plane")
    cent = tri.mean(axis=1)
    w = area / area.sum()
    c = w @ cent
    cov = (cent - c).T @ ((cent - c) * w[:, None])
    _, vecs = np.linalg.eigh(cov)
    n = vecs[:, 0]
    mean_n = w @ face_normals(v, f)
    if n @ mean_n < 0:
        n = -n
    return c, n


def _observer_pose(
    center: NDArray[np.float64], normal: NDArray[np.floating[Any]], distance: float
) -> NDArray[np.float64]:
    nh = normal.copy()
    nh[2] = 0.0
    if np.linalg.norm(nh) < 1e-6:
        raise TemplateError(
            f"main slope normal {np.round(normal, 3).tolist()} is vertical: a horizontal camera cannot face it; "
            "give tir.corners in the config"
        )
    nh /= np.linalg.norm(nh)
    pos = center + distance * nh
    pos[2] = center[2]
    return horizontal_pose(pos, -nh)


def tir_from_corners(corners: ArrayLike, distance_m: float, outward_hint: ArrayLike | None = None) -> TIR:
    """TIR from four slope-frame corners [m]; the observer stands ``distance_m`` in front of its centre."""
    c4 = np.asarray(corners, dtype=np.float64)
    if c4.shape != (4, 3) or not np.all(np.isfinite(c4)):
        raise TemplateError(f"tir.corners must be 4 finite [x, y, z] points, got shape {c4.shape}")
    n = np.cross(c4[1] - c4[0], c4[3] - c4[0])
    if np.linalg.norm(n) < 1e-9:
        raise TemplateError("tir.corners are collinear; give bottom-left, bottom-right, top-right, top-left")
    n /= np.linalg.norm(n)
    if outward_hint is not None and n @ np.asarray(outward_hint) < 0:
        n = -n
    center = c4.mean(axis=0)
    T = _observer_pose(center, n, float(distance_m))
    # order corners as the observer sees them (bottom-left first)
    rel = c4 - center
    x = rel @ T[:3, 0]
    up = rel @ np.array([0.0, 0.0, 1.0])
    bl = int(np.argmin(x + up))
    br = int(np.argmin(-x + up))
    tr = int(np.argmin(-x - up))
    tl = int(np.argmin(x - up))
    order = [bl, br, tr, tl]
    if len(set(order)) != 4:
        order = [0, 1, 2, 3]
    return TIR(c4[order], n, center, T, float(distance_m))


def tir_from_slope(
    vertices: ArrayLike,
    faces: ArrayLike,
    width_m: float = 12.0,
    height_m: float = 4.0,
    observer_height_m: float = 1.6,
    distance_m: float = 8.0,
    center_xy: ArrayLike | None = None,
    ground_z: float | None = None,
) -> TIR:
    """Derive the TIR from the main slope plane: centred horizontally on the mesh (or ``center_xy``), its
    centre at ``ground_z + max(observer_height_m, height_m / 2)`` (ground = lowest mesh point by default)."""
    v = np.asarray(vertices, dtype=np.float64)
    c, n = main_slope_plane(v, faces)
    gz = float(v[:, 2].min()) if ground_z is None else float(ground_z)
    zc = gz + max(float(observer_height_m), float(height_m) / 2.0)
    if center_xy is not None:
        cxy = np.asarray(center_xy, dtype=np.float64).ravel()
        c = np.array([cxy[0], cxy[1], c[2]])
    # point of the plane at height zc, horizontally closest to c
    nh = n.copy()
    nh[2] = 0.0
    if np.linalg.norm(nh) < 1e-6:
        raise TemplateError("main slope plane is horizontal; give tir.corners in the config")
    nh /= np.linalg.norm(nh)
    # move c along nh so that (p - c0) . n = 0 at height zc
    p = np.array([c[0], c[1], zc])
    p = p - ((p - c) @ n) / (nh @ n) * nh
    T = _observer_pose(p, n, distance_m)
    right = T[:3, 0]
    up_in_plane = np.cross(n, right)
    if up_in_plane[2] < 0:
        up_in_plane = -up_in_plane
    hw, hh = width_m / 2.0, height_m / 2.0
    corners = np.array(
        [
            p - hw * right - hh * up_in_plane,
            p + hw * right - hh * up_in_plane,
            p + hw * right + hh * up_in_plane,
            p - hw * right + hh * up_in_plane,
        ]
    )
    return TIR(corners, n, p, T, float(distance_m))


def tir_from_config(cfg: dict[str, Any], vertices: ArrayLike, faces: ArrayLike) -> TIR:
    """TIR from the ``tir`` section of template.yaml (``corners`` given, or derived from the slope)."""
    cfg = dict(cfg or {})
    dist = float(cfg.get("observer_distance_m", 8.0))
    if dist <= 0:
        raise TemplateError(f"tir.observer_distance_m must be > 0, got {dist}")
    if cfg.get("corners") is not None:
        _, n = main_slope_plane(vertices, faces)
        return tir_from_corners(cfg["corners"], dist, outward_hint=n)
    return tir_from_slope(
        vertices,
        faces,
        width_m=float(cfg.get("width_m", 12.0)),
        height_m=float(cfg.get("height_m", 4.0)),
        observer_height_m=float(cfg.get("observer_height_m", 1.6)),
        distance_m=dist,
        center_xy=cfg.get("center_xy"),
        ground_z=cfg.get("ground_z"),
    )


def camera_path(
    tir: TIR, n_positions: int = 21, path_length_m: float | None = None, step_m: float | None = None
) -> tuple[NDArray[np.float64], list[NDArray[np.float64]]]:
    """Positions along the horizontal path [m from the midpoint, + = right] and the camera pose at each.

    ``step_m`` (if given) wins over ``n_positions``; the path length defaults to the TIR width.
    Orientation is the same at every position (the paper fixes it).
    """
    length = tir.width_m if path_length_m is None else float(path_length_m)
    if step_m is not None:
        step = float(step_m)
        if step <= 0:
            raise TemplateError(f"vgsi.step_m must be > 0, got {step}")
        k = int(np.floor(length / 2.0 / step + 1e-9))
        s = np.arange(-k, k + 1) * step
    else:
        if int(n_positions) < 1:
            raise TemplateError(f"vgsi.positions must be ≥ 1, got {n_positions}")
        s = np.linspace(-length / 2.0, length / 2.0, int(n_positions)) if n_positions > 1 else np.zeros(1)
    s_out: NDArray[np.float64] = np.asarray(np.round(s, 6), dtype=np.float64)
    poses = []
    for si in s_out:
        T = tir.T_slope_camera.copy()
        T[:3, 3] = T[:3, 3] + si * tir.right
        poses.append(T)
    return s_out, poses
