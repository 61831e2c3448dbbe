"""Camera pose from 2-D/3-D correspondences: prior-gated or RANSAC inliers + Levenberg–Marquardt refinement.

With a prior (the gyro-propagated pose) the inliers are chosen by their reprojection error at
the prior (gate ``4 × reprojection_px``) and refined with ``cv2.solvePnPRefineLM``; without one,
or when too few pass, ``cv2.solvePnPRansac`` (SQPnP) picks them.  (OpenCV 5's RANSAC with
``useExtrinsicGuess`` was seen returning a pose far from both the guess and the inliers, so its
pose is always re-checked by reprojection here.)

Inputs are undistorted normalised image coordinates (so the PnP runs with an ideal
camera ``K`` and no distortion) and landmarks in the ``slope`` frame; the result is
``T_slope_camera`` with a 6x6 covariance of (position [m], rotation [rad]) in the slope
frame (ROS PoseWithCovariance order) from the Gauss–Newton normal matrix of the inliers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from rock_geometry.pose import invert

__all__ = ["PnpResult", "solve_pnp"]

F64 = NDArray[np.float64]


@dataclass
class PnpResult:
    """``ok``; ``T_slope_camera`` (4,4); ``covariance`` (6,6) (position, rotation) in slope;
    ``inliers`` (N,) bool over the input; ``rms_px`` inlier reprojection RMS [px]."""

    ok: bool
    T_slope_camera: F64
    covariance: F64
    inliers: NDArray[np.bool_]
    rms_px: float


def _failed(n: int, T: F64) -> PnpResult:
    return PnpResult(False, T, np.full((6, 6), np.nan), np.zeros(n, bool), float("nan"))


def _to_slope_cov(rvec: F64, tvec: F64, cov_rt: F64) -> F64:
    """Propagate a (rvec, tvec) covariance of T_camera_slope to (position, rotation) of T_slope_camera.

    Analytic Jacobian (``cv2.Rodrigues`` gives dR/drvec): with ``T_camera_slope = (R, t)`` the camera
    position is ``p = −Rᵀ t`` and its rotation ``Rᵀ``, perturbed as a slope-frame (left) increment
    ``δ``: ``Rᵀ(r + dr) = exp(δ) Rᵀ(r)``, so ``[δ]× = dRᵀ R``."""
    R, dR = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))
    t = np.asarray(tvec, dtype=np.float64).reshape(3)
    J = np.zeros((6, 6))
    for k in range(3):
        dRk = dR[k].reshape(3, 3)  # dR / d rvec_k (row-major rows of the 3x9 Jacobian)
        J[:3, k] = -dRk.T @ t
        S = dRk.T @ R
        J[3:, k] = 0.5 * np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]])
    J[:3, 3:] = -R.T
    out: F64 = J @ cov_rt @ J.T
    return out


def solve_pnp(
    points_slope: F64,
    xy: F64,
    K: F64,
    T_prior: F64 | None = None,
    *,
    reprojection_px: float = 2.5,
    iterations: int = 60,
    pixel_sigma_px: float = 1.0,
    min_points: int = 12,
) -> PnpResult:
    """``T_slope_camera`` from landmarks ``points_slope`` (N,3) [m] seen at ``xy`` (N,2) (normalised).

    ``K``: the camera matrix used to express the RANSAC threshold ``reprojection_px`` [px];
    ``T_prior``: an initial ``T_slope_camera`` (gyro prediction) for the iterative solver.
    Fails (``ok=False``) with fewer than ``min_points`` inliers or non-finite input.
    """
    P = np.ascontiguousarray(points_slope, dtype=np.float64).reshape(-1, 3)
    Q = np.ascontiguousarray(xy, dtype=np.float64).reshape(-1, 2)
    n = len(P)
    T0 = np.eye(4) if T_prior is None else np.asarray(T_prior, dtype=np.float64)
    finite = np.all(np.isfinite(P), axis=1) & np.all(np.isfinite(Q), axis=1)
    if n < min_points or finite.sum() < min_points:
        return _failed(n, T0)
    px = Q @ K[:2, :2].T + K[:2, 2]
    Kf = np.asarray(K, dtype=np.float64)
    obj = P[finite]
    img = px[finite]
    use_guess = T_prior is not None and np.all(np.isfinite(T0))

    def errors(rv: Any, tv: Any) -> F64:
        proj, _ = cv2.projectPoints(obj, rv, tv, Kf, None)
        e = np.linalg.norm(proj.reshape(-1, 2) - img, axis=1)
        depth = obj @ cv2.Rodrigues(rv)[0][2] + float(np.ravel(tv)[2])
        return np.where(depth > 0.1, e, np.inf)

    rvec = tvec = None
    keep = np.zeros(len(obj), bool)
    if use_guess:
        # the gyro-propagated prior is usually good: select inliers at it with a loose gate, refine
        T_cs0 = invert(T0)
        rv0 = cv2.Rodrigues(T_cs0[:3, :3])[0].reshape(3, 1)
        tv0 = T_cs0[:3, 3].reshape(3, 1).copy()
        e0 = errors(rv0, tv0)
        loose = e0 < 4.0 * reprojection_px
        if loose.sum() >= min_points:
            rvec, tvec = cv2.solvePnPRefineLM(obj[loose], img[loose], Kf, None, rv0.copy(), tv0.copy())
            keep = errors(rvec, tvec) < reprojection_px
    if keep.sum() < min_points:
        # no usable prior: RANSAC (OpenCV's own pose is re-checked below, never trusted as is)
        try:
            ok, rv1, tv1, inl = cv2.solvePnPRansac(
                obj,
                img,
                Kf,
                None,
                iterationsCount=int(iterations),
                reprojectionError=float(reprojection_px),
                confidence=0.999,
                flags=cv2.SOLVEPNP_SQPNP,
            )
        except cv2.error:
            return _failed(n, T0)
        if not ok or inl is None or len(inl) < min_points:
            return _failed(n, T0)
        idx = inl.ravel()
        rvec, tvec = cv2.solvePnPRefineLM(obj[idx], img[idx], Kf, None, rv1, tv1)
        keep = errors(rvec, tvec) < reprojection_px
    if keep.sum() < min_points or rvec is None or tvec is None:
        return _failed(n, T0)
    rvec, tvec = cv2.solvePnPRefineLM(obj[keep], img[keep], Kf, None, rvec, tvec)
    proj, jac = cv2.projectPoints(obj[keep], rvec, tvec, Kf, None)
    res = proj.reshape(-1, 2) - img[keep]
    rms = float(np.sqrt(np.mean(np.sum(res**2, axis=1))))
    J = jac[:, :6]
    H = J.T @ J
    if not np.all(np.isfinite(H)) or np.linalg.cond(H) > 1e12:
        return _failed(n, T0)
    sigma2 = max(pixel_sigma_px, rms / np.sqrt(2.0)) ** 2
    cov_rt = sigma2 * np.linalg.inv(H)
    rv, tv = rvec.ravel(), tvec.ravel()
    T_cs = np.eye(4)
    T_cs[:3, :3] = cv2.Rodrigues(rv)[0]
    T_cs[:3, 3] = tv
    cov = _to_slope_cov(np.asarray(rv, np.float64), np.asarray(tv, np.float64), cov_rt)
    inliers = np.zeros(n, bool)
    inliers[np.flatnonzero(finite)[keep]] = True
    return PnpResult(True, invert(T_cs), 0.5 * (cov + cov.T), inliers, rms)
