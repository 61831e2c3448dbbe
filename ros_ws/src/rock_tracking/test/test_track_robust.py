"""Robust pose core: Jacobians vs finite differences, Tukey vs a slow reference, pose recovery."""

from __future__ import annotations

import numpy as np
import pytest

from rock_geometry.camera import PinholeCamera
from rock_geometry.pose import invert, se3_exp, so3_log
from rock_tracking.tracker.robust import (
    AITKEN_RHO_MAX,
    fit_pose,
    line_residuals,
    line_residuals_fast,
    tukey_weights,
)


def _camera(distorted: bool = True) -> PinholeCamera:
    D = np.array([-0.12, 0.03, 0.001, -0.0015, 0.0]) if distorted else np.zeros(5)
    return PinholeCamera(640, 480, np.array([[520.0, 0.0, 321.0], [0.0, 515.0, 238.0], [0.0, 0.0, 1.0]]), D)


def _problem(seed: int, n: int = 80):
    rng = np.random.default_rng(seed)
    T_cs = se3_exp(np.r_[rng.normal(0, 0.5, 3), rng.normal(0, 0.3, 3)])
    Pc = np.c_[rng.uniform(-2, 2, (n, 2)), 5.0 + rng.uniform(-0.5, 0.5, n)]  # camera frame, 4.5-5.5 m ahead
    P = (Pc - T_cs[:3, 3]) @ T_cs[:3, :3]  # slope frame: T_cs @ P == Pc
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    Q = P + 0.05 * d
    x = _camera().project(P @ T_cs[:3, :3].T + T_cs[:3, 3]) + rng.normal(0, 3.0, (n, 2))
    return T_cs, P, Q, x


@pytest.mark.parametrize("distorted", [False, True])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_jacobian_matches_finite_differences(seed: int, distorted: bool) -> None:
    cam = _camera(distorted)
    T, P, Q, x = _problem(seed)
    _r0, J = line_residuals(cam, T, P, Q, x)
    eps = 1e-6
    Jn = np.zeros_like(J)
    for k in range(6):
        e = np.zeros(6)
        e[k] = eps
        rp, _ = line_residuals(cam, se3_exp(e) @ T, P, Q, x, jacobian=False)
        rm, _ = line_residuals(cam, se3_exp(-e) @ T, P, Q, x, jacobian=False)
        Jn[:, k] = (rp - rm) / (2 * eps)
    scale = np.abs(Jn).max()
    np.testing.assert_allclose(J, Jn, atol=1e-5 * scale, rtol=1e-4)


def test_residual_is_point_to_line_distance() -> None:
    """Golden case: no distortion, line along image x through the principal point, point 3 px below."""
    cam = PinholeCamera(640, 480, np.array([[500.0, 0, 320.0], [0, 500.0, 240.0], [0, 0, 1.0]]))
    T = np.eye(4)
    P = np.array([[0.0, 0.0, 5.0]])
    Q = np.array([[0.1, 0.0, 5.0]])
    r, _ = line_residuals(cam, T, P, Q, np.array([[400.0, 243.0]]))
    assert abs(abs(r[0]) - 3.0) < 1e-9


def _tukey_reference(r: np.ndarray, sigma_min: float) -> np.ndarray:
    med = sorted(r)[len(r) // 2] if len(r) % 2 else 0.5 * (sorted(r)[len(r) // 2 - 1] + sorted(r)[len(r) // 2])
    dev = sorted(abs(v - med) for v in r)
    m = len(dev)
    mad = dev[m // 2] if m % 2 else 0.5 * (dev[m // 2 - 1] + dev[m // 2])
    sigma = max(1.4826 * mad, sigma_min)
    c = 4.6851 * sigma
    return np.array([(1 - (v / c) ** 2) ** 2 if abs(v) < c else 0.0 for v in r])


@pytest.mark.parametrize("seed", range(4))
def test_tukey_matches_reference(seed: int) -> None:
    rng = np.random.default_rng(seed)
    r = np.r_[rng.normal(0, 1.0, 50), rng.uniform(-30, 30, 10)]
    w, sigma = tukey_weights(r, 0.1)
    np.testing.assert_allclose(w, _tukey_reference(r, 0.1), atol=1e-12)
    assert sigma > 0.5
    assert np.all(w[50:][np.abs(r[50:]) > 4.6851 * sigma] == 0)


def test_fit_recovers_pose_with_outliers() -> None:
    """Exact line matches (points slid along their lines) plus 20 % gross outliers -> the true pose."""
    cam = _camera(True)
    rng = np.random.default_rng(5)
    T_true, P, Q, _ = _problem(3, n=200)
    a = cam.project(P @ T_true[:3, :3].T + T_true[:3, 3])
    b = cam.project(Q @ T_true[:3, :3].T + T_true[:3, 3])
    x = a + rng.uniform(-2, 2, (200, 1)) * (b - a)  # anywhere on the true projected line
    bad = rng.random(200) < 0.2
    x[bad] += rng.uniform(-15, 15, (int(bad.sum()), 2))
    T0 = se3_exp([0.05, -0.04, 0.1, 0.01, -0.015, 0.01]) @ T_true
    fit = fit_pose(cam, T0, P, Q, x, max_iterations=30, sigma_min_px=0.05)
    assert fit.ok
    D = invert(T_true) @ fit.T_camera_slope
    assert np.linalg.norm(D[:3, 3]) < 1e-3
    assert np.linalg.norm(so3_log(D[:3, :3])) < 1e-4
    assert np.mean(fit.weights[bad] < 0.5) > 0.8
    assert np.all(np.isfinite(fit.covariance)) and np.all(np.linalg.eigvalsh(fit.covariance) > 0)


def test_fit_too_few_sites_is_not_ok() -> None:
    cam = _camera()
    T, P, Q, x = _problem(0, n=5)
    fit = fit_pose(cam, T, P, Q, x)
    assert not fit.ok
    np.testing.assert_array_equal(fit.T_camera_slope, T)


def test_fit_is_deterministic() -> None:
    cam = _camera()
    T, P, Q, x = _problem(1)
    f1 = fit_pose(cam, se3_exp([0.02, 0, 0, 0, 0.01, 0]) @ T, P, Q, x)
    f2 = fit_pose(cam, se3_exp([0.02, 0, 0, 0, 0.01, 0]) @ T, P, Q, x)
    np.testing.assert_array_equal(f1.T_camera_slope, f2.T_camera_slope)


@pytest.mark.parametrize("seed", [0, 4])
def test_compiled_kernel_matches_numpy_reference(seed: int) -> None:
    cam = _camera(True)
    T, P, Q, x = _problem(seed)
    r_ref, J_ref = line_residuals(cam, T, P, Q, x)
    r, J = line_residuals_fast(cam, T, P, Q, x)
    np.testing.assert_allclose(r, r_ref, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(J, J_ref, rtol=1e-9, atol=1e-7)


@pytest.mark.parametrize("seed", range(3))
def test_fast_exp_matches_pose_module(seed: int) -> None:
    from rock_geometry.pose import se3_exp as reference
    from rock_tracking.tracker.robust import se3_exp_fast

    xi = np.random.default_rng(seed).normal(0, [0.5, 0.5, 0.5, 0.8, 0.8, 0.8])
    np.testing.assert_allclose(se3_exp_fast(xi), reference(xi), atol=1e-12)
    np.testing.assert_allclose(se3_exp_fast(xi * 1e-7), reference(xi * 1e-7), atol=1e-15)


def _fit_reference(cam, T, P, Q, x, iters, sigma_min, lm=1e-3, stop_px=0.01, max_step=0.5):
    """Plain-Python IRLS Gauss-Newton (numpy reference residuals, validated se3_exp) as the oracle."""
    from rock_geometry.pose import se3_exp

    T = T.copy()
    prev = None
    for _ in range(iters):
        r, J = line_residuals(cam, T, P, Q, x)
        w, _ = tukey_weights(r, sigma_min)
        H = J.T @ (J * w[:, None])
        g = (J * w[:, None]).T @ r
        xi = -np.linalg.solve(H + lm * np.diag(np.diag(H)), g)
        moved = np.max(np.abs(J @ xi))
        if prev is not None:  # Aitken extrapolation along the previous step
            rho = float(xi @ prev) / float(prev @ prev)
            if 0.0 < rho < AITKEN_RHO_MAX:
                xi = xi / (1.0 - rho)
        prev = xi.copy()
        if np.linalg.norm(xi) > max_step:
            xi *= max_step / np.linalg.norm(xi)
        T = se3_exp(xi) @ T
        if moved < stop_px:
            break
    return T


@pytest.mark.parametrize("seed", [0, 2])
def test_compiled_irls_matches_python_reference(seed: int) -> None:
    cam = _camera(True)
    rng = np.random.default_rng(seed)
    T_true, P, Q, _ = _problem(seed, n=120)
    a = cam.project(P @ T_true[:3, :3].T + T_true[:3, 3])
    x = a + rng.normal(0, 0.7, a.shape)
    x[:15] += 20.0  # outliers
    T0 = se3_exp([0.03, 0.02, -0.05, 0.01, 0.0, -0.01]) @ T_true
    fit = fit_pose(cam, T0, P, Q, x, max_iterations=15, sigma_min_px=0.3)
    ref = _fit_reference(cam, T0, P, Q, x, 15, 0.3)
    np.testing.assert_allclose(fit.T_camera_slope, ref, atol=1e-9)
