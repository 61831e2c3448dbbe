"""A short synthetic look-away session (site renderer, 160x120, seeded) through the VIO fallback:
drift stays bounded out of view, the re-lock is reported, nothing is NaN, and runs are deterministic."""

from __future__ import annotations

import numpy as np
import pytest
from vio_support import small_look_away

from rock_geometry.pose import so3_log
from rock_sim.imu import sim_calibration
from rock_tracking.vio import VioConfig
from rock_tracking.vio.metrics import segment_metrics, summarise
from rock_tracking.vio.replay import OracleEdgeSource, replay

#: the simulated tablet's camera-IMU calibration, given explicitly (no production default)
SIM_CALIBRATION = sim_calibration()


@pytest.fixture(scope="module")
def session_frames():
    return small_look_away(3)


def _run(sess, frames, geometry=None):
    imu = sess.imu()
    cfg = VioConfig(
        process_scale=1.0, klt_window_px=15, feature_min_distance_px=8.0, none_after_s=15.0
    ).with_calibration(SIM_CALIBRATION)
    return replay(
        sess.camera, frames, sess.imu_stamps_ns(), imu.gyro, imu.accel, OracleEdgeSource(seed=3), cfg, geometry=geometry
    )


def _errors(recs):
    """Position [m] / rotation [deg] errors of the VIO pose on the non-EDGE frames after the first lock."""
    first = next(i for i, r in enumerate(recs) if r.source == "EDGE")
    after = [r for r in recs[first + 1 :] if r.source != "EDGE"]
    pos = np.array([np.linalg.norm(r.T_vio[:3, 3] - r.T_gt[:3, 3]) for r in after])
    rot = np.array([np.rad2deg(np.linalg.norm(so3_log(r.T_gt[:3, :3].T @ r.T_vio[:3, :3]))) for r in after])
    return pos, rot


def test_look_away_drift_bounded_relock_reported_and_deterministic(session_frames) -> None:
    sess, frames, _ = session_frames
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


def test_ray_cast_landmarks_beat_triangulation_out_of_view(session_frames) -> None:
    """With the site model the out-of-view pose is held by PnP on absolute (ray-cast) landmarks: the error
    at the re-lock is well below the triangulation-only run's and the re-lock jump is small; still no NaN."""
    sess, frames, geometry = session_frames
    recs = _run(sess, frames, geometry)
    base = _run(sess, frames)
    pos, rot = _errors(recs)
    pos0, _ = _errors(base)
    seg = segment_metrics(recs)[0]
    assert seg["relocked"] and seg["sources"]["VIO"] >= 150
    assert pos[-1] < 0.6 * pos0[-1] and max(pos) < max(pos0)  # measured: 0.04 m vs 0.11 m at the re-lock
    assert max(pos) < 0.2 and max(rot) < 1.0
    assert seg["jump_m"] < 0.1 and seg["jump_m"] == pytest.approx(pos[-1], abs=0.05)
    # most out-of-view frames had a PnP on cast landmarks
    vio = [r for r in recs if r.source == "VIO"]
    assert sum(1 for r in vio if r.pnp_inliers >= 12) > 0.8 * len(vio)
    s = summarise(recs)
    assert s["nan_poses"] == 0 and s["covariance_ok"]
