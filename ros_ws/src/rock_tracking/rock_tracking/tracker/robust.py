"""Robust pose from matched sites: point-to-projected-line residuals, se(3) Jacobians, IRLS Tukey.

Residual of site i (paper eq. 1, ViSP's point-to-line feature): the signed distance [px]
of its matched image point ``x_i`` to the projected model line through ``a = pi(P_i)``
and ``b = pi(Q_i)`` (``P_i``, ``Q_i`` two points on the 3-D edge, ``pi`` the distorted
projection):  ``r_i = n_hat . (x_i - a)``, ``n_hat = perp(b - a) / |b - a|``.

Pose parametrisation (paper eq. 2): the tracker estimates ``T_camera_slope`` (ViSP's
cMo) and updates it **left-multiplicatively in the camera frame**:
``T_camera_slope <- se3_exp(xi) @ T_camera_slope``, ``xi = (v [m], w [rad])``, so
``d P_c / d xi = [I, -hat(P_c)]``.  Minimisation is Gauss–Newton with a small
Levenberg–Marquardt damping and iteratively re-weighted Tukey weights
(``C = 4.6851 sigma``, ``sigma = 1.4826 MAD``, as ViSP's vpRobust).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from rock_geometry.camera import PinholeCamera

F64 = NDArray[np.float64]

TUKEY_C = 4.6851
MAD_TO_SIGMA = 1.4826
#: the IRLS extrapolates a step that is this fraction or less of the previous one along it (at most 10x)
AITKEN_RHO_MAX = 0.9


def se3_exp_fast(xi: F64) -> F64:
    """``rock_geometry.pose.se3_exp`` without input validation (inner loop; tested against it)."""
    v, w = xi[:3], xi[3:]
    th2 = float(w @ w)
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    K2 = K @ K
    if th2 < 1e-10:
        a, b, c = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0, 1.0 / 6.0 - th2 / 120.0
    else:
        th = np.sqrt(th2)
        a, b, c = np.sin(th) / th, (1.0 - np.cos(th)) / th2, (th - np.sin(th)) / (th2 * th)
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + a * K + b * K2
    T[:3, 3] = (np.eye(3) + b * K + c * K2) @ v
    return T


def tukey_weights(r: F64, sigma_min: float = 0.0) -> tuple[F64, float]:
    """Tukey biweight of residuals ``r`` with the scale from the median absolute deviation.

    ``sigma = max(1.4826 * median(|r - median(r)|), sigma_min)``, ``C = 4.6851 sigma``,
    ``w = (1 - (r / C)^2)^2`` for ``|r| < C`` and 0 beyond.  Returns (w, sigma).
    """
    if r.size == 0:
        return np.zeros(0), float(sigma_min)
    med = np.median(r)
    sigma = max(MAD_TO_SIGMA * float(np.median(np.abs(r - med))), float(sigma_min))
    if sigma <= 0:
        return np.ones_like(r), 0.0
    u = r / (TUKEY_C * sigma)
    w = np.where(np.abs(u) < 1.0, (1.0 - u * u) ** 2, 0.0)
    return w, sigma


def line_residuals(
    camera: PinholeCamera, T_camera_slope: F64, P: F64, Q: F64, x: F64, jacobian: bool = True
) -> tuple[F64, F64 | None]:
    """Signed point-to-projected-line distances ``r`` (N,) [px] and ``J = dr/dxi`` (N, 6).

    ``P``, ``Q`` (N, 3): two points per site on the 3-D edge (slope frame [m]); ``x``
    (N, 2): matched image points [px].  ``xi`` is the left increment of
    ``T_camera_slope`` (see the module docstring).
    """
    R, t = T_camera_slope[:3, :3], T_camera_slope[:3, 3]
    n = P.shape[0]
    Pc = P @ R.T + t
    Qc = Q @ R.T + t
    if jacobian:
        uv, Jp = camera.project_with_jacobian(np.concatenate([Pc, Qc]))
        Ja, Jb = Jp[:n], Jp[n:]
    else:
        uv = camera.project(np.concatenate([Pc, Qc]))
    a, b = uv[:n], uv[n:]
    e = b - a
    L = np.maximum(np.linalg.norm(e, axis=1), 1e-9)
    q = x - a
    r = (e[:, 0] * q[:, 1] - e[:, 1] * q[:, 0]) / L
    if not jacobian:
        return r, None
    nh = np.stack([-e[:, 1], e[:, 0]], axis=1) / L[:, None]
    ge = np.stack([q[:, 1], -q[:, 0]], axis=1) / L[:, None] - (r / L**2)[:, None] * e
    dra = -nh - ge
    drb = ge
    ga = np.einsum("ni,nij->nj", dra, Ja)  # dr / dPc   (N, 3)
    gb = np.einsum("ni,nij->nj", drb, Jb)  # dr / dQc
    J = np.empty((n, 6))
    J[:, :3] = ga + gb
    J[:, 3:] = np.cross(Pc, ga) + np.cross(Qc, gb)
    return r, J


@numba.njit(cache=True, fastmath=False, nogil=True)
def _line_residuals_nb(R, t, P, Q, x, cam):  # type: ignore[no-untyped-def]  # pragma: no cover - compiled
    """Fused kernel of :func:`line_residuals` (same maths, one loop over sites).

    ``cam`` = (fx, skew, cx, fy, cy, k1, k2, p1, p2, k3).
    """
    n = P.shape[0]
    r = np.empty(n)
    J = np.empty((n, 6))
    _line_residuals_into(R, t, P, Q, x, cam, r, J)
    return r, J


@numba.njit(cache=True, fastmath=False, nogil=True, inline="always")
def _proj_jac(R, t, src, i, cam):  # type: ignore[no-untyped-def]  # pragma: no cover - compiled
    """Camera point (X, Y, Z) of ``src[i]``, its pixel (u, v) and d(u, v)/d(X, Y, Z) row-major (6 values)."""
    fx, sk, cx, fy, cy = cam[0], cam[1], cam[2], cam[3], cam[4]
    k1, k2, p1, p2, k3 = cam[5], cam[6], cam[7], cam[8], cam[9]
    X = R[0, 0] * src[i, 0] + R[0, 1] * src[i, 1] + R[0, 2] * src[i, 2] + t[0]
    Y = R[1, 0] * src[i, 0] + R[1, 1] * src[i, 1] + R[1, 2] * src[i, 2] + t[1]
    Z = R[2, 0] * src[i, 0] + R[2, 1] * src[i, 1] + R[2, 2] * src[i, 2] + t[2]
    iz = 1.0 / Z
    xn, yn = X * iz, Y * iz
    x2, y2, xy = xn * xn, yn * yn, xn * yn
    r2 = x2 + y2
    rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = xn * rad + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x2)
    yd = yn * rad + p1 * (r2 + 2.0 * y2) + 2.0 * p2 * xy
    u = fx * xd + sk * yd + cx
    v = fy * yd + cy
    dr = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    d00 = rad + 2.0 * x2 * dr + 2.0 * p1 * yn + 6.0 * p2 * xn
    d01 = 2.0 * xy * dr + 2.0 * p1 * xn + 2.0 * p2 * yn
    d11 = rad + 2.0 * y2 * dr + 6.0 * p1 * yn + 2.0 * p2 * xn
    d10 = d01
    # A = [[fx, sk], [0, fy]] @ Jd, times d(xn, yn)/d(X, Y, Z) = [[iz, 0, -xn iz], [0, iz, -yn iz]]
    a00 = fx * d00 + sk * d10
    a01 = fx * d01 + sk * d11
    a10 = fy * d10
    a11 = fy * d11
    return (
        X,
        Y,
        Z,
        u,
        v,
        a00 * iz,
        a01 * iz,
        -(a00 * xn + a01 * yn) * iz,
        a10 * iz,
        a11 * iz,
        -(a10 * xn + a11 * yn) * iz,
    )


@numba.njit(cache=True, fastmath=False, nogil=True)
def _line_residuals_into(R, t, P, Q, x, cam, r, J):  # type: ignore[no-untyped-def]  # pragma: no cover - compiled
    """:func:`_line_residuals_nb` into preallocated ``r`` (N,) and ``J`` (N, 6), all in registers per site."""
    for i in range(P.shape[0]):
        X0, Y0, Z0, u0, v0, a00, a01, a02, a10, a11, a12 = _proj_jac(R, t, P, i, cam)
        X1, Y1, Z1, u1, v1, b00, b01, b02, b10, b11, b12 = _proj_jac(R, t, Q, i, cam)
        ex, ey = u1 - u0, v1 - v0
        L = max(np.sqrt(ex * ex + ey * ey), 1e-9)
        qx, qy = x[i, 0] - u0, x[i, 1] - v0
        ri = (ex * qy - ey * qx) / L
        r[i] = ri
        gex = qy / L - ri * ex / (L * L)
        gey = -qx / L - ri * ey / (L * L)
        dax, day = ey / L - gex, -ex / L - gey  # -n_hat - g_e
        ga0 = dax * a00 + day * a10
        ga1 = dax * a01 + day * a11
        ga2 = dax * a02 + day * a12
        gb0 = gex * b00 + gey * b10
        gb1 = gex * b01 + gey * b11
        gb2 = gex * b02 + gey * b12
        J[i, 0] = ga0 + gb0
        J[i, 1] = ga1 + gb1
        J[i, 2] = ga2 + gb2
        J[i, 3] = Y0 * ga2 - Z0 * ga1 + Y1 * gb2 - Z1 * gb1
        J[i, 4] = Z0 * ga0 - X0 * ga2 + Z1 * gb0 - X1 * gb2
        J[i, 5] = X0 * ga1 - Y0 * ga0 + X1 * gb1 - Y1 * gb0


@numba.njit(cache=True, nogil=True)
def _tukey_nb(r, sigma_min):  # type: ignore[no-untyped-def]  # pragma: no cover - compiled
    n = r.shape[0]
    med = np.median(r)
    dev = np.empty(n)
    for i in range(n):
        dev[i] = abs(r[i] - med)
    sigma = max(MAD_TO_SIGMA * np.median(dev), sigma_min)
    w = np.zeros(n)
    if sigma <= 0:
        w[:] = 1.0
        return w, 0.0
    c = TUKEY_C * sigma
    for i in range(n):
        u = r[i] / c
        if abs(u) < 1.0:
            w[i] = (1.0 - u * u) ** 2
    return w, sigma


@numba.njit(cache=True, nogil=True)
def _exp_nb(xi):  # type: ignore[no-untyped-def]  # pragma: no cover - compiled
    """se(3) exponential (4, 4) of ``xi = (v, w)``, as :func:`se3_exp_fast`, with explicit 3x3 algebra."""
    v0, v1, v2, w0, w1, w2 = xi[0], xi[1], xi[2], xi[3], xi[4], xi[5]
    th2 = w0 * w0 + w1 * w1 + w2 * w2
    if th2 < 1e-10:
        a, b, c = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0, 1.0 / 6.0 - th2 / 120.0
    else:
        th = np.sqrt(th2)
        a, b, c = np.sin(th) / th, (1.0 - np.cos(th)) / th2, (th - np.sin(th)) / (th2 * th)
    K = np.empty((3, 3))
    K[0, 0], K[0, 1], K[0, 2] = 0.0, -w2, w1
    K[1, 0], K[1, 1], K[1, 2] = w2, 0.0, -w0
    K[2, 0], K[2, 1], K[2, 2] = -w1, w0, 0.0
    v = (v0, v1, v2)
    T = np.zeros((4, 4))
    T[3, 3] = 1.0
    for i in range(3):
        for j in range(3):
            k2 = K[i, 0] * K[0, j] + K[i, 1] * K[1, j] + K[i, 2] * K[2, j]
            eye = 1.0 if i == j else 0.0
            T[i, j] = eye + a * K[i, j] + b * k2
            T[i, 3] += (eye + b * K[i, j] + c * k2) * v[j]
    return T


@numba.njit(cache=True, nogil=True)
def _chol_solve6(A, g, xi):  # type: ignore[no-untyped-def]  # pragma: no cover - compiled
    """``xi = -A^-1 g`` for a symmetric positive definite 6x6 ``A`` (Cholesky); False if A is not SPD."""
    L = np.zeros((6, 6))
    for j in range(6):
        d = A[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 1e-300:
            return False
        L[j, j] = np.sqrt(d)
        for i in range(j + 1, 6):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    y = np.empty(6)
    for i in range(6):
        s = -g[i]
        for k in range(i):
            s -= L[i, k] * y[k]
        y[i] = s / L[i, i]
    for i in range(5, -1, -1):
        s = y[i]
        for k in range(i + 1, 6):
            s -= L[k, i] * xi[k]
        xi[i] = s / L[i, i]
    return True


@numba.njit(cache=True, nogil=True)
def _irls_nb(  # type: ignore[no-untyped-def]  # pragma: no cover - compiled
    T0, P, Q, x, prior_w, cam, max_iterations, sigma_min, lm_lambda, stop_px, max_step, rho_max, xk=None, nk=None
):
    """The Gauss–Newton / IRLS loop of :func:`fit_pose`, compiled. Returns (T, iterations, ok).

    Residuals, Jacobian and normal equations live in arrays allocated once per call; the damped 6x6
    system is solved by Cholesky (it is symmetric positive definite whenever it is solvable).  The loop
    stops when the Gauss-Newton step moves no site by ``stop_px``; a step that keeps the previous one's
    direction at a ratio ``0 < rho < rho_max`` is extrapolated to ``xi / (1 - rho)`` (the Tukey reweighting
    makes the iteration converge linearly, about 0.55 per iteration on the tracker bench; this takes about a
    quarter fewer iterations to the same stop and lands closer to the fixed point).  ``rho_max = 0``: off.
    ``prior_w`` (N,): per-site weights multiplying the Tukey weights (the Tukey scale is not weighted).
    ``xk`` (N, K, 2), ``nk`` (N,): several image points per site (hypotheses): at each iteration every site
    takes, into ``x``, its point nearest the model line at the current pose (re-association, as ICP; the first
    iteration keeps ``x`` as given), and the loop does not stop on an iteration whose association changed.
    """
    n = P.shape[0]
    T = T0.copy()
    r = np.empty(n)
    J = np.empty((n, 6))
    H = np.empty((6, 6))
    A = np.empty((6, 6))
    g = np.empty(6)
    xi = np.empty(6)
    prev = np.zeros(6)
    T_new = np.empty((4, 4))
    it = 0
    ok = True
    for it in range(1, max_iterations + 1):
        changed = False
        if xk is not None and it > 1:  # the first iteration takes the points as given (the search's choice)
            changed = _associate_nb(T[:3, :3], T[:3, 3], P, Q, x, xk, nk, cam)
        _line_residuals_into(T[:3, :3], T[:3, 3], P, Q, x, cam, r, J)
        w, _sigma = _tukey_nb(r, sigma_min)
        nnz = 0
        H[:, :] = 0.0
        g[:] = 0.0
        for i in range(n):
            wi = w[i] * prior_w[i]
            if wi > 0:
                nnz += 1
                ri = r[i]
                for p in range(6):
                    jp = J[i, p] * wi
                    g[p] += jp * ri
                    for q in range(p, 6):
                        H[p, q] += jp * J[i, q]
        if nnz < 6:
            ok = False
            break
        for p in range(6):
            for q in range(p):
                H[p, q] = H[q, p]
        A[:, :] = H
        for k in range(6):
            A[k, k] += lm_lambda * H[k, k]
        if not _chol_solve6(A, g, xi):
            ok = False
            break
        finite = True
        for k in range(6):
            finite &= np.isfinite(xi[k])
        if not finite:
            ok = False
            break
        moved = 0.0  # first-order site motion [px] of the Gauss-Newton step
        for i in range(n):
            d = 0.0
            for k in range(6):
                d += J[i, k] * xi[k]
            moved = max(moved, abs(d))
        if it > 1:
            # the reweighting converges linearly: steps shrink by a ratio rho along the previous one; jump to
            # the limit of that geometric series (Aitken), xi / (1 - rho), for 0 < rho < rho_max
            dot = 0.0
            pp = 0.0
            for k in range(6):
                dot += xi[k] * prev[k]
                pp += prev[k] * prev[k]
            rho = dot / pp if pp > 0.0 else 0.0
            if 0.0 < rho < rho_max:
                for k in range(6):
                    xi[k] /= 1.0 - rho
        nrm = 0.0
        for k in range(6):
            prev[k] = xi[k]
            nrm += xi[k] * xi[k]
        nrm = np.sqrt(nrm)
        if nrm > max_step:
            for k in range(6):
                xi[k] *= max_step / nrm
        E = _exp_nb(xi)
        for i in range(4):
            for j in range(4):
                T_new[i, j] = E[i, 0] * T[0, j] + E[i, 1] * T[1, j] + E[i, 2] * T[2, j] + E[i, 3] * T[3, j]
        T[:, :] = T_new
        if moved < stop_px and not changed:
            break
    return T, it, ok


@numba.njit(cache=True, fastmath=False, nogil=True)
def _associate_nb(R, t, P, Q, x, xk, nk, cam):  # type: ignore[no-untyped-def]  # pragma: no cover - compiled
    """Per site, the point of ``xk[i, :nk[i]]`` nearest the projected model line P[i]-Q[i] into ``x[i]``;
    returns whether any site changed its point."""
    changed = False
    for i in range(P.shape[0]):
        if nk[i] <= 1:
            continue
        _, _, _, u0, v0, _, _, _, _, _, _ = _proj_jac(R, t, P, i, cam)
        _, _, _, u1, v1, _, _, _, _, _, _ = _proj_jac(R, t, Q, i, cam)
        ex, ey = u1 - u0, v1 - v0
        L = max(np.sqrt(ex * ex + ey * ey), 1e-9)
        best, bd = 0, np.inf
        for k in range(nk[i]):
            d = abs(ex * (xk[i, k, 1] - v0) - ey * (xk[i, k, 0] - u0)) / L
            if d < bd:
                best, bd = k, d
        if x[i, 0] != xk[i, best, 0] or x[i, 1] != xk[i, best, 1]:
            x[i, 0], x[i, 1] = xk[i, best, 0], xk[i, best, 1]
            changed = True
    return changed


def camera_vector(camera: PinholeCamera) -> F64:
    """(fx, skew, cx, fy, cy, k1, k2, p1, p2, k3) for the compiled kernel."""
    K, D = camera.K, camera.D
    return np.array([K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2], D[0], D[1], D[2], D[3], D[4]], dtype=np.float64)


def line_residuals_fast(camera: PinholeCamera | F64, T_camera_slope: F64, P: F64, Q: F64, x: F64) -> tuple[F64, F64]:
    """Compiled (numba) :func:`line_residuals` with the Jacobian; ``camera`` may be a :func:`camera_vector`.

    Sites must be in front of the camera (the tracker only keeps such sites).
    """
    cv = camera if isinstance(camera, np.ndarray) else camera_vector(camera)
    T = np.ascontiguousarray(T_camera_slope, dtype=np.float64)
    r, J = _line_residuals_nb(
        np.ascontiguousarray(T[:3, :3]),
        np.ascontiguousarray(T[:3, 3]),
        np.ascontiguousarray(P, dtype=np.float64),
        np.ascontiguousarray(Q, dtype=np.float64),
        np.ascontiguousarray(x, dtype=np.float64),
        cv,
    )
    return np.asarray(r, dtype=np.float64), np.asarray(J, dtype=np.float64)


@dataclass
class FitResult:
    """Result of :func:`fit_pose`: refined ``T_camera_slope``, final residuals [px] and
    Tukey weights per site, ``sigma`` [px], iterations, the (6, 6) covariance of ``xi``
    [m, rad] (camera frame, left increment) and whether the normal equations were solvable."""

    T_camera_slope: F64
    residuals: F64
    weights: F64
    sigma: float
    iterations: int
    covariance: F64
    ok: bool


def fit_pose(
    camera: PinholeCamera,
    T_camera_slope: F64,
    P: F64,
    Q: F64,
    x: F64,
    max_iterations: int = 30,
    sigma_min_px: float = 0.3,
    lm_lambda: float = 1e-3,
    stop_px: float = 0.01,
    max_step: float = 0.5,
    aitken_rho_max: float = AITKEN_RHO_MAX,
) -> FitResult:
    """IRLS Gauss–Newton / LM over se(3) minimising Tukey-weighted point-to-line distances.

    ``max_step`` bounds |xi| per iteration (metres/radians, a trust region).  Stops when
    the Gauss–Newton increment moves no site by more than ``stop_px`` [px] (first order, ``|J xi|``);
    steps along the previous one are extrapolated (Aitken, see :func:`_irls_nb`; ``aitken_rho_max=0``: off).
    The loop runs compiled (numba); the tests check it against a plain-Python IRLS.
    """
    T = np.array(T_camera_slope, dtype=np.float64)
    n = P.shape[0]
    cv = camera_vector(camera)
    P = np.ascontiguousarray(P, dtype=np.float64)
    Q = np.ascontiguousarray(Q, dtype=np.float64)
    x = np.ascontiguousarray(x, dtype=np.float64)
    if n < 6:
        return FitResult(T, np.zeros(n), np.zeros(n), float("nan"), 0, np.full((6, 6), np.nan), False)
    T, it, ok = _irls_nb(
        T,
        P,
        Q,
        x,
        np.ones(n),
        cv,
        int(max_iterations),
        float(sigma_min_px),
        float(lm_lambda),
        float(stop_px),
        float(max_step),
        float(aitken_rho_max),
    )
    r, J = line_residuals_fast(cv, T, P, Q, x)
    w, sigma = tukey_weights(r, sigma_min_px)
    Jw = J * w[:, None]
    H = J.T @ Jw
    sw = float(w.sum())
    dof = max(sw - 6.0, 1.0)
    s2 = float((w * r * r).sum()) / dof
    try:
        cov = s2 * np.linalg.inv(H)
    except np.linalg.LinAlgError:
        cov = np.full((6, 6), np.nan)
        ok = False
    return FitResult(T, r, w, sigma, it, np.asarray(cov, dtype=np.float64), ok)
