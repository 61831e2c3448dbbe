"""rock_geometry.colors: the joint-set colour table equals matplotlib's tab10 / tab20, rounded to 8 bits."""

from __future__ import annotations

import matplotlib
import numpy as np
import pytest

from rock_geometry.colors import set_colors


def _reference(n: int) -> np.ndarray:
    cm = matplotlib.colormaps["tab10" if n <= 10 else "tab20"]
    return np.round(np.array([cm(i % cm.N)[:3] for i in range(n)]).reshape(-1, 3) * 255).astype(np.uint8)


@pytest.mark.parametrize("n", [0, 1, 4, 10, 11, 20, 23])
def test_set_colors_match_matplotlib(n: int) -> None:
    got = set_colors(n)
    assert got.shape == (n, 3) and got.dtype == np.uint8
    np.testing.assert_array_equal(got, _reference(n))
