"""``rockar bench table``: regenerate the Markdown tables of the bench JSONs without re-running a bench."""

from __future__ import annotations

import argparse
from pathlib import Path

from rock_msgs_py import benchutil

DEFAULT_DIR = Path(__file__).resolve().parents[4] / "docs" / "bench"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``rockar bench table``."""
    parser.add_argument("--dir", type=Path, default=DEFAULT_DIR, help="directory of NAME.json files (docs/bench)")
    parser.add_argument("--check", action="store_true", help="write nothing; exit 1 if a table is out of date")


def run(args: argparse.Namespace) -> int:
    """Write (or with ``--check`` compare) every ``NAME.md`` and the index ``README.md``."""
    directory: Path = args.dir
    if not directory.is_dir():
        print(f"rockar bench table: {directory} is not a directory; pass --dir with the folder of the bench JSONs")
        return 2
    stale = []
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
