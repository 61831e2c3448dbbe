"""Rigid transforms: 4x4 matrices <-> geometry_msgs / nav_msgs poses, quaternions, SE(3) exp / log.

Conventions (stated once, used everywhere in RockAR)
----------------------------------------------------
- **Quaternions are (x, y, z, w)**, scalar last, like ROS ``geometry_msgs/Quaternion``
  and ``scipy.spatial.transform.Rotation.as_quat()``.  :func:`matrix_to_quat` returns
  unit quaternions with ``w >= 0`` (the two signs describe the same rotation).
- **Transforms are named by their frames**: ``T_a_b`` is a 4x4 homogeneous matrix that
  maps coordinates in frame ``b`` into frame ``a`` (``p_a = T_a_b @ p_b``); it *is* the
  pose of ``b`` in ``a``.  A ``PoseStamped`` with ``header.frame_id = a`` carries ``T_a_b``.
  Translations are in metres.
- **Tangent vectors are xi = (v, w)**: translation part first, rotation part second
  (``xi[:3]`` = v [m], ``xi[3:]`` = w [rad], axis-angle).  ``se3_exp(xi)`` is the
  matrix exponential of the twist ``[[hat(w), v], [0, 0]]``.  This order matches ROS
  covariance matrices (``PoseWithCovariance.covariance``: x, y, z, rot x, rot y, rot z,
  row-major 6x6), so a 6x6 covariance over ``xi`` maps to the message without
  reordering.
- Stamps: ``builtin_interfaces/Time`` <-> integer nanoseconds (:func:`stamp_to_ns`,
  :func:`ns_to_stamp`).  Functions taking a ``stamp`` accept a ``Time``, an ``int``
  (nanoseconds) or ``None`` (zero time).

Bad input (NaN / inf, wrong shape, a matrix that is not a rotation plus translation)
raises :class:`rock_msgs_py.errors.ConversionError` naming the value.  No rclpy here:
only the message classes.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from numpy.typing import ArrayLike, NDArray

from rock_msgs_py.errors import ConversionError

__all__ = [
    "RIGID_TOL",
    "as_stamp",
    "check_rigid",
    "hat",
    "invert",
    "matrix_to_odometry",
    "matrix_to_pose",
    "matrix_to_pose_cov_stamped",
    "matrix_to_pose_stamped",
    "matrix_to_quat",
    "make_transform",
    "ns_to_stamp",
    "odometry_to_matrix",
    "pose_cov_stamped_to_matrix",
    "pose_stamped_to_matrix",
    "pose_to_matrix",
    "quat_to_matrix",
    "se3_exp",
    "se3_log",
    "so3_exp",
    "so3_log",
    "stamp_to_ns",
    "transform_points",
]

#: Largest accepted deviation of R^T R from I (and of the bottom row from [0 0 0 1]).
RIGID_TOL = 1e-5

_NS = 1_000_000_000


# --- stamps -------------------------------------------------------------------
def stamp_to_ns(stamp: Time) -> int:
    """``builtin_interfaces/Time`` -> integer nanoseconds since the epoch of the clock."""
    return int(stamp.sec) * _NS + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    """Integer nanoseconds -> ``builtin_interfaces/Time`` (sec may be negative, nanosec in [0, 1e9))."""
    if isinstance(ns, (float, np.floating)):
        raise ConversionError(f"ns_to_stamp: expected integer nanoseconds, got float {ns!r}; use int(seconds * 1e9)")
    ns = int(ns)
    sec, nsec = divmod(ns, _NS)
    if not -(2**31) <= sec < 2**31:
        raise ConversionError(f"ns_to_stamp: {ns} ns is outside the int32 seconds range of builtin_interfaces/Time")
    return Time(sec=sec, nanosec=nsec)


def as_stamp(stamp: Time | int | None) -> Time:
    """Normalise a stamp argument: ``Time`` as is, ``int`` nanoseconds, ``None`` -> zero time."""
    if stamp is None:
        return Time()
    if isinstance(stamp, Time):
        return stamp
    if isinstance(stamp, (int, np.integer)) and not isinstance(stamp, bool):
        return ns_to_stamp(int(stamp))
    raise ConversionError(
        f"stamp must be builtin_interfaces/Time, int nanoseconds or None, got {type(stamp).__name__} {stamp!r}"
    )


# --- validation ------------------------------------------------------------------
def _finite(arr: NDArray[Any], name: str) -> None:
    if not np.all(np.isfinite(arr)):
        raise ConversionError(f"{name} contains NaN or inf: {np.array2string(np.asarray(arr), precision=6)}")


def check_rigid(T: ArrayLike, name: str = "T", tol: float = RIGID_TOL) -> NDArray[np.float64]:
    """Return ``T`` as a float64 4x4 array after checking it is a finite rigid transform.

    Raises :class:`ConversionError` if the shape is not (4, 4), a value is NaN / inf,
    ``R^T R`` differs from I by more than ``tol``, ``det(R) < 0`` (a reflection) or the
    bottom row is not ``[0, 0, 0, 1]``.
    """
    M = np.asarray(T, dtype=np.float64)
    if M.shape != (4, 4):
        raise ConversionError(f"{name} must be a 4x4 homogeneous transform, got shape {M.shape}")
    _finite(M, name)
    R = M[:3, :3]
    err = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if err > tol:
        raise ConversionError(
            f"{name} is not rigid: max |R^T R - I| = {err:.3g} > {tol:g}; "
            f"re-orthonormalise the rotation (e.g. via so3_exp(so3_log(R))):\n{np.array2string(M, precision=6)}"
        )
    if np.linalg.det(R) < 0:
        raise ConversionError(f"{name} has det(R) < 0 (a reflection, not a rotation):\n{np.array2string(M)}")
    if float(np.max(np.abs(M[3] - (0.0, 0.0, 0.0, 1.0)))) > tol:
        raise ConversionError(f"{name} bottom row must be [0 0 0 1], got {M[3]}")
    return M


def make_transform(R: ArrayLike, t: ArrayLike) -> NDArray[np.float64]:
    """Build a 4x4 transform from a rotation matrix ``R`` (3x3) and translation ``t`` (3,) [m]."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=np.float64)
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return check_rigid(T, "make_transform(R, t)")


def invert(T: ArrayLike) -> NDArray[np.float64]:
    """Inverse of a rigid transform: ``invert(T_a_b) = T_b_a`` (uses R^T, not a general inverse)."""
    M = check_rigid(T, "invert(T)")
    R = M[:3, :3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ M[:3, 3]
    return out


def transform_points(T: ArrayLike, points: ArrayLike) -> NDArray[np.float64]:
    """Apply ``T_a_b`` to points ``(N, 3)`` in frame b; returns ``(N, 3)`` float64 in frame a."""
    M = np.asarray(T, dtype=np.float64)
    P = np.asarray(points, dtype=np.float64)
    if M.shape != (4, 4):
        raise ConversionError(f"transform_points: T must be 4x4, got shape {M.shape}")
    if P.ndim != 2 or P.shape[1] != 3:
        raise ConversionError(f"transform_points: points must be (N, 3), got shape {P.shape}")
    return P @ M[:3, :3].T + M[:3, 3]


# --- quaternions --------------------------------------------------------------------
def quat_to_matrix(q: ArrayLike) -> NDArray[np.float64]:
    """Quaternion(s) (x, y, z, w) -> rotation matrix (3, 3); batched ``(..., 4) -> (..., 3, 3)``.

    The quaternion is normalised first; a zero or non-finite quaternion raises.
    """
    Q = np.asarray(q, dtype=np.float64)
    if Q.shape[-1:] != (4,):
        raise ConversionError(f"quaternion must have 4 components (x, y, z, w), got shape {Q.shape}")
    _finite(Q, "quaternion")
    n = np.linalg.norm(Q, axis=-1, keepdims=True)
    if np.any(n < 1e-12):
        raise ConversionError(f"quaternion has zero norm: {Q}")
    Q = Q / n
    x, y, z, w = Q[..., 0], Q[..., 1], Q[..., 2], Q[..., 3]
    R = np.empty(Q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - z * w)
    R[..., 0, 2] = 2 * (x * z + y * w)
    R[..., 1, 0] = 2 * (x * y + z * w)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - x * w)
    R[..., 2, 0] = 2 * (x * z - y * w)
    R[..., 2, 1] = 2 * (y * z + x * w)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def matrix_to_quat(R: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrix (3x3, or the rotation block of a 4x4) -> unit quaternion (x, y, z, w), ``w >= 0``.

    Batched: ``(..., 3, 3) -> (..., 4)``.  Robust for every rotation (Shepperd's method:
    the largest of the four squared components picks the formula, so no division by a
    small number).  The matrix is not re-orthonormalised; check it with
    :func:`check_rigid` if it comes from outside.
    """
    M = np.asarray(R, dtype=np.float64)
    if M.shape[-2:] == (4, 4):
        M = M[..., :3, :3]
    if M.shape[-2:] != (3, 3):
        raise ConversionError(f"matrix_to_quat expects (..., 3, 3) or (..., 4, 4), got shape {M.shape}")
    _finite(M, "rotation matrix")
    m00, m11, m22 = M[..., 0, 0], M[..., 1, 1], M[..., 2, 2]
    # 4 * (w^2, x^2, y^2, z^2) up to the trace identity
    cand = np.stack(
        [1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22],
        axis=-1,
    )
    k = np.argmax(cand, axis=-1)
    s = np.sqrt(np.maximum(np.take_along_axis(cand, k[..., None], axis=-1)[..., 0], 1e-300)) * 2.0  # = 4 * |comp|
    d21 = M[..., 2, 1] - M[..., 1, 2]
    d02 = M[..., 0, 2] - M[..., 2, 0]
    d10 = M[..., 1, 0] - M[..., 0, 1]
    s01 = M[..., 0, 1] + M[..., 1, 0]
    s02 = M[..., 0, 2] + M[..., 2, 0]
    s12 = M[..., 1, 2] + M[..., 2, 1]
    q = np.empty(M.shape[:-2] + (4,))
    # columns: x, y, z, w
    opts = [
        np.stack([d21 / s, d02 / s, d10 / s, 0.25 * s], axis=-1),
        np.stack([0.25 * s, s01 / s, s02 / s, d21 / s], axis=-1),
        np.stack([s01 / s, 0.25 * s, s12 / s, d02 / s], axis=-1),
        np.stack([s02 / s, s12 / s, 0.25 * s, d10 / s], axis=-1),
    ]
    for i, o in enumerate(opts):
        sel = k == i
        q[sel] = o[sel]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    q *= np.where(q[..., 3:4] < 0, -1.0, 1.0)
    return q


# --- SO(3) / SE(3) ---------------------------------------------------------------------
def hat(w: ArrayLike) -> NDArray[np.float64]:
    """Skew-symmetric matrix of a 3-vector: ``hat(w) @ p == cross(w, p)``."""
    x, y, z = np.asarray(w, dtype=np.float64).reshape(3)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def so3_exp(w: ArrayLike) -> NDArray[np.float64]:
    """Rotation vector w [rad] (axis * angle) -> rotation matrix (Rodrigues, Taylor-safe near 0)."""
    wv = np.asarray(w, dtype=np.float64).reshape(-1)
    if wv.shape != (3,):
        raise ConversionError(f"so3_exp expects a 3-vector, got shape {np.shape(w)}")
    _finite(wv, "so3_exp(w)")
    th2 = float(wv @ wv)
    th = np.sqrt(th2)
    K = hat(wv)
    if th < 1e-6:
        a = 1.0 - th2 / 6.0
        b = 0.5 - th2 / 24.0
    else:
        a = np.sin(th) / th
        b = (1.0 - np.cos(th)) / th2
    return np.eye(3) + a * K + b * (K @ K)


def so3_log(R: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrix -> rotation vector w [rad] with |w| <= pi (inverse of :func:`so3_exp`)."""
    M = np.asarray(R, dtype=np.float64)
    if M.shape == (4, 4):
        M = M[:3, :3]
    if M.shape != (3, 3):
        raise ConversionError(f"so3_log expects a 3x3 rotation, got shape {M.shape}")
    q = matrix_to_quat(M)  # w >= 0 -> angle in [0, pi]
    v = q[:3]
    s = float(np.linalg.norm(v))
    if s < 1e-12:
        return 2.0 * v  # first order
    angle = 2.0 * np.arctan2(s, q[3])
    return v * (angle / s)


def _so3_left_jacobian_parts(th2: float) -> tuple[float, float]:
    """Coefficients (b, c) of V = I + b K + c K^2 for the SE(3) exponential."""
    if th2 < 1e-10:
        return 0.5 - th2 / 24.0, 1.0 / 6.0 - th2 / 120.0
    th = np.sqrt(th2)
    return (1.0 - np.cos(th)) / th2, (th - np.sin(th)) / (th2 * th)


def se3_exp(xi: ArrayLike) -> NDArray[np.float64]:
    """Twist xi = (v, w) (translation part [m] first, rotation [rad] second) -> 4x4 transform."""
    x = np.asarray(xi, dtype=np.float64).reshape(-1)
    if x.shape != (6,):
        raise ConversionError(f"se3_exp expects a 6-vector (v, w), got shape {np.shape(xi)}")
    _finite(x, "se3_exp(xi)")
    v, w = x[:3], x[3:]
    K = hat(w)
    b, c = _so3_left_jacobian_parts(float(w @ w))
    V = np.eye(3) + b * K + c * (K @ K)
    T = np.eye(4)
    T[:3, :3] = so3_exp(w)
    T[:3, 3] = V @ v
    return T


def se3_log(T: ArrayLike) -> NDArray[np.float64]:
    """4x4 rigid transform -> twist xi = (v, w) with ``se3_exp(se3_log(T)) == T``."""
    M = check_rigid(T, "se3_log(T)")
    w = so3_log(M[:3, :3])
    th2 = float(w @ w)
    K = hat(w)
    if th2 < 1e-10:
        d = 1.0 / 12.0 + th2 / 720.0
    else:
        th = np.sqrt(th2)
        # V^-1 = I - K/2 + d K^2
        d = (1.0 - th * np.sin(th) / (2.0 * (1.0 - np.cos(th)))) / th2
    Vinv = np.eye(3) - 0.5 * K + d * (K @ K)
    return np.concatenate([Vinv @ M[:3, 3], w])


# --- messages --------------------------------------------------------------------------
def matrix_to_pose(T: ArrayLike) -> Pose:
    """4x4 ``T_a_b`` -> ``geometry_msgs/Pose`` (position [m], orientation (x, y, z, w))."""
    M = check_rigid(T, "matrix_to_pose(T)")
    q = matrix_to_quat(M[:3, :3])
    p = Pose()
    p.position.x, p.position.y, p.position.z = (float(v) for v in M[:3, 3])
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = (float(v) for v in q)
    return p


def pose_to_matrix(pose: Pose) -> NDArray[np.float64]:
    """``geometry_msgs/Pose`` -> 4x4.  The quaternion must have norm within 1 % of 1 (then it is normalised)."""
    o, t = pose.orientation, pose.position
    q = np.array([o.x, o.y, o.z, o.w], dtype=np.float64)
    pos = np.array([t.x, t.y, t.z], dtype=np.float64)
    _finite(np.concatenate([pos, q]), "pose (position, orientation)")
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > 0.01:
        raise ConversionError(
            f"pose orientation quaternion (x, y, z, w) = {q} has norm {n:.6g}, expected 1; "
            "the sender must publish a unit quaternion"
        )
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(q)
    T[:3, 3] = pos
    return T


def matrix_to_pose_stamped(T: ArrayLike, stamp: Time | int | None, frame_id: str) -> PoseStamped:
    """``T_frame_child`` -> ``PoseStamped`` with ``header.frame_id = frame_id``."""
    msg = PoseStamped()
    msg.header.stamp = as_stamp(stamp)
    msg.header.frame_id = frame_id
    msg.pose = matrix_to_pose(T)
    return msg


def pose_stamped_to_matrix(msg: PoseStamped) -> NDArray[np.float64]:
    """``PoseStamped`` -> 4x4 (stamp and frame stay in the message: ``msg.header``)."""
    return pose_to_matrix(msg.pose)


def _cov6(cov: ArrayLike | None, name: str) -> NDArray[np.float64]:
    if cov is None:
        return np.zeros(36)
    C = np.asarray(cov, dtype=np.float64)
    if C.size != 36:
        raise ConversionError(f"{name} must be 6x6 (or 36 values, row-major), got shape {C.shape}")
    C = C.reshape(6, 6)
    _finite(C, name)
    if float(np.max(np.abs(C - C.T))) > 1e-9 * max(1.0, float(np.max(np.abs(C)))):
        raise ConversionError(f"{name} is not symmetric:\n{np.array2string(C, precision=4)}")
    return C.reshape(36)


def matrix_to_pose_cov_stamped(
    T: ArrayLike, cov6x6: ArrayLike | None, stamp: Time | int | None, frame_id: str
) -> PoseWithCovarianceStamped:
    """``T_frame_child`` + 6x6 covariance -> ``PoseWithCovarianceStamped``.

    Covariance order (x, y, z, rot x, rot y, rot z) [m^2, rad^2], the same order as
    the tangent vector (v, w) of :func:`se3_exp`; ``None`` -> all zeros.
    """
    msg = PoseWithCovarianceStamped()
    msg.header.stamp = as_stamp(stamp)
    msg.header.frame_id = frame_id
    msg.pose.pose = matrix_to_pose(T)
    msg.pose.covariance = _cov6(cov6x6, "pose covariance")
    return msg


def pose_cov_stamped_to_matrix(msg: PoseWithCovarianceStamped) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``PoseWithCovarianceStamped`` -> (T 4x4, covariance 6x6)."""
    T = pose_to_matrix(msg.pose.pose)
    C = np.asarray(msg.pose.covariance, dtype=np.float64).reshape(6, 6).copy()
    _finite(C, "pose covariance")
    return T, C


def matrix_to_odometry(
    T: ArrayLike,
    stamp: Time | int | None,
    frame_id: str,
    child_frame_id: str,
    cov: ArrayLike | None = None,
    twist: ArrayLike | None = None,
    twist_cov: ArrayLike | None = None,
) -> Odometry:
    """``T_frame_child`` -> ``nav_msgs/Odometry``.

    ``twist``: 6 values (vx, vy, vz [m/s], wx, wy, wz [rad/s]) in ``child_frame_id`` (the
    nav_msgs convention), ``None`` -> zeros.  ``cov`` / ``twist_cov``: 6x6 as in
    :func:`matrix_to_pose_cov_stamped`.
    """
    msg = Odometry()
    msg.header.stamp = as_stamp(stamp)
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    msg.pose.pose = matrix_to_pose(T)
    msg.pose.covariance = _cov6(cov, "odometry pose covariance")
    if twist is not None:
        tw = np.asarray(twist, dtype=np.float64).reshape(-1)
        if tw.shape != (6,):
            raise ConversionError(f"odometry twist must be 6 values (vx, vy, vz, wx, wy, wz), got shape {tw.shape}")
        _finite(tw, "odometry twist")
        lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
        lin.x, lin.y, lin.z, ang.x, ang.y, ang.z = (float(v) for v in tw)
    msg.twist.covariance = _cov6(twist_cov, "odometry twist covariance")
    return msg


def odometry_to_matrix(msg: Odometry) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``nav_msgs/Odometry`` -> (T 4x4, pose covariance 6x6, twist (6,) in the child frame)."""
    T = pose_to_matrix(msg.pose.pose)
    C = np.asarray(msg.pose.covariance, dtype=np.float64).reshape(6, 6).copy()
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    tw = np.array([lin.x, lin.y, lin.z, ang.x, ang.y, ang.z], dtype=np.float64)
    _finite(C, "odometry pose covariance")
    _finite(tw, "odometry twist")
    return T, C, tw
