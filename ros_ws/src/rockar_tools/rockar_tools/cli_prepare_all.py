"""``rockar prepare all [--config YAML] [--cloud C] [--mesh M] --out DIR``: the whole offline chain.

Stages, each into its own sub-directory of DIR:

1. ``discontinuities`` — :func:`rock_susceptibility.discontinuities.pipeline.run_pipeline` +
   :func:`~rock_susceptibility.discontinuities.outputs.write_outputs` (joint_sets.json, ...);
2. ``susceptibility`` — :func:`rockar_tools.cli_susceptibility.run_from_files` on the cloud and
   the joint sets of stage 1;
3. ``template`` — ``rockar prepare template --mesh M --joint-sets J --out DIR/template`` through
   :mod:`rockar_tools.cli_template` (imported lazily; skipped with a message when that
   module is not part of the build, or when there is no mesh).

Caching: a stage is skipped (printed ``cached``) when the SHA-256 of its input files, its config
section, the stage's code and the stage format are unchanged since the last successful run (``DIR/<stage>/.stage_hash``)
and its main output still exists.  ``--force`` re-runs everything.

Config (``config/prepare_site.yaml`` is the default, for the committed synthetic site)::

    format_version: 1
    cloud: PATH            # relative paths are relative to the YAML file
    mesh: PATH             # optional (template stage)
    discontinuities: {...} # DiscontinuityConfig fields
    susceptibility: {...}  # overrides of config/susceptibility.yaml (cli_susceptibility.DEFAULTS)
    template: {kind: pro_sp, config: PATH, args: [...]}  # `rockar prepare template` options
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import inspect
import json
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from tqdm import tqdm

import rock_geometry
import rock_susceptibility
import rockar_tools
from rock_geometry.errors import ConfigError, FormatVersionError, RockARError
from rock_susceptibility.cloud_io import read_cloud
from rock_susceptibility.discontinuities.outputs import write_outputs
from rock_susceptibility.discontinuities.pipeline import STAGES as D_STAGES
from rock_susceptibility.discontinuities.pipeline import DiscontinuityConfig, run_pipeline
from rock_susceptibility.discontinuities.tiled import (
    DEFAULT_CHUNK_POINTS,
    DEFAULT_OVERLAP_M,
    check_tiling,
    close_client,
    make_client,
    run_tiled,
    write_tiled_outputs,
)
from rockar_tools import cli_discontinuities_tiled
from rockar_tools.cli_checks import check_out_dir
from rockar_tools.cli_susceptibility import load_config as load_susc_defaults
from rockar_tools.cli_susceptibility import merge_config, run_from_files
from rockar_tools.cli_susceptibility_tiled import run_tiled_susceptibility

CONFIG_FORMAT_VERSION = 1
STAGE_FORMAT = 1  # bump to invalidate every cache when a stage's outputs change meaning
#: the packages whose code the stages run: the susceptibility cores, the shared formats, these CLIs
CODE_DIRS = tuple(Path(inspect.getfile(m)).resolve().parent for m in (rock_susceptibility, rock_geometry, rockar_tools))
DEFAULT_CONFIG = CODE_DIRS[0].parent / "config" / "prepare_site.yaml"
HASH_FILE = ".stage_hash"
STAGES = ("discontinuities", "susceptibility", "template")


def file_digest(path: str | Path) -> str:
    """SHA-256 of a file's bytes (streamed)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


#: the code each stage runs (globs relative to the CODE_DIRS): a change re-runs the stage and the ones after it
STAGE_CODE = {
    "discontinuities": ("discontinuities/*.py", "cloud_io.py", "orientation.py", "cli_discontinuities.py"),
    "susceptibility": (
        "kinematics.py",
        "susceptibility.py",
        "kin_outputs.py",
        "orientation.py",
        "cli_susceptibility.py",
        "cli_susceptibility_tiled.py",
        "susceptibility_steps.py",
        "discontinuities/tiled.py",
    ),
    "template": ("template/*.py", "template.py", "cli_template.py"),
}


def code_digest(stage: str) -> str:
    """SHA-256 over the source files of ``stage`` (:data:`STAGE_CODE`), so updated code is not served stale."""
    h = hashlib.sha256()
    for pattern in STAGE_CODE.get(stage, ()):
        for pkg in CODE_DIRS:
            for f in sorted(pkg.glob(pattern)):
                h.update(f.relative_to(pkg).as_posix().encode())
                h.update(file_digest(f).encode())
    return h.hexdigest()


def stage_hash(stage: str, inputs: list[Path], config: Any) -> str:
    """Hash of a stage's identity: its name, format, code, input file contents and config section."""
    h = hashlib.sha256()
    h.update(f"{stage}:{STAGE_FORMAT}".encode())
    h.update(code_digest(stage).encode())
    for p in inputs:
        h.update(p.name.encode())
        h.update(file_digest(p).encode())
    h.update(json.dumps(config, sort_keys=True, default=str).encode())
    return h.hexdigest()


def is_cached(stage_dir: Path, digest: str, main_output: str) -> bool:
    f = stage_dir / HASH_FILE
    return f.is_file() and f.read_text().strip() == digest and (stage_dir / main_output).exists()


def mark_done(stage_dir: Path, digest: str) -> None:
    (stage_dir / HASH_FILE).write_text(digest + "\n")


def load_prepare_config(path: str | Path | None) -> tuple[dict[str, Any], Path]:
    """The prepare-all config and the directory its relative paths are relative to."""
    p = Path(path) if path else DEFAULT_CONFIG
    if not p.is_file():
        raise ConfigError(f"{p}: prepare config not found; pass --config YAML (see config/prepare_site.yaml)")
    data = yaml.safe_load(p.read_text()) or {}
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: expected a mapping")
    if data.get("format_version") != CONFIG_FORMAT_VERSION:
        raise FormatVersionError(
            f"{p}: format_version {data.get('format_version')!r} is not supported (expected {CONFIG_FORMAT_VERSION})"
        )
    unknown = set(data) - {"format_version", "cloud", "mesh", *STAGES}
    if unknown:
        raise ConfigError(f"{p}: unknown key(s) {sorted(unknown)}; known: cloud, mesh, {', '.join(STAGES)}")
    return data, p.resolve().parent


def _resolve(value: str | None, base: Path) -> Path | None:
    if not value:
        return None
    q = Path(value)
    return q if q.is_absolute() else (base / q).resolve()


def mesh_inputs(mesh: Path) -> list[Path]:
    """The mesh file plus its companions with the same stem (.mtl, textures) for the cache hash."""
    extra = sorted(
        q for q in mesh.parent.glob(mesh.stem + ".*") if q != mesh and q.suffix.lower() in (".mtl", ".png", ".jpg")
    )
    return [mesh, *extra]


@dataclass
class Tiling:
    """The tiled mode of both point stages (docs/corridor.md): tile size and margin [m], the Dask client, the
    shared work directory (None: a temporary one) and the LAS read chunk."""

    tile_m: float
    overlap_m: float
    client: Any
    work_dir: str | None = None
    chunk_points: int = DEFAULT_CHUNK_POINTS

    def key(self) -> dict[str, float]:
        """What of the tiling changes the outputs (part of the stage hashes)."""
        return {"tile_m": self.tile_m, "overlap_m": self.overlap_m}


def run_chain(
    cfg: dict[str, Any],
    base: Path,
    out: Path,
    cloud: Path | None = None,
    mesh: Path | None = None,
    force: bool = False,
    log: Callable[[str], None] = print,
    tiling: Tiling | None = None,
) -> dict[str, str]:
    """Run the stages; returns {stage: "ran" | "cached" | "skipped: reason"}.

    With ``tiling`` the discontinuity and susceptibility stages run tiled on Dask (a LAS/LAZ or COPC cloud).
    """
    cloud = cloud or _resolve(cfg.get("cloud"), base)
    mesh = mesh or _resolve(cfg.get("mesh"), base)
    if cloud is None or not cloud.is_file():
        raise ConfigError(
            f"cloud {cloud} not found; pass --cloud or set 'cloud' in the config (the synthetic site is "
            "bags/site/cloud.ply; create it with `rockar sim site`)"
        )
    status: dict[str, str] = {}
    check_out_dir(out)

    # 1. discontinuities
    d_dir = out / "discontinuities"
    d_cfg = cfg.get("discontinuities") or {}
    digest = stage_hash("discontinuities", [cloud], d_cfg if tiling is None else {**d_cfg, "tiled": tiling.key()})
    if not force and is_cached(d_dir, digest, "joint_sets.json"):
        status["discontinuities"] = "cached"
    else:
        dc = DiscontinuityConfig.from_dict(d_cfg, "prepare config: discontinuities")
        d_dir.mkdir(parents=True, exist_ok=True)
        if tiling is None:
            with tqdm(total=len(D_STAGES), desc="discontinuities", unit="stage", file=sys.stderr) as bar:
                result = run_pipeline(read_cloud(cloud), dc, progress=lambda _s: bar.update(1))
            write_outputs(result, d_dir)
        else:
            tiled = run_tiled(
                str(cloud),
                dc,
                tile_m=tiling.tile_m,
                overlap_m=tiling.overlap_m,
                client=tiling.client,
                work_dir=tiling.work_dir,
                chunk_points=tiling.chunk_points,
            )
            write_tiled_outputs(tiled, d_dir)
        mark_done(d_dir, digest)
        status["discontinuities"] = "ran"
    log(f"discontinuities: {status['discontinuities']} → {d_dir}")
    joint_sets = d_dir / "joint_sets.json"

    # 2. susceptibility
    s_dir = out / "susceptibility"
    s_cfg = merge_config(load_susc_defaults(None), cfg.get("susceptibility"), "prepare config: susceptibility")
    digest = stage_hash(
        "susceptibility", [cloud, joint_sets], s_cfg if tiling is None else {**s_cfg, "tiled": tiling.key()}
    )
    if not force and is_cached(s_dir, digest, "susceptibility.json"):
        status["susceptibility"] = "cached"
    elif tiling is None:
        run_from_files(cloud, joint_sets, s_dir, s_cfg)
        mark_done(s_dir, digest)
        status["susceptibility"] = "ran"
    else:
        run_tiled_susceptibility(
            cloud,
            joint_sets,
            s_dir,
            s_cfg,
            tile_m=tiling.tile_m,
            overlap_m=tiling.overlap_m,
            client=tiling.client,
            work_dir=tiling.work_dir,
            chunk_points=tiling.chunk_points,
        )
        mark_done(s_dir, digest)
        status["susceptibility"] = "ran"
    log(f"susceptibility: {status['susceptibility']} → {s_dir}")

    # 3. template
    t_dir = out / "template"
    t_cfg = cfg.get("template") or {}
    try:
        tmod = importlib.import_module("rockar_tools.cli_template")
    except ModuleNotFoundError as exc:
        if exc.name and "rockar_tools.cli_template".startswith(exc.name):
            tmod = None
        else:
            raise
    if tmod is None:
        status["template"] = "skipped: rockar_tools.cli_template is not part of this build yet"
    elif mesh is None or not mesh.is_file():
        status["template"] = f"skipped: no mesh ({mesh}); pass --mesh or set 'mesh' in the config"
    else:
        unknown = set(t_cfg) - {"kind", "config", "args"}
        if unknown:
            raise ConfigError(f"prepare config: template: unknown key(s) {sorted(unknown)}; known: kind, config, args")
        # arguments naming files are relative to the config file, like its other paths
        extra = []
        for a in t_cfg.get("args", []):
            a = str(a)
            cand = base / a
            extra.append(str(cand.resolve()) if not a.startswith("-") and cand.exists() else a)
        if t_cfg.get("kind"):
            extra = ["--kind", str(t_cfg["kind"]), *extra]
        inputs = [*mesh_inputs(mesh), joint_sets, *[Path(a) for a in extra if Path(a).is_file()]]
        segmented = d_dir / "segmented_cloud.ply"
        if segmented.is_file():
            extra = ["--segmented", str(segmented), *extra]
            inputs.append(segmented)
        tconf = _resolve(t_cfg.get("config"), base)
        if tconf is not None:
            extra = ["--config", str(tconf), *extra]
            inputs.append(tconf)
        digest = stage_hash("template", inputs, {"args": extra[:]})
        if not force and is_cached(t_dir, digest, "template.json"):
            status["template"] = "cached"
        else:
            parser = argparse.ArgumentParser(prog="rockar prepare template")
            tmod.add_arguments(parser)
            targs = parser.parse_args(
                ["--mesh", str(mesh), "--joint-sets", str(joint_sets), "--out", str(t_dir), *extra]
            )
            code = int(tmod.run(targs) or 0)
            if code != 0:
                raise RockARError(f"template stage failed with exit code {code} (see its messages above)")
            mark_done(t_dir, digest)
            status["template"] = "ran"
    log(f"template: {status['template']}" + (f" → {t_dir}" if status["template"] in ("ran", "cached") else ""))
    return status


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="YAML", help=f"chain config (default {DEFAULT_CONFIG.name})")
    parser.add_argument("--cloud", metavar="C", help="point cloud (overrides the config's 'cloud')")
    parser.add_argument("--mesh", metavar="M", help="textured mesh for the template (overrides 'mesh')")
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory")
    parser.add_argument("--force", action="store_true", help="ignore the caches and re-run every stage")
    cli_discontinuities_tiled.add_arguments(parser)


def run(args: argparse.Namespace) -> int:
    client = None
    try:
        cfg, base = load_prepare_config(args.config)
        tiling = None
        if cli_discontinuities_tiled.wants_tiled(args):
            overlap = DEFAULT_OVERLAP_M if args.overlap_m is None else args.overlap_m
            check_tiling(args.tile_m, overlap)
            if args.workers is not None and args.scheduler:
                raise ConfigError(
                    "--workers applies to the local cluster; size a remote one with its dask-worker hosts"
                )
            client = make_client(args.scheduler, args.workers, args.memory_limit)
            tiling = Tiling(args.tile_m, overlap, client, args.work_dir, args.chunk_points or DEFAULT_CHUNK_POINTS)
        run_chain(
            cfg,
            base,
            Path(args.out),
            cloud=Path(args.cloud).resolve() if args.cloud else None,
            mesh=Path(args.mesh).resolve() if args.mesh else None,
            force=args.force,
            tiling=tiling,
        )
    except (RockARError, FileNotFoundError) as exc:
        print(f"rockar prepare all: {exc}", file=sys.stderr)
        return 2
    finally:
        if client is not None:
            close_client(client, close_cluster=not args.scheduler)
    return 0
