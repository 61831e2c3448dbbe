"""Small synthetic "patch" clouds with exact joint-set ground truth (tests and bench fallback).

Each set is a family of parallel planes (spacing ``spacing_m`` along the set axis); on each plane a few
rectangular patches are sampled on a jittered grid of step ``step_m`` with Gaussian noise ``noise_m`` along
the normal.  Patches of different sets do not intersect in a physically meaningful way — this is a test
fixture for orientation / spacing / clustering, not a cliff (see ``rock_sim.site`` for that).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rock_susceptibility.discontinuities.planes import set_frame
from rock_susceptibility.orientation import dip_dipdir_to_normal


@dataclass
class PatchCloud:
    xyz: NDArray[np.float64]
    set_id: NDArray[np.int32]  # true set index per point (0…)
    plane_id: NDArray[np.int32]  # true plane index per point
    sets: list[dict[str, float]]  # dip_deg, dip_direction_deg, spacing_m
    plane_set: NDArray[np.int32]  # set of each true plane
    plane_points: NDArray[np.int64]


def patch_cloud(
    sets: list[tuple[float, float, float]],
    *,
    planes_per_set: int = 5,
    patch_size_m: tuple[float, float] = (1.5, 3.0),
    step_m: float = 0.05,
    noise_m: float = 0.005,
    box_m: float = 10.0,
    seed: int = 0,
) -> PatchCloud:
    """Patches for ``sets`` = [(dip, dip direction, spacing), ...]; planes are at k·spacing along each axis.

    The patches of plane k of a set are centred at offset k·spacing along the axis and at a random in-plane
    position within ``box_m``; one patch per plane.
    """
    rng = np.random.default_rng(seed)
    pts, sid, pid, pset, pcount = [], [], [], [], []
    p_index = 0
    for s, (dip, dd, spacing) in enumerate(sets):
        n = dip_dipdir_to_normal(dip, dd)
        rot = set_frame(n)
        for k in range(planes_per_set):
            lu, lv = rng.uniform(*patch_size_m, size=2)
            cu, cv = rng.uniform(-box_m / 4, box_m / 4, size=2)
            nu, nv = max(2, int(lu / step_m)), max(2, int(lv / step_m))
            gu, gv = np.meshgrid(np.arange(nu) * step_m, np.arange(nv) * step_m, indexing="ij")
            u = gu.ravel() - lu / 2 + cu + rng.uniform(-0.3, 0.3, gu.size) * step_m
            v = gv.ravel() - lv / 2 + cv + rng.uniform(-0.3, 0.3, gv.size) * step_m
            w = k * spacing + rng.normal(0, noise_m, u.size)
            local = np.stack([u, v, w], axis=1)
            pts.append(local @ rot)
            sid.append(np.full(u.size, s, dtype=np.int32))
            pid.append(np.full(u.size, p_index, dtype=np.int32))
            pset.append(s)
            pcount.append(u.size)
            p_index += 1
    return PatchCloud(
        xyz=np.concatenate(pts),
        set_id=np.concatenate(sid),
        plane_id=np.concatenate(pid),
        sets=[{"dip_deg": d, "dip_direction_deg": a, "spacing_m": sp} for d, a, sp in sets],
        plane_set=np.array(pset, dtype=np.int32),
        plane_points=np.array(pcount, dtype=np.int64),
    )
