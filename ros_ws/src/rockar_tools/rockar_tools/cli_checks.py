"""Up-front checks of ``rockar prepare`` arguments: fail in a second with the file and the fix, not after the run.

Each function raises :class:`rock_geometry.errors.ConfigError` (a :class:`RockARError`) whose message names
the option, the value and what to do; the CLIs print it as one line and exit 2.
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

from rock_geometry.errors import ConfigError


def check_out_dir(path: str | os.PathLike[str], option: str = "--out") -> Path:
    """``path`` as an output directory that exists (created) and is writable; raises ConfigError otherwise."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{option} {out}: exists and is not a directory; give a directory (it is created if missing)")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as exc:
        raise ConfigError(
            f"{option} {out}: cannot write there ({exc.strerror or exc}); choose a directory you can write to"
        ) from None
    return out


def check_positive(value: float | None, option: str, unit: str = "m") -> None:
    """``value`` is None or a finite number > 0."""
    if value is not None and not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{option} {value}: must be a finite number > 0 [{unit}]")


def parse_orientation(text: str, option: str = "--seed-set") -> list[float]:
    """``"DIP/DIPDIR"`` in degrees as ``[dip, dip_direction]``: dip in [0, 90], dip direction in [0, 360]."""
    try:
        dip, dd = (float(v) for v in text.split("/"))
    except ValueError:
        raise ConfigError(f"{option} {text!r}: expected DIP/DIPDIR in degrees, e.g. 80/120") from None
    if not (math.isfinite(dip) and 0.0 <= dip <= 90.0):
        raise ConfigError(f"{option} {text!r}: dip {dip:g} must be within 0–90 degrees, e.g. 80/120")
    if not (math.isfinite(dd) and 0.0 <= dd <= 360.0):
        raise ConfigError(f"{option} {text!r}: dip direction {dd:g} must be within 0–360 degrees, e.g. 80/120")
    return [dip, dd]
