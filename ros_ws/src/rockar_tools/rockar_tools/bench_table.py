"""``rockar bench table``: regenerate the Markdown tables of the bench JSONs without re-running a bench.

A JSON written before the aims were recorded (no ``_meta.aims``) gets the ``AIMS`` of its bench module
(found by the file name or the ``rockar bench NAME`` title), so its table shows them too.
"""

from __future__ import annotations

import argparse
import importlib
import json
from pathlib import Path

from rockar_tools import benchutil
from rockar_tools.cli import COMMANDS

DEFAULT_DIR = Path(__file__).resolve().parents[4] / "docs" / "bench"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``rockar bench table``."""
    parser.add_argument("--dir", type=Path, default=DEFAULT_DIR, help="directory of NAME.json files (docs/bench)")
    parser.add_argument("--check", action="store_true", help="write nothing; exit 1 if a table is out of date")


def module_aims(json_path: Path, meta: dict[str, object]) -> dict[str, str] | None:
    """The ``AIMS`` of the bench that wrote ``json_path`` (``view_run2.json`` → ``rockar bench view``), or None."""
    benches = COMMANDS["bench"]
    assert isinstance(benches, dict)
    title = str(meta.get("bench", ""))
    names = [title.removeprefix("rockar bench ").split()[0]] if title.startswith("rockar bench ") else []
    names += [json_path.stem, json_path.stem.split("_")[0]]
    for name in names:
        leaf = benches.get(name)
        if isinstance(leaf, tuple):
            aims = getattr(importlib.import_module(leaf[0]), "AIMS", None)
            return dict(aims) if isinstance(aims, dict) else None
    return None


def missing_aims(directory: Path) -> dict[Path, dict[str, str]]:
    """Per JSON without ``_meta.aims``, the aims its bench module states (those with a module ``AIMS``)."""
    out = {}
    for path in sorted(directory.glob("*.json")):
        meta = json.loads(path.read_text()).get("_meta") or {}
        if "aims" not in meta:
            aims = module_aims(path, meta)
            if aims is not None:
                out[path] = aims
    return out


def run(args: argparse.Namespace) -> int:
    """Write (or with ``--check`` compare) every ``NAME.md`` and the index ``README.md``."""
    directory: Path = args.dir
    if not directory.is_dir():
        print(f"rockar bench table: {directory} is not a directory; pass --dir with the folder of the bench JSONs")
        return 2
    stale: list[Path] = []
    for path, aims in missing_aims(directory).items():
        if args.check:
            stale.append(path)
            continue
        data = json.loads(path.read_text())
        data.setdefault("_meta", {})["aims"] = aims
        path.write_text(json.dumps(data, indent=2, ensure_ascii=False) + "\n")
        print(f"wrote the aims of its bench into {path}")
    for path, text in benchutil.tables_for(directory).items():
        if path.exists() and path.read_text() == text:
            continue
        if args.check:
            stale.append(path)
        else:
            path.write_text(text)
            print(f"wrote {path}")
    if stale:
        print("out of date (run `rockar bench table`): " + ", ".join(str(p) for p in stale))
        return 1
    return 0
