"""Message definitions and QoS text for rosbag2-compatible MCAP (no rclpy).

rosbag2 stores, for every topic, a ``ros2msg`` schema: the type's own ``.msg``
text followed by one block per nested type, each introduced by a line of 80
``=`` and ``MSG: pkg/Type``.  We build the same text from the ``.msg`` files the
ROS wheels install under ``<prefix>/share/<pkg>/msg/`` (found through
``ament_index_python``, so ``AMENT_PREFIX_PATH`` must be set — see
:func:`rock_msgs_py.rosenv.apply`), parsing field types with
``rosidl_adapter.parser``.  When a package is not in the index, rosbags'
Jazzy typestore supplies the text instead.

QoS profiles are written as the YAML list rosbag2 (metadata version 9) puts in
``offered_qos_profiles``.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import sys
from pathlib import Path

import yaml
from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
from rosidl_adapter.parser import parse_message_string

from rock_msgs_py.contract import QosSpec
from rock_tracking.bag.errors import BagError

SEPARATOR = "=" * 80

#: rosbag2's encoding of "infinite" durations (RMW_DURATION_INFINITE as sec / nsec).
_INFINITE = {"sec": 9223372036, "nsec": 854775807}


def split_msgtype(msgtype: str) -> tuple[str, str]:
    """``"sensor_msgs/msg/Image"`` (or ``"sensor_msgs/Image"``) -> ``("sensor_msgs", "Image")``."""
    parts = msgtype.strip("/").split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise BagError(f"message type {msgtype!r} is not of the form 'pkg/msg/Type'")


def normalize_msgtype(msgtype: str) -> str:
    """The rosbag2 spelling ``pkg/msg/Type``."""
    pkg, name = split_msgtype(msgtype)
    return f"{pkg}/msg/{name}"


def _share_dirs(pkg: str) -> list[Path]:
    dirs: list[Path] = []
    with contextlib.suppress(PackageNotFoundError, LookupError, ValueError):
        dirs.append(Path(get_package_share_directory(pkg)))
    for prefix in [*os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep), sys.prefix]:
        if prefix:
            d = Path(prefix) / "share" / pkg
            if d.is_dir() and d not in dirs:
                dirs.append(d)
    return dirs


@functools.lru_cache(maxsize=512)
def _msg_file_text(pkg: str, name: str) -> str | None:
    for d in _share_dirs(pkg):
        f = d / "msg" / f"{name}.msg"
        if f.is_file():
            return f.read_text(encoding="utf-8")
    return None


def _nested_types(pkg: str, name: str, text: str) -> list[tuple[str, str]]:
    spec = parse_message_string(pkg, name, text)
    out: list[tuple[str, str]] = []
    for field in spec.fields:
        t = field.type
        if t.is_primitive_type():
            continue
        out.append((t.pkg_name or pkg, t.type))
    return out


def _typestore_msgdef(msgtype: str) -> str | None:
    # imported here: the fallback for types without installed .msg files; the player and the recorder (and
    # their ~4.7 MB of typestore modules) never need it for the graph's own types
    from rosbags.typesys import Stores, get_typestore

    try:
        store = get_typestore(Stores.ROS2_JAZZY)
        text, _ = store.generate_msgdef(normalize_msgtype(msgtype), ros_version=2)
        return text
    except Exception:
        return None


@functools.lru_cache(maxsize=256)
def message_definition(msgtype: str) -> str:
    """The rosbag2 ``ros2msg`` schema text of ``msgtype`` (e.g. ``"sensor_msgs/msg/Image"``).

    Raises :class:`BagError` when neither the installed ``.msg`` files nor the
    rosbags typestore know the type or one of its nested types.
    """
    pkg, name = split_msgtype(msgtype)
    root = _msg_file_text(pkg, name)
    if root is None:
        text = _typestore_msgdef(msgtype)
        if text is None:
            raise BagError(
                f"unknown message type {msgtype!r}: no share/{pkg}/msg/{name}.msg under AMENT_PREFIX_PATH "
                f"({os.environ.get('AMENT_PREFIX_PATH', '')!r}) and not in rosbags' typestore; "
                "call rock_msgs_py.rosenv.apply() first or install the interface package"
            )
        return text
    blocks = [root.rstrip("\n")]
    seen = {(pkg, name)}
    queue = _nested_types(pkg, name, root)
    while queue:
        dep = queue.pop(0)
        if dep in seen:
            continue
        seen.add(dep)
        dep_text = _msg_file_text(*dep)
        if dep_text is None:
            raise BagError(f"message type {msgtype!r} uses {dep[0]}/msg/{dep[1]} whose .msg file is not installed")
        blocks.append(f"{SEPARATOR}\nMSG: {dep[0]}/{dep[1]}\n{dep_text.rstrip(chr(10))}")
        queue.extend(_nested_types(dep[0], dep[1], dep_text))
    return "\n".join(blocks) + "\n"


@functools.lru_cache(maxsize=256)
def type_hash(msgtype: str) -> str:
    """The ``RIHS01_…`` type description hash (from the installed ``.json``), or ``""`` when unknown."""
    pkg, name = split_msgtype(msgtype)
    full = f"{pkg}/msg/{name}"
    for d in _share_dirs(pkg):
        f = d / "msg" / f"{name}.json"
        if f.is_file():
            try:
                for entry in json.loads(f.read_text(encoding="utf-8")).get("type_hashes", []):
                    if entry.get("type_name") == full:
                        return str(entry.get("hash_string", ""))
            except (OSError, ValueError):
                return ""
    from rosbags.typesys import Stores, get_typestore  # the fallback only (see _typestore_msgdef)

    try:
        return str(get_typestore(Stores.ROS2_JAZZY).hash_rihs01(full))
    except Exception:
        return ""


def qos_to_dicts(qos: QosSpec | None) -> list[dict[str, object]]:
    """One offered QoS profile as rosbag2 (metadata v9) writes it; ``[]`` for ``None``."""
    if qos is None:
        return []
    return [
        {
            "history": "keep_last",
            "depth": int(qos.depth),
            "reliability": qos.reliability,
            "durability": qos.durability,
            "deadline": dict(_INFINITE),
            "lifespan": dict(_INFINITE),
            "liveliness": "automatic",
            "liveliness_lease_duration": dict(_INFINITE),
            "avoid_ros_namespace_conventions": False,
        }
    ]


def qos_to_yaml(qos: QosSpec | None) -> str:
    """The ``offered_qos_profiles`` YAML string (empty string for ``None``)."""
    items = qos_to_dicts(qos)
    return yaml.safe_dump(items, sort_keys=False, default_flow_style=False).rstrip("\n") if items else ""


_RELIABILITY = {0: "system_default", 1: "reliable", 2: "best_effort", 3: "unknown", 4: "best_available"}
_DURABILITY = {0: "system_default", 1: "transient_local", 2: "volatile", 3: "unknown", 4: "best_available"}


def qos_from_yaml(text: str | list[dict[str, object]] | None) -> QosSpec | None:
    """The first offered profile of an ``offered_qos_profiles`` entry as a :class:`QosSpec`, or ``None``.

    Accepts the v9 string form (``reliability: best_effort``) and the older
    integer form (``reliability: 2``); unknown values fall back to reliable /
    volatile, depth 10 — what rosbag2 play does.
    """
    if not text:
        return None
    try:
        items = yaml.safe_load(text) if isinstance(text, str) else text
    except yaml.YAMLError:
        return None
    if not isinstance(items, list) or not items or not isinstance(items[0], dict):
        return None
    item = items[0]

    def _name(value: object, table: dict[int, str], default: str, allowed: tuple[str, ...]) -> str:
        if isinstance(value, int):
            value = table.get(value, default)
        value = str(value).lower() if value is not None else default
        return value if value in allowed else default

    reliability = _name(item.get("reliability"), _RELIABILITY, "reliable", ("reliable", "best_effort"))
    durability = _name(item.get("durability"), _DURABILITY, "volatile", ("volatile", "transient_local"))
    depth = item.get("depth", 10)
    depth = int(depth) if isinstance(depth, int) and depth > 0 else 10
    return QosSpec(reliability, durability, depth)
