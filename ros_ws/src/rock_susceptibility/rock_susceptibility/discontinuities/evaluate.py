"""Accuracy of a discontinuity result against known joint sets (synthetic sites, tests, bench)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from rock_susceptibility.discontinuities.kde import axial_angle_deg
from rock_susceptibility.orientation import angle_diff_deg, dip_dipdir_to_normal


@dataclass
class SetMatch:
    """Matching of detected sets to true sets (Hungarian assignment on the axial angle).

    Attributes:
        pairs: list of (true index, detected index) matched within ``max_angle_deg``.
        angle_deg / dip_err_deg / dipdir_err_deg: per pair errors [deg].
        missed: true set indices without a match; invented: detected indices without a match.
    """

    pairs: list[tuple[int, int]]
    angle_deg: NDArray[np.float64]
    dip_err_deg: NDArray[np.float64]
    dipdir_err_deg: NDArray[np.float64]
    missed: list[int]
    invented: list[int]

    @property
    def max_angle_deg(self) -> float:
        return float(self.angle_deg.max()) if len(self.angle_deg) else float("nan")


def match_sets(
    detected: list[tuple[float, float]], truth: list[tuple[float, float]], max_angle_deg: float = 15.0
) -> SetMatch:
    """Match detected (dip, dip direction) [deg] to true ones; pairs further apart than max_angle_deg don't count.

    A sub-vertical plane has two descriptions: 89°/010 is 91°/190. When the dip directions of a pair differ
    by more than 90°, the detected plane is compared in the description past the vertical (180° - dip,
    dip direction + 180°), so 89°/010 against 89°/190 is 2° of dip and 0° of dip direction, and 89.3°/359
    against 86.8°/179 is 3.9° of dip (not 2.5°).
    """
    if not detected or not truth:
        return SetMatch([], np.zeros(0), np.zeros(0), np.zeros(0), list(range(len(truth))), list(range(len(detected))))
    nd = dip_dipdir_to_normal(*np.array(detected, dtype=np.float64).T)
    nt = dip_dipdir_to_normal(*np.array(truth, dtype=np.float64).T)
    cost = axial_angle_deg(nt[:, None, :], nd[None, :, :])
    ti, di = linear_sum_assignment(cost)
    pairs = [(int(t), int(d)) for t, d in zip(ti, di) if cost[t, d] <= max_angle_deg]
    ang, dip_e, dd_e = [], [], []
    for t, d in pairs:
        ang.append(cost[t, d])
        dip_d, dd_d = float(detected[d][0]), float(detected[d][1])
        if float(angle_diff_deg(dd_d, truth[t][1])) > 90.0:  # the same plane, described past the vertical
            dip_d, dd_d = 180.0 - dip_d, (dd_d + 180.0) % 360.0
        dip_e.append(abs(dip_d - truth[t][0]))
        dd_e.append(float(angle_diff_deg(dd_d, truth[t][1])))
    matched_t = {t for t, _ in pairs}
    matched_d = {d for _, d in pairs}
    return SetMatch(
        pairs,
        np.array(ang),
        np.array(dip_e),
        np.array(dd_e),
        [i for i in range(len(truth)) if i not in matched_t],
        [i for i in range(len(detected)) if i not in matched_d],
    )
