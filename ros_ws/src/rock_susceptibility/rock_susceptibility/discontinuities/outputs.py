"""Files of ``rockar prepare discontinuities --out DIR`` and the reader of ``joint_sets.json``.

``joint_sets.json`` (format_version 1; coordinates in the local slope frame, file coordinate = local +
``origin``)::

    {
      "format_version": 1,
      "origin": [x, y, z],                      # georeferenced offset [m]
      "frame": "slope",                         # x east, y north, z up
      "input_path": "...", "input_sha256": "...", "n_points": N,
      "joint_sets": [{"id": "J1", "dip_deg", "dip_direction_deg", "normal": [nx, ny, nz] (upward),
                      "fisher_k", "share", "points", "spacing_m", "spacing_full_m", "spacing_full_median_m",
                      "spacing_nonpersistent_m", "spacing_scanline_m", "spacing_scanline_median_m",
                      "spacing_scanline_planes", "spacing_edge_strips", "spacing_narrow_planes",
                      "spacing_other_set_planes",
                      "persistence_m", "persistence_dip_m", "persistence_strike_m",
                      "planes", "dominant_planes", "peak_density_mud", "color": [r, g, b],
                      "forms_slope_face": bool}, ...],   # the set whose planes make the main slope face
      "planes": [{"id": "P1", "set_id": "J1", "dip_deg", "dip_direction_deg", "centroid": [x, y, z],
                  "normal": [nx, ny, nz] (outward), "points", "area_m2", "extent_dip_m", "extent_strike_m",
                  "offset_m", "rms_m", "dominant": bool}, ...],
      "slope_face": {"dip_deg", "dip_direction_deg", "normal", "share", "set_id"} | null,
                                                # main slope face: set_id null = its pole cluster is no joint set
                                                # (reported apart); "J1" = that set's planes make the face
      "merged_sets": [{"mode", "into": [dip, dip_dir], "angle_deg", "density_mud", "stage", "into_set"}],
                                                # density modes closer than min_separation_deg to a set, absorbed
      "params": {...},                          # DiscontinuityConfig used
      "timings_s": {...}
    }

``segmented_cloud.ply``: binary PLY with x y z (float32, local), red green blue (colour of the set; grey =
none), set_id / plane_id (int32, -1 = none; set_id 0 ↔ "J1", plane_id 0 ↔ "P1"), nx ny nz (outward
normal), dip, dip_direction (float32 [deg]), eta (coplanarity), slope_face (uchar, 1 = point of the
slope-face pole cluster); the origin is in a ``comment origin``.

For geoscience tools (:func:`write_geo_outputs`, ``docs/outputs.md``): ``joint_sets.csv`` and ``planes.csv``
(Dips / Excel), ``segmented_cloud.laz`` (LAS 1.4, survey coordinates, the input's CRS, the fields above as
extra bytes) and ``segmented_cloud_survey.ply`` (double survey coordinates, for CloudCompare).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rock_susceptibility.cloud_io import write_ply
from rock_susceptibility.discontinuities.colours import NONE_COLOUR, set_colours
from rock_susceptibility.discontinuities.pipeline import DiscontinuityResult
from rock_susceptibility.discontinuities.sets_file import SUPPORTED_VERSIONS as SUPPORTED_VERSIONS
from rock_susceptibility.discontinuities.sets_file import JointSetsError as JointSetsError
from rock_susceptibility.discontinuities.sets_file import load_joint_sets as load_joint_sets
from rock_susceptibility.geo_export import write_las, write_planes_csv, write_sets_csv, write_survey_ply
from rock_susceptibility.orientation import dip_dipdir_to_normal, normal_to_dip_dipdir

FORMAT_VERSION = 1


def _f(x: float | None) -> float | None:
    return None if x is None or (isinstance(x, float) and (math.isnan(x) or math.isinf(x))) else float(x)


def result_to_dict(result: DiscontinuityResult) -> dict[str, Any]:
    """The ``joint_sets.json`` content of a result."""
    cols = set_colours(len(result.joint_sets))
    sets = []
    for i, s in enumerate(result.joint_sets):
        sets.append(
            {
                "id": s.id,
                "dip_deg": round(s.dip_deg, 4),
                "dip_direction_deg": round(s.dip_direction_deg, 4),
                "normal": [round(float(v), 6) for v in s.axis],
                "fisher_k": _f(s.fisher_k),
                "share": round(s.share, 6),
                "points": s.points,
                "spacing_m": _f(s.spacing_m),
                "spacing_full_m": _f(s.spacing_full_m),
                "spacing_full_median_m": _f(s.spacing_full_median_m),
                "spacing_nonpersistent_m": _f(s.spacing_nonpersistent_m),
                "spacing_scanline_m": _f(s.spacing_scanline_m),
                "spacing_scanline_median_m": _f(s.spacing_scanline_median_m),
                "spacing_scanline_planes": s.spacing_scanline_planes,
                "spacing_edge_strips": s.spacing_edge_strips,
                "spacing_narrow_planes": s.spacing_narrow_planes,
                "spacing_other_set_planes": s.spacing_other_set_planes,
                "persistence_m": _f(s.persistence_m),
                "persistence_dip_m": _f(s.persistence_dip_m),
                "persistence_strike_m": _f(s.persistence_strike_m),
                "planes": s.planes,
                "dominant_planes": s.dominant_planes,
                "peak_density_mud": _f(s.peak_density_mud),
                "color": [int(c) for c in cols[i]],
                "forms_slope_face": bool(s.forms_slope_face),
            }
        )
    planes = []
    for i, p in enumerate(result.planes):
        planes.append(
            {
                "id": f"P{i + 1}",
                "set_id": f"J{p.set_index + 1}",
                "dip_deg": round(p.dip_deg, 4),
                "dip_direction_deg": round(p.dip_direction_deg, 4),
                "centroid": [round(float(v), 5) for v in p.centroid],
                "normal": [round(float(v), 6) for v in p.normal],
                "points": p.points,
                "area_m2": round(p.area_m2, 5),
                "extent_dip_m": round(p.extent_dip_m, 4),
                "extent_strike_m": round(p.extent_strike_m, 4),
                "offset_m": round(p.d_m, 5),
                "rms_m": round(p.sigma_m, 6),
                "dominant": bool(p.dominant),
            }
        )
    face = None
    face_sets = [s for s in result.joint_sets if s.forms_slope_face]
    if result.detection.slope_face is not None:
        fd, fa = normal_to_dip_dipdir(result.detection.slope_face)
        mask = result.slope_face_mask
        face = {
            "dip_deg": round(float(fd), 4),
            "dip_direction_deg": round(float(fa), 4),
            "normal": [round(float(v), 6) for v in result.detection.slope_face],
            "share": round(float(mask.mean()) if mask is not None and len(mask) else 0.0, 6),
            "set_id": None,
        }
    elif face_sets and result.face_direction is not None:
        fd, fa = normal_to_dip_dipdir(result.face_direction)
        face = {
            "dip_deg": round(float(fd), 4),
            "dip_direction_deg": round(float(fa), 4),
            "normal": [round(float(v), 6) for v in result.face_direction],
            "share": round(face_sets[0].share, 6),
            "set_id": face_sets[0].id,
        }
    return {
        "format_version": FORMAT_VERSION,
        "origin": [float(v) for v in result.origin],
        "frame": "slope",
        "input_path": result.cloud.path,
        "input_sha256": result.cloud.sha256,
        "n_points": len(result.cloud),
        "joint_sets": sets,
        "planes": planes,
        "slope_face": face,
        "rejected_sets": list(result.rejected_sets),
        "merged_sets": _merged_sets(result),
        "params": result.config.to_dict(),
        "eps_m": {k: _f(v) for k, v in result.eps_m.items()},
        "timings_s": {k: round(v, 4) for k, v in result.timings_s.items()},
    }


def _merged_sets(result: DiscontinuityResult) -> list[dict[str, Any]]:
    """``detection.merged`` with the id of the reported set nearest to each entry's ``into`` axis."""
    out = []
    axes = np.array([s.axis for s in result.joint_sets]).reshape(-1, 3)
    for m in result.detection.merged:
        into = dip_dipdir_to_normal(*m["into"])
        ang = np.degrees(np.arccos(np.clip(np.abs(axes @ into), 0.0, 1.0))) if len(axes) else np.zeros(0)
        k = int(np.argmin(ang)) if len(ang) else -1
        near = k >= 0 and ang[k] < result.config.min_separation_deg
        out.append({**m, "into_set": result.joint_sets[k].id if near else None})
    return out


def _segmented_fields(result: DiscontinuityResult) -> tuple[NDArray[np.uint8], dict[str, NDArray[Any]]]:
    """Per-point colours and fields of the segmented cloud (see the module docstring)."""
    cols = set_colours(len(result.joint_sets))
    rgb = np.tile(np.array(NONE_COLOUR, dtype=np.uint8), (len(result.cloud), 1))
    lab = result.set_labels
    has = lab >= 0
    if len(cols):
        rgb[has] = cols[lab[has]]
    fields: dict[str, NDArray[Any]] = {
        "set_id": lab.astype(np.int32),
        "plane_id": result.plane_labels.astype(np.int32),
        "dip": result.local.dip_deg.astype(np.float32),
        "dip_direction": result.local.dip_direction_deg.astype(np.float32),
        "eta": result.local.eta.astype(np.float32),
        "slope_face": (
            result.slope_face_mask.astype(np.uint8)
            if result.slope_face_mask is not None
            else np.zeros(len(result.cloud), np.uint8)
        ),
    }
    return rgb, fields


def write_segmented_cloud(result: DiscontinuityResult, path: str | Path) -> None:
    """``segmented_cloud.ply`` (see the module docstring for the fields)."""
    rgb, fields = _segmented_fields(result)
    write_ply(
        path,
        result.cloud.xyz,
        rgb,
        result.local.normal,
        fields=fields,
        origin=result.origin,
        comments=["rock_susceptibility discontinuities segmented cloud format_version 1"],
    )


def write_geo_outputs(result: DiscontinuityResult, out_dir: str | Path, data: dict[str, Any]) -> dict[str, Path]:
    """The files geoscientists open (:mod:`rock_susceptibility.geo_export`): ``joint_sets.csv``,
    ``planes.csv``, ``segmented_cloud.laz`` (survey coordinates, the input's CRS) and
    ``segmented_cloud_survey.ply`` (double survey coordinates); ``data`` is the joint_sets.json content."""
    out = Path(out_dir)
    rgb, fields = _segmented_fields(result)
    units = {
        "dip": "deg",
        "dip_direction": "deg",
        "eta": "coplanarity l3/(l1+l2+l3)",
        "set_id": "0 = J1, -1 none",
        "plane_id": "0 = P1, -1 none",
        "slope_face": "1 = slope-face pole cluster",
    }
    return {
        "sets_csv": write_sets_csv(out / "joint_sets.csv", data["joint_sets"]),
        "planes_csv": write_planes_csv(out / "planes.csv", data["planes"], result.origin),
        "segmented_laz": write_las(
            out / "segmented_cloud.laz",
            result.cloud.xyz,
            result.origin,
            rgb=rgb,
            fields=fields,
            source=result.cloud.path or None,
            descriptions=units,
        ),
        "segmented_survey_ply": write_survey_ply(
            out / "segmented_cloud_survey.ply", result.cloud.xyz, result.origin, rgb=rgb, fields=fields
        ),
    }


def write_report(result: DiscontinuityResult, path: str | Path) -> str:
    """``report.md``: the set table, the dominant planes and the timings; returns the text."""
    lines = [
        "# Discontinuity analysis",
        "",
        f"- input: `{result.cloud.path or '(in memory)'}` (sha256 `{result.cloud.sha256 or '-'}`)",
        f"- points: {len(result.cloud)}, coplanar: {int(result.local.coplanar.sum())}"
        f" (η ≤ {result.config.eta_max}), assigned to a set: {int((result.set_labels >= 0).sum())}",
        f"- origin (subtracted): {[round(float(v), 3) for v in result.origin]}",
        f"- planes: {len(result.planes)}, dominant (≥ {result.config.dominant_min_points} points"
        + (f" or ≥ {result.config.dominant_min_area_m2} m²" if result.config.dominant_min_area_m2 else "")
        + f"): {sum(p.dominant for p in result.planes)}",
        "",
        summary_table(result),
        "",
        "## Dominant planes",
        "",
        "| id | set | dip [°] | dip dir [°] | points | area [m²] | extent dip [m] | extent strike [m] |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for i, p in enumerate(result.planes):
        if p.dominant:
            lines.append(
                f"| P{i + 1} | J{p.set_index + 1} | {p.dip_deg:.1f} | {p.dip_direction_deg:.1f} | {p.points} | "
                f"{p.area_m2:.2f} | {p.extent_dip_m:.2f} | {p.extent_strike_m:.2f} |"
            )
    lines += ["", "## Timings [s]", ""] + [f"- {k}: {v:.2f}" for k, v in result.timings_s.items()]
    text = "\n".join(lines) + "\n"
    Path(path).write_text(text)
    return text


def summary_table(result: DiscontinuityResult) -> str:
    """Markdown table of the joint sets ("(slope face)" marks the set whose planes make the face)."""
    rows = [
        "| set | dip [°] | dip dir [°] | Fisher K | share [%] | spacing [m] | non-pers. spacing [m] | "
        "persistence [m] | planes | dominant |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]

    def fm(x: float, nd: int = 2) -> str:
        return "-" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"

    for s in result.joint_sets:
        rows.append(
            f"| {s.id}{' (slope face)' if s.forms_slope_face else ''} | {s.dip_deg:.1f} |"
            f" {s.dip_direction_deg:.1f} | {fm(s.fisher_k, 0)} | {100 * s.share:.1f} | "
            f"{fm(s.spacing_m)} | {fm(s.spacing_nonpersistent_m)} | {fm(s.persistence_m)} | {s.planes} | "
            f"{s.dominant_planes} |"
        )
    return "\n".join(rows)


def write_outputs(
    result: DiscontinuityResult, out_dir: str | Path, *, figures: bool = True, equal_angle: bool = False
) -> dict[str, Path]:
    """Write joint_sets.json, segmented_cloud.ply, stereonet.png, segmented_3d.png and report.md to ``out_dir``,
    and the geoscience exports of :func:`write_geo_outputs` (CSV, LAZ, survey-coordinate PLY).

    Returns:
        {name: path} of the files written.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {
        "joint_sets": out / "joint_sets.json",
        "segmented_cloud": out / "segmented_cloud.ply",
        "report": out / "report.md",
    }
    data = result_to_dict(result)
    paths["joint_sets"].write_text(json.dumps(data, indent=1, allow_nan=False) + "\n")
    write_segmented_cloud(result, paths["segmented_cloud"])
    paths.update(write_geo_outputs(result, out, data))
    if figures:
        # lazy: pyplot + mplstereonet take ~1.4 s to import (measured, loaded 2-core machine), which every
        # reader of joint_sets.json (load_joint_sets: the field view's query and notes) would pay
        from rock_susceptibility.discontinuities.plots import plot_segmented_3d, plot_stereonet

        paths["stereonet"] = out / "stereonet.png"
        paths["segmented_3d"] = out / "segmented_3d.png"
        plot_stereonet(result, paths["stereonet"], equal_angle=equal_angle)
        plot_segmented_3d(result, paths["segmented_3d"])
    write_report(result, paths["report"])
    return paths
