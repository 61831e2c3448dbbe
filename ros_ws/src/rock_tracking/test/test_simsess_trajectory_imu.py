"""Handheld trajectories and IMU synthesis (issue 3 §1): derivatives, scenarios, IMU consistency."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rock_geometry.errors import ConfigError
from rock_sim.imu import (
    GRAVITY,
    ImuModel,
    ImuNoise,
    imu_kinematics,
    integrate_gyro,
    synthesize_imu,
)
from rock_sim.trajectory import Keyframe, make_trajectory, trajectory_from_keyframes

# Camera 1.6 m above ground, 9 m south of a south-facing cliff, looking north, level:
# optical x -> east, y (down) -> -z, z (forward) -> north.
T_INIT = np.eye(4)
T_INIT[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
T_INIT[:3, 3] = (2.0, -9.0, 1.6)
TARGET = np.array([2.0, 0.0, 1.6])  # a point on the cliff straight ahead
K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])


def vee(S: np.ndarray) -> np.ndarray:
    return np.array([S[2, 1], S[0, 2], S[1, 0]])


def in_view(T: np.ndarray, p: np.ndarray, w: int = 640, h: int = 480) -> bool:
    pc = T[:3, :3].T @ (p - T[:3, 3])
    if pc[2] <= 0.1:
        return False
    u, v = (K @ pc)[:2] / pc[2]
    return bool(0 <= u < w and 0 <= v < h)


@pytest.mark.parametrize("scenario", ["front", "look_away", "low_light"])
def test_analytic_derivatives_match_finite_differences(scenario: str) -> None:
    traj = make_trajectory(scenario, T_INIT, seed=3)
    t = np.linspace(0.05, traj.duration - 0.05, 37)
    h = 1e-5
    k, kp, km = traj.kinematics(t), traj.kinematics(t + h), traj.kinematics(t - h)
    np.testing.assert_allclose(k["velocity"], (kp["position"] - km["position"]) / (2 * h), atol=1e-6)
    np.testing.assert_allclose(k["acceleration"], (kp["velocity"] - km["velocity"]) / (2 * h), atol=1e-5)
    np.testing.assert_allclose(k["alpha"], (kp["omega"] - km["omega"]) / (2 * h), atol=1e-5)
    for i in range(len(t)):
        # body rate: hat(w) = R^T dR/dt
        dR = (kp["R"][i] - km["R"][i]) / (2 * h)
        np.testing.assert_allclose(vee(k["R"][i].T @ dR), k["omega"][i], atol=1e-6)
        R = k["R"][i]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)


def test_starts_exactly_at_init_pose_and_is_deterministic() -> None:
    a = make_trajectory("look_away", T_INIT, seed=5)
    b = make_trajectory("look_away", T_INIT, seed=5)
    c = make_trajectory("look_away", T_INIT, seed=6)
    np.testing.assert_allclose(a.pose(0.0)[0], T_INIT, atol=1e-12)
    t = np.linspace(0, a.duration, 101)
    np.testing.assert_array_equal(a.pose(t), b.pose(t))
    assert np.max(np.abs(a.pose(t) - c.pose(t))) > 1e-3


def test_init_hold_stays_near_init_pose() -> None:
    traj = make_trajectory("front", T_INIT, seed=1)
    t = np.linspace(0.0, 1.5, 46)
    T = traj.pose(t)
    ang = np.rad2deg(Rotation.from_matrix(np.transpose(T[:, :3, :3], (0, 2, 1)) @ T_INIT[:3, :3]).magnitude())
    assert ang.max() < 0.5  # degrees: about 4 px at f = 500 px
    assert np.linalg.norm(T[:, :3, 3] - T_INIT[:3, 3], axis=1).max() < 0.01


def test_look_away_loses_target_for_at_least_4_s_and_returns() -> None:
    for seed in (0, 1, 2):
        traj = make_trajectory("look_away", T_INIT, seed=seed)
        t = np.arange(0.0, traj.duration, 1 / 30)
        T = traj.pose(t)
        vis = np.array([in_view(Ti, TARGET) for Ti in T])
        assert vis[: int(1.5 * 30)].all(), "target visible during the init hold"
        # longest contiguous run out of view
        run = best = 0
        for v in vis:
            run = 0 if v else run + 1
            best = max(best, run)
        assert best / 30 >= 4.0, f"seed {seed}: out of view only {best / 30:.2f} s"
        assert vis[-30:].all(), "target back in view at the end"
        labels = [p.label for p in traj.phases]
        assert labels == ["init", "track", "turn_away", "away", "turn_back", "track"]


def test_front_keeps_target_in_view() -> None:
    for scen in ("front", "low_light"):
        traj = make_trajectory(scen, T_INIT, seed=4)
        t = np.arange(0.0, traj.duration, 1 / 30)
        assert all(in_view(Ti, TARGET) for Ti in traj.pose(t))


def test_bad_inputs_raise_named_errors() -> None:
    with pytest.raises(ConfigError, match="unknown scenario"):
        make_trajectory("sideways", T_INIT)
    with pytest.raises(ConfigError, match="seconds"):
        make_trajectory("look_away", T_INIT, seconds=5.0)
    with pytest.raises(ConfigError, match="increasing"):
        trajectory_from_keyframes(T_INIT, [Keyframe(1.0), Keyframe(0.5)])
    with pytest.raises(ConfigError, match="4x4"):
        trajectory_from_keyframes(np.eye(3), [Keyframe(0.0)])


# ------------------------------------------------------------------------------------ IMU
def test_imu_at_rest_reads_plus_g_up_rep145() -> None:
    still = trajectory_from_keyframes(
        T_INIT, [Keyframe(0.0), Keyframe(2.0)], sway_deg=0, sway_m=0, tremor_deg=0, tremor_m=0
    )
    model = ImuModel(noise=ImuNoise.none())
    gyro, acc = imu_kinematics(still, np.linspace(0, 2, 11), model)
    np.testing.assert_allclose(gyro, 0.0, atol=1e-12)
    # gravity "up" (slope +z) expressed in the IMU frame: R_slope_imu^T e_z
    R_si = T_INIT[:3, :3] @ model.T_camera_imu[:3, :3]
    np.testing.assert_allclose(acc, np.tile(GRAVITY * R_si.T @ [0, 0, 1], (11, 1)), atol=1e-12)
    # Android-style IMU next to a level rear camera: +y is up, so about +9.81 on y
    assert acc[0, 1] == pytest.approx(GRAVITY, abs=0.01)
    assert np.linalg.norm(acc[0]) == pytest.approx(GRAVITY, abs=1e-12)


def test_integrated_noise_free_gyro_reproduces_rotation_over_10s() -> None:
    traj = make_trajectory("look_away", T_INIT, seed=2)
    model = ImuModel(noise=ImuNoise.none())
    imu = synthesize_imu(traj, model, t0=0.0, t1=10.0)
    assert len(imu.t) == 2001 and np.allclose(np.diff(imu.t), 0.005)
    R_ci = model.T_camera_imu[:3, :3]
    R_si0 = traj.pose(0.0)[0, :3, :3] @ R_ci
    R_est = integrate_gyro(imu.t, imu.gyro, R_si0)
    R_true = traj.pose(imu.t)[:, :3, :3] @ R_ci
    err = np.rad2deg(Rotation.from_matrix(np.transpose(R_est, (0, 2, 1)) @ R_true).magnitude())
    assert err.max() <= 0.5, f"max rotation error {err.max():.3f} deg"
    # the test must be able to fail: the trajectory really rotates a lot in between
    swing = np.rad2deg(Rotation.from_matrix(np.transpose(R_true, (0, 2, 1)) @ R_true[0]).magnitude())
    assert swing.max() > 90.0


def test_integrated_noise_free_accel_reproduces_imu_position() -> None:
    """Strapdown with the true attitude: the specific force incl. lever arm integrates to the IMU path."""
    traj = make_trajectory("front", T_INIT, seed=8)
    model = ImuModel(noise=ImuNoise.none())
    imu = synthesize_imu(traj, model, t0=0.0, t1=3.0)
    k = traj.kinematics(imu.t)
    R_ci, r = model.T_camera_imu[:3, :3], model.T_camera_imu[:3, 3]
    R_si = k["R"] @ R_ci
    p_imu = k["position"] + np.einsum("nij,j->ni", k["R"], r)
    # initial IMU velocity from the exact kinematics: v + R (w x r)
    v0 = k["velocity"][0] + k["R"][0] @ np.cross(k["omega"][0], r)

    def strapdown_error(accel: np.ndarray) -> float:
        a_world = np.einsum("nij,nj->ni", R_si, accel) + [0, 0, -GRAVITY]
        dt = np.diff(imu.t)[:, None]
        v = np.vstack([v0, v0 + np.cumsum(0.5 * (a_world[1:] + a_world[:-1]) * dt, axis=0)])
        p = np.vstack([p_imu[0], p_imu[0] + np.cumsum(0.5 * (v[1:] + v[:-1]) * dt, axis=0)])
        return float(np.linalg.norm(p - p_imu, axis=1).max())

    err = strapdown_error(imu.accel)
    assert err < 0.005, f"position error {err:.4f} m"
    # the accelerometer of an IMU at the camera origin (no lever arm) does not integrate to the IMU path
    T_nolever = model.T_camera_imu.copy()
    T_nolever[:3, 3] = 0.0
    _, acc_nolever = imu_kinematics(traj, imu.t, ImuModel(T_camera_imu=T_nolever, noise=ImuNoise.none()))
    assert strapdown_error(acc_nolever) > 4 * err


def test_imu_noise_levels_and_determinism() -> None:
    traj = make_trajectory("front", T_INIT, seed=0)
    nz = ImuNoise()
    model = ImuModel(noise=nz)
    a = synthesize_imu(traj, model, seed=11)
    b = synthesize_imu(traj, model, seed=11)
    c = synthesize_imu(traj, model, seed=12)
    np.testing.assert_array_equal(a.gyro, b.gyro)
    assert not np.array_equal(a.gyro, c.gyro)
    clean_g, clean_a = imu_kinematics(traj, a.t, model)
    wg = a.gyro - clean_g - a.gyro_bias
    wa = a.accel - clean_a - a.accel_bias
    rate = model.rate_hz
    assert np.std(wg) == pytest.approx(nz.gyro_noise_density * np.sqrt(rate), rel=0.05)
    assert np.std(wa) == pytest.approx(nz.accel_noise_density * np.sqrt(rate), rel=0.05)
    # bias random walk: increments have sigma_b * sqrt(dt)
    inc = np.diff(a.gyro_bias, axis=0)
    assert np.std(inc) == pytest.approx(nz.gyro_bias_random_walk * np.sqrt(1 / rate), rel=0.05)


def test_imu_model_validation() -> None:
    with pytest.raises(ConfigError, match="rate_hz"):
        ImuModel(rate_hz=0.0)
    with pytest.raises(ConfigError, match="t1 > t0"):
        synthesize_imu(make_trajectory("front", T_INIT), t0=2.0, t1=1.0)
