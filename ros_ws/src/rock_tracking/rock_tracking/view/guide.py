"""The initialisation guide: plain words that lead the geologist back to the template's initial pose.

``guide_hint(T_slope_camera_now, T_slope_camera_init)`` -> ``"move 2.0 m left, turn 10° right"``; "hold
still — aligned" within the tolerances.  Directions are the camera's own, as the person holding the tablet
sees them (``camera_optical``: x right, y down, z forward):

- *move*: the initial camera centre expressed in the current camera frame — right / left (x), up / down
  (-y), forward / back (z) [m], largest first, each said when it exceeds ``position_tol_m``;
- *turn* right / left and *tilt* up / down: the yaw and pitch of the initial optical axis seen from the
  current camera [deg]; *rotate* clockwise / anticlockwise: the roll about the optical axis [deg], each
  said when it exceeds ``angle_tol_deg``.

:func:`guide` gives the same as numbers (:class:`GuideHint`) for a display that draws arrows.  Pure numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from rock_geometry.errors import RockARError

__all__ = ["ALIGNED", "GuideHint", "guide", "guide_hint"]

ALIGNED = "hold still — aligned"


@dataclass(frozen=True)
class GuideHint:
    """Where the initial pose is, seen from the current camera.

    Attributes:
        right_m, up_m, forward_m: the initial camera centre in the current camera's directions [m].
        turn_right_deg: yaw of the initial optical axis (positive: turn right) [deg].
        tilt_up_deg: pitch (positive: tilt up) [deg].
        rotate_cw_deg: roll about the optical axis (positive: rotate the tablet clockwise) [deg].
        aligned: every component within its tolerance.
        text: the hint in plain words.
    """

    right_m: float
    up_m: float
    forward_m: float
    turn_right_deg: float
    tilt_up_deg: float
    rotate_cw_deg: float
    aligned: bool
    text: str


def _pose(T: ArrayLike, name: str) -> np.ndarray:
    M = np.asarray(T, dtype=np.float64)
    if M.shape != (4, 4) or not np.all(np.isfinite(M)):
        raise RockARError(f"guide: {name} must be a finite 4x4 pose, got shape {M.shape}")
    return M


def guide(
    T_slope_camera_now: ArrayLike,
    T_slope_camera_init: ArrayLike,
    position_tol_m: float = 0.3,
    angle_tol_deg: float = 5.0,
) -> GuideHint:
    """The way from the current pose to the initial one (see the module docstring); tolerances [m], [deg]."""
    Tn = _pose(T_slope_camera_now, "T_slope_camera_now")
    Ti = _pose(T_slope_camera_init, "T_slope_camera_init")
    Rn = Tn[:3, :3]
    p = Rn.T @ (Ti[:3, 3] - Tn[:3, 3])  # the initial centre in the current camera frame
    R = Rn.T @ Ti[:3, :3]  # the initial camera's axes in the current camera frame
    z = R[:, 2]
    yaw = math.degrees(math.atan2(z[0], z[2]))
    pitch = math.degrees(math.atan2(-z[1], math.hypot(z[0], z[2])))
    # the roll: what is left about the optical axis once the yaw (about y) and the pitch (about x) are undone
    cy, sy, cp, sp = (
        math.cos(math.radians(yaw)),
        math.sin(math.radians(yaw)),
        math.cos(math.radians(pitch)),
        math.sin(math.radians(pitch)),
    )
    R_yp = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]]) @ np.array(
        [[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]]
    )
    Rr = R_yp.T @ R
    roll = math.degrees(math.atan2(Rr[1, 0], Rr[0, 0]))
    right, up, forward = float(p[0]), float(-p[1]), float(p[2])
    parts: list[str] = []
    moves = [
        (abs(right), "right" if right > 0 else "left"),
        (abs(up), "up" if up > 0 else "down"),
        (abs(forward), "forward" if forward > 0 else "back"),
    ]
    moves = sorted((m for m in moves if m[0] > position_tol_m), key=lambda m: -m[0])
    for i, (dist, word) in enumerate(moves):
        parts.append(f"{'move ' if i == 0 else ''}{dist:.1f} m {word}")
    if abs(yaw) > angle_tol_deg:
        parts.append(f"turn {abs(yaw):.0f}° {'right' if yaw > 0 else 'left'}")
    if abs(pitch) > angle_tol_deg:
        parts.append(f"tilt {abs(pitch):.0f}° {'up' if pitch > 0 else 'down'}")
    if abs(roll) > angle_tol_deg:
        parts.append(f"rotate {abs(roll):.0f}° {'clockwise' if roll > 0 else 'anticlockwise'}")
    aligned = not parts
    return GuideHint(right, up, forward, yaw, pitch, roll, aligned, ALIGNED if aligned else ", ".join(parts))


def guide_hint(
    T_slope_camera_now: ArrayLike,
    T_slope_camera_init: ArrayLike,
    position_tol_m: float = 0.3,
    angle_tol_deg: float = 5.0,
) -> str:
    """``"move 2.0 m left, turn 10° right"`` towards the initial pose, or ``"hold still — aligned"``."""
    return guide(T_slope_camera_now, T_slope_camera_init, position_tol_m, angle_tol_deg).text
