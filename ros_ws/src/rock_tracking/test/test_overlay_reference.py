"""Reference images of the overlay: each layer (and the lost-pose banner) on one synthetic frame.

The PNGs under ``test/data/overlay/`` (320x240) are what the overlay looked like when they were
committed; this test renders the same frames and compares them within a tolerance (mean absolute
difference and the share of clearly different pixels), so a change in the projection, the
occlusion, the colours or the legend shows up.  Look at them after a deliberate change, then
regenerate with::

    ROCKAR_REGEN_OVERLAY_PNG=1 .venv/bin/python -m pytest ros_ws/src/rock_tracking/test/test_overlay_reference.py

Frame: :func:`rock_sim.overlay_scene.block_scene` (a wall with four blocks, defined in
that module so the images do not depend on the site generator), seen obliquely by the 320x240
camera of :func:`~rock_sim.overlay_scene.block_view` (mild distortion), Lambert-shaded by
:func:`~rock_sim.overlay_scene.shade`; layers of :func:`~rock_sim.overlay_scene.block_layers`.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from rock_msgs_py import rosenv

rosenv.apply()

from rock_sim.overlay_scene import block_layers, block_scene, block_view, shade  # noqa: E402
from rock_tracking.overlay import OverlayConfig, OverlayRenderer, PoseStatus  # noqa: E402

DATA = Path(__file__).resolve().parent / "data" / "overlay"
REGEN = os.environ.get("ROCKAR_REGEN_OVERLAY_PNG", "") not in ("", "0")
CASES = {
    "joint_sets": (["joint_sets"], PoseStatus("EDGE", 0.86, 12.0)),
    "planar": (["planar"], PoseStatus("EDGE", 0.86, 12.0)),
    "wedge": (["wedge"], PoseStatus("VIO", 0.31, 1.5)),
    "toppling": (["toppling"], PoseStatus("EDGE", 0.74, 3.0)),
    "template_edges": (["joint_sets", "template_edges"], PoseStatus("EDGE", 0.9, 30.0)),
    "lost": (["planar"], PoseStatus("NONE", float("nan"), 4.2)),
}
MEAN_TOL = 1.5  # mean |difference| over all pixels and channels [grey levels]
BIG_DIFF = 48  # a pixel differs clearly when a channel differs by more than this ...
BIG_SHARE = 0.01  # ... and at most this share of pixels may


@pytest.fixture(scope="module")
def frames() -> dict[str, np.ndarray]:
    scene = block_scene()
    cam, T = block_view(0.5)
    image, _ = shade(scene, cam, T)
    r = OverlayRenderer(cam, OverlayConfig())
    for name, layer in block_layers(scene).items():
        r.set_layer(name, layer["xyz"], values=layer["values"])
    r.set_layer("template_edges", scene.edges)
    out = {}
    for case, (layers, status) in CASES.items():
        r.set_config(OverlayConfig(layers=layers))
        out[case] = r.render(image, T, status)
        if case != "lost":
            assert r.info.drawn, case
    return out


@pytest.mark.parametrize("case", list(CASES))
def test_overlay_matches_reference_png(frames: dict[str, np.ndarray], case: str) -> None:
    img = frames[case]
    path = DATA / f"{case}.png"
    if REGEN:
        DATA.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    assert path.is_file(), f"{path} is missing; regenerate with ROCKAR_REGEN_OVERLAY_PNG=1 (see module docstring)"
    ref = cv2.cvtColor(cv2.imread(str(path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    assert ref.shape == img.shape
    diff = np.abs(ref.astype(np.int16) - img.astype(np.int16))
    assert diff.mean() <= MEAN_TOL, f"{case}: mean difference {diff.mean():.2f} > {MEAN_TOL}"
    share = np.mean(diff.max(axis=2) > BIG_DIFF)
    assert share <= BIG_SHARE, f"{case}: {share:.2%} of the pixels differ by more than {BIG_DIFF}"


def test_reference_images_differ_between_layers(frames: dict[str, np.ndarray]) -> None:
    """The comparison can fail: every case looks different from every other by more than the tolerance."""
    names = list(frames)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            d = np.abs(frames[a].astype(np.int16) - frames[b].astype(np.int16))
            assert d.mean() > MEAN_TOL or np.mean(d.max(axis=2) > BIG_DIFF) > BIG_SHARE, (a, b)
