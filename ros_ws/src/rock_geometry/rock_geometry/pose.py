"""Rigid transforms: 4x4 matrices, quaternions, SE(3) exp / log (no ROS; the messages: rock_msgs_py.pose_msgs).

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
- Stamps are integer nanoseconds in the cores; ``rock_msgs_py.pose_msgs`` converts them to and from
  ``builtin_interfaces/Time``.

Bad input (NaN / inf, wrong shape, a matrix that is not a rotation plus translation)
raises :class:`rock_geometry.errors.ConversionError` naming the value.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rock_geometry.errors import ConversionError

__all__ = [
    "RIGID_TOL",
    "check_finite",
    "check_rigid",
    "hat",
    "invert",
    "make_transform",
    "matrix_to_quat",
    "quat_to_matrix",
    "se3_exp",
    "se3_log",
    "so3_exp",
    "so3_log",
    "transform_points",
]

#: Largest accepted deviation of R^T R from I (and of the bottom row from [0 0 0 1]).
RIGID_TOL = 1e-5


# --- validation ------------------------------------------------------------------
def check_finite(arr: NDArray[Any], name: str) -> None:
    """Raise ConversionError naming ``name`` when ``arr`` holds NaN or inf."""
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
    check_finite(M, name)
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
    check_finite(Q, "quaternion")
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


def _matrix_to_quat_one(M: NDArray[np.float64]) -> NDArray[np.float64]:
    """:func:`matrix_to_quat` of one 3x3 matrix in plain floats (the same formulas; ~20x faster than the
    batched path, which a node pays for every pose it publishes)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = M.tolist()
    cand = (1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22)
    k = max(range(4), key=cand.__getitem__)  # the first of equal maxima, as np.argmax
    s = math.sqrt(max(cand[k], 1e-300)) * 2.0
    d21, d02, d10 = m21 - m12, m02 - m20, m10 - m01
    s01, s02, s12 = m01 + m10, m02 + m20, m12 + m21
    if k == 0:
        q = (d21 / s, d02 / s, d10 / s, 0.25 * s)
    elif k == 1:
        q = (0.25 * s, s01 / s, s02 / s, d21 / s)
    elif k == 2:
        q = (s01 / s, 0.25 * s, s12 / s, d02 / s)
    else:
        q = (s02 / s, s12 / s, 0.25 * s, d10 / s)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    sign = -1.0 if q[3] / n < 0 else 1.0
    return np.array([sign * q[0] / n, sign * q[1] / n, sign * q[2] / n, sign * q[3] / n])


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
    check_finite(M, "rotation matrix")
    if M.shape == (3, 3):
        return _matrix_to_quat_one(M)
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
    check_finite(wv, "so3_exp(w)")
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
    angle = 2.0 * float(np.arctan2(s, q[3]))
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
    check_finite(x, "se3_exp(xi)")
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
