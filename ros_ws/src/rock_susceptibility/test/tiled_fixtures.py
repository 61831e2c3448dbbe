"""Shared pieces of the tiled-stage tests: a georeferenced LAS writer and a loopback Dask cluster."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import distributed
import laspy
import numpy as np

from rock_susceptibility.discontinuities.tiled import close_client, make_client


def write_las(path: Path, xyz: np.ndarray, origin: np.ndarray) -> None:
    """``xyz`` (N, 3) local points [m] written as LAS 1.2 in survey coordinates ``xyz + origin`` (0.1 mm scale)."""
    header = laspy.LasHeader(point_format=0, version="1.2")
    header.scales = np.array([0.0001, 0.0001, 0.0001])
    header.offsets = np.floor(xyz.min(axis=0) + origin)
    las = laspy.LasData(header)
    las.x, las.y, las.z = (xyz + origin).T
    las.write(str(path))


@contextmanager
def loopback_client() -> Iterator[distributed.Client]:
    """A client of a scheduler on loopback TCP (the ``--scheduler`` path), its two workers threads of this process."""
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, protocol="tcp", host="127.0.0.1", dashboard_address=None
    )
    c = make_client(scheduler=cluster.scheduler_address)
    try:
        yield c
    finally:
        close_client(c, close_cluster=False)
        cluster.close()
