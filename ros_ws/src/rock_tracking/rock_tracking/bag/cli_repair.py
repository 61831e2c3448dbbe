"""``rockar bag repair BAG``: make a bag cut short readable again and report what was lost."""

from __future__ import annotations

import argparse
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="bag directory or .mcap file")
    parser.add_argument("--backup", action="store_true", help="keep each broken original as <name>.mcap.broken")


def run(args: argparse.Namespace) -> int:
    from rock_tracking.bag.errors import BagError
    from rock_tracking.bag.reader import open_bag
    from rock_tracking.bag.repair import repair_bag

    try:
        report = repair_bag(args.bag, backup=args.backup, progress=sys.stderr.isatty())
        bag = open_bag(args.bag)
    except BagError as exc:
        print(f"rockar bag repair: {exc}", file=sys.stderr)
        return 2
    for f in report.files:
        line = f"{f.path}: {f.status}, {f.messages} messages"
        if f.status != "ok":
            line += f", {f.lost_bytes} bytes unreadable after the last complete chunk"
            if f.error:
                line += f" ({f.error})"
        print(line)
    if report.metadata_written:
        print("metadata.yaml rebuilt")
    if not report.repaired:
        print("nothing to repair")
    lost = report.lost_bytes
    print(
        f"{args.bag}: {bag.message_count} messages readable over {bag.duration_ns / 1e9:.3f} s; "
        f"{lost} bytes lost (the chunk open when recording stopped)"
    )
    return 0
