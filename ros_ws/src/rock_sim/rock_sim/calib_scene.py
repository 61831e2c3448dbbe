"""Synthetic calibration recordings with a known truth (issue 24 tests and ``rockar bench calibration``).

- :class:`BoardRenderer`: a calibration board seen through a known plumb_bob camera, rendered by inverse
  mapping (pixel -> undistorted ray -> board plane -> board texture, 2 x 2 supersampled), with blur and noise:
  no site renderer;
- :func:`board_poses`: board poses spread over the image and tilted;
- :func:`calibration_recording`: a 30-60 s hand-waved tablet motion (``rock_sim.trajectory``), its IMU
  (``rock_sim.imu.synthesize_imu``) through a known extrinsic, and the camera poses stamped
  with a known time offset (with tracker-like noise).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from rock_geometry.camera import PinholeCamera
from rock_sim.imu import ImuData, ImuModel, ImuNoise, synthesize_imu
from rock_sim.trajectory import HandheldTrajectory, Keyframe, trajectory_from_keyframes
from rock_tracking.calib.camera import BoardSpec, board_image

#: the camera the board video is rendered through (plumb_bob, 640x480)
TRUE_K = np.array([[521.3, 0.0, 324.6], [0.0, 518.9, 236.2], [0.0, 0.0, 1.0]])
TRUE_D = np.array([-0.12, 0.06, 0.0008, -0.0006, 0.0])
SIZE = (640, 480)
PX_PER_SQUARE = 80


class BoardRenderer:
    """Renders ``spec`` at pose (R_camera_board, t) [m] through (K, D): pixel -> undistorted ray -> board plane
    -> board texture (bilinear), then a Gaussian blur and sensor noise."""

    def __init__(
        self, spec: BoardSpec, K: np.ndarray = TRUE_K, D: np.ndarray = TRUE_D, size: tuple[int, int] = SIZE
    ) -> None:
        self.spec, self.size = spec, size
        self.margin = PX_PER_SQUARE // 2
        self.texture = board_image(spec, PX_PER_SQUARE, self.margin).astype(np.float32)
        w, h = size
        uv = np.stack(np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64)), -1).reshape(-1, 2)
        cam = PinholeCamera(w, h, K, D)
        # 2 x 2 supersampling (pixel area integration): rays through the four quarter-pixel offsets
        self.rays = [
            np.column_stack([cam.undistort_points(uv + off), np.ones(len(uv))])
            for off in ((-0.25, -0.25), (0.25, -0.25), (-0.25, 0.25), (0.25, 0.25))
        ]

    def render(
        self, R: np.ndarray, t: np.ndarray, rng: np.random.Generator, blur_sigma: float = 0.8, noise_sigma: float = 2.0
    ) -> np.ndarray:
        n = R[:, 2]
        scale = PX_PER_SQUARE / self.spec.square_m
        img: NDArray[Any] = np.zeros((self.size[1], self.size[0]), np.float32)
        for rays in self.rays:
            s = (n @ t) / (rays @ n)
            Xb = (rays * s[:, None] - t) @ R  # R^T (Xc - t), board frame [m]
            mx = (Xb[:, 0] * scale - 0.5 + self.margin).astype(np.float32).reshape(self.size[1], self.size[0])
            my = (Xb[:, 1] * scale - 0.5 + self.margin).astype(np.float32).reshape(self.size[1], self.size[0])
            sub = cv2.remap(self.texture, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=120.0)
            sub[(s <= 0).reshape(sub.shape)] = 120.0
            img += 0.25 * sub
        if blur_sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), blur_sigma)
        img = img + rng.normal(0.0, noise_sigma, img.shape)
        out: NDArray[np.uint8] = np.clip(img, 0, 255).astype(np.uint8)
        return out


def board_poses(
    spec: BoardSpec, n: int, seed: int, K: np.ndarray = TRUE_K, size: tuple[int, int] = SIZE
) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` board poses spread over the image and tilted up to 40 deg (seeded)."""
    rng = np.random.default_rng(seed)
    bw, bh = spec.size_m
    centre_b = np.array([bw / 2, bh / 2, 0.0])
    tilts = [(0, 0), (30, 0), (-30, 0), (0, 30), (0, -30), (25, 25), (-25, 25), (25, -25), (-25, -25)]
    out = []
    for k in range(n):
        ax, ay = tilts[k % len(tilts)]
        ax_deg, ay_deg = ax + rng.uniform(-8, 8), ay + rng.uniform(-8, 8)
        R = Rotation.from_euler("xyz", [ax_deg, ay_deg, rng.uniform(-15, 15)], degrees=True).as_matrix()
        dist = rng.uniform(0.32, 0.5)
        # board centre aimed at a pixel spread over the image (a 3 x 3 pattern plus jitter)
        u = size[0] * (0.25 + 0.25 * ((k // 3) % 3)) + rng.uniform(-40, 40)
        v = size[1] * (0.25 + 0.25 * (k % 3)) + rng.uniform(-30, 30)
        ray = np.linalg.solve(K, [u, v, 1.0])
        c = ray / ray[2] * dist
        t = c - R @ centre_b
        out.append((R, t))
    return out


def excited_trajectory(
    seconds: float,
    seed: int,
    *,
    amplitude_deg: float = 30.0,
    offset_m: float = 0.12,
    hold_s: tuple[float, float] = (0.5, 0.9),
) -> HandheldTrajectory:
    """A tablet waved in front of a target: keyframes every ``hold_s`` seconds with pan / tilt / roll up to
    ``amplitude_deg`` and offsets up to ``offset_m`` (the motion ``rockar calibrate camera-imu`` asks for)."""
    rng = np.random.default_rng([seed, 24])
    T0 = np.eye(4)
    T0[:3, :3] = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], float)  # looking north, level
    T0[:3, 3] = [0.0, -4.0, 1.5]
    keys, t = [Keyframe(0.0)], 0.0
    while t < seconds:
        t = min(seconds, t + rng.uniform(*hold_s))
        keys.append(Keyframe(t, tuple(rng.uniform(-offset_m, offset_m, 3)), *rng.uniform(-1, 1, 3) * amplitude_deg))
    return trajectory_from_keyframes(T0, keys, seed=seed)


@dataclass
class CalibrationRecording:
    """A synthetic recording: pose image stamps (N,) [s], T_world_camera (N,4,4), the IMU, and the truth."""

    pose_stamps_s: np.ndarray
    T_world_camera: np.ndarray
    imu: ImuData
    T_camera_imu: np.ndarray
    time_offset_s: float


def calibration_recording(
    T_camera_imu: np.ndarray,
    time_offset_s: float,
    *,
    seconds: float = 40.0,
    seed: int = 0,
    rate_hz: float = 30.0,
    pose_noise_deg: float = 0.02,
    pose_noise_m: float = 0.001,
    noise: ImuNoise | None = None,
    trajectory: HandheldTrajectory | None = None,
) -> CalibrationRecording:
    """Poses at ``rate_hz`` (exposure times k / rate, stamped ``+ time_offset_s``) with tracker-like noise, and
    the 200 Hz IMU through ``T_camera_imu`` (tablet-grade noise, seeded)."""
    traj = trajectory or excited_trajectory(seconds, seed)
    imu = synthesize_imu(
        traj, ImuModel(T_camera_imu=np.asarray(T_camera_imu, float), noise=noise or ImuNoise()), seed=seed
    )
    rng = np.random.default_rng([seed, 25])
    t = np.arange(0.3, traj.duration - 0.3, 1.0 / rate_hz)
    T = traj.pose(t).copy()
    dR = Rotation.from_rotvec(rng.normal(0, np.deg2rad(pose_noise_deg), (len(t), 3))).as_matrix()
    T[:, :3, :3] = T[:, :3, :3] @ dR
    T[:, :3, 3] += rng.normal(0, pose_noise_m, (len(t), 3))
    return CalibrationRecording(t + time_offset_s, T, imu, np.asarray(T_camera_imu, float), float(time_offset_s))
