"""Field-view message helpers (:mod:`rock_msgs_py.view_msgs`): round trips through CDR, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from geometry_msgs.msg import PointStamped
from rclpy.serialization import deserialize_message, serialize_message
from visualization_msgs.msg import Marker, MarkerArray

from rock_geometry.errors import ConversionError
from rock_msgs_py.view_msgs import marker_array_to_notes, notes_to_marker_array, point_from_msg, point_stamped


def test_point_stamped_round_trip():
    msg = point_stamped([1.5, -2.25, 3.0], stamp=1_700_000_000_123_456_789)
    back = deserialize_message(serialize_message(msg), PointStamped)
    assert back.header.frame_id == "slope"
    assert (back.header.stamp.sec, back.header.stamp.nanosec) == (1_700_000_000, 123_456_789)
    assert point_from_msg(back).tolist() == [1.5, -2.25, 3.0]
    with pytest.raises(ConversionError, match="finite"):
        point_stamped([np.nan, 0, 0])
    back.header.frame_id = "odom"
    with pytest.raises(ConversionError, match="rock/view/query: frame_id 'odom'"):
        point_from_msg(back, "rock/view/query")


def test_notes_marker_array_round_trip():
    notes = [("N1", [1.0, 2.0, 3.0], "open joint: 2 cm aperture"), ("N7", np.array([-4.0, 0.5, 1.25]), "water seepage")]
    arr = deserialize_message(serialize_message(notes_to_marker_array(notes, stamp=5)), MarkerArray)
    assert arr.markers[0].action == Marker.DELETEALL
    assert len(arr.markers) == 1 + 2 * len(notes)
    assert {m.header.frame_id for m in arr.markers} == {"slope"}
    texts = [m.text for m in arr.markers if m.type == Marker.TEXT_VIEW_FACING]
    assert texts == ["N1 open joint: 2 cm aperture", "N7 water seepage"]
    back = marker_array_to_notes(arr)
    assert [(i, p.tolist(), t) for i, p, t in back] == [
        (1, [1.0, 2.0, 3.0], "N1 open joint: 2 cm aperture"),
        (7, [-4.0, 0.5, 1.25], "N7 water seepage"),
    ]
    # an empty set of notes clears the display
    assert marker_array_to_notes(notes_to_marker_array([])) == []
    with pytest.raises(ConversionError, match="note N2"):
        notes_to_marker_array([("N2", [0.0, np.inf, 0.0], "x")])
