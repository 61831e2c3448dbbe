"""KLT feature front end: gyro-aided pyramidal Lucas–Kanade tracking with forward–backward checks.

Works on a scaled grey image (``process_scale``) for speed; every position it returns
is in *full-resolution* pixels of the input image.  Each feature has a persistent
integer id (for the landmark map).  The gyro rotation between frames predicts where
each feature moves (the infinite homography ``K R_c1_c0 K⁻¹``), which keeps KLT
locked through fast pans.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from rock_msgs_py.camera import PinholeCamera

__all__ = ["FrameFeatures", "KltFrontEnd"]

F64 = NDArray[np.float64]


@dataclass
class FrameFeatures:
    """Features of one frame: ``ids`` (N,) int64, ``px`` (N,2) full-resolution pixels, ``xy`` (N,2)
    undistorted normalised coordinates, ``n_tracked`` continued from the previous frame,
    ``n_new`` newly detected, image ``mean`` grey and ``texture`` (std of the grey)."""

    ids: NDArray[np.int64]
    px: F64
    xy: F64
    n_tracked: int
    n_new: int
    mean: float
    texture: float


class KltFrontEnd:
    """Tracks up to ``max_features`` corners from frame to frame (see the module docstring)."""

    def __init__(self, camera: PinholeCamera, *, max_features: int = 160, min_features: int = 90,
                 quality: float = 0.005, min_distance_px: float = 14.0, window_px: int = 21, levels: int = 3,
                 fb_max_px: float = 1.0, scale: float = 0.5) -> None:  # fmt: skip
        self.camera = camera
        self.max_features = int(max_features)
        self.min_features = int(min_features)
        self.quality = float(quality)
        self.min_distance = float(min_distance_px)
        self.win = (int(window_px), int(window_px))
        self.levels = int(levels)
        self.fb_max = float(fb_max_px)
        self.scale = float(scale)
        self._prev: NDArray[np.uint8] | None = None
        self._pts: NDArray[np.float32] = np.zeros((0, 2), np.float32)  # processing-resolution px
        self._ids: NDArray[np.int64] = np.zeros(0, np.int64)
        self._next_id = 0
        self._crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03)

    def reset(self) -> None:
        """Drop every track (e.g. after a long frame gap)."""
        self._prev = None
        self._pts = np.zeros((0, 2), np.float32)
        self._ids = np.zeros(0, np.int64)

    def _small(self, gray: NDArray[np.uint8]) -> NDArray[np.uint8]:
        if self.scale == 1.0:
            return gray
        h, w = gray.shape
        size = (int(round(w * self.scale)), int(round(h * self.scale)))
        return np.asarray(cv2.resize(gray, size, interpolation=cv2.INTER_AREA), dtype=np.uint8)

    def _to_full(self, pts: NDArray[np.float32]) -> F64:
        """Processing-resolution pixels -> full-resolution pixels (pixel centres kept consistent)."""
        return (pts.astype(np.float64) + 0.5) / self.scale - 0.5

    def _to_small(self, px: F64) -> NDArray[np.float32]:
        return ((px + 0.5) * self.scale - 0.5).astype(np.float32)

    def _predict(self, pts_small: NDArray[np.float32], R_c0_c1: F64 | None) -> NDArray[np.float32]:
        """Where the points should be after the camera rotated by ``R_c0_c1`` (rotation only)."""
        if R_c0_c1 is None or len(pts_small) == 0:
            return pts_small.copy()
        full = self._to_full(pts_small)
        xy = self.camera.undistort_points(full)
        rays = np.column_stack([xy, np.ones(len(xy))]) @ R_c0_c1  # = R_c1_c0 · ray (row vectors)
        ok = rays[:, 2] > 1e-3
        out = full.copy()
        if np.any(ok):
            out[ok] = self.camera.project(rays[ok] / rays[ok, 2:3])
        return self._to_small(out)

    def process(self, gray: NDArray[np.uint8], R_c0_c1: F64 | None = None) -> FrameFeatures:
        """Track the features into ``gray`` (full-resolution uint8) and top them up.

        ``R_c0_c1``: gyro rotation from the previous frame to this one (camera frame), or None.
        """
        small = self._small(gray)
        mean, std = (float(v[0, 0]) for v in cv2.meanStdDev(small))
        n_tracked = 0
        if self._prev is not None and len(self._pts):
            guess = self._predict(self._pts, R_c0_c1)
            nxt, st, _ = cv2.calcOpticalFlowPyrLK(self._prev, small, self._pts, guess.copy(), winSize=self.win,
                                                  maxLevel=self.levels, criteria=self._crit,
                                                  flags=cv2.OPTFLOW_USE_INITIAL_FLOW)  # fmt: skip
            back, st2, _ = cv2.calcOpticalFlowPyrLK(small, self._prev, nxt, self._pts.copy(), winSize=self.win,
                                                    maxLevel=self.levels, criteria=self._crit,
                                                    flags=cv2.OPTFLOW_USE_INITIAL_FLOW)  # fmt: skip
            fb = np.linalg.norm(back - self._pts, axis=1)
            h, w = small.shape
            keep = (st.ravel() == 1) & (st2.ravel() == 1) & (fb < self.fb_max)
            keep &= (nxt[:, 0] >= 1) & (nxt[:, 0] < w - 1) & (nxt[:, 1] >= 1) & (nxt[:, 1] < h - 1)
            self._pts = nxt[keep].astype(np.float32)
            self._ids = self._ids[keep]
            n_tracked = int(keep.sum())
        else:
            self._pts = np.zeros((0, 2), np.float32)
            self._ids = np.zeros(0, np.int64)
        n_new = 0
        if len(self._pts) < self.min_features:
            mask = np.full(small.shape, 255, np.uint8)
            r = max(1, int(round(self.min_distance * self.scale)))
            for u, v in self._pts:
                cv2.circle(mask, (int(u), int(v)), r, 0, -1)
            want = self.max_features - len(self._pts)
            new = cv2.goodFeaturesToTrack(small, maxCorners=want, qualityLevel=self.quality,
                                          minDistance=max(1.0, self.min_distance * self.scale), mask=mask,
                                          blockSize=5)  # fmt: skip
            if new is not None and len(new):
                new = new.reshape(-1, 2).astype(np.float32)
                n_new = len(new)
                self._pts = np.concatenate([self._pts, new])
                self._ids = np.concatenate([self._ids, np.arange(self._next_id, self._next_id + n_new)])
                self._next_id += n_new
        self._prev = small
        px = self._to_full(self._pts)
        xy = self.camera.undistort_points(px) if len(px) else np.zeros((0, 2))
        return FrameFeatures(self._ids.copy(), px, np.asarray(xy, dtype=np.float64), n_tracked, n_new, mean, std)
