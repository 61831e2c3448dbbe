"""Tests of rock_geometry.pose: quaternion convention, SE(3) exp/log, message round trips, validation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm, logm
from scipy.spatial.transform import Rotation

from rock_geometry import pose as P
from rock_geometry.errors import ConversionError
from rock_msgs_py import pose_msgs as PM


def _random_T(rng: np.random.Generator) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()
    T[:3, 3] = rng.normal(scale=10.0, size=3)
    return T


def test_quaternion_convention_is_xyzw() -> None:
    # 90 deg about z: (x, y, z, w) = (0, 0, sin 45, cos 45)
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    q = P.matrix_to_quat(R)
    np.testing.assert_allclose(q, [0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-15)
    np.testing.assert_allclose(P.quat_to_matrix(q), R, atol=1e-15)


def test_matrix_to_quat_matches_scipy_and_w_nonnegative() -> None:
    rots = Rotation.random(2000, random_state=3)
    # include the hard cases: 180 degree turns about each axis and identity
    extra = Rotation.from_rotvec(np.array([[np.pi, 0, 0], [0, np.pi, 0], [0, 0, np.pi], [0, 0, 0], [1, 1, 0]]))
    mats = np.concatenate([rots.as_matrix(), extra.as_matrix()])
    q = P.matrix_to_quat(mats)
    assert np.all(q[:, 3] >= 0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-14)
    ref = Rotation.from_matrix(mats).as_quat()
    # same rotation: q == +-ref
    dots = np.abs(np.sum(q * ref, axis=1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-12)
    np.testing.assert_allclose(P.quat_to_matrix(q), mats, atol=1e-12)
    # one matrix (the plain-float path every published pose takes) gives the batched result exactly,
    # on every branch of Shepperd's method (the extra turns pick x, y, z; the identity w)
    one = np.array([P.matrix_to_quat(m) for m in mats])
    np.testing.assert_array_equal(one, q)
    np.testing.assert_array_equal(P.matrix_to_quat(np.eye(4)), [0.0, 0.0, 0.0, 1.0])


def test_quat_to_matrix_normalises_and_rejects_zero() -> None:
    q = np.array([0.1, -0.2, 0.3, 0.9])
    np.testing.assert_allclose(P.quat_to_matrix(2.5 * q), Rotation.from_quat(q).as_matrix(), atol=1e-14)
    with pytest.raises(ConversionError, match="zero norm"):
        P.quat_to_matrix([0, 0, 0, 0])
    with pytest.raises(ConversionError, match="NaN"):
        P.quat_to_matrix([0, 0, np.nan, 1])


def test_so3_exp_log_against_scipy() -> None:
    rng = np.random.default_rng(4)
    for _ in range(200):
        w = rng.normal(size=3) * rng.choice([1e-9, 1e-4, 1.0, 3.0])
        if np.linalg.norm(w) >= np.pi:
            w *= 3.0 / np.linalg.norm(w)
        R = P.so3_exp(w)
        np.testing.assert_allclose(R, Rotation.from_rotvec(w).as_matrix(), atol=1e-13)
        np.testing.assert_allclose(P.so3_log(R), w, atol=1e-10)


def test_se3_exp_is_matrix_exponential_of_v_w_twist() -> None:
    rng = np.random.default_rng(5)
    for scale in (1e-8, 1e-3, 0.5, 2.0):
        xi = rng.normal(size=6) * scale
        X = np.zeros((4, 4))
        X[:3, :3] = P.hat(xi[3:])
        X[:3, 3] = xi[:3]  # translation part FIRST in xi
        T = P.se3_exp(xi)
        np.testing.assert_allclose(T, expm(X), atol=1e-12)
        np.testing.assert_allclose(P.se3_log(T), xi, atol=1e-9)


def test_se3_log_against_logm() -> None:
    rng = np.random.default_rng(6)
    for _ in range(20):
        T = _random_T(rng)
        xi = P.se3_log(T)
        L = np.real(logm(T))
        if np.linalg.norm(xi[3:]) < 3.0:  # logm branch agrees away from pi
            np.testing.assert_allclose(xi[:3], L[:3, 3], atol=1e-7)
            np.testing.assert_allclose(xi[3:], [L[2, 1], L[0, 2], L[1, 0]], atol=1e-7)
        np.testing.assert_allclose(P.se3_exp(xi), T, atol=1e-9)


def test_invert_and_transform_points() -> None:
    rng = np.random.default_rng(7)
    T = _random_T(rng)
    np.testing.assert_allclose(P.invert(T) @ T, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(P.invert(T), np.linalg.inv(T), atol=1e-12)
    pts = rng.normal(size=(10, 3))
    ref = (T @ np.c_[pts, np.ones(10)].T).T[:, :3]
    np.testing.assert_allclose(P.transform_points(T, pts), ref, atol=1e-12)


def test_pose_round_trips() -> None:
    rng = np.random.default_rng(8)
    for _ in range(50):
        T = _random_T(rng)
        np.testing.assert_allclose(PM.pose_to_matrix(PM.matrix_to_pose(T)), T, atol=1e-12)
    T = _random_T(rng)
    msg = PM.matrix_to_pose_stamped(T, 1_700_000_000_123_456_789, "slope")
    assert msg.header.frame_id == "slope"
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1_700_000_000, 123_456_789)
    np.testing.assert_allclose(PM.pose_stamped_to_matrix(msg), T, atol=1e-12)

    A = rng.normal(size=(6, 6))
    cov = A @ A.T
    msg2 = PM.matrix_to_pose_cov_stamped(T, cov, msg.header.stamp, "slope")
    T2, cov2 = PM.pose_cov_stamped_to_matrix(msg2)
    np.testing.assert_allclose(T2, T, atol=1e-12)
    np.testing.assert_array_equal(cov2, cov)
    # row-major layout: element (0, 1) is covariance[1]
    assert msg2.pose.covariance[1] == cov[0, 1]

    tw = rng.normal(size=6)
    odom = PM.matrix_to_odometry(T, 5, "odom", "camera_optical", cov=cov, twist=tw)
    assert odom.child_frame_id == "camera_optical" and odom.header.frame_id == "odom"
    T3, cov3, tw3 = PM.odometry_to_matrix(odom)
    np.testing.assert_allclose(T3, T, atol=1e-12)
    np.testing.assert_array_equal(cov3, cov)
    np.testing.assert_array_equal(tw3, tw)


def test_stamp_helpers() -> None:
    for ns in (0, 1, 999_999_999, 1_000_000_000, 1_734_000_000_987_654_321, -1):
        st = PM.ns_to_stamp(ns)
        assert 0 <= st.nanosec < 1_000_000_000
        assert PM.stamp_to_ns(st) == ns
    with pytest.raises(ConversionError, match="float"):
        PM.ns_to_stamp(1.5)
    with pytest.raises(ConversionError, match="stamp"):
        PM.as_stamp("now")


def test_validation_errors_name_the_value() -> None:
    T = np.eye(4)
    T[0, 3] = np.nan
    with pytest.raises(ConversionError, match="NaN"):
        PM.matrix_to_pose(T)
    S = np.diag([2.0, 1.0, 1.0, 1.0])
    with pytest.raises(ConversionError, match="not rigid"):
        PM.matrix_to_pose(S)
    F = np.diag([-1.0, 1.0, 1.0, 1.0])
    with pytest.raises(ConversionError, match="reflection"):
        PM.matrix_to_pose_stamped(F, None, "slope")
    B = np.eye(4)
    B[3, 0] = 0.5
    with pytest.raises(ConversionError, match="bottom row"):
        P.invert(B)
    with pytest.raises(ConversionError, match="4x4"):
        PM.matrix_to_pose(np.eye(3))
    bad = PM.matrix_to_pose(np.eye(4))
    bad.orientation.w = 2.0
    with pytest.raises(ConversionError, match="norm"):
        PM.pose_to_matrix(bad)
    with pytest.raises(ConversionError, match="symmetric"):
        PM.matrix_to_pose_cov_stamped(np.eye(4), np.triu(np.ones((6, 6))), None, "slope")


def test_deterministic() -> None:
    rng = np.random.default_rng(9)
    T = _random_T(rng)
    assert np.array_equal(P.se3_log(T), P.se3_log(T.copy()))
