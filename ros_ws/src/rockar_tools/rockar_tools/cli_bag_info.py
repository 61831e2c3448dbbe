"""``rockar bag info BAG``: topics, types, counts, QoS, duration, size and files of a bag."""

from __future__ import annotations

import argparse
import json
import sys
from datetime import UTC, datetime
from typing import Any

from rock_tracking.bag.errors import BagError
from rock_tracking.bag.reader import BagReader, open_bag


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="bag directory or .mcap file")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument(
        "--truncated", action="store_true", help="also summarise a bag cut short or corrupt (reads its intact chunks)"
    )
    parser.add_argument(
        "--verify",
        action="store_true",
        help="read every chunk and check its CRC; exit 2 naming what is unreadable (offsets, chunks, messages)",
    )


def summary(bag: BagReader) -> dict[str, Any]:
    """A plain-dict summary of an open :class:`~rock_tracking.bag.reader.BagReader`."""
    return {
        "path": str(bag.path),
        "files": [{"path": f.name, "bytes": f.stat().st_size} for f in bag.files],
        "size_bytes": bag.size_bytes,
        "start_ns": bag.start_ns,
        "end_ns": bag.end_ns,
        "duration_s": bag.duration_ns / 1e9,
        "message_count": bag.message_count,
        "truncated": bag.truncated,
        "topics": [
            {
                "name": t.name,
                "type": t.msgtype,
                "count": t.count,
                "qos": None if t.qos is None else f"{t.qos.reliability}/{t.qos.durability}/depth {t.qos.depth}",
            }
            for t in sorted(bag.topic_info.values(), key=lambda t: t.name)
        ],
    }


def _fmt_time(ns: int) -> str:
    return datetime.fromtimestamp(ns / 1e9, tz=UTC).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3] + " UTC"


def run(args: argparse.Namespace) -> int:
    try:
        bag = open_bag(args.bag, allow_truncated=args.truncated, verify=args.verify)
    except BagError as exc:
        print(f"rockar bag info: {exc}", file=sys.stderr)
        return 2
    s = summary(bag)
    if args.verify:
        s["verified"] = {f.name: bag.scan(f).healthy for f in bag.files}
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    print(f"bag:       {s['path']}{'  (TRUNCATED: run rockar bag repair)' if s['truncated'] else ''}")
    print(f"files:     {len(s['files'])}  ({s['size_bytes'] / 1e6:.1f} MB)")
    for f in s["files"]:
        print(f"           {f['path']}  {f['bytes'] / 1e6:.1f} MB")
    if s["message_count"]:
        print(f"start:     {_fmt_time(s['start_ns'])}")
        print(f"end:       {_fmt_time(s['end_ns'])}")
    print(f"duration:  {s['duration_s']:.3f} s")
    print(f"messages:  {s['message_count']}")
    width = max([len(t["name"]) for t in s["topics"]] + [5])
    print("topics:")
    for t in s["topics"]:
        rate = t["count"] / s["duration_s"] if s["duration_s"] > 0 else 0.0
        print(f"  {t['name']:<{width}}  {t['type']:<34} {t['count']:>8} msgs  {rate:7.1f} Hz  {t['qos'] or '-'}")
    if args.verify:
        for f in bag.files:
            scan = bag.scan(f)
            state = "every chunk intact (CRC checked)" if scan.healthy else "DAMAGED"
            print(f"verify:    {f.name}: {scan.chunks} chunks, {scan.message_count} messages, {state}")
            for r in scan.lost:
                print(f"           lost {r.describe()}")
    return 0
