"""The overlay's committed colour-map table (rock_tracking.overlay.colormaps) against matplotlib itself."""

from __future__ import annotations

import subprocess
import sys

import matplotlib
import numpy as np
import pytest

from rock_tracking.overlay import colormaps
from rock_tracking.overlay.config import OverlayConfig, OverlayError
from rock_tracking.overlay.legend import scalar_colors


def test_the_table_holds_every_matplotlib_map_with_its_colours() -> None:
    """Same names, and per map the same 256 colours as sampling matplotlib's map (the offline figures')."""
    table = colormaps._table()
    assert sorted(table) == sorted(matplotlib.colormaps)  # regenerate: python -m rock_tracking.overlay.colormaps
    for name in matplotlib.colormaps:
        want = np.round(matplotlib.colormaps[name](np.linspace(0.0, 1.0, 256))[:, :3] * 255.0).astype(np.uint8)
        assert np.array_equal(colormaps.lookup(name), want), name


def test_susceptibility_colours_are_matplotlibs() -> None:
    v = np.random.default_rng(0).random(1000).astype(np.float32)
    rgb, _w = scalar_colors(v, "turbo", 0.0, 1.0, 0.0)
    q = np.round(np.clip(v * 255.0, 0, 255)).astype(np.intp)
    want = np.round(matplotlib.colormaps["turbo"](np.linspace(0.0, 1.0, 256))[:, :3] * 255.0).astype(np.uint8)[q]
    assert np.array_equal(rgb, want)


def test_unknown_names_are_refused_and_the_renderer_loads_no_matplotlib() -> None:
    with pytest.raises(OverlayError, match="colormap"):
        OverlayConfig(colormap="no_such_map")
    code = (
        "import sys\n"
        "from rock_tracking.overlay import OverlayConfig\n"
        "from rock_tracking.overlay.legend import scalar_colors\n"
        "OverlayConfig(colormap='viridis_r')\n"
        "scalar_colors([0.5], 'turbo', 0.0, 1.0, 0.0)\n"
        "print('matplotlib' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
