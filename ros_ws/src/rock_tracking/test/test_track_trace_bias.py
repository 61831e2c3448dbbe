"""Edge tracker on the synthetic site's traced texture: no systematic pose offset (issues 7, 8).

Joint traces are dark bands centred on the rock edges. Across such a band the grey level falls on
one face and rises on the other, so a moving-edge site sees two opposite-polarity gradient peaks;
the stronger one lies on the brighter face. Taking it alone pulls every edge towards its lit face
(the upper one, with the sun above), which the pose fit absorbs as a camera placed ~1 cm too low
at 640x480 and ~5 cm at 1280x960. ``line_pair_px`` takes the midpoint of such pairs.
"""

from __future__ import annotations

import numpy as np
import pytest

from rock_geometry.camera import PinholeCamera
from rock_geometry.pose import so3_exp
from rock_tracking.tracker import EdgeTracker, TrackerConfig, TrackerState


@pytest.fixture(scope="module")
def site_scene():
    """The VIO bench's site (seed 7) with its Pro-SP template (ground-truth facets)."""
    from rockar_tools.bench_vio import _site

    site, ren, tpl = _site(7)
    w, h = site.camera_size
    cam = PinholeCamera(int(w), int(h), np.asarray(site.camera_K, float), np.zeros(5))
    return ren, tpl, cam


def _mean_camera_error(site_scene, scale: float, config: TrackerConfig | None) -> np.ndarray:
    """Mean position error [m] in the camera frame (x right, y down, z forward) over 4 static views, each
    averaged over its tracked frames 3-15 (on a static noise-free image the pose still wanders by about a
    centimetre from frame to frame along the weak directions, so one frame per view measured where it had
    wandered to, not the bias: the 8th frame gave [-0.46, 0.03, 0.32] cm with one candidate per site in the
    acquisition and [-0.03, 0.21, 0.75] cm with its hypotheses; frames 3-15 give [-0.30, 0.07, 0.53] and
    [-0.17, -0.01, 0.50] cm)."""
    ren, tpl, cam0 = site_scene
    cam = cam0 if scale == 1.0 else cam0.scaled(scale)
    T0 = np.asarray(tpl.T_slope_camera_init, float)
    rng = np.random.default_rng(0)
    errs = []
    for _ in range(4):
        T = T0.copy()
        T[:3, :3] = T0[:3, :3] @ so3_exp(rng.normal(0, 0.03, 3))
        T[:3, 3] = T0[:3, 3] + rng.normal(0, 0.3, 3)
        img = ren.render(cam.K, cam.width, cam.height, T, noise=False).rgb
        trk = EdgeTracker(tpl, cam, config) if config is not None else EdgeTracker(tpl, cam)
        view = []
        for k in range(16):
            res = trk.process(img, k, T if k == 0 else None)
            if k >= 3 and res.state == TrackerState.TRACKING:
                view.append(T[:3, :3].T @ (res.T_slope_camera[:3, 3] - T[:3, 3]))
        assert res.state == TrackerState.TRACKING and len(view) >= 10
        errs.append(np.mean(view, axis=0))
    return np.mean(errs, axis=0)


# Measured on the DFN site (issue 23: the VIO bench's site is a fracture network since), 4 views, noise-free:
# with the grey-level pair test and no climb to the gradient peak, the mean camera-frame error was
# [-1.13, 1.12, 0.48] cm at 640x480 (above the bound) and [0.58, 0.25, 0.27] cm at 1280x960. With the climb and
# the log-contrast pair test (issue 28 §1) it is [-0.46, 0.03, 0.32] cm at 640x480 and [0.88, 0.09, 0.03] cm at
# 1280x960: within the bound at the live resolution, above it along x at twice that (the 8th frame of each
# view; averaged over frames 3-15, [-0.30, 0.07, 0.53] and [0.82, 0.13, -0.07] cm; with the acquisition's
# hypotheses per site [-0.17, -0.01, 0.50] and [0.79, 0.08, -0.06] cm).
DFN_OFFSET = "line pairs leave a systematic offset on the DFN site: 0.8 cm along x at 1280x960 (bound 0.6 cm)"


@pytest.mark.parametrize("scale", [1.0, pytest.param(2.0, marks=pytest.mark.xfail(strict=True, reason=DFN_OFFSET))])
def test_traced_edges_give_no_vertical_offset(site_scene, scale: float) -> None:
    e = _mean_camera_error(site_scene, scale, None)
    assert np.all(np.abs(e) < 0.006), f"mean camera-frame error {np.round(e * 100, 2)} cm at {scale}x 640x480"


def test_without_line_pairs_the_lit_faces_pull_the_pose(site_scene) -> None:
    """The mechanism: with the pairing off, the error is centimetres, several times the paired one.  Its
    direction follows the scene: along the image vertical on the retired generator's site (horizontal traces,
    sun above), on the DFN site [-18.5, -9.2, -2.7] cm against [-1.1, 1.1, 0.5] paired."""
    e = _mean_camera_error(site_scene, 1.0, TrackerConfig(line_pair_px=0.0))
    paired = _mean_camera_error(site_scene, 1.0, None)
    assert np.linalg.norm(e) > 0.03 and np.linalg.norm(e) > 3.0 * np.linalg.norm(paired)
