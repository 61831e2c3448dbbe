"""``rockar security``: what protects the graph's DDS traffic in this build, and in which mode it runs.

The Fast DDS library shipped in the ROS 2 Jazzy wheels is built without DDS
Security: it has none of the builtin plugins (``PKI-DH`` authentication,
``Access-Permissions`` access control, ``AES-GCM-GMAC`` cryptography) and logs
"security is disabled" when a peer offers security tokens. So RockAR protects
the graph by *not exposing it*: the field default keeps discovery on localhost
and binds the UDP transport to the loopback interface; remote viewing is an
explicit opt-in (README, "Security"). :func:`dds_security_available` checks
the library, so a rebuilt Fast DDS with security would be reported.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from rock_msgs_py import rosenv

SECURITY_PLUGINS = (b"PKI-DH", b"Access-Permissions", b"AES-GCM-GMAC")


def fastdds_library() -> Path | None:
    """The libfastrtps shared object of this environment (or None)."""
    libs = sorted((Path(sys.prefix) / "lib").glob("libfastrtps.so.*"), key=lambda p: len(p.name))
    return libs[-1] if libs else None


def dds_security_available(lib: Path | None = None) -> dict[str, bool]:
    """Which builtin DDS Security plugins the Fast DDS library contains (by their plugin names)."""
    lib = lib or fastdds_library()
    if lib is None:
        return {name.decode(): False for name in SECURITY_PLUGINS}
    data = lib.read_bytes()
    return {name.decode(): name in data for name in SECURITY_PLUGINS}


def status(environ: dict[str, str] | None = None) -> dict[str, object]:
    env = rosenv.ros_environment(environ if environ is not None else dict(os.environ))
    plugins = dds_security_available()
    remote = rosenv.remote_requested(env)
    return {
        "fastdds_library": str(fastdds_library()),
        "dds_security_plugins": plugins,
        "dds_security": all(plugins.values()),
        "mode": "remote (opt-in)" if remote else "field (loopback only)",
        "ROS_DOMAIN_ID": env.get("ROS_DOMAIN_ID", "0"),
        "ROS_AUTOMATIC_DISCOVERY_RANGE": env["ROS_AUTOMATIC_DISCOVERY_RANGE"],
        "ROS_STATIC_PEERS": env.get("ROS_STATIC_PEERS", ""),
        "FASTRTPS_DEFAULT_PROFILES_FILE": env["FASTRTPS_DEFAULT_PROFILES_FILE"],
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print the status as JSON")


def run(args: argparse.Namespace) -> int:
    st = status()
    if args.json:
        print(json.dumps(st, indent=2))
        return 0
    for key, value in st.items():
        print(f"{key:32} {value}")
    if not st["dds_security"]:
        print(
            "\nThis Fast DDS build has no DDS Security: traffic cannot be authenticated or encrypted.\n"
            "The field default keeps every topic on this machine. Remote viewing (ROCKAR_REMOTE=1,\n"
            "ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET or ROS_STATIC_PEERS=<viewer ip>) exposes the graph, readable\n"
            "and writable, to anyone on that network who uses the same domain: use it on a network you trust."
        )
    return 0
