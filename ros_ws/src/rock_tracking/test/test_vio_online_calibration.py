"""Issue 24 §3: the VIO refines the camera–IMU rotation and time offset online from the edge poses
(``online_calibration``), starting from the nominal mounting with wide priors or from a calibration."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rock_geometry.camera import PinholeCamera
from rock_geometry.pose import invert, so3_exp, so3_log
from rock_sim.imu import ImuModel, sim_calibration, synthesize_imu
from rock_sim.trajectory import make_trajectory
from rock_tracking.vio import EdgeObservation, VioConfig, VioFallback
from rock_tracking.vio.calibration import nominal_T_camera_imu
from rock_tracking.vio.filter import PoseFilter

CAM = PinholeCamera(160, 120, np.array([[130.0, 0, 79.5], [0, 130.0, 59.5], [0, 0, 1]]), np.zeros(5))
NOMINAL = nominal_T_camera_imu()


def _tracked(cfg: VioConfig, T_true: np.ndarray, offset_s: float, seed: int, seconds: float = 7.0) -> VioFallback:
    """``seconds`` of exact edge poses on a look-around motion, the IMU through ``T_true`` with ``offset_s``."""
    T0 = np.eye(4)
    T0[:3, :3] = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], float)
    T0[:3, 3] = [0, -6, 1.7]
    tr = make_trajectory("look_away", T0, seed=seed, seconds=13.0)
    d = synthesize_imu(tr, ImuModel(T_camera_imu=T_true), seed=seed)
    fb = VioFallback(CAM, cfg)
    img = (np.random.default_rng(seed).random((120, 160)) * 255).astype(np.uint8)
    k = 0
    for i in range(int(seconds * 30)):
        t = i / 30.0
        stamp = int(round((t + offset_s) * 1e9))
        while k < len(d.t) and d.t[k] * 1e9 <= stamp:
            fb.add_imu(int(round(d.t[k] * 1e9)), d.gyro[k], d.accel[k])
            k += 1
        fb.predict(stamp)
        fb.process(img, stamp, EdgeObservation("TRACKING", tr.pose(t)[0], np.eye(6) * 1e-6))
    return fb


def _turned(deg: float, seed: int) -> np.ndarray:
    axis = np.random.default_rng([seed, 3]).normal(size=3)
    T = NOMINAL.copy()
    T[:3, :3] = Rotation.from_rotvec(np.deg2rad(deg) * axis / np.linalg.norm(axis)).as_matrix() @ NOMINAL[:3, :3]
    T[:3, 3] = [-0.045, 0.02, 0.004]
    return T


# positive offsets (stamps later than the exposure, the usual latency): with a negative one the exposure is after
# the stamp and the IMU up to it has not arrived when the frame is processed (the filter extrapolates)
@pytest.mark.parametrize(("deg", "offset_s", "seed"), [(5.0, 0.040, 0), (4.0, 0.020, 3)])
def test_online_refinement_from_the_nominal_mounting(deg: float, offset_s: float, seed: int) -> None:
    T_true = _turned(deg, seed)
    cfg = VioConfig(online_calibration=True)
    assert not cfg.calibrated
    fb = _tracked(cfg, T_true, offset_s, seed)
    R_est = fb.vio.filter.T_ci[:3, :3]
    assert np.rad2deg(np.linalg.norm(so3_log(R_est @ T_true[:3, :3].T))) < 0.5
    st = fb.vio.calibration_state()
    assert abs(st["calib_time_offset_ms"] - offset_s * 1e3) < 2.0
    assert st["calib_rotation_change_deg"] == pytest.approx(deg, abs=0.5)
    assert 0 < st["calib_time_offset_sigma_ms"] < 25.0  # learnt: half the prior's 50 ms or less
    # the lever arm (4.9 cm from the nominal mounting's none) is learnt too, if less well in 7 s
    assert np.linalg.norm(fb.vio.filter.T_ci[:3, 3] - T_true[:3, 3]) < 0.6 * np.linalg.norm(T_true[:3, 3])
    # without the refinement the extrinsic and the offset stay the nominal ones
    off = _tracked(VioConfig(online_calibration=False), T_true, offset_s, seed, seconds=1.0)
    assert np.array_equal(off.vio.filter.T_ci, NOMINAL) and off.vio.filter.time_offset == 0.0
    assert off.vio.calibration_state() == {}


def test_online_refinement_keeps_a_good_calibration() -> None:
    cal = sim_calibration()
    cfg = VioConfig(online_calibration=True).with_calibration(cal)
    fb = _tracked(cfg, cal.T_camera_imu, 0.012, 2, seconds=4.0)
    st = fb.vio.calibration_state()
    assert st["calib_rotation_change_deg"] < 0.2 and abs(st["calib_time_offset_ms"] - 12.0) < 1.0


def test_measurement_jacobian_matches_finite_differences() -> None:
    """Oracle for the 22-state filter's pose-measurement Jacobian: the true state is the estimate moved by a small
    error-state step (body rotation / position / velocity, extrinsic rotation, time offset, lever arm), the body
    turns and moves at constant rates, and the camera pose is read at the true exposure time."""
    rng = np.random.default_rng(11)
    T_ci = np.eye(4)
    T_ci[:3, :3] = so3_exp(rng.normal(size=3))
    T_ci[:3, 3] = [0.04, -0.02, 0.01]
    f = PoseFilter(
        T_ci,
        calibrate=True,
        time_offset=0.012,
        rotation_prior_sigma=0.1,
        offset_prior_sigma=0.05,
        lever_prior_sigma=0.05,
    )
    f.R, f.p, f.v = so3_exp(rng.normal(size=3)), rng.normal(size=3), rng.normal(size=3)
    f.omega_s = rng.normal(size=3)  # body rate, slope frame [rad/s]

    def measured(dx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        R, p, v = so3_exp(dx[:3]) @ f.R, f.p + dx[3:6], f.v + dx[6:9]
        T_true = np.eye(4)
        T_true[:3, :3] = so3_exp(dx[15:18]) @ f.T_ci[:3, :3]
        T_true[:3, 3] = f.T_ci[:3, 3] + dx[19:22]
        tau = -dx[18]  # the true exposure is dx[18] before the filter's time
        T_si = np.eye(4)
        T_si[:3, :3] = so3_exp(f.omega_s * tau) @ R
        T_si[:3, 3] = p + v * tau
        T_sc = T_si @ invert(T_true)
        T_b = T_sc @ f.T_ci  # what the filter reads with its own extrinsic
        return np.concatenate([so3_log(T_b[:3, :3] @ f.R.T), T_b[:3, 3] - f.p]), T_sc

    _, T_meas = measured(np.zeros(22))
    H = f._H(T_meas)
    eps = 1e-6
    H_fd = np.column_stack([(measured(e)[0] - measured(-e)[0]) / (2 * eps) for e in np.eye(22) * eps])
    np.testing.assert_allclose(H, H_fd, atol=1e-6)


def test_short_lock_is_consistent_and_says_what_it_has_not_learnt() -> None:
    """The look-away bench's ~3.3 s of lock before the loss (1.5 s of it a still hold), from the nominal mounting
    with the sim tablet's +12 ms and 4.9 cm lever arm: the offset converges (< 1 ms), and every error stays within
    3 of the filter's own 1-sigma, which says the lever arm is barely observed yet (over half its 8 cm prior)."""
    from rock_sim.imu import DEFAULT_T_CAMERA_IMU as T_true

    fb = _tracked(VioConfig(online_calibration=True), T_true, 0.012, 1, seconds=3.3)
    f, st = fb.vio.filter, fb.vio.calibration_state()
    rot_err = float(np.rad2deg(np.linalg.norm(so3_log(f.T_ci[:3, :3] @ T_true[:3, :3].T))))
    dt_err = abs(st["calib_time_offset_ms"] - 12.0)
    lever_err = float(np.linalg.norm(f.T_ci[:3, 3] - T_true[:3, 3])) * 100
    assert dt_err < 1.0 and dt_err < 3 * st["calib_time_offset_sigma_ms"]
    assert rot_err < 3 * st["calib_rotation_sigma_deg"]
    assert lever_err < 3 * st["calib_lever_arm_sigma_cm"] and st["calib_lever_arm_sigma_cm"] > 4.0


def _lock_only(
    cfg: VioConfig, T_true: np.ndarray, offset_s: float, seed: int, max_s: float
) -> tuple[VioFallback, float]:
    """Edge poses (0.05 deg / 3 mm noise) on a look-around, no frames, until the refinement says it has converged."""
    tr = make_trajectory("front", np.eye(4), seed=seed, seconds=max_s)
    d = synthesize_imu(tr, ImuModel(T_camera_imu=T_true), seed=seed)
    rng = np.random.default_rng([seed, 5])
    cov = np.diag([0.003**2] * 3 + [np.deg2rad(0.05) ** 2] * 3)
    fb = VioFallback(CAM, cfg)
    k = 0
    for i in range(int(max_s * 30) - 1):
        t = i / 30.0
        stamp = int(round((t + offset_s) * 1e9))
        while k < len(d.t) and d.t[k] * 1e9 <= stamp:
            fb.add_imu(int(round(d.t[k] * 1e9)), d.gyro[k], d.accel[k])
            k += 1
        fb.predict(stamp)
        T = tr.pose(t)[0].copy()
        T[:3, :3] = so3_exp(rng.normal(0.0, np.deg2rad(0.05), 3)) @ T[:3, :3]
        T[:3, 3] += rng.normal(0.0, 0.003, 3)
        assert fb.begin(stamp, EdgeObservation("TRACKING", T, cov)) is not None
        fb.skip_front_end()
        if fb.vio.calibration_converged():
            return fb, t
    return fb, max_s


@pytest.mark.parametrize(("deg", "offset_s", "seed"), [(5.0, 0.040, 0), (3.0, 0.012, 1)])
def test_refinement_converges_and_hands_over(deg: float, offset_s: float, seed: int) -> None:
    """From the nominal mounting (a 5 deg / 40 ms or 3 deg / 12 ms tablet), lock-only: the refinement reports
    convergence (rotation 1-sigma <= 0.5 deg, offset <= 2 ms) within 40 s, and then the rotation is within 0.3 deg
    and the offset within 1.5 ms of the truth, both within 3 of its own 1-sigma; ``refined_config`` carries them
    (and the posterior sigmas as priors) into a new VIO that is still ``calibrated = False``."""
    T_true = _turned(deg, seed)
    # the rotation and offset rule alone (the lever arm's part of the rule: the tests below)
    cfg = VioConfig(online_calibration=True, calib_lever_arm_converged_sigma_m=0.0)
    fb, t = _lock_only(cfg, T_true, offset_s, seed, 40.0)
    vio = fb.vio
    st = vio.calibration_state()
    assert t < 40.0 and vio.calibration_converged() and st["calib_converged"] == 1.0, st
    assert st["calib_rotation_sigma_deg"] <= 0.5 and st["calib_time_offset_sigma_ms"] <= 2.0
    rot_err = float(np.rad2deg(np.linalg.norm(so3_log(vio.filter.T_ci[:3, :3] @ T_true[:3, :3].T))))
    dt_err = abs(st["calib_time_offset_ms"] - offset_s * 1e3)
    assert rot_err < 0.3 and rot_err < 3 * st["calib_rotation_sigma_deg"]
    assert dt_err < 1.5 and dt_err < 3 * st["calib_time_offset_sigma_ms"]
    out = vio.refined_config()
    assert not out.calibrated
    np.testing.assert_allclose(np.reshape(out.T_camera_imu, (4, 4)), vio.filter.T_ci)
    assert out.camera_time_offset_s == pytest.approx(vio.filter.time_offset)
    assert out.online_rotation_sigma_deg == pytest.approx(st["calib_rotation_sigma_deg"])
    assert out.online_time_offset_sigma_s * 1e3 == pytest.approx(st["calib_time_offset_sigma_ms"])
    again = VioFallback(CAM, out)
    assert np.array_equal(again.vio.filter.T_ci, vio.filter.T_ci)
    assert np.sqrt(again.vio.filter.P[18, 18]) == pytest.approx(out.online_time_offset_sigma_s)


def test_first_lock_is_not_converged() -> None:
    """The look-away bench's ~3.3 s of first lock from the nominal mounting: the rotation is not observed yet, and
    the VIO says so (``calib_converged`` 0)."""
    fb = _tracked(VioConfig(online_calibration=True), _turned(3.0, 4), 0.012, 4, seconds=3.3)
    assert not fb.vio.calibration_converged() and fb.vio.calibration_state()["calib_converged"] == 0.0
    assert VioFallback(CAM, VioConfig()).vio.calibration_converged() is False  # refinement off


def _lock_only_until_rotation_offset(cfg: VioConfig, seed: int, max_s: float) -> VioFallback:
    """:func:`_lock_only` with the lever arm not part of the rule, on a 3 deg / 12 ms tablet, continued by the
    config ``cfg`` (same filter): the rotation and offset have converged when this returns."""
    fb, t = _lock_only(
        VioConfig(**{**cfg.__dict__, "calib_lever_arm_converged_sigma_m": 0.0}), _turned(3.0, seed), 0.012, seed, max_s
    )
    assert t < max_s and fb.vio.calibration_converged()
    fb.vio.config = cfg  # the same filter judged by the full rule
    return fb


def test_converged_waits_for_the_lever_arm_and_says_which_quantity() -> None:
    """``calib_converged`` needs the lever arm's 1-sigma at ``calib_lever_arm_converged_sigma_m`` too: when the
    rotation and offset have converged (~20 s of lock) the lever arm's 1-sigma is still above 3.5 cm, so the VIO
    is not converged, flags the lever arm, and its status names it and the motion that excites it."""
    cfg = VioConfig(online_calibration=True)
    assert cfg.calib_lever_arm_converged_sigma_m == pytest.approx(0.035)
    fb = _lock_only_until_rotation_offset(cfg, 1, 40.0)
    vio = fb.vio
    st = vio.calibration_state()
    assert st["calib_lever_arm_sigma_cm"] > 3.5
    assert not vio.calibration_converged() and st["calib_converged"] == 0.0
    assert st["calib_lever_arm_converged"] == 0.0 and st["calib_lever_arm_unobserved"] == 0.0
    assert 5.0 < st["calib_lock_s"] < cfg.calib_converged_max_lock_s
    prog = vio.calibration_progress()
    assert prog["rotation"] and prog["time_offset"] and not prog["lever_arm"]
    text = vio.calibration_status()
    assert "lever arm" in text and "rotation (" not in text and "varied axes" in text
    # a looser bound is met at once
    vio.config = VioConfig(online_calibration=True, calib_lever_arm_converged_sigma_m=0.08)
    assert vio.calibration_converged() and vio.calibration_status().startswith("converged after")


def test_lever_arm_not_observed_after_the_time_cap() -> None:
    """Past ``calib_converged_max_lock_s`` of lock the rule stops waiting for the lever arm: converged (rotation
    and offset), the lever arm flagged and reported as not observed, with the motion to excite it."""
    cfg = VioConfig(online_calibration=True, calib_lever_arm_converged_sigma_m=0.001, calib_converged_max_lock_s=5.0)
    fb = _lock_only_until_rotation_offset(cfg, 1, 40.0)
    vio = fb.vio
    st = vio.calibration_state()
    assert st["calib_lock_s"] > 5.0 and st["calib_lever_arm_sigma_cm"] > 0.1
    assert vio.calibration_converged() and st["calib_converged"] == 1.0 and st["calib_lever_arm_unobserved"] == 1.0
    text = vio.calibration_status()
    assert "lever arm (1-sigma" in text and "not observed" in text and "varied axes" in text
    # before the cap the same state is not converged
    vio.config = VioConfig(**{**cfg.__dict__, "calib_converged_max_lock_s": 1000.0})
    assert not vio.calibration_converged() and vio.calibration_state()["calib_lever_arm_unobserved"] == 0.0


def test_lock_time_counts_the_edge_fusions() -> None:
    """``calib_lock_s`` is the time the filter has fused edge poses: ~3.3 s after 3.3 s of tracking at 30 Hz;
    refinement off: no calibration state, no status."""
    fb = _tracked(VioConfig(online_calibration=True), _turned(3.0, 4), 0.012, 4, seconds=3.3)
    assert fb.vio.lock_s == pytest.approx(3.3, abs=0.1)
    assert fb.vio.calibration_state()["calib_lock_s"] == pytest.approx(fb.vio.lock_s)
    assert "not yet observed" in fb.vio.calibration_status()
    off = VioFallback(CAM, VioConfig()).vio
    assert off.calibration_status() == "" and off.calibration_progress() == {}


def test_status_text_from_the_diagnostics_strings() -> None:
    """The field view gets the state as the ``vio_fallback`` diagnostics' strings: the same words come out."""
    from rock_tracking.vio.calibration import describe_online_calibration

    fb = _tracked(VioConfig(online_calibration=True), _turned(3.0, 4), 0.012, 4, seconds=3.3)
    st = fb.vio.calibration_state()
    assert describe_online_calibration({k: f"{v:.3f}" for k, v in st.items()}) == fb.vio.calibration_status()
    assert describe_online_calibration({}) == ""
