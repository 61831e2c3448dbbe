"""Gyro integration (ImuBuffer) against analytic rotations, extrinsic handling, dropouts, bad samples."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from rock_geometry.errors import ConversionError
from rock_geometry.pose import so3_exp, so3_log
from rock_tracking.vio.imu import ImuBuffer

RATE = 200.0


def _fill(buf: ImuBuffer, w_of_t, t1: float, rate: float = RATE, skip: tuple[float, float] | None = None) -> None:
    for k in range(int(t1 * rate) + 1):
        t = k / rate
        if skip is not None and skip[0] < t < skip[1]:
            continue
        buf.add(int(round(t * 1e9)), w_of_t(t), np.array([0.0, 0.0, 9.81]))


def test_constant_rate_matches_exponential_map() -> None:
    w = np.array([0.3, -0.8, 0.5])  # rad/s, IMU frame
    buf = ImuBuffer(np.eye(3))
    _fill(buf, lambda t: w, 2.0)
    iv = buf.integrate(int(0.1e9), int(1.6e9), np.zeros(3))
    expected = so3_exp(w * 1.5)
    assert np.linalg.norm(so3_log(expected.T @ iv.R_c0_c1)) < 1e-9
    assert not iv.extrapolated and iv.max_gap_s == pytest.approx(1 / RATE, abs=1e-9)


def test_linearly_varying_rate_about_fixed_axis_matches_integral() -> None:
    # ω(t) = (a + b t)·n: the angle is a·T + b·T²/2 exactly (trapezoid is exact for linear rates)
    n = np.array([1.0, 2.0, -2.0]) / 3.0
    a, b = 0.4, 1.2
    buf = ImuBuffer(np.eye(3))
    _fill(buf, lambda t: (a + b * t) * n, 1.0)
    t0, t1 = 0.2, 0.9
    iv = buf.integrate(int(t0 * 1e9), int(t1 * 1e9), np.zeros(3))
    angle = a * (t1 - t0) + 0.5 * b * (t1**2 - t0**2)
    assert np.allclose(so3_log(iv.R_c0_c1), angle * n, atol=1e-9)


def test_varying_axis_against_fine_reference_and_bias_is_removed() -> None:
    rng = np.random.default_rng(0)
    c = rng.normal(size=(3, 3))

    def w(t: float) -> np.ndarray:
        return c[0] + c[1] * np.sin(3 * t) + c[2] * t

    bias = np.array([0.01, -0.02, 0.005])
    buf = ImuBuffer(np.eye(3))
    _fill(buf, lambda t: w(t) + bias, 1.0)
    iv = buf.integrate(int(0.1e9), int(0.8e9), bias)
    # slow oracle: 1e5 tiny exponential steps of the true rate
    ts = np.linspace(0.1, 0.8, 100001)
    R = np.eye(3)
    for ta, tb in itertools.pairwise(ts):
        R = R @ so3_exp(w(0.5 * (ta + tb)) * (tb - ta))
    assert np.rad2deg(np.linalg.norm(so3_log(R.T @ iv.R_c0_c1))) < 0.01


def test_extrinsic_rotation_maps_body_rotation_into_camera_frame() -> None:
    R_ci = so3_exp([0.1, 2.0, -0.4])
    w_imu = np.array([0.2, 0.1, -0.3])
    buf = ImuBuffer(R_ci)
    _fill(buf, lambda t: w_imu, 1.0)
    iv = buf.integrate(0, int(1e9), np.zeros(3))
    assert np.allclose(so3_log(iv.R_c0_c1), R_ci @ w_imu, atol=1e-9)


def test_gap_and_extrapolation_are_reported() -> None:
    buf = ImuBuffer(np.eye(3))
    _fill(buf, lambda t: np.array([0.0, 0.0, 1.0]), 1.0, skip=(0.3, 0.5))
    iv = buf.integrate(int(0.2e9), int(0.6e9), np.zeros(3))
    assert iv.max_gap_s == pytest.approx(0.205, abs=0.006)
    iv2 = buf.integrate(int(0.9e9), int(1.3e9), np.zeros(3))
    assert iv2.extrapolated and iv2.max_gap_s == pytest.approx(0.3, abs=1e-6)
    assert np.allclose(so3_log(iv2.R_c0_c1), [0, 0, 0.4], atol=1e-6)  # last rate held


def test_bad_samples_rejected() -> None:
    buf = ImuBuffer(np.eye(3))
    assert buf.add(10, np.zeros(3), np.zeros(3))
    assert not buf.add(20, np.array([np.nan, 0, 0]), np.zeros(3))
    assert not buf.add(5, np.zeros(3), np.zeros(3))  # out of order
    assert buf.rejected == 2 and len(buf) == 1
    with pytest.raises(ConversionError, match="3-vectors"):
        buf.add(30, np.zeros(2), np.zeros(3))


def test_add_many_takes_what_add_one_by_one_takes() -> None:
    """The node feeds a frame's IMU samples in one call: the same ones rejected (NaN, impossible, out of
    order, duplicated), the same buffer after, also across the horizon and a growing buffer."""
    rng = np.random.default_rng(11)
    for trial in range(120):
        n = int(rng.integers(0, 80))
        t = np.cumsum(rng.integers(-3, 10, n)) * 1_000_000 + 10**12
        if trial % 3 == 0:
            t = np.round(t / 1e7).astype(np.int64) * 10_000_000  # duplicated stamps
        g, a = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
        g[rng.random(n) < 0.1, 0] = np.nan
        a[rng.random(n) < 0.05, 1] = 2e3
        horizon = float(rng.choice([0.01, 0.05, 30.0]))
        one, many = ImuBuffer(np.eye(3), horizon_s=horizon), ImuBuffer(np.eye(3), horizon_s=horizon)
        for k in range(int(rng.integers(0, 300))):  # samples already there
            s = 10**12 - 10**9 + k * 5_000_000
            one.add(s, np.zeros(3), np.zeros(3))
            many.add(s, np.zeros(3), np.zeros(3))
        rejected = sum(not one.add(int(t[i]), g[i], a[i]) for i in range(n))
        assert many.add_many(t, g, a) == rejected
        assert many.rejected == one.rejected
        for x, y in zip(one._arrays(), many._arrays(), strict=True):
            np.testing.assert_array_equal(x, y)
