"""KLT feature front end: gyro-aided pyramidal Lucas–Kanade tracking with forward–backward checks.

Works on a scaled grey image (``process_scale``) for speed; every position it returns
is in *full-resolution* pixels of the input image.  Each feature has a persistent
integer id (for the landmark map).  The gyro rotation between frames predicts where
each feature moves (the infinite homography ``K R_c1_c0 K⁻¹``), which keeps KLT
locked through fast pans.

Frame-to-frame KLT chaining lets a track slide by a fraction of a pixel per frame, which adds up
to pixels over seconds (and to centimetres of pose drift out of view).  With ``reference=True``
each track also keeps the frame it was detected in (its *reference*, at the input's full resolution,
or scaled down to ``reference_scale`` for large images) and its position there; after the
frame-to-frame step the position is re-estimated by KLT from that reference patch, at that
resolution, starting at the chained position.  The result replaces the chained one when
it lies within ``reference_max_px`` of it (a larger disagreement means the patch changed too
much: the chained position is kept).  The position then no longer accumulates the per-frame
error; a track stays tied to where it was first seen.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from rock_geometry.camera import PinholeCamera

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


def _area_scaled(gray: NDArray[np.uint8], scale: float) -> NDArray[np.uint8]:
    """``gray`` resized by ``scale`` (area interpolation; the input itself at 1)."""
    if scale == 1.0:
        return gray
    h, w = gray.shape
    size = (max(1, int(round(w * scale))), max(1, int(round(h * scale))))
    return np.asarray(cv2.resize(gray, size, interpolation=cv2.INTER_AREA), dtype=np.uint8)


class KltFrontEnd:
    """Tracks up to ``max_features`` corners from frame to frame (see the module docstring)."""

    def __init__(
        self,
        camera: PinholeCamera,
        *,
        max_features: int = 160,
        min_features: int = 90,
        quality: float = 0.005,
        min_distance_px: float = 14.0,
        window_px: int = 21,
        levels: int = 3,
        fb_max_px: float = 1.0,
        scale: float = 0.5,
        reference: bool = True,
        reference_max_px: float = 2.0,
        reference_levels: int = 1,
        reference_scale: float = 1.0,
        locked_reference_every: int = 1,
        locked_backward_every: int = 1,
    ) -> None:
        """``reference``: refine each track against the frame it was detected in (module docstring);
        ``reference_max_px``: largest accepted correction of that refinement [px, full resolution];
        ``reference_levels``: pyramid levels of the refinement (the chained position is a close guess);
        ``reference_scale``: image scale of the refinement (1 = full resolution; OpenCV's KLT computes the
        derivatives of the whole reference image on every call, so its cost grows with the image area);
        ``locked_reference_every`` / ``locked_backward_every``: while the pose comes from elsewhere (:attr:`locked`,
        the edge tracker holds the lock) run the reference refinement / the backward (forward–backward) check on
        only one call in this many (1 = every call; unlocked calls always run both)."""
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
        self.reference = bool(reference)
        self.reference_max = float(reference_max_px)
        self.reference_levels = int(reference_levels)
        if not 0.0 < float(reference_scale) <= 1.0:
            raise ValueError(f"reference_scale must be in (0, 1], got {reference_scale}")
        self.reference_scale = float(reference_scale)
        self._ref_of: NDArray[np.int64] = np.zeros(0, np.int64)  # reference frame number of each track
        self._ref_pts: NDArray[np.float32] = np.zeros((0, 2), np.float32)  # its position there (full-res px)
        self._refs: dict[int, NDArray[np.uint8]] = {}  # frame number -> its image at reference_scale
        self._frame = 0
        self.n_refined = 0  # tracks refined against their reference on the last frame
        self._crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03)
        if int(locked_reference_every) < 1 or int(locked_backward_every) < 1:
            raise ValueError(
                f"locked_reference_every {locked_reference_every} / locked_backward_every {locked_backward_every}"
                " must be >= 1"
            )
        self.locked_reference_every = int(locked_reference_every)
        self.locked_backward_every = int(locked_backward_every)
        #: the caller's pose for this call does not depend on these features (edge lock): the reduced work of
        #: ``locked_*_every`` applies; set before :meth:`process`
        self.locked = False
        self._locked_runs = 0  # calls in a row with ``locked`` set

    def reset(self) -> None:
        """Drop every track (e.g. after a long frame gap)."""
        self._prev = None
        self._pts = np.zeros((0, 2), np.float32)
        self._ids = np.zeros(0, np.int64)
        self._ref_of = np.zeros(0, np.int64)
        self._ref_pts = np.zeros((0, 2), np.float32)
        self._refs = {}

    def _refine(self, img_r: NDArray[np.uint8], full_shape: tuple[int, ...]) -> int:
        """Re-estimate the tracked positions from their reference frames (see the module docstring);
        ``img_r`` is this frame at ``reference_scale``, ``full_shape`` its input's (h, w).  Returns how many
        were replaced."""
        n = 0
        h, w = full_shape[:2]
        s = self.reference_scale
        for ref, img in self._refs.items():
            sel = np.flatnonzero(self._ref_of == ref)
            if len(sel) == 0 or ref == self._frame:
                continue
            guess = self._to_full(self._pts[sel])
            g_r = ((guess + 0.5) * s - 0.5).astype(np.float32)
            r_r = ((self._ref_pts[sel].astype(np.float64) + 0.5) * s - 0.5).astype(np.float32)
            p_r, st, _ = cv2.calcOpticalFlowPyrLK(
                img,
                img_r,
                r_r,
                g_r.copy(),
                winSize=self.win,
                maxLevel=self.reference_levels,
                criteria=self._crit,
                flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
            )
            p = (p_r.astype(np.float64) + 0.5) / s - 0.5
            ok = (st.ravel() == 1) & (np.linalg.norm(p - guess, axis=1) < self.reference_max)
            ok &= (p[:, 0] >= 1) & (p[:, 0] < w - 1) & (p[:, 1] >= 1) & (p[:, 1] < h - 1)
            self._pts[sel[ok]] = self._to_small(p[ok])
            n += int(ok.sum())
        return n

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
        small = _area_scaled(gray, self.scale)
        self._locked_runs = self._locked_runs + 1 if self.locked else 0
        k = self._locked_runs  # the first locked call runs everything, then one in every N
        do_ref = k == 0 or (k - 1) % self.locked_reference_every == 0
        do_back = k == 0 or (k - 1) % self.locked_backward_every == 0
        ref_img = _area_scaled(gray, self.reference_scale) if self.reference else None
        mean, std = (float(v[0, 0]) for v in cv2.meanStdDev(small))
        n_tracked = 0
        if self._prev is not None and len(self._pts):
            guess = self._predict(self._pts, R_c0_c1)
            nxt, st, _ = cv2.calcOpticalFlowPyrLK(
                self._prev,
                small,
                self._pts,
                guess.copy(),
                winSize=self.win,
                maxLevel=self.levels,
                criteria=self._crit,
                flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
            )
            h, w = small.shape
            keep = st.ravel() == 1
            if do_back:
                back, st2, _ = cv2.calcOpticalFlowPyrLK(
                    small,
                    self._prev,
                    nxt,
                    self._pts.copy(),
                    winSize=self.win,
                    maxLevel=self.levels,
                    criteria=self._crit,
                    flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
                )
                fb = np.linalg.norm(back - self._pts, axis=1)
                keep &= (st2.ravel() == 1) & (fb < self.fb_max)
            keep &= (nxt[:, 0] >= 1) & (nxt[:, 0] < w - 1) & (nxt[:, 1] >= 1) & (nxt[:, 1] < h - 1)
            self._pts = nxt[keep].astype(np.float32)
            self._ids = self._ids[keep]
            self._ref_of = self._ref_of[keep]
            self._ref_pts = self._ref_pts[keep]
            n_tracked = int(keep.sum())
        else:
            self._pts = np.zeros((0, 2), np.float32)
            self._ids = np.zeros(0, np.int64)
            self._ref_of = np.zeros(0, np.int64)
            self._ref_pts = np.zeros((0, 2), np.float32)
        self._frame += 1
        self.n_refined = self._refine(ref_img, gray.shape) if do_ref and ref_img is not None and len(self._pts) else 0
        n_new = 0
        if len(self._pts) < self.min_features:
            mask = np.full(small.shape, 255, np.uint8)
            r = max(1, int(round(self.min_distance * self.scale)))
            for u, v in self._pts:
                cv2.circle(mask, (int(u), int(v)), r, 0, -1)
            want = self.max_features - len(self._pts)
            new = cv2.goodFeaturesToTrack(
                small,
                maxCorners=want,
                qualityLevel=self.quality,
                minDistance=max(1.0, self.min_distance * self.scale),
                mask=mask,
                blockSize=5,
            )
            if new is not None and len(new):
                new_pts: NDArray[np.float32] = new.reshape(-1, 2).astype(np.float32)
                n_new = len(new_pts)
                self._pts = np.concatenate([self._pts, new_pts])
                self._ids = np.concatenate([self._ids, np.arange(self._next_id, self._next_id + n_new)])
                self._next_id += n_new
                self._ref_of = np.concatenate([self._ref_of, np.full(n_new, self._frame, np.int64)])
                self._ref_pts = np.concatenate([self._ref_pts, self._to_full(new_pts).astype(np.float32)])
        if ref_img is not None:
            live = set(np.unique(self._ref_of).tolist())
            self._refs = {k: v for k, v in self._refs.items() if k in live}
            if self._frame in live:
                # a copy: the caller may reuse its buffer
                self._refs[self._frame] = np.array(ref_img, dtype=np.uint8, copy=True)
        self._prev = small
        px = self._to_full(self._pts)
        xy = self.camera.undistort_points(px) if len(px) else np.zeros((0, 2))
        return FrameFeatures(self._ids.copy(), px, np.asarray(xy, dtype=np.float64), n_tracked, n_new, mean, std)
