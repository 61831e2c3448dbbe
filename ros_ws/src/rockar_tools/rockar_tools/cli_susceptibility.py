"""``rockar prepare susceptibility CLOUD --joint-sets joint_sets.json --out DIR`` (paper §2.5, figs. 12–13).

Per point: the outward local normal (k-NN PCA of the discontinuity stage,
:func:`rock_susceptibility.discontinuities.local_planes.local_planes`), β_p / α_p
and the overhang flag, the planar / wedge / toppling tests and the index
(:mod:`rock_susceptibility.kinematics`, :mod:`rock_susceptibility.susceptibility`).
Writes the prepared directory described in :mod:`rock_susceptibility.kin_outputs`.

Defaults are in :data:`DEFAULTS` (mirrored by ``config/susceptibility.yaml``);
``--config`` overrides them, command-line options override the config.

``--tile-m SIZE`` (or a tiled discontinuity stage's ``joint_sets.json``) runs the stage per tile on Dask
(:mod:`rockar_tools.cli_susceptibility_tiled`, docs/corridor.md).
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray
from scipy.spatial import cKDTree
from tqdm import tqdm

from rock_geometry.colors import set_colors
from rock_geometry.errors import ConfigError, RockARError
from rock_susceptibility.cloud_io import read_cloud, require_surface, write_ply
from rock_susceptibility.geo_export import write_las, write_survey_ply
from rock_susceptibility.kin_outputs import (
    GREEN,
    LAYER_FILES,
    RED,
    SUMMARY_FILE,
    assign_sets,
    colormap_rgb,
    load_joint_set_list,
    point_areas,
    save_map_figure,
    summary_stats,
    view_axes,
)
from rock_susceptibility.kinematics import (
    MECHANISMS,
    JointSet,
    SetGeometry,
    set_geometry,
)
from rock_susceptibility.susceptibility import FACTORS, KinematicResult, analyse
from rockar_tools import cli_discontinuities_tiled, cli_susceptibility_tiled
from rockar_tools.cli_checks import check_out_dir
from rockar_tools.susceptibility_steps import estimate_normals, params_from_config, summary_dict

DEFAULTS: dict[str, Any] = {
    "normals": {"k": 30, "eta_max": 0.2, "mode": "segment", "use_file_normals": False},
    "kinematics": {
        "tolerance_deg": 20.0,
        "planar_tolerance_deg": None,
        "wedge_tolerance_deg": None,
        "toppling_tolerance_deg": None,
        "friction_deg": None,
        "min_sliding_plunge_deg": 5.0,
    },
    "susceptibility": {
        "spacing_ref_m": 1.0,
        "persistence_ref_m": 3.0,
        "combine": "prob_or",
        "weights": dict.fromkeys(FACTORS, 1.0),
    },
    "sets": None,
    "set_cone_deg": 30.0,
    "area_k": 8,
    "chunk": 131072,
    "figures": True,
}


def merge_config(base: dict[str, Any], override: dict[str, Any] | None, where: str = "config") -> dict[str, Any]:
    """``base`` updated recursively with ``override``; unknown keys raise :class:`ConfigError`."""
    out = copy.deepcopy(base)
    for k, v in (override or {}).items():
        if k not in out:
            raise ConfigError(f"{where}: unknown key {k!r}; known: {sorted(out)}")
        if isinstance(out[k], dict) and k != "weights":
            if not isinstance(v, dict):
                raise ConfigError(f"{where}: {k} must be a mapping, got {v!r}")
            out[k] = merge_config(out[k], v, f"{where}.{k}")
        elif k == "weights":
            out[k] = {**out[k], **(v or {})}
        else:
            out[k] = v
    return out


def load_config(path: str | Path | None) -> dict[str, Any]:
    """The defaults merged with a YAML file (its optional ``susceptibility_stage`` or top-level keys)."""
    if path is None:
        return copy.deepcopy(DEFAULTS)
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: config file not found")
    data = yaml.safe_load(p.read_text()) or {}
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: expected a mapping")
    data = {k: v for k, v in data.items() if k != "format_version"}
    return merge_config(DEFAULTS, data, str(p))


def prepare_susceptibility(
    xyz: np.ndarray,
    sets: list[JointSet],
    out_dir: str | Path,
    cfg: dict[str, Any] | None = None,
    *,
    normals: np.ndarray | None = None,
    outward_hint: np.ndarray | None = None,
    origin: np.ndarray | None = None,
    source: dict[str, Any] | None = None,
    progress: bool = True,
    rgb: np.ndarray | None = None,
    plane_id: np.ndarray | None = None,
    source_cloud: str | Path | None = None,
) -> dict[str, Any]:
    """Run the analysis on a cloud and write the prepared directory; returns the summary dict.

    ``xyz`` (N, 3) local slope-frame coordinates [m]; ``normals``: outward unit
    normals (N, 3) to use as they are (default: estimated with ``local_planes``,
    signed by ``outward_hint`` — (3,) or (N, 3), e.g. the file's normals — when given);
    ``origin`` the georeferenced offset; ``source`` goes into the JSON as is.  ``rgb`` (N, 3) uint8 the
    survey's colours, ``plane_id`` (N,) the structural plane of each point (-1 none) and ``source_cloud``
    the survey LAS/LAZ (its CRS) go into the geoscience exports ``susceptibility.laz`` and
    ``susceptibility_survey.ply`` (every point, survey coordinates, :mod:`rock_susceptibility.geo_export`).
    """
    cfg = cfg or copy.deepcopy(DEFAULTS)
    kp, sp = params_from_config(cfg)
    xyz = np.asarray(xyz, dtype=np.float64)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    origin = np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64)
    t0 = time.perf_counter()
    steps = tqdm(total=6, desc="susceptibility", unit="step", disable=not progress)
    if normals is None:
        normals = estimate_normals(xyz, cfg["normals"], outward_hint, steps.set_postfix_str)
    normals = np.asarray(normals, dtype=np.float64)
    normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    steps.update()
    steps.set_postfix_str("areas")
    area = point_areas(xyz, k=int(cfg["area_k"]))
    steps.update()
    geom = set_geometry(sets, kp)
    steps.set_postfix_str("kinematics")
    res = analyse(normals, geom, kp, sp, point_area_m2=area, chunk=int(cfg["chunk"]), progress=False)
    steps.update()
    steps.set_postfix_str("clouds")
    layers = write_layers(out, xyz, normals, res, geom, len(sets), float(cfg["set_cone_deg"]), origin)
    files = layers.files
    files.update(
        write_exports(
            out,
            xyz,
            origin,
            res,
            layers.set_id,
            rgb=rgb if rgb is not None else layers.orient_rgb,
            plane_id=plane_id,
            source_cloud=source_cloud,
        )
    )
    steps.update()
    figures: dict[str, str] = {}
    if cfg["figures"]:
        steps.set_postfix_str("figures")
        figures = write_figures(out, xyz, normals, res, layers, [s.id for s in sets])
    steps.update()
    stats = summary_stats(res, geom) | {"n_joint_set_points": int(layers.assigned.sum())}
    summary = summary_dict(origin, source, sets, geom, cfg, files, figures, stats)
    summary["seconds"] = round(time.perf_counter() - t0, 3)
    (out / SUMMARY_FILE).write_text(json.dumps(summary, indent=2) + "\n")
    steps.update()
    steps.close()
    return summary


@dataclass
class Layers:
    """What :func:`write_layers` wrote and computed.

    Attributes:
        files: layer name -> file name in the prepared directory.
        orient_rgb: (N, 3) green (normal) / red (overhanging) per point.
        set_id: (N,) joint set per point (-1 none); ``assigned`` = set_id >= 0.
        colors: (S, 3) set colours.
    """

    files: dict[str, str]
    orient_rgb: NDArray[np.uint8]
    set_id: NDArray[np.int32]
    assigned: NDArray[np.bool_]
    colors: NDArray[np.uint8]


def write_layers(
    out: Path,
    xyz: NDArray[np.float64],
    normals: NDArray[np.floating[Any]],
    res: KinematicResult,
    geom: SetGeometry,
    n_sets: int,
    set_cone_deg: float,
    origin: NDArray[np.float64],
) -> Layers:
    """The layer clouds the map server serves: orientation, one per mechanism, joint sets."""
    files: dict[str, str] = {}
    oh = res.overhang
    orient_rgb = np.where(oh[:, None], np.array(RED, np.uint8), np.array(GREEN, np.uint8)).astype(np.uint8)
    write_ply(
        out / LAYER_FILES["orientation"],
        xyz,
        rgb=orient_rgb,
        normals=normals.astype(np.float32),
        fields={
            "dip_deg": res.slope_dip.astype(np.float32),
            "dip_direction_deg": res.slope_dipdir.astype(np.float32),
            "overhang": oh.astype(np.uint8),
        },
        origin=origin,
    )
    files["orientation"] = LAYER_FILES["orientation"]
    for m in MECHANISMS:
        r = res.mechanisms[m]
        sel = r.feasible
        fields: dict[str, NDArray[Any]] = {
            "susceptibility": r.index[sel].astype(np.float32),
            "dominant": r.dominant[sel].astype(np.int32),
        }
        if len(r.combo_ids) <= 32:
            fields["combo_mask"] = r.bits[sel].astype(np.uint32)
        write_ply(out / LAYER_FILES[m], xyz[sel], rgb=colormap_rgb(r.index[sel]), fields=fields, origin=origin)
        files[m] = LAYER_FILES[m]
    set_id = assign_sets(normals, geom, set_cone_deg)
    assigned = set_id >= 0
    colors = set_colors(n_sets)
    write_ply(
        out / LAYER_FILES["joint_sets"],
        xyz[assigned],
        rgb=colors[set_id[assigned]],
        fields={"set_id": set_id[assigned].astype(np.int32)},
        origin=origin,
    )
    files["joint_sets"] = LAYER_FILES["joint_sets"]
    return Layers(files, orient_rgb, set_id, assigned, colors)


def write_figures(
    out: Path,
    xyz: NDArray[np.float64],
    normals: NDArray[np.floating[Any]],
    res: KinematicResult,
    layers: Layers,
    set_ids: list[str],
) -> dict[str, str]:
    """Map figures (one per mechanism, joint sets, orientation); returns name -> path in ``out``."""
    figures: dict[str, str] = {}
    axes = view_axes(normals)
    for m in MECHANISMS:
        r = res.mechanisms[m]
        f = f"figures/{m}.png"
        share = 100.0 * r.feasible_area_m2 / max(res.total_area_m2, 1e-12)
        save_map_figure(
            out / f,
            xyz,
            axes,
            f"{m} susceptibility ({share:.1f} % of the cliff area feasible)",
            xyz=xyz[r.feasible],
            values=r.index[r.feasible],
        )
        figures[m] = f
    save_map_figure(
        out / "figures/joint_sets.png",
        xyz,
        axes,
        "joint sets",
        xyz=xyz[layers.assigned],
        rgb=layers.colors[layers.set_id[layers.assigned]],
        labels=set_ids,
    )
    figures["joint_sets"] = "figures/joint_sets.png"
    oh = res.overhang
    save_map_figure(
        out / "figures/orientation.png",
        xyz,
        axes,
        f"normal (green) and overhanging (red) slope, {100 * oh.mean():.1f} % overhang",
        xyz=xyz,
        rgb=layers.orient_rgb,
    )
    figures["orientation"] = "figures/orientation.png"
    return figures


def write_exports(
    out: Path,
    xyz: np.ndarray,
    origin: np.ndarray,
    res: Any,
    set_id: np.ndarray,
    *,
    rgb: np.ndarray,
    plane_id: np.ndarray | None,
    source_cloud: str | Path | None,
) -> dict[str, str]:
    """``susceptibility.laz`` and ``susceptibility_survey.ply``: every point in survey coordinates with
    ``set_id``, ``plane_id``, ``dip`` / ``dip_direction`` of the local slope [deg], ``overhang`` and
    ``susceptibility_<mechanism>`` (the index where the mechanism is feasible, 0 elsewhere)."""
    n = len(xyz)
    fields: dict[str, np.ndarray] = {
        "set_id": set_id.astype(np.int32),
        "plane_id": (np.full(n, -1, np.int32) if plane_id is None else np.asarray(plane_id, np.int32)),
        "dip": res.slope_dip.astype(np.float32),
        "dip_direction": res.slope_dipdir.astype(np.float32),
        "overhang": res.overhang.astype(np.uint8),
    }
    for m in MECHANISMS:
        r = res.mechanisms[m]
        fields[f"susceptibility_{m}"] = np.where(r.feasible, r.index, 0.0).astype(np.float32)
    units = {"dip": "deg", "dip_direction": "deg", "set_id": "0 = J1, -1 none", "plane_id": "0 = P1, -1 none"}
    units |= {f"susceptibility_{m}": f"{m} index 0..1 (0 infeasible)" for m in MECHANISMS}
    write_las(out / "susceptibility.laz", xyz, origin, rgb=rgb, fields=fields, source=source_cloud, descriptions=units)
    write_survey_ply(out / "susceptibility_survey.ply", xyz, origin, rgb=rgb, fields=fields)
    return {"export_laz": "susceptibility.laz", "export_ply": "susceptibility_survey.ply"}


def plane_ids_from_segmented(
    xyz: np.ndarray, origin: np.ndarray, segmented: str | Path, max_dist_m: float = 0.05
) -> np.ndarray | None:
    """The ``plane_id`` of each point from the discontinuity stage's ``segmented_cloud.ply``: that of the
    nearest segmented point within ``max_dist_m`` [m] (the stage analyses a subsample), else -1.  ``None``
    when the file does not exist."""
    p = Path(segmented)
    if not p.is_file():
        return None
    seg = read_cloud(p)
    if "plane_id" not in seg.fields:
        raise ConfigError(f"{p}: has no plane_id field; is it the discontinuity stage's segmented_cloud.ply?")
    local = seg.xyz + (seg.origin - np.asarray(origin, dtype=np.float64))  # into this cloud's local frame
    dist, idx = cKDTree(local).query(xyz, k=1, distance_upper_bound=max_dist_m, workers=2)
    out = np.full(len(xyz), -1, np.int32)
    ok = np.isfinite(dist)
    out[ok] = np.asarray(seg.fields["plane_id"])[idx[ok]]
    return out


# ---------------------------------------------------------------------------------------------------------
# CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("cloud", help="cliff point cloud (.ply, .las, .laz, .xyz, ...), slope frame")
    parser.add_argument(
        "--joint-sets",
        required=True,
        metavar="FILE",
        help="joint_sets.json of `rockar prepare discontinuities`, or a hand-written YAML/JSON `joint_sets` list",
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory (created)")
    parser.add_argument("--config", metavar="YAML", help="parameters (defaults: config/susceptibility.yaml)")
    parser.add_argument("--sets", metavar="IDS", help="comma-separated set ids to analyse (default: all)")
    parser.add_argument("--tolerance", type=float, metavar="DEG", help="dip-direction tolerance t [deg] (20)")
    parser.add_argument("--friction", type=float, metavar="DEG", help="friction angle φ [deg] (default: none)")
    parser.add_argument("--combine", choices=("prob_or", "max"), help="how sets / pairs combine at a point")
    parser.add_argument("--use-file-normals", action="store_true", help="use the cloud's own (outward) normals")
    parser.add_argument(
        "--normals-mode",
        choices=("segment", "local"),
        help="segment: facet-scale plane fits (default); local: the paper's per-point k-NN normals",
    )
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    cli_discontinuities_tiled.add_arguments(parser)
    parser.add_argument(
        "--subsample-m",
        type=float,
        metavar="M",
        help="tiled mode: analyse only points at least M apart (min-distance; default every point)",
    )


def config_from_args(args: argparse.Namespace) -> dict[str, Any]:
    cfg = load_config(args.config)
    if args.sets:
        cfg["sets"] = [s.strip() for s in args.sets.split(",") if s.strip()]
    if args.tolerance is not None:
        cfg["kinematics"]["tolerance_deg"] = args.tolerance
    if args.friction is not None:
        cfg["kinematics"]["friction_deg"] = args.friction
    if args.combine:
        cfg["susceptibility"]["combine"] = args.combine
    if args.normals_mode:
        cfg["normals"]["mode"] = args.normals_mode
    if args.use_file_normals:
        cfg["normals"]["use_file_normals"] = True
    if args.no_figures:
        cfg["figures"] = False
    return cfg


def run_from_files(
    cloud_path: str | Path, joint_sets_path: str | Path, out_dir: str | Path, cfg: dict[str, Any], progress: bool = True
) -> dict[str, Any]:
    """Read the cloud and the joint-set list, run :func:`prepare_susceptibility`."""
    params_from_config(cfg)  # validate before the slow reading
    sets, info = load_joint_set_list(joint_sets_path, cfg.get("sets"))
    cloud = read_cloud(cloud_path)
    require_surface(cloud)
    normals = None
    hint = None if cloud.normals is None else np.asarray(cloud.normals, dtype=np.float64)
    if cfg["normals"].get("use_file_normals"):
        if cloud.normals is None:
            raise ConfigError(f"{cloud_path}: use_file_normals is set but the cloud has no normals (nx, ny, nz)")
        normals = np.asarray(cloud.normals, dtype=np.float64)
    jo = info.get("origin")
    if jo is not None and np.max(np.abs(np.asarray(jo, dtype=float) - cloud.origin)) > 1e-6:
        warnings.warn(
            f"{joint_sets_path}: origin {jo} differs from the cloud's {cloud.origin.tolist()}; orientations do not "
            "depend on it, but check both come from the same model",
            stacklevel=2,
        )
    source = {
        "cloud": str(cloud_path),
        "cloud_sha256": cloud.sha256,
        "joint_sets": str(joint_sets_path),
        "joint_sets_defaulted": info["defaulted"],
    }
    return prepare_susceptibility(
        cloud.xyz,
        sets,
        out_dir,
        cfg,
        normals=normals,
        outward_hint=hint,
        origin=cloud.origin,
        source=source,
        progress=progress,
        rgb=cloud.rgb,
        plane_id=plane_ids_from_segmented(
            cloud.xyz, cloud.origin, Path(joint_sets_path).with_name("segmented_cloud.ply")
        ),
        source_cloud=cloud_path,
    )


def run(args: argparse.Namespace) -> int:
    try:
        cfg = config_from_args(args)
        check_out_dir(args.out)
        tiling = cli_susceptibility_tiled.tiled_options(args)
        if tiling is None:
            summary = run_from_files(args.cloud, args.joint_sets, args.out, cfg)
        else:
            summary = cli_susceptibility_tiled.run_cli(args, cfg, tiling)
    except (RockARError, FileNotFoundError) as exc:
        print(f"rockar prepare susceptibility: {exc}", file=sys.stderr)
        return 2
    st = summary["stats"]
    print(f"{st['n_points']} points, {100 * st['overhang_area_share']:.1f} % overhanging (area)")
    for m in MECHANISMS:
        s = st["mechanisms"][m]
        print(f"  {m:9s} feasible on {100 * s['feasible_area_share']:5.1f} % of the area, mean index {s['index_mean']}")
    if "tiled" in summary:
        tl = summary["tiled"]
        print(
            f"tiled: {tl['tiles']} tiles of {tl['tile_m']:g} m ({tl['overlap_m']:g} m overlap, {tl['read']}), "
            f"{len(tl['tiles_skipped'])} skipped; stages [s]: "
            + ", ".join(f"{k} {v:.1f}" for k, v in tl["timings_s"].items())
        )
    print(f"wrote {Path(args.out) / SUMMARY_FILE}")
    return 0
