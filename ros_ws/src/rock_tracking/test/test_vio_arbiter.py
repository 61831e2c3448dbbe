"""Pose arbiter state machine on scripted inputs, and the VioFallback pipeline around it
(no jump at loss, NONE after timeout, covariance growth, NaN rejection, continuous odom)."""

from __future__ import annotations

import numpy as np
import pytest

from rock_geometry.camera import PinholeCamera
from rock_geometry.errors import ConfigError
from rock_geometry.pose import se3_exp, so3_exp
from rock_sim.imu import ImuModel, sim_calibration, synthesize_imu
from rock_sim.trajectory import make_trajectory
from rock_tracking.vio import EdgeObservation, PoseArbiter, VioConfig, VioEstimate, VioFallback

#: the simulated tablet's camera-IMU calibration, given explicitly (no production default)
SIM_CALIBRATION = sim_calibration()

MS = 1_000_000
T_A = se3_exp([1.0, 2.0, 3.0, 0.1, 0.2, 0.3])
T_B = T_A.copy()
T_B[:3, :3] = so3_exp([0.0, 0.0, 0.01]) @ T_A[:3, :3]  # 0.573 deg
T_B[0, 3] += 0.05  # 5 cm


def _vio(T: np.ndarray, sigma: float = 0.01, ok: bool = True) -> VioEstimate:
    return VioEstimate(T, np.eye(6) * sigma**2, ok)


def test_edge_vio_edge_with_jump_report() -> None:
    arb = PoseArbiter(none_after_s=5.0)
    o = arb.update(0, EdgeObservation("WAITING_FOR_INIT"), None)
    assert o.source == "NONE" and o.time_since_edge_s == float("inf")
    o = arb.update(33 * MS, EdgeObservation("TRACKING", T_A, np.eye(6) * 1e-6), _vio(T_A))
    assert o.source == "EDGE" and o.reanchor and not o.relock and np.allclose(o.T_slope_camera, T_A)
    o = arb.update(66 * MS, EdgeObservation("LOST"), _vio(T_A))
    assert o.source == "VIO" and np.allclose(o.T_slope_camera, T_A) and not o.reanchor
    assert o.time_since_edge_s == pytest.approx(0.033)
    o = arb.update(99 * MS, EdgeObservation("TRACKING", T_B), _vio(T_A))
    assert o.source == "EDGE" and o.relock and arb.relocks == 1
    assert o.jump_m == pytest.approx(0.05, abs=1e-9)
    assert o.jump_deg == pytest.approx(np.rad2deg(0.01), rel=0.05)
    o = arb.update(132 * MS, EdgeObservation("TRACKING", T_B), _vio(T_B))
    assert not o.relock and o.time_since_edge_s == 0.0


def test_none_after_timeout_and_stays_none_until_relock() -> None:
    arb = PoseArbiter(none_after_s=1.0)
    arb.update(0, EdgeObservation("TRACKING", T_A), _vio(T_A))
    assert arb.update(900 * MS, EdgeObservation("LOST"), _vio(T_A)).source == "VIO"
    o = arb.update(1100 * MS, EdgeObservation("LOST"), _vio(T_A))
    assert o.source == "NONE" and "none_after_s" in o.reason
    assert arb.update(1200 * MS, EdgeObservation("LOST"), _vio(T_A)).source == "NONE"
    assert arb.update(1300 * MS, EdgeObservation("TRACKING", T_A), _vio(T_A)).source == "EDGE"


def test_none_when_vio_uncertain_or_failed() -> None:
    arb = PoseArbiter(none_after_s=10.0, max_position_sigma_m=0.2)
    arb.update(0, EdgeObservation("TRACKING", T_A), _vio(T_A))
    assert arb.update(MS, EdgeObservation("LOST"), _vio(T_A, sigma=0.3)).source == "NONE"
    arb2 = PoseArbiter()
    arb2.update(0, EdgeObservation("TRACKING", T_A), _vio(T_A))
    assert arb2.update(MS, EdgeObservation("LOST"), _vio(T_A, ok=False)).source == "NONE"


@pytest.mark.parametrize("bad", ["nan_pose", "not_rigid"])
def test_bad_edge_pose_rejected(bad: str) -> None:
    arb = PoseArbiter()
    arb.update(0, EdgeObservation("TRACKING", T_A), _vio(T_A))
    T = T_B.copy()
    if bad == "nan_pose":
        T[0, 3] = np.nan
    else:
        T[:3, :3] *= 1.1
    o = arb.update(MS, EdgeObservation("TRACKING", T), _vio(T_A))
    assert o.source == "VIO" and np.allclose(o.T_slope_camera, T_A) and arb.rejected == 1
    assert "EDGE_POSE_REJECTED" in o.flags and np.all(np.isfinite(o.covariance))


def test_nan_vio_rejected_and_nan_edge_covariance_floored() -> None:
    arb = PoseArbiter()
    o = arb.update(0, EdgeObservation("TRACKING", T_A, np.full((6, 6), np.nan)), None)
    assert np.all(np.isfinite(o.covariance)) and np.all(np.diag(o.covariance) > 0)
    T = T_A.copy()
    T[1, 1] = np.inf
    o = arb.update(MS, EdgeObservation("LOST"), _vio(T))
    assert o.source == "NONE" and np.all(np.isfinite(o.T_slope_camera)) and "VIO_POSE_REJECTED" in o.flags


# ------------------------------------------------------------------------------ pipeline, scripted edge
CAM = PinholeCamera(160, 120, np.array([[130.0, 0, 79.5], [0, 130.0, 59.5], [0, 0, 1]]), np.zeros(5))


def _script(cfg: VioConfig, lost: tuple[float, float], drop_imu: tuple[float, float] | None = None, seed: int = 0):
    """Front-scenario motion, the edge tracker TRACKING (exact poses) except during ``lost`` [s];
    textured noise images (KLT has features, there are no landmarks to make PnP easy)."""
    T0 = np.eye(4)
    T0[:3, :3] = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], float)
    T0[:3, 3] = [0, -6, 1.7]
    tr = make_trajectory("front", T0, seed=seed, seconds=6.0)
    model = ImuModel()
    d = synthesize_imu(tr, model, seed=seed)
    off = cfg.camera_time_offset_s
    fb = VioFallback(CAM, cfg)
    rng = np.random.default_rng(seed)
    img = (rng.random((120, 160)) * 255).astype(np.uint8)
    k = 0
    outs = []
    for i in range(int(6.0 * 30)):
        t = i / 30.0
        stamp = int(round((t + off) * 1e9))
        while k < len(d.t) and d.t[k] * 1e9 <= stamp:
            if drop_imu is None or not drop_imu[0] <= d.t[k] < drop_imu[1]:
                fb.add_imu(int(round(d.t[k] * 1e9)), d.gyro[k], d.accel[k])
            k += 1
        T = tr.pose(t)[0]
        fb.predict(stamp)
        edge = EdgeObservation("LOST") if lost[0] <= t < lost[1] else EdgeObservation("TRACKING", T, np.eye(6) * 1e-6)
        outs.append((t, T, fb.process(img, stamp, edge)))
    return outs


def test_no_jump_at_loss_covariance_grows_and_relock_reported() -> None:
    cfg = VioConfig(none_after_s=1.5).with_calibration(SIM_CALIBRATION)
    outs = _script(cfg, (2.0, 4.0))
    i_loss = next(i for i, (t, _, _) in enumerate(outs) if t >= 2.0)
    last_edge = outs[i_loss - 1][2].pose
    first_vio = outs[i_loss][2].pose
    assert last_edge.source == "EDGE" and first_vio.source == "VIO"
    # no jump: the first VIO pose continues from the last edge pose (one frame of motion apart at most)
    true_step = np.linalg.norm(outs[i_loss][1][:3, 3] - outs[i_loss - 1][1][:3, 3])
    step = np.linalg.norm(first_vio.T_slope_camera[:3, 3] - last_edge.T_slope_camera[:3, 3])
    assert abs(step - true_step) < 0.003
    # covariance grows monotonically while out of view, and the prediction is handed back
    sig = [np.trace(o.pose.covariance[:3, :3]) for t, _, o in outs if 2.0 <= t < 3.4]
    assert np.all(np.diff(sig) > 0)
    assert all((o.predicted is not None) == (o.pose.source == "VIO") for t, _, o in outs if 2.0 <= t < 4.0)
    assert all(o.predicted is None for t, _, o in outs if t < 2.0 and t > 0.1)
    # NONE after none_after_s, back to EDGE with the jump reported
    srcs = {round(t, 3): o.pose.source for t, _, o in outs}
    assert srcs[3.0] == "VIO" and srcs[3.6] == "NONE"
    relock = [o.pose for t, _, o in outs if o.pose.relock]
    assert len(relock) == 1 and np.isfinite(relock[0].jump_m) and relock[0].jump_m < 0.5
    # odometry: continuous (no step larger than the motion allows), also across the re-lock
    od = np.array([o.odom[:3, 3] for _, _, o in outs if o.odom is not None])
    assert np.max(np.linalg.norm(np.diff(od, axis=0), axis=1)) < 0.05
    for _, _, o in outs:
        assert np.all(np.isfinite(o.pose.covariance)) and np.all(np.isfinite(o.pose.T_slope_camera))


def test_imu_dropout_flagged_and_inflates_covariance() -> None:
    cfg = VioConfig().with_calibration(SIM_CALIBRATION)
    a = _script(cfg, (2.0, 3.0))
    b = _script(cfg, (2.0, 3.0), drop_imu=(2.3, 2.6))
    flags = [f for t, _, o in b if 2.3 <= t < 2.7 for f in o.pose.flags]
    assert "IMU_DROPOUT" in flags
    ia = next(i for i, (t, _, _) in enumerate(a) if t >= 2.65)
    assert np.trace(b[ia][2].pose.covariance) > np.trace(a[ia][2].pose.covariance)


def test_config_errors_name_the_field() -> None:
    with pytest.raises(ConfigError, match="none_after_s"):
        VioConfig(none_after_s=-1.0)
    with pytest.raises(ConfigError, match="T_camera_imu"):
        VioConfig(T_camera_imu=[1.0] * 16)
    with pytest.raises(ConfigError, match="unknown"):
        VioConfig.from_dict({"nope": 1})
