"""Inputs and outputs of ``rockar prepare susceptibility``: joint-set lists, the prepared directory, figures.

Prepared directory (``susceptibility.json``, ``format_version`` 1), all clouds
in the slope frame (local coordinates, the georeferenced ``origin`` in the JSON
and in each PLY's ``comment origin``):

===================== ===========================================================================
``orientation.ply``   every point: rgb (green normal slope / red overhang, like paper fig. 12),
                      normals (outward), ``dip_deg``, ``dip_direction_deg`` (β_p, α_p, overhang
                      convention of :mod:`rock_susceptibility.kinematics`), ``overhang`` (0/1)
``planar.ply``        feasible points only (paper fig. 13): rgb = colour map of the index,
``wedge.ply``         ``susceptibility`` (float32, [0, 1]), ``dominant`` (index of the most
``toppling.ply``      susceptible set / pair in ``joint_sets`` / ``pairs``), ``combo_mask``
                      (bit k = set / pair k feasible; uint32, present when ≤ 32 combos)
``joint_sets.ply``    points assigned to a set (nearest set pole within ``set_cone_deg``):
                      rgb by set, ``set_id`` (index into ``joint_sets``)
``figures/*.png``     each map seen from outside the cliff with a colour bar
===================== ===========================================================================
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray

from rock_geometry.colors import set_colors
from rock_geometry.errors import ConfigError, FormatVersionError
from rock_susceptibility.kinematics import (
    DEFAULT_PERSISTENCE_M,
    DEFAULT_SPACING_M,
    MECHANISMS,
    JointSet,
    SetGeometry,
)
from rock_susceptibility.orientation import dip_dipdir_to_normal

if TYPE_CHECKING:  # an annotation only: the module pulls in tqdm, which the map server does not need
    from rock_susceptibility.susceptibility import KinematicResult

FORMAT_VERSION = 1
SUMMARY_FILE = "susceptibility.json"
LAYER_FILES = {
    "joint_sets": "joint_sets.ply",
    "planar": "planar.ply",
    "wedge": "wedge.ply",
    "toppling": "toppling.ply",
    "orientation": "orientation.ply",
}
JOINT_SETS_FORMAT_VERSION = 1
COLORMAP = "turbo"
GREEN = (40, 170, 60)
RED = (220, 40, 40)


class JointSetDefaultsWarning(UserWarning):
    """A joint set lacks spacing / persistence; the documented default is used."""


# ---------------------------------------------------------------------------------------------------------
# joint-set lists


def _read_mapping(path: Path) -> Any:
    text = path.read_text()
    if path.suffix.lower() in (".yaml", ".yml"):
        return yaml.safe_load(text)
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: not valid JSON ({exc}); joint-set lists are JSON or YAML (.yaml/.yml)") from exc


def load_joint_set_list(path: str | Path, select: list[str] | None = None) -> tuple[list[JointSet], dict[str, Any]]:
    """Joint sets from ``joint_sets.json`` (discontinuity stage) or a hand-written YAML / JSON list.

    Accepted layout: a mapping with a ``joint_sets`` list whose entries have
    ``dip_deg`` and ``dip_direction_deg`` [deg] and optionally ``id``,
    ``spacing_m``, ``persistence_m`` [m].  ``format_version`` is optional for
    hand-written files but, when present (always in the discontinuity stage's
    file), must be 1.  Missing / null spacing or persistence fall back to
    :data:`~rock_susceptibility.kinematics.DEFAULT_SPACING_M` /
    :data:`~rock_susceptibility.kinematics.DEFAULT_PERSISTENCE_M` with a
    :class:`JointSetDefaultsWarning`.  ``select``: keep only these set ids, in
    the file's order.

    Returns the sets and an info dict (path, origin, which values were defaulted).
    """
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: joint-set file not found; run `rockar prepare discontinuities` or write a YAML list")
    data = _read_mapping(p)
    if not isinstance(data, dict) or not isinstance(data.get("joint_sets"), list):
        raise ConfigError(
            f"{p}: expected a mapping with a 'joint_sets' list (entries: dip_deg, dip_direction_deg[, spacing_m, "
            "persistence_m])"
        )
    if "format_version" in data and data["format_version"] != JOINT_SETS_FORMAT_VERSION:
        raise FormatVersionError(
            f"{p}: joint-set format_version {data['format_version']!r} is not supported (expected "
            f"{JOINT_SETS_FORMAT_VERSION}); re-run `rockar prepare discontinuities` with this version"
        )
    if "planes" in data and "format_version" not in data:
        raise FormatVersionError(f"{p}: a discontinuity-stage joint-set file without format_version; re-create it")
    sets: list[JointSet] = []
    defaulted: dict[str, list[str]] = {}
    for k, entry in enumerate(data["joint_sets"]):
        if not isinstance(entry, dict):
            raise ConfigError(f"{p}: joint_sets[{k}] must be a mapping, got {entry!r}")
        sid = str(entry.get("id", f"J{k + 1}"))
        try:
            dip = float(entry["dip_deg"])
            dd = float(entry["dip_direction_deg"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"{p}: joint set {sid} needs numeric dip_deg and dip_direction_deg ({exc})") from exc
        vals = {}
        for key, default in (("spacing_m", DEFAULT_SPACING_M), ("persistence_m", DEFAULT_PERSISTENCE_M)):
            v = entry.get(key)
            if v is None or (isinstance(v, float) and not math.isfinite(v)):
                defaulted.setdefault(sid, []).append(key)
                v = default
            vals[key] = float(v)
        sets.append(JointSet(sid, dip, dd, vals["spacing_m"], vals["persistence_m"]))
    if select:
        ids = [s.id for s in sets]
        missing = [s for s in select if s not in ids]
        if missing:
            raise ConfigError(f"{p}: selected joint set(s) {missing} not in the file (it has {ids})")
        sets = [s for s in sets if s.id in select]
        defaulted = {k: v for k, v in defaulted.items() if k in select}
    for sid, keys in defaulted.items():
        msg = ", ".join(f"{k}={DEFAULT_SPACING_M if k == 'spacing_m' else DEFAULT_PERSISTENCE_M}" for k in keys)
        warnings.warn(
            f"{p}: joint set {sid} has no {' / '.join(keys)}; using the default {msg} "
            "(docs/susceptibility.md) — measure them for a meaningful index",
            JointSetDefaultsWarning,
            stacklevel=2,
        )
    if not sets:
        rejected = data.get("rejected_sets") or []
        hint = (
            f"; the discontinuity stage rejected {len(rejected)} pole peak(s) as joint sets (rejected_sets: "
            + "; ".join(str(r.get("reason", "?")) for r in rejected[:3])
            + ") - lower set_min_effective_planes / set_min_parallel_share, give n_sets or seeds, "
            "or write the sets as a YAML list"
            if rejected
            else ""
        )
        raise ConfigError(f"{p}: no joint sets to analyse{hint}")
    info = {
        "path": str(p),
        "origin": data.get("origin"),
        "defaulted": defaulted,
        "input_sha256": data.get("input_sha256"),
    }
    return sets, info


# ---------------------------------------------------------------------------------------------------------
# per-point helpers


def assign_sets(normals: ArrayLike, geom: SetGeometry, cone_deg: float = 30.0) -> NDArray[np.int32]:
    """Index of the nearest joint set per point (axial angle between normals ≤ ``cone_deg``), −1 if none."""
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    poles = dip_dipdir_to_normal(geom.dip, geom.dipdir).reshape(-1, 3)
    out = np.empty(len(n), dtype=np.int32)
    cos_cone = math.cos(math.radians(cone_deg))
    for a in range(0, len(n), 262144):
        c = np.abs(n[a : a + 262144] @ poles.T)
        best = np.argmax(c, axis=1)
        out[a : a + 262144] = np.where(c[np.arange(len(c)), best] >= cos_cone, best, -1)
    return out


def point_areas(xyz: ArrayLike, k: int = 8, workers: int = 2) -> NDArray[np.float64]:
    """Surface area each point stands for [m²]: π r_k² / k with r_k the distance to its k-th neighbour."""
    # lazy (measured): scipy.spatial takes 0.5 s to import; the overlay imports this module for the palette
    from scipy.spatial import cKDTree

    pts = np.asarray(xyz, dtype=np.float64)
    if len(pts) <= k:
        return np.ones(len(pts))
    d, _ = cKDTree(pts).query(pts, k=k + 1, workers=workers)
    r = d[:, -1]
    return np.asarray(math.pi * r * r / k, dtype=np.float64)


def colormap_rgb(values: ArrayLike, cmap: str = COLORMAP, vmin: float = 0.0, vmax: float = 1.0) -> NDArray[np.uint8]:
    """(N, 3) uint8 colours of ``values`` under a matplotlib colour map over [vmin, vmax]."""
    # lazy (measured): matplotlib takes 0.2 s and pyplot 0.6 s to import; the map server and the overlay
    # import this module for the layers and the palette only
    import matplotlib

    v = (np.asarray(values, dtype=np.float64) - vmin) / max(vmax - vmin, 1e-12)
    rgba = matplotlib.colormaps[cmap](np.clip(v, 0.0, 1.0))
    return np.round(rgba[..., :3] * 255).astype(np.uint8)


# ---------------------------------------------------------------------------------------------------------
# summary


@dataclass(frozen=True)
class MechanismTotals:
    """What the summary reads of one mechanism's per-point result (over K sets / pairs).

    Attributes:
        count: (K,) feasible points per set / pair.
        area_m2: (K,) feasible area per set / pair [m²].
        n_dominant: (K,) points where the set / pair is the dominant one.
        feasible_area_m2: area where any set / pair is feasible [m²].
        n_feasible: points where any set / pair is feasible.
        index_mean, index_p50, index_p90, index_max: statistics of the index over the feasible points (None if none).
    """

    count: NDArray[np.int64]
    area_m2: NDArray[np.float64]
    n_dominant: NDArray[np.int64]
    feasible_area_m2: float
    n_feasible: int
    index_mean: float | None
    index_p50: float | None
    index_p90: float | None
    index_max: float | None


def summary_stats(result: KinematicResult, geom: SetGeometry) -> dict[str, Any]:
    """Share of the cliff area feasible per mechanism and per set / pair (area-weighted and per point)."""
    totals = {}
    for m in MECHANISMS:
        r = result.mechanisms[m]
        idx = r.index[r.feasible]
        totals[m] = MechanismTotals(
            count=r.count,
            area_m2=r.area_m2,
            n_dominant=np.array([np.count_nonzero(r.dominant == k) for k in range(len(r.combo_ids))], dtype=np.int64),
            feasible_area_m2=r.feasible_area_m2,
            n_feasible=int(r.feasible.sum()),
            index_mean=float(idx.mean()) if idx.size else None,
            index_p50=float(np.percentile(idx, 50)) if idx.size else None,
            index_p90=float(np.percentile(idx, 90)) if idx.size else None,
            index_max=float(idx.max()) if idx.size else None,
        )
    oh = int(np.count_nonzero(result.overhang))
    return stats_from_totals(len(result.overhang), result.total_area_m2, result.overhang_area_m2, oh, totals, geom)


def stats_from_totals(
    npts: int,
    total: float,
    overhang_area_m2: float,
    n_overhang: int,
    totals: dict[str, MechanismTotals],
    geom: SetGeometry,
) -> dict[str, Any]:
    """The ``stats`` block of ``susceptibility.json`` from per-mechanism totals (:func:`summary_stats`; the tiled
    stage adds the totals of its tiles up)."""
    out: dict[str, Any] = {
        "n_points": npts,
        "total_area_m2": total,
        "overhang_area_share": overhang_area_m2 / total if total > 0 else 0.0,
        "overhang_point_share": n_overhang / npts if npts else 0.0,
        "mechanisms": {},
    }
    for m in MECHANISMS:
        t = totals[m]
        ids = [s.id for s in geom.sets] if m != "wedge" else geom.pair_ids
        per = {}
        for k, cid in enumerate(ids):
            per[cid] = {
                "area_share": float(t.area_m2[k] / total) if total > 0 else 0.0,
                "area_m2": float(t.area_m2[k]),
                "n_points": int(t.count[k]),
                "point_share": float(t.count[k] / npts) if npts else 0.0,
                "n_dominant": int(t.n_dominant[k]),
            }
            if m == "wedge":
                per[cid].update(
                    trend_deg=float(geom.pair_trend[k]),
                    plunge_deg=float(geom.pair_plunge[k]),
                    angle_between_sets_deg=float(geom.pair_angle[k]),
                    valid=bool(geom.pair_valid[k]),
                )
        out["mechanisms"][m] = {
            "feasible_area_share": t.feasible_area_m2 / total if total > 0 else 0.0,
            "feasible_area_m2": t.feasible_area_m2,
            "n_feasible": t.n_feasible,
            "feasible_point_share": t.n_feasible / npts if npts else 0.0,
            "index_mean": t.index_mean,
            "index_p50": t.index_p50,
            "index_p90": t.index_p90,
            "index_max": t.index_max,
            "per_set" if m != "wedge" else "per_pair": per,
        }
    return out


# ---------------------------------------------------------------------------------------------------------
# figures


def view_axes(normals: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Screen axes (right, up) for looking at the cliff from outside along its mean horizontal outward normal."""
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    h = n[:, :2].mean(axis=0)
    if np.linalg.norm(h) < 1e-9:
        h = np.array([0.0, -1.0])
    h = h / np.linalg.norm(h)
    return np.array([-h[1], h[0], 0.0]), np.array([0.0, 0.0, 1.0])


def save_map_figure(
    path: str | Path,
    xyz_all: NDArray[np.float64],
    axes: tuple[NDArray[np.float64], NDArray[np.float64]],
    title: str,
    xyz: NDArray[np.float64] | None = None,
    values: NDArray[np.floating[Any]] | None = None,
    rgb: NDArray[np.uint8] | None = None,
    labels: list[str] | None = None,
    colorbar_label: str = "susceptibility index",
    max_points: int = 200_000,
    seed: int = 0,
) -> None:
    """PNG of one map: all points in grey, the layer's points coloured (values + colour bar, or rgb + legend)."""
    # lazy (measured): matplotlib takes 0.2 s and pyplot 0.6 s to import; the map server and the overlay
    # import this module for the layers and the palette only
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rng = np.random.default_rng(seed)
    right, up = axes

    def pick(a: NDArray[np.int64]) -> NDArray[np.int64]:
        return a if len(a) <= max_points else np.sort(rng.choice(len(a), max_points, replace=False))

    fig, ax = plt.subplots(figsize=(8, 5.5), dpi=110)
    ia = pick(np.arange(len(xyz_all)))
    ax.scatter(xyz_all[ia] @ right, xyz_all[ia] @ up, s=0.3, c="0.8", linewidths=0, rasterized=True)
    if xyz is not None and len(xyz):
        il = pick(np.arange(len(xyz)))
        u, v = xyz[il] @ right, xyz[il] @ up
        if values is not None:
            sc = ax.scatter(u, v, s=0.6, c=values[il], cmap=COLORMAP, vmin=0, vmax=1, linewidths=0, rasterized=True)
            fig.colorbar(sc, ax=ax, label=colorbar_label, shrink=0.7)
        else:
            colours = np.full((len(xyz), 3), 128, np.uint8) if rgb is None else np.asarray(rgb)
            ax.scatter(u, v, s=0.6, c=colours[il] / 255.0, linewidths=0, rasterized=True)
            if labels:
                from matplotlib.lines import Line2D

                handles = [
                    Line2D([], [], marker="o", ls="", color=(c[0] / 255.0, c[1] / 255.0, c[2] / 255.0), label=lab)
                    for lab, c in zip(labels, set_colors(len(labels)))
                ]
                ax.legend(handles=handles, loc="upper right", fontsize=8, markerscale=1.2)
    elif values is not None:
        sm = plt.cm.ScalarMappable(cmap=COLORMAP, norm=matplotlib.colors.Normalize(0, 1))
        fig.colorbar(sm, ax=ax, label=colorbar_label, shrink=0.7)
    ax.set_aspect("equal")
    ax.set_xlabel("along the cliff [m]")
    ax.set_ylabel("z [m]")
    ax.set_title(title)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------------------
# the prepared directory


def read_summary(directory: str | Path) -> dict[str, Any]:
    """``susceptibility.json`` of a prepared directory, version-checked.

    Raises FileNotFoundError / FormatVersionError with the path and the fix.
    """
    d = Path(directory)
    p = d / SUMMARY_FILE
    if not p.is_file():
        raise FileNotFoundError(
            f"{p}: no prepared susceptibility directory here; create it with "
            f"`rockar prepare susceptibility CLOUD --joint-sets joint_sets.json --out {d}`"
        )
    try:
        data = json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise FormatVersionError(f"{p}: not valid JSON ({exc}); re-run `rockar prepare susceptibility`") from exc
    v = data.get("format_version") if isinstance(data, dict) else None
    if v != FORMAT_VERSION:
        raise FormatVersionError(
            f"{p}: format_version {v!r} is not supported (expected {FORMAT_VERSION}); "
            f"re-run `rockar prepare susceptibility ... --out {d}`"
        )
    return dict(data)


LAYER_FIELD = {
    "joint_sets": "set_id",
    "planar": "susceptibility",
    "wedge": "susceptibility",
    "toppling": "susceptibility",
}


def load_layers(
    directory: str | Path, layers: list[str] | None = None, voxel_m: float = 0.0
) -> tuple[dict[str, dict[str, NDArray[np.float64]]], dict[str, Any]]:
    """The map layers of a prepared directory, for the map server.

    Returns ``({layer: {"xyz": (N, 3) float32, "rgb": (N, 3) uint8, field: (N,) float32}}, summary)`` with
    ``field`` = ``set_id`` for ``joint_sets`` and ``susceptibility`` otherwise (:data:`LAYER_FIELD`).
    ``voxel_m`` > 0 keeps one point per voxel of that size [m] (the one nearest the voxel centroid).
    Raises FileNotFoundError / FormatVersionError (naming the path and the fix) for a missing or
    wrong-version directory or layer file.
    """
    # lazy (measured): cloud_io takes 1 s to import (numba); the overlay imports this module for the palette
    from rock_susceptibility.cloud_io import read_cloud, voxel_subsample

    summary = read_summary(directory)
    d = Path(directory)
    out: dict[str, dict[str, NDArray[np.float64]]] = {}
    for layer in layers or list(LAYER_FIELD):
        if layer not in LAYER_FIELD:
            raise ConfigError(f"unknown map layer {layer!r}; known: {list(LAYER_FIELD)}")
        name = summary.get("files", {}).get(layer, LAYER_FILES[layer])
        p = d / name
        if not p.is_file():
            raise FileNotFoundError(
                f"{p}: layer {layer} is missing from the prepared directory; re-run "
                f"`rockar prepare susceptibility ... --out {d}`"
            )
        cloud = read_cloud(p)
        key = LAYER_FIELD[layer]
        if key not in cloud.fields:
            raise FormatVersionError(f"{p}: no {key!r} field (fields: {sorted(cloud.fields)}); re-create the layer")
        xyz = cloud.xyz
        rgb = cloud.rgb if cloud.rgb is not None else np.full((len(xyz), 3), 255, np.uint8)
        val = np.asarray(cloud.fields[key])
        if voxel_m > 0 and len(xyz):
            keep = voxel_subsample(xyz, voxel_m)
            xyz, rgb, val = xyz[keep], rgb[keep], val[keep]
        out[layer] = {"xyz": xyz.astype(np.float32), "rgb": np.asarray(rgb, np.uint8), key: val.astype(np.float32)}
    return out, summary
