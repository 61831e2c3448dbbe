"""The steps of ``rockar prepare susceptibility`` shared by its untiled (:mod:`rockar_tools.cli_susceptibility`) and
tiled (:mod:`rockar_tools.cli_susceptibility_tiled`) modes: parameters from the config, outward normals, the
``susceptibility.json`` content."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rock_geometry.errors import ConfigError
from rock_susceptibility.discontinuities.local_planes import local_planes
from rock_susceptibility.kin_outputs import FORMAT_VERSION
from rock_susceptibility.kinematics import JointSet, KinematicParams, SetGeometry, segment_normals
from rock_susceptibility.susceptibility import SusceptibilityParams


def params_from_config(cfg: dict[str, Any]) -> tuple[KinematicParams, SusceptibilityParams]:
    return KinematicParams(**cfg["kinematics"]), SusceptibilityParams(**cfg["susceptibility"])


def summary_dict(
    origin: NDArray[np.float64],
    source: dict[str, Any] | None,
    sets: list[JointSet],
    geom: SetGeometry,
    cfg: dict[str, Any],
    files: dict[str, str],
    figures: dict[str, str],
    stats: dict[str, Any],
) -> dict[str, Any]:
    """The ``summary.json`` content (without ``seconds``); ``stats`` its ``stats`` block."""
    return {
        "format_version": FORMAT_VERSION,
        "kind": "rockar_susceptibility",
        "origin": origin.tolist(),
        "frame": "slope",
        "source": source or {},
        "joint_sets": [
            {
                "id": s.id,
                "dip_deg": s.dip_deg,
                "dip_direction_deg": s.dip_direction_deg,
                "spacing_m": s.spacing_m,
                "persistence_m": s.persistence_m,
            }
            for s in sets
        ],
        "pairs": [
            {
                "id": pid,
                "sets": [int(i), int(j)],
                "trend_deg": float(geom.pair_trend[k]),
                "plunge_deg": float(geom.pair_plunge[k]),
                "angle_between_sets_deg": float(geom.pair_angle[k]),
            }
            for k, (pid, (i, j)) in enumerate(zip(geom.pair_ids, geom.pairs))
        ],
        "params": cfg,
        "files": files,
        "figures": figures,
        "stats": stats,
    }


def estimate_normals(
    xyz: NDArray[np.float64],
    normals_cfg: dict[str, Any],
    outward_hint: NDArray[np.float64] | None,
    status: Callable[[str], object],
) -> NDArray[np.float64]:
    """Outward normals by ``local_planes``, optionally smoothed per segment (``normals.mode``)."""
    status("normals")
    lp = local_planes(xyz, k=int(normals_cfg["k"]), eta_max=float(normals_cfg["eta_max"]), outward_hint=outward_hint)
    normals = np.asarray(lp.normal, dtype=np.float64)
    mode = normals_cfg["mode"]
    if mode == "segment":
        status("segment normals")
        normals, _ = segment_normals(xyz, normals, lp.eta, k=int(normals_cfg["k"]))
    elif mode != "local":
        raise ConfigError(f"normals.mode={mode!r} must be 'segment' or 'local'")
    return normals
