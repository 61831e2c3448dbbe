"""PnP on synthetic landmarks, midpoint triangulation vs a least-squares oracle, the EKF's bias learning
and its camera-pose Jacobian vs finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from rock_geometry.pose import invert, se3_exp, so3_exp, so3_log
from rock_sim.imu import ImuModel, ImuNoise, synthesize_imu
from rock_sim.trajectory import make_trajectory
from rock_tracking.vio.filter import PoseFilter
from rock_tracking.vio.imu import ImuBuffer
from rock_tracking.vio.landmarks import LandmarkMap, triangulate_midpoint
from rock_tracking.vio.pnp import solve_pnp

K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])


def _scene(rng: np.random.Generator, n: int = 80) -> tuple[np.ndarray, np.ndarray]:
    T = np.eye(4)
    T[:3, :3] = so3_exp([0.3, -0.2, 0.1]) @ np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], float)
    T[:3, 3] = [1.0, -6.0, 1.7]
    # points 3-9 m in front of the camera, inside the image
    xy = rng.uniform(-0.55, 0.55, (n, 2))
    z = rng.uniform(3.0, 9.0, n)
    Pc = np.column_stack([xy * z[:, None], z])
    return T, Pc @ T[:3, :3].T + T[:3, 3]


def _pose_err(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    return float(np.linalg.norm(A[:3, 3] - B[:3, 3])), float(
        np.rad2deg(np.linalg.norm(so3_log(A[:3, :3].T @ B[:3, :3])))
    )


def _observe(T: np.ndarray, X: np.ndarray, rng: np.random.Generator, sigma_px: float) -> np.ndarray:
    Pc = (X - T[:3, 3]) @ T[:3, :3]
    xy = Pc[:, :2] / Pc[:, 2:3]
    return xy + rng.normal(0, sigma_px / 500.0, xy.shape)


@pytest.mark.parametrize("with_prior", [True, False])
def test_pnp_recovers_pose_with_noise_and_outliers(with_prior: bool) -> None:
    rng = np.random.default_rng(1)
    T, X = _scene(rng)
    xy = _observe(T, X, rng, 0.5)
    out = rng.choice(len(X), 16, replace=False)
    xy[out] += rng.uniform(0.03, 0.1, (16, 2)) * rng.choice([-1, 1], (16, 2))  # 15-50 px outliers
    prior = se3_exp([0.03, -0.02, 0.02, 0.01, -0.01, 0.005]) @ T if with_prior else None
    res = solve_pnp(X, xy, K, prior)
    assert res.ok
    et, er = _pose_err(res.T_slope_camera, T)
    assert et < 0.02 and er < 0.1
    assert not res.inliers[out].any()
    assert res.inliers.sum() >= len(X) - 16 - 3
    assert np.all(np.linalg.eigvalsh(res.covariance) > 0)


def test_pnp_covariance_matches_monte_carlo() -> None:
    rng = np.random.default_rng(2)
    T, X = _scene(rng, 60)
    errs = []
    covs = []
    for _ in range(60):
        res = solve_pnp(X, _observe(T, X, rng, 1.0), K, T, pixel_sigma_px=1.0)
        assert res.ok
        errs.append(res.T_slope_camera[:3, 3] - T[:3, 3])
        covs.append(res.covariance)
    emp = np.std(np.array(errs), axis=0)
    pred = np.sqrt(np.diag(np.mean(covs, axis=0))[:3])
    assert np.all(emp < 2.0 * pred) and np.all(emp > 0.4 * pred)


def test_pnp_fails_cleanly() -> None:
    rng = np.random.default_rng(3)
    T, X = _scene(rng, 8)
    assert not solve_pnp(X, _observe(T, X, rng, 0.5), K, T).ok  # fewer than min_points
    T, X = _scene(rng, 40)
    xy = _observe(T, X, rng, 0.5)
    xy[:] = rng.uniform(-0.5, 0.5, xy.shape)  # no consistent pose at all
    assert not solve_pnp(X, xy, K, T).ok
    X[0] = np.nan
    assert not np.any(np.isnan(solve_pnp(X, _observe(T, X, rng, 0.5), K, T).T_slope_camera))


def test_midpoint_triangulation_matches_least_squares_oracle() -> None:
    rng = np.random.default_rng(4)
    n = 50
    c1, c2 = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    d1, d2 = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    d1 /= np.linalg.norm(d1, axis=1, keepdims=True)
    d2 /= np.linalg.norm(d2, axis=1, keepdims=True)
    X, s, t = triangulate_midpoint(c1, d1, c2, d2)
    for i in range(n):  # oracle: minimise |c1 + s d1 - c2 - t d2|² by lstsq
        A = np.column_stack([d1[i], -d2[i]])
        st = np.linalg.lstsq(A, c2[i] - c1[i], rcond=None)[0]
        assert np.allclose([s[i], t[i]], st, atol=1e-9)
        assert np.allclose(X[i], 0.5 * (c1[i] + st[0] * d1[i] + c2[i] + st[1] * d2[i]), atol=1e-9)


def test_landmarks_need_parallax_not_rotation() -> None:
    rng = np.random.default_rng(5)
    T, X = _scene(rng, 30)
    ids = np.arange(30)
    m = LandmarkMap(min_parallax_deg=1.0)
    m.observe(ids, _observe(T, X, rng, 0.0), T, 0.001, from_edge=True)
    Trot = T.copy()
    Trot[:3, :3] = T[:3, :3] @ so3_exp([0.0, 0.3, 0.0])  # pure rotation: no parallax
    Xs = X[_in_front(Trot, X)]
    assert m.observe(ids[_in_front(Trot, X)], _observe(Trot, Xs, rng, 0.0), Trot, 0.001, True) == 0
    Tmove = T.copy()
    Tmove[:3, 3] += T[:3, :3] @ np.array([0.4, 0.0, 0.0])  # 0.4 m sideways: 2.5-7.6 deg at 3-9 m
    m.observe(ids, _observe(Tmove, X, rng, 0.0), Tmove, 0.001, from_edge=True)
    has, P, sig = m.lookup(ids)
    assert has.sum() == 30
    assert np.max(np.linalg.norm(P - X, axis=1)) < 1e-6
    assert np.all(np.isfinite(sig))


def _in_front(T: np.ndarray, X: np.ndarray) -> np.ndarray:
    return ((X - T[:3, 3]) @ T[:3, :3])[:, 2] > 0.5


def test_filter_camera_jacobian_matches_finite_differences() -> None:
    T_ci = np.eye(4)
    T_ci[:3, :3] = so3_exp([0.1, 3.0, 0.2])
    T_ci[:3, 3] = [-0.045, 0.02, 0.004]
    f = PoseFilter(T_ci)
    f.set_pose(se3_exp([0.5, -0.2, 1.0, 0.3, 0.2, -0.1]), np.eye(6) * 1e-4)
    J = f._cam_jac()
    T0 = f.T
    eps = 1e-7
    for k in range(6):
        g = PoseFilter(T_ci)
        g.R, g.p = f.R.copy(), f.p.copy()
        dx = np.zeros(6)
        dx[k] = eps
        g.R = so3_exp(dx[:3]) @ g.R
        g.p = g.p + dx[3:]
        T1 = g.T
        num = np.concatenate([T1[:3, 3] - T0[:3, 3], so3_log(T1[:3, :3] @ T0[:3, :3].T)]) / eps
        assert np.allclose(num, J[:, k], atol=1e-5)


def test_filter_learns_both_biases_from_exact_poses() -> None:
    T0 = np.eye(4)
    T0[:3, :3] = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], float)
    T0[:3, 3] = [0, -6, 1.7]
    tr = make_trajectory("front", T0, seed=3, seconds=4.0)
    model = ImuModel(noise=ImuNoise(0, 0, 3e-3, 0, 0, 0.03))  # constant biases, no white noise
    d = synthesize_imu(tr, model, seed=3)
    buf = ImuBuffer(model.T_camera_imu[:3, :3])
    for k, t in enumerate(d.t):
        buf.add(int(round(t * 1e9)), d.gyro[k], d.accel[k])
    f = PoseFilter(model.T_camera_imu)
    ft = np.arange(0, 4.0, 1 / 30)
    Ts = tr.pose(ft)
    cov = np.diag([1e-5] * 3 + [1e-6] * 3)
    f.set_pose(Ts[0], cov)
    for i in range(1, len(ft)):
        iv = buf.integrate(int(ft[i - 1] * 1e9), int(ft[i] * 1e9), f.bg)
        f.propagate(iv.dts, iv.gyro_mid + f.bg, iv.accel_mid)
        f.update(Ts[i], cov)
    assert np.linalg.norm(f.bg - d.gyro_bias[0]) < 0.1 * np.linalg.norm(d.gyro_bias[0])
    assert np.linalg.norm(f.ba - d.accel_bias[0]) < 0.35 * np.linalg.norm(d.accel_bias[0])
    assert _pose_err(f.T, invert(invert(Ts[-1])))[0] < 0.005
