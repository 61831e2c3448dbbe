"""Shared output of ``rockar bench NAME --json PATH``: a table on stdout and a JSON file."""

from __future__ import annotations

import json
import math
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np


def _plain(value: Any) -> Any:
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return None if math.isnan(v) or math.isinf(v) else v
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_plain(v) for v in list(value)]
    return value


def percentile(values: Any, q: float) -> float:
    """The q-th percentile of ``values`` (NaN when empty)."""
    arr = np.asarray(list(values), dtype=float)
    return float(np.percentile(arr, q)) if arr.size else float("nan")


def report(results: dict[str, Any], json_path: str | None, title: str, aims: dict[str, str] | None = None) -> None:
    """Print ``results`` as a table (with the aim of each key, if given) and write them as JSON.

    The JSON holds the result keys at top level plus a ``_meta`` entry (machine,
    date) so the keys named by the issues stay exactly as they are.
    """
    aims = aims or {}
    plain = _plain(results)
    width = max([len(k) for k in plain] + [10])
    print(f"\n{title}")
    print("-" * (width + 40))
    for key, value in plain.items():
        shown = f"{value:.4g}" if isinstance(value, float) else str(value)
        aim = aims.get(key, "")
        print(f"{key:<{width}}  {shown:>14}  {aim}")
    print("-" * (width + 40))
    if json_path:
        out = dict(plain)
        out["_meta"] = {
            "bench": title,
            "machine": platform.machine(),
            "python": platform.python_version(),
            "cpus": __import__("os").cpu_count(),
            "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps(out, indent=2) + "\n")
        print(f"wrote {json_path}")


def add_json_argument(parser: Any) -> None:
    """The ``--json PATH`` option every bench has."""
    parser.add_argument("--json", metavar="PATH", help="write the results as JSON to PATH")
