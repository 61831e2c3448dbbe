"""Plane orientation conventions used everywhere in RockAR (slope frame: x east, y north, z up).

- **dip** β ∈ [0°, 90°]: angle between the plane and the horizontal.
- **dip direction** α ∈ [0°, 360°): azimuth, clockwise from north (+y), of the
  plane's steepest descent.
- A plane's **upward normal** ``n_up`` (n_z ≥ 0) has the horizontal part pointing
  down-dip, so ``α = atan2(n_x, n_y)`` and ``β = arccos(n_z)``.
- A **pole** is the downward normal ``-n_up`` (lower-hemisphere stereonets plot it);
  its trend is ``α + 180°`` and its plunge ``90° - β``.

Surface normals of a cliff are *outward* (pointing out of the rock); for an
overhang the outward normal points down (n_z < 0).  Converting an outward
normal with :func:`normal_to_dip_dipdir` flips it to ``n_up`` first, so an
overhanging facet and a normal facet that lie in the same plane get the same
dip / dip direction; the flip is reported separately (``n_z < 0``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def wrap360(angle_deg: ArrayLike) -> NDArray[np.float64]:
    """Angles wrapped to [0, 360) [deg]."""
    return np.mod(np.asarray(angle_deg, dtype=np.float64), 360.0)


def angle_diff_deg(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """Smallest absolute difference between azimuths ``a`` and ``b`` on the circle, in [0, 180] [deg]."""
    d = np.mod(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64), 360.0)
    return np.minimum(d, 360.0 - d)


def normal_to_dip_dipdir(normals: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Dip and dip direction [deg] of planes given by normals (N, 3) or (3,), either sign.

    A horizontal plane has dip 0 and, by convention, dip direction 0.
    """
    n = np.asarray(normals, dtype=np.float64)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    n = n / np.where(norm > 0, norm, 1.0)
    n = np.where(n[..., 2:3] < 0, -n, n)
    dip = np.degrees(np.arccos(np.clip(n[..., 2], -1.0, 1.0)))
    horiz = np.hypot(n[..., 0], n[..., 1])
    dipdir = np.where(horiz > 1e-12, wrap360(np.degrees(np.arctan2(n[..., 0], n[..., 1]))), 0.0)
    return dip, dipdir


def dip_dipdir_to_normal(dip_deg: ArrayLike, dipdir_deg: ArrayLike) -> NDArray[np.float64]:
    """Upward unit normal(s) (…, 3) of planes with the given dip and dip direction [deg]."""
    dip = np.radians(np.asarray(dip_deg, dtype=np.float64))
    dd = np.radians(np.asarray(dipdir_deg, dtype=np.float64))
    return np.stack([np.sin(dip) * np.sin(dd), np.sin(dip) * np.cos(dd), np.cos(dip)], axis=-1)


def trend_plunge_to_vector(trend_deg: ArrayLike, plunge_deg: ArrayLike) -> NDArray[np.float64]:
    """Unit vector(s) (…, 3) of a line with trend (azimuth) and plunge (down from horizontal) [deg]."""
    t = np.radians(np.asarray(trend_deg, dtype=np.float64))
    p = np.radians(np.asarray(plunge_deg, dtype=np.float64))
    return np.stack([np.cos(p) * np.sin(t), np.cos(p) * np.cos(t), -np.sin(p)], axis=-1)


def vector_to_trend_plunge(v: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Trend and plunge [deg] of line(s) (…, 3); the downward-pointing sense is used (plunge ≥ 0)."""
    u = np.asarray(v, dtype=np.float64)
    u = u / np.linalg.norm(u, axis=-1, keepdims=True)
    u = np.where(u[..., 2:3] > 0, -u, u)
    plunge = np.degrees(np.arcsin(np.clip(-u[..., 2], -1.0, 1.0)))
    horiz = np.hypot(u[..., 0], u[..., 1])
    trend = np.where(horiz > 1e-12, wrap360(np.degrees(np.arctan2(u[..., 0], u[..., 1]))), 0.0)
    return trend, plunge


def intersection_trend_plunge(
    dip_i: ArrayLike, dipdir_i: ArrayLike, dip_j: ArrayLike, dipdir_j: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Trend and plunge [deg] of the intersection line of two planes (α_ij, β_ij of the paper §2.5)."""
    line = np.cross(dip_dipdir_to_normal(dip_i, dipdir_i), dip_dipdir_to_normal(dip_j, dipdir_j))
    return vector_to_trend_plunge(line)
