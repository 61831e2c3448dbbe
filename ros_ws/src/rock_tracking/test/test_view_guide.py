"""The initialisation guide (:mod:`rock_tracking.view.guide`) on constructed poses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rock_geometry.errors import RockARError
from rock_tracking.view.guide import ALIGNED, guide, guide_hint


def rot(axis: str, deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return {
        "x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
        "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
        "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    }[axis]


# the initial pose: 5 m south of the cliff at 1.7 m, looking north (camera z = slope +y, camera y = slope -z)
R0 = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
T_INIT = np.eye(4)
T_INIT[:3, :3], T_INIT[:3, 3] = R0, [0.0, -5.0, 1.7]


def now(offset_cam=(0.0, 0.0, 0.0), R_cam=None) -> np.ndarray:
    """The current pose: the initial one moved by ``offset_cam`` (its own camera axes) and turned by R_cam."""
    T = np.eye(4)
    T[:3, :3] = R0 @ (np.eye(3) if R_cam is None else R_cam)
    T[:3, 3] = T_INIT[:3, 3] + R0 @ np.asarray(offset_cam)
    return T


def test_at_the_pose_and_within_tolerance_it_says_hold_still():
    assert guide_hint(T_INIT, T_INIT) == ALIGNED
    assert guide_hint(now((0.2, -0.1, 0.25), rot("y", 3.0) @ rot("x", -2.0)), T_INIT) == ALIGNED
    assert guide(T_INIT, T_INIT).aligned


def test_a_camera_right_of_the_pose_is_told_to_move_left():
    assert guide_hint(now((2.0, 0.0, 0.0)), T_INIT) == "move 2.0 m left"
    assert guide_hint(now((-1.5, 0.0, 0.0)), T_INIT) == "move 1.5 m right"
    assert guide_hint(now((0.0, 0.0, 1.2)), T_INIT) == "move 1.2 m back"
    assert guide_hint(now((0.0, 0.8, 0.0)), T_INIT) == "move 0.8 m up"  # camera y is down: it is below


def test_turns_tilts_and_rolls():
    # the current camera is yawed 10° left of the initial one (about its y axis, negative = left): turn right
    assert guide_hint(now(R_cam=rot("y", -10.0)), T_INIT) == "turn 10° right"
    assert guide_hint(now(R_cam=rot("y", 25.0)), T_INIT) == "turn 25° left"
    # pitched down by 12° (negative about x turns z towards +y, down): tilt up; and the other way
    assert guide_hint(now(R_cam=rot("x", -12.0)), T_INIT) == "tilt 12° up"
    assert guide_hint(now(R_cam=rot("x", 30.0)), T_INIT) == "tilt 30° down"
    # rolled anticlockwise by 20° (seen from behind): rotate clockwise
    assert guide_hint(now(R_cam=rot("z", -20.0)), T_INIT) == "rotate 20° clockwise"
    g = guide(now(R_cam=rot("x", -8.0) @ rot("y", -10.0)), T_INIT)  # init = current x yaw(10) x pitch(8)
    assert g.turn_right_deg == pytest.approx(10.0, abs=0.5) and g.tilt_up_deg == pytest.approx(8.0, abs=0.5)
    assert abs(g.rotate_cw_deg) < 0.5


def test_moves_largest_first_then_the_turn():
    # 2 m right of the pose, 1 m forward of it, yawed 10° left: in the current camera's directions
    text = guide_hint(now((2.0, 0.0, 1.0), rot("y", -10.0)), T_INIT)
    assert text.startswith("move 2.") and "m left" in text and ", turn 10° right" in text
    assert text.index("left") < text.index("back")
    assert guide_hint(now((2.0, 0.0, 0.0)), T_INIT, position_tol_m=2.5) == ALIGNED


def test_bad_poses_are_named():
    with pytest.raises(RockARError, match="T_slope_camera_now"):
        guide_hint(np.full((4, 4), np.nan), T_INIT)
    with pytest.raises(RockARError, match="T_slope_camera_init"):
        guide_hint(T_INIT, np.eye(3))
