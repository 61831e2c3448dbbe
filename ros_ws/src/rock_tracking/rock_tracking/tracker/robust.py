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
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from rock_geometry import native
from rock_geometry.camera import PinholeCamera

if TYPE_CHECKING:  # its stub, _kernels.pyi
    from rock_tracking.tracker import _kernels as _k
else:
    _k = native.load("rock_tracking.tracker._kernels")  # the compiled kernels (C, _kernels.c)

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


def _line_residuals_nb(R: F64, t: F64, P: F64, Q: F64, x: F64, cam: F64) -> tuple[F64, F64]:
    """The compiled kernel of :func:`line_residuals` (same maths, one loop over sites): ``r`` (N,), ``J`` (N, 6).

    ``R`` (3, 3), ``t`` (3,), ``P``, ``Q`` (N, 3), ``x`` (N, 2): C-contiguous float64 (the kernel checks);
    ``cam`` = (fx, skew, cx, fy, cy, k1, k2, p1, p2, k3).
    """
    n = P.shape[0] if P.ndim == 2 else 0
    r = np.empty(n)
    J = np.empty((n, 6))
    _k.line_residuals(R, t, P, Q, x, cam, r, J)
    return r, J


def _irls_nb(
    T0: F64,
    P: F64,
    Q: F64,
    x: F64,
    prior_w: F64,
    cam: F64,
    max_iterations: int,
    sigma_min: float,
    lm_lambda: float,
    stop_px: float,
    max_step: float,
    rho_max: float,
    xk: F64 | None = None,
    nk: NDArray[np.int64] | None = None,
) -> tuple[F64, int, bool]:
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
    T = np.empty((4, 4))
    it, ok = _k.irls(
        T0, P, Q, x, prior_w, cam, max_iterations, sigma_min, lm_lambda, stop_px, max_step, rho_max, xk, nk, T
    )
    return T, it, ok


def camera_vector(camera: PinholeCamera) -> F64:
    """(fx, skew, cx, fy, cy, k1, k2, p1, p2, k3) for the compiled kernel."""
    K, D = camera.K, camera.D
    return np.array([K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2], D[0], D[1], D[2], D[3], D[4]], dtype=np.float64)


def line_residuals_fast(camera: PinholeCamera | F64, T_camera_slope: F64, P: F64, Q: F64, x: F64) -> tuple[F64, F64]:
    """Compiled (C) :func:`line_residuals` with the Jacobian; ``camera`` may be a :func:`camera_vector`.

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
    The loop runs compiled (C, :func:`_irls_nb`); the tests check it against a plain-Python IRLS.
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
