"""Pose status line and the "not trustworthy" banner of the overlay.

The pose arbiter reports on ``rock/camera_pose/status`` (a ``DiagnosticArray``) the key
``source`` (EDGE / VIO / NONE), ``inlier_ratio`` and ``since_lock_s``.  The overlay shows them
in a status line; when the pose cannot be trusted (source NONE, no pose for this frame, a
NaN / non-rigid pose, a position standard deviation above the limit) it draws a banner
instead of a misplaced map.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from rock_msgs_py.contract import POSE_SOURCE_EDGE, POSE_SOURCE_NONE, POSE_SOURCE_VIO

U8 = NDArray[np.uint8]

SOURCE_COLORS = {POSE_SOURCE_EDGE: (40, 170, 60), POSE_SOURCE_VIO: (230, 150, 20), POSE_SOURCE_NONE: (200, 30, 30)}


@dataclass(frozen=True)
class PoseStatus:
    """What the overlay knows about the pose of one frame.

    ``source``: EDGE / VIO / NONE (or another arbiter string, shown as is); ``inlier_ratio`` [0..1] and
    ``since_lock_s`` [s] (time since the edge tracker last locked) are NaN when unknown;
    ``position_std_m`` [m] from the pose covariance (NaN unknown); ``note``: extra text for the banner.
    """

    source: str = POSE_SOURCE_NONE
    inlier_ratio: float = float("nan")
    since_lock_s: float = float("nan")
    position_std_m: float = float("nan")
    note: str = ""

    @classmethod
    def from_key_values(cls, values: dict[str, str], position_std_m: float = float("nan")) -> PoseStatus:
        """From the diagnostics key/values of ``rock/camera_pose/status`` (unparseable numbers -> NaN)."""

        def num(key: str) -> float:
            try:
                return float(values.get(key, "nan"))
            except (TypeError, ValueError):
                return float("nan")

        return cls(
            source=str(values.get("source", POSE_SOURCE_NONE)).strip().upper() or POSE_SOURCE_NONE,
            inlier_ratio=num("inlier_ratio"),
            since_lock_s=num("since_lock_s"),
            position_std_m=position_std_m,
        )


def position_std(cov6: NDArray[np.float64] | None) -> float:
    """Largest position standard deviation [m] of a 6x6 pose covariance (x, y, z first); NaN if unknown."""
    if cov6 is None:
        return float("nan")
    c = np.asarray(cov6, dtype=np.float64).reshape(6, 6)
    d = np.diag(c)[:3]
    if not np.all(np.isfinite(d)) or not np.any(d > 0):
        return float("nan")
    return float(np.sqrt(np.max(d)))


def pose_problem(T: NDArray[np.float64] | None, status: PoseStatus, max_position_std_m: float = 0.0) -> str:
    """Why this pose must not be drawn ('' = trustworthy)."""
    if T is None:
        return "pose source NONE (tracking lost)" if status.source == POSE_SOURCE_NONE else "no pose for this frame"
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return "pose is NaN / not a 4x4 transform"
    R = T[:3, :3]
    if abs(np.linalg.det(R) - 1.0) > 1e-3 or np.abs(R.T @ R - np.eye(3)).max() > 1e-3:
        return "pose rotation is not orthonormal"
    if status.source == POSE_SOURCE_NONE:
        return "pose source NONE (tracking lost)"
    if max_position_std_m > 0 and math.isfinite(status.position_std_m) and status.position_std_m > max_position_std_m:
        return f"pose uncertain: position std {status.position_std_m:.2f} m > {max_position_std_m:.2f} m"
    return ""


def _fmt(v: float, pattern: str) -> str:
    return pattern.format(v) if math.isfinite(v) else "-"


def status_text(status: PoseStatus) -> str:
    """The status line text, e.g. ``pose EDGE | inliers 0.82 | since lock 3.4 s``."""
    parts = [
        f"pose {status.source}",
        f"inliers {_fmt(status.inlier_ratio, '{:.2f}')}",
        f"since lock {_fmt(status.since_lock_s, '{:.1f}')} s",
    ]
    if math.isfinite(status.position_std_m):
        parts.append(f"std {status.position_std_m:.2f} m")
    return " | ".join(parts)


def draw_status_line(img: U8, status: PoseStatus) -> None:
    """A dark bar along the bottom with the pose source (coloured tag), inlier ratio and time since lock."""
    H, _W = img.shape[:2]
    s = max(H / 480.0, 0.5)
    h = int(round(20 * s))
    y0 = H - h
    roi = img[y0:H]
    roi[...] = (roi.astype(np.uint16) * 2 // 5).astype(np.uint8)
    col = SOURCE_COLORS.get(status.source, (120, 120, 120))
    tag = int(round(10 * s))
    cv2.rectangle(img, (int(4 * s), y0 + int(5 * s)), (int(4 * s) + tag, y0 + int(5 * s) + tag), col, -1)
    cv2.putText(
        img,
        status_text(status),
        (int(20 * s), H - int(6 * s)),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.45 * s,
        (255, 255, 255),
        1,
        cv2.LINE_AA,
    )


def draw_banner(img: U8, title: str, detail: str = "") -> None:
    """A red translucent band across the top third with ``title`` (large) and ``detail`` (small); an
    empty image (no pixels) is left as it is."""
    H, W = img.shape[:2]
    if H == 0 or W == 0:
        return
    s = max(H / 480.0, 0.5)
    h = int(round(64 * s))
    y0 = int(round(H * 0.3))
    roi = img[y0 : y0 + h]
    red = np.array([190, 20, 20], np.float32)
    roi[...] = np.round(roi * 0.35 + red * 0.65).astype(np.uint8)
    font = cv2.FONT_HERSHEY_SIMPLEX
    for text, scale, dy in ((title, 0.8 * s, int(28 * s)), (detail, 0.45 * s, int(52 * s))):
        if not text:
            continue
        (tw, _), _ = cv2.getTextSize(text, font, scale, 2)
        cv2.putText(img, text, (max((W - tw) // 2, 2), y0 + dy), font, scale, (255, 255, 255), 2 if dy < 40 * s else 1)


def draw_warning(img: U8, text: str) -> None:
    """An amber strip along the top with ``text`` (e.g. a layer that is enabled but empty); an empty image is
    left as it is."""
    H, W = img.shape[:2]
    if H == 0 or W == 0:
        return
    s = max(H / 480.0, 0.5)
    h = int(round(18 * s))
    roi = img[:h]
    amber = np.array([230, 150, 20], np.float32)
    roi[...] = np.round(roi * 0.4 + amber * 0.6).astype(np.uint8)
    cv2.putText(img, text, (int(6 * s), h - int(5 * s)), cv2.FONT_HERSHEY_SIMPLEX, 0.42 * s, (0, 0, 0), 1, cv2.LINE_AA)
