"""Write ``site.copc.laz``, the COPC fixture of ``test_disc_tiled.py`` (not run by the tests).

No package of the project's venv writes COPC (laspy 2.7 only reads it), so the fixture was written once with
copc-lib's Python bindings in a scratch venv and committed::

    python3 -m venv /tmp/copc && /tmp/copc/bin/pip install copclib==2.6.3 numpy
    .venv/bin/python -c "..."   # the points: site_points.npy, see test_disc_tiled.copc_points()
    /tmp/copc/bin/python make_copc_fixture.py site_points.npy site.copc.laz

Input: an (N, 3) float64 ``.npy`` of survey coordinates [m].  The octree has ``LEVELS`` levels below the root; a
point goes (seeded) to level 0 with probability 1/16, to level 1 with 3/16, else to level ``LEVELS``, each time
to the voxel that holds it, so a bounds query reads only some of the nodes.
"""

from __future__ import annotations

import sys

import copclib as copc
import numpy as np

LEVELS = 2
SCALE = 0.0001


def main(src: str, dst: str) -> None:
    xyz = np.load(src)
    lo, hi = xyz.min(axis=0), xyz.max(axis=0)
    offset = np.floor(lo)
    cfg = copc.CopcConfigWriter(6, copc.Vector3(SCALE, SCALE, SCALE), copc.Vector3(*offset))
    header = cfg.las_header
    header.min = copc.Vector3(*lo)
    header.max = copc.Vector3(*hi)
    centre = (lo + hi) / 2.0
    half = float((hi - lo).max()) / 2.0 + 0.01
    cfg.copc_info.center_x, cfg.copc_info.center_y, cfg.copc_info.center_z = (float(v) for v in centre)
    cfg.copc_info.halfsize = half
    cfg.copc_info.spacing = 2.0 * half / 64.0
    writer = copc.FileWriter(dst, cfg)
    rng = np.random.default_rng(0)
    u = rng.random(len(xyz))
    level = np.where(u < 1.0 / 16.0, 0, np.where(u < 4.0 / 16.0, 1, LEVELS))
    groups: dict[tuple[int, int, int, int], np.ndarray] = {}
    for d in sorted(set(level.tolist())):
        sel = np.flatnonzero(level == d)
        cells = np.clip(np.floor((xyz[sel] - (centre - half)) / (2.0 * half / 2**d)).astype(np.int64), 0, 2**d - 1)
        keys, inv = np.unique(cells, axis=0, return_inverse=True)
        for k, key in enumerate(keys):
            groups[(d, int(key[0]), int(key[1]), int(key[2]))] = sel[inv.reshape(-1) == k]
    for (d, x, y, z), idx in groups.items():
        pts = copc.Points(writer.copc_config.las_header)
        for i in idx:
            p = pts.CreatePoint()
            p.x, p.y, p.z = (float(v) for v in xyz[i])
            pts.AddPoint(p)
        writer.AddNode(copc.VoxelKey(d, x, y, z), pts)
    writer.Close()


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
