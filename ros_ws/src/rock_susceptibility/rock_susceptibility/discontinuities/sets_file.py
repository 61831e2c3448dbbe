"""Reading ``joint_sets.json`` back (format_version 1): json and pathlib only.

Its readers (the field view's tap query and notes) need none of what writing it needs (the pipeline, numba's
kernels, matplotlib's colours): 115 MB more in the field view node when this lived in :mod:`.outputs`
(measured). :mod:`.outputs` re-exports the names.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from rock_geometry.errors import FormatVersionError, RockARError

SUPPORTED_VERSIONS = (1,)


class JointSetsError(RockARError, ValueError):
    """``joint_sets.json`` is malformed (missing keys, wrong types)."""


_SET_KEYS = ("id", "dip_deg", "dip_direction_deg", "fisher_k", "share", "spacing_m", "persistence_m")
_PLANE_KEYS = ("id", "set_id", "dip_deg", "dip_direction_deg", "centroid", "normal", "points", "area_m2")


def load_joint_sets(path: str | Path) -> dict[str, Any]:
    """Read and check ``joint_sets.json``.

    Returns:
        The parsed mapping (``origin`` as a list of 3 floats; missing optional numbers are None).

    Raises:
        FormatVersionError: ``format_version`` missing or not in :data:`SUPPORTED_VERSIONS`.
        JointSetsError: unreadable JSON or missing required keys.
    """
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise JointSetsError(f"{p}: cannot read joint sets JSON ({exc})") from exc
    if not isinstance(data, dict):
        raise JointSetsError(f"{p}: expected a JSON object, got {type(data).__name__}")
    if "format_version" not in data:
        raise FormatVersionError(f"{p}: no format_version; regenerate with 'rockar prepare discontinuities'")
    if data["format_version"] not in SUPPORTED_VERSIONS:
        raise FormatVersionError(
            f"{p}: format_version {data['format_version']!r} is not supported (supported: {SUPPORTED_VERSIONS})"
        )
    for key in ("origin", "joint_sets", "planes"):
        if key not in data:
            raise JointSetsError(f"{p}: missing key {key!r}")
    if not (isinstance(data["origin"], list) and len(data["origin"]) == 3):
        raise JointSetsError(f"{p}: origin must be [x, y, z], got {data['origin']!r}")
    for i, s in enumerate(data["joint_sets"]):
        missing = [k for k in _SET_KEYS if k not in s]
        if missing:
            raise JointSetsError(f"{p}: joint_sets[{i}] lacks {missing}")
    ids = {s["id"] for s in data["joint_sets"]}
    for i, pl in enumerate(data["planes"]):
        missing = [k for k in _PLANE_KEYS if k not in pl]
        if missing:
            raise JointSetsError(f"{p}: planes[{i}] lacks {missing}")
        if pl["set_id"] not in ids:
            raise JointSetsError(f"{p}: planes[{i}] refers to unknown set {pl['set_id']!r}")
    return data
