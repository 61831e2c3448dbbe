"""Field-view drawings on the overlay (issue 22): the guide ghost, anchored query answers, field notes.

Everything 3-D is drawn by the overlay renderer on the stamp-matched frame with *that frame's* pose
(:class:`rock_tracking.overlay.StampMatcher`), not on the newest pose: the overlay is already the one place
where a frame and its own pose meet, so an answer or a marker stays on the rock as the camera moves, with
no extra latency and no pose stream to the browser.

- :class:`GuideGhost`: the template's edges projected at the template's initial pose
  (``T_slope_camera_init``), drawn translucent over the live image while the pose source is not EDGE — the
  geologist moves until the rock's edges lie on the ghost (the paper's initialisation at a predefined
  pose).  The projection depends only on the camera, so it is cached.
- :func:`draw_anchors`: a pin and a short label at slope-frame points (query answers, notes), projected
  with the frame's pose; points behind the camera or outside the image are skipped (no occlusion test:
  a tapped point is on the visible surface by construction, and a note's label must not vanish behind
  a block while the geologist walks around it).
- :func:`draw_hint`: a text box at the top centre (the guide hint "move 2.0 m left, turn 10° right").
- :class:`PointLabeler`: a short label for a slope-frame point from the map layers the renderer holds
  (nearest joint-set point -> "J2", nearest susceptibility points -> "planar 0.62"), for the tapped points
  that reach the renderer as bare ``PointStamped``.

Pure numpy / OpenCV / scipy: no rclpy.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from rock_geometry.camera import PinholeCamera
from rock_geometry.pose import invert

if TYPE_CHECKING:
    from scipy.spatial import cKDTree

__all__ = ["Anchor", "GuideGhost", "PointLabeler", "draw_anchors", "draw_hint"]

U8 = NDArray[np.uint8]
F64 = NDArray[np.float64]

GHOST_RGB = (0, 230, 255)  # cyan: unlike the template edges' colour once locked
QUERY_RGB = (255, 255, 255)
NOTE_RGB = (255, 215, 0)  # amber, as the notes' markers


@dataclass(frozen=True)
class Anchor:
    """A slope-frame ``point`` (3,) [m] with a short ``label``; ``kind`` "query" or "note" (its colour)."""

    point: F64
    label: str
    kind: str = "query"


def _scale(img: U8) -> float:
    return float(max(img.shape[0] / 480.0, 0.5))


def _segments_to_pixels(
    camera: PinholeCamera, segments: F64, T_slope_camera: F64, pieces: int, near_m: float
) -> list[NDArray[np.int32]]:
    """Polylines [px, 4 fractional bits] of the segments (M, 2, 3) seen from ``T_slope_camera``; each segment is
    cut into ``pieces`` so lens distortion bends it as it bends the rock's edge; pieces behind ``near_m`` dropped."""
    T_cs = invert(T_slope_camera)
    s = np.linspace(0.0, 1.0, pieces + 1)
    A, B = segments[:, 0, :], segments[:, 1, :]
    P = A[:, None, :] + (B - A)[:, None, :] * s[None, :, None]  # (M, pieces+1, 3)
    Pc = P.reshape(-1, 3) @ T_cs[:3, :3].T + T_cs[:3, 3]
    front = Pc[:, 2] > near_m
    flat = np.full((len(Pc), 2), np.nan)
    if front.any():
        flat[front] = camera.project(Pc[front])
    uv = flat.reshape(len(segments), pieces + 1, 2)
    ok = np.isfinite(uv).all(axis=2)
    lim = 4.0 * max(camera.width, camera.height)  # keep OpenCV's fixed-point coordinates in range
    ok &= (np.abs(uv) < lim).all(axis=2)
    lines: list[NDArray[np.int32]] = []
    for m in range(len(segments)):
        run: list[NDArray[np.float64]] = []
        for k in range(pieces + 1):
            if ok[m, k]:
                run.append(uv[m, k])
            elif len(run) > 1:
                lines.append(np.round(np.array(run) * 16).astype(np.int32))
                run = []
            else:
                run = []
        if len(run) > 1:
            lines.append(np.round(np.array(run) * 16).astype(np.int32))
    return lines


class GuideGhost:
    """The template's edges at the initial pose, as a ghost over the live image.

    Args:
        segments: (M, 2, 3) template edges in the slope frame [m].
        T_slope_camera_init: (4, 4) the template's predefined initial pose.
        pieces: each segment is drawn as this many straight pieces (distortion) [-].
        opacity: of the ghost lines over the image, 0..1.
    """

    def __init__(
        self, segments: ArrayLike, T_slope_camera_init: ArrayLike, pieces: int = 8, opacity: float = 0.7
    ) -> None:
        self.segments = np.asarray(segments, np.float64).reshape(-1, 2, 3)
        self.T_init = np.asarray(T_slope_camera_init, np.float64).reshape(4, 4)
        self.pieces = max(int(pieces), 1)
        self.opacity = float(np.clip(opacity, 0.0, 1.0))
        self._cache: tuple[PinholeCamera, list[NDArray[np.int32]]] | None = None

    def lines(self, camera: PinholeCamera) -> list[NDArray[np.int32]]:
        """The ghost's polylines on ``camera``'s image [px x 16] (cached per camera)."""
        if self._cache is None or self._cache[0] != camera:
            self._cache = (camera, _segments_to_pixels(camera, self.segments, self.T_init, self.pieces, 0.05))
        return self._cache[1]

    def draw(self, img: U8, camera: PinholeCamera, width_px: int = 2) -> int:
        """Draw the ghost in place; returns the number of polylines drawn."""
        lines = self.lines(camera)
        if not lines:
            return 0
        layer = img.copy()
        w = max(int(round(width_px * _scale(img))), 1)
        cv2.polylines(layer, lines, False, GHOST_RGB, w + 2, cv2.LINE_AA, 4)
        cv2.polylines(layer, lines, False, (0, 0, 0), max(w - 1, 1), cv2.LINE_AA, 4)  # a dark core: visible on sky
        cv2.addWeighted(layer, self.opacity, img, 1.0 - self.opacity, 0.0, dst=img)
        return len(lines)


def _text_box(img: U8, text: str, org: tuple[int, int], colour: tuple[int, int, int], scale: float) -> None:
    """``text`` in ``colour`` on a dark box whose bottom-left corner is ``org`` (kept inside the image)."""
    font = cv2.FONT_HERSHEY_SIMPLEX
    (tw, th), base = cv2.getTextSize(text, font, scale, 1)
    pad = max(int(3 * scale / 0.45), 2)
    H, W = img.shape[:2]
    x = int(np.clip(org[0], 0, max(W - tw - 2 * pad, 0)))
    y = int(np.clip(org[1], th + 2 * pad, H - 1))
    roi = img[y - th - 2 * pad : y + base, x : x + tw + 2 * pad]
    roi[...] = (roi.astype(np.uint16) // 4).astype(np.uint8)
    cv2.putText(img, text, (x + pad, y - pad), font, scale, colour, 1, cv2.LINE_AA)


def draw_anchors(img: U8, camera: PinholeCamera, T_slope_camera: ArrayLike, anchors: Sequence[Anchor]) -> int:
    """Pins with labels at the anchors' points, seen from ``T_slope_camera`` (this frame's pose); returns how
    many were drawn (in front of the camera and inside the image)."""
    if not anchors:
        return 0
    T_cs = invert(np.asarray(T_slope_camera, np.float64))
    P = np.array([a.point for a in anchors], np.float64).reshape(-1, 3)
    Pc = P @ T_cs[:3, :3].T + T_cs[:3, 3]
    front = Pc[:, 2] > 0.05
    uv = np.full((len(P), 2), np.nan)
    if front.any():
        uv[front] = camera.project(Pc[front])
    inside = front & camera.in_image(uv)
    s = _scale(img)
    r = max(int(round(6 * s)), 3)
    n = 0
    for a, (u, v), ok in zip(anchors, uv, inside):
        if not ok:
            continue
        colour = NOTE_RGB if a.kind == "note" else QUERY_RGB
        c = (int(round(u)), int(round(v)))
        top = (c[0], c[1] - 4 * r)
        cv2.line(img, c, top, (0, 0, 0), max(int(3 * s), 2), cv2.LINE_AA)
        cv2.line(img, c, top, colour, max(int(s), 1), cv2.LINE_AA)
        cv2.circle(img, c, r, (0, 0, 0), -1, cv2.LINE_AA)
        cv2.circle(img, c, max(r - 2, 1), colour, -1, cv2.LINE_AA)
        if a.label:
            _text_box(img, a.label, (top[0] - r, top[1]), colour, 0.45 * s)
        n += 1
    return n


def draw_hint(img: U8, text: str) -> None:
    """``text`` in a box at the top centre, below the warning strip (the guide hint)."""
    if not text:
        return
    s = _scale(img)
    scale = 0.6 * s
    (tw, _), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    _text_box(img, text, ((img.shape[1] - tw) // 2, int(round(52 * s))), GHOST_RGB, scale)


class PointLabeler:
    """Short labels of slope-frame points from the map layers (see the module docstring).

    ``set_layer(name, xyz, values)`` with ``name`` "joint_sets" (0-based set index, -1 none) or a mechanism
    (susceptibility index); the k-d trees are built by :meth:`prepare` (or when a label is first asked for).
    ``max_gap_m``: layer points farther than this from the point are not used [m].  A tree is kept with the
    arrays it was built from, so a layer replaced while another thread prepares is never mixed up.
    """

    def __init__(self, max_gap_m: float = 0.3) -> None:
        self.max_gap_m = float(max_gap_m)
        self._data: dict[str, tuple[NDArray[Any], NDArray[Any]]] = {}
        self._trees: dict[str, tuple[tuple[NDArray[Any], NDArray[Any]], cKDTree]] = {}

    def set_layer(self, name: str, xyz: ArrayLike, values: ArrayLike | None) -> None:
        if values is None:
            return
        p = np.asarray(xyz).reshape(-1, 3)  # the caller's arrays, not copies (maps may hold millions of points)
        self._data[name] = (p, np.asarray(values).reshape(len(p)))

    def _tree(self, name: str) -> tuple[tuple[NDArray[Any], NDArray[Any]], cKDTree] | None:
        data = self._data.get(name)
        if data is None or not len(data[0]):
            return None
        entry = self._trees.get(name)
        if entry is None or entry[0] is not data:
            # lazy (measured): scipy.spatial adds ~40 MB of RSS to the renderer; only a label query needs it
            from scipy.spatial import cKDTree

            entry = self._trees[name] = (data, cKDTree(data[0]))
        return entry

    def ready(self) -> bool:
        """Every layer's tree is built (labels cost microseconds from here)."""
        return all(name in self._trees and self._trees[name][0] is d for name, d in list(self._data.items()))

    def prepare(self) -> None:
        """Build the missing trees (~0.5 s per million points; the node runs this off its executor thread)."""
        for name in list(self._data):
            self._tree(name)

    def _nearest(self, name: str, point: F64) -> float | None:
        entry = self._tree(name)
        if entry is None:
            return None
        (_xyz, values), tree = entry
        d, i = tree.query(point, k=1, distance_upper_bound=self.max_gap_m)
        return float(values[int(i)]) if np.isfinite(d) else None

    def label(self, point: ArrayLike) -> str:
        """``"J2 · planar 0.62"`` (the set, then the largest susceptibility), or the height when nothing is near."""
        p = np.asarray(point, np.float64).reshape(3)
        parts = []
        s = self._nearest("joint_sets", p)
        if s is not None and s >= 0:
            parts.append(f"J{int(round(s)) + 1}")
        sus = [(m, v) for m in ("planar", "wedge", "toppling") if (v := self._nearest(m, p)) is not None]
        if sus:
            m, v = max(sus, key=lambda mv: mv[1])
            parts.append(f"{m} {v:.2f}")
        return " · ".join(parts) if parts else f"z {p[2]:.1f} m"
