"""Compiled (numba) inner loops of the VIO: small-rotation maths, gyro integration and EKF propagation.

The VIO works on 3x3 rotations and a 15- (22-) state covariance, where numpy's per-call overhead
(tens of µs for an ``np.eye`` / a batched quaternion conversion) dominates the arithmetic.  These
kernels do the same maths as :mod:`rock_geometry.pose` (:func:`so3_exp`: Rodrigues with the Taylor
branch below 1e-6 rad; :func:`so3_log`: through Shepperd's quaternion, ``w >= 0``) and as the per-sample
loop of :meth:`~rock_tracking.vio.filter.PoseFilter.propagate`, in one call each; they agree with them
to rounding (``test_vio_kernels.py``).  The Python wrappers check their input like :mod:`rock_geometry.pose`
(a non-finite rotation raises :class:`~rock_geometry.errors.ConversionError`: a NaN must not enter the
filter silently).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from rock_geometry.errors import ConversionError

__all__ = ["floored_covariance", "gyro_rotation", "is_rigid_pose", "propagate", "so3_exp", "so3_log"]

F64 = NDArray[np.float64]


@numba.njit(cache=True, nogil=True)
def _exp_into(wx: float, wy: float, wz: float, out: F64) -> None:  # pragma: no cover - numba
    th2 = wx * wx + wy * wy + wz * wz
    th = math.sqrt(th2)
    if th < 1e-6:
        a = 1.0 - th2 / 6.0
        b = 0.5 - th2 / 24.0
    else:
        a = math.sin(th) / th
        b = (1.0 - math.cos(th)) / th2
    # I + a K + b K², K = hat(w); K² = w wᵀ − |w|² I
    out[0, 0] = 1.0 + b * (wx * wx - th2)
    out[0, 1] = -a * wz + b * wx * wy
    out[0, 2] = a * wy + b * wx * wz
    out[1, 0] = a * wz + b * wx * wy
    out[1, 1] = 1.0 + b * (wy * wy - th2)
    out[1, 2] = -a * wx + b * wy * wz
    out[2, 0] = -a * wy + b * wx * wz
    out[2, 1] = a * wx + b * wy * wz
    out[2, 2] = 1.0 + b * (wz * wz - th2)


@numba.njit(cache=True, nogil=True)
def _so3_exp(w: F64) -> F64:  # pragma: no cover - numba
    out = np.empty((3, 3))
    _exp_into(w[0], w[1], w[2], out)
    return out


@numba.njit(cache=True, nogil=True)
def _so3_log(M: F64) -> F64:  # pragma: no cover - numba
    m00, m11, m22 = M[0, 0], M[1, 1], M[2, 2]
    c0 = 1.0 + m00 + m11 + m22
    c1 = 1.0 + m00 - m11 - m22
    c2 = 1.0 - m00 + m11 - m22
    c3 = 1.0 - m00 - m11 + m22
    k = 0
    best = c0
    if c1 > best:
        k, best = 1, c1
    if c2 > best:
        k, best = 2, c2
    if c3 > best:
        k, best = 3, c3
    s = math.sqrt(max(best, 1e-300)) * 2.0
    d21 = M[2, 1] - M[1, 2]
    d02 = M[0, 2] - M[2, 0]
    d10 = M[1, 0] - M[0, 1]
    s01 = M[0, 1] + M[1, 0]
    s02 = M[0, 2] + M[2, 0]
    s12 = M[1, 2] + M[2, 1]
    if k == 0:
        x, y, z, qw = d21 / s, d02 / s, d10 / s, 0.25 * s
    elif k == 1:
        x, y, z, qw = 0.25 * s, s01 / s, s02 / s, d21 / s
    elif k == 2:
        x, y, z, qw = s01 / s, 0.25 * s, s12 / s, d02 / s
    else:
        x, y, z, qw = s02 / s, s12 / s, 0.25 * s, d10 / s
    n = math.sqrt(x * x + y * y + z * z + qw * qw)
    x, y, z, qw = x / n, y / n, z / n, qw / n
    if qw < 0:
        x, y, z, qw = -x, -y, -z, -qw
    out = np.empty(3)
    sv = math.sqrt(x * x + y * y + z * z)
    if sv < 1e-12:
        f = 2.0
    else:
        f = 2.0 * math.atan2(sv, qw) / sv
    out[0], out[1], out[2] = x * f, y * f, z * f
    return out


@numba.njit(cache=True, nogil=True)
def _gyro_rotation(steps: F64) -> F64:  # pragma: no cover - numba
    """Product exp(s_0) exp(s_1) … of the rotation steps (M,3)."""
    R = np.eye(3)
    E = np.empty((3, 3))
    T = np.empty((3, 3))
    for i in range(steps.shape[0]):
        _exp_into(steps[i, 0], steps[i, 1], steps[i, 2], E)
        for r in range(3):
            for c in range(3):
                T[r, c] = R[r, 0] * E[0, c] + R[r, 1] * E[1, c] + R[r, 2] * E[2, c]
        R[:, :] = T
    return R


@numba.njit(cache=True, nogil=True)
def _propagate(
    R: F64,
    p: F64,
    v: F64,
    ba: F64,
    bg: F64,
    P: F64,
    omega_s: F64,
    dts: F64,
    gyro: F64,
    accel: F64,
    g: F64,
    use_acc: bool,
    tau_acc: float,
    tau: float,
    ng: float,
    nbg: float,
    na: float,
    nba: float,
    qv: float,
) -> None:  # pragma: no cover - numba
    """The per-IMU-step loop of :meth:`PoseFilter.propagate` in place (R, p, v, P, omega_s)."""
    n = P.shape[0]
    F = np.zeros((n, n))
    FP = np.empty((n, n))
    E = np.empty((3, 3))
    Rn = np.empty((3, 3))
    w = np.empty(3)
    f = np.empty(3)
    a_s = np.empty(3)
    for i in range(dts.shape[0]):
        dt = dts[i]
        if dt <= 0:
            continue
        for j in range(3):
            w[j] = gyro[i, j] - bg[j]
        F[:, :] = 0.0
        for j in range(n):
            F[j, j] = 1.0
        for r in range(3):
            for c in range(3):
                F[r, 12 + c] = -R[r, c] * dt
        if use_acc:
            for j in range(3):
                f[j] = accel[i, j] - ba[j]
            for r in range(3):
                a_s[r] = R[r, 0] * f[0] + R[r, 1] * f[1] + R[r, 2] * f[2]
            # −hat(a_s) dt
            F[6, 0], F[6, 1], F[6, 2] = 0.0, a_s[2] * dt, -a_s[1] * dt
            F[7, 0], F[7, 1], F[7, 2] = -a_s[2] * dt, 0.0, a_s[0] * dt
            F[8, 0], F[8, 1], F[8, 2] = a_s[1] * dt, -a_s[0] * dt, 0.0
            for r in range(3):
                for c in range(3):
                    F[6 + r, 9 + c] = -R[r, c] * dt
                F[3 + r, 6 + r] = dt
            for j in range(3):
                aj = a_s[j] + g[j]
                p[j] = p[j] + v[j] * dt + 0.5 * aj * dt * dt
                v[j] = v[j] + aj * dt
            if tau_acc > 0:
                kd = math.exp(-dt / tau_acc)
                for j in range(3):
                    v[j] = v[j] * kd
                for r in range(6, 9):
                    for c in range(n):
                        F[r, c] *= kd
        else:
            decay = math.exp(-dt / tau)
            for r in range(3):
                F[3 + r, 6 + r] = dt
                F[6 + r, 6 + r] = decay
            for j in range(3):
                p[j] = p[j] + v[j] * dt
                v[j] = v[j] * decay
        _exp_into(w[0] * dt, w[1] * dt, w[2] * dt, E)
        for r in range(3):
            for c in range(3):
                Rn[r, c] = R[r, 0] * E[0, c] + R[r, 1] * E[1, c] + R[r, 2] * E[2, c]
        R[:, :] = Rn
        for r in range(3):
            omega_s[r] = R[r, 0] * w[0] + R[r, 1] * w[1] + R[r, 2] * w[2]
        # P ← F P Fᵀ + Q (F is sparse: skip its zeros)
        for r in range(n):
            for c in range(n):
                acc = 0.0
                for k in range(n):
                    fk = F[r, k]
                    if fk != 0.0:
                        acc += fk * P[k, c]
                FP[r, c] = acc
        for r in range(n):
            for c in range(n):
                acc = 0.0
                for k in range(n):
                    fk = F[c, k]
                    if fk != 0.0:
                        acc += FP[r, k] * fk
                P[r, c] = acc
        for j in range(3):
            P[j, j] += ng * ng * dt
            P[12 + j, 12 + j] += nbg * nbg * dt
            if use_acc:
                P[6 + j, 6 + j] += (na * na + qv * qv) * dt
                P[9 + j, 9 + j] += nba * nba * dt
            else:
                P[6 + j, 6 + j] += qv * qv * dt
    for r in range(n):
        for c in range(r + 1, n):
            m = 0.5 * (P[r, c] + P[c, r])
            P[r, c] = m
            P[c, r] = m


@numba.njit(cache=True, nogil=True)
def _is_rigid_pose(A: F64, C: F64, with_cov: bool, tol: float) -> bool:  # pragma: no cover - numba
    for i in range(4):
        for j in range(4):
            if not math.isfinite(A[i, j]):
                return False
    for r in range(3):  # max |RᵀR − I| <= tol
        for c in range(3):
            dot = A[0, r] * A[0, c] + A[1, r] * A[1, c] + A[2, r] * A[2, c]
            if abs(dot - (1.0 if r == c else 0.0)) > tol:
                return False
    det = (
        A[0, 0] * (A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1])
        - A[0, 1] * (A[1, 0] * A[2, 2] - A[1, 2] * A[2, 0])
        + A[0, 2] * (A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0])
    )
    if det < 0 or A[3, 0] != 0.0 or A[3, 1] != 0.0 or A[3, 2] != 0.0 or A[3, 3] != 1.0:
        return False
    if with_cov:
        for i in range(6):
            for j in range(6):
                if not math.isfinite(C[i, j]):
                    return False
            if C[i, i] < 0:
                return False
    return True


@numba.njit(cache=True, nogil=True)
def _floored_covariance(C: F64, floor: F64) -> F64:  # pragma: no cover - numba
    out = np.empty((6, 6))
    for i in range(6):
        for j in range(6):
            if not math.isfinite(C[i, j]):
                out[:, :] = 0.0
                for k in range(6):
                    out[k, k] = floor[k]
                return out
    for i in range(6):
        for j in range(6):
            out[i, j] = 0.5 * (C[i, j] + C[j, i])
        out[i, i] = max(out[i, i], floor[i])
    return out


_NO_COV = np.zeros((6, 6))
#: :func:`is_rigid_pose`'s tolerance on RᵀR − I (the arbiter's)
RIGID_POSE_TOL = 1e-4


def is_rigid_pose(T: object, cov: object = None, tol: float = RIGID_POSE_TOL) -> bool:
    """True for a finite rigid 4x4 (max |RᵀR − I| <= ``tol``, det R >= 0, bottom row 0 0 0 1) and, when given,
    a finite 6x6 covariance with a non-negative diagonal; anything else (None, another shape) is False."""
    if T is None:
        return False
    A = np.asarray(T, dtype=np.float64)
    if A.shape != (4, 4):
        return False
    Cm = _NO_COV
    if cov is not None:
        Cm = np.asarray(cov, dtype=np.float64)
        if Cm.shape != (6, 6):
            return False
    return bool(_is_rigid_pose(A, Cm, cov is not None, float(tol)))


def floored_covariance(cov: object, floor: F64) -> F64:
    """A 6x6 covariance symmetrised (``(C + Cᵀ) / 2``) with its diagonal raised to ``floor`` (6,) [variances];
    ``diag(floor)`` alone when ``cov`` is None, not 6x6 or not finite."""
    fl = np.ascontiguousarray(floor, dtype=np.float64).reshape(6)
    C = None if cov is None else np.asarray(cov, dtype=np.float64)
    if C is None or C.shape != (6, 6):
        return np.diag(fl)
    out: F64 = _floored_covariance(C, fl)
    return out


def _finite3(a: F64, name: str) -> F64:
    if not math.isfinite(float(a.sum())):
        raise ConversionError(f"{name} contains NaN or inf: {np.array2string(a, precision=6)}")
    return a


def so3_exp(w: F64) -> F64:
    """Rotation vector [rad] -> rotation matrix (as :func:`rock_geometry.pose.so3_exp`)."""
    wv = np.ascontiguousarray(w, dtype=np.float64).reshape(-1)
    if wv.shape != (3,):
        raise ConversionError(f"so3_exp expects a 3-vector, got shape {np.shape(w)}")
    out: F64 = _so3_exp(_finite3(wv, "so3_exp(w)"))
    return out


def so3_log(R: F64) -> F64:
    """Rotation matrix (3x3 or the block of a 4x4) -> rotation vector [rad], |w| <= pi (as
    :func:`rock_geometry.pose.so3_log`)."""
    M = np.asarray(R, dtype=np.float64)
    if M.shape == (4, 4):
        M = M[:3, :3]
    if M.shape != (3, 3):
        raise ConversionError(f"so3_log expects a 3x3 rotation, got shape {M.shape}")
    out: F64 = _so3_log(np.ascontiguousarray(_finite3(M, "rotation matrix")))
    return out


def gyro_rotation(steps: F64) -> F64:
    """exp(s_0) · exp(s_1) · … for rotation steps (M,3) [rad] (identity for M = 0)."""
    S = np.ascontiguousarray(steps, dtype=np.float64).reshape(-1, 3)
    out: F64 = _gyro_rotation(_finite3(S, "gyro steps"))
    return out


def propagate(
    R: F64,
    p: F64,
    v: F64,
    ba: F64,
    bg: F64,
    P: F64,
    omega_s: F64,
    dts: F64,
    gyro: F64,
    accel: F64,
    g: F64,
    *,
    use_acc: bool,
    tau_acc: float,
    tau: float,
    noise: tuple[float, float, float, float, float],
) -> None:
    """The EKF propagation through IMU steps, in place on ``R, p, v, P, omega_s`` (C-contiguous float64).

    ``dts`` (M,) [s], ``gyro`` (M,3) raw rates [rad/s], ``accel`` (M,3) [m/s²] (``bg`` / ``ba`` are
    subtracted here); ``noise`` = (gyro noise, gyro bias walk, accel noise, accel bias walk, velocity walk)
    densities.  See :meth:`rock_tracking.vio.filter.PoseFilter.propagate`."""
    d = np.ascontiguousarray(dts, dtype=np.float64).reshape(-1)
    G = np.ascontiguousarray(gyro, dtype=np.float64).reshape(-1, 3)
    A = np.ascontiguousarray(accel, dtype=np.float64).reshape(-1, 3)
    if len(G) != len(d) or len(A) != len(d):
        raise ValueError(f"propagate: {len(d)} steps but {len(G)} gyro and {len(A)} accel samples")
    _finite3(G, "gyro samples")
    _finite3(A, "accel samples")
    ng, nbg, na, nba, qv = (float(x) for x in noise)
    _propagate(R, p, v, ba, bg, P, omega_s, d, G, A, g, bool(use_acc), float(tau_acc), float(tau), ng, nbg, na, nba, qv)
