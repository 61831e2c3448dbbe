"""``rockar play BAG``: run the ``bag_player`` node in this process; exits 0 at the end of the bag."""

from __future__ import annotations

import argparse
import sys

from rock_tracking.bag.errors import BagError
from rock_tracking.bag.reader import open_bag
from rock_tracking.nodes.player import main


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="bag directory (with metadata.yaml) or .mcap file")
    parser.add_argument("-r", "--rate", type=float, default=1.0, help="speed factor (2 = twice as fast)")
    parser.add_argument("--start-offset", type=float, default=0.0, metavar="S", help="start S seconds into the bag")
    parser.add_argument("-l", "--loop", action="store_true", help="start again at the end")
    parser.add_argument("--topics", nargs="+", default=[], help="topics to play (default: all)")
    parser.add_argument("--remap", nargs="+", default=[], metavar="FROM:=TO", help="rename published topics")
    parser.add_argument(
        "--no-decode-compressed",
        dest="decode_compressed",
        action="store_false",
        help="do not republish .../compressed images decoded as sensor_msgs/Image",
    )
    parser.add_argument(
        "--clock",
        nargs="?",
        type=float,
        const=100.0,
        default=None,
        metavar="HZ",
        help="publish /clock at HZ (default 100) for use_sim_time",
    )
    parser.add_argument(
        "--wait-for-subscribers",
        type=int,
        default=0,
        metavar="N",
        help="wait until the played topics have N matched subscriptions in total",
    )
    parser.add_argument("--wait-timeout", type=float, default=30.0, metavar="S", help="give up waiting after S")
    parser.add_argument(
        "--realtime",
        type=int,
        default=0,
        metavar="PRIO",
        help="SCHED_FIFO priority of the timing thread (precise replay on a loaded machine; root)",
    )
    parser.add_argument("--params-file", default=None, help="a ROS params YAML for bag_player (CLI flags win)")
    parser.add_argument("--ros-args", dest="ros_args", nargs=argparse.REMAINDER, default=[], help="extra ROS arguments")


def _list(items: list[str]) -> str:
    return "[" + ", ".join(f"'{t}'" for t in items) + "]"


def ros_arguments(args: argparse.Namespace) -> list[str]:
    """The node's ``--ros-args`` for the parsed command line."""
    out = ["--ros-args"]
    if args.params_file:
        out += ["--params-file", args.params_file]
    params: dict[str, object] = {
        "bag": f"'{args.bag}'",
        "rate": float(args.rate),
        "start_offset_s": float(args.start_offset),
        "loop": "true" if args.loop else "false",
        "decode_compressed": "true" if args.decode_compressed else "false",
        "clock": "true" if args.clock else "false",
        "wait_for_subscribers": int(args.wait_for_subscribers),
        "wait_timeout_s": float(args.wait_timeout),
        "realtime_priority": int(args.realtime),
    }
    if args.clock:
        params["clock_rate_hz"] = float(args.clock)
    if args.topics:
        params["topics"] = _list(args.topics)
    if args.remap:
        params["remap"] = _list(args.remap)
    for key, value in params.items():
        out += ["-p", f"{key}:={value}"]
    return out + [a for a in args.ros_args if a != "--ros-args"]


def run(args: argparse.Namespace) -> int:
    try:
        open_bag(args.bag, verify=True)  # fail early with a clear message: also every chunk's CRC
    except BagError as exc:
        print(f"rockar play: {exc}", file=sys.stderr)
        return 2

    return main(["rockar_play", *ros_arguments(args)])
