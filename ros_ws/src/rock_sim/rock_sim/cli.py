"""``rockar sim``: write a synthetic fractured-cliff site and recorded field sessions.

::

    rockar sim site --seed 7 --out bags/site [--face-set 0] [--sets 5] [--set point_spacing_m=0.045]
    rockar sim session --site bags/site --scenario look_away --seconds 13.5 --out /tmp/la \\
        [--compressed] [--quality 85] [--lux 150] [--seed 3] [--field] [--model-frame bags/survey]
    rockar sim survey --truth bags/site --out /tmp/survey [--seed 1] [--set translation_m=0.05]

``site`` (alias ``dfn``) writes a fracture-network site (:mod:`rock_sim.dfn`): the mesh, the point
cloud and ``ground_truth.json`` with ``save_site`` plus ``camera.yaml`` (the site camera in the
camera_calibration_parsers layout); ``--set FIELD=VALUE`` overrides a
:class:`~rock_sim.dfn.DfnSpec` field (JSON value).  ``survey`` writes the UAV-survey products of a
true site (:mod:`rock_sim.survey`).  ``session`` renders a scenario trajectory at 30 Hz and writes a
rosbag2 MCAP directory (see :mod:`rock_sim.session`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

from rock_geometry.errors import ConfigError, RockARError
from rock_sim.site_io import save_site
from rock_sim.trajectory import SCENARIOS


def parse_size(text: str) -> tuple[int, int]:
    """``"1280x720"`` -> (1280, 720); argparse reports the error."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"image size {text!r} is not WIDTHxHEIGHT, e.g. 1280x720") from None
    if not (16 <= w <= 8192 and 16 <= h <= 8192):
        raise argparse.ArgumentTypeError(f"image size {text!r} is outside 16..8192 px")
    return w, h


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="sim_cmd", metavar="{site,dfn,session,survey}")
    sub.required = True
    ps = sub.add_parser(
        "site",
        aliases=["dfn"],
        help="generate a fracture-network (DFN) site: joint faces cut by an erosion envelope (mesh, cloud, truth)",
    )
    ps.add_argument("--seed", type=int, default=0, help="generator seed")
    ps.add_argument("--out", required=True, help="output directory (created)")
    ps.add_argument("--face-set", type=int, default=None, help="index of the set the face is parallel to")
    ps.add_argument("--sets", type=int, default=4, choices=(4, 5), help="number of default joint sets")
    ps.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a DfnSpec field (JSON value), e.g. --set point_spacing_m=0.045; repeatable",
    )
    ps.add_argument(
        "--spacing-scale",
        type=float,
        default=1.0,
        help="multiply every set's mean spacing by this factor (0.2-5; the minimum gap stays)",
    )
    pe = sub.add_parser("session", help="render a field session along a scenario trajectory into a bag")
    pe.add_argument("--site", required=True, help="site directory written by `rockar sim site`")
    pe.add_argument("--scenario", choices=sorted(SCENARIOS), default="front", help="trajectory preset")
    pe.add_argument("--seconds", type=float, default=None, help="duration [s] (default: the scenario's)")
    pe.add_argument("--out", required=True, help="output bag directory (must not exist)")
    pe.add_argument("--compressed", action="store_true", help="store JPEG CompressedImage instead of raw rgb8")
    pe.add_argument("--quality", type=int, default=85, help="JPEG quality 1-100 (with --compressed)")
    pe.add_argument("--lux", type=float, default=None, help="illuminance [lux] (default: the scenario's)")
    pe.add_argument("--seed", type=int, default=0, help="trajectory / IMU / render-noise seed")
    pe.add_argument("--no-blur", action="store_true", help="disable motion blur")
    pe.add_argument("--fps", type=float, default=30.0, help="camera frame rate [Hz]")
    pe.add_argument(
        "--size",
        type=parse_size,
        default=None,
        metavar="WxH",
        help="camera image size, e.g. 1280x720 (default: the site camera's; intrinsics scale with the width)",
    )
    pe.add_argument("--quiet", action="store_true", help="no progress bar")
    pe.add_argument(
        "--field",
        action="store_true",
        help="field-camera effects (sun + shadows, rolling shutter, blur, lens distortion, vignetting, "
        "auto-exposure, noise): the tablet profile of rock_sim.camera_effects.tablet_field_camera",
    )
    pe.add_argument(
        "--field-set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a FieldCameraConfig field of the --field profile (JSON value); repeatable",
    )
    pe.add_argument("--sun-utc", default=None, help="time of the sun position (ISO, with zone; --field)")
    pe.add_argument(
        "--model-frame",
        default=None,
        metavar="SURVEY_DIR",
        help="record the ground-truth pose in the frame of this survey (its survey.json georeferencing)",
    )
    pv = sub.add_parser("survey", help="simulate the UAV survey (cloud, mesh, georeferencing error) of a true site")
    pv.add_argument("--truth", required=True, help="true site directory (written by `rockar sim site`)")
    pv.add_argument("--out", required=True, help="output directory (created)")
    pv.add_argument("--seed", type=int, default=0, help="error-model seed")
    pv.add_argument(
        "--set", action="append", default=[], metavar="FIELD=VALUE", help="override a SurveyErrorModel field"
    )


def _parse_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def run_session(args: argparse.Namespace) -> int:
    from rock_sim.session import SessionConfig, SyntheticSession, write_session_bag

    extra: dict[str, Any] = {}
    if args.field or args.field_set:
        from rock_sim.camera_effects import tablet_field_camera

        fc = _overrides(tablet_field_camera(), args.field_set, "FieldCameraConfig")
        if isinstance(fc.dist, list):
            fc = dataclasses.replace(fc, dist=tuple(fc.dist))
        extra["field"] = fc
    if args.sun_utc is not None:
        extra["sun_utc"] = args.sun_utc
    if args.model_frame is not None:
        from rock_sim.survey import load_survey_meta

        extra["T_model_true"] = load_survey_meta(args.model_frame)["georef"]["T"]
    cfg = SessionConfig(
        scenario=args.scenario,
        seconds=args.seconds,
        seed=args.seed,
        lux=args.lux,
        motion_blur=not args.no_blur,
        camera_rate_hz=args.fps,
        **extra,
    )
    if not 1 <= args.quality <= 100:
        raise ConfigError(f"--quality must be in 1..100, got {args.quality}")
    out = Path(args.out)
    if out.exists() and any(out.iterdir()):
        raise ConfigError(f"{out} exists and is not empty; choose a new --out")
    t0 = time.perf_counter()
    session = SyntheticSession.from_site_dir(args.site, cfg, size=args.size)
    summary = write_session_bag(
        session, out, compressed=args.compressed, jpeg_quality=args.quality, progress=not args.quiet
    )
    dt = time.perf_counter() - t0
    counts = ", ".join(f"{k}: {v}" for k, v in summary["counts"].items())
    print(f"{out}: {summary['seconds']:.2f} s, {summary['bag_bytes'] / 1e6:.2f} MB, {counts} ({dt:.1f} s)")
    print(json.dumps(summary["timeline"], indent=1))
    return 0


def _overrides(obj: Any, items: list[str], what: str) -> Any:
    names = {f.name for f in dataclasses.fields(obj)}
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected FIELD=VALUE")
        key, val = item.split("=", 1)
        if key not in names:
            raise ConfigError(f"--set {key}: {what} has no field {key!r}; fields: {', '.join(sorted(names))}")
        out[key] = _parse_value(val)
    return dataclasses.replace(obj, **out) if out else obj


def run_site(args: argparse.Namespace) -> int:
    """``rockar sim site`` (alias ``dfn``): generate a DFN site and write it with its camera.yaml."""
    from rock_geometry.camera import PinholeCamera
    from rock_sim.dfn import default_dfn_spec, generate_dfn_site

    spec = _overrides(default_dfn_spec(args.seed, face_set=args.face_set, n_sets=args.sets), args.set, "DfnSpec")
    if not 0.2 <= args.spacing_scale <= 5.0:
        raise ConfigError(f"--spacing-scale {args.spacing_scale} outside 0.2..5")
    if args.spacing_scale != 1.0:
        k = float(args.spacing_scale)
        spec.joint_sets = [dataclasses.replace(s, spacing_m=s.spacing_m * k) for s in spec.joint_sets]
    out = Path(args.out)
    t0 = time.perf_counter()
    site = generate_dfn_site(spec)
    save_site(site, out)
    w, h = (int(v) for v in site.camera_size)
    cam_yaml = out / "camera.yaml"
    if not cam_yaml.exists():  # a camera.yaml already there (e.g. a calibration) is kept
        PinholeCamera(w, h, site.camera_K, camera_name="rockar_sim").to_yaml(cam_yaml)
    fr = ", ".join(f"{s['id']} {s['exposed_area_fraction']:.2f}" for s in site.ground_truth["dfn"]["sets"])
    dt = time.perf_counter() - t0
    print(f"site seed {args.seed} -> {out}: {len(site.facets)} facets, exposed area {fr} ({dt:.1f} s)")
    return 0


def run_survey(args: argparse.Namespace) -> int:
    from rock_sim.survey import SurveyErrorModel
    from rock_sim.survey import run_survey as _run

    model = _overrides(SurveyErrorModel(seed=args.seed), args.set, "SurveyErrorModel")
    t0 = time.perf_counter()
    meta = _run(args.truth, args.out, model)
    r = meta["realised"]
    print(
        f"survey of {args.truth} -> {args.out}: {r['points']} points, noise RMS {r['noise_rms_m'] * 100:.2f} cm, "
        f"{r['mesh_triangles']} triangles, georef |t| {meta['georef']['translation_m'] * 100:.1f} cm "
        f"({time.perf_counter() - t0:.1f} s)"
    )
    return 0


def run(args: argparse.Namespace) -> int:
    try:
        if args.sim_cmd in ("site", "dfn"):
            return run_site(args)
        if args.sim_cmd == "survey":
            return run_survey(args)
        return run_session(args)
    except RockARError as exc:
        print(f"rockar sim {args.sim_cmd}: {exc}", file=sys.stderr)
        return 2
