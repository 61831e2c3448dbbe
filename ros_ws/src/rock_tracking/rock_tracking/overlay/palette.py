"""The overlay's colours without its drawing: colour maps, joint-set palette, layer titles (no OpenCV).

:mod:`rock_tracking.overlay.legend` draws the legend with OpenCV and re-exports these; the field view, which sends
only the legend's colours to its page, imports this module and so loads no OpenCV (11-35 MB resident, issue 28 §2).
Colours come from matplotlib's colour maps (the same maps as the offline figures of
``rock_susceptibility.kin_outputs``, read from the committed table of :mod:`rock_tracking.overlay.colormaps`);
joint sets use its categorical palette :func:`rock_geometry.colors.set_colors` so J1..Jn look the same in the
AR view and in the reports.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rock_tracking.overlay.colormaps import lookup
from rock_tracking.overlay.config import OverlayError

U8 = NDArray[np.uint8]

LAYER_TITLES = {
    "joint_sets": "joint sets",
    "planar": "planar sliding",
    "wedge": "wedge sliding",
    "toppling": "toppling",
    "template_edges": "template edges",
}
EDGE_RGB = (0, 255, 255)


def scalar_colors(values: ArrayLike, cmap: str, vmin: float, vmax: float, threshold: float) -> tuple[U8, U8]:
    """Colours ``(N, 3)`` uint8 of ``values`` over [vmin, vmax] and weights ``(N,)`` (255 drawn, 0 hidden).

    Values below ``threshold`` or NaN get weight 0: not drawn, but their points still occlude.
    """
    v = np.asarray(values, dtype=np.float32).reshape(-1)
    with np.errstate(invalid="ignore"):
        q = np.clip((v - vmin) * (255.0 / (vmax - vmin)), 0.0, 255.0)
        q = np.nan_to_num(q, nan=0.0)
        weight = np.where(np.isfinite(v) & (v >= threshold), 255, 0).astype(np.uint8)
    return colormap_lut(cmap)[np.round(q).astype(np.intp)], weight


def joint_set_colors(n: int) -> U8:
    """(n, 3) uint8 colours of joint sets J1..Jn (the palette of the offline figures)."""
    from rock_geometry.colors import set_colors

    return np.asarray(set_colors(max(int(n), 1)), np.uint8)[: max(int(n), 0)]


def categorical_colors(ids: ArrayLike, n_sets: int | None = None) -> tuple[U8, U8, int]:
    """Colours and weights of integer set ids (float input rounded); id < 0 or NaN = no set (weight 0).

    Returns ``(rgb (N, 3), weight (N,), n_sets)``.
    """
    a = np.asarray(ids, dtype=np.float64).reshape(-1)
    ok = np.isfinite(a) & (a >= 0)
    idx = np.where(ok, np.round(np.nan_to_num(a, nan=-1.0)), -1).astype(np.int64)
    n = int(n_sets) if n_sets is not None else (int(idx.max()) + 1 if idx.size and idx.max() >= 0 else 0)
    pal = joint_set_colors(max(n, 1))
    rgb = np.zeros((a.size, 3), np.uint8)
    keep = ok & (idx < n)
    rgb[keep] = pal[idx[keep]]
    return rgb, np.where(keep, 255, 0).astype(np.uint8), n


def colormap_lut(name: str) -> U8:
    """(256, 3) uint8 RGB table of matplotlib colour map ``name`` (:mod:`rock_tracking.overlay.colormaps`)."""
    lut = lookup(name)
    if lut is None:
        raise OverlayError(f"colour map {name!r} is unknown; use a matplotlib name such as turbo or viridis")
    return lut
