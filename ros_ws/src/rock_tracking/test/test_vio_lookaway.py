"""A short synthetic look-away session (site renderer, 160x120, seeded) through the VIO fallback:
drift stays bounded out of view, the re-lock is reported, nothing is NaN, and runs are deterministic."""

from __future__ import annotations

import numpy as np
import pytest

from rock_msgs_py.camera import PinholeCamera
from rock_msgs_py.pose import so3_log
from rock_tracking.vio import VioConfig
from rock_tracking.vio.metrics import segment_metrics, summarise
from rock_tracking.vio.replay import OracleEdgeSource, render_session, replay


@pytest.fixture(scope="module")
def session_frames():
    from rock_susceptibility.sim.render import SiteRenderer
    from rock_susceptibility.sim.site import default_spec, generate_site
    from rock_tracking.sim.session import SessionConfig, SyntheticSession

    site = generate_site(default_spec(7, width_m=15.0, height_m=12.0, point_spacing_m=0.1, texel_m=0.02,
                                      make_cloud=False))  # fmt: skip
    ren = SiteRenderer.from_site(site)
    cam = PinholeCamera(640, 480, np.asarray(site.camera_K, dtype=np.float64), np.zeros(5)).scaled(0.25)

    def render(K, width, height, T, **kw):  # noqa: ANN001, ANN003, ANN202 - RenderFn
        return ren.render(K, width, height, T, **kw).rgb

    sess = SyntheticSession(render, cam, np.asarray(site.T_slope_camera_init),
                            SessionConfig(scenario="look_away", seconds=12.5, seed=3),
                            tir_corners=np.asarray(site.tir_corners))  # fmt: skip
    return sess, render_session(sess)


def _run(sess, frames):  # noqa: ANN001, ANN202
    imu = sess.imu()
    cfg = VioConfig(process_scale=1.0, klt_window_px=15, feature_min_distance_px=8.0, none_after_s=15.0)
    return replay(sess.camera, frames, sess.imu_stamps_ns(), imu.gyro, imu.accel, OracleEdgeSource(seed=3), cfg)


def test_look_away_drift_bounded_relock_reported_and_deterministic(session_frames) -> None:  # noqa: ANN001
    sess, frames = session_frames
    assert sum(1 for f in frames if not f.in_view) > 90  # > 3 s with the target out of view
    recs = _run(sess, frames)
    segs = segment_metrics(recs)
    assert len(segs) == 1
    seg = segs[0]
    assert seg["relocked"] and seg["duration_s"] > 5.0
    assert seg["sources"]["VIO"] >= 150  # the VIO carried the pose for >= 5 s
    # bounded drift over the whole out-of-view segment (tablet-grade IMU, textureless ground views)
    first = next(i for i, r in enumerate(recs) if r.source == "EDGE")
    after = recs[first + 1 :]  # the first EDGE frame initialises the VIO
    errs = [np.linalg.norm(r.T_vio[:3, 3] - r.T_gt[:3, 3]) for r in after if r.source != "EDGE"]
    rot = [np.rad2deg(np.linalg.norm(so3_log(r.T_gt[:3, :3].T @ r.T_vio[:3, :3]))) for r in after]
    assert max(errs) < 0.3 and max(rot) < 1.0
    assert seg["jump_m"] < 0.3 and seg["jump_m"] == pytest.approx(errs[-1], abs=0.05)
    s = summarise(recs)
    assert s["nan_poses"] == 0 and s["covariance_ok"]
    assert all(np.all(np.isfinite(r.cov_out)) and np.all(np.isfinite(r.T_out)) for r in recs)
    # covariance honest: the VIO 1-sigma at the end of the segment is not below the actual error / 3
    last = [r for r in recs if r.source != "EDGE"][-1]
    assert np.sqrt(np.max(np.diag(last.cov_vio)[:3])) > errs[-1] / 3.0
    # determinism: the same input twice gives identical poses
    again = _run(sess, frames)
    assert all(np.array_equal(a.T_out, b.T_out) and a.source == b.source for a, b in zip(recs, again, strict=True))
