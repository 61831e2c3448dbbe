"""A small error-state EKF fusing the IMU (gyro + accelerometer) with pose measurements (PnP or edge).

The state is the *IMU body* in the slope frame: ``R`` = R_slope_imu, ``p`` its position [m],
``v`` its velocity [m/s], the accelerometer bias ``ba`` [m/s²] and the gyro bias ``bg``
[rad/s] (IMU frame).  Error state (15): ``δθ`` left rotation increment in the slope frame
[rad] (``R = exp(δθ) R̂``), ``δp``, ``δv``, ``δba``, ``δbg``.  While the edge tracker is
locked its poses make both biases observable; out of view they are held.  Camera poses in
and out go through the extrinsic ``T_camera_imu`` (``T_slope_camera = T_slope_imu ·
T_imu_camera``), so the lever arm is exact.

Online calibration (``calibrate=True``, OpenVINS-style): seven more error states, the camera–IMU rotation
``δφ`` (``R_ci = exp(δφ) R̂_ci``, camera frame) [rad], the time offset ``δd`` (image stamp minus exposure)
[s] and the lever arm ``δt`` (``t_ci``, the IMU origin in the camera frame) [m], with priors
``rotation_prior_sigma`` / ``offset_prior_sigma`` / ``lever_prior_sigma``.  A camera pose measured at the
stamped exposure time then reads ``z_rot = δθ − R_sc δφ − ω δd``, ``z_pos = δp − R_sc δt − v δd`` (ω, v: the
body's rate and velocity in the slope frame).  :attr:`time_offset` is the offset to use for the
next exposure (the filter starts at ``time_offset``).

Propagation per IMU sample (``ω`` gyro minus ``bg``, ``f`` specific force):
``R ← R·exp(ω dt)``, ``a = R (f − ba) + g``, ``p ← p + v dt + ½ a dt²``, ``v ← v + a dt``.
With ``use_accelerometer=False`` the position follows a damped constant-velocity model
instead (``v ← v·exp(−dt/τ)``).  Pose covariances in and out are 6x6 in ROS
PoseWithCovariance order (position, rotation) of the *camera*.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from rock_geometry.pose import hat, invert
from rock_tracking.vio.kernels import propagate, so3_exp, so3_log

__all__ = ["PoseFilter"]

F64 = NDArray[np.float64]
_ROS = [3, 4, 5, 0, 1, 2]  # (position, rotation) <-> (rotation, position)


class PoseFilter:
    """See the module docstring.

    ``T_camera_imu`` (4,4); ``gravity`` [m/s²]; ``accel_noise_density`` [m/s²/√Hz];
    ``accel_bias_random_walk`` [m/s³/√Hz]; ``accel_bias_sigma`` prior [m/s²];
    ``velocity_random_walk`` [m/s²/√Hz] extra process noise on the velocity;
    ``damping_s`` τ of the constant-velocity model (no accelerometer) [s];
    ``accel_velocity_decay_s`` with the accelerometer, the velocity also decays with this τ [s]
    (0 = off): a hand-held device does not keep drifting, and it bounds the quadratic growth
    of an accelerometer-bias error into a linear one.
    """

    def __init__(
        self,
        T_camera_imu: F64 | None = None,
        *,
        gravity: float = 9.81,
        use_accelerometer: bool = True,
        accel_noise_density: float = 2e-3,
        accel_bias_random_walk: float = 3e-4,
        accel_bias_sigma: float = 0.05,
        gyro_noise_density: float = 1.7e-4,
        gyro_bias_random_walk: float = 2e-5,
        gyro_bias_sigma: float = 3e-3,
        velocity_random_walk: float = 0.02,
        damping_s: float = 1.0,
        accel_velocity_decay_s: float = 0.0,
        calibrate: bool = False,
        time_offset: float = 0.0,
        rotation_prior_sigma: float = 0.0,
        offset_prior_sigma: float = 0.0,
        lever_prior_sigma: float = 0.0,
    ) -> None:
        self.T_ci = np.eye(4) if T_camera_imu is None else np.asarray(T_camera_imu, dtype=np.float64).copy()
        self.T_ic = invert(self.T_ci)
        self.calibrate = bool(calibrate)
        self.n = 22 if self.calibrate else 15
        self.time_offset = float(time_offset)
        self._calib_prior = np.diag(
            [float(rotation_prior_sigma) ** 2] * 3
            + [float(offset_prior_sigma) ** 2]
            + [float(lever_prior_sigma) ** 2] * 3
        )
        self.omega_s = np.zeros(3)  # body angular rate in the slope frame at the last IMU step [rad/s]
        self.g = np.array([0.0, 0.0, -float(gravity)])
        self.use_acc = bool(use_accelerometer)
        self.na = float(accel_noise_density)
        self.nba = float(accel_bias_random_walk)
        self.ba_sigma = float(accel_bias_sigma)
        self.ng = float(gyro_noise_density)
        self.nbg = float(gyro_bias_random_walk)
        self.bg_sigma = float(gyro_bias_sigma)
        self.qv = float(velocity_random_walk)
        self.tau = float(damping_s)
        self.tau_acc = float(accel_velocity_decay_s)
        self.R = np.eye(3)
        self.p = np.zeros(3)
        self.v = np.zeros(3)
        self.ba = np.zeros(3)
        self.bg = np.zeros(3)
        self.P = np.eye(self.n) * 1e6
        if self.calibrate:
            self.P[15:, 15:] = self._calib_prior
        self.initialised = False

    # --- camera <-> body -------------------------------------------------------------------------
    @property
    def T(self) -> F64:
        """Current ``T_slope_camera`` (4,4)."""
        T_si = np.eye(4)
        T_si[:3, :3] = self.R
        T_si[:3, 3] = self.p
        T: F64 = T_si @ self.T_ic
        return T

    def _body_from_camera(self, T_sc: F64) -> F64:
        return np.asarray(T_sc, dtype=np.float64) @ self.T_ci

    def _cam_jac(self) -> F64:
        """d(camera position, camera rotation) / d(δθ, δp) for the left slope-frame increments."""
        lever = self.R @ self.T_ic[:3, 3]  # camera origin minus IMU origin, slope frame
        J = np.zeros((6, 6))
        J[:3, :3] = -hat(lever)  # δp_cam = δp − [lever]× δθ
        J[:3, 3:] = np.eye(3)
        J[3:, :3] = np.eye(3)
        return J

    @property
    def pose_covariance(self) -> F64:
        """6x6 covariance of the camera (position, rotation) in the slope frame (ROS order)."""
        J = self._cam_jac()
        return J @ self.P[:6, :6] @ J.T

    def _meas_cov_body(self, cov6: F64) -> F64:
        """A camera pose covariance (ROS order) -> (δθ, δp) of the body."""
        # the inverse of [[−[l]×, I], [I, 0]] is [[0, I], [I, [l]×]]
        Jinv = np.zeros((6, 6))
        Jinv[:3, 3:] = np.eye(3)
        Jinv[3:, :3] = np.eye(3)
        Jinv[3:, 3:] = hat(self.R @ self.T_ic[:3, 3])
        return Jinv @ np.asarray(cov6, dtype=np.float64) @ Jinv.T

    # --- anchoring ------------------------------------------------------------------------------
    def set_pose(self, T_slope_camera: F64, cov6: F64, velocity_sigma: float = 0.3) -> None:
        """Hard re-anchor at a camera pose with covariance ``cov6`` (ROS order); velocity and bias are kept
        (with their covariance) after the first anchoring; cross-covariances with the pose are dropped."""
        T_si = self._body_from_camera(T_slope_camera)
        self.R = T_si[:3, :3].copy()
        self.p = T_si[:3, 3].copy()
        if self.initialised:
            Pvb = self.P[6:15, 6:15].copy()
            Pc = self.P[15:, 15:].copy()
        else:
            Pvb = np.diag([velocity_sigma**2] * 3 + [self.ba_sigma**2] * 3 + [self.bg_sigma**2] * 3)
            Pc = self._calib_prior.copy()
        self.P = np.zeros((self.n, self.n))
        self.P[:6, :6] = self._meas_cov_body(cov6)
        self.P[6:15, 6:15] = Pvb
        if self.calibrate:
            # the body rotation taken from the camera carries the extrinsic's error: δθ = R_sc δφ (+ noise)
            Rsc = np.asarray(T_slope_camera, dtype=np.float64)[:3, :3]
            Pff, Ptt = Pc[:3, :3], Pc[4:7, 4:7]
            self.P[15:, 15:] = Pc
            self.P[:3, :3] += Rsc @ Pff @ Rsc.T
            self.P[:3, 15:18] = Rsc @ Pff
            self.P[15:18, :3] = (Rsc @ Pff).T
            # and the body position the lever arm's: δp = R_sc δt
            self.P[3:6, 3:6] += Rsc @ Ptt @ Rsc.T
            self.P[3:6, 19:22] = Rsc @ Ptt
            self.P[19:22, 3:6] = (Rsc @ Ptt).T
        self.initialised = True

    def snap(self, T_slope_camera: F64) -> None:
        """Move the mean to a camera pose exactly, keeping the covariance (after an update with it)."""
        T_si = self._body_from_camera(T_slope_camera)
        self.R = T_si[:3, :3].copy()
        self.p = T_si[:3, 3].copy()

    # --- propagation ------------------------------------------------------------------------------
    def propagate(self, dts: F64, gyro: F64, accel: F64) -> None:
        """Advance through IMU steps: ``dts`` (M,) [s], raw ``gyro`` (M,3) [rad/s] and ``accel`` (M,3)
        [m/s²] (IMU frame, mid-point values of each step); the filter's biases are subtracted.

        Per step (the compiled loop of :func:`rock_tracking.vio.kernels.propagate`): ``F`` the error-state
        transition, ``Q`` the process noise, ``P ← F P Fᵀ + Q``."""
        n, n_all = self.n, self.P.shape[0]
        if n_all > n:
            # clone states appended (:class:`~rock_tracking.vio.window.CloneWindow`): their transition is the
            # identity, so only the filter's own block and its cross-covariance Φ P_xc change.  The kernel run
            # on [[P_xx, I], [I, 0]] returns Φ in the off-diagonal block at the cost of a 2n state, not N.
            P = np.zeros((2 * n, 2 * n))
            P[:n, :n] = self.P[:n, :n]
            P[:n, n:] = np.eye(n)
            P[n:, :n] = np.eye(n)
        else:
            P = self.P.copy()
        R, p, v, om = self.R.copy(), self.p.copy(), self.v.copy(), self.omega_s.copy()
        propagate(
            R,
            p,
            v,
            np.ascontiguousarray(self.ba, dtype=np.float64),
            np.ascontiguousarray(self.bg, dtype=np.float64),
            P,
            om,
            dts,
            gyro,
            accel,
            self.g,
            use_acc=self.use_acc,
            tau_acc=self.tau_acc,
            tau=self.tau,
            noise=(self.ng, self.nbg, self.na, self.nba, self.qv),
        )
        if n_all > n:
            Phi = P[:n, n:]
            full = self.P.copy()
            full[:n, :n] = P[:n, :n]
            full[:n, n:] = Phi @ self.P[:n, n:]
            full[n:, :n] = full[:n, n:].T
            P = full
        self.R, self.p, self.v, self.P, self.omega_s = R, p, v, P, om

    # --- update -----------------------------------------------------------------------------------
    def update(self, T_meas: F64, cov6: F64, refine_calibration: bool = True) -> F64:
        """EKF update with a camera pose measurement (4,4) and covariance (ROS order).

        ``refine_calibration=False``: the calibration states are only *considered* (Schmidt update: their
        uncertainty enters, their estimate is not moved), for measurements that depend on the VIO's own map.
        Returns the innovation (δθ [rad], δp [m]) of the body pose."""
        T_si = self._body_from_camera(T_meas)
        z = np.concatenate([so3_log(T_si[:3, :3] @ self.R.T), T_si[:3, 3] - self.p])
        H = self._H(T_meas)
        Rm = self._meas_cov_body(cov6)
        S = H @ self.P @ H.T + Rm
        K = self.P @ H.T @ np.linalg.inv(S)
        if self.calibrate and not refine_calibration:
            K[15 : self.n] = 0.0
        dx = K @ z
        self.R = so3_exp(dx[:3]) @ self.R
        self.p = self.p + dx[3:6]
        self.v = self.v + dx[6:9]
        self.ba = self.ba + dx[9:12]
        self.bg = self.bg + dx[12:15]
        if self.calibrate:
            self.set_extrinsic(
                so3_exp(dx[15:18]) @ self.T_ci[:3, :3], self.time_offset + float(dx[18]), self.T_ci[:3, 3] + dx[19:22]
            )
        IKH = np.eye(self.P.shape[0]) - K @ H
        self.P = IKH @ self.P @ IKH.T + K @ Rm @ K.T  # Joseph form
        self.P = 0.5 * (self.P + self.P.T)
        return z

    def mahalanobis2(self, T_meas: F64, cov6: F64) -> float:
        """Squared Mahalanobis distance of a camera pose measurement from the prediction (6 dof)."""
        T_si = self._body_from_camera(T_meas)
        z = np.concatenate([so3_log(T_si[:3, :3] @ self.R.T), T_si[:3, 3] - self.p])
        H = self._H(T_meas)
        S = H @ self.P @ H.T + self._meas_cov_body(cov6)
        try:
            return float(z @ np.linalg.solve(S, z))
        except np.linalg.LinAlgError:
            return float("inf")

    def _H(self, T_meas: F64) -> F64:
        """Measurement Jacobian (6, n) of the body pose read from a camera pose (see the module docstring);
        zero columns for any clone states appended after the ``n`` (:class:`~rock_tracking.vio.window.CloneWindow`)."""
        H = np.zeros((6, self.P.shape[0]))
        H[:, :6] = np.eye(6)
        if self.calibrate:
            Rsc = np.asarray(T_meas, dtype=np.float64)[:3, :3]
            H[:3, 15:18] = -Rsc
            H[:3, 18] = -self.omega_s
            H[3:6, 18] = -self.v
            H[3:6, 19:22] = -Rsc
        return H

    def set_extrinsic(self, R_camera_imu: F64, time_offset: float, lever_arm: F64 | None = None) -> None:
        """Set the camera–IMU rotation, the time offset [s] and the lever arm ``t_ci`` [m] (None = kept)."""
        U, _, Vt = np.linalg.svd(np.asarray(R_camera_imu, dtype=np.float64))
        self.T_ci[:3, :3] = U @ Vt
        if lever_arm is not None:
            self.T_ci[:3, 3] = np.asarray(lever_arm, dtype=np.float64)
        self.T_ic = invert(self.T_ci)
        self.time_offset = float(time_offset)

    def inflate(self, rot_var: float, pos_var: float) -> None:
        """Add extra uncertainty (degraded input) [rad²], [m²]."""
        self.P[:3, :3] += np.eye(3) * rot_var
        self.P[3:6, 3:6] += np.eye(3) * pos_var
