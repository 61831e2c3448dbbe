"""Edge tracker acquisition from a start pose tens of pixels off (issue 28 §1).

While waiting for init the search starts from the anchor (the template's predefined pose), not from the
last frame. The bench's init trial 14 (DFN site seed 2, camera 0.17 m / 2.8 deg off that pose, held still)
puts the true edges a median 9 level px away on the coarsest level, near the end of the 10 px window.
There, "the candidate nearest the prediction among those >= half the strongest" picked a neighbour
edge at 56 % of the sites (the strongest candidate: 35 %), the first frame's fit ran 9-10 deg away and
the trial initialised on its 8th frame with the former search, never with the climb and log-contrast
pairs. With the strongest candidate on the acquisition's coarse levels (``experimental.acquisition_nearest_ratio``
1) it converges on the first frame. That rule is not the default: on the chain bench's field camera it lost
3 of 15 CENTER-template inits (docs/bench/tracker_profile.md). The default keeps the nearest rule and several
hypotheses per site on the coarse levels (``acquisition_hypotheses``): the IRLS re-associates each site with
its hypothesis nearest the model as the pose moves, and the first frame converges too.
"""

from __future__ import annotations

import numpy as np
import pytest

from rock_geometry.pose import so3_exp
from rock_tracking.tracker import EdgeTracker, TrackerConfig, TrackerState, pose_delta

#: the bench's init trial 14, relative to the predefined pose: camera-centre shift [m], rotation [deg]
#: (applied on the right, as ``bench_tracker.perturb``)
TRIAL14_DT = np.array([-0.0078, 0.0393, 0.1614])
TRIAL14_DW_DEG = np.array([2.534, 0.724, -0.835])


@pytest.fixture(scope="module")
def trial14():
    """Site seed 2's Pro-SP template, camera, the trial's true pose and four noisy renders at 6650 lux."""
    from rockar_tools.bench_tracker import _site_scenario

    templates, cam, render, _ = _site_scenario(2)
    tpl = templates["PRO_SP"]
    T0 = np.asarray(tpl.T_slope_camera_init, dtype=np.float64)
    T = T0.copy()
    T[:3, :3] = T0[:3, :3] @ so3_exp(np.deg2rad(TRIAL14_DW_DEG))
    T[:3, 3] = T0[:3, 3] + TRIAL14_DT
    rng = np.random.default_rng(14)
    return tpl, cam, T, [render(T, 6650.0, rng) for _ in range(4)]


def _acquire(trial14, cfg: TrackerConfig) -> tuple[float, int]:
    """(rotation error [deg] of the first frame, index of the first TRACKING frame or -1 within 12 frames)."""
    tpl, cam, T, imgs = trial14
    trk = EdgeTracker(tpl, cam, cfg)
    first, init = float("nan"), -1
    for i in range(12):
        res = trk.process(imgs[i % 4], i)
        if i == 0:
            first = pose_delta(res.T_slope_camera, T)[1]
        if res.state == TrackerState.TRACKING:
            init = i
            break
    return first, init


@pytest.mark.parametrize("plain", [True, False])
def test_strongest_candidate_on_the_coarse_acquisition_levels_converges_on_the_first_frame(
    trial14, plain: bool
) -> None:
    cfg = TrackerConfig(acquisition_nearest_ratio=1.0, acquisition_plain_search=plain, acquisition_hypotheses=1)
    first, init = _acquire(trial14, cfg)
    assert first < 1.0  # deg; the true pose is 2.8 deg from the start
    assert init == cfg.init_frames - 1  # the first three frames are good: TRACKING on the third


def test_hypotheses_on_the_coarse_acquisition_levels_converge_on_the_first_frame(trial14) -> None:
    """The default: the nearest rule, the tracking search, three hypotheses per site on the coarse levels."""
    cfg = TrackerConfig()
    assert cfg.acquisition_hypotheses > 1
    first, init = _acquire(trial14, cfg)
    assert first < 1.0  # deg
    assert init == cfg.init_frames - 1


@pytest.mark.parametrize("plain", [True, False])
def test_nearest_candidate_at_the_coarse_acquisition_levels_runs_away(trial14, plain: bool) -> None:
    """The nearest candidate on every level and one hypothesis per site (main's rule before), either search."""
    cfg = TrackerConfig(acquisition_plain_search=plain, acquisition_hypotheses=1)
    first, init = _acquire(trial14, cfg)
    assert first > 5.0
    assert init != cfg.init_frames - 1
