"""Scalar kinematic feasibility tests for the ground truth of synthetic sites (paper §2.5, eqs. 3–11).

This is a deliberately plain, per-facet evaluator used only to label the
generator's ground truth; the production, vectorised tests live in
``rock_susceptibility.kinematics`` (issue 5) and are checked against this truth.

Convention (the same as :mod:`rock_susceptibility.orientation`): a facet's
``alpha_p`` / ``beta_p`` are the dip direction / dip of its plane computed from
the *upward* normal (an outward normal with ``dz < 0`` is flipped first), and
``dz`` is the vertical component of the *outward* normal (``dz < 0``: overhang).
With this convention the overhang rows of the table compare ``alpha_p`` with
``alpha_i + 180°`` (planar, wedge) and ``alpha_i`` (toppling), e.g. a joint
dipping south out of a south-facing overhang (whose flipped normal points
north, ``alpha_p = 0°``) is planar-feasible.

Each test returns a signed *margin* [deg]: positive = feasible; its absolute value
bounds how far the facet normal must tilt to change the outcome (the minimum over
the AND-ed conditions; dip-direction differences are converted to normal tilt with
``asin(sin(beta_p) sin(d))``).  The branch choice (normal vs overhang) contributes
``asin(|dz|)`` in degrees, the angle by which the normal would have to tilt to
switch branch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rock_susceptibility.orientation import dip_dipdir_to_normal, intersection_trend_plunge, normal_to_dip_dipdir


@dataclass(frozen=True)
class MechanismMargins:
    """Margins [deg] of one facet for one mechanism: per set (planar/toppling) or set pair (wedge)."""

    per_item: dict[tuple[int, ...], float]  # key: (i,) or (i, j); value: signed margin [deg]
    branch_margin_deg: float  # asin(|dz|) [deg]
    alternative_per_item: dict[tuple[int, ...], float]  # margins had the other branch been taken

    @property
    def feasible_items(self) -> list[tuple[int, ...]]:
        return sorted(k for k, m in self.per_item.items() if m > 0.0)

    @property
    def margin(self) -> float:
        """Signed margin of the mechanism as a whole (OR over items) [deg]."""
        return max(self.per_item.values()) if self.per_item else -180.0

    def ambiguous(self, tol_deg: float) -> bool:
        """True if a perturbation of ``tol_deg`` could change the mechanism's outcome."""
        if abs(self.margin) < tol_deg:
            return True
        if self.branch_margin_deg < tol_deg and self.alternative_per_item:
            alt = max(self.alternative_per_item.values())
            return (alt > 0.0) != (self.margin > 0.0)
        return False


def _adiff(a: float, b: float) -> float:
    """Smallest absolute difference of two azimuths [deg] (scalar form of orientation.angle_diff_deg)."""
    d = (a - b) % 360.0
    return min(d, 360.0 - d)


def _dd(alpha_p: float, beta_p: float, target: float, t: float) -> float:
    """Signed margin of ``|alpha_p - target| < t`` as an angle of the normal [deg].

    A dip-direction difference of ``d`` degrees moves a normal of dip ``beta_p`` by
    ``asin(sin(beta_p) sin(d))`` on the sphere, so near-horizontal planes (whose dip direction
    is ill-defined) get small margins.  The sign is that of ``t - |alpha_p - target|``.
    """
    m = t - _adiff(alpha_p, target)
    m = max(-90.0, min(90.0, m))
    return math.degrees(math.asin(math.sin(math.radians(beta_p)) * math.sin(math.radians(m))))


MIN_SLIDING_PLUNGE_DEG = 5.0  # as kinematics.KinematicParams.min_sliding_plunge_deg: flatter cannot slide


def _planar(alpha_p: float, beta_p: float, overhang: bool, a_i: float, b_i: float, t: float) -> float:
    floor = b_i - MIN_SLIDING_PLUNGE_DEG
    if overhang:
        return min(_dd(alpha_p, beta_p, a_i + 180.0, t), floor)  # eq. 5
    return min(_dd(alpha_p, beta_p, a_i, t), beta_p - b_i, floor)  # eqs. 3, 4


def _wedge(alpha_p: float, beta_p: float, overhang: bool, a_ij: float, b_ij: float, t: float) -> float:
    floor = b_ij - MIN_SLIDING_PLUNGE_DEG
    if overhang:
        return min(_dd(alpha_p, beta_p, a_ij + 180.0, t), floor)  # eq. 8
    return min(_dd(alpha_p, beta_p, a_ij, t), beta_p - b_ij, floor)  # eqs. 6, 7


def _toppling(alpha_p: float, beta_p: float, overhang: bool, a_i: float, b_i: float, t: float) -> float:
    if overhang:
        return _dd(alpha_p, beta_p, a_i, t)  # eq. 11
    return min(_dd(alpha_p, beta_p, a_i + 180.0, t), beta_p - (90.0 - b_i))  # eqs. 9, 10


def wedge_axes(
    sets: list[tuple[float, float]], min_angle_deg: float = 5.0
) -> dict[tuple[int, int], tuple[float, float]]:
    """Trend and plunge [deg] of the intersection line of every set pair (pairs closer than
    ``min_angle_deg`` to parallel have no defined axis and are left out)."""
    out: dict[tuple[int, int], tuple[float, float]] = {}
    for i in range(len(sets)):
        for j in range(i + 1, len(sets)):
            ni = dip_dipdir_to_normal(*sets[i])
            nj = dip_dipdir_to_normal(*sets[j])
            if float(np.linalg.norm(np.cross(ni, nj))) < math.sin(math.radians(min_angle_deg)):
                continue
            tr, pl = intersection_trend_plunge(sets[i][0], sets[i][1], sets[j][0], sets[j][1])
            out[(i, j)] = (float(tr), float(pl))
    return out


def facet_margins(
    outward_normal: tuple[float, float, float],
    sets: list[tuple[float, float]],
    tolerance_deg: float = 20.0,
    axes: dict[tuple[int, int], tuple[float, float]] | None = None,
) -> dict[str, MechanismMargins]:
    """Margins of one facet (outward unit normal, slope frame) for every mechanism.

    Args:
        outward_normal: the facet's outward normal.
        sets: (dip_deg, dip_direction_deg) of each joint set, in set-index order.
        tolerance_deg: the dip-direction tolerance t of the paper [deg].
        axes: precomputed :func:`wedge_axes` of ``sets`` (computed when None).
    """
    if axes is None:
        axes = wedge_axes(sets)
    dip, dd = normal_to_dip_dipdir(np.asarray(outward_normal, np.float64))
    beta_p, alpha_p = float(dip), float(dd)
    dz = float(outward_normal[2])
    over = dz < 0.0
    branch = math.degrees(math.asin(min(1.0, abs(dz))))
    res: dict[str, MechanismMargins] = {}
    for name, fn in (("planar", _planar), ("toppling", _toppling)):
        cur: dict[tuple[int, ...], float] = {
            (i,): fn(alpha_p, beta_p, over, dd_i, d_i, tolerance_deg) for i, (d_i, dd_i) in enumerate(sets)
        }
        alt: dict[tuple[int, ...], float] = {
            (i,): fn(alpha_p, beta_p, not over, dd_i, d_i, tolerance_deg) for i, (d_i, dd_i) in enumerate(sets)
        }
        res[name] = MechanismMargins(cur, branch, alt)
    cur_w: dict[tuple[int, ...], float] = {
        k: _wedge(alpha_p, beta_p, over, tr, pl, tolerance_deg) for k, (tr, pl) in axes.items()
    }
    alt_w: dict[tuple[int, ...], float] = {
        k: _wedge(alpha_p, beta_p, not over, tr, pl, tolerance_deg) for k, (tr, pl) in axes.items()
    }
    res["wedge"] = MechanismMargins(cur_w, branch, alt_w)
    return res
