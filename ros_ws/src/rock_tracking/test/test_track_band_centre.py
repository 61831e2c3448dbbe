"""The search kernel on synthetic 2-D profiles: a dark band with unequal flanks, a step off the prediction.

A joint trace is a band of low grey level along an edge. When the faces on its two sides are lit
differently, the band's two flanks have unequal grey-level steps (the shaded side's rise is weak), but
similar log-contrast. The tracker's default search must still put such a band at its centre, and a step
edge at the step wherever the prediction is (not at the prediction +-0.5 px, the sub-pixel clamp).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rock_tracking.tracker import TrackerConfig
from rock_tracking.tracker.fused import search_edges_nb
from rock_tracking.tracker.moving_edges import SiteState
from rock_tracking.tracker.tracker import search_mode_args, search_peak_args, search_rule_args

W, H, SS = 64, 40, 8  # image size [px], supersampling of the synthetic profile
BOUND_PX = 0.25  # how far from the band's centre / the step the kernel may put the edge


def _image(profile, blur_px: float = 0.7, vertical: bool = True) -> np.ndarray:
    """A uint8 image whose grey level along x (vertical=True) or y is ``profile(coordinate)``, box-sampled
    per pixel (pixel centres at integer coordinates) and blurred by a Gaussian of ``blur_px``."""
    xs = (np.arange(W * SS) + 0.5) / SS - 0.5
    row = np.asarray(profile(xs), float).reshape(W, SS).mean(axis=1)
    k = np.exp(-0.5 * (np.arange(-5, 6) / blur_px) ** 2)
    row = np.convolve(np.pad(row, 5, mode="edge"), k / k.sum(), "valid")
    full = np.tile(np.clip(np.round(row), 0, 255).astype(np.uint8), (W, 1))  # W x W, varying along x
    return np.ascontiguousarray(full[:H] if vertical else full.T[:, :H])


def _search(img: np.ndarray, u: float, normal: tuple[float, float], cfg: TrackerConfig, vertical: bool):
    """Sites along the line x = u (vertical) or y = u, searched along ``normal``; returns (position, flags)."""
    n = 16
    along = np.linspace(10.0, 29.0, n)
    uv = np.c_[np.full(n, u), along] if vertical else np.c_[along, np.full(n, u)]
    nrm = np.tile(np.asarray(normal, float), (n, 1))
    state = np.zeros(n, np.int8)
    x, off, strength, flags = np.zeros((n, 2)), np.zeros(n), np.zeros(n), np.zeros(n, np.int8)
    search_edges_nb(
        img,
        0.125,
        n,
        uv,
        nrm,
        state,
        cfg.search_range_px,
        3.0,
        math.cos(math.radians(cfg.normal_threshold_deg)),
        *search_rule_args(cfg, 0),
        x,
        off,
        strength,
        *search_mode_args(cfg),
        flags,
        *search_peak_args(cfg),
    )
    assert np.all(state == SiteState.OK)
    return x[:, 0 if vertical else 1], flags


@pytest.mark.parametrize("vertical", [True, False])
@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("prediction", [-1.2, 0.0, 0.7])
@pytest.mark.parametrize("shaded", [100.0, 80.0])
def test_dark_band_between_a_lit_and_a_shaded_face_is_located_at_its_centre(
    vertical: bool, sign: float, prediction: float, shaded: float
) -> None:
    """A 3 px band of grey 20 between a face of 200 and one of ``shaded``: flanks of 180 and 80 or 40 grey
    levels (a 0.44 / 0.33 ratio, below ``line_pair_ratio`` 0.5), of log-contrast 2.3 and 1.6 / 1.4."""
    c = 30.3

    def profile(xs: np.ndarray) -> np.ndarray:
        return np.where(xs < c - 1.5, 200.0, np.where(xs < c + 1.5, 20.0, shaded))

    img = _image(profile, vertical=vertical)
    normal = (sign, 0.0) if vertical else (0.0, sign)
    pos, flags = _search(img, c + prediction, normal, TrackerConfig(), vertical)
    assert np.all(flags & 1)  # every site took the band's two flanks
    assert np.max(np.abs(pos - c)) <= BOUND_PX, pos - c


@pytest.mark.parametrize("prediction", [-1.3, -0.6, 0.0, 0.8, 1.6])
def test_a_step_is_located_at_the_step_wherever_the_prediction_is(prediction: float) -> None:
    """A blurred step (no band): the site goes to the gradient peak, not to the sample nearest the prediction."""
    c = 31.6
    img = _image(lambda xs: np.where(xs < c, 170.0, 60.0), blur_px=1.2)
    pos, flags = _search(img, c + prediction, (1.0, 0.0), TrackerConfig(), True)
    assert not np.any(flags & 2)  # no sub-pixel offset at its clamp
    assert np.max(np.abs(pos - c)) <= 0.1, pos - c


def test_an_equal_flank_dark_line_and_a_bright_ridge_keep_their_rules() -> None:
    """A dark line on one face pairs (at its centre); a bright ridge between two dark faces does not pair."""
    c = 30.3
    dark = _image(lambda xs: np.where(np.abs(xs - c) < 1.5, 40.0, 160.0))
    pos, flags = _search(dark, c + 0.4, (1.0, 0.0), TrackerConfig(), True)
    assert np.all(flags & 1) and np.max(np.abs(pos - c)) <= 0.1
    ridge = _image(lambda xs: np.where(np.abs(xs - c) < 1.5, 160.0, 40.0))
    _, flags = _search(ridge, c + 0.4, (1.0, 0.0), TrackerConfig(), True)
    assert not np.any(flags & 1)
