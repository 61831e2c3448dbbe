"""The tiled mode of ``rockar prepare susceptibility`` (issue 28 §3): the kinematic stage per tile on Dask.

A LAS/LAZ survey is read in tiles with an overlap, as the tiled discontinuity stage reads it
(:func:`rock_susceptibility.discontinuities.tiled.open_survey`: the LAS stream binned into tile files, or bounds
queries of a COPC file's spatial index).  Per tile, a Dask task runs the untiled stage's own steps on the tile *with
its margin* (outward normals by :func:`~rockar_tools.susceptibility_steps.estimate_normals`, point areas, the
kinematic tests and index, the set assignment) and keeps the tile's *core* points only: a point in an overlap
belongs to exactly one tile.  The driver then writes the untiled stage's outputs, merged tile by tile (points in
the order of the tiles, and in each tile in the order they were read), with memory bounded by one tile:

- the layer clouds (``orientation.ply``, ``planar.ply``, ``wedge.ply``, ``toppling.ply``, ``joint_sets.ply``) and
  ``susceptibility_survey.ply`` through :func:`~rock_susceptibility.cloud_io.write_ply`, piece by piece under one
  header; ``susceptibility.laz`` through laspy's chunked writer with the header
  :func:`~rock_susceptibility.geo_export.write_las` builds;
- ``susceptibility.json``: the counts and areas of the tiles add up; the index quantiles are exact (a histogram of
  the tiles' indexes finds the bins of the ranks, a second look reads the values in those bins);
- the figures, from a seeded sample of every tile's points at one common rate.

Known differences from the untiled stage (docs/corridor.md): the normals near a tile border can differ (the coarse
surface that signs them and the facet regions of ``segment_normals`` are the tile's own), the survey's colours and
the discontinuity stage's plane ids are not carried into the exports (the tiled discontinuity stage writes no
segmented cloud), and the cloud's own normals cannot be used (``use_file_normals``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import distributed
import laspy
import numpy as np
from laspy.vlrs.vlrlist import VLRList
from numpy.typing import NDArray
from tqdm import tqdm

from rock_geometry.colors import set_colors
from rock_geometry.errors import ConfigError, RockARError
from rock_susceptibility.cloud_io import subsample_indices, write_ply
from rock_susceptibility.discontinuities.tiled import (
    DEFAULT_CHUNK_POINTS,
    DEFAULT_OVERLAP_M,
    TiledSurvey,
    TileGrid,
    check_tiling,
    close_client,
    make_client,
    open_survey,
    read_tile_points,
    tile_raw_path,
)
from rock_susceptibility.geo_export import survey_xyz, write_las, write_survey_ply
from rock_susceptibility.kin_outputs import (
    GREEN,
    LAYER_FILES,
    RED,
    SUMMARY_FILE,
    MechanismTotals,
    assign_sets,
    colormap_rgb,
    load_joint_set_list,
    point_areas,
    save_map_figure,
    stats_from_totals,
    view_axes,
)
from rock_susceptibility.kinematics import MECHANISMS, JointSet, SetGeometry, set_geometry
from rock_susceptibility.susceptibility import analyse
from rockar_tools.cli_discontinuities_tiled import wants_tiled
from rockar_tools.susceptibility_steps import estimate_normals, params_from_config, summary_dict

HIST_BINS = 1 << 16
"""Bins of the index histogram over [0, 1] that locates the exact quantiles."""
FIGURE_POINTS = 1_000_000
"""At most this many points (all tiles together, one common rate) are drawn in the figures."""
UNITS = {"dip": "deg", "dip_direction": "deg", "set_id": "0 = J1, -1 none", "plane_id": "0 = P1, -1 none"}
UNITS |= {f"susceptibility_{m}": f"{m} index 0..1 (0 infeasible)" for m in MECHANISMS}


@dataclass
class KinTile:
    """What one tile's task found (its core points only); the per-point results are in its ``.npz`` file.

    Attributes:
        tile_id: the tile.
        raw_points: points read, core and margin.
        points: core points analysed (0 when skipped).
        skipped: why the tile was skipped ("" when it was not).
        total_area_m2, overhang_area_m2: area the core points stand for, all / overhanging [m²].
        n_overhang, n_assigned: core points overhanging / assigned to a joint set.
        lo, hi: (3,) bounds of the core points, local [m].
        mech: per mechanism: counts, areas, dominant counts, feasible area and count (:class:`MechanismTotals`
            without the index statistics).
        index_sum, index_max: per mechanism, over the feasible points.
        index_hist: per mechanism, (HIST_BINS,) counts of the feasible points' index.
        cpu_s: CPU time of the worker process while it ran the tile [s] (all its threads: with thread workers
            sharing a process, theirs too).
    """

    tile_id: int
    raw_points: int
    points: int = 0
    skipped: str = ""
    total_area_m2: float = 0.0
    overhang_area_m2: float = 0.0
    n_overhang: int = 0
    n_assigned: int = 0
    lo: NDArray[np.float64] = field(default_factory=lambda: np.full(3, np.inf))
    hi: NDArray[np.float64] = field(default_factory=lambda: np.full(3, -np.inf))
    mech: dict[str, MechanismTotals] = field(default_factory=dict)
    index_sum: dict[str, float] = field(default_factory=dict)
    index_max: dict[str, float] = field(default_factory=dict)
    index_hist: dict[str, NDArray[np.int64]] = field(default_factory=dict)
    cpu_s: float = 0.0


def kin_tile_path(work_dir: str, tile_id: int) -> Path:
    """The ``.npz`` of one tile's per-point kinematic results (core points)."""
    return Path(work_dir) / f"kin_{tile_id:06d}.npz"


def _bins(index: NDArray[np.float64]) -> NDArray[np.int64]:
    return np.minimum((np.clip(index, 0.0, 1.0) * HIST_BINS).astype(np.int64), HIST_BINS - 1)


def kin_tile(
    work_dir: str,
    tile_id: int,
    grid: TileGrid,
    cfg: dict[str, Any],
    sets: list[JointSet],
    outward: NDArray[np.float64],
    copc_path: str | None = None,
    origin: NDArray[np.float64] | None = None,
    subsample_m: float | None = None,
) -> KinTile:
    """The untiled stage's steps on one tile with its margin; saves its core points' results, returns the totals.

    Normals signed against the survey's ``outward`` direction (the coarse surface is the tile's own); a tile whose
    normals cannot be estimated (too few points, a line) is skipped with the reason.  ``subsample_m``: first keep
    points at least that far apart [m] (the discontinuity stage's min-distance subsample; None: every point).
    """
    cpu0 = time.process_time()
    xyz = read_tile_points(work_dir, tile_id, grid, copc_path, origin)
    out = KinTile(tile_id, len(xyz))
    if subsample_m and len(xyz):
        xyz = xyz[np.sort(subsample_indices(xyz, subsample_m, "min_distance"))]
    core = grid.core_mask(xyz, tile_id) if len(xyz) else np.zeros(0, bool)
    if not core.any():
        out.skipped = "no core points"
        return _timed(out, cpu0)
    kp, sp = params_from_config(cfg)
    geom = set_geometry(sets, kp)
    try:
        normals = estimate_normals(xyz, cfg["normals"], np.asarray(outward, np.float64), lambda _s: None)
    except RockARError as exc:
        out.skipped = str(exc)
        return _timed(out, cpu0)
    normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    area = point_areas(xyz, k=int(cfg["area_k"]))[core]
    p, n = xyz[core], normals[core]
    del xyz, normals
    res = analyse(n, geom, kp, sp, point_area_m2=area, chunk=int(cfg["chunk"]), progress=False)
    set_id = assign_sets(n, geom, float(cfg["set_cone_deg"]))
    arrays: dict[str, NDArray[Any]] = {
        "xyz": p,
        "normal": n.astype(np.float32),
        "dip": res.slope_dip.astype(np.float32),
        "dipdir": res.slope_dipdir.astype(np.float32),
        "overhang": res.overhang,
        "set_id": set_id,
    }
    out.points, out.lo, out.hi = len(p), p.min(axis=0), p.max(axis=0)
    out.total_area_m2, out.overhang_area_m2 = res.total_area_m2, res.overhang_area_m2
    out.n_overhang, out.n_assigned = int(np.count_nonzero(res.overhang)), int(np.count_nonzero(set_id >= 0))
    for m in MECHANISMS:
        r = res.mechanisms[m]
        sel = r.feasible
        idx = r.index[sel]
        arrays |= {f"{m}_feasible": sel, f"{m}_index": idx, f"{m}_dominant": r.dominant[sel], f"{m}_bits": r.bits[sel]}
        dom = r.dominant[sel]
        out.mech[m] = MechanismTotals(
            count=r.count,
            area_m2=r.area_m2,
            n_dominant=np.bincount(dom[dom >= 0], minlength=len(r.combo_ids)).astype(np.int64),
            feasible_area_m2=r.feasible_area_m2,
            n_feasible=int(sel.sum()),
            index_mean=None,
            index_p50=None,
            index_p90=None,
            index_max=None,
        )
        out.index_sum[m] = float(idx.sum())
        out.index_max[m] = float(idx.max()) if idx.size else -math.inf
        out.index_hist[m] = np.bincount(_bins(idx), minlength=HIST_BINS).astype(np.int64)
    np.savez(kin_tile_path(work_dir, tile_id), **cast(dict[str, Any], arrays))  # numpy stubs type **kwds as bool
    return _timed(out, cpu0)


def _timed(out: KinTile, cpu0: float) -> KinTile:
    out.cpu_s = time.process_time() - cpu0
    return out


# --- merging the tiles --------------------------------------------------------------------------------------


def _quantile_ranks(n: int, q: float) -> tuple[int, int, float]:
    """The two ranks (0-based) and the weight numpy's linear percentile interpolates between."""
    pos = q / 100.0 * (n - 1)
    lo = math.floor(pos)
    return lo, min(lo + 1, n - 1), pos - lo


class _Quantiles:
    """Exact percentiles (numpy's linear method) of values held tile by tile: the histogram of every tile locates
    the bins of the ranks; :meth:`add` keeps the values of those bins; :meth:`value` reads the ranks."""

    def __init__(self, hist: NDArray[np.int64], qs: tuple[float, ...]) -> None:
        self.n = int(hist.sum())
        self.cum = np.cumsum(hist)
        self.ranks = {q: _quantile_ranks(self.n, q) for q in qs} if self.n else {}
        self.want = sorted(
            {int(np.searchsorted(self.cum, r, side="right")) for q in qs for r in self.ranks.get(q, ())[:2]}
        )
        self.kept: dict[int, list[NDArray[np.float64]]] = {b: [] for b in self.want}

    def add(self, index: NDArray[np.float64]) -> None:
        if not self.want:
            return
        b = _bins(index)
        for w in self.want:
            self.kept[w].append(index[b == w])

    def value(self, q: float) -> float | None:
        if not self.n:
            return None
        lo, hi, t = self.ranks[q]
        vals = []
        for r in (lo, hi):
            b = int(np.searchsorted(self.cum, r, side="right"))
            start = int(self.cum[b - 1]) if b > 0 else 0
            vals.append(float(np.sort(np.concatenate(self.kept[b]))[r - start]))
        return float(np.percentile(np.array(vals), 100.0 * t))


class _PlyPieces:
    """One binary PLY written piece by piece through :func:`write_ply`: the header of the first piece with the
    final vertex count, then every piece's records."""

    def __init__(self, path: Path, n_total: int, scratch: Path) -> None:
        self.path, self.n_total, self.scratch = path, n_total, scratch
        self.f = open(path, "wb")  # noqa: SIM115 (closed by close())
        self.header = False
        self.written = 0

    def add(self, n: int, write: Callable[..., Any], *args: Any, **kwargs: Any) -> None:
        """Append ``n`` points: ``write(tmp_path, *args, **kwargs)`` writes them as one PLY (its records are kept)."""
        tmp = self.scratch / f"piece_{self.path.name}"
        write(tmp, *args, **kwargs)
        data = tmp.read_bytes()
        tmp.unlink()
        k = data.index(b"end_header\n") + len(b"end_header\n")
        if not self.header:
            head = data[:k].replace(f"element vertex {n}\n".encode(), f"element vertex {self.n_total}\n".encode(), 1)
            self.f.write(head)
            self.header = True
        self.f.write(memoryview(data)[k:])
        self.written += n

    def close(self) -> None:
        self.f.close()
        if self.written != self.n_total:
            raise RockARError(f"{self.path}: wrote {self.written} points, the header says {self.n_total}")


class _LasStream:
    """``susceptibility.laz`` written chunk by chunk with the header :func:`write_las` builds for these fields."""

    def __init__(
        self,
        path: Path,
        origin: NDArray[np.float64],
        fields: dict[str, NDArray[Any]],
        source: str | None,
        scratch: Path,
        lo: NDArray[np.float64],
        hi: NDArray[np.float64],
    ) -> None:
        empty = scratch / "empty_header.las"
        if source is not None and _has_evlrs(source):
            source = _without_copc_records(source, scratch)
        write_las(
            empty,
            np.zeros((0, 3)),
            origin,
            rgb=np.zeros((0, 3), np.uint8),
            fields={k: v[:0] for k, v in fields.items()},
            source=source,
            descriptions=UNITS,
        )
        with laspy.open(str(empty)) as r:
            self.header = r.header
        empty.unlink()
        span = (survey_xyz(np.vstack([lo, hi]), origin) - self.header.offsets) / self.header.scales
        if np.any(np.abs(span) >= 2**31 - 1):
            raise ConfigError(
                f"{path}: the survey's extent does not fit the LAS header's scales / offsets "
                f"({self.header.scales.tolist()} / {self.header.offsets.tolist()}); split the survey"
            )
        self.origin = origin
        self.w = laspy.open(str(path), mode="w", header=self.header, laz_backend=laspy.LazBackend.Lazrs)

    def add(self, xyz: NDArray[np.float64], rgb: NDArray[np.uint8], fields: dict[str, NDArray[Any]]) -> None:
        rec = laspy.ScaleAwarePointRecord.zeros(len(xyz), header=self.header)
        p = survey_xyz(xyz, self.origin)
        rec.x, rec.y, rec.z = p[:, 0], p[:, 1], p[:, 2]
        c16 = rgb.astype(np.uint16) * 257
        rec.red, rec.green, rec.blue = c16[:, 0], c16[:, 1], c16[:, 2]
        for name, a in fields.items():
            rec[name] = a
        self.w.write_points(rec)

    def close(self) -> None:
        self.w.close()


def _has_evlrs(source: str) -> bool:
    with laspy.open(source) as r:
        return bool(r.header.evlrs)


def _without_copc_records(source: str, scratch: Path) -> str:
    """An empty LAS with the (E)VLRs of ``source`` as VLRs, except COPC's own (its octree index, which does not
    describe the export): :func:`write_las` then carries the CRS over (it cannot copy EVLRs with laspy 2.7)."""
    with laspy.open(source) as r:
        header = r.header
    keep = laspy.LasHeader(version=header.version, point_format=header.point_format)
    keep.scales, keep.offsets = header.scales, header.offsets
    keep.vlrs = VLRList(v for v in [*header.vlrs, *(header.evlrs or [])] if v.user_id != "copc")
    keep.global_encoding.wkt = header.global_encoding.wkt
    keep.system_identifier = header.system_identifier
    out = scratch / "copc_source_header.las"
    laspy.LasData(keep).write(str(out))
    return str(out)


def _tile_arrays(work_dir: str, tiles: list[KinTile]) -> Iterator[tuple[KinTile, dict[str, NDArray[Any]]]]:
    for t in tiles:
        with np.load(kin_tile_path(work_dir, t.tile_id)) as z:
            arrays = {k: z[k] for k in z.files}
        yield t, arrays


def _export_fields(a: dict[str, NDArray[Any]]) -> dict[str, NDArray[Any]]:
    n = len(a["xyz"])
    fields: dict[str, NDArray[Any]] = {
        "set_id": a["set_id"].astype(np.int32),
        "plane_id": np.full(n, -1, np.int32),
        "dip": a["dip"],
        "dip_direction": a["dipdir"],
        "overhang": a["overhang"].astype(np.uint8),
    }
    for m in MECHANISMS:
        s = np.zeros(n, np.float32)
        s[a[f"{m}_feasible"]] = a[f"{m}_index"].astype(np.float32)
        fields[f"susceptibility_{m}"] = s
    return fields


@dataclass
class _FigureSample:
    xyz: list[NDArray[np.float64]] = field(default_factory=list)
    normal: list[NDArray[np.float32]] = field(default_factory=list)
    overhang: list[NDArray[np.bool_]] = field(default_factory=list)
    set_id: list[NDArray[np.int32]] = field(default_factory=list)
    index: dict[str, list[NDArray[np.float64]]] = field(default_factory=lambda: {m: [] for m in MECHANISMS})


def write_merged(
    work_dir: str,
    tiles: list[KinTile],
    out: Path,
    geom: SetGeometry,
    origin: NDArray[np.float64],
    source_cloud: str | None,
    figures: bool,
    seed: int = 0,
    progress: bool = False,
) -> tuple[dict[str, str], dict[str, str], dict[str, MechanismTotals]]:
    """The untiled stage's layer clouds, exports and figures from the tiles' results; returns the files, the
    figures and the per-mechanism totals (with exact index statistics)."""
    live = [t for t in tiles if t.points > 0]
    n_total = sum(t.points for t in live)
    scratch = Path(tempfile.mkdtemp(prefix="rockar_kin_", dir="/dev/shm" if Path("/dev/shm").is_dir() else None))
    n_sets = len(geom.sets)
    colors = set_colors(n_sets)
    qs = {
        m: _Quantiles(sum((t.index_hist[m] for t in live), np.zeros(HIST_BINS, np.int64)), (50.0, 90.0))
        for m in MECHANISMS
    }
    n_feas = {m: sum(t.mech[m].n_feasible for t in live) for m in MECHANISMS}
    rate = min(1.0, FIGURE_POINTS / max(n_total, 1))
    fig = _FigureSample()
    try:
        plys = {"orientation": _PlyPieces(out / LAYER_FILES["orientation"], n_total, scratch)}
        plys |= {m: _PlyPieces(out / LAYER_FILES[m], n_feas[m], scratch) for m in MECHANISMS}
        plys["joint_sets"] = _PlyPieces(out / LAYER_FILES["joint_sets"], sum(t.n_assigned for t in live), scratch)
        plys["export_ply"] = _PlyPieces(out / "susceptibility_survey.ply", n_total, scratch)
        las: _LasStream | None = None
        bar = tqdm(total=len(live), desc="write", unit="tile", file=sys.stderr, disable=not progress)
        for t, a in _tile_arrays(work_dir, live):
            xyz, oh = a["xyz"], a["overhang"]
            orient_rgb = np.where(oh[:, None], np.array(RED, np.uint8), np.array(GREEN, np.uint8)).astype(np.uint8)
            orient_fields = {"dip_deg": a["dip"], "dip_direction_deg": a["dipdir"], "overhang": oh.astype(np.uint8)}
            plys["orientation"].add(
                len(xyz), write_ply, xyz, rgb=orient_rgb, normals=a["normal"], fields=orient_fields, origin=origin
            )
            for m in MECHANISMS:
                sel, idx = a[f"{m}_feasible"], a[f"{m}_index"]
                qs[m].add(idx)
                fields: dict[str, NDArray[Any]] = {
                    "susceptibility": idx.astype(np.float32),
                    "dominant": a[f"{m}_dominant"].astype(np.int32),
                }
                if len(geom.pairs if m == "wedge" else geom.sets) <= 32:
                    fields["combo_mask"] = a[f"{m}_bits"].astype(np.uint32)
                plys[m].add(int(sel.sum()), write_ply, xyz[sel], rgb=colormap_rgb(idx), fields=fields, origin=origin)
            sid = a["set_id"]
            asg = sid >= 0
            set_fields = {"set_id": sid[asg].astype(np.int32)}
            plys["joint_sets"].add(
                int(asg.sum()), write_ply, xyz[asg], rgb=colors[sid[asg]], fields=set_fields, origin=origin
            )
            ex = _export_fields(a)
            plys["export_ply"].add(len(xyz), write_survey_ply, xyz, origin, rgb=orient_rgb, fields=ex)
            if las is None:
                lo = np.min([u.lo for u in live], axis=0)
                hi = np.max([u.hi for u in live], axis=0)
                las = _LasStream(out / "susceptibility.laz", origin, ex, source_cloud, scratch, lo, hi)
            las.add(xyz, orient_rgb, ex)
            if figures:
                pick = np.flatnonzero(np.random.default_rng([seed, t.tile_id]).random(len(xyz)) < rate)
                fig.xyz.append(xyz[pick])
                fig.normal.append(a["normal"][pick])
                fig.overhang.append(oh[pick])
                fig.set_id.append(sid[pick])
                for m in MECHANISMS:
                    full = np.full(len(xyz), np.nan)
                    full[a[f"{m}_feasible"]] = a[f"{m}_index"]
                    fig.index[m].append(full[pick])
            bar.update(1)
        bar.close()
        for p in plys.values():
            p.close()
        if las is not None:
            las.close()
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    totals = {}
    for m in MECHANISMS:
        per = [t.mech[m] for t in live]
        k = len(geom.pairs if m == "wedge" else geom.sets)
        nf = n_feas[m]
        totals[m] = MechanismTotals(
            count=np.sum([p.count for p in per], axis=0) if per else np.zeros(k, np.int64),
            area_m2=np.sum([p.area_m2 for p in per], axis=0) if per else np.zeros(k),
            n_dominant=np.sum([p.n_dominant for p in per], axis=0) if per else np.zeros(k, np.int64),
            feasible_area_m2=float(sum(p.feasible_area_m2 for p in per)),
            n_feasible=nf,
            index_mean=sum(t.index_sum[m] for t in live) / nf if nf else None,
            index_p50=qs[m].value(50.0),
            index_p90=qs[m].value(90.0),
            index_max=max(t.index_max[m] for t in live) if nf else None,
        )
    files = {**{k: LAYER_FILES[k] for k in ("orientation", *MECHANISMS, "joint_sets")}}
    files |= {"export_laz": "susceptibility.laz", "export_ply": "susceptibility_survey.ply"}
    figs = _figures(out, fig, geom, totals, live) if figures and live else {}
    return files, figs, totals


def _figures(
    out: Path, fig: _FigureSample, geom: SetGeometry, totals: dict[str, MechanismTotals], live: list[KinTile]
) -> dict[str, str]:
    """The untiled stage's figures, drawn from the tiles' figure sample."""
    xyz = np.concatenate(fig.xyz)
    normals = np.concatenate(fig.normal).astype(np.float64)
    oh = np.concatenate(fig.overhang)
    sid = np.concatenate(fig.set_id)
    axes = view_axes(normals)
    total_area = sum(t.total_area_m2 for t in live)
    figures: dict[str, str] = {}
    for m in MECHANISMS:
        idx = np.concatenate(fig.index[m])
        feas = np.isfinite(idx)
        share = 100.0 * totals[m].feasible_area_m2 / max(total_area, 1e-12)
        f = f"figures/{m}.png"
        title = f"{m} susceptibility ({share:.1f} % of the cliff area feasible)"
        save_map_figure(out / f, xyz, axes, title, xyz=xyz[feas], values=idx[feas])
        figures[m] = f
    asg = sid >= 0
    colors = set_colors(len(geom.sets))
    save_map_figure(
        out / "figures/joint_sets.png",
        xyz,
        axes,
        "joint sets",
        xyz=xyz[asg],
        rgb=colors[sid[asg]],
        labels=[s.id for s in geom.sets],
    )
    figures["joint_sets"] = "figures/joint_sets.png"
    orient_rgb = np.where(oh[:, None], np.array(RED, np.uint8), np.array(GREEN, np.uint8)).astype(np.uint8)
    n_oh = sum(t.n_overhang for t in live) / max(sum(t.points for t in live), 1)
    save_map_figure(
        out / "figures/orientation.png",
        xyz,
        axes,
        f"normal (green) and overhanging (red) slope, {100 * n_oh:.1f} % overhang",
        xyz=xyz,
        rgb=orient_rgb,
    )
    figures["orientation"] = "figures/orientation.png"
    return figures


# --- the whole tiled stage ----------------------------------------------------------------------------------


def _gather(client: distributed.Client, futures: list[Any], progress: bool) -> list[Any]:
    results: dict[Any, Any] = {}
    with tqdm(total=len(futures), desc="kinematics", unit="tile", file=sys.stderr, disable=not progress) as bar:
        for fut in distributed.as_completed(futures):
            results[fut.key] = fut.result()
            bar.update(1)
    return [results[f.key] for f in futures]


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file's bytes, read 1 MiB at a time."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def run_tiled_susceptibility(
    cloud_path: str | Path,
    joint_sets_path: str | Path,
    out_dir: str | Path,
    cfg: dict[str, Any],
    *,
    tile_m: float,
    overlap_m: float = DEFAULT_OVERLAP_M,
    client: distributed.Client | None = None,
    work_dir: str | None = None,
    chunk_points: int = DEFAULT_CHUNK_POINTS,
    subsample_m: float | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """The susceptibility stage on a LAS/LAZ (or COPC) survey, per tile on Dask; writes the untiled stage's
    prepared directory and returns its summary (with a ``tiled`` block).

    Args:
        cloud_path: LAS/LAZ survey (``*.copc.laz``: tiles read by bounds queries).
        joint_sets_path: ``joint_sets.json`` of the (tiled or untiled) discontinuity stage, or a YAML list.
        out_dir: the prepared directory.
        cfg: the stage's config (:func:`~rockar_tools.cli_susceptibility.load_config`).
        tile_m, overlap_m: tile size and margin [m].
        client: Dask client (default: a local cluster on all cores, closed at the end).
        work_dir: where tiles and per-tile results are spilled (shared by every worker); default a temporary
            directory, removed at the end.
        chunk_points: points read per LAS chunk.
        subsample_m: analyse only points at least this far apart [m] (min-distance subsample per tile; default
            None: every point, as the untiled stage).
        progress: tqdm bars on stderr.
    """
    t_start = time.perf_counter()
    check_tiling(tile_m, overlap_m)
    if subsample_m is not None and not (math.isfinite(subsample_m) and subsample_m > 0):
        raise ConfigError(f"--subsample-m {subsample_m!r}: must be a finite distance > 0 [m] (or leave it out)")
    params_from_config(cfg)  # validate before the slow reading
    if cfg["normals"].get("use_file_normals"):
        raise ConfigError("use_file_normals is not available in tiled mode (the tiles carry points only); unset it")
    sets, info = load_joint_set_list(joint_sets_path, cfg.get("sets"))
    kp, _ = params_from_config(cfg)
    geom = set_geometry(sets, kp)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    own_client = client is None
    client = client or make_client()
    tmp = work_dir is None
    wd = tempfile.mkdtemp(prefix="rockar_kin_tiles_") if work_dir is None else work_dir
    timings: dict[str, float] = {}
    ids: list[int] = []
    try:
        t0 = time.perf_counter()
        survey: TiledSurvey = open_survey(str(cloud_path), wd, tile_m, overlap_m, chunk_points, progress=progress)
        timings["read_bin"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        ids.extend(sorted(survey.tile_points))
        # one future for the whole config: scattering the dict itself would make each of its keys a cluster-wide
        # data key ("sets", "normals", ...), which a second run on the same client re-uses and the first run's
        # release then drops under it ("lost dependencies")
        (cfg_f,) = client.scatter([cfg], broadcast=True, hash=False)
        copc = survey.path if survey.copc else None
        futs = [
            client.submit(
                kin_tile, wd, t, survey.grid, cfg_f, sets, survey.outward, copc, survey.origin, subsample_m, pure=False
            )
            for t in ids
        ]
        tiles: list[KinTile] = _gather(client, futs, progress)
        for t in ids:
            tile_raw_path(wd, t).unlink(missing_ok=True)
        timings["tiles"] = time.perf_counter() - t0
        if not any(t.points for t in tiles):
            reasons = sorted({t.skipped for t in tiles if t.raw_points})
            raise RockARError(f"{cloud_path}: no tile could be analysed ({'; '.join(reasons[:3])})")
        t0 = time.perf_counter()
        files, figures, totals = write_merged(
            wd, tiles, out, geom, survey.origin, str(cloud_path), bool(cfg["figures"]), progress=progress
        )
        timings["merge_write"] = time.perf_counter() - t0
    finally:
        if own_client:
            close_client(client)
        if tmp:
            shutil.rmtree(wd, ignore_errors=True)
        else:
            for t in ids:
                kin_tile_path(wd, t).unlink(missing_ok=True)
    live = [t for t in tiles if t.points > 0]
    npts = sum(t.points for t in live)
    stats = stats_from_totals(
        npts,
        float(sum(t.total_area_m2 for t in live)),
        float(sum(t.overhang_area_m2 for t in live)),
        sum(t.n_overhang for t in live),
        totals,
        geom,
    )
    stats["n_joint_set_points"] = sum(t.n_assigned for t in live)
    source = {
        "cloud": str(cloud_path),
        "cloud_sha256": file_sha256(cloud_path),
        "joint_sets": str(joint_sets_path),
        "joint_sets_defaulted": info["defaulted"],
    }
    summary = summary_dict(survey.origin, source, sets, geom, cfg, files, figures, stats)
    summary["tiled"] = {
        "tile_m": tile_m,
        "overlap_m": overlap_m,
        "grid": [survey.grid.nx, survey.grid.ny],
        "tiles": sum(1 for t in tiles if t.raw_points > 0),
        "tiles_skipped": {str(t.tile_id): t.skipped for t in tiles if t.skipped and t.raw_points > 0},
        "points": survey.points,
        "subsample_m": subsample_m,
        "analysed_points": npts,
        "read": "copc bounds queries" if survey.copc else "las stream binned",
        "timings_s": {k: round(v, 3) for k, v in timings.items()},
        "tile_cpu_s": round(sum(t.cpu_s for t in tiles), 3),
    }
    summary["seconds"] = round(time.perf_counter() - t_start, 3)
    (out / SUMMARY_FILE).write_text(json.dumps(summary, indent=2) + "\n")
    return summary


# --- CLI ----------------------------------------------------------------------------------------------------


def tiling_of(joint_sets_path: str | Path) -> dict[str, Any] | None:
    """The ``tiled`` block (tile size, overlap) of a tiled discontinuity stage's ``joint_sets.json``, else None."""
    p = Path(joint_sets_path)
    if p.suffix.lower() != ".json" or not p.is_file():
        return None
    try:
        data = json.loads(p.read_text())
    except json.JSONDecodeError:
        return None
    block = data.get("tiled") if isinstance(data, dict) else None
    return block if isinstance(block, dict) and "tile_m" in block else None


def tiled_options(args: argparse.Namespace) -> tuple[float, float] | None:
    """(tile_m, overlap_m) when the tiled mode applies: ``--tile-m``, or a tiled ``--joint-sets`` file (its tile size
    and overlap; ``--overlap-m`` overrides).  Tiled-only options without either are an error naming them."""
    block = tiling_of(args.joint_sets)
    if args.subsample_m is not None and args.tile_m is None and block is None:
        raise ConfigError("--subsample-m only applies to the tiled mode; add --tile-m SIZE (e.g. --tile-m 25)")
    if args.tile_m is None and block is not None:
        args = argparse.Namespace(**{**vars(args), "tile_m": float(block["tile_m"])})
    if not wants_tiled(args):
        return None
    overlap = args.overlap_m
    if overlap is None:
        overlap = float(block["overlap_m"]) if block is not None else DEFAULT_OVERLAP_M
    check_tiling(args.tile_m, overlap)
    return float(args.tile_m), float(overlap)


def run_cli(args: argparse.Namespace, cfg: dict[str, Any], tiling: tuple[float, float]) -> dict[str, Any]:
    """Run the tiled stage for ``rockar prepare susceptibility``'s arguments."""
    if args.workers is not None and args.scheduler:
        raise ConfigError("--workers applies to the local cluster; size a remote one with its dask-worker hosts")
    if args.chunk_points is not None and args.chunk_points < 1:
        raise ConfigError(f"--chunk-points {args.chunk_points}: must be >= 1")
    client = make_client(args.scheduler, args.workers, args.memory_limit)
    try:
        return run_tiled_susceptibility(
            args.cloud,
            args.joint_sets,
            args.out,
            cfg,
            tile_m=tiling[0],
            overlap_m=tiling[1],
            client=client,
            work_dir=args.work_dir,
            chunk_points=args.chunk_points or DEFAULT_CHUNK_POINTS,
            subsample_m=args.subsample_m,
        )
    finally:
        close_client(client, close_cluster=not args.scheduler)
