"""Colours of the joint sets, shared by the files (PLY/LAS ``red green blue``, ``joint_sets.json``) and figures."""

from __future__ import annotations

import matplotlib
import numpy as np
from numpy.typing import NDArray

NONE_COLOUR = (160, 160, 160)
"""RGB of points in no set."""


def set_colours(n: int) -> NDArray[np.uint8]:
    """(n, 3) uint8 distinct colours for sets J1…Jn (matplotlib tab10, then tab20)."""
    cmap = matplotlib.colormaps["tab10" if n <= 10 else "tab20"]
    return np.array([np.round(np.array(cmap(i % cmap.N)[:3]) * 255) for i in range(n)], dtype=np.uint8).reshape(n, 3)
