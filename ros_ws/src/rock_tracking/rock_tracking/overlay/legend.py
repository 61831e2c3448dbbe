"""Colour maps and the legend drawn on the overlay: colour bar with the index range, layer names, J1..Jn.

Colours come from matplotlib's colour maps (the same maps as the offline figures of
``rock_susceptibility.kin_outputs``, read from the committed table of :mod:`rock_tracking.overlay.colormaps`);
joint sets use its categorical palette :func:`rock_geometry.colors.set_colors` so J1..Jn look the same in the
AR view and in the reports (the colours are :mod:`rock_tracking.overlay.palette`'s, which needs no OpenCV).
The legend is rendered once per change into a small RGBA patch (OpenCV text) and alpha-composited onto every
frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import NDArray

from rock_tracking.overlay.config import OverlayError
from rock_tracking.overlay.palette import (
    EDGE_RGB,
    LAYER_TITLES,
    U8,
    categorical_colors,
    colormap_lut,
    joint_set_colors,
    scalar_colors,
)

__all__ = [
    "EDGE_RGB",
    "LAYER_TITLES",
    "LegendEntry",
    "categorical_colors",
    "colormap_lut",
    "composite",
    "draw_legend",
    "joint_set_colors",
    "legend_patch",
    "scalar_colors",
]


@dataclass(frozen=True)
class LegendEntry:
    """One legend block: ``kind`` ``bar`` (colour bar over [vmin, vmax], threshold tick), ``sets`` (J1..Jn
    swatches) or ``line`` (a coloured line)."""

    kind: str
    title: str
    cmap: str = ""
    vmin: float = 0.0
    vmax: float = 1.0
    threshold: float = float("nan")
    labels: tuple[str, ...] = ()
    colors: tuple[tuple[int, int, int], ...] = ()


def _text(img: U8, text: str, org: tuple[int, int], scale: float, color: tuple[int, ...], thick: int = 1) -> None:
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, color, thick, cv2.LINE_AA)


@lru_cache(maxsize=16)
def legend_patch(entries: tuple[LegendEntry, ...], image_height: int) -> U8:
    """The legend as an (h, w, 4) RGBA patch for an image ``image_height`` px tall (cached)."""
    s = max(image_height / 480.0, 0.5)
    fs = 0.42 * s
    line = int(round(16 * s))
    pad = int(round(6 * s))
    width = int(round(132 * s))
    blocks: list[U8] = []
    for e in entries:
        if e.kind == "bar":
            bar_h, bar_w = int(round(110 * s)), int(round(14 * s))
            h = pad + line + bar_h + pad
            b = np.zeros((h, width, 4), np.uint8)
            _text(b, e.title, (pad, pad + line - int(4 * s)), fs, (255, 255, 255, 255))
            lut = colormap_lut(e.cmap)
            ramp = lut[np.linspace(255, 0, bar_h).round().astype(int)]  # top = vmax
            y0, x0 = pad + line, pad
            b[y0 : y0 + bar_h, x0 : x0 + bar_w, :3] = ramp[:, None, :]
            b[y0 : y0 + bar_h, x0 : x0 + bar_w, 3] = 255
            tx = x0 + bar_w + int(4 * s)
            for val, yy in ((e.vmax, y0 + int(8 * s)), ((e.vmin + e.vmax) / 2, y0 + bar_h // 2), (e.vmin, y0 + bar_h)):
                _text(b, f"{val:.2f}", (tx, yy), fs * 0.9, (255, 255, 255, 255))
            if np.isfinite(e.threshold) and e.vmin < e.threshold < e.vmax:
                ty = int(round(y0 + (e.vmax - e.threshold) / (e.vmax - e.vmin) * (bar_h - 1)))
                cv2.line(b, (x0 - 2, ty), (x0 + bar_w + 2, ty), (255, 255, 255, 255), 1)
                _text(b, f"min {e.threshold:.2f}", (tx + int(34 * s), ty + int(4 * s)), fs * 0.8, (200, 200, 200, 255))
            blocks.append(b)
        elif e.kind == "sets":
            rows = len(e.labels)
            h = pad + line * (rows + 1) + pad
            b = np.zeros((h, width, 4), np.uint8)
            _text(b, e.title, (pad, pad + line - int(4 * s)), fs, (255, 255, 255, 255))
            for k, (lab, col) in enumerate(zip(e.labels, e.colors)):
                y = pad + line * (k + 1)
                sw = int(round(11 * s))
                b[y + 2 : y + 2 + sw, pad : pad + sw, :3] = col
                b[y + 2 : y + 2 + sw, pad : pad + sw, 3] = 255
                _text(b, lab, (pad + sw + int(5 * s), y + sw), fs, (255, 255, 255, 255))
            blocks.append(b)
        elif e.kind == "line":
            h = pad + line + pad
            b = np.zeros((h, width, 4), np.uint8)
            yl = pad + line // 2
            col = e.colors[0] if e.colors else EDGE_RGB
            cv2.line(b, (pad, yl), (pad + int(16 * s), yl), (*col, 255), max(1, int(2 * s)))
            _text(b, e.title, (pad + int(22 * s), yl + int(4 * s)), fs, (255, 255, 255, 255))
            blocks.append(b)
        else:
            raise OverlayError(f"legend entry kind {e.kind!r} is unknown; use bar, sets or line")
    if not blocks:
        return np.zeros((0, width, 4), np.uint8)
    patch = np.concatenate(blocks, axis=0)
    bg = patch[..., 3] == 0
    patch[bg] = (0, 0, 0, 140)  # translucent dark background keeps the text legible on bright rock
    return patch


@lru_cache(maxsize=16)
def _premultiplied(
    entries: tuple[LegendEntry, ...], image_height: int
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    patch = legend_patch(entries, image_height)
    a = patch[..., 3:4].astype(np.float32) * np.float32(1.0 / 255.0)
    return (patch[..., :3].astype(np.float32) * a + np.float32(0.5)), (np.float32(1.0) - a)


def composite(img: U8, patch: U8, x: int, y: int) -> None:
    """Alpha-composite RGBA ``patch`` onto RGB ``img`` at (x, y) (clipped to the image), in place."""
    a = patch[..., 3:4].astype(np.float32) * np.float32(1.0 / 255.0)
    _composite_premult(img, patch[..., :3].astype(np.float32) * a + np.float32(0.5), np.float32(1.0) - a, x, y)


def _composite_premult(img: U8, pre: NDArray[np.float32], inv_a: NDArray[np.float32], x: int, y: int) -> None:
    H, W = img.shape[:2]
    h, w = pre.shape[:2]
    x0, y0 = max(x, 0), max(y, 0)
    x1, y1 = min(x + w, W), min(y + h, H)
    if x1 <= x0 or y1 <= y0:
        return
    roi = img[y0:y1, x0:x1]
    sl = (slice(y0 - y, y1 - y), slice(x0 - x, x1 - x))
    roi[...] = (roi * inv_a[sl] + pre[sl]).astype(np.uint8)


@lru_cache(maxsize=16)
def _blend_weights(
    entries: tuple[LegendEntry, ...], image_height: int
) -> tuple[U8, NDArray[np.float32], NDArray[np.float32]]:
    """The legend's RGB, and the per-pixel weights of the image (1 - alpha) and of the legend (alpha)."""
    patch = legend_patch(entries, image_height)
    a = patch[..., 3].astype(np.float32) * np.float32(1.0 / 255.0)
    return np.ascontiguousarray(patch[..., :3]), np.ascontiguousarray(np.float32(1.0) - a), np.ascontiguousarray(a)


def draw_legend(img: U8, entries: tuple[LegendEntry, ...]) -> None:
    """Draw the legend in the top-right corner of ``img`` (RGB, in place; OpenCV's per-pixel blend, a third of
    the time of the same blend in numpy, within 1 of it)."""
    if not entries:
        return
    rgb, w_img, w_leg = _blend_weights(entries, int(img.shape[0]))
    h, w = rgb.shape[:2]
    margin = max(int(round(6 * img.shape[0] / 480.0)), 2)
    x, y = img.shape[1] - w - margin, margin
    if x < 0 or y + h > img.shape[0] or h == 0:  # an image smaller than the legend: clipped
        pre, inv_a = _premultiplied(entries, int(img.shape[0]))
        _composite_premult(img, pre, inv_a, x, y)
        return
    roi = img[y : y + h, x : x + w]
    roi[...] = cv2.blendLinear(np.ascontiguousarray(roi), rgb, w_img, w_leg)
