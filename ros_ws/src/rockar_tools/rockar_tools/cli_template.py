"""``rockar prepare template``: VGSI search and the Pro-SP / CENTER / ALL tracking template (paper §2.4).

Reads the textured mesh, ``joint_sets.json`` and (for the planes' outlines) the
segmented cloud from ``rockar prepare discontinuities``; writes ``template.json``,
``report.md`` and the report PNGs into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

import rock_susceptibility
from rock_geometry.errors import ConfigError, RockARError
from rock_geometry.template import EdgeTemplate
from rock_susceptibility.template.pipeline import build_template, build_template_full, load_config
from rockar_tools.cli_checks import check_out_dir

__all__ = ["add_arguments", "build_template", "default_config_path", "run"]


def default_config_path() -> Path:
    """The package's config/template.yaml (source tree or installed share)."""
    here = Path(rock_susceptibility.__file__).resolve().parent.parent / "config" / "template.yaml"
    if here.exists():
        return here
    try:
        # lazy: ament_index_python is only needed (and only present) in an installed ROS workspace
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("rock_susceptibility")) / "config" / "template.yaml"
    except Exception:
        return here


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--mesh", required=True, help="textured mesh (OBJ + MTL + texture, or PLY)")
    parser.add_argument("--joint-sets", required=True, help="joint_sets.json from `rockar prepare discontinuities`")
    parser.add_argument("--segmented", default=None, help="segmented_cloud.ply (plane_id per point) for plane outlines")
    parser.add_argument("--out", required=True, help="output directory (template.json, report.md, report/*.png)")
    parser.add_argument("--kind", default="pro_sp", choices=["pro_sp", "center", "all"], help="template kind")
    parser.add_argument("--config", default=None, help="template.yaml (default: the package's config/template.yaml)")
    parser.add_argument(
        "--camera", default=None, help="design camera YAML (the tablet's calibration); overrides the config"
    )
    parser.add_argument(
        "--init-pose",
        default=None,
        metavar="FILE",
        help="predefined initial camera pose instead of the VGSI path: a site ground_truth.json (init_pose), "
        "a template.json (T_slope_camera_init) or a text file with a 4x4 T_slope_camera",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def read_init_pose(path: str | Path) -> list[list[float]]:
    """A 4x4 ``T_slope_camera`` from a site ground truth, a template file or a plain matrix file."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"--init-pose {p}: file not found")
    text = p.read_text()
    try:
        doc = json.loads(text)
    except json.JSONDecodeError:
        doc = None
    if isinstance(doc, dict):
        T = (doc.get("init_pose") or {}).get("T_slope_camera", doc.get("T_slope_camera_init"))
        if T is None:
            raise ConfigError(f"--init-pose {p}: no init_pose.T_slope_camera or T_slope_camera_init in this JSON")
        arr = np.asarray(T, dtype=float)
    else:
        try:
            arr = np.loadtxt(p, dtype=float)
        except ValueError as exc:
            raise ConfigError(f"--init-pose {p}: not JSON and not a numeric matrix ({exc})") from None
    if arr.shape != (4, 4):
        raise ConfigError(f"--init-pose {p}: expected a 4x4 matrix, got shape {arr.shape}")
    return [[float(x) for x in row] for row in arr]


def run(args: argparse.Namespace) -> int:
    config: str | dict[str, Any] = args.config or str(default_config_path())
    if getattr(args, "camera", None) or getattr(args, "init_pose", None):
        try:
            cfg = load_config(config)
            if getattr(args, "camera", None):
                cfg["camera_yaml"] = args.camera
            if getattr(args, "init_pose", None):
                cfg["vgsi"]["init_pose"] = read_init_pose(args.init_pose)
        except RockARError as exc:
            print(f"rockar prepare template: {exc}", file=sys.stderr)
            return 2
        config = cfg
    segmented = args.segmented
    if segmented is None:
        guess = Path(args.joint_sets).with_name("segmented_cloud.ply")
        segmented = str(guess) if guess.exists() else None
    try:
        check_out_dir(args.out)
        res = build_template_full(
            args.mesh, args.joint_sets, segmented, config, args.out, args.kind, progress=not args.no_progress
        )
    except RockARError as exc:
        print(f"rockar prepare template: {exc}", file=sys.stderr)
        return 2
    t: EdgeTemplate = res.template
    ch = res.vgsi.chosen
    print(
        f"template {t.kind}: {len(t)} segments, {t.total_length:.2f} m, planes {len(set(t.plane_ids.tolist()) - {-1})}"
    )
    print(f"chosen VGSI position {ch.position_m:+.2f} m (score {ch.score:.3f}, {ch.n_prominent} prominent planes)")
    print(f"rendering: {res.shading}")
    if segmented is None:
        print("note: no segmented cloud given; plane outlines approximated by discs of the plane area")
    print(f"wrote {Path(args.out) / 'template.json'}" + (f" and {res.report_path}" if res.report_path else ""))
    return 0


if __name__ == "__main__":  # pragma: no cover
    p = argparse.ArgumentParser()
    add_arguments(p)
    sys.exit(run(p.parse_args()))
