"""Numba kernel of :func:`rock_susceptibility.cloud_io.min_distance_subsample`, in its own module so that
reading a cloud (the map server) does not import numba."""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray


@numba.njit(cache=True)
def greedy_min_dist(
    xyz: NDArray[np.float64],
    cell: NDArray[np.int64],
    order: NDArray[np.int64],
    ukeys: NDArray[np.int64],
    starts: NDArray[np.int64],
    d: float,
) -> NDArray[np.bool_]:
    """Greedy minimum-distance selection over the sorted grid cells (numba kernel of the subsample)."""
    n = xyz.shape[0]
    keep = np.zeros(n, dtype=np.bool_)
    d2 = d * d
    nk = ukeys.shape[0]
    for oi in range(n):
        i = order[oi]
        ci, cj, ck = cell[i, 0], cell[i, 1], cell[i, 2]
        ok = True
        for di in range(-1, 2):
            if not ok:
                break
            for dj in range(-1, 2):
                if not ok:
                    break
                for dk in range(-1, 2):
                    key = ((ci + di) * 2097152 + (cj + dj)) * 2097152 + (ck + dk)
                    pos = np.searchsorted(ukeys, key)
                    if pos >= nk or ukeys[pos] != key:
                        continue
                    for q in range(starts[pos], starts[pos + 1]):
                        j = order[q]
                        if keep[j]:
                            dx = xyz[i, 0] - xyz[j, 0]
                            dy = xyz[i, 1] - xyz[j, 1]
                            dz = xyz[i, 2] - xyz[j, 2]
                            if dx * dx + dy * dy + dz * dz < d2:
                                ok = False
                                break
                    if not ok:
                        break
        if ok:
            keep[i] = True
    return keep
