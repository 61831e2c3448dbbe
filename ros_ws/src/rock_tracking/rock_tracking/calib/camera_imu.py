"""Camera–IMU rotation, time offset, lever arm and IMU biases from camera poses + IMU (issue 24 §2), no rclpy.

Input: camera poses ``T_world_camera`` stamped with their *image* stamps (edge tracker poses in the ``slope``
frame, z up, or any tracker's), and the IMU samples (IMU clock).  With ``d`` = ``camera_time_offset_s``
(image stamp minus exposure time), the pose stamped ``s`` is the camera at IMU time ``s - d``.

1. Visual body rates: for each pair of consecutive poses, ``w_k = log(R_k^T R_k+1) / Δs`` (camera frame),
   the mean rate over the interval; intervals across a tracking gap are skipped.
2. The gyro's mean rate over the same interval shifted by ``d`` (from its cumulative integral).
3. Time offset, coarse: the lag that maximises the correlation of the rate *magnitudes* (independent of the
   unknown rotation), searched over ``±max_offset_s`` in 1 ms steps with a parabolic peak.
4. Rotation: hand-eye on rotation rates (Kabsch on the centred rates: ``w_k = R_ci (g_k - b_g)``), then a joint
   robust least-squares refinement of rotation, offset and gyro bias; their 1-sigma from the Jacobian.
5. Lever arm ``r = t_camera_imu`` and accelerometer bias: linear least squares on the specific force,
   ``f = R_ic R_cw (a_wc - g) + R_ic (α × r + ω × (ω × r)) + b_a`` with ``a_wc`` from the positions
   (Savitzky–Golay second derivative) and the IMU side smoothed the same way.

Each quantity is *observed* when its 1-sigma is below a bound (the motion excited it); otherwise the prior
(nominal mounting or an earlier calibration) is kept and a warning says why.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares
from scipy.signal import savgol_filter
from scipy.spatial.transform import Rotation

from rock_geometry.errors import ConfigError
from rock_tracking.vio.calibration import CameraImuCalibration

__all__ = ["CameraImuResult", "estimate_camera_imu"]

F64 = NDArray[np.float64]

#: a quantity counts as observed when its 1-sigma is below these
ROTATION_SIGMA_MAX_DEG = 0.1
OFFSET_SIGMA_MAX_S = 0.0005
LEVER_SIGMA_MAX_M = 0.007
#: the rate spread (smallest singular value of the centred visual rates) below which one axis is unexcited
MIN_RATE_SPREAD_RAD_S = 0.05
#: the lever arm needs this much rotational acceleration per metre of lever on its least-excited axis
#: (smallest singular value of the lever-arm design, RMS) [m/s^2 per m]: below it the fit follows noise
MIN_LEVER_EXCITATION = 1.5


@dataclass
class CameraImuResult:
    """Estimates (see the module docstring); ``sigma_*``: 1-sigma; ``observed``: which were excited;
    ``warnings``: what was kept at the prior and why; ``excitation``: the motion figures."""

    T_camera_imu: F64
    time_offset_s: float
    gyro_bias: F64
    accel_bias: F64
    sigma_rotation_deg: float
    sigma_offset_s: float
    sigma_lever_m: float
    gyro_residual_rad_s: float
    accel_residual_m_s2: float
    observed: dict[str, bool]
    excitation: dict[str, float]
    warnings: list[str] = field(default_factory=list)

    def calibration(self, source: str = "") -> CameraImuCalibration:
        """The calibration file content (with the biases and the excitation as information)."""
        extra: dict[str, Any] = {
            "gyro_bias_rad_s": [round(float(v), 7) for v in self.gyro_bias],
            "accel_bias_m_s2": [round(float(v), 5) for v in self.accel_bias],
            "sigma_rotation_deg": round(self.sigma_rotation_deg, 4),
            "sigma_offset_ms": round(self.sigma_offset_s * 1e3, 4),
            "sigma_lever_arm_cm": round(self.sigma_lever_m * 1e2, 3),
            "excitation": {k: round(float(v), 4) for k, v in self.excitation.items()},
        }
        if self.warnings:
            extra["warnings"] = list(self.warnings)
        return CameraImuCalibration(
            T_camera_imu=self.T_camera_imu,
            camera_time_offset_s=self.time_offset_s,
            estimated={k: bool(v) for k, v in self.observed.items()},
            source=source,
            extra=extra,
        )

    def report(self) -> str:
        T = self.T_camera_imu
        rpy = Rotation.from_matrix(T[:3, :3]).as_euler("xyz", degrees=True)
        ex = self.excitation
        ok = {True: "observed", False: "NOT observed, kept the prior"}
        lines = [
            f"excitation: {ex['seconds']:.1f} s of poses, rate spread (min/max axis) "
            f"{ex['rate_spread_min_rad_s']:.3f}/{ex['rate_spread_max_rad_s']:.3f} rad/s, peak rate "
            f"{ex['peak_rate_rad_s']:.2f} rad/s, lever excitation {ex['lever_excitation_m_s2_per_m']:.2f} m/s^2 per m",
            f"rotation camera<-imu (xyz Euler) {np.array2string(rpy, precision=3)} deg, 1-sigma "
            f"{self.sigma_rotation_deg:.3f} deg: {ok[self.observed['rotation']]}",
            f"time offset (image stamp - exposure) {self.time_offset_s * 1e3:+.2f} ms, 1-sigma "
            f"{self.sigma_offset_s * 1e3:.3f} ms: {ok[self.observed['time_offset']]}",
            f"lever arm (IMU origin in the camera frame) {np.array2string(T[:3, 3] * 100, precision=2)} cm, "
            f"1-sigma {self.sigma_lever_m * 100:.2f} cm: {ok[self.observed['lever_arm']]}",
            f"gyro bias {np.array2string(self.gyro_bias, precision=5)} rad/s, accel bias "
            f"{np.array2string(self.accel_bias, precision=4)} m/s^2 (informative: biases change per power-up)",
            f"residuals: gyro {self.gyro_residual_rad_s:.4f} rad/s, accel {self.accel_residual_m_s2:.3f} m/s^2",
        ]
        lines += [f"WARNING: {w}" for w in self.warnings]
        return "\n".join(lines)


def _cumulative(t: F64, x: F64) -> F64:
    """Trapezoid cumulative integral of x (M,3) over t (M,)."""
    out = np.zeros_like(x)
    out[1:] = np.cumsum(0.5 * (x[1:] + x[:-1]) * np.diff(t)[:, None], axis=0)
    return out


def _interval_mean(t: F64, cum: F64, a: F64, b: F64) -> F64:
    """Mean of the integrated signal over [a_k, b_k] (K,3)."""
    ga = np.column_stack([np.interp(a, t, cum[:, j]) for j in range(cum.shape[1])])
    gb = np.column_stack([np.interp(b, t, cum[:, j]) for j in range(cum.shape[1])])
    return (gb - ga) / (b - a)[:, None]


def _kabsch(A: F64, B: F64) -> F64:
    """R minimising sum |A_k - R B_k|^2 (rows)."""
    U, _, Vt = np.linalg.svd(A.T @ B)
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return np.asarray(U @ S @ Vt)


def _skew(v: F64) -> F64:
    """(K,3) -> (K,3,3) cross-product matrices."""
    z = np.zeros(len(v))
    return np.stack(
        [
            np.stack([z, -v[:, 2], v[:, 1]], -1),
            np.stack([v[:, 2], z, -v[:, 0]], -1),
            np.stack([-v[:, 1], v[:, 0], z], -1),
        ],
        1,
    )


def _segments(stamps: F64, gap_factor: float = 2.5) -> list[tuple[int, int]]:
    """Runs [i0, i1) of poses without a tracking gap."""
    dt = np.diff(stamps)
    med = float(np.median(dt))
    cuts = np.flatnonzero(dt > gap_factor * med) + 1
    bounds = [0, *cuts.tolist(), len(stamps)]
    return [(a, b) for a, b in itertools.pairwise(bounds) if b - a >= 2]


def _prepared_inputs(
    pose_stamps_s: ArrayLike,
    T_world_camera: ArrayLike,
    imu_t_s: ArrayLike,
    gyro: ArrayLike,
    accel: ArrayLike,
    max_offset_s: float,
) -> tuple[F64, F64, F64, F64, F64]:
    """(pose stamps, poses, IMU times, gyro, accel) checked, sorted, IMU duplicates dropped, poses cropped to
    the IMU span less the offset search range; times relative to the first IMU sample [s]."""
    s = np.asarray(pose_stamps_s, dtype=np.float64)
    T = np.asarray(T_world_camera, dtype=np.float64)
    ti = np.asarray(imu_t_s, dtype=np.float64)
    g_imu = np.asarray(gyro, dtype=np.float64)
    a_imu = np.asarray(accel, dtype=np.float64)
    if len(ti) < 200 or g_imu.shape != (len(ti), 3) or a_imu.shape != (len(ti), 3):
        raise ConfigError(f"camera-imu: need >= 200 IMU samples with (N,3) gyro and accel, got {len(ti)}")
    if len(s) < 60 or T.shape != (len(s), 4, 4):
        raise ConfigError(
            f"camera-imu: need >= 60 camera poses (N,4,4), got {len(s)}; record 30-60 s with "
            "the board or the rock tracked"
        )
    t_ref = float(np.min(ti))  # times relative to the first IMU sample: sub-microsecond steps stay resolvable
    ti, s = ti - t_ref, s - t_ref
    oi, op = np.argsort(ti, kind="stable"), np.argsort(s, kind="stable")
    ti, g_imu, a_imu, s, T = ti[oi], g_imu[oi], a_imu[oi], s[op], T[op]
    keep = np.concatenate([[True], np.diff(ti) > 0])
    ti, g_imu, a_imu = ti[keep], g_imu[keep], a_imu[keep]
    lo, hi = ti[0] + max_offset_s + 0.05, ti[-1] - max_offset_s - 0.05
    inside = (s >= lo + max_offset_s) & (s <= hi - max_offset_s)
    s, T = s[inside], T[inside]
    if len(s) < 60:
        raise ConfigError(
            f"camera-imu: only {len(s)} poses fall inside the IMU recording "
            f"[{ti[0]:.2f}, {ti[-1]:.2f}] s; are the pose and IMU stamps on the same clock?"
        )
    return s, T, ti, g_imu, a_imu


def _coarse_offset(mag_v: F64, gyro_mean: Callable[[float], F64], max_offset_s: float) -> float:
    """Step 3: the lag [s] maximising the correlation of the visual and gyro rate magnitudes (1 ms steps,
    parabolic peak)."""
    lags = np.arange(-max_offset_s, max_offset_s + 1e-9, 0.001)
    corr = np.empty(len(lags))
    for j, d in enumerate(lags):
        mag_i = np.linalg.norm(gyro_mean(float(d)), axis=1)
        corr[j] = np.corrcoef(mag_v, mag_i)[0, 1]
    j = int(np.nanargmax(corr))
    d0 = float(lags[j])
    if 0 < j < len(lags) - 1:
        c0, c1, c2 = corr[j - 1], corr[j], corr[j + 1]
        den = c0 - 2 * c1 + c2
        if den < 0:
            d0 += 0.001 * 0.5 * (c0 - c2) / den
    return d0


@dataclass
class _RotationFit:
    """Step 4's result: rotation camera←IMU, offset [s], gyro bias [rad/s], residuals, 1-sigmas [deg, s]."""

    R: F64
    offset_s: float
    gyro_bias: F64
    residuals: F64
    sigma_rotation_deg: float
    sigma_offset_s: float


def _rotation_fit(w_vis: F64, gyro_mean: Callable[[float], F64], d0: float) -> _RotationFit:
    """Step 4: Kabsch on the centred rates, then robust joint refinement of rotation, offset and gyro bias."""
    gm = gyro_mean(d0)
    R_ci = _kabsch(w_vis - w_vis.mean(0), gm - gm.mean(0))
    b_g = gm.mean(0) - R_ci.T @ w_vis.mean(0)

    def resid(x: F64) -> F64:
        Rx = Rotation.from_rotvec(x[:3]).as_matrix() @ R_ci
        out: F64 = (w_vis - (gyro_mean(float(x[3])) - x[4:7]) @ Rx.T).ravel()
        return out

    x0 = np.concatenate([np.zeros(3), [d0], b_g])
    sol = least_squares(resid, x0, loss="soft_l1", f_scale=0.05, x_scale=[0.01, 0.01, 0.01, 0.001, 0.001, 0.001, 0.001])
    res = resid(sol.x)
    dof = max(1, res.size - 7)
    sig2 = float(np.sum(res**2) / dof)
    try:
        cov = np.linalg.inv(sol.jac.T @ sol.jac) * sig2
    except np.linalg.LinAlgError:
        cov = np.full((7, 7), np.inf)
    return _RotationFit(
        R=Rotation.from_rotvec(sol.x[:3]).as_matrix() @ R_ci,
        offset_s=float(sol.x[3]),
        gyro_bias=sol.x[4:7].copy(),
        residuals=res,
        sigma_rotation_deg=float(np.rad2deg(np.sqrt(np.max(np.diag(cov)[:3])))),
        sigma_offset_s=float(np.sqrt(cov[3, 3])),
    )


def estimate_camera_imu(
    pose_stamps_s: ArrayLike,
    T_world_camera: ArrayLike,
    imu_t_s: ArrayLike,
    gyro: ArrayLike,
    accel: ArrayLike,
    *,
    prior_T_camera_imu: ArrayLike,
    prior_time_offset_s: float = 0.0,
    max_offset_s: float = 0.1,
    gravity: float = 9.81,
) -> CameraImuResult:
    """Estimate the camera–IMU calibration (see the module docstring).

    pose_stamps_s (N,) image stamps [s]; T_world_camera (N,4,4), world z up; imu_t_s (M,) [s];
    gyro (M,3) [rad/s], accel (M,3) [m/s^2] in the IMU frame; prior_T_camera_imu (4,4): the mounting kept
    for what the motion does not observe; max_offset_s: the offset search range [s].
    """
    s, T, ti, g_imu, a_imu = _prepared_inputs(pose_stamps_s, T_world_camera, imu_t_s, gyro, accel, max_offset_s)
    T0 = np.asarray(prior_T_camera_imu, dtype=np.float64).reshape(4, 4)
    # --- 1. visual body rates over consecutive pose pairs (not across a tracking gap)
    segs = _segments(s)
    pairs = np.array([k for a, b in segs for k in range(a, b - 1)], dtype=np.int64)
    R = T[:, :3, :3]
    dR = np.einsum("kji,kjl->kil", R[pairs], R[pairs + 1])
    ds = s[pairs + 1] - s[pairs]
    w_vis = Rotation.from_matrix(dR).as_rotvec() / ds[:, None]
    a0, b0 = s[pairs], s[pairs + 1]
    cum_g = _cumulative(ti, g_imu)

    # --- 2. the gyro's mean rate over the same intervals, shifted by d
    def gyro_mean(d: float) -> F64:
        return _interval_mean(ti, cum_g, a0 - d, b0 - d)

    mag_v = np.linalg.norm(w_vis, axis=1)
    fit = _rotation_fit(w_vis, gyro_mean, _coarse_offset(mag_v, gyro_mean, max_offset_s))
    sig_rot, sig_off, d_est = fit.sigma_rotation_deg, fit.sigma_offset_s, fit.offset_s
    spread = np.linalg.svd(w_vis - w_vis.mean(0), compute_uv=False) / np.sqrt(len(w_vis))
    warnings: list[str] = []
    observed = {"rotation": True, "time_offset": True, "lever_arm": True}
    if not (sig_rot <= ROTATION_SIGMA_MAX_DEG and spread.min() >= MIN_RATE_SPREAD_RAD_S):
        observed["rotation"] = False
        warnings.append(
            f"rotation not observed (1-sigma {sig_rot:.3f} deg, least-excited axis "
            f"{spread.min():.3f} rad/s): rotate the tablet about all three axes; kept the prior rotation"
        )
    if not sig_off <= OFFSET_SIGMA_MAX_S or abs(d_est) >= max_offset_s - 0.002:
        observed["time_offset"] = False
        warnings.append(
            f"time offset not observed (estimate {d_est * 1e3:+.1f} ms, 1-sigma {sig_off * 1e3:.2f} ms, "
            f"search +-{max_offset_s * 1e3:.0f} ms): move faster, with stops and starts; kept "
            f"{prior_time_offset_s * 1e3:+.1f} ms"
        )
    R_use = fit.R if observed["rotation"] else T0[:3, :3]
    d_use = d_est if observed["time_offset"] else float(prior_time_offset_s)
    # --- 5. lever arm and accelerometer bias
    lever, ba, sig_lev, acc_rms, lever_exc = _lever_arm(
        s, T, segs, ti, g_imu, a_imu, R_use, d_use, fit.gyro_bias, gravity
    )
    if lever is None or not (sig_lev <= LEVER_SIGMA_MAX_M and lever_exc >= MIN_LEVER_EXCITATION):
        observed["lever_arm"] = False
        warnings.append(
            f"lever arm not observed (1-sigma {sig_lev * 100:.1f} cm, excitation {lever_exc:.2f} < "
            f"{MIN_LEVER_EXCITATION} m/s^2 per m): needs fast turns about all axes (peak "
            f"{float(np.max(mag_v)):.2f} rad/s) while tracked; kept the prior "
            f"{np.array2string(T0[:3, 3] * 100, precision=1)} cm"
        )
        lever = T0[:3, 3].copy()
    T_out = np.eye(4)
    T_out[:3, :3] = R_use
    T_out[:3, 3] = lever
    excitation = {
        "seconds": float(sum(s[b - 1] - s[a] for a, b in segs)),
        "rate_spread_min_rad_s": float(spread.min()),
        "rate_spread_max_rad_s": float(spread.max()),
        "peak_rate_rad_s": float(np.max(mag_v)),
        "lever_excitation_m_s2_per_m": float(lever_exc),
    }
    gyro_rms = float(np.sqrt(np.mean(fit.residuals**2)))
    return CameraImuResult(
        T_out, d_use, fit.gyro_bias, ba, sig_rot, sig_off, sig_lev, gyro_rms, acc_rms, observed, excitation, warnings
    )


def _lever_arm(
    s: F64,
    T: F64,
    segs: list[tuple[int, int]],
    ti: F64,
    g_imu: F64,
    a_imu: F64,
    R_ci: F64,
    d: float,
    b_g: F64,
    gravity: float,
) -> tuple[F64 | None, F64, float, float, float]:
    """(lever arm or None, accel bias, lever 1-sigma [m], accel residual RMS, lever excitation) by linear LS."""
    cum_a = _cumulative(ti, a_imu)
    w_cam_imu = (g_imu - b_g) @ R_ci.T  # camera-frame rates at the IMU rate
    alpha_imu = np.gradient(savgol_filter(w_cam_imu, 9, 2, axis=0), ti, axis=0)
    cum_w, cum_al = _cumulative(ti, w_cam_imu), _cumulative(ti, alpha_imu)
    g_w = np.array([0.0, 0.0, -gravity])
    rows_A, rows_y, wins = [], [], []
    for a, b in segs:
        n = b - a
        if n < 15:
            continue
        tau = s[a:b] - d
        dt = float(np.median(np.diff(tau)))
        win = min(n - (1 - n % 2), max(5, int(round(0.3 / dt)) | 1))
        if win < 5:
            continue
        p = T[a:b, :3, 3]
        acc_w = savgol_filter(p, win, 3, deriv=2, delta=dt, axis=0)
        lo, hi = tau - 0.5 * dt, tau + 0.5 * dt
        f = _interval_mean(ti, cum_a, lo, hi)
        w = _interval_mean(ti, cum_w, lo, hi)
        al = _interval_mean(ti, cum_al, lo, hi)
        Rwc = T[a:b, :3, :3]
        # the measured specific force minus the part the positions give, IMU frame
        spec = np.einsum("im,kjm,kj->ki", R_ci.T, Rwc, acc_w - g_w)
        Wx, Ax = _skew(w), _skew(al)
        M = np.einsum("ij,kjl->kil", R_ci.T, Ax + Wx @ Wx)  # (n,3,3): f - spec = M r + b_a
        # the positions' smoothing, applied to the IMU side too
        y = savgol_filter(f, win, 3, axis=0) - spec
        Ms = savgol_filter(M.reshape(n, 9), win, 3, axis=0).reshape(n, 3, 3)
        edge = win // 2
        sl = slice(edge, n - edge)
        A = np.concatenate([Ms[sl], np.broadcast_to(np.eye(3), (n - 2 * edge, 3, 3))], axis=2).reshape(-1, 6)
        rows_A.append(A)
        wins.append(win)
        rows_y.append(y[sl].reshape(-1))
    if not rows_A:
        return None, np.zeros(3), float("inf"), float("nan"), 0.0
    A = np.concatenate(rows_A)
    y = np.concatenate(rows_y)
    x, *_ = np.linalg.lstsq(A, y, rcond=None)
    r = y - A @ x
    # robust re-fit: drop residuals over 4 x the MAD (tracker glitches)
    mad = 1.4826 * float(np.median(np.abs(r - np.median(r))))
    ok = np.abs(r) <= max(4 * mad, 1e-6)
    x, *_ = np.linalg.lstsq(A[ok], y[ok], rcond=None)
    r = y[ok] - A[ok] @ x
    # the smoothing correlates neighbouring residuals: about one independent sample per window
    sig2 = float(np.sum(r**2) / max(1, ok.sum() - 6)) * float(np.median(wins))
    AtA = A[ok].T @ A[ok]
    try:
        cov = np.linalg.inv(AtA) * sig2
        sig = float(np.sqrt(np.max(np.diag(cov)[:3])))
    except np.linalg.LinAlgError:
        sig = float("inf")
    excitation = float(np.sqrt(np.linalg.eigvalsh(AtA[:3, :3] / max(1, ok.sum() // 3)).min()))
    return x[:3].copy(), x[3:].copy(), sig, float(np.sqrt(np.mean(r**2))), excitation
