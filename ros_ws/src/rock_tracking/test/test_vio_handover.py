"""The hand-over diagnosis of issue 24: the fallback's ``loss_hook`` runs once per loss, after the rollback and
before the visual update, without changing anything by itself; ``rockar bench vio``'s :class:`HandoverTruth`
measures the VIO's hand-over state against the simulator's truth and swaps the true values in."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from vio_support import small_look_away

from rock_sim.imu import sim_calibration
from rock_tracking.vio import VioConfig
from rock_tracking.vio.replay import OracleEdgeSource, replay
from rockar_tools.bench_vio import HANDOVER_PARTS, HandoverTruth

#: the simulated tablet's camera-IMU calibration, given explicitly (no production default)
SIM_CALIBRATION = sim_calibration()


@pytest.fixture(scope="module")
def session_frames():
    return small_look_away(3)


def _run(sess, frames, geometry, hook=None):
    imu = sess.imu()
    cfg = VioConfig(
        process_scale=1.0, klt_window_px=15, feature_min_distance_px=8.0, none_after_s=15.0
    ).with_calibration(SIM_CALIBRATION)
    return replay(
        sess.camera,
        frames,
        sess.imu_stamps_ns(),
        imu.gyro,
        imu.accel,
        OracleEdgeSource(seed=3),
        cfg,
        geometry=geometry,
        loss_hook=hook,
    )


def test_loss_hook_runs_once_per_loss_and_changes_nothing_by_itself(session_frames) -> None:
    sess, frames, geometry = session_frames
    calls = []

    def hook(vio, stamp_ns):
        calls.append((stamp_ns, vio.time_ns, vio.exposure_ns(stamp_ns)))

    recs = _run(sess, frames, geometry, hook)
    losses = [b.stamp_ns for a, b in itertools.pairwise(recs) if a.source == "EDGE" and b.source != "EDGE"]
    assert losses, "the look-away session has a loss"
    assert [c[0] for c in calls] == losses
    # the filter has been propagated to the exposure of the loss frame when the hook runs
    assert all(c[1] == c[2] for c in calls)
    plain = _run(sess, frames, geometry)
    assert len(plain) == len(recs)
    for a, b in zip(plain, recs, strict=True):
        assert a.source == b.source
        np.testing.assert_allclose(a.T_vio, b.T_vio, atol=1e-9)
        np.testing.assert_allclose(a.T_out, b.T_out, atol=1e-9)


def test_handover_truth_measures_the_state_errors_and_swaps_the_truth_in(session_frames) -> None:
    sess, frames, geometry = session_frames
    truth = HandoverTruth(sess, HANDOVER_PARTS)
    check = HandoverTruth(sess)  # measures only, after the swap

    def hook(vio, stamp_ns):
        truth(vio, stamp_ns)
        check(vio, stamp_ns)

    recs = _run(sess, frames, geometry, hook)
    assert truth.errors and len(truth.errors) == len(check.errors)
    e = truth.errors[0]
    # the oracle's poses (3 mm, 0.05 deg) over the lock: the EKF's hand-over state is close to the truth (a wrong
    # lever arm, time or frame in the truth would show as decimetres per second here)
    assert e["handover_velocity_err_m_s"] < 0.05, e
    assert e["handover_position_err_m"] < 0.03, e
    assert e["handover_rotation_err_deg"] < 0.3, e
    assert e["handover_gyro_bias_err_rad_s"] < 2e-3, e
    assert e["handover_accel_bias_err_m_s2"] < 0.1, e
    for c in check.errors:
        assert max(c.values()) < 1e-9, c  # swapped in exactly
    assert all(np.all(np.isfinite(r.T_vio)) for r in recs)


def test_handover_truth_refuses_unknown_parts(session_frames) -> None:
    with pytest.raises(ValueError, match="unknown parts"):
        HandoverTruth(session_frames[0], ("velocity",))
