"""The VIO's kernels (rock_tracking.vio.kernels, numpy since issue 28 §2) against the numpy maths they replace."""

from __future__ import annotations

import numpy as np
import pytest

from rock_geometry import pose
from rock_geometry.errors import ConversionError
from rock_tracking.vio import kernels
from rock_tracking.vio.filter import PoseFilter
from rock_tracking.vio.imu import ImuBuffer
from rock_tracking.vio.pnp import _to_slope_cov


def _rotations(rng: np.random.Generator) -> list[np.ndarray]:
    out = [np.eye(3), pose.so3_exp([np.pi, 0.0, 0.0]), pose.so3_exp([0.0, 1e-9, 0.0])]
    for scale in (1e-7, 1e-3, 0.5, 3.1):
        for _ in range(20):
            out.append(pose.so3_exp(rng.normal(0.0, scale, 3)))
    return out


def test_so3_matches_rock_geometry() -> None:
    rng = np.random.default_rng(0)
    for R in _rotations(rng):
        np.testing.assert_allclose(kernels.so3_log(R), pose.so3_log(R), atol=1e-12)
        w = pose.so3_log(R)
        np.testing.assert_allclose(kernels.so3_exp(w), pose.so3_exp(w), atol=1e-14)
    T = np.eye(4)
    T[:3, :3] = pose.so3_exp([0.1, -0.2, 0.3])
    np.testing.assert_allclose(kernels.so3_log(T), [0.1, -0.2, 0.3], atol=1e-12)


def test_so3_rejects_bad_input() -> None:
    with pytest.raises(ConversionError, match="NaN"):
        kernels.so3_log(np.full((3, 3), np.nan))
    with pytest.raises(ConversionError, match="NaN"):
        kernels.so3_exp(np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(ConversionError, match="3-vector"):
        kernels.so3_exp(np.array([1.0, 2.0]))


def test_gyro_rotation_is_the_product_of_exponentials() -> None:
    steps = np.random.default_rng(1).normal(0.0, 0.05, (9, 3))
    R = np.eye(3)
    for s in steps:
        R = R @ pose.so3_exp(s)
    np.testing.assert_allclose(kernels.gyro_rotation(steps), R, atol=1e-14)
    np.testing.assert_array_equal(kernels.gyro_rotation(np.zeros((0, 3))), np.eye(3))


def _reference_propagate(f: PoseFilter, dts: np.ndarray, gyro: np.ndarray, accel: np.ndarray) -> None:
    """The per-sample numpy loop the kernel replaces (the filter's maths, written out)."""
    for dt, w_raw, acc in zip(dts, gyro, accel, strict=True):
        if dt <= 0:
            continue
        w = w_raw - f.bg
        F = np.eye(f.n)
        Q = np.zeros((f.n, f.n))
        Q[:3, :3] = np.eye(3) * f.ng**2 * dt
        F[:3, 12:15] = -f.R * dt
        Q[12:15, 12:15] = np.eye(3) * f.nbg**2 * dt
        if f.use_acc:
            a_s = f.R @ (acc - f.ba)
            a = a_s + f.g
            F[6:9, :3] = -pose.hat(a_s) * dt
            F[6:9, 9:12] = -f.R * dt
            F[3:6, 6:9] = np.eye(3) * dt
            f.p = f.p + f.v * dt + 0.5 * a * dt * dt
            f.v = f.v + a * dt
            if f.tau_acc > 0:
                k = float(np.exp(-dt / f.tau_acc))
                f.v = f.v * k
                F[6:9, :] *= k
            Q[6:9, 6:9] = np.eye(3) * (f.na**2 + f.qv**2) * dt
            Q[9:12, 9:12] = np.eye(3) * f.nba**2 * dt
        else:
            decay = float(np.exp(-dt / f.tau))
            F[3:6, 6:9] = np.eye(3) * dt
            F[6:9, 6:9] = np.eye(3) * decay
            f.p = f.p + f.v * dt
            f.v = f.v * decay
            Q[6:9, 6:9] = np.eye(3) * f.qv**2 * dt
        f.R = f.R @ pose.so3_exp(w * dt)
        f.omega_s = f.R @ w
        f.P = F @ f.P @ F.T + Q
    f.P = 0.5 * (f.P + f.P.T)


@pytest.mark.parametrize(
    "kw",
    [
        {},
        {"use_accelerometer": False},
        {"accel_velocity_decay_s": 2.0},
        {"calibrate": True, "rotation_prior_sigma": 0.1},
    ],
)
def test_propagate_matches_the_numpy_loop(kw: dict[str, object]) -> None:
    rng = np.random.default_rng(2)
    filters = []
    for _ in range(2):
        f = PoseFilter(**kw)  # type: ignore[arg-type]
        T = np.eye(4)
        T[:3, :3] = pose.so3_exp([0.2, -0.1, 0.4])
        T[:3, 3] = [1.0, 2.0, 0.5]
        f.set_pose(T, np.diag([1e-4] * 3 + [1e-5] * 3))
        f.v = np.array([0.1, -0.2, 0.05])
        f.ba = np.array([0.01, 0.0, -0.02])
        f.bg = np.array([1e-3, -2e-3, 5e-4])
        filters.append(f)
    dts = np.full(12, 0.005)
    dts[3] = 0.0  # skipped
    gyro = rng.normal(0.0, 0.3, (12, 3))
    accel = rng.normal([0.0, 0.0, 9.81], 0.2, (12, 3))
    filters[0].propagate(dts, gyro, accel)
    _reference_propagate(filters[1], dts, gyro, accel)
    a, b = filters
    for name in ("R", "p", "v", "omega_s"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=1e-13, err_msg=name)
    np.testing.assert_allclose(a.P, b.P, rtol=1e-12, atol=1e-18)
    assert np.array_equal(a.P, a.P.T)


def test_pnp_covariance_jacobian_matches_central_differences() -> None:
    """The analytic (rvec, tvec) -> (camera position, slope-frame rotation) Jacobian of the PnP covariance."""
    import cv2

    def f(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        R = cv2.Rodrigues(x[:3])[0]
        return -R.T @ x[3:], R.T

    rng = np.random.default_rng(3)
    for _ in range(5):
        x0 = np.concatenate([rng.normal(0.0, 1.0, 3), rng.normal(0.0, 5.0, 3)])
        _, Rt0 = f(x0)
        J = np.zeros((6, 6))
        e = 1e-6
        for k in range(6):
            dx = np.zeros(6)
            dx[k] = e
            (pa, Ra), (pb, Rb) = f(x0 + dx), f(x0 - dx)
            J[:3, k] = (pa - pb) / (2 * e)
            J[3:, k] = (pose.so3_log(Ra @ Rt0.T) - pose.so3_log(Rb @ Rt0.T)) / (2 * e)
        A = rng.normal(0.0, 1.0, (6, 6))
        C = A @ A.T
        ref = J @ C @ J.T
        np.testing.assert_allclose(_to_slope_cov(x0[:3], x0[3:], C), ref, atol=1e-8 * np.abs(ref).max())


def _old_pose_is_valid(T: object, cov: object = None) -> bool:
    """The numpy check rock_tracking.vio.arbiter.pose_is_valid did before it was compiled."""
    if T is None:
        return False
    A = np.asarray(T, dtype=np.float64)
    if A.shape != (4, 4) or not np.all(np.isfinite(A)):
        return False
    R = A[:3, :3]
    if np.max(np.abs(R.T @ R - np.eye(3))) > 1e-4 or np.linalg.det(R) < 0 or np.any(A[3] != (0, 0, 0, 1)):
        return False
    if cov is not None:
        C = np.asarray(cov, dtype=np.float64)
        if C.shape != (6, 6) or not np.all(np.isfinite(C)) or np.any(np.diag(C) < 0):
            return False
    return True


def _old_edge_covariance(cov: object, floor: np.ndarray) -> np.ndarray:
    base = np.diag(floor)
    if cov is None:
        return base
    C = np.asarray(cov, dtype=np.float64)
    if C.shape != (6, 6) or not np.all(np.isfinite(C)):
        return base
    C = 0.5 * (C + C.T)
    C[np.diag_indices(6)] = np.maximum(np.diag(C), floor)
    return C


def test_pose_and_covariance_checks_match_the_numpy_ones() -> None:
    rng = np.random.default_rng(5)
    poses: list[object] = [None, np.eye(3), np.zeros((4, 4)), np.eye(4)]
    for R in _rotations(rng)[:40]:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, rng.normal(0, 5, 3)
        poses.append(T)
        for bad in ("scale", "flip", "nan", "inf", "bottom", "shear"):
            B = T.copy()
            if bad == "scale":
                B[:3, :3] *= 1.0 + rng.choice([5e-5, 2e-4])  # inside / outside the tolerance
            elif bad == "flip":
                B[:3, 0] *= -1.0
            elif bad in ("nan", "inf"):
                B[rng.integers(4), rng.integers(4)] = np.nan if bad == "nan" else np.inf
            elif bad == "bottom":
                B[3, rng.integers(4)] += 1e-12
            else:
                B[0, 1] += rng.choice([2e-5, 3e-4])
            poses.append(B)
    A = rng.normal(0, 1e-3, (6, 6))
    covs: list[object] = [None, A @ A.T, A, np.full((6, 6), np.nan), -np.eye(6), np.eye(5), np.diag([1e-9] * 6)]
    floor = np.array([0.005, 0.004, 0.003, 1e-3, 2e-3, 3e-3]) ** 2
    for T in poses:
        for C in covs:
            assert kernels.is_rigid_pose(T, C) == _old_pose_is_valid(T, C)
    for C in covs + [list(np.eye(6).ravel())]:
        want = _old_edge_covariance(C, floor)
        got = kernels.floored_covariance(C, floor)
        np.testing.assert_array_equal(got, want)  # the same arithmetic: bit for bit


@pytest.mark.parametrize("n", [15, 22, 30, 44])  # the filter, with calibration states, with clones (2n)
@pytest.mark.parametrize(("use_acc", "tau_acc"), [(True, 0.0), (True, 2.0), (False, 0.0)])
def test_compiled_propagate_matches_the_numpy_one(n: int, use_acc: bool, tau_acc: float) -> None:
    """The C kernel (kernels.propagate) against the numpy code it replaced (compiled=False): the mean bit for bit
    (the same arithmetic, operation for operation), the covariance to rounding, symmetric."""
    rng = np.random.default_rng(n + 7 * int(use_acc) + int(10 * tau_acc))
    for m in (0, 1, 7, 13):
        R = pose.so3_exp(rng.normal(0.0, 1.0, 3))
        p, v = rng.normal(0.0, 1.0, 3), rng.normal(0.0, 0.3, 3)
        ba, bg = rng.normal(0.0, 0.02, 3), rng.normal(0.0, 2e-3, 3)
        L = rng.normal(0.0, 1.0, (n, n))
        P = L @ L.T * 1e-3
        dts = rng.uniform(0.002, 0.01, m)
        dts[rng.random(m) < 0.15] = 0.0  # skipped steps
        gyro = rng.normal(0.0, 0.5, (m, 3))
        accel = rng.normal([0.0, 0.0, 9.81], 0.5, (m, 3))
        g = np.array([0.0, 0.0, -9.81])
        kw: dict[str, object] = {
            "use_acc": use_acc,
            "tau_acc": tau_acc,
            "tau": 1.5,
            "noise": (2e-3, 1e-4, 2e-2, 1e-3, 0.05),
        }
        a = [x.copy() for x in (R, p, v, P, np.zeros(3))]
        b = [x.copy() for x in (R, p, v, P, np.zeros(3))]
        kernels.propagate(a[0], a[1], a[2], ba, bg, a[3], a[4], dts, gyro, accel, g, **kw)  # type: ignore[arg-type]
        kernels.propagate(b[0], b[1], b[2], ba, bg, b[3], b[4], dts, gyro, accel, g, compiled=False, **kw)  # type: ignore[arg-type]
        for name, x, y in zip(
            ("R", "p", "v", "omega_s"), (a[0], a[1], a[2], a[4]), (b[0], b[1], b[2], b[4]), strict=True
        ):
            np.testing.assert_array_equal(x, y, err_msg=f"{name}, {m} steps")
        np.testing.assert_allclose(a[3], b[3], rtol=1e-13, atol=1e-16 * float(np.abs(b[3]).max()))
        assert np.array_equal(a[3], a[3].T)
        if (dts > 0).any():
            assert not np.array_equal(a[3], P)  # it did propagate


def test_compiled_propagate_rejects_bad_input() -> None:
    R, z, P = np.eye(3), np.zeros(3), np.eye(15)
    kw: dict[str, object] = {"use_acc": True, "tau_acc": 0.0, "tau": 1.0, "noise": (1e-3,) * 5}
    good = np.zeros((2, 3))
    with pytest.raises(ConversionError, match="NaN"):
        kernels.propagate(
            R, z.copy(), z.copy(), z, z, P.copy(), z.copy(), np.full(2, 0.01), np.full((2, 3), np.nan), good, z, **kw
        )  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="n x n"):
        kernels.propagate(R, z.copy(), z.copy(), z, z, np.eye(6), z.copy(), np.full(2, 0.01), good, good, z, **kw)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="steps"):
        kernels.propagate(R, z.copy(), z.copy(), z, z, P.copy(), z.copy(), np.full(3, 0.01), good, good, z, **kw)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="float64"):
        kernels.propagate(
            R.astype(np.float32), z.copy(), z.copy(), z, z, P.copy(), z.copy(), np.full(2, 0.01), good, good, z, **kw
        )  # type: ignore[arg-type]


def test_compiled_gyro_integration_matches_the_numpy_one() -> None:
    """ImuBuffer.integrate (C kernel) against the numpy code it replaced (compiled=False): every field bit for
    bit, on random buffers and intervals (before, inside, across and after the samples; extrapolated ends;
    one-sample buffers)."""
    rng = np.random.default_rng(11)
    for _ in range(120):
        buf = ImuBuffer(pose.so3_exp(rng.normal(0.0, 1.0, 3)))
        n = int(rng.integers(1, 40))
        stamps = np.sort(rng.choice(np.arange(0, 300_000_000, 997), size=n, replace=False))
        for t in stamps:
            buf.add(int(t), rng.normal(0.0, 1.0, 3), rng.normal([0.0, 0.0, 9.8], 1.0, 3))
        bias = rng.normal(0.0, 0.01, 3)
        for _ in range(8):
            t0 = int(rng.integers(-50_000_000, 330_000_000))
            t1 = t0 + int(rng.integers(1, 80_000_000))
            x, y = buf.integrate(t0, t1, bias), buf.integrate(t0, t1, bias, compiled=False)
            for name in ("R_c0_c1", "dts", "gyro_mid", "accel_mid"):
                np.testing.assert_array_equal(getattr(x, name), getattr(y, name), err_msg=name)
            assert (x.max_gap_s, x.max_rate, x.n_samples, x.extrapolated) == (
                y.max_gap_s,
                y.max_rate,
                y.n_samples,
                y.extrapolated,
            )
    # a gyro sample the buffer took but which overflows in the steps still raises (as gyro_rotation does)
    buf = ImuBuffer(np.eye(3))
    buf.add(0, np.zeros(3), np.zeros(3))
    buf.add(10_000_000, np.zeros(3), np.zeros(3))
    with pytest.raises(ConversionError, match="NaN"):
        buf.integrate(0, 10_000_000, np.array([np.inf, 0.0, 0.0]))
