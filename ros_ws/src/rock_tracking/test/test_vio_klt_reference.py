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


def test_locked_mode_runs_the_refinement_and_the_backward_check_one_call_in_n(monkeypatch: pytest.MonkeyPatch) -> None:
    """klt_locked_*_every: while ``locked``, the reference refinement and the backward KLT run on the first locked
    call and then one in N; unlocked calls always run both; N = 1 gives exactly today's tracks."""
    rng = np.random.default_rng(3)
    tex = _texture(rng)
    noise = np.random.default_rng(4)
    frames = [_frame(tex, np.array([0.4 * k, -0.25 * k]), noise) for k in range(14)]
    locked = [False, False, True, True, True, True, True, False, True, True, True, True, True, True]
    cam = PinholeCamera(W, H, np.array([[260.0, 0, W / 2], [0, 260.0, H / 2], [0, 0, 1]]), np.zeros(5))

    def run(every_ref: int, every_back: int) -> tuple[list[np.ndarray], list[tuple[bool, int]]]:
        calls: list[tuple[int, int]] = []  # (image height, maxLevel) of each KLT call
        real = cv2.calcOpticalFlowPyrLK

        def counting(prev: np.ndarray, nxt: np.ndarray, *a: object, **kw: object) -> object:
            calls.append((prev.shape[0], int(kw["maxLevel"])))  # type: ignore[call-overload]
            return real(prev, nxt, *a, **kw)

        monkeypatch.setattr(cv2, "calcOpticalFlowPyrLK", counting)
        fe = KltFrontEnd(
            cam, max_features=60, min_features=20, locked_reference_every=every_ref, locked_backward_every=every_back
        )
        px, per_call = [], []
        for img, lk in zip(frames, locked, strict=True):
            calls.clear()
            fe.locked = lk
            px.append(fe.process(img).px)
            levels = [lvl for _, lvl in calls]
            forward_backward = sum(1 for lvl in levels if lvl == fe.levels)
            refinements = sum(1 for lvl in levels if lvl == fe.reference_levels)
            per_call.append((forward_backward, refinements > 0))
        monkeypatch.setattr(cv2, "calcOpticalFlowPyrLK", real)
        return px, per_call  # type: ignore[return-value]

    base_px, base_calls = run(1, 1)
    same_px, _ = run(1, 1)
    for a, b in zip(base_px, same_px, strict=True):
        np.testing.assert_array_equal(a, b)
    assert all(fb == 2 and ref for fb, ref in base_calls[1:])  # every call: forward + backward + refinement
    _, calls = run(2, 3)
    # locked runs: frames 2-6 (1st, 2nd, ... locked call), frame 7 unlocked, frames 8-13 locked again
    k = 0
    for i, (lk, (fb, ref)) in enumerate(zip(locked, calls, strict=True)):
        if i == 0:
            continue  # nothing to track yet
        k = k + 1 if lk else 0
        want_ref = k == 0 or (k - 1) % 2 == 0
        want_back = k == 0 or (k - 1) % 3 == 0
        assert (fb, ref) == (2 if want_back else 1, want_ref), (i, k)
