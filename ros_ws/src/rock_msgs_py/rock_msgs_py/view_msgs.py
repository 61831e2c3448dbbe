"""Field-view messages (issue 22): tapped points and field notes as standard ROS types.

- ``rock/view/query``: ``geometry_msgs/PointStamped`` in ``slope`` — :func:`point_stamped` /
  :func:`point_from_msg`;
- ``rock/view/notes`` (latched): ``visualization_msgs/MarkerArray`` — :func:`notes_to_marker_array` /
  :func:`marker_array_to_notes`.  The array is the whole set of notes: a ``DELETEALL`` first (so deleted
  notes vanish in RViz / Foxglove and in a replayed bag), then per note a ``SPHERE`` (namespace
  ``notes``) and a ``TEXT_VIEW_FACING`` label (namespace ``notes_text``) 0.2 m above it, both with the
  note's number as marker id and ``header.frame_id = slope``.

Notes are passed as ``(note_id, point (3,) [m], label)`` tuples, so this module needs nothing of
``rock_tracking`` (:class:`rock_tracking.view.notes.Note` gives them as ``(n.id, n.point, n.title())``).
No rclpy: only the message classes.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, PointStamped
from numpy.typing import ArrayLike, NDArray
from visualization_msgs.msg import Marker, MarkerArray

from rock_geometry.errors import ConversionError
from rock_msgs_py.contract import FRAME_SLOPE
from rock_msgs_py.pose_msgs import as_stamp

__all__ = [
    "NOTE_LABEL_HEIGHT_M",
    "marker_array_to_notes",
    "notes_to_marker_array",
    "point_from_msg",
    "point_stamped",
]

NOTE_LABEL_HEIGHT_M = 0.2  # the label above its sphere [m]
NOTE_SPHERE_M = 0.15  # sphere diameter [m]
NOTE_COLOUR = (1.0, 0.85, 0.0, 1.0)  # RGBA, amber


def _point3(p: ArrayLike, name: str) -> NDArray[np.float64]:
    a = np.asarray(p, dtype=np.float64).reshape(-1)
    if a.size != 3 or not np.all(np.isfinite(a)):
        raise ConversionError(f"{name}: need a finite [x, y, z] [m], got {a.tolist()}")
    return a


def point_stamped(point: ArrayLike, stamp: Time | int | None = None, frame_id: str = FRAME_SLOPE) -> PointStamped:
    """A ``PointStamped`` of ``point`` (3,) [m]; ``stamp``: Time, int ns or None."""
    p = _point3(point, "point_stamped")
    msg = PointStamped()
    msg.header.stamp = as_stamp(stamp)
    msg.header.frame_id = frame_id
    msg.point = Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))
    return msg


def point_from_msg(msg: PointStamped, topic: str = "point") -> NDArray[np.float64]:
    """(3,) [m] of a ``PointStamped`` in ``slope``; ConversionError naming the topic otherwise."""
    if msg.header.frame_id not in (FRAME_SLOPE, ""):
        raise ConversionError(f"{topic}: frame_id {msg.header.frame_id!r}, expected {FRAME_SLOPE!r}")
    return _point3([msg.point.x, msg.point.y, msg.point.z], topic)


def _marker_id(note_id: str, index: int) -> int:
    """``"N12"`` -> 12; any other id -> its 1-based position (marker ids are int32)."""
    digits = note_id[1:] if note_id[:1] == "N" else ""
    return int(digits) if digits.isdigit() and int(digits) < 2**31 else index + 1


def notes_to_marker_array(
    notes: Iterable[tuple[str, ArrayLike, str]], stamp: Time | int | None = None, frame_id: str = FRAME_SLOPE
) -> MarkerArray:
    """The latched notes array (see the module docstring) of ``(note_id, point [m], label)`` tuples."""
    arr = MarkerArray()
    head = Marker()
    head.header.stamp = as_stamp(stamp)
    head.header.frame_id = frame_id
    head.action = Marker.DELETEALL
    arr.markers.append(head)
    for i, (note_id, point, label) in enumerate(notes):
        p = _point3(point, f"note {note_id}")
        mid = _marker_id(str(note_id), i)
        for ns, kind in (("notes", Marker.SPHERE), ("notes_text", Marker.TEXT_VIEW_FACING)):
            m = Marker()
            m.header = head.header
            m.ns, m.id, m.type, m.action = ns, mid, kind, Marker.ADD
            m.pose.position.x, m.pose.position.y = float(p[0]), float(p[1])
            m.pose.position.z = float(p[2]) + (NOTE_LABEL_HEIGHT_M if kind == Marker.TEXT_VIEW_FACING else 0.0)
            m.pose.orientation.w = 1.0
            s = NOTE_SPHERE_M if kind == Marker.SPHERE else 0.12  # text: the height of a capital [m]
            m.scale.x = m.scale.y = m.scale.z = s
            m.color.r, m.color.g, m.color.b, m.color.a = NOTE_COLOUR
            if kind == Marker.TEXT_VIEW_FACING:
                m.text = f"{note_id} {label}".strip()
            arr.markers.append(m)
    return arr


def marker_array_to_notes(msg: MarkerArray, topic: str = "notes") -> list[tuple[int, NDArray[np.float64], str]]:
    """``(marker id, point (3,) [m], label)`` of each note sphere, its label from the ``notes_text`` marker.

    The array is taken as the whole state from its last ``DELETEALL`` on; markers in another frame raise
    ConversionError naming the topic.
    """
    spheres: dict[int, NDArray[np.float64]] = {}
    labels: dict[int, str] = {}
    for m in msg.markers:
        if m.action == Marker.DELETEALL:
            spheres.clear()
            labels.clear()
            continue
        if m.header.frame_id not in (FRAME_SLOPE, ""):
            raise ConversionError(f"{topic}: marker frame_id {m.header.frame_id!r}, expected {FRAME_SLOPE!r}")
        if m.action == Marker.DELETE:
            (spheres if m.ns == "notes" else labels).pop(m.id, None)
            continue
        if m.ns == "notes" and m.type == Marker.SPHERE:
            spheres[m.id] = _point3([m.pose.position.x, m.pose.position.y, m.pose.position.z], topic)
        elif m.ns == "notes_text" and m.type == Marker.TEXT_VIEW_FACING:
            labels[m.id] = m.text
    return [(k, spheres[k], labels.get(k, "")) for k in sorted(spheres)]
