"""The VIO's small-rotation maths, gyro integration, EKF propagation and pose checks, without numba.

The VIO works on 3x3 rotations and a 15- (22-) state covariance, where numpy's per-call overhead (about a µs
a call) dominates the arithmetic.  So the 3x3 maths runs on Python floats (:func:`so3_exp`: Rodrigues with
the Taylor branch below 1e-6 rad; :func:`so3_log`: through Shepperd's quaternion, ``w >= 0``), the same
arithmetic as :mod:`rock_geometry.pose` and, operation for operation, as the numba kernels this module held
before (issue 28 §2: the VIO process no longer loads numba and LLVM, ~150 MB of RSS); the propagation builds
the error-state transitions of a frame's IMU batch at once and runs only ``P ← F P Fᵀ + Q`` per step.  They
agree with the numpy maths they replace to rounding (``test_vio_kernels.py``).  The wrappers check their input
like :mod:`rock_geometry.pose` (a non-finite rotation raises :class:`~rock_geometry.errors.ConversionError`: a
NaN must not enter the filter silently).
"""

from __future__ import annotations

import math
from types import ModuleType

import numpy as np
from numpy.typing import NDArray

from rock_geometry.errors import ConversionError
from rock_geometry.native import load

__all__ = [
    "floored_covariance",
    "gyro_rotation",
    "is_rigid_pose",
    "native",
    "propagate",
    "so3_exp",
    "so3_log",
]

F64 = NDArray[np.float64]
Mat3 = list[list[float]]

_NATIVE: ModuleType | None = None


def _native() -> ModuleType:
    """The VIO's C kernels (``rock_tracking.vio._native``: :func:`propagate`, the gyro integration of
    :meth:`rock_tracking.vio.imu.ImuBuffer.integrate`), loaded once."""
    global _NATIVE
    if _NATIVE is None:
        _NATIVE = load("rock_tracking.vio._native")
    return _NATIVE


def _exp3(wx: float, wy: float, wz: float) -> Mat3:
    """exp(hat(w)) as nested lists: I + a K + b K², K = hat(w), K² = w wᵀ − |w|² I."""
    th2 = wx * wx + wy * wy + wz * wz
    th = math.sqrt(th2)
    if th < 1e-6:
        a = 1.0 - th2 / 6.0
        b = 0.5 - th2 / 24.0
    else:
        a = math.sin(th) / th
        b = (1.0 - math.cos(th)) / th2
    return [
        [1.0 + b * (wx * wx - th2), -a * wz + b * wx * wy, a * wy + b * wx * wz],
        [a * wz + b * wx * wy, 1.0 + b * (wy * wy - th2), -a * wx + b * wy * wz],
        [-a * wy + b * wx * wz, a * wx + b * wy * wz, 1.0 + b * (wz * wz - th2)],
    ]


def _mul3(A: Mat3, B: Mat3) -> Mat3:
    """A @ B for 3x3 nested lists (each entry summed left to right)."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = A
    (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = B
    return [
        [a00 * b00 + a01 * b10 + a02 * b20, a00 * b01 + a01 * b11 + a02 * b21, a00 * b02 + a01 * b12 + a02 * b22],
        [a10 * b00 + a11 * b10 + a12 * b20, a10 * b01 + a11 * b11 + a12 * b21, a10 * b02 + a11 * b12 + a12 * b22],
        [a20 * b00 + a21 * b10 + a22 * b20, a20 * b01 + a21 * b11 + a22 * b21, a20 * b02 + a21 * b12 + a22 * b22],
    ]


def _log3(M: Mat3) -> tuple[float, float, float]:
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = M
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
    if k == 0:
        x, y, z, qw = (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s
    elif k == 1:
        x, y, z, qw = 0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s
    elif k == 2:
        x, y, z, qw = (m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s
    else:
        x, y, z, qw = (m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s
    n = math.sqrt(x * x + y * y + z * z + qw * qw)
    x, y, z, qw = x / n, y / n, z / n, qw / n
    if qw < 0:
        x, y, z, qw = -x, -y, -z, -qw
    sv = math.sqrt(x * x + y * y + z * z)
    f = 2.0 if sv < 1e-12 else 2.0 * math.atan2(sv, qw) / sv
    return x * f, y * f, z * f


#: :func:`is_rigid_pose`'s tolerance on RᵀR − I (the arbiter's)
RIGID_POSE_TOL = 1e-4


def is_rigid_pose(T: object, cov: object = None, tol: float = RIGID_POSE_TOL) -> bool:
    """True for a finite rigid 4x4 (max |RᵀR − I| <= ``tol``, det R >= 0, bottom row 0 0 0 1) and, when given,
    a finite 6x6 covariance with a non-negative diagonal; anything else (None, another shape) is False."""
    if T is None:
        return False
    A = np.asarray(T, dtype=np.float64)
    if A.shape != (4, 4) or not np.isfinite(A).all():
        return False
    (a00, a01, a02, _), (a10, a11, a12, _), (a20, a21, a22, _), bottom = A.tolist()
    cols = ((a00, a10, a20), (a01, a11, a21), (a02, a12, a22))
    for r in range(3):  # max |RᵀR − I| <= tol
        xr, yr, zr = cols[r]
        for c in range(3):
            xc, yc, zc = cols[c]
            if abs(xr * xc + yr * yc + zr * zc - (1.0 if r == c else 0.0)) > tol:
                return False
    det = a00 * (a11 * a22 - a12 * a21) - a01 * (a10 * a22 - a12 * a20) + a02 * (a10 * a21 - a11 * a20)
    if det < 0 or bottom != [0.0, 0.0, 0.0, 1.0]:
        return False
    if cov is not None:
        C = np.asarray(cov, dtype=np.float64)
        if C.shape != (6, 6) or not np.isfinite(C).all() or bool(np.any(np.diagonal(C) < 0)):
            return False
    return True


def floored_covariance(cov: object, floor: F64) -> F64:
    """A 6x6 covariance symmetrised (``(C + Cᵀ) / 2``) with its diagonal raised to ``floor`` (6,) [variances];
    ``diag(floor)`` alone when ``cov`` is None, not 6x6 or not finite."""
    fl = np.ascontiguousarray(floor, dtype=np.float64).reshape(6)
    C = None if cov is None else np.asarray(cov, dtype=np.float64)
    if C is None or C.shape != (6, 6) or not np.isfinite(C).all():
        return np.diag(fl)
    out: F64 = 0.5 * (C + C.T)
    i = np.arange(6)
    out[i, i] = np.maximum(out[i, i], fl)
    return out


def _finite3(a: F64, name: str) -> F64:
    if not math.isfinite(float(a.sum())):
        raise ConversionError(f"{name} contains NaN or inf: {np.array2string(a, precision=6)}")
    return a


def so3_exp(w: F64) -> F64:
    """Rotation vector [rad] -> rotation matrix (as :func:`rock_geometry.pose.so3_exp`)."""
    wv = np.asarray(w, dtype=np.float64).reshape(-1)
    if wv.shape != (3,):
        raise ConversionError(f"so3_exp expects a 3-vector, got shape {np.shape(w)}")
    wx, wy, wz = _finite3(wv, "so3_exp(w)").tolist()
    return np.array(_exp3(wx, wy, wz))


def so3_log(R: F64) -> F64:
    """Rotation matrix (3x3 or the block of a 4x4) -> rotation vector [rad], |w| <= pi (as
    :func:`rock_geometry.pose.so3_log`)."""
    M = np.asarray(R, dtype=np.float64)
    if M.shape == (4, 4):
        M = M[:3, :3]
    if M.shape != (3, 3):
        raise ConversionError(f"so3_log expects a 3x3 rotation, got shape {M.shape}")
    return np.array(_log3(_finite3(M, "rotation matrix").tolist()))


def native() -> ModuleType:
    """The VIO's C kernels (see :func:`_native`)."""
    return _native()


def gyro_rotation(steps: F64) -> F64:
    """exp(s_0) · exp(s_1) · … for rotation steps (M,3) [rad] (identity for M = 0)."""
    S = _finite3(np.asarray(steps, dtype=np.float64).reshape(-1, 3), "gyro steps")
    R: Mat3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    for wx, wy, wz in S.tolist():
        R = _mul3(R, _exp3(wx, wy, wz))
    return np.array(R)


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
    compiled: bool = True,
) -> None:
    """The EKF propagation through IMU steps, in place on ``R, p, v, P, omega_s`` (float64, C-contiguous).

    ``dts`` (M,) [s], ``gyro`` (M,3) raw rates [rad/s], ``accel`` (M,3) [m/s²] (``bg`` / ``ba`` are
    subtracted here; steps with ``dt <= 0`` are skipped); ``noise`` = (gyro noise, gyro bias walk, accel noise,
    accel bias walk, velocity walk) densities.  The error state is (rotation, position, velocity, accel bias,
    gyro bias, …): ``P`` is n x n with n >= 15.  See :meth:`rock_tracking.vio.filter.PoseFilter.propagate`.

    Runs the C kernel ``rock_tracking.vio._native`` (issue 28 §2): the mean with the same arithmetic, operation
    for operation, as the numpy code it replaced (the same bits), the covariance ``P ← F P Fᵀ + Q`` per step with
    ``F``'s zeros skipped (equal to the dense products to rounding).  ``compiled=False`` runs that numpy code (the
    reference of ``test_vio_kernels.py``): the rotations and the mean step by step on Python floats, the
    transitions ``F`` of every step built at once from them ((M, n, n)) and one ``F P Fᵀ + Q`` per step."""
    d = np.ascontiguousarray(dts, dtype=np.float64).reshape(-1)
    G = np.ascontiguousarray(gyro, dtype=np.float64).reshape(-1, 3)
    A = np.ascontiguousarray(accel, dtype=np.float64).reshape(-1, 3)
    if len(G) != len(d) or len(A) != len(d):
        raise ValueError(f"propagate: {len(d)} steps but {len(G)} gyro and {len(A)} accel samples")
    _finite3(G, "gyro samples")
    _finite3(A, "accel samples")
    if P.ndim != 2 or P.shape[0] != P.shape[1] or P.shape[0] < 15:
        raise ValueError(f"propagate: P must be n x n with n >= 15, got shape {P.shape}")
    if compiled:
        keep = d > 0
        if not keep.all():
            d, G, A = d[keep], G[keep], A[keep]
        ng, nbg, na, nba, qv = (float(x) for x in noise)
        _native().propagate(
            R,
            p,
            v,
            np.ascontiguousarray(ba, dtype=np.float64),
            np.ascontiguousarray(bg, dtype=np.float64),
            P,
            omega_s,
            d,
            G,
            A,
            np.ascontiguousarray(g, dtype=np.float64),
            bool(use_acc),
            float(tau_acc),
            float(tau),
            ng,
            nbg,
            na,
            nba,
            qv,
        )
        return
    ng, nbg, na, nba, qv = (float(x) for x in noise)
    n = P.shape[0]
    keep = d > 0
    if keep.any():
        if not keep.all():
            d, G, A = d[keep], G[keep], A[keep]
        m = len(d)
        dl = d.tolist()
        W = G - bg
        Rl: Mat3 = R.tolist()
        rots = []  # the rotation before each step
        acc = []  # the specific force in the slope frame, R (a − ba)
        for (wx, wy, wz), (fx, fy, fz), dt in zip(W.tolist(), (A - ba).tolist(), dl, strict=True):
            rots.append(Rl)
            (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = Rl
            acc.append((r00 * fx + r01 * fy + r02 * fz, r10 * fx + r11 * fy + r12 * fz, r20 * fx + r21 * fy + r22 * fz))
            Rl = _mul3(Rl, _exp3(wx * dt, wy * dt, wz * dt))
        Rm = np.array(rots)
        dc = d[:, None]
        i3 = np.arange(3)
        F = np.zeros((m, n, n))
        F[:, np.arange(n), np.arange(n)] = 1.0
        F[:, :3, 12:15] = Rm * -dc[:, :, None]
        F[:, i3 + 3, i3 + 6] = dc
        pl, vl, gl = p.tolist(), v.tolist(), g.tolist()
        if use_acc:
            ad = np.array(acc) * dc
            F[:, 6, 1], F[:, 6, 2] = ad[:, 2], -ad[:, 1]  # −hat(a_s) dt
            F[:, 7, 0], F[:, 7, 2] = -ad[:, 2], ad[:, 0]
            F[:, 8, 0], F[:, 8, 1] = ad[:, 1], -ad[:, 0]
            F[:, 6:9, 9:12] = Rm * -dc[:, :, None]
            kds = [math.exp(-dt / tau_acc) for dt in dl] if tau_acc > 0 else [1.0] * m
            if tau_acc > 0:
                F[:, 6:9, :] *= np.array(kds)[:, None, None]
            for (ax, ay, az), dt, kd in zip(acc, dl, kds, strict=True):
                for j, aj in enumerate((ax + gl[0], ay + gl[1], az + gl[2])):
                    pl[j] = pl[j] + vl[j] * dt + 0.5 * aj * dt * dt
                    vl[j] = vl[j] + aj * dt
                if tau_acc > 0:
                    vl = [x * kd for x in vl]
            q_v = na * na + qv * qv
        else:
            decays = [math.exp(-dt / tau) for dt in dl]
            F[:, i3 + 6, i3 + 6] = np.array(decays)[:, None]
            for dt, decay in zip(dl, decays, strict=True):
                for j in range(3):
                    pl[j] = pl[j] + vl[j] * dt
                    vl[j] = vl[j] * decay
            q_v = qv * qv
        Q = np.zeros((m, n))  # the process noise's diagonal per step
        Q[:, 0:3] = ng * ng * dc
        Q[:, 6:9] = q_v * dc
        Q[:, 12:15] = nbg * nbg * dc
        if use_acc:
            Q[:, 9:12] = nba * nba * dc
        FT = F.transpose(0, 2, 1)
        Pc = P
        di = np.arange(n)
        for i in range(m):
            Pc = F[i] @ Pc @ FT[i]
            Pc[di, di] += Q[i]
        wx, wy, wz = W[-1].tolist()
        R[:, :] = Rl
        p[:] = pl
        v[:] = vl
        omega_s[:] = [r0 * wx + r1 * wy + r2 * wz for r0, r1, r2 in Rl]
        P[:, :] = Pc
    iu = np.triu_indices(n, 1)
    sym = 0.5 * (P[iu] + P.T[iu])
    P[iu] = sym
    P[iu[1], iu[0]] = sym
