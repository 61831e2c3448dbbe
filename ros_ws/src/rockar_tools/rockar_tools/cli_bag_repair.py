"""``rockar bag repair BAG``: make a damaged bag (cut short, or corrupt on disk) readable again; say what was lost.

Every chunk is read and CRC checked; a damaged file is rewritten with all its intact chunks (also those
after a corrupt stretch). The originals are kept as ``<name>.mcap.broken`` unless ``--in-place``.
"""

from __future__ import annotations

import argparse
import sys

from rock_tracking.bag.errors import BagError
from rock_tracking.bag.reader import open_bag
from rock_tracking.bag.repair import repair_bag


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="bag directory or .mcap file")
    parser.add_argument(
        "--in-place",
        action="store_true",
        help="do not keep the damaged originals (by default each is kept as <name>.mcap.broken)",
    )


def _fmt_lost(n: int | None) -> str:
    return "an unknown number of messages" if n is None else f"{n} messages"


def run(args: argparse.Namespace) -> int:
    try:
        report = repair_bag(args.bag, in_place=args.in_place, progress=sys.stderr.isatty())
        bag = open_bag(args.bag, verify=True)
    except BagError as exc:
        print(f"rockar bag repair: {exc}", file=sys.stderr)
        return 2
    for f in report.files:
        if f.status == "ok":
            print(f"{f.path}: ok, {f.messages} messages, every chunk intact")
            continue
        line = f"{f.path}: {f.status}, {f.messages} messages kept; lost {_fmt_lost(f.lost_messages)}"
        line += f" in {f.lost_bytes} bytes"
        if f.kept_as:
            line += f" (original kept as {f.kept_as})"
        print(line)
        for r in f.lost:
            print(f"  lost {r.describe()}")
    if report.metadata_written:
        print("metadata.yaml rebuilt")
    if not report.repaired:
        print("nothing to repair: every chunk of every file read back intact")
    print(
        f"{args.bag}: {bag.message_count} messages readable over {bag.duration_ns / 1e9:.3f} s; "
        f"{_fmt_lost(report.lost_messages)} and {report.lost_bytes} bytes lost"
    )
    return 0
