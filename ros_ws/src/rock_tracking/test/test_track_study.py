"""The tracker study's pieces (rockar_tools.bench_tracker_study): seed lists, the search at the truth, summary."""

from __future__ import annotations

import numpy as np

from rock_geometry.camera import PinholeCamera
from rock_sim.tracker_scene import BlockRenderer, block_scene, edge_contrast
from rock_tracking.tracker import TrackerConfig
from rockar_tools.bench_tracker_study import _seeds, search_at_truth, summary

CAM = PinholeCamera(320, 240, np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]]), [-0.1, 0.02, 0, 0, 0])


def test_seed_lists() -> None:
    assert _seeds("0-2,5") == [0, 1, 2, 5]
    assert _seeds("3") == [3]


def test_search_at_the_truth_counts_clamped_sites_only_without_the_climb() -> None:
    sc = block_scene(0)
    tpl = sc.template(CAM, kind="PRO_SP", edges=edge_contrast(sc) >= 15.0)
    T = np.asarray(sc.T_slope_camera_init, float)
    img = BlockRenderer(sc).render(CAM, T, rng=np.random.default_rng(0))
    gray = img if img.ndim == 2 else img[:, :, 0]
    old = search_at_truth(tpl, CAM, gray, T, TrackerConfig(line_pair_contrast="grey", peak_climb=False))
    new = search_at_truth(tpl, CAM, gray, T, TrackerConfig())
    assert old["sites"] > 50 and new["sites"] > 50
    assert old["clamped"] > 0.05 * old["sites"]  # samples on a flank, parabola at +-0.5 px
    assert new["clamped"] == 0
    assert new["abs_offset"] < 1.0 and new["edge_bias"] < 0.5  # the template is the scene's own geometry


def test_summary_pools_the_frames_and_takes_medians_of_the_sequences() -> None:
    rows = [
        {
            "t_pct_series": [0.1, 0.2, np.nan],
            "r_deg_series": [0.1, 0.1, np.nan],
            "t_pct": 0.15,
            "r_deg": 0.1,
            "reproj_p95_px": 1.0,
            "paired": 0.5,
            "clamped": 0.0,
        },
        {
            "t_pct_series": [0.3, 0.4],
            "r_deg_series": [0.2, 0.3],
            "t_pct": 0.35,
            "r_deg": 0.25,
            "reproj_p95_px": 2.0,
            "paired": 0.7,
            "clamped": 0.2,
        },
    ]
    s = summary(rows)
    assert np.isclose(s["t_pct_pooled"], 0.25) and np.isclose(s["r_deg_pooled"], 0.15)
    assert np.isclose(s["t_pct_median_of_sequences"], 0.25) and np.isclose(s["reproj_p95_median"], 1.5)
    assert np.isclose(s["clamped_median"], 0.1)
