"""Streamed, tiled discontinuity stage for corridor-scale surveys (issue 28 §3), on Dask.

The untiled pipeline (:func:`.pipeline.run_pipeline`) holds the whole cloud in memory.  Here the survey is read
in chunks (``laspy.open(...).chunk_iterator``), each chunk's points are binned into square XY tiles of
``tile_m`` with an ``overlap_m`` margin and appended to one file per tile in a work directory, so peak memory is
bounded by the chunk and the tile, never by the survey.  A COPC survey (``*.copc.laz``) is not binned: each tile
task reads its tile with its margin through the file's octree (``laspy.CopcReader`` bounds queries,
:func:`copc_tile_points`), with the same membership rule.  The stages then run as Dask tasks (a
``distributed.LocalCluster`` by default, or the cluster of ``--scheduler``):

1. **per tile** (:func:`analyse_tile`): the pipeline's own subsample and local-planes stages on the tile with its
   margin (so normals near a border see their whole neighbourhood); the tile's analysed points are saved.
2. **global sets** (:func:`global_sets`): the stereonet densities of the tiles add up: a seeded sample of the
   analysed *core* points of every tile, drawn at one common rate (so each tile weighs by its point count, and at
   rate 1 below ``sample_points`` it is every point), goes through the pipeline's own
   :func:`.pipeline.sets_stage`: one set detection for the survey.
3. **per tile** (:func:`tile_planes`): points assigned to the global sets and clustered into planes by the
   pipeline's own ``_cluster_set`` (:func:`.planes.cluster_set_planes`); each plane keeps only its points in the
   tile's core (the margin's points belong to the neighbour, which keeps them), summarised by its moments, its
   hull vertices and its points near the tile border.
4. **merge** (:func:`merge_pieces`): pieces of one set in neighbouring tiles that are one surface by the
   scanline's co-planarity test (:func:`.planes.same_surface`) and touch across the border (points within the
   set's co-planar merge gap) become one plane; then the pipeline's set validation, set axes from planes, order
   by share, dominant planes and set statistics (spacing) run on the merged planes.

A merged plane is a :class:`TiledPlane`: the counts are its true point counts, and its ``point_index`` points to
six *proxy* points with its centroid and covariance (``c ± sqrt(3 λ_i) e_i``), which is all the pipeline's
plane tests read of a plane's points (own-plane rms, width); the survey's points are never gathered.

Per-point outputs (segmented cloud, figures) are not written in tiled mode: ``joint_sets.json``,
``joint_sets.csv`` and ``planes.csv`` are, through the untiled writers (docs/corridor.md).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import distributed
import laspy
import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, QhullError, cKDTree
from tqdm import tqdm

from rock_geometry.errors import ConfigError, RockARError
from rock_susceptibility.cloud_io import GEOREF_THRESHOLD_M, CloudIOError, PointCloudData
from rock_susceptibility.discontinuities.local_planes import LocalPlanes
from rock_susceptibility.discontinuities.outputs import result_to_dict
from rock_susceptibility.discontinuities.pipeline import (
    DiscontinuityConfig,
    DiscontinuityResult,
    PlaneStage,
    _axes_from_planes,
    _cluster_set,
    _label_planes,
    _merge_rms_ratio,
    _PlaneBooks,
    _validate_sets,
    joint_set_statistics,
    local_planes_stage,
    sets_stage,
    subsample_stage,
)
from rock_susceptibility.discontinuities.planes import (
    Plane,
    dip_strike_area,
    neighbourhood_radius,
    same_surface,
    set_frame,
)
from rock_susceptibility.discontinuities.sets import SetDetection, assign_to_sets
from rock_susceptibility.geo_export import write_planes_csv, write_sets_csv
from rock_susceptibility.orientation import normal_to_dip_dipdir

Vec = NDArray[np.float64]

DEFAULT_OVERLAP_M = 1.0
"""Default tile margin [m]: beyond the k-NN neighbourhoods (~0.1 m at 2 cm, k = 30) and the 1 m coarse surface that
signs the normals."""
DEFAULT_CHUNK_POINTS = 2_000_000
"""Points read per LAS chunk."""
DEFAULT_SAMPLE_POINTS = 3_000_000
"""At most this many analysed points (all tiles together) go into the one global set detection."""
BORDER_SAMPLE = 2_000
"""At most this many border points kept per plane piece (seeded) for the across-border contact test."""


class TiledError(RockARError, ValueError):
    """Bad tiled-stage input (tile size, overlap, file)."""


# --- the tile grid ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TileGrid:
    """Square XY tiles of ``tile_m`` [m] from (x0, y0) (local coordinates), ``nx`` x ``ny``, margin ``overlap_m``.

    A point's core tile is ``floor((x - x0) / tile_m)`` clipped to the grid (points on the outer edge belong to the
    outer tiles); it also goes to every neighbour whose core lies within ``overlap_m`` of it.
    """

    x0: float
    y0: float
    tile_m: float
    overlap_m: float
    nx: int
    ny: int

    @classmethod
    def covering(cls, lo: Vec, hi: Vec, tile_m: float, overlap_m: float) -> TileGrid:
        """The grid of ``tile_m`` tiles over the local bounding box ``lo``..``hi`` [m]."""
        nx = max(1, math.ceil(float(hi[0] - lo[0]) / tile_m))
        ny = max(1, math.ceil(float(hi[1] - lo[1]) / tile_m))
        return cls(float(lo[0]), float(lo[1]), float(tile_m), float(overlap_m), nx, ny)

    def tile_id(self, i: int, j: int) -> int:
        return j * self.nx + i

    def ij(self, tile_id: int) -> tuple[int, int]:
        return tile_id % self.nx, tile_id // self.nx

    def _cells(self, xyz: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        ix = np.clip(np.floor((xyz[:, 0] - self.x0) / self.tile_m).astype(np.int64), 0, self.nx - 1)
        iy = np.clip(np.floor((xyz[:, 1] - self.y0) / self.tile_m).astype(np.int64), 0, self.ny - 1)
        return ix, iy

    def core_mask(self, xyz: NDArray[np.float64], tile_id: int) -> NDArray[np.bool_]:
        """(N,) True for the points whose core tile is ``tile_id``."""
        i, j = self.ij(tile_id)
        ix, iy = self._cells(xyz)
        return np.asarray((ix == i) & (iy == j))

    def border_distance(self, xyz: NDArray[np.float64], tile_id: int) -> NDArray[np.float64]:
        """(N,) distance [m] in XY from each point to the nearest *inner* edge of the tile's core (inf: none)."""
        i, j = self.ij(tile_id)
        t = self.tile_m
        d = np.full(len(xyz), np.inf)
        x, y = xyz[:, 0], xyz[:, 1]
        if i > 0:
            d = np.minimum(d, np.abs(x - (self.x0 + i * t)))
        if i < self.nx - 1:
            d = np.minimum(d, np.abs(self.x0 + (i + 1) * t - x))
        if j > 0:
            d = np.minimum(d, np.abs(y - (self.y0 + j * t)))
        if j < self.ny - 1:
            d = np.minimum(d, np.abs(self.y0 + (j + 1) * t - y))
        return d

    def assign(self, xyz: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """(tile ids, point indices) of every (tile, point) membership, core and margin, sorted by tile then point."""
        ix, iy = self._cells(xyz)
        fx = xyz[:, 0] - (self.x0 + ix * self.tile_m)
        fy = xyz[:, 1] - (self.y0 + iy * self.tile_m)
        o, t = self.overlap_m, self.tile_m
        near_x = {-1: fx < o, 0: np.ones(len(xyz), bool), 1: fx >= t - o}
        near_y = {-1: fy < o, 0: np.ones(len(xyz), bool), 1: fy >= t - o}
        ids, pts = [], []
        for dx in (-1, 0, 1):
            okx = near_x[dx] & (ix + dx >= 0) & (ix + dx < self.nx)
            for dy in (-1, 0, 1):
                sel = np.flatnonzero(okx & near_y[dy] & (iy + dy >= 0) & (iy + dy < self.ny))
                ids.append((iy[sel] + dy) * self.nx + ix[sel] + dx)
                pts.append(sel)
        tid, pid = np.concatenate(ids), np.concatenate(pts)
        order = np.lexsort((pid, tid))  # by tile, then file order: a tile's file does not depend on the chunking
        return tid[order], pid[order]


# --- reading and binning ------------------------------------------------------------------------------------


@dataclass
class TiledSurvey:
    """The binned survey: one raw float64 (N, 3) local-coordinate file per non-empty tile in ``work_dir``."""

    path: str
    work_dir: str
    grid: TileGrid
    origin: Vec
    points: int
    tile_points: dict[int, int]
    outward: Vec
    read_s: float
    copc: bool = False

    def tile_file(self, tile_id: int) -> Path:
        return tile_raw_path(self.work_dir, tile_id)

    def read_tile(self, tile_id: int) -> NDArray[np.float64]:
        """(n, 3) local points of a tile with its margin (:func:`read_tile_points`)."""
        return read_tile_points(self.work_dir, tile_id, self.grid, self.path if self.copc else None, self.origin)


def tile_raw_path(work_dir: str, tile_id: int) -> Path:
    """The file of a tile's raw points (core and margin, local float64)."""
    return Path(work_dir) / f"tile_{tile_id:06d}.xyz.f64"


def _open_las(path: str) -> laspy.LasReader:
    p = Path(path)
    if not p.is_file():
        raise CloudIOError(f"{path}: no such file; give the survey's LAS/LAZ path")
    if p.suffix.lower() not in (".las", ".laz"):
        raise CloudIOError(f"{path}: the tiled stage reads LAS/LAZ (.las, .laz); convert other formats first")
    try:
        return laspy.open(str(p))
    except Exception as exc:
        raise CloudIOError(f"{path}: cannot read LAS/LAZ ({type(exc).__name__}: {exc}); truncated or corrupt?") from exc


def las_chunks(path: str, chunk_points: int = DEFAULT_CHUNK_POINTS) -> Iterator[NDArray[np.float64]]:
    """(n, 3) float64 file coordinates of a LAS/LAZ file, ``chunk_points`` at a time."""
    with _open_las(path) as reader:
        try:
            for pts in reader.chunk_iterator(chunk_points):
                yield np.stack([np.asarray(pts.x, np.float64), np.asarray(pts.y, np.float64), pts.z], axis=1)
        except CloudIOError:
            raise
        except Exception as exc:
            raise CloudIOError(f"{path}: cannot read LAS/LAZ points ({type(exc).__name__}: {exc}); truncated?") from exc


def check_tiling(tile_m: float, overlap_m: float) -> None:
    """Raise :class:`TiledError` naming the value and the fix for a bad tile size / overlap."""
    if not (math.isfinite(tile_m) and tile_m > 0):
        raise TiledError(f"tile size {tile_m!r} m: must be a finite number > 0 (e.g. --tile-m 25)")
    if not (math.isfinite(overlap_m) and 0 <= overlap_m < tile_m / 2):
        raise TiledError(
            f"overlap {overlap_m!r} m: must be >= 0 and less than half the tile size ({tile_m:g} m); "
            f"lower --overlap-m or raise --tile-m"
        )


def bin_survey(
    path: str,
    work_dir: str,
    tile_m: float,
    overlap_m: float = DEFAULT_OVERLAP_M,
    chunk_points: int = DEFAULT_CHUNK_POINTS,
    outward_step: int = 8,
    progress: bool = False,
) -> TiledSurvey:
    """Stream a LAS/LAZ survey into per-tile files under ``work_dir`` (see :class:`TileGrid`).

    The origin follows the ``"auto"`` policy of :func:`.cloud_io.read_cloud` (floor of the header minimum when the
    coordinates are georeferenced); the global outward direction (smallest principal axis, z >= 0, as
    :func:`.local_planes.global_outward`) accumulates over every ``outward_step``-th point.
    """
    check_tiling(tile_m, overlap_m)
    if chunk_points < 1:
        raise TiledError(f"chunk size {chunk_points!r} points: must be >= 1")
    t0 = time.perf_counter()
    with _open_las(path) as reader:
        lo, hi = np.asarray(reader.header.mins, np.float64), np.asarray(reader.header.maxs, np.float64)
        n_header = int(reader.header.point_count)
    if n_header == 0:
        raise CloudIOError(f"{path}: the cloud is empty (0 points)")
    georef = float(np.max(np.abs(np.r_[lo, hi]))) > GEOREF_THRESHOLD_M
    origin = np.floor(lo) if georef else np.zeros(3)
    grid = TileGrid.covering(lo - origin, hi - origin, tile_m, overlap_m)
    Path(work_dir).mkdir(parents=True, exist_ok=True)
    counts: dict[int, int] = {}
    n = 0
    ref: Vec | None = None
    s1, s2, ns = np.zeros(3), np.zeros((3, 3)), 0
    bar = tqdm(total=n_header, desc="read + bin", unit="pt", unit_scale=True, file=sys.stderr, disable=not progress)
    for xyz_file in las_chunks(path, chunk_points):
        bar.update(len(xyz_file))
        xyz = xyz_file - origin
        sub = xyz[(-n) % outward_step :: outward_step]  # every step-th point of the file, whatever the chunking
        n += len(xyz)
        ref = sub.mean(axis=0) if ref is None and len(sub) else ref
        if ref is not None:
            q = sub - ref
            s1, s2, ns = s1 + q.sum(axis=0), s2 + q.T @ q, ns + len(q)
        tid, pid = grid.assign(xyz)
        bounds = np.flatnonzero(np.diff(tid)) + 1
        for a, b in zip(np.r_[0, bounds], np.r_[bounds, len(tid)]):
            if b <= a:
                continue
            t = int(tid[a])
            # a tile's first chunk truncates its file: a file left in a reused work dir is never appended to
            with open(tile_raw_path(work_dir, t), "ab" if t in counts else "wb") as f:
                np.ascontiguousarray(xyz[pid[a:b]]).tofile(f)
            counts[t] = counts.get(t, 0) + int(b - a)
    bar.close()
    if n == 0:
        raise CloudIOError(f"{path}: the cloud is empty (0 points)")
    m = s1 / max(ns, 1)
    _, v = np.linalg.eigh(s2 / max(ns, 1) - np.outer(m, m))
    g = v[:, 0] if v[2, 0] >= 0 else -v[:, 0]
    return TiledSurvey(path, work_dir, grid, origin, n, counts, g, time.perf_counter() - t0)


def is_copc(path: str | Path) -> bool:
    """True for a COPC file name (``*.copc.laz``): its tiles are read through its spatial index."""
    return str(path).lower().endswith(".copc.laz")


def _open_copc(path: str) -> laspy.CopcReader:
    _open_las(path).close()  # the same checks and messages as for any LAS/LAZ
    try:
        return laspy.CopcReader.open(str(path))
    except Exception as exc:
        raise CloudIOError(
            f"{path}: named .copc.laz but not readable as COPC ({type(exc).__name__}: {exc}); rename it to .laz to "
            "read it in file order"
        ) from exc


def copc_survey(
    path: str, work_dir: str, tile_m: float, overlap_m: float = DEFAULT_OVERLAP_M, outward_levels: int = 3
) -> TiledSurvey:
    """The tile grid of a COPC survey, without a binning pass: every tile is read later by a bounds query.

    Origin and grid as :func:`bin_survey`; the global outward direction is the smallest principal axis of the points
    of the octree's first ``outward_levels`` levels (a spatially even sample). Every tile of the grid is listed
    (``tile_points`` -1: unknown until read); empty ones are skipped by the per-tile stage.
    """
    check_tiling(tile_m, overlap_m)
    t0 = time.perf_counter()
    with _open_copc(path) as reader:
        lo, hi = np.asarray(reader.header.mins, np.float64), np.asarray(reader.header.maxs, np.float64)
        n = int(reader.header.point_count)
        pts = reader.query(level=range(max(1, outward_levels)))
        sample = np.stack([np.asarray(pts.x, np.float64), np.asarray(pts.y, np.float64), np.asarray(pts.z)], axis=1)
    if n == 0:
        raise CloudIOError(f"{path}: the cloud is empty (0 points)")
    georef = float(np.max(np.abs(np.r_[lo, hi]))) > GEOREF_THRESHOLD_M
    origin = np.floor(lo) if georef else np.zeros(3)
    grid = TileGrid.covering(lo - origin, hi - origin, tile_m, overlap_m)
    g = np.array([0.0, 0.0, 1.0])
    if len(sample) >= 3:
        q = sample - sample.mean(axis=0)
        v = np.linalg.eigh(q.T @ q)[1][:, 0]
        g = v if v[2] >= 0 else -v
    Path(work_dir).mkdir(parents=True, exist_ok=True)  # the tile tasks save their results there
    tiles = dict.fromkeys(range(grid.nx * grid.ny), -1)
    return TiledSurvey(path, work_dir, grid, origin, n, tiles, g, time.perf_counter() - t0, copc=True)


def copc_tile_points(path: str, tile_id: int, grid: TileGrid, origin: Vec) -> NDArray[np.float64]:
    """(n, 3) local points of one tile with its margin, read from a COPC file by an XY bounds query.

    The query box is the tile's core plus ``overlap_m`` (open towards the outside on the grid's outer tiles), padded
    by one coordinate step; the exact membership is then :meth:`TileGrid.assign`'s, so a tile holds the same points
    as when binned from the LAS stream (in the octree's order, not the file's).
    """
    i, j = grid.ij(tile_id)
    t, o = grid.tile_m, grid.overlap_m
    with _open_copc(path) as reader:
        lo, hi = np.asarray(reader.header.mins, np.float64), np.asarray(reader.header.maxs, np.float64)
        pad = 2.0 * np.asarray(reader.header.scales, np.float64)[:2]
        mins = np.array([grid.x0 + i * t - o, grid.y0 + j * t - o]) + origin[:2]
        maxs = np.array([grid.x0 + (i + 1) * t + o, grid.y0 + (j + 1) * t + o]) + origin[:2]
        mins = np.where([i == 0, j == 0], lo[:2], mins) - pad
        maxs = np.where([i == grid.nx - 1, j == grid.ny - 1], hi[:2], maxs) + pad
        try:
            pts = reader.query(bounds=laspy.copc.Bounds(mins=mins, maxs=maxs))
        except Exception as exc:
            raise CloudIOError(f"{path}: COPC query of tile {tile_id} failed ({type(exc).__name__}: {exc})") from exc
    xyz = np.stack([np.asarray(pts.x, np.float64), np.asarray(pts.y, np.float64), np.asarray(pts.z)], axis=1) - origin
    tid, pid = grid.assign(xyz)
    return np.ascontiguousarray(xyz[pid[tid == tile_id]])


def read_tile_points(
    work_dir: str, tile_id: int, grid: TileGrid, copc_path: str | None = None, origin: Vec | None = None
) -> NDArray[np.float64]:
    """(n, 3) local points of a tile with its margin: its binned raw file, or a bounds query of ``copc_path``."""
    if copc_path is not None:
        return copc_tile_points(copc_path, tile_id, grid, np.zeros(3) if origin is None else origin)
    f = tile_raw_path(work_dir, tile_id)
    if not f.is_file():
        return np.zeros((0, 3))
    return np.fromfile(f, dtype=np.float64).reshape(-1, 3)


def open_survey(
    path: str,
    work_dir: str,
    tile_m: float,
    overlap_m: float = DEFAULT_OVERLAP_M,
    chunk_points: int = DEFAULT_CHUNK_POINTS,
    progress: bool = False,
) -> TiledSurvey:
    """A COPC survey's grid (:func:`copc_survey`, tiles read later by bounds queries), else the LAS/LAZ stream
    binned into tile files (:func:`bin_survey`)."""
    if is_copc(path):
        return copc_survey(path, work_dir, tile_m, overlap_m)
    return bin_survey(path, work_dir, tile_m, overlap_m, chunk_points, progress=progress)


# --- stage 1, per tile: subsample and local planes -----------------------------------------------------------


@dataclass
class TileStats:
    """What :func:`analyse_tile` found in one tile (counts of its core points)."""

    tile_id: int
    raw_points: int
    raw_core: int
    analysed: int
    analysed_core: int
    neighbourhood_m: float
    skipped: str = ""


def _analysed_paths(work_dir: str, tile_id: int) -> dict[str, Path]:
    base = Path(work_dir) / f"tile_{tile_id:06d}"
    return {k: Path(f"{base}.{k}.npy") for k in ("xyz", "normal", "eta", "core")}


def analyse_tile(
    work_dir: str,
    tile_id: int,
    grid: TileGrid,
    cfg: DiscontinuityConfig,
    outward: Vec,
    copc_path: str | None = None,
    origin: Vec | None = None,
) -> TileStats:
    """Subsample and local planes of one tile with its margin (the pipeline's own stages); saves the results.

    The tile is read from its binned file, or from ``copc_path`` by a bounds query (:func:`read_tile_points`).
    The normals are signed against the survey's ``outward`` direction unless ``cfg.outward_hint`` is set.  A tile
    too small or degenerate for the local planes (fewer than k + 1 points, a line) is skipped with the reason.
    """
    xyz = read_tile_points(work_dir, tile_id, grid, copc_path, origin)
    raw_core = int(grid.core_mask(xyz, tile_id).sum())
    if raw_core == 0:
        return TileStats(tile_id, len(xyz), 0, 0, 0, math.nan, "no core points")
    tcfg = cfg if cfg.outward_hint is not None else dataclasses.replace(cfg, outward_hint=[float(v) for v in outward])
    try:
        cloud = subsample_stage(PointCloudData(xyz), tcfg)
        lp = local_planes_stage(cloud, tcfg)
    except RockARError as exc:
        return TileStats(tile_id, len(xyz), raw_core, 0, 0, math.nan, str(exc))
    core = grid.core_mask(cloud.xyz, tile_id)
    p = _analysed_paths(work_dir, tile_id)
    np.save(p["xyz"], cloud.xyz)
    np.save(p["normal"], lp.normal)
    np.save(p["eta"], lp.eta)
    np.save(p["core"], core)
    r = neighbourhood_radius(cloud.xyz, cfg.k, cfg.seed) if len(cloud) > cfg.k else math.nan
    return TileStats(tile_id, len(xyz), raw_core, len(cloud), int(core.sum()), r)


def _local(normal: NDArray[np.float32], eta: NDArray[np.float32], eta_max: float) -> LocalPlanes:
    dip, dd = normal_to_dip_dipdir(normal)
    return LocalPlanes(normal, dip.astype(np.float32), dd.astype(np.float32), eta, eta <= eta_max)


# --- stage 2: one global set detection ----------------------------------------------------------------------


@dataclass
class SetSample:
    """The seeded sample of analysed core points the global set detection ran on, at ``rate`` of all of them."""

    cloud: PointCloudData
    local: LocalPlanes
    rate: float


def global_sample(
    work_dir: str, stats: Sequence[TileStats], cfg: DiscontinuityConfig, origin: Vec, sample_points: int
) -> SetSample:
    """Every tile's analysed core points at one common rate ``min(1, sample_points / total)`` (seeded per tile)."""
    total = sum(s.analysed_core for s in stats)
    if total <= cfg.k:
        raise TiledError(f"{total} analysed points in all tiles, need more than k={cfg.k}; is the survey a surface?")
    rate = min(1.0, sample_points / total)
    xs, ns, es = [], [], []
    for s in sorted(stats, key=lambda s: s.tile_id):
        if s.analysed_core == 0:
            continue
        p = _analysed_paths(work_dir, s.tile_id)
        core = np.flatnonzero(np.load(p["core"]))
        if rate < 1:
            core = core[np.random.default_rng([cfg.seed, s.tile_id]).random(len(core)) < rate]
        xs.append(np.load(p["xyz"], mmap_mode="r")[core])
        ns.append(np.load(p["normal"], mmap_mode="r")[core])
        es.append(np.load(p["eta"], mmap_mode="r")[core])
    xyz = np.concatenate(xs)
    cloud = PointCloudData(np.ascontiguousarray(xyz, dtype=np.float64), origin=np.asarray(origin, np.float64))
    return SetSample(cloud, _local(np.concatenate(ns), np.concatenate(es), cfg.eta_max), rate)


# --- stage 3, per tile: planes of the global sets, clipped to the core ---------------------------------------


@dataclass
class PlanePiece:
    """The part of one tile's plane that lies in the tile's core, summarised (slope frame, metres).

    Attributes:
        set_index: candidate set index (global detection's order).
        tile_id: the tile.
        n: points.
        centroid: (3,) mean of the points.
        scatter: (3, 3) sum of the outer products about the centroid.
        normal_sum: (3,) sum of the points' outward local normals (signs the plane normal).
        hull: (H, 3) points at the vertices of the piece's in-plane convex hull.
        uv_box: (umin, umax, vmin, vmax) in the set frame.
        border: (B, 3) seeded sample of the points within ``gap_m`` of an inner tile edge (empty: none).
        gap_m: the contact distance [m] for merging across the border (the set's co-planar merge gap).
        eps_m: the DBSCAN radius [m] of the set in this tile.
    """

    set_index: int
    tile_id: int
    n: int
    centroid: Vec
    scatter: Vec
    normal_sum: Vec
    hull: Vec
    uv_box: tuple[float, float, float, float]
    border: Vec
    gap_m: float
    eps_m: float


@dataclass
class TilePlanes:
    """Stage-3 result of a tile: plane pieces per pass (DSE / own-plane tests) and eps per set."""

    tile_id: int
    passes: list[list[PlanePiece]]
    eps_m: dict[int, float] = field(default_factory=dict)


def _hull_points(q: Vec) -> NDArray[np.int64]:
    """Indices of the in-plane convex hull vertices of centred points ``q`` (M, 3) (all points if degenerate)."""
    _, v = np.linalg.eigh(q.T @ q)
    a, b = q @ v[:, 2], q @ v[:, 1]
    if len(q) >= 3:
        try:
            return np.asarray(ConvexHull(np.c_[a, b]).vertices, dtype=np.int64)
        except QhullError:
            pass
    return np.unique([int(np.argmin(a)), int(np.argmax(a)), int(np.argmin(b)), int(np.argmax(b))]).astype(np.int64)


def _gap_m(cfg: DiscontinuityConfig, eps: float) -> float:
    """Contact distance [m] across a tile border: the pipeline's co-planar merge gap (``merge_gap_*``)."""
    gaps = [cfg.merge_gap_m or 0.0, (cfg.merge_gap_eps or 0.0) * eps if math.isfinite(eps) else 0.0]
    return max(max(gaps), 2.0 * eps if math.isfinite(eps) else 0.0)


def _piece(
    p: Plane,
    xyz: Vec,
    normal: NDArray[np.float32],
    core: NDArray[np.bool_],
    border_d: Vec,
    axis: Vec,
    tile_id: int,
    eps: float,
    cfg: DiscontinuityConfig,
) -> PlanePiece | None:
    idx = p.point_index[core[p.point_index]]
    if len(idx) < cfg.min_cluster_points:
        return None
    pts = xyz[idx]
    c = pts.mean(axis=0)
    q = pts - c
    loc = pts @ set_frame(axis).T
    gap = _gap_m(cfg, eps)
    near = np.flatnonzero(border_d[idx] <= gap)
    if len(near) > BORDER_SAMPLE:
        near = np.sort(np.random.default_rng([cfg.seed, tile_id, len(idx)]).choice(near, BORDER_SAMPLE, replace=False))
    return PlanePiece(
        set_index=p.set_index,
        tile_id=tile_id,
        n=len(idx),
        centroid=c,
        scatter=q.T @ q,
        normal_sum=normal[idx].astype(np.float64).sum(axis=0),
        hull=pts[_hull_points(q)],
        uv_box=(float(loc[:, 0].min()), float(loc[:, 0].max()), float(loc[:, 1].min()), float(loc[:, 1].max())),
        border=pts[near],
        gap_m=gap,
        eps_m=eps,
    )


def plane_passes(cfg: DiscontinuityConfig) -> list[bool]:
    """The ``own_planes`` flag of each clustering pass, as :func:`.pipeline.planes_stage` runs them."""
    validate = cfg.n_sets is None and not cfg.seeds
    refine = bool(_merge_rms_ratio(cfg)) or bool(cfg.experimental.split_rms_ratio)
    return [not validate] + ([True] if validate and refine else [])


def tile_planes(work_dir: str, tile_id: int, grid: TileGrid, det: SetDetection, cfg: DiscontinuityConfig) -> TilePlanes:
    """Assign a tile's points to the global sets (and slope face), cluster each set's planes, clip them to the core."""
    p = _analysed_paths(work_dir, tile_id)
    xyz = np.load(p["xyz"])
    normal = np.load(p["normal"])
    core = np.load(p["core"])
    lp = _local(normal, np.load(p["eta"]), cfg.eta_max)
    cop = np.flatnonzero(lp.coplanar)
    competitors = det.axes if det.slope_face is None else np.vstack([det.axes, det.slope_face[None, :]])
    lab = assign_to_sets(normal[cop], competitors, cfg.cone_deg)
    lab[lab == len(det.axes)] = -1
    labels = np.full(len(xyz), -1, dtype=np.int32)
    labels[cop] = lab
    books = _PlaneBooks(det, labels)
    cloud = PointCloudData(xyz)
    border_d = grid.border_distance(xyz, tile_id)
    out = TilePlanes(tile_id, [])
    for own in plane_passes(cfg):
        pieces = []
        for s in range(len(det.axes)):
            planes, eps = _cluster_set(books, cloud, lp, cfg, s, own_planes=own)
            if np.any(labels == s):
                out.eps_m[s] = eps
            for pl in planes:
                pc = _piece(pl, xyz, normal, core, border_d, det.axes[s], tile_id, eps, cfg)
                if pc is not None:
                    pieces.append(pc)
        out.passes.append(pieces)
    return out


# --- stage 4: merge across borders, validate, statistics -----------------------------------------------------


@dataclass
class TiledPlane(Plane):
    """A structural plane of the tiled stage: ``points`` is its point count; ``point_index`` indexes its six proxy
    points (same centroid and covariance as its points) in the proxy array of the run."""

    n_points: int = 0
    tiles: tuple[int, ...] = ()

    @property
    def points(self) -> int:
        return self.n_points


def _touch(a: PlanePiece, b: PlanePiece) -> bool:
    if not len(a.border) or not len(b.border):
        return False
    d, _ = cKDTree(a.border).query(b.border, k=1, distance_upper_bound=max(a.gap_m, b.gap_m))
    return bool(np.isfinite(d).any())


def merge_pieces(pieces: Sequence[PlanePiece], grid: TileGrid, cfg: DiscontinuityConfig) -> list[list[int]]:
    """Groups (indices into ``pieces``) of the pieces that are one plane cut by tile borders.

    Two pieces of one set in neighbouring tiles join when they are one surface by the scanline's co-planarity
    test (:func:`.planes.same_surface`, ``spacing_coplanar_m`` / ``spacing_coplanar_deg``) and touch: their points
    near the shared border come within the set's co-planar merge gap.  Pieces of one tile never join here (the
    tile's own clustering separated them).
    """
    by_key: dict[tuple[int, int], list[int]] = {}
    for k, pc in enumerate(pieces):
        if len(pc.border):
            by_key.setdefault((pc.set_index, pc.tile_id), []).append(k)
    pairs: list[tuple[int, int]] = []
    for (s, t), members in by_key.items():
        i, j = grid.ij(t)
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                ni, nj = i + di, j + dj
                if (di, dj) == (0, 0) or not (0 <= ni < grid.nx and 0 <= nj < grid.ny):
                    continue
                u = grid.tile_id(ni, nj)
                if u < t:
                    continue  # each tile pair once
                for a in members:
                    for b in by_key.get((s, u), []):
                        pa, pb = pieces[a], pieces[b]
                        c = np.vstack([pa.centroid, pb.centroid])
                        n = np.vstack([_unit_normal(pa), _unit_normal(pb)])
                        if same_surface(c, n, cfg.spacing_coplanar_m, cfg.spacing_coplanar_deg)[0, 1] and _touch(
                            pa, pb
                        ):
                            pairs.append((a, b))
    m = len(pieces)
    if not pairs:
        return [[k] for k in range(m)]
    e = np.asarray(pairs, dtype=np.int64)
    graph = coo_matrix((np.ones(len(e), np.int8), (e[:, 0], e[:, 1])), shape=(m, m))
    _, comp = connected_components(graph, directed=False)
    groups: dict[int, list[int]] = {}
    for k, cidx in enumerate(comp):
        groups.setdefault(int(cidx), []).append(k)
    return list(groups.values())


def _unit_normal(pc: PlanePiece) -> Vec:
    return np.asarray(np.linalg.eigh(pc.scatter)[1][:, 0], dtype=np.float64)


def merged_plane(group: Sequence[PlanePiece], axis: Vec, proxy_start: int) -> tuple[TiledPlane, Vec]:
    """One plane from its pieces (moments pooled exactly; hull of the pieces' hull vertices) and its 6 proxy points.

    Geometry as :func:`.planes.plane_geometry` / :func:`.planes.make_plane` compute it from the points.
    """
    n = np.array([pc.n for pc in group], dtype=np.float64)
    tot = float(n.sum())
    cs = np.array([pc.centroid for pc in group])
    c = (cs * n[:, None]).sum(axis=0) / tot
    m2 = sum((pc.scatter + pc.n * np.outer(pc.centroid - c, pc.centroid - c) for pc in group), np.zeros((3, 3)))
    cov = m2 / tot
    lam, v = np.linalg.eigh(cov)
    nrm = v[:, 0]
    if float(sum(pc.normal_sum for pc in group) @ nrm) < 0:
        nrm = -nrm
    a, b, area = dip_strike_area(np.vstack([pc.hull for pc in group]) - c, nrm)
    dip, dd = normal_to_dip_dipdir(nrm)
    w = set_frame(axis)[2]
    boxes = np.array([pc.uv_box for pc in group])
    s = np.sqrt(3.0 * np.maximum(lam, 0.0))
    proxy = np.vstack([c + sg * s[i] * v[:, i] for i in range(3) for sg in (1.0, -1.0)])
    plane = TiledPlane(
        set_index=group[0].set_index,
        point_index=np.arange(proxy_start, proxy_start + 6, dtype=np.int64),
        centroid=c,
        normal=nrm,
        dip_deg=float(dip),
        dip_direction_deg=float(dd),
        area_m2=area,
        extent_dip_m=float(np.ptp(a)),
        extent_strike_m=float(np.ptp(b)),
        d_m=float(w @ c),
        sigma_m=float(math.sqrt(max(float(w @ cov @ w), 0.0))),
        uv_box=(float(boxes[:, 0].min()), float(boxes[:, 1].max()), float(boxes[:, 2].min()), float(boxes[:, 3].max())),
        n_points=int(tot),
        tiles=tuple(sorted({pc.tile_id for pc in group})),
    )
    return plane, proxy


@dataclass
class TiledResult:
    """A tiled run: the result (its ``cloud`` / ``local`` are the global set sample) and the tiling figures."""

    result: DiscontinuityResult
    info: dict[str, Any]


def _planes_from_pieces(
    pieces: Sequence[PlanePiece],
    grid: TileGrid,
    cfg: DiscontinuityConfig,
    axes: Vec,
    proxies: list[Vec],
    n_proxy: list[int],
) -> tuple[list[Plane], int]:
    """Merged planes of one pass (their proxies appended to ``proxies``) and how many were cut by a border."""
    groups = merge_pieces(pieces, grid, cfg)
    out: list[Plane] = []
    cut = 0
    for g in groups:
        plane, proxy = merged_plane([pieces[k] for k in g], axes[pieces[g[0]].set_index], n_proxy[0])
        n_proxy[0] += len(proxy)
        proxies.append(proxy)
        out.append(plane)
        cut += len(g) > 1
    return out, cut


def finish_planes(
    sample: SetSample,
    tiles: Sequence[TilePlanes],
    stats: Sequence[TileStats],
    grid: TileGrid,
    cfg: DiscontinuityConfig,
    det_sets: Any,
) -> tuple[PlaneStage, Vec, dict[str, Any]]:
    """Merge the pieces, then the pipeline's set validation, axes from planes, order by share and dominant planes.

    Returns the plane stage, the proxy points and figures (pieces, planes cut by borders).
    """
    books = _PlaneBooks(det_sets.detection, det_sets.set_labels.copy())
    passes = plane_passes(cfg)
    proxies: list[Vec] = []
    n_proxy = [0]
    axes0 = books.det.axes.copy()
    merged: list[list[Plane]] = []
    figures: dict[str, Any] = {"pieces": [], "cut_by_border": []}
    for k in range(len(passes)):
        pieces = [pc for t in tiles for pc in t.passes[k]]
        planes, cut = _planes_from_pieces(pieces, grid, cfg, axes0, proxies, n_proxy)
        merged.append(planes)
        figures["pieces"].append(len(pieces))
        figures["cut_by_border"].append(cut)
    proxy = np.vstack(proxies) if proxies else np.zeros((0, 3))
    eps_by_set: dict[int, list[float]] = {}
    for t in tiles:
        for s, e in t.eps_m.items():
            if math.isfinite(e):
                eps_by_set.setdefault(s, []).append(e)
    books.eps_used = {s: float(np.median(v)) for s, v in eps_by_set.items()}
    books.planes = merged[0]
    validate = cfg.n_sets is None and not cfg.seeds
    rejected = _validate_sets(books, cfg, len(sample.cloud), det_sets.slope_face_mask, proxy) if validate else []
    if len(merged) > 1:
        keep = [int(np.flatnonzero(np.all(axes0 == a, axis=1))[0]) for a in books.det.axes]
        remap = np.full(len(axes0), -1, dtype=np.int64)
        remap[keep] = np.arange(len(keep))
        books.planes = []
        for p in merged[1]:
            if remap[p.set_index] >= 0:
                p.set_index = int(remap[p.set_index])
                books.planes.append(p)
    if cfg.set_axis_from_planes:
        _axes_from_planes(books, cfg)
    held = np.bincount(books.set_labels[books.set_labels >= 0], minlength=len(books.det.axes))
    by_share = [int(k) for k in np.argsort(-held, kind="stable")]
    if by_share != list(range(len(books.det.axes))):
        books.renumber(by_share)
    eps_named = {f"J{k + 1}": v for k, v in sorted(books.eps_used.items())}
    _label_planes(books, len(proxy), cfg)
    stage = PlaneStage(books.set_labels, np.full(len(sample.cloud), -1, np.int32), books.planes, eps_named, rejected)
    return stage, proxy, figures


# --- the whole tiled stage ----------------------------------------------------------------------------------


def _gather(client: distributed.Client, futures: list[Any], desc: str, progress: bool) -> list[Any]:
    results: dict[Any, Any] = {}
    with tqdm(total=len(futures), desc=desc, unit="tile", file=sys.stderr, disable=not progress) as bar:
        for fut in distributed.as_completed(futures):
            results[fut.key] = fut.result()
            bar.update(1)
    return [results[f.key] for f in futures]


def make_client(
    scheduler: str | None = None, workers: int | None = None, memory_limit: str = "auto", processes: bool = True
) -> distributed.Client:
    """A Dask client: the cluster at ``scheduler`` (``tcp://host:port``), else a local cluster of ``workers``
    single-threaded workers (default: all cores), each limited to ``memory_limit``."""
    if workers is not None and workers < 1:
        raise TiledError(f"--workers {workers}: must be >= 1 (or leave it out for all cores)")
    if scheduler:
        try:
            return distributed.Client(scheduler, timeout=30)
        except (OSError, TimeoutError, ValueError) as exc:
            raise TiledError(
                f"--scheduler {scheduler}: cannot connect ({exc}); start `dask scheduler` there or check the address"
            ) from exc
    n = workers or os.cpu_count() or 1
    cluster = distributed.LocalCluster(
        n_workers=n, threads_per_worker=1, memory_limit=memory_limit, processes=processes, dashboard_address=None
    )
    return distributed.Client(cluster)


def close_client(client: distributed.Client, close_cluster: bool = True) -> None:
    """Close ``client`` and, with ``close_cluster``, the local cluster it started (not a remote scheduler's)."""
    cluster = client.cluster if close_cluster else None
    client.close()
    if cluster is not None:
        cluster.close()


def run_tiled(
    path: str,
    cfg: DiscontinuityConfig | None = None,
    *,
    tile_m: float,
    overlap_m: float = DEFAULT_OVERLAP_M,
    client: distributed.Client | None = None,
    work_dir: str | None = None,
    keep_work: bool = False,
    chunk_points: int = DEFAULT_CHUNK_POINTS,
    sample_points: int = DEFAULT_SAMPLE_POINTS,
    progress: bool = True,
) -> TiledResult:
    """The discontinuity stage on a LAS/LAZ survey, streamed and tiled (see the module docstring).

    Args:
        path: LAS/LAZ survey.
        cfg: pipeline parameters (defaults if None); ``experimental.absorb_iterations`` must be 0.
        tile_m: tile size [m] (XY).
        overlap_m: tile margin [m].
        client: Dask client (default: :func:`make_client`, a local cluster on all cores, closed at the end).
        work_dir: where the tiles are spilled (every worker must see it: a shared directory on a remote
            cluster); default a temporary directory, removed at the end unless ``keep_work``.
        chunk_points: points read per chunk.
        sample_points: at most this many analysed points for the global set detection.
        progress: tqdm bars on stderr.
    """
    cfg = cfg or DiscontinuityConfig()
    cfg.validate()
    check_tiling(tile_m, overlap_m)
    if cfg.experimental.absorb_iterations > 0:
        raise ConfigError("experimental.absorb_iterations > 0 is not available in tiled mode; set it to 0")
    if sample_points <= cfg.k:
        raise TiledError(f"sample_points {sample_points}: must exceed k={cfg.k}")
    own_client = client is None
    client = client or make_client()
    tmp = work_dir is None
    wd = tempfile.mkdtemp(prefix="rockar_tiles_") if work_dir is None else work_dir
    timings: dict[str, float] = {}
    try:
        t0 = time.perf_counter()
        survey = open_survey(path, wd, tile_m, overlap_m, chunk_points, progress=progress)
        timings["read_bin"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        ids = sorted(survey.tile_points)
        cfg_f = client.scatter(cfg, broadcast=True, hash=False)
        copc = survey.path if survey.copc else None
        futs = [
            client.submit(analyse_tile, wd, t, survey.grid, cfg_f, survey.outward, copc, survey.origin, pure=False)
            for t in ids
        ]
        stats: list[TileStats] = _gather(client, futs, "local planes", progress)
        for t in ids:
            tile_raw_path(wd, t).unlink(missing_ok=True)
        timings["subsample_local_planes"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        sample = global_sample(wd, stats, cfg, survey.origin, sample_points)
        sets = sets_stage(sample.cloud, sample.local, cfg)
        timings["sets"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        det_f = client.scatter(sets.detection, broadcast=True, hash=False)
        live = [s.tile_id for s in stats if s.analysed_core > 0]
        futs_p = [client.submit(tile_planes, wd, t, survey.grid, det_f, cfg_f, pure=False) for t in live]
        tiles: list[TilePlanes] = _gather(client, futs_p, "planes", progress)
        timings["tile_planes"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        stage, proxy, figures = finish_planes(sample, tiles, stats, survey.grid, cfg, sets)
        r = [s.neighbourhood_m for s in stats if math.isfinite(s.neighbourhood_m)]
        radius = float(np.median(r)) if r and cfg.spacing_strip_width_k > 0 else math.nan
        det = sets.detection
        joint_sets = [
            joint_set_statistics(s, sample.local, det, stage, cfg, sets.face_direction, proxy, radius)
            for s in range(len(det.axes))
        ]
        joint_sets = [dataclasses.replace(js, points=round(js.points / sample.rate)) for js in joint_sets]
        timings["merge_statistics"] = time.perf_counter() - t0
    finally:
        if own_client:
            close_client(client)
        if tmp and not keep_work:
            shutil.rmtree(wd, ignore_errors=True)
    result = DiscontinuityResult(
        cloud=dataclasses.replace(sample.cloud, path=str(path)),
        local=sample.local,
        set_labels=stage.set_labels,
        plane_labels=stage.plane_labels,
        joint_sets=joint_sets,
        planes=stage.planes,
        detection=det,
        config=cfg,
        slope_face_mask=sets.slope_face_mask,
        face_direction=sets.face_direction,
        timings_s=timings,
        eps_m=stage.eps_m,
        rejected_sets=stage.rejected_sets,
    )
    info = {
        "tile_m": tile_m,
        "overlap_m": overlap_m,
        "tiles": sum(1 for s in stats if s.raw_points > 0),
        "tiles_skipped": {s.tile_id: s.skipped for s in stats if s.skipped and s.raw_points > 0},
        "grid": [survey.grid.nx, survey.grid.ny],
        "points": survey.points,
        "analysed_points": sum(s.analysed_core for s in stats),
        "set_sample_points": len(sample.cloud),
        "set_sample_rate": sample.rate,
        "plane_pieces": figures["pieces"][-1] if figures["pieces"] else 0,
        "planes_cut_by_border": figures["cut_by_border"][-1] if figures["cut_by_border"] else 0,
        "work_dir": wd if (keep_work or not tmp) else None,
        "read": "copc bounds queries" if survey.copc else "las stream binned",
    }
    return TiledResult(result, info)


def write_tiled_outputs(res: TiledResult, out_dir: str | Path) -> dict[str, Path]:
    """``joint_sets.json`` (``n_points`` = analysed points of the survey, ``tiled`` = the tiling figures),
    ``joint_sets.csv`` and ``planes.csv`` through the untiled writers."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    data = result_to_dict(res.result)
    data["n_points"] = res.info["analysed_points"]
    data["tiled"] = {k: v for k, v in res.info.items() if k != "work_dir"}
    data["tiled"]["tiles_skipped"] = {str(k): v for k, v in res.info["tiles_skipped"].items()}
    paths = {"joint_sets": out / "joint_sets.json"}
    paths["joint_sets"].write_text(json.dumps(data, indent=1, allow_nan=False) + "\n")
    paths["sets_csv"] = write_sets_csv(out / "joint_sets.csv", data["joint_sets"])
    paths["planes_csv"] = write_planes_csv(out / "planes.csv", data["planes"], res.result.origin)
    return paths
