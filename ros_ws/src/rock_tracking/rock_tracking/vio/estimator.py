"""The visual-inertial odometry: gyro prediction, KLT, landmarks in ``slope``, PnP, EKF.

Per camera frame (stamp on the image clock; exposure time = stamp − ``camera_time_offset_s``
on the IMU clock):

1. :meth:`VisualInertialOdometry.predict` integrates the gyro (bias-corrected) from the
   previous frame to this exposure time and propagates the filter: the predicted pose
   (handed to the edge tracker for re-acquisition) and the rotation that guides KLT.
2. :meth:`VisualInertialOdometry.track` runs the KLT front end on the frame.
3. Either :meth:`anchor` (edge tracker locked: EKF update with the edge pose, then the pose
   is fused, so velocity and gyro / accelerometer biases are learnt, landmarks are triangulated from the
   metric edge poses) or :meth:`visual_update` (edge not locked: PnP RANSAC against the
   landmarks, EKF update, new landmarks triangulated from the VIO's own poses).

Degraded input is flagged on the estimate: IMU_DROPOUT, FRAME_DROP, DARK, LOW_TEXTURE,
FAST_MOTION, NO_PNP; each one leaves the covariance growing (no measurement) or inflates it.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from rock_geometry.camera import PinholeCamera
from rock_tracking.vio.arbiter import VioEstimate
from rock_tracking.vio.calibration import describe_online_calibration
from rock_tracking.vio.config import VioConfig
from rock_tracking.vio.filter import PoseFilter
from rock_tracking.vio.frontend import FrameFeatures, KltFrontEnd
from rock_tracking.vio.geometry import SiteGeometry
from rock_tracking.vio.imu import ImuBuffer
from rock_tracking.vio.kernels import so3_log
from rock_tracking.vio.landmarks import LandmarkMap
from rock_tracking.vio.pnp import PnpResult, solve_pnp
from rock_tracking.vio.window import CloneWindow

__all__ = [
    "CALIBRATED_LEVER_SIGMA_M",
    "CALIBRATED_OFFSET_SIGMA_S",
    "CALIBRATED_ROTATION_SIGMA_DEG",
    "FrameStats",
    "VisualInertialOdometry",
]

#: online calibration priors when the configuration comes from a calibration file (1-sigma)
CALIBRATED_ROTATION_SIGMA_DEG = 0.5
CALIBRATED_OFFSET_SIGMA_S = 0.002
CALIBRATED_LEVER_SIGMA_M = 0.005

F64 = NDArray[np.float64]


@dataclass
class FrameStats:
    """What happened on one frame (for diagnostics and the evaluation)."""

    features: int = 0
    tracked: int = 0
    landmarks_in_view: int = 0
    pnp_inliers: int = 0
    pnp_rms_px: float = float("nan")
    new_landmarks: int = 0
    flags: list[str] = field(default_factory=list)
    ms: float = 0.0


class VisualInertialOdometry:
    """Short-horizon monocular VIO anchored on edge-tracked poses (see the module docstring)."""

    def __init__(
        self, camera: PinholeCamera, config: VioConfig | None = None, geometry: SiteGeometry | None = None
    ) -> None:
        """``geometry``: the site model to ray cast features onto (absolute landmarks); None = triangulation only."""
        self.config = cfg = config or VioConfig()
        self.camera = camera
        self.geometry = geometry
        self._pix_rad = cfg.pixel_sigma_px / (0.5 * (camera.fx + camera.fy))
        T_ci = cfg.T_camera_imu_matrix
        self.imu = ImuBuffer(T_ci[:3, :3])
        # the front end's image scale: a fixed processing width (the same KLT whatever the input size) or a factor
        self.process_scale = (
            min(1.0, cfg.process_width_px / float(camera.width)) if cfg.process_width_px > 0 else cfg.process_scale
        )
        self.front = KltFrontEnd(
            camera,
            max_features=cfg.max_features,
            min_features=cfg.min_features,
            quality=cfg.feature_quality,
            min_distance_px=cfg.feature_min_distance_px,
            window_px=cfg.klt_window_px,
            levels=cfg.klt_levels,
            fb_max_px=cfg.fb_max_px,
            scale=self.process_scale,
            reference=cfg.klt_reference,
            reference_max_px=cfg.klt_reference_max_px,
            reference_scale=(
                min(1.0, cfg.klt_reference_width_px / float(camera.width)) if cfg.klt_reference_width_px > 0 else 1.0
            ),
        )
        f = 0.5 * (camera.fx + camera.fy)
        self.map = LandmarkMap(cfg.min_parallax_deg, cfg.max_landmarks, cfg.pixel_sigma_px / f)
        self.filter = PoseFilter(
            T_ci,
            gravity=cfg.gravity,
            use_accelerometer=cfg.use_accelerometer,
            accel_noise_density=cfg.accel_noise_density,
            accel_bias_random_walk=cfg.accel_bias_random_walk,
            accel_bias_sigma=cfg.accel_bias_init_sigma,
            gyro_noise_density=cfg.gyro_noise_density,
            gyro_bias_random_walk=cfg.gyro_bias_random_walk,
            gyro_bias_sigma=cfg.gyro_bias_init_sigma,
            velocity_random_walk=cfg.velocity_random_walk,
            damping_s=cfg.velocity_damping_s,
            calibrate=cfg.online_calibration,
            time_offset=cfg.camera_time_offset_s,
            rotation_prior_sigma=np.deg2rad(
                CALIBRATED_ROTATION_SIGMA_DEG if cfg.calibrated else cfg.online_rotation_sigma_deg
            ),
            offset_prior_sigma=(CALIBRATED_OFFSET_SIGMA_S if cfg.calibrated else cfg.online_time_offset_sigma_s),
            lever_prior_sigma=(CALIBRATED_LEVER_SIGMA_M if cfg.calibrated else cfg.online_lever_arm_sigma_m),
        )
        self.K_ideal = np.array(camera.K, dtype=np.float64)
        #: out of view, the clones new ray-cast landmarks are anchored to (``window_size`` > 0, with a mesh)
        self.window = CloneWindow(cfg.window_size, cfg.window_pixel_sigma_px / (0.5 * (camera.fx + camera.fy)))
        self._kf_age = 0  # frames since the last clone
        self._t_ns: int | None = None  # filter time (IMU clock, exposure of the last frame)
        self._stamp_ns: int | None = None  # image stamp of the last predicted frame
        self._R_step: F64 | None = None
        self._rate_cam = np.zeros(3)
        self._feats: FrameFeatures | None = None
        self.stats = FrameStats()
        self.frames = 0
        #: time the filter has fused edge poses (the online calibration's lock time) [s], and the last fusion's time
        self.lock_s = 0.0
        self._last_fuse_ns: int | None = None
        # filter states just before the last edge-pose updates (for :meth:`rollback_edge`)
        self._snaps: deque[tuple[int, tuple[F64, ...]]] = deque(maxlen=max(1, cfg.loss_rollback_frames))
        cv2.setRNGSeed(int(cfg.seed))

    # --- inputs ---------------------------------------------------------------------------------
    def add_imu(self, stamp_ns: int, gyro: F64, accel: F64) -> bool:
        """One IMU sample (IMU frame: gyro [rad/s], accel [m/s²]); False if rejected (NaN, out of order)."""
        return self.imu.add(int(stamp_ns), gyro, accel)

    def add_imu_many(self, stamps_ns: NDArray[np.int64], gyro: F64, accel: F64) -> int:
        """IMU samples in stamp order, (N,) stamps and (N, 3) arrays, as :meth:`add_imu` one by one would take
        them (:meth:`ImuBuffer.add_many`); returns how many were rejected."""
        return self.imu.add_many(stamps_ns, gyro, accel)

    def exposure_ns(self, stamp_ns: int) -> int:
        """IMU-clock exposure time of an image stamp [ns]."""
        return int(stamp_ns) - int(round(self.filter.time_offset * 1e9))

    @property
    def initialised(self) -> bool:
        return self.filter.initialised

    @property
    def time_ns(self) -> int | None:
        """IMU-clock time of the filter state [ns]: the exposure of the last predicted frame (None before it)."""
        return self._t_ns

    # --- step 1: prediction -----------------------------------------------------------------------
    def predict(self, stamp_ns: int) -> tuple[F64, F64]:
        """Propagate to the exposure of the frame stamped ``stamp_ns``; (T_slope_camera, cov 6x6)."""
        cfg = self.config
        t1 = self.exposure_ns(stamp_ns)
        self.stats = FrameStats()
        flags = self.stats.flags
        if self._t_ns is None or t1 <= self._t_ns:
            self._R_step = None
            if self._t_ns is None:
                self._t_ns = t1
            self._stamp_ns = int(stamp_ns)
            return self.filter.T, self.filter.pose_covariance
        dt = (t1 - self._t_ns) * 1e-9
        if dt > cfg.frame_gap_factor / cfg.camera_rate_hz:
            flags.append("FRAME_DROP")
        iv = self.imu.integrate(self._t_ns, t1, self.filter.bg, fallback_rate_cam=self._rate_cam)
        extra_rot = 0.0
        dropout = iv.extrapolated or iv.max_gap_s > cfg.imu_gap_s
        if dropout:
            flags.append("IMU_DROPOUT")
            gap = max(iv.max_gap_s, dt if iv.n_samples == 0 else 0.0)
            extra_rot += (0.5 * gap) ** 2  # unknown angular acceleration over the gap (0.5 rad/s per s held)
        if iv.max_rate > cfg.fast_motion_rad_s:
            flags.append("FAST_MOTION")
            extra_rot += (0.002 * iv.max_rate * dt) ** 2  # scale-factor / timing error at high rates
        self._rate_cam = so3_rate(iv.R_c0_c1, dt)
        self._R_step = iv.R_c0_c1
        if self.filter.initialised:
            f = self.filter
            if iv.n_samples == 0 or len(iv.dts) == 0:
                # no IMU at all: hold the last rate, constant velocity, no accelerometer
                use_acc, f.use_acc = f.use_acc, False
                w = self.imu.R_ci.T @ self._rate_cam + f.bg
                f.propagate(np.array([dt]), w[None, :], np.zeros((1, 3)))
                f.use_acc = use_acc
            else:
                f.propagate(iv.dts, iv.gyro_mid + f.bg, iv.accel_mid)  # gyro_mid had bg removed
            if extra_rot > 0 or dropout:
                f.inflate(extra_rot, (0.5 * iv.max_gap_s * dt) ** 2 if dropout else 0.0)
        self._t_ns = t1
        self._stamp_ns = int(stamp_ns)
        return self.filter.T, self.filter.pose_covariance

    # --- step 2: front end -----------------------------------------------------------------------
    def track(self, gray: NDArray[np.uint8]) -> FrameFeatures:
        """KLT on the frame (grey uint8, the camera's size), guided by the predicted rotation."""
        cfg = self.config
        if "FRAME_DROP" in self.stats.flags and self._R_step is None:
            self.front.reset()
        feats = self.front.process(gray, self._R_step)
        self._feats = feats
        self.stats.features = len(feats.ids)
        self.stats.tracked = feats.n_tracked
        if feats.mean < cfg.dark_mean_threshold:
            self.stats.flags.append("DARK")
        if feats.n_tracked < cfg.low_texture_features and self.frames > 0:
            self.stats.flags.append("LOW_TEXTURE")
        self.frames += 1
        return feats

    # --- step 3a: edge-locked ----------------------------------------------------------------------
    def anchor(self, T_slope_camera: F64, cov6: F64, *, metric: bool = True) -> None:
        """Fuse an edge-tracked pose (EKF update; the first one initialises the filter) and triangulate
        landmarks from it.  The filter is *not* forced onto the edge pose: that would corrupt the
        bias estimates; the pipeline keeps the output continuous with an offset instead."""
        self.fuse_edge(T_slope_camera, cov6)
        self.add_landmarks(T_slope_camera, cov6, metric=metric)

    def fuse_edge(self, T_slope_camera: F64, cov6: F64) -> None:
        """The filter half of :meth:`anchor` (needs no features): EKF update with the edge pose (6x6
        covariance, position [m²] then rotation [rad²]); the first one initialises the filter."""
        T = np.asarray(T_slope_camera, dtype=np.float64)
        self.close_window()
        if self.filter.initialised:
            if self.config.loss_rollback_frames > 0 and self._t_ns is not None:
                f = self.filter
                self._snaps.append(
                    (
                        self._t_ns,
                        (
                            f.R.copy(),
                            f.p.copy(),
                            f.v.copy(),
                            f.ba.copy(),
                            f.bg.copy(),
                            f.P.copy(),
                            f.T_ci.copy(),
                            np.array([f.time_offset]),
                        ),
                    )
                )
            self.filter.update(T, cov6)  # pose, velocity, both biases (and the online calibration) learn
            self._count_lock()
            self.imu.R_ci = self.filter.T_ci[:3, :3].copy()
        else:
            self.filter.set_pose(T, cov6)

    def close_window(self) -> None:
        """Marginalise every clone of the sliding window (before an edge pose is fused or the filter is
        re-anchored); their landmarks stay as fixed points with the clones' marginal 1-σ."""
        if len(self.window):
            ids, sig = self.window.clear(self.filter)
            self.map.move(ids, self.map.lookup(ids)[1], sig)
        self.window.pts.keep(np.zeros(len(self.window.pts.ids), bool))

    def rollback_edge(self) -> bool:
        """Undo the last ``loss_rollback_frames`` edge-pose updates (called on the first frame after a loss):
        back to the filter state before them, then the IMU forward to the current frame.  As the target
        leaves the view the edge tracker's last poses degrade (fewer, then wrong edges) while they still
        pass the gate; the VIO should not carry their error out of view.  False if there is nothing to undo."""
        if not self._snaps or self._t_ns is None:
            return False
        t0, (R, p, v, ba, bg, P, T_ci, off) = self._snaps[0]
        self._snaps.clear()
        if t0 > self._t_ns:
            return False
        f = self.filter
        f.R, f.p, f.v, f.ba, f.bg, f.P = R.copy(), p.copy(), v.copy(), ba.copy(), bg.copy(), P.copy()
        f.set_extrinsic(T_ci[:3, :3], float(off[0]), T_ci[:3, 3])
        self.imu.R_ci = f.T_ci[:3, :3].copy()
        if self._t_ns > t0:
            iv = self.imu.integrate(t0, self._t_ns, f.bg, fallback_rate_cam=self._rate_cam)
            if iv.n_samples > 0 and len(iv.dts):
                f.propagate(iv.dts, iv.gyro_mid + f.bg, iv.accel_mid)
        return True

    def add_landmarks(self, T_slope_camera: F64, cov6: F64, *, metric: bool = True) -> None:
        """The landmark half of :meth:`anchor`: triangulate / ray cast this frame's features (after
        :meth:`track`) from the edge pose ``T_slope_camera`` with its covariance ``cov6``; ``metric``:
        the pose is an edge (metric) pose."""
        T = np.asarray(T_slope_camera, dtype=np.float64)
        if self._feats is not None:
            sig = float(np.sqrt(np.max(np.diag(cov6)[:3])))
            self.stats.new_landmarks = self.map.observe(self._feats.ids, self._feats.xy, T, sig, from_edge=metric)
            if self.geometry is not None:
                rot = float(np.sqrt(np.max(np.diag(cov6)[3:])))
                self.stats.new_landmarks += self._cast(self._feats, T, sig, rot, from_edge=metric, only_new=False)

    def _cast(
        self, feats: FrameFeatures, T: F64, pos_sigma: float, rot_sigma: float, *, from_edge: bool, only_new: bool
    ) -> int:
        """Ray cast the features onto the site model from pose ``T``; absolute landmarks with a 1-σ from the
        pose (position [m], rotation [rad]) and the pixel noise at the hit's depth and incidence."""
        assert self.geometry is not None
        ids, xy = feats.ids, feats.xy
        if only_new and len(ids):
            new = ~self.map.absolute_mask(ids)
            ids, xy = ids[new], xy[new]
        if len(ids) == 0:
            return 0
        X, depth, cos = self.geometry.points(T, xy)
        with np.errstate(invalid="ignore"):
            sig = np.sqrt(pos_sigma**2 + (depth * rot_sigma) ** 2 + (depth * self._pix_rad / np.maximum(cos, 0.1)) ** 2)
        return self.map.set_absolute(ids, X, sig, from_edge)

    # --- step 3b: visual update --------------------------------------------------------------------
    def visual_update(self) -> PnpResult | None:
        """PnP against the landmarks in view, EKF update, landmark triangulation from the VIO pose."""
        cfg = self.config
        feats = self._feats
        if feats is None or not self.filter.initialised:
            return None
        has, X, sig = self.map.lookup(feats.ids)
        absolute = self.map.absolute_mask(feats.ids) if self.geometry is not None else np.zeros(len(has), bool)
        if absolute.sum() >= cfg.pnp_min_landmarks:
            has = absolute  # ray-cast points only: triangulated ones from drifting VIO poses are far weaker
        self.stats.landmarks_in_view = int(has.sum())
        res: PnpResult | None = None
        if has.sum() >= cfg.pnp_min_landmarks and "DARK" not in self.stats.flags:
            res = solve_pnp(
                X[has],
                feats.xy[has],
                self.K_ideal,
                self.filter.T,
                reprojection_px=cfg.pnp_reprojection_px,
                iterations=cfg.pnp_iterations,
                pixel_sigma_px=cfg.pixel_sigma_px,
                min_points=cfg.pnp_min_landmarks,
            )
        if res is not None and res.ok:
            self.stats.pnp_inliers = int(res.inliers.sum())
            self.stats.pnp_rms_px = res.rms_px
            C = res.covariance.copy()
            s_lm = sig[has][res.inliers]
            depth = np.linalg.norm(X[has][res.inliers] - self.filter.p, axis=1)
            # landmark errors are shared by all inliers: they do not average out
            lm2 = float(np.median(s_lm) ** 2) if s_lm.size else 0.0
            rot_lm2 = float(np.median((s_lm / np.maximum(depth, 0.5)) ** 2)) if s_lm.size else 0.0
            C[:3, :3] += np.eye(3) * (lm2 + cfg.position_meas_floor_m**2)
            C[3:, 3:] += np.eye(3) * (rot_lm2 + np.deg2rad(cfg.rotation_meas_floor_deg) ** 2)
            # gate: reject a PnP pose wildly inconsistent with the prediction (Mahalanobis, 6 dof)
            d2 = self.filter.mahalanobis2(res.T_slope_camera, C)
            if np.isfinite(d2) and d2 < 40.0:
                idx = np.flatnonzero(has)  # the rows fed to the PnP (res.inliers is over them)
                if self._windowed:
                    # the inliers' reprojections, with the clones that placed them (online calibration considered)
                    inl = idx[res.inliers]
                    self.window.update(
                        self.filter,
                        feats.ids[inl],
                        feats.xy[inl],
                        X[inl],
                        sig[inl],
                        refine_calibration=cfg.window_refine_calibration,
                    )
                    self.imu.R_ci = self.filter.T_ci[:3, :3].copy()
                    self.map.move(self.window.pts.ids, self.window.points())
                else:
                    # PnP against the VIO's own landmarks: the online calibration is considered, not refined
                    self.filter.update(res.T_slope_camera, C, refine_calibration=False)
                if self.geometry is not None:
                    a = absolute[idx]
                    self.map.strike(feats.ids[idx[a]], ~res.inliers[a])
                    if self._windowed:
                        gone = feats.ids[idx[a]]
                        self.window.forget(gone[~self.map.absolute_mask(gone)])
            else:
                self.stats.flags.append("PNP_REJECTED")
                res = None
        else:
            self.stats.flags.append("NO_PNP")
            res = None
        cov = self.filter.pose_covariance
        sp = float(np.sqrt(np.max(np.diag(cov)[:3])))
        if self._windowed:
            if sp < cfg.cast_max_sigma_m:
                self.stats.new_landmarks += self._keyframe(feats, sp, float(np.sqrt(np.max(np.diag(cov)[3:]))))
        elif self.geometry is not None and sp < cfg.cast_max_sigma_m:
            sr = float(np.sqrt(np.max(np.diag(cov)[3:])))
            self.stats.new_landmarks += self._cast(feats, self.filter.T, sp, sr, from_edge=False, only_new=True)
        if sp < 0.25:
            self.stats.new_landmarks = self.map.observe(
                feats.ids, feats.xy, self.filter.T, sp, from_edge=False, allow_new=sp < 0.1
            )
        return res

    @property
    def _windowed(self) -> bool:
        """The sliding window is on (``window_size`` > 0 and a site mesh to cast onto)."""
        return self.config.window_size > 0 and self.geometry is not None

    def _keyframe(self, feats: FrameFeatures, pos_sigma: float, rot_sigma: float) -> int:
        """Sliding window: on a key frame (no clone yet, or fewer than ``window_keyframe_fraction`` of the
        tracks have a landmark, at least ``window_keyframe_min_frames`` after the last one) clone the pose
        (marginalising the oldest clone when the window is full) and ray cast the features without a
        landmark from it, anchored to the clone.  Returns the new landmarks."""
        cfg = self.config
        assert self.geometry is not None
        self._kf_age += 1
        ids, xy = feats.ids, feats.xy
        if len(ids) == 0:
            return 0
        new = ~self.map.absolute_mask(ids)
        frac = 1.0 - float(new.mean())
        due = len(self.window) == 0 or (
            self._kf_age >= cfg.window_keyframe_min_frames and frac < cfg.window_keyframe_fraction
        )
        if not due or not np.any(new):
            return 0
        if len(self.window) >= self.window.size:
            gone, gsig = self.window.marginalise(self.filter, 0)
            if cfg.window_recast:
                self.map.forget(gone)
                new |= np.isin(ids, gone)
            else:
                self.map.move(gone, self.map.lookup(gone)[1], gsig)
        X, depth, cos, nrm = self.geometry.points_normals(self.filter.T, xy[new])
        ok = np.all(np.isfinite(X), axis=1)
        key = self.window.augment(self.filter)
        self._kf_age = 0
        ids_n, X, depth, cos, nrm = ids[new][ok], X[ok], depth[ok], cos[ok], nrm[ok]
        pix = depth * self._pix_rad / np.maximum(cos, 0.1)
        # the map's 1-σ (PnP weighting, and the fixed point's when its clone is marginalised)
        sig = np.sqrt(pos_sigma**2 + (depth * rot_sigma) ** 2 + pix**2)
        n_new = self.map.set_absolute(ids_n, X, sig, False)
        self.window.add_points(key, ids_n, X, nrm, pix)
        return n_new

    def _count_lock(self) -> None:
        """Add the time since the previous edge fusion to :attr:`lock_s` (gaps over 0.5 s count as one frame)."""
        t = self._t_ns
        if t is None:
            return
        frame_s = 1.0 / self.config.camera_rate_hz
        if self._last_fuse_ns is not None and t > self._last_fuse_ns:
            dt = (t - self._last_fuse_ns) * 1e-9
            self.lock_s += dt if dt <= 0.5 else frame_s
        self._last_fuse_ns = t

    def _calibration_sigmas(self) -> tuple[float, float, float]:
        """The online calibration's 1-sigmas: rotation [deg] (worst axis), time offset [s], lever arm [m]."""
        d = np.diag(self.filter.P)
        return (
            float(np.rad2deg(np.sqrt(np.max(d[15:18])))),
            float(np.sqrt(d[18])),
            float(np.sqrt(np.max(d[19:22]))),
        )

    def calibration_progress(self) -> dict[str, bool]:
        """Which online-calibration quantities have converged (empty with refinement off): ``rotation`` and
        ``time_offset`` (1-sigma at a calibration file's :data:`CALIBRATED_ROTATION_SIGMA_DEG` /
        :data:`CALIBRATED_OFFSET_SIGMA_S`), ``lever_arm`` (1-sigma at ``calib_lever_arm_converged_sigma_m``;
        always true when that is 0) and ``lever_arm_timed_out`` (the lever arm has not converged after
        ``calib_converged_max_lock_s`` of lock: the motion did not excite it)."""
        if not self.filter.calibrate:
            return {}
        cfg = self.config
        rot, off, lev = self._calibration_sigmas()
        bound = cfg.calib_lever_arm_converged_sigma_m
        lever = bound <= 0.0 or lev <= bound
        return {
            "rotation": rot <= CALIBRATED_ROTATION_SIGMA_DEG,
            "time_offset": off <= CALIBRATED_OFFSET_SIGMA_S,
            "lever_arm": lever,
            "lever_arm_timed_out": not lever and self.lock_s >= cfg.calib_converged_max_lock_s,
        }

    def calibration_state(self) -> dict[str, float]:
        """The online calibration: rotation change from the configured extrinsic [deg], time offset [ms], lever-arm
        change [cm], their 1-sigma, the lock time [s] and the convergence flags (1 / 0; empty when online
        calibration is off).  :meth:`calibration_status` says the same in words."""
        f = self.filter
        if not f.calibrate:
            return {}
        R0 = self.config.T_camera_imu_matrix[:3, :3]
        rot, off, lev = self._calibration_sigmas()
        prog = self.calibration_progress()
        return {
            "calib_rotation_change_deg": float(np.rad2deg(np.linalg.norm(so3_log(f.T_ci[:3, :3] @ R0.T)))),
            "calib_rotation_sigma_deg": rot,
            "calib_time_offset_ms": f.time_offset * 1e3,
            "calib_time_offset_sigma_ms": off * 1e3,
            "calib_lever_arm_change_cm": float(np.linalg.norm(f.T_ci[:3, 3] - self.config.T_camera_imu_matrix[:3, 3]))
            * 100,
            "calib_lever_arm_sigma_cm": lev * 100,
            "calib_lock_s": self.lock_s,
            "calib_rotation_converged": float(prog["rotation"]),
            "calib_time_offset_converged": float(prog["time_offset"]),
            "calib_lever_arm_converged": float(prog["lever_arm"]),
            "calib_lever_arm_unobserved": float(prog["lever_arm_timed_out"]),
            "calib_converged": float(self.calibration_converged()),
        }

    def calibration_converged(self) -> bool:
        """The online refinement has brought the rotation and time-offset 1-sigmas down to a calibration file's
        priors (:data:`CALIBRATED_ROTATION_SIGMA_DEG`, :data:`CALIBRATED_OFFSET_SIGMA_S`) and the lever arm's to
        ``calib_lever_arm_converged_sigma_m`` (the lever arm converges far more slowly: after
        ``calib_converged_max_lock_s`` of lock it is no longer waited for, and :meth:`calibration_status` says it
        was not observed).  False with refinement off."""
        prog = self.calibration_progress()
        if not prog:
            return False
        return prog["rotation"] and prog["time_offset"] and (prog["lever_arm"] or prog["lever_arm_timed_out"])

    def calibration_status(self) -> str:
        """The online calibration in words, for the diagnostics and the field view: converged or not, which
        quantity is still unobserved and the motion that excites it (empty with refinement off;
        :func:`~rock_tracking.vio.calibration.describe_online_calibration` of :meth:`calibration_state`)."""
        return describe_online_calibration(self.calibration_state())

    def refined_config(self) -> VioConfig:
        """The configuration to restart the VIO from this refinement: the refined ``T_camera_imu`` and
        ``camera_time_offset_s``, with their current 1-sigmas as the ``online_*`` priors (clamped to the
        parameters' ranges).  It stays ``calibrated = False``: an online estimate is no calibration file."""
        cfg = self.config
        f = self.filter
        if not f.calibrate:
            return dataclasses.replace(cfg)
        sig = np.sqrt(np.maximum(np.diag(f.P)[15:], 0.0))
        out = dataclasses.replace(
            cfg,
            T_camera_imu=[float(v) for v in f.T_ci.ravel()],
            camera_time_offset_s=float(np.clip(f.time_offset, -0.5, 0.5)),
            online_rotation_sigma_deg=float(np.clip(np.rad2deg(np.max(sig[:3])), 0.01, 30.0)),
            online_time_offset_sigma_s=float(np.clip(sig[3], 1e-4, 0.2)),
            online_lever_arm_sigma_m=float(np.clip(np.max(sig[4:]), 1e-3, 0.5)),
            calibrated=False,
        )
        out.validate("VisualInertialOdometry.refined_config")
        return out

    def estimate(self, ok: bool = True) -> VioEstimate:
        """The current pose estimate with the frame's flags."""
        return VioEstimate(
            self.filter.T, self.filter.pose_covariance, ok and self.filter.initialised, list(self.stats.flags)
        )


def so3_rate(R: F64, dt: float) -> F64:
    """Mean angular rate [rad/s] of a rotation over dt [s]."""
    return so3_log(R) / dt if dt > 0 else np.zeros(3)
