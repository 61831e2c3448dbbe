"""KLT front end: tracks refined against their reference frame do not drift (issue 8)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from rock_geometry.camera import PinholeCamera
from rock_tracking.vio.frontend import KltFrontEnd

W, H = 320, 240


def _texture(rng: np.random.Generator) -> np.ndarray:
    """A smooth random texture, larger than the frame (so shifted crops stay inside)."""
    base = rng.random((H + 80, W + 80)).astype(np.float32)
    img = cv2.GaussianBlur(base, (0, 0), 2.0)
    return (img - img.min()) / (img.max() - img.min())


def _frame(tex: np.ndarray, shift: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The texture seen through a camera displaced by ``shift`` [px] (sub-pixel, bilinear) + sensor noise."""
    M = np.array([[1.0, 0.0, -40.0 + shift[0]], [0.0, 1.0, -40.0 + shift[1]]], np.float32)
    img = cv2.warpAffine(tex, M, (W, H), flags=cv2.INTER_LINEAR)
    img = img * 200.0 + 25.0 + rng.normal(0.0, 4.0, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def _run(seed: int, reference: bool, n_frames: int = 150, reference_scale: float = 1.0) -> float:
    """Median error [px] of the tracks that lived through the whole sequence."""
    rng = np.random.default_rng(seed)
    tex = _texture(rng)
    steps = rng.normal(0.0, 0.35, (n_frames, 2))
    steps[0] = 0.0
    path = np.cumsum(steps, axis=0)  # scene displacement in the image [px]
    noise_rng = np.random.default_rng([seed, 1])
    cam = PinholeCamera(W, H, np.array([[260.0, 0, W / 2], [0, 260.0, H / 2], [0, 0, 1]]), np.zeros(5))
    fe = KltFrontEnd(
        cam, max_features=80, min_features=10, scale=0.5, reference=reference, reference_scale=reference_scale
    )
    first = fe.process(_frame(tex, path[0], noise_rng))
    start = dict(zip(first.ids.tolist(), first.px, strict=True))
    for k in range(1, n_frames):
        f = fe.process(_frame(tex, path[k], noise_rng))
    err = [np.linalg.norm(px - (start[i] + path[-1])) for i, px in zip(f.ids.tolist(), f.px, strict=True) if i in start]
    assert len(err) >= 20, f"only {len(err)} tracks survived"
    assert all(img.shape == (round(H * reference_scale), round(W * reference_scale)) for img in fe._refs.values())
    return float(np.median(err))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_reference_tracks_do_not_drift(seed: int) -> None:
    chained = _run(seed, reference=False)
    anchored = _run(seed, reference=True)
    assert anchored < 0.08, f"anchored tracks are {anchored:.3f} px off after 150 frames"
    assert anchored < 0.75 * chained, f"anchored {anchored:.3f} px vs chained {chained:.3f} px"


@pytest.mark.parametrize("seed", [0, 1])
def test_reference_refinement_on_a_smaller_image_still_stops_the_drift(seed: int) -> None:
    """klt_reference_width_px: large frames are refined on a scaled copy (cheaper); positions stay in
    full-resolution pixels and the tracks stay anchored."""
    chained = _run(seed, reference=False)
    half = _run(seed, reference=True, reference_scale=0.5)
    assert half < 0.08, f"anchored tracks (refined at half size) are {half:.3f} px off after 150 frames"
    assert half < 0.75 * chained, f"anchored at half size {half:.3f} px vs chained {chained:.3f} px"


def test_reference_images_are_released() -> None:
    """Reference frames are kept only while a track still uses them."""
    rng = np.random.default_rng(5)
    tex = _texture(rng)
    cam = PinholeCamera(W, H, np.array([[260.0, 0, W / 2], [0, 260.0, H / 2], [0, 0, 1]]), np.zeros(5))
    fe = KltFrontEnd(cam, max_features=60, min_features=40, scale=0.5, reference=True)
    for k in range(60):  # a steady pan: tracks leave the image, new ones come in from new frames
        fe.process(_frame(tex, np.array([1.2 * k, 0.0]), rng))
        live = set(fe._ref_of.tolist())
        assert set(fe._refs) <= live | {fe._frame}
    assert 0 < len(fe._refs) < 30
    fe.reset()
    assert fe._refs == {}
