"""Hand-overs (issue 8).  At a re-lock, an edge pose the tracker itself calls uncertain (a false lock as
the target comes back into view) does not re-anchor the VIO; the next confident lock does.  At a loss,
the last edge poses (degraded as the target leaves the view) are undone in the VIO without a jump."""

from __future__ import annotations

import numpy as np
import pytest

from rock_geometry.camera import PinholeCamera
from rock_sim.imu import ImuModel, sim_calibration, synthesize_imu
from rock_sim.trajectory import make_trajectory
from rock_tracking.vio import EdgeObservation, FallbackOutput, VioConfig, VioFallback

#: the simulated tablet's camera-IMU calibration, given explicitly (no production default)
SIM_CALIBRATION = sim_calibration()

CAM = PinholeCamera(160, 120, np.array([[130.0, 0, 79.5], [0, 130.0, 59.5], [0, 0, 1]]), np.zeros(5))
LOST = (2.0, 3.0)  # edge tracker LOST [s]
FALSE = (3.0, 3.2)  # then a false lock: 0.3 m off, with the tracker's own 1-sigma of 0.1 m / 1 deg [s]


def _scripted(cfg: VioConfig, seed: int, seconds: float, edge_at) -> list[tuple[float, np.ndarray, FallbackOutput]]:
    """The VIO on a textured random frame along a seeded front trajectory; ``edge_at(i, t, T_true)`` gives
    each frame's edge observation."""
    T0 = np.eye(4)
    T0[:3, :3] = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], float)
    T0[:3, 3] = [0, -6, 1.7]
    tr = make_trajectory("front", T0, seed=seed, seconds=seconds)
    d = synthesize_imu(tr, ImuModel(), seed=seed)
    off = cfg.camera_time_offset_s
    fb = VioFallback(CAM, cfg)
    img = (np.random.default_rng(seed).random((120, 160)) * 255).astype(np.uint8)
    k = 0
    outs = []
    for i in range(int(round(seconds * 30))):
        t = i / 30.0
        stamp = int(round((t + off) * 1e9))
        while k < len(d.t) and d.t[k] * 1e9 <= stamp:
            fb.add_imu(int(round(d.t[k] * 1e9)), d.gyro[k], d.accel[k])
            k += 1
        T = tr.pose(t)[0]
        fb.predict(stamp)
        outs.append((t, T, fb.process(img, stamp, edge_at(i, t, T))))
    return outs


def _run(cfg: VioConfig, seed: int) -> list[tuple[float, np.ndarray, FallbackOutput]]:
    wrong_cov = np.diag([0.1**2] * 3 + [np.deg2rad(1.0) ** 2] * 3)

    def edge_at(i: int, t: float, T: np.ndarray) -> EdgeObservation:
        if LOST[0] <= t < LOST[1]:
            return EdgeObservation("LOST")
        if FALSE[0] <= t < FALSE[1]:
            T_bad = T.copy()
            T_bad[:3, 3] += [0.3, 0.0, 0.0]
            return EdgeObservation("TRACKING", T_bad, wrong_cov, 0.7)
        return EdgeObservation("TRACKING", T, np.eye(6) * 1e-6, 0.95)

    return _scripted(cfg, seed, 4.0, edge_at)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_uncertain_relock_is_not_taken(seed: int) -> None:
    outs = _run(VioConfig(none_after_s=5.0).with_calibration(SIM_CALIBRATION), seed)
    false = [(T, o) for t, T, o in outs if FALSE[0] <= t < FALSE[1]]
    assert false and all(o.pose.source == "VIO" for _, o in false)
    assert all("EDGE_INCONSISTENT" in o.pose.flags for _, o in false)
    # the output stays with the VIO (error of its drift, not the false lock's 0.3 m)
    assert max(np.linalg.norm(o.pose.T_slope_camera[:3, 3] - T[:3, 3]) for T, o in false) < 0.15
    relock = [(t, o.pose) for t, _, o in outs if o.pose.relock]
    assert len(relock) == 1 and relock[0][0] == pytest.approx(FALSE[1], abs=1.5 / 30.0)
    assert relock[0][1].jump_m < 0.15
    assert all(o.pose.source == "EDGE" for t, _, o in outs if t >= FALSE[1])


def test_relock_limits_off_take_the_false_lock() -> None:
    """The same script with the limits lifted re-anchors on the false pose (what the limits prevent)."""
    cfg = VioConfig(none_after_s=5.0, relock_max_sigma_m=100.0, relock_max_sigma_deg=180.0)
    outs = _run(cfg.with_calibration(SIM_CALIBRATION), 0)
    false = [(T, o) for t, T, o in outs if FALSE[0] <= t < FALSE[1]]
    assert any(o.pose.source == "EDGE" for _, o in false)
    assert max(np.linalg.norm(o.pose.T_slope_camera[:3, 3] - T[:3, 3]) for T, o in false) > 0.25


BAD_TAIL = 2  # the last edge frames before the loss are off by 8 cm (but pass the gate)


def _loss_run(cfg: VioConfig, seed: int) -> list[tuple[float, np.ndarray, FallbackOutput]]:
    i_loss = 60

    def edge_at(i: int, t: float, T: np.ndarray) -> EdgeObservation:
        if i >= i_loss:
            return EdgeObservation("LOST")
        T_e = T.copy()
        if i >= i_loss - BAD_TAIL:
            T_e[:3, 3] += [0.08, 0.0, 0.0]
        return EdgeObservation("TRACKING", T_e, np.eye(6) * 1e-6, 0.95)

    return _scripted(cfg, seed, 3.0, edge_at)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_loss_undoes_the_last_edge_poses_without_a_jump(seed: int) -> None:
    on = _loss_run(VioConfig(loss_rollback_frames=BAD_TAIL).with_calibration(SIM_CALIBRATION), seed)
    off = _loss_run(VioConfig(loss_rollback_frames=0).with_calibration(SIM_CALIBRATION), seed)
    for outs in (on, off):
        assert outs[59][2].pose.source == "EDGE" and outs[60][2].pose.source == "VIO"
    # no jump at the loss: the first VIO pose continues from the last (bad) edge pose, as without the rollback
    a, b = on[60][2].pose.T_slope_camera, off[60][2].pose.T_slope_camera
    assert np.linalg.norm(a[:3, 3] - b[:3, 3]) < 0.01
    # 0.5 s later (the output offset has decayed) the rolled-back VIO is closer to the truth
    err_on = [np.linalg.norm(o.pose.T_slope_camera[:3, 3] - T[:3, 3]) for t, T, o in on if t >= 2.5]
    err_off = [np.linalg.norm(o.pose.T_slope_camera[:3, 3] - T[:3, 3]) for t, T, o in off if t >= 2.5]
    assert np.median(err_on) < 0.6 * np.median(err_off), (np.median(err_on), np.median(err_off))
    for _, _, o in on:
        assert np.all(np.isfinite(o.pose.covariance)) and np.all(np.isfinite(o.pose.T_slope_camera))
