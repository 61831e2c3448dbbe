"""The compiled (numba) kernels of :mod:`rock_geometry.camera`: projection, its Jacobian and the undistortion.

A module of their own so that importing the camera model loads no numba: :class:`~rock_geometry.camera.PinholeCamera`
runs these only for large point sets (:data:`~rock_geometry.camera.COMPILED_MIN_POINTS`), where they pay for
numba's dispatch, and imports this module then.  A process that never projects that many points (the VIO)
never loads numba and LLVM (~150 MB of RSS a process, issue 28 §2).  The numpy twins in ``camera.py`` do the
same arithmetic element for element (``test_camera_backends.py``).
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["project_jac_kernel", "project_kernel", "undistort_kernel"]


@numba.njit(cache=True, nogil=True)
def project_kernel(P, R, t, K, D, min_depth, out):  # type: ignore[no-untyped-def]  # pragma: no cover - numba
    """out[i] = pixel of R @ P[i] + t (NaN if its Z <= min_depth); plumb_bob distortion."""
    k1, k2, p1, p2, k3 = D[0], D[1], D[2], D[3], D[4]
    for i in range(P.shape[0]):
        px, py, pz = float(P[i, 0]), float(P[i, 1]), float(P[i, 2])
        X = R[0, 0] * px + R[0, 1] * py + R[0, 2] * pz + t[0]
        Y = R[1, 0] * px + R[1, 1] * py + R[1, 2] * pz + t[1]
        Z = R[2, 0] * px + R[2, 1] * py + R[2, 2] * pz + t[2]
        if not min_depth < Z:
            out[i, 0] = np.nan
            out[i, 1] = np.nan
            continue
        x = X / Z
        y = Y / Z
        x2, y2, xy = x * x, y * y, x * y
        r2 = x2 + y2
        rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * rad + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x2)
        yd = y * rad + p1 * (r2 + 2.0 * y2) + 2.0 * p2 * xy
        out[i, 0] = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
        out[i, 1] = K[1, 1] * yd + K[1, 2]


@numba.njit(cache=True, nogil=True)
def project_jac_kernel(P, K, D, min_depth, uv, J):  # type: ignore[no-untyped-def]  # pragma: no cover - numba
    """uv[i] = pixel of P[i]; J[i] = d(u, v) / d(X, Y, Z) (2x3), NaN if Z <= min_depth."""
    k1, k2, p1, p2, k3 = D[0], D[1], D[2], D[3], D[4]
    fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    for i in range(P.shape[0]):
        X, Y, Z = float(P[i, 0]), float(P[i, 1]), float(P[i, 2])
        if not min_depth < Z:
            uv[i, :] = np.nan
            J[i, :, :] = np.nan
            continue
        iz = 1.0 / Z
        x = X * iz
        y = Y * iz
        x2, y2, xy = x * x, y * y, x * y
        r2 = x2 + y2
        rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * rad + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x2)
        yd = y * rad + p1 * (r2 + 2.0 * y2) + 2.0 * p2 * xy
        uv[i, 0] = fx * xd + s * yd + cx
        uv[i, 1] = fy * yd + cy
        dr = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d rad / d r2
        a00 = rad + 2.0 * x2 * dr + 2.0 * p1 * y + 6.0 * p2 * x  # d xd / dx
        a01 = 2.0 * xy * dr + 2.0 * p1 * x + 2.0 * p2 * y  # d xd / dy = d yd / dx
        a11 = rad + 2.0 * y2 * dr + 6.0 * p1 * y + 2.0 * p2 * x  # d yd / dy
        # d(u, v)/d(x, y) = [[fx, s], [0, fy]] @ [[a00, a01], [a01, a11]]
        b00 = fx * a00 + s * a01
        b01 = fx * a01 + s * a11
        b10 = fy * a01
        b11 = fy * a11
        # d(x, y)/d(X, Y, Z) = [[iz, 0, -x iz], [0, iz, -y iz]]
        J[i, 0, 0] = b00 * iz
        J[i, 0, 1] = b01 * iz
        J[i, 0, 2] = -(b00 * x + b01 * y) * iz
        J[i, 1, 0] = b10 * iz
        J[i, 1, 1] = b11 * iz
        J[i, 1, 2] = -(b10 * x + b11 * y) * iz


@numba.njit(cache=True, nogil=True)
def undistort_kernel(Q, D, iterations, tol, out):  # type: ignore[no-untyped-def]  # pragma: no cover - numba
    """Per point Gauss-Newton on distort(x, y) = Q[i] from (x, y) = Q[i]; NaN where it does not converge."""
    k1, k2, p1, p2, k3 = D[0], D[1], D[2], D[3], D[4]
    for i in range(Q.shape[0]):
        qx, qy = Q[i, 0], Q[i, 1]
        x, y = qx, qy
        rx = ry = np.inf
        for _ in range(iterations):
            x2, y2, xy = x * x, y * y, x * y
            r2 = x2 + y2
            rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            rx = x * rad + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x2) - qx
            ry = y * rad + p1 * (r2 + 2.0 * y2) + 2.0 * p2 * xy - qy
            dr = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
            a00 = rad + 2.0 * x2 * dr + 2.0 * p1 * y + 6.0 * p2 * x
            a01 = 2.0 * xy * dr + 2.0 * p1 * x + 2.0 * p2 * y
            a11 = rad + 2.0 * y2 * dr + 6.0 * p1 * y + 2.0 * p2 * x
            det = a00 * a11 - a01 * a01
            if det == 0.0 or not np.isfinite(det):
                break
            dx = (a11 * rx - a01 * ry) / det
            dy = (-a01 * rx + a00 * ry) / det
            x -= dx
            y -= dy
            if abs(dx) <= tol and abs(dy) <= tol:
                break
        # final residual check: a point outside the invertible field does not converge
        x2, y2, xy = x * x, y * y, x * y
        r2 = x2 + y2
        rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        rx = x * rad + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x2) - qx
        ry = y * rad + p1 * (r2 + 2.0 * y2) + 2.0 * p2 * xy - qy
        if abs(rx) < 1e-9 and abs(ry) < 1e-9:
            out[i, 0] = x
            out[i, 1] = y
        else:
            out[i, 0] = np.nan
            out[i, 1] = np.nan
