"""The field view's wire protocol between the page and the node (pure: no rclpy, no aiohttp).

Server → page:

- **binary** WebSocket messages are frames: ``uint32`` little-endian length *n* of a UTF-8 JSON header,
  the header, then the JPEG bytes exactly as the overlay renderer published them (:func:`pack_frame`);
- **text** messages are JSON objects with a ``type``: ``status``, ``reply`` (to a control message with
  its ``id``), ``error`` (a message that could not be understood, with the ``reason``), ``query``,
  ``notes``, ``hello``, ``legend``.

Page → server: text JSON control messages (:func:`parse_control`), each with a ``type`` and an optional
integer ``id`` echoed in the reply; ``{"type": "ack"}`` for each frame as it reaches the page (flow
control: at most ``max_inflight`` frames unacknowledged; the page decodes only the newest).  Every field is
checked (type, range, length); a message that fails gets a :class:`ControlError` naming the field, the
value and what is allowed.  Binary messages from the page are refused.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass, field
from typing import Any

from rock_geometry.errors import ConversionError, RockARError
from rock_tracking.view.notes import MAX_TEXT as MAX_NOTE_CHARS
from rock_tracking.view.notes import PRESET_TAGS as NOTE_TAGS

#: layers the page offers (``none`` draws only the live image); the overlay renderer's layer names
LAYER_CHOICES = ("joint_sets", "planar", "wedge", "toppling", "none")
_U32 = struct.Struct("<I")


class ControlError(RockARError, ValueError):
    """A control message from the page that cannot be acted on; ``str()`` is the plain-words reason."""


@dataclass(frozen=True)
class Control:
    """A validated control message: ``type``, its ``id`` (None when the page gave none) and its fields."""

    type: str
    id: int | None
    fields: dict[str, Any] = field(default_factory=dict)


def _num(msg: dict[str, Any], key: str, lo: float, hi: float) -> float:
    v = msg.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise ControlError(f"{msg['type']}: '{key}' must be a number in [{lo}, {hi}], got {v!r}")
    if not lo <= float(v) <= hi:
        raise ControlError(f"{msg['type']}: '{key}' = {v} is outside [{lo}, {hi}]")
    return float(v)


def _int(msg: dict[str, Any], key: str, lo: int, hi: int) -> int:
    v = msg.get(key)
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise ControlError(f"{msg['type']}: '{key}' must be an integer in [{lo}, {hi}], got {v!r}")
    return int(v)


def _bool(msg: dict[str, Any], key: str) -> bool:
    v = msg.get(key)
    if not isinstance(v, bool):
        raise ControlError(f"{msg['type']}: '{key}' must be true or false, got {v!r}")
    return v


def _text(msg: dict[str, Any], key: str, max_chars: int, required: bool = True) -> str:
    v = msg.get(key, None if required else "")
    if not isinstance(v, str):
        raise ControlError(f"{msg['type']}: '{key}' must be text, got {v!r}")
    if len(v) > max_chars:
        raise ControlError(f"{msg['type']}: '{key}' is {len(v)} characters long; at most {max_chars}")
    if any(ord(c) < 32 and c not in "\t" for c in v):
        raise ControlError(f"{msg['type']}: '{key}' contains control characters")
    return v.strip()


#: a frame stamp [ns] (a uint64 in ROS; JSON numbers are exact up to 2**53, so it travels as text)
def _stamp(msg: dict[str, Any]) -> int:
    v = msg.get("stamp_ns")
    if not isinstance(v, str) or not v.isdigit() or len(v) > 20:
        raise ControlError(f"{msg['type']}: 'stamp_ns' must be the frame's stamp as a decimal string, got {v!r}")
    return int(v)


def _tap(msg: dict[str, Any]) -> dict[str, Any]:
    return {"u": _num(msg, "u", 0.0, 1.0), "v": _num(msg, "v", 0.0, 1.0), "stamp_ns": _stamp(msg)}


def _fields(kind: str, msg: dict[str, Any]) -> dict[str, Any]:
    if kind in ("ping", "ack"):
        return {}
    if kind == "set_layer":
        layer = msg.get("layer")
        if layer not in LAYER_CHOICES:
            raise ControlError(f"set_layer: 'layer' = {layer!r} is not one of {', '.join(LAYER_CHOICES)}")
        return {"layer": layer}
    if kind == "set_opacity":
        return {"value": _num(msg, "value", 0.0, 1.0)}
    if kind == "set_guide":
        return {"on": _bool(msg, "on")}
    if kind == "query":
        return _tap(msg)
    if kind == "note_add":
        out = _tap(msg)
        out["text"] = _text(msg, "text", MAX_NOTE_CHARS, required=False)
        tag = _text(msg, "tag", 40, required=False)
        if tag and tag not in NOTE_TAGS:
            raise ControlError(f"note_add: 'tag' = {tag!r} is not one of {', '.join(NOTE_TAGS)}")
        if not out["text"] and not tag:
            raise ControlError("note_add: give a short text or choose a tag")
        out["tag"] = tag
        return out
    if kind == "note_remove":
        return {"note_id": _text(msg, "note_id", 64)}
    if kind == "record":
        return {"on": _bool(msg, "on")}
    if kind in ("reinit", "snapshot"):
        return {}
    raise ControlError(f"unknown message type {kind!r}; expected one of {', '.join(sorted(CONTROL_TYPES))}")


CONTROL_TYPES = frozenset(
    (
        "ping",
        "ack",
        "set_layer",
        "set_opacity",
        "set_guide",
        "query",
        "note_add",
        "note_remove",
        "record",
        "reinit",
        "snapshot",
    )
)


def parse_control(text: str, max_chars: int = 4096) -> Control:
    """A page's text message -> :class:`Control`; :class:`ControlError` with the reason when it is malformed."""
    if len(text) > max_chars:
        raise ControlError(f"message of {len(text)} characters; at most {max_chars}")
    try:
        msg = json.loads(text)
    except (json.JSONDecodeError, RecursionError) as exc:
        raise ControlError(f"not JSON ({exc})") from None
    if not isinstance(msg, dict):
        raise ControlError(f"expected a JSON object with a 'type', got {type(msg).__name__}")
    kind = msg.get("type")
    if not isinstance(kind, str):
        raise ControlError(f"no 'type' (text) in the message; expected one of {', '.join(sorted(CONTROL_TYPES))}")
    mid = msg.get("id")
    if mid is not None and (isinstance(mid, bool) or not isinstance(mid, int) or not 0 <= mid < 2**31):
        raise ControlError(f"'id' must be a non-negative integer, got {mid!r}")
    return Control(kind, mid, _fields(kind, msg))


def pack_frame(meta: dict[str, Any], jpeg: bytes | memoryview) -> bytes:
    """One binary frame message: ``len(header)`` (uint32 LE), the JSON header, the JPEG bytes."""
    head = json.dumps(meta, separators=(",", ":")).encode()
    return b"".join((_U32.pack(len(head)), head, jpeg))


def unpack_frame(data: bytes) -> tuple[dict[str, Any], bytes]:
    """Inverse of :func:`pack_frame` (tests and tools); ValueError for a truncated message."""
    if len(data) < 4:
        raise ValueError(f"frame message of {len(data)} B: no header length")
    (n,) = _U32.unpack_from(data, 0)
    if 4 + n > len(data):
        raise ValueError(f"frame message of {len(data)} B: header of {n} B does not fit")
    return json.loads(data[4 : 4 + n]), data[4 + n :]


# --- sensor_msgs/CompressedImage from its CDR bytes (raw subscriptions: the JPEG passes through) -------------


@dataclass(frozen=True)
class CompressedView:
    """The fields of a serialized ``sensor_msgs/CompressedImage``; ``data`` is a zero-copy memoryview."""

    stamp_ns: int
    frame_id: str
    format: str
    data: memoryview


def cdr_stamp_ns(buf: bytes | bytearray | memoryview, topic: str = "") -> int:
    """The ``header.stamp`` [ns] of any serialized message that starts with a ``std_msgs/Header`` (XCDR1).

    Raises :class:`rock_geometry.errors.ConversionError` naming ``topic`` for bytes without a CDR header."""
    from rock_geometry.errors import ConversionError

    mv = memoryview(buf).cast("B")
    if len(mv) < 12 or mv[0] != 0 or mv[1] not in (0, 1):
        raise ConversionError(f"{topic + ': ' if topic else ''}{len(mv)} B without a CDR header and a stamp")
    sec, nanosec = struct.unpack_from(("<" if mv[1] == 1 else ">") + "iI", mv, 4)
    if sec < 0:
        raise ConversionError(f"{topic + ': ' if topic else ''}stamp {sec} s is negative")
    return int(sec) * 1_000_000_000 + int(nanosec)


def cdr_to_compressed(buf: bytes | bytearray | memoryview, topic: str = "") -> CompressedView:
    """Serialized ``sensor_msgs/CompressedImage`` (XCDR1, as rmw_fastrtps writes it) -> :class:`CompressedView`.

    Raises :class:`rock_geometry.errors.ConversionError` naming ``topic`` for truncated or malformed bytes."""
    where = f"{topic}: " if topic else ""
    mv = memoryview(buf).cast("B")
    n = len(mv)
    if n < 12 or mv[0] != 0 or mv[1] not in (0, 1):
        raise ConversionError(f"{where}{n} B without a CDR header; is this a sensor_msgs/CompressedImage?")
    end = "<" if mv[1] == 1 else ">"
    sec, nanosec = struct.unpack_from(end + "iI", mv, 4)
    pos = 8  # relative to the payload after the 4-byte encapsulation header

    def uint() -> int:
        nonlocal pos
        pos += -pos % 4
        if 4 + pos + 4 > n:
            raise ConversionError(f"{where}serialized CompressedImage truncated ({n} B)")
        (v,) = struct.unpack_from(end + "I", mv, 4 + pos)
        pos += 4
        return int(v)

    def string(what: str) -> str:
        nonlocal pos
        k = uint()
        if k == 0 or 4 + pos + k > n or mv[4 + pos + k - 1] != 0:
            raise ConversionError(f"{where}serialized CompressedImage: bad {what} ({k} B in a {n} B message)")
        s = bytes(mv[4 + pos : 4 + pos + k - 1]).decode("utf-8", errors="replace")
        pos += k
        return s

    frame_id = string("header.frame_id")
    fmt = string("format")
    size = uint()
    if 4 + pos + size > n:
        raise ConversionError(f"{where}serialized CompressedImage: data of {size} B does not fit in {n} B")
    if sec < 0:
        raise ConversionError(f"{where}CompressedImage stamp {sec} s is negative")
    return CompressedView(int(sec) * 1_000_000_000 + int(nanosec), frame_id, fmt, mv[4 + pos : 4 + pos + size])
