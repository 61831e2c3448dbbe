"""``rockar record``: run the ``bag_recorder`` node in this process until Ctrl-C / SIGTERM (or a limit)."""

from __future__ import annotations

import argparse

from rock_tracking.nodes.recorder import main


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("topics", nargs="*", help="topics to record (relative names resolve in the namespace)")
    parser.add_argument("-a", "--all", action="store_true", help="record every topic (minus --exclude)")
    parser.add_argument("-o", "--output", default="", help="bag directory to create (default rockar_<date>_<time>)")
    parser.add_argument("--exclude", default=None, help="regex of absolute topic names not to record with --all")
    parser.add_argument("--split-size", type=float, default=0.0, metavar="MB", help="split files at this size")
    parser.add_argument("--split-duration", type=float, default=0.0, metavar="S", help="split files after S seconds")
    parser.add_argument("--compression", choices=["none", "zstd"], default="none", help="MCAP chunk compression")
    parser.add_argument("--max-queue-mb", type=float, default=1024.0, help="memory bound of the write queue [MB]")
    parser.add_argument("--max-duration", type=float, default=0.0, metavar="S", help="stop after S seconds")
    parser.add_argument("--max-messages", type=int, default=0, help="stop after this many messages")
    parser.add_argument("--params-file", default=None, help="a ROS params YAML for bag_recorder (CLI flags win)")
    parser.add_argument(
        "--ros-args",
        dest="ros_args",
        nargs=argparse.REMAINDER,
        default=[],
        help="extra ROS arguments (remappings, -p name:=value)",
    )


def ros_arguments(args: argparse.Namespace) -> list[str]:
    """The node's ``--ros-args`` for the parsed command line."""
    out = ["--ros-args"]
    if args.params_file:
        out += ["--params-file", args.params_file]
    params = {
        "output": args.output,
        "all": "true" if args.all else "false",
        "split_size_mb": float(args.split_size),
        "split_duration_s": float(args.split_duration),
        "compression": args.compression,
        "max_queue_mb": float(args.max_queue_mb),
        "max_duration_s": float(args.max_duration),
        "max_messages": int(args.max_messages),
    }
    if args.topics:
        params["topics"] = "[" + ", ".join(f"'{t}'" for t in args.topics) + "]"
    if args.exclude is not None:
        params["exclude_regex"] = f"'{args.exclude}'"
    for key, value in params.items():
        if key == "output" and not value:
            continue
        out += ["-p", f"{key}:={value}"]
    extra = [a for a in args.ros_args if a != "--ros-args"]
    return out + extra


def run(args: argparse.Namespace) -> int:
    if not args.topics and not args.all:
        print("rockar record: give topics to record or --all")
        return 2

    return main(["rockar_record", *ros_arguments(args)])
