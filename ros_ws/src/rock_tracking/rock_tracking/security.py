"""``rockar security``: what this build protects, what the effective Fast DDS profile exposes, and — for a
running graph — which sockets its processes really have open.

The Fast DDS library shipped in the ROS 2 Jazzy wheels is built without DDS Security: it has none of
the builtin plugins (``PKI-DH`` authentication, ``Access-Permissions`` access control, ``AES-GCM-GMAC``
cryptography) and logs "security is disabled" when a peer offers security tokens. So RockAR protects
the graph by *not exposing it* (docs/security.md):

- :func:`profile_exposure` parses the XML profile ``FASTRTPS_DEFAULT_PROFILES_FILE`` points at (the one
  Fast DDS loads) and says which interfaces its UDP / TCP transports listen on; a profile that listens
  everywhere (no interface whitelist, builtin transports on) is reported as such, whatever the mode;
- :func:`process_sockets` reads the kernel's tables (``/proc/PID/fd`` socket inodes, ``/proc/PID/net/
  {udp,udp6,tcp,tcp6}``) for the processes of a running graph (``--pid``, or ``--domain``: every process
  of this user with that ``ROS_DOMAIN_ID`` that has Fast DDS loaded) and lists every socket bound to a
  non-loopback address.

:func:`dds_security_available` checks the library, so a rebuilt Fast DDS with security would be reported.
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import os
import socket
import struct
import sys
import xml.etree.ElementTree as ET
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from rock_msgs_py import rosenv

SECURITY_PLUGINS = (b"PKI-DH", b"Access-Permissions", b"AES-GCM-GMAC")
_NS = "{http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles}"
_LOOPBACK_NAMES = {"lo", "localhost"}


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


def _is_loopback(addr: str) -> bool:
    if addr in _LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(addr).is_loopback
    except ValueError:
        return False  # an interface name other than lo, or garbage: not loopback


def _strip(tag: str) -> str:
    return tag[len(_NS) :] if tag.startswith(_NS) else tag


def _find(el: ET.Element, path: str) -> list[ET.Element]:
    """Elements at a slash-separated ``path`` below ``el``, with or without the Fast DDS XML namespace."""
    out = [el]
    for part in path.split("/"):
        out = [c for e in out for c in e if _strip(c.tag) == part]
    return out


def _text(el: ET.Element | None) -> str:
    return (el.text or "").strip() if el is not None else ""


@dataclass
class ProfileExposure:
    """What a Fast DDS profile makes the participants listen on.

    ``listens``: per network transport, ``"loopback"`` or what it is open to (``"every interface"``, or
    the non-loopback whitelist entries); ``loopback_only``: no transport listens beyond loopback;
    ``problem``: why the profile could not be read ("" = read)."""

    path: str
    profile: str
    listens: dict[str, str]
    loopback_only: bool
    problem: str = ""


def profile_exposure(path: str | None) -> ProfileExposure:
    """Parse the Fast DDS XML profile at ``path`` (None: Fast DDS's defaults) and say what it exposes."""
    if not path:
        return ProfileExposure("", "(Fast DDS defaults)", {"builtin UDPv4": "every interface"}, False)
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        return ProfileExposure(path, "", {}, False, f"cannot read the profile ({exc}): exposure unknown")
    participants = _find(root, "profiles/participant") + [e for e in root if _strip(e.tag) == "participant"]
    default = next((p for p in participants if p.get("is_default_profile", "").lower() == "true"), None)
    if default is None:
        return ProfileExposure(path, "(none is_default_profile)", {"builtin UDPv4": "every interface"}, False)
    descriptors = {
        _text(next(iter(_find(d, "transport_id")), None)): d
        for d in _find(root, "profiles/transport_descriptors/transport_descriptor")
        + _find(root, "transport_descriptors/transport_descriptor")
    }
    listens: dict[str, str] = {}
    builtin = _text(next(iter(_find(default, "rtps/useBuiltinTransports")), None)).lower()
    if builtin != "false":
        listens["builtin UDPv4"] = "every interface"
    for tid_el in _find(default, "rtps/userTransports/transport_id"):
        tid = _text(tid_el)
        desc = descriptors.get(tid)
        if desc is None:
            listens[tid] = f"unknown (no transport_descriptor {tid!r} in the file)"
            continue
        kind = _text(next(iter(_find(desc, "type")), None)).upper()
        if kind == "SHM":
            continue  # shared memory: processes on this machine only
        allowed = [_text(a) for a in _find(desc, "interfaceWhiteList/address")]
        allowed += [_text(a) for a in _find(desc, "interfaceWhiteList/interface")]
        allowed += [_text(a) for a in _find(desc, "interfaces/allowlist/interface")]
        if not allowed:
            listens[f"{tid} ({kind})"] = "every interface"
        elif all(_is_loopback(a) for a in allowed):
            listens[f"{tid} ({kind})"] = "loopback"
        else:
            listens[f"{tid} ({kind})"] = ", ".join(a for a in allowed if not _is_loopback(a))
    return ProfileExposure(
        path, default.get("profile_name", ""), listens, all(v == "loopback" for v in listens.values())
    )


@dataclass
class SocketInfo:
    pid: int
    proto: str  # udp | udp6 | tcp | tcp6
    address: str
    port: int

    @property
    def scope(self) -> str:
        """``loopback``, ``multicast group``, ``every interface`` or ``interface`` (a host address)."""
        ip = ipaddress.ip_address(self.address)
        if ip.is_loopback:
            return "loopback"
        if ip.is_multicast:
            return "multicast group"
        if ip.is_unspecified:
            return "every interface"
        return "interface"


def _hex_ip(text: str) -> str:
    if len(text) == 8:
        return socket.inet_ntop(socket.AF_INET, struct.pack("<I", int(text, 16)))
    words = b"".join(struct.pack("<I", int(text[i : i + 8], 16)) for i in range(0, 32, 8))
    return socket.inet_ntop(socket.AF_INET6, words)


def _socket_table(path: Path) -> dict[int, tuple[str, int, str]]:
    """``{inode: (local address, local port, state hex)}`` of one ``/proc/.../net/{udp,tcp}[6]`` table."""
    out: dict[int, tuple[str, int, str]] = {}
    try:
        lines = path.read_text().splitlines()[1:]
    except OSError:
        return out
    for line in lines:
        f = line.split()
        if len(f) < 10:
            continue
        host, _, port = f[1].partition(":")
        out[int(f[9])] = (_hex_ip(host), int(port, 16), f[3])
    return out


def process_sockets(pid: int, proc: Path = Path("/proc")) -> list[SocketInfo]:
    """The UDP sockets and listening TCP sockets process ``pid`` holds, from the kernel's tables."""
    inodes: set[int] = set()
    try:
        for fd in (proc / str(pid) / "fd").iterdir():
            try:
                target = os.readlink(fd)
            except OSError:
                continue
            if target.startswith("socket:["):
                inodes.add(int(target[8:-1]))
    except OSError:
        return []
    out = []
    for proto in ("udp", "udp6", "tcp", "tcp6"):
        for inode, (addr, port, state) in _socket_table(proc / str(pid) / "net" / proto).items():
            if inode in inodes and (proto.startswith("udp") or state == "0A"):  # 0A = TCP LISTEN
                out.append(SocketInfo(pid, proto, addr, port))
    return sorted(out, key=lambda s: (s.proto, s.address, s.port))


def graph_pids(domain: int, proc: Path = Path("/proc")) -> list[int]:
    """Processes of this user whose environment has ``ROS_DOMAIN_ID=domain`` and that have Fast DDS loaded."""
    out = []
    for d in proc.iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            environ = (d / "environ").read_bytes().split(b"\0")
            if f"ROS_DOMAIN_ID={domain}".encode() not in environ:
                continue
            if b"libfastrtps" not in (d / "maps").read_bytes():
                continue
        except OSError:
            continue
        out.append(int(d.name))
    return sorted(out)


def exposure(pids: list[int]) -> dict[str, Any]:
    """Per process, its sockets bound beyond loopback (``exposed``) and how many are loopback-only."""
    procs: dict[str, Any] = {}
    for pid in pids:
        socks = process_sockets(pid)
        try:
            name = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")[:120]
        except OSError:
            name = "?"
        procs[str(pid)] = {
            "command": name.strip(),
            "loopback_sockets": sum(s.scope == "loopback" for s in socks),
            "exposed": [asdict(s) | {"scope": s.scope} for s in socks if s.scope != "loopback"],
        }
    return {"processes": procs, "exposed_sockets": sum(len(p["exposed"]) for p in procs.values())}


def status(environ: dict[str, str] | None = None) -> dict[str, Any]:
    """The build's DDS Security, the mode, and what the effective profile exposes."""
    env = rosenv.ros_environment(environ if environ is not None else dict(os.environ))
    plugins = dds_security_available()
    mode = rosenv.network_mode(env)
    prof = profile_exposure(env.get(rosenv.PROFILE))
    if not mode.remote and prof.loopback_only:
        summary = "field (loopback only)"
    elif not mode.remote:
        summary = "field requested, but the effective profile is NOT loopback only: " + (
            prof.problem or "; ".join(f"{k} listens on {v}" for k, v in prof.listens.items() if v != "loopback")
        )
    else:
        summary = f"remote viewing (opt-in: {mode.reason}); the profile listens on " + (
            prof.problem or "; ".join(f"{k}: {v}" for k, v in prof.listens.items())
        )
    return {
        "fastdds_library": str(fastdds_library()),
        "dds_security_plugins": plugins,
        "dds_security": all(plugins.values()),
        "mode": summary,
        "mode_decided_by": mode.reason,
        "profile_loopback_only": prof.loopback_only,
        "profile_listens": prof.listens,
        "ROS_DOMAIN_ID": env.get("ROS_DOMAIN_ID", "0"),
        "ROS_AUTOMATIC_DISCOVERY_RANGE": env[rosenv.RANGE],
        "ROS_STATIC_PEERS": env.get("ROS_STATIC_PEERS", ""),
        "FASTRTPS_DEFAULT_PROFILES_FILE": env.get(rosenv.PROFILE, ""),
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print the status as JSON")
    parser.add_argument(
        "--pid", type=int, action="append", default=[], help="also list the real sockets of this process (repeat)"
    )
    parser.add_argument(
        "--domain",
        type=int,
        default=None,
        help="also list the real sockets of every process of this user running Fast DDS in this ROS_DOMAIN_ID",
    )


def run(args: argparse.Namespace) -> int:
    st = status()
    pids = list(args.pid)
    if args.domain is not None:
        pids += [p for p in graph_pids(args.domain) if p not in pids]
    if pids:
        st["sockets"] = exposure(pids)
    if args.json:
        print(json.dumps(st, indent=2))
        return 0
    for key, value in st.items():
        if key != "sockets":
            print(f"{key:32} {value}")
    if pids:
        socks = st["sockets"]
        print(f"\nsockets of {len(pids)} process(es): {socks['exposed_sockets']} bound beyond loopback")
        for pid, p in socks["processes"].items():
            print(f"  {pid} {p['command'][:60]}: {p['loopback_sockets']} loopback")
            for s in p["exposed"]:
                print(f"      EXPOSED {s['proto']} {s['address']}:{s['port']} ({s['scope']})")
    if not st["dds_security"]:
        print(
            "\nThis Fast DDS build has no DDS Security: traffic cannot be authenticated or encrypted.\n"
            "The field default keeps every socket on loopback. Remote viewing (ROCKAR_REMOTE=1,\n"
            "ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET or ROS_STATIC_PEERS=<viewer ip>) exposes the graph, readable\n"
            "and writable, to anyone on that network who uses the same domain: use it on a network you trust."
        )
    return 0
