"""The edge tracker: coarse-to-fine moving edges + robust pose, inlier ratio, init / tracking / lost states.

``EdgeTracker(template, camera, config).process(gray, stamp_ns, predicted_T_slope_camera)``
returns a :class:`TrackResult` per frame.  Inside, the pose is ``T_camera_slope``
(left increments in the camera frame, see :mod:`.robust`); results carry
``T_slope_camera`` (maps camera_optical into slope) and its covariance.

Inlier ratio (paper §3.1): the share of the projected, visible model-edge sites (in the
image and not occluded) that are matched to an image edge and kept by the robust fit
at full resolution.

States (paper §2.3 and fig. 9): WAITING_FOR_INIT projects the template at its predefined
initial pose and lets the estimate converge from there; when the inlier ratio stays
``>= init_inlier_ratio`` for ``init_frames`` frames the tracker is TRACKING; it is LOST
when the ratio stays below ``tracking_inlier_ratio`` for ``lost_frames`` frames or the
pose jumps implausibly.  LOST re-acquires like WAITING_FOR_INIT, anchored at the
predicted pose (VIO) when given — alternating with the predefined initial pose while no
candidate is promising — else the last tracked pose, then the initial pose.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from rock_geometry.camera import PinholeCamera
from rock_geometry.errors import ConfigError, ConversionError
from rock_geometry.pose import invert, so3_log
from rock_msgs_py.contract import TrackerState
from rock_tracking.tracker.config import TrackerConfig
from rock_tracking.tracker.fused import (
    OCCLUSION_REFRESH_FRACTION,
    GrayLevel,
    OcclusionCache,
    StageBuffers,
    fit_stage_nb,
    gray_pyramid,
    sample_sites_nb,
    search_edges_nb,
)
from rock_tracking.tracker.moving_edges import GradientLevel, SiteState, pyramid_camera
from rock_tracking.tracker.projection import (
    OcclusionTester,
    TrackerModel,
    _field_radius2,
    _view_bounds,
    as_camera,
    merge_duplicate_edges,
    project_edges,
)
from rock_tracking.tracker.robust import AITKEN_RHO_MAX, camera_vector
from rock_tracking.tracker.supervisor import Measurement, TrackerSupervisor

F64 = NDArray[np.float64]

_Z_NEAR = 0.05  # m: model edges are clipped to this depth (projection.sample_sites' default)
_LM_LAMBDA, _STOP_PX, _MAX_STEP = 1e-3, 0.01, 0.5  # robust.fit_pose's defaults
#: IRLS stop on a coarse pyramid level [level px]: its pose only seeds the next level's search (a window of
#: ``search_range_px``), so converging it to a hundredth of a pixel buys nothing the next level keeps
COARSE_STOP_PX = 0.05
#: grey levels added to the grey level that divides a gradient in the log-contrast pairing test
#: (``line_pair_contrast: log``): keeps the sensor's dark noise from reading as a strong log-gradient
PAIR_LOG_EPS = 2.0
_GRAD_SCALE = GradientLevel.grad_scale  # raw Sobel 3x3 -> grey levels / px
_OK, _OUTLIER = int(SiteState.OK), int(SiteState.OUTLIER)  # plain ints: enum look-ups cost in the frame loop
_SITE_COUNT_KEYS = tuple((s.name.lower(), int(s)) for s in SiteState)  # TrackResult.counts


def search_rule_args(cfg: TrackerConfig, level: int, tracking: bool = True) -> tuple[float, float, float, bool]:
    """:func:`.fused.search_edges_nb`'s peak-picking and line-pair arguments on pyramid ``level``.

    An acquisition stage above level 0 takes ``acquisition_nearest_ratio`` where it is set (an experiment:
    there the prediction is the anchor pose, not the last frame's).
    """
    acq = cfg.acquisition_nearest_ratio
    return (
        acq if acq > 0 and not tracking and level > 0 else cfg.peak_nearest_ratio,
        cfg.line_pair_px * 0.5**level,
        cfg.line_pair_ratio,
        cfg.line_pair_polarity == "dark",
    )


def _new_rule(cfg: TrackerConfig, tracking: bool) -> bool:
    """Whether a stage uses the climb and the log-contrast pairs (tracking stages; acquisition ones if allowed)."""
    return tracking or not cfg.acquisition_plain_search


def search_mode_args(cfg: TrackerConfig, tracking: bool = True) -> tuple[float]:
    """:func:`.fused.search_edges_nb`'s ``pair_log_eps`` (0: line pairs compared in grey levels)."""
    return (PAIR_LOG_EPS if cfg.line_pair_contrast == "log" and _new_rule(cfg, tracking) else 0.0,)


def search_peak_args(cfg: TrackerConfig, tracking: bool = True) -> tuple[bool]:
    """:func:`.fused.search_edges_nb`'s ``climb``."""
    return (cfg.peak_climb and _new_rule(cfg, tracking),)


def site_step(sample_step_px: float, level: int) -> float:
    """Site spacing [level px] on pyramid ``level``: ``sample_step_px`` full-resolution pixels, at least 3 level px.

    (Spacing the coarse sites ``sample_step_px`` level px apart, half as many, cost accuracy: with the
    nearest-peak rule the full-resolution search picks its candidates around the coarse pose.)
    """
    return max(sample_step_px * 0.5**level, 3.0)


def stop_px(level: int) -> float:
    """IRLS stop threshold [level px] of a stage on pyramid ``level`` (:data:`COARSE_STOP_PX` above level 0)."""
    return COARSE_STOP_PX if level > 0 else _STOP_PX


@dataclass(frozen=True)
class _LevelCamera:
    """A pyramid level's camera, its kernel vector, normalised view bounds and field radius²."""

    camera: PinholeCamera
    vec: F64
    bounds: F64
    rmax2: float


@dataclass(frozen=True)
class _EdgeSet:
    """The model edges one kind of stage samples, with their occlusion cache and the kernels' arguments."""

    segments: F64
    face_normals: F64
    occ_cache: OcclusionCache | None
    occ_args: tuple[NDArray[Any], NDArray[Any], NDArray[Any], NDArray[Any]]
    centroid: F64
    weight: F64

    @classmethod
    def of(cls, model: TrackerModel, occ: OcclusionTester | None) -> _EdgeSet:
        cache = OcclusionCache(model, occ) if occ is not None else None
        if cache is None:  # the kernels' occlusion arguments, unused
            m = model.n_edges
            args: tuple[NDArray[Any], NDArray[Any], NDArray[Any], NDArray[Any]] = (
                np.zeros(1, np.uint8),
                np.zeros(m + 1, np.int64),
                np.zeros((m, 3)),
                np.zeros(m, np.uint8),
            )
        else:
            args = (cache.occ, cache.start, cache.centers, cache.stale)
        centroid = model.segments.reshape(-1, 3).mean(axis=0)
        return cls(model.segments, model.face_normals, cache, args, centroid, model.edge_weight)


@dataclass
class TrackResult:
    """One frame's outcome.

    ``T_slope_camera`` (4, 4): the estimate (only trustworthy when ``state`` is
    TRACKING); ``covariance`` (6, 6): of (x, y, z, rot x, rot y, rot z) of
    ``T_slope_camera`` in the slope frame [m², rad²], ROS PoseWithCovariance order;
    ``inlier_ratio`` in [0, 1]; ``n_sites`` visible sites (the ratio's denominator),
    ``n_ok`` inliers; ``iterations`` Gauss–Newton iterations over all levels; ``ms`` core
    time; ``site_states`` (N,) :class:`SiteState` codes and ``site_uv`` (N, 2) [px] of the
    full-resolution sites; ``reason`` a short text for the state change (or "").
    """

    state: TrackerState
    T_slope_camera: F64
    covariance: F64
    inlier_ratio: float
    n_sites: int
    n_ok: int
    iterations: int
    ms: float
    site_states: NDArray[np.int8]
    site_uv: F64
    stamp_ns: int = 0
    reason: str = ""
    residual_px: float = float("nan")
    counts: dict[str, int] = field(default_factory=dict)
    cpu_ms: float = float("nan")  #: CPU time of this thread for the frame (insensitive to other processes)


def to_gray(image: NDArray[Any], source: str = "image", out: NDArray[np.uint8] | None = None) -> NDArray[np.uint8]:
    """(H, W) uint8 grey from mono8 / mono16 / float / RGB / RGBA arrays; ConversionError otherwise.

    ``out``: a (H, W) uint8 buffer the RGB conversion writes into (no per-frame allocation) when it fits.
    """
    a = np.asarray(image)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if a.ndim == 3 and a.shape[2] in (3, 4):
        if a.dtype == np.uint8:
            src = np.ascontiguousarray(a[:, :, :3])
            fits = out is not None and out.shape == a.shape[:2]
            a = cv2.cvtColor(src, cv2.COLOR_RGB2GRAY, dst=out) if fits else cv2.cvtColor(src, cv2.COLOR_RGB2GRAY)
        else:
            a = a[:, :, :3].astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)
    if a.ndim != 2 or a.size == 0:
        raise ConversionError(f"{source}: expected a grey (H, W) or colour (H, W, 3) image, got shape {a.shape}")
    if a.dtype == np.uint8:
        return a
    if a.dtype == np.uint16:
        return (a >> 8).astype(np.uint8)
    if np.issubdtype(a.dtype, np.floating):
        scale = 255.0 if float(np.nanmax(a)) <= 1.0 else 1.0
        return np.asarray(np.clip(np.nan_to_num(a) * scale, 0, 255), dtype=np.uint8)
    raise ConversionError(f"{source}: unsupported image dtype {a.dtype}; send mono8 / rgb8 / bgr8 / mono16")


def _rigid_inverse(T: F64) -> F64:
    """Inverse of a rigid 4x4 transform (the tracker's own poses: no validation)."""
    out = np.eye(4)
    R = T[:3, :3]
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


def _cov_to_slope(cov_xi: F64, T_slope_camera: F64) -> F64:
    """Covariance of the camera-frame left increment of T_camera_slope -> (position, rotation) in slope.

    T_camera_slope <- exp(xi) T_camera_slope  is  T_slope_camera <- T_slope_camera exp(-xi):
    the position moves by -R v and the rotation by -R w (R = rotation of T_slope_camera).
    """
    R = T_slope_camera[:3, :3]
    M = np.zeros((6, 6))
    M[:3, :3] = R
    M[3:, 3:] = R
    return M @ cov_xi @ M.T


class EdgeTracker:
    """Model-based edge tracker for one template (see the module docstring).

    ``template``: an ``EdgeTemplate``, a template dict or a :class:`TrackerModel`;
    ``camera``: a :class:`PinholeCamera` (or None to use the template's camera);
    ``config``: :class:`TrackerConfig` (defaults if None).
    """

    def __init__(
        self, template: Any, camera: PinholeCamera | dict[str, Any] | None = None, config: TrackerConfig | None = None
    ) -> None:
        self.model = TrackerModel.from_template(template)
        self.config = config or TrackerConfig()
        cam = camera if camera is not None else self.model.camera
        if cam is None:
            raise ConfigError(f"{self.model.source}: no camera given and the template has none; pass camera_info")
        self.set_camera(as_camera(cam))
        self._occ: OcclusionTester | None = None
        if self.config.use_occlusion and self.model.patch_faces is not None:
            self._occ = OcclusionTester(self.model.patch_vertices, self.model.patch_faces)  # type: ignore[arg-type]
        # tracking stages: every model edge once; acquisition stages: the template's own edge list (a template
        # that lists an edge once per adjacent face counts it twice there, as init_inlier_ratio was set with)
        self._track_edges = _EdgeSet.of(self.model, self._occ)
        listed = self.model.listed
        self._acq_edges = self._track_edges if listed is None else _EdgeSet.of(listed, self._occ)
        tc, ac = self._track_edges.occ_cache, self._acq_edges.occ_cache
        if listed is not None and tc is not None and ac is not None:
            # the tracking edges are the listed ones' first copies: their cells start from the acquisition's casts
            tc.follow(ac, merge_duplicate_edges(listed.segments, listed.face_normals)[0])
        n_listed = self.model.n_edges if listed is None else listed.n_edges
        self._buf = StageBuffers(
            min(n_listed * self.config.max_sites_per_edge, 4096), self.config.acquisition_hypotheses
        )
        self.T_cs_init = invert(self.model.T_slope_camera_init)
        self.supervisor = TrackerSupervisor(self.config, self.T_cs_init)
        self.frames = 0

    # --- state -------------------------------------------------------------------------------------
    def set_camera(self, camera: PinholeCamera) -> None:
        """Use new intrinsics (e.g. from camera_info); pyramid cameras are rebuilt lazily."""
        self.camera = camera
        self._cams: dict[int, PinholeCamera] = {0: camera}
        self._level_cams: dict[int, _LevelCamera] = {}
        self._gray_out = np.empty((camera.height, camera.width), np.uint8)  # per-frame images, reused
        self._pyr_out: dict[int, NDArray[np.uint8]] = {}

    def _cam(self, level: int) -> PinholeCamera:
        if level not in self._cams:
            self._cams[level] = pyramid_camera(self.camera, level)
        return self._cams[level]

    def _levels(self, wanted: int) -> int:
        """Pyramid levels actually used: at most ``wanted``, coarsest level >= min_level_width_px wide."""
        n = 1
        while n < wanted and self.camera.width * 0.5**n >= self.config.min_level_width_px:
            n += 1
        return n

    def reset(self, T_slope_camera: F64 | None = None) -> None:
        """Back to WAITING_FOR_INIT at the predefined pose (or at ``T_slope_camera``)."""
        self.supervisor.reset(T_slope_camera)
        self.frames = 0

    @property
    def state(self) -> TrackerState:
        """The supervisor's state (WAITING_FOR_INIT / TRACKING / LOST)."""
        return self.supervisor.state

    # --- one frame --------------------------------------------------------------------------------
    def _stages(self, tracking: bool) -> list[tuple[int, int]]:
        """(pyramid level, search half-length [px]) per stage, coarse to fine."""
        cfg = self.config
        if tracking:
            n_levels = self._levels(cfg.pyramid_levels)
            stages = [(lev, cfg.search_range_px) for lev in range(n_levels - 1, -1, -1)]
        else:
            n_levels = self._levels(cfg.init_pyramid_levels)
            stages = [(lev, cfg.init_search_range_px) for lev in range(n_levels - 1, -1, -1)]
            stages.append((0, cfg.search_range_px))  # verify at full resolution with the tracking range
        return stages + [(0, cfg.refine_range_px)] * cfg.refine_passes

    def _level_camera(self, level: int) -> _LevelCamera:
        """Camera of a pyramid level with what the kernels need from it, computed once per calibration."""
        lc = self._level_cams.get(level)
        if lc is None:
            cam = self._cam(level)
            lc = _LevelCamera(cam, camera_vector(cam), _view_bounds(cam), _field_radius2(cam))
            self._level_cams[level] = lc
        return lc

    def _hypotheses(self, lev: int, tracking: bool) -> bool:
        """Whether a stage keeps several hypotheses per site (the acquisition's coarser levels, if set)."""
        return not tracking and lev > 0 and self.config.acquisition_hypotheses > 1

    def _search(self, level: GrayLevel, n: int, search_range: int, cos_t: float, lev: int, tracking: bool) -> int:
        """The moving-edge search kernel on the first ``n`` sites of the buffers; returns the matched count."""
        cfg = self.config
        buf = self._buf
        hyp = self._hypotheses(lev, tracking)
        return int(
            search_edges_nb(
                level.src,
                _GRAD_SCALE,
                n,
                buf.uv,
                buf.normal,
                buf.state,
                search_range,
                self._contrast,
                cos_t,
                *search_rule_args(cfg, lev, tracking),
                buf.x,
                buf.offset,
                buf.strength,
                *search_mode_args(cfg, tracking),
                buf.flags,
                *search_peak_args(cfg, tracking),
                *((buf.cand, buf.ncand, cfg.peak_nearest_ratio) if hyp else ()),
            )
        )

    def _frame_levels(self, gray: NDArray[np.uint8], n_levels: int) -> list[GrayLevel]:
        """The frame's grey pyramid (reused buffers) and, from it, the frame's contrast threshold."""
        cfg = self.config
        levels = gray_pyramid(gray, n_levels, cfg.blur_sigma_px, self._pyr_out)
        self._contrast = cfg.contrast_threshold
        if cfg.contrast_reference_std > 0:
            std = float(cv2.meanStdDev(levels[min(1, len(levels) - 1)].gray)[1][0, 0])
            self._contrast = max(cfg.contrast_floor, cfg.contrast_threshold * std / cfg.contrast_reference_std)
        return levels

    def _measure(
        self,
        levels: list[Any] | Callable[[], list[Any]],
        T_start: F64,
        stages: list[tuple[int, int]],
        tracking: bool = True,
    ) -> Measurement:
        """Run the (level, search range) stages coarse to fine; the last stage gives the inlier ratio.

        Each stage is three compiled kernels on preallocated buffers (:mod:`.fused`); the buffers grow
        (doubling) only when a pose shows more sites than they hold.  ``levels``: the pyramid, or a
        function that builds it, called when a stage first has sites to search (a frame that sees no
        model edge builds no pyramid).  ``tracking``: the tracking stages: Aitken steps in the IRLS (the
        acquisition stages start far from the solution, where the iteration is not yet in its linear regime);
        it also selects the edges: every model edge once while tracking, the template's own list while acquiring
        (:attr:`.TrackerModel.listed`).
        """
        cfg = self.config
        T = np.array(T_start, dtype=np.float64)  # a copy: the kernels write the pose buffers
        T_next = np.empty((4, 4))
        cov = np.empty((6, 6))
        iters = 0
        n, n_vis, n_ok, resid, fit_ok = 0, 0, 0, float("nan"), False
        buf = self._buf
        edges = self._track_edges if tracking else self._acq_edges
        occ = edges.occ_cache
        cos_t = math.cos(math.radians(cfg.normal_threshold_deg))
        min_fit = max(12, cfg.min_sites // 2)
        for si, (lev, search_range) in enumerate(stages):
            lc = self._level_camera(lev)
            step = site_step(cfg.sample_step_px, lev)
            R = np.ascontiguousarray(T[:3, :3])
            t = np.ascontiguousarray(T[:3, 3])
            while True:
                n = sample_sites_nb(
                    edges.segments,
                    edges.face_normals,
                    R,
                    t,
                    lc.vec,
                    lc.camera.min_depth,
                    lc.camera.width,
                    lc.camera.height,
                    lc.bounds,
                    _Z_NEAR,
                    step,
                    search_range + 2.0,
                    cfg.max_sites_per_edge,
                    lc.rmax2,
                    occ is not None,
                    *edges.occ_args,
                    OCCLUSION_REFRESH_FRACTION,
                    edges.centroid,
                    buf.P,
                    buf.Q,
                    buf.edge,
                    buf.uv,
                    buf.normal,
                    buf.state,
                )
                if n >= buf.capacity:
                    self._buf = buf = StageBuffers(2 * buf.capacity, cfg.acquisition_hypotheses)
                elif occ is not None and occ.stale.any():
                    occ.refresh(-R.T @ t)  # then sample again with the fresh cells
                else:
                    break
            if n == 0:  # nothing to search on this level (nor, then, to build a pyramid for)
                matched = 0
            else:
                if callable(levels):
                    levels = levels()
                matched = self._search(levels[lev], n, search_range, cos_t, lev, tracking)
            last = si == len(stages) - 1
            if matched < min_fit:  # no fit (and no robust-solve kernel: a blank frame never compiles it)
                if last:
                    st = buf.state[:n]
                    st[st == _OK] = _OUTLIER
                    n_vis, n_ok, resid, fit_ok = int(np.count_nonzero(st <= _OUTLIER)), 0, np.nan, False
                    cov[:] = np.nan
                continue
            hyp = self._hypotheses(lev, tracking)
            it, ok, nv, nk, rms = fit_stage_nb(
                T,
                n,
                buf.P,
                buf.Q,
                buf.x,
                buf.state,
                buf.edge,
                edges.weight,
                lc.vec,
                lc.camera.min_depth,
                cfg.acquisition_hypothesis_iterations if hyp else cfg.max_iterations,
                cfg.sigma_min_px,
                _LM_LAMBDA,
                stop_px(lev),
                _MAX_STEP,
                AITKEN_RHO_MAX if tracking else 0.0,
                min_fit,
                1.5 * search_range + 1.0,
                last,
                cfg.outlier_weight,
                cfg.inlier_max_px,
                cfg.min_sites,
                buf.work,
                buf.resid,
                buf.weight,
                T_next,
                cov,
                *((buf.cand, buf.ncand, buf.normal, buf.uv) if hyp else ()),
            )
            iters += it
            T, T_next = T_next, T
            if last:
                n_vis, n_ok, resid, fit_ok = nv, nk, rms, ok
        ratio = n_ok / n_vis if n_vis >= cfg.min_sites else 0.0
        states = buf.state[:n].copy()
        uv = buf.uv[:n].copy()
        return Measurement(T, cov, ratio, n_vis, n_ok, iters, states, uv, resid, fit_ok)

    def process(
        self, gray_image: NDArray[Any], stamp_ns: int = 0, predicted_T_slope_camera: F64 | None = None
    ) -> TrackResult:
        """Track one frame (grey or colour, the camera's size) and update the state machine.

        ``predicted_T_slope_camera``: an external prediction (VIO) used to re-acquire when
        not TRACKING.
        """
        # the CPU clock first and last, outside the wall-clock window: reading it is a system call, at which
        # a loaded machine often switches to another process for milliseconds (the wall time would carry that)
        c0 = time.thread_time()
        t0 = time.perf_counter()
        img = np.asarray(gray_image)
        if img.ndim == 3 and img.shape[2] in (3, 4) and img.dtype == np.uint8:
            shape = img.shape[:2]  # 8-bit colour: converted to grey only if a stage has sites to search
        else:
            img = to_gray(img)
            shape = img.shape
        if shape != (self.camera.height, self.camera.width):
            raise ConfigError(
                f"image is {shape[1]}x{shape[0]} but the camera model is "
                f"{self.camera.width}x{self.camera.height}; send matching camera_info or rescale"
            )
        pred = None
        if predicted_T_slope_camera is not None:
            P = np.asarray(predicted_T_slope_camera, dtype=np.float64)
            if P.shape == (4, 4) and np.all(np.isfinite(P)):
                pred = invert(P)
        plan = self.supervisor.plan(pred)
        stages = self._stages(plan.tracking)
        n_levels = stages[0][0] + 1
        levels = lambda: self._frame_levels(to_gray(img, out=self._gray_out), n_levels)  # noqa: E731 - built lazily
        m = self._measure(levels, plan.T_start, stages, plan.tracking)
        verdict = self.supervisor.update(plan, m)
        if not plan.tracking and self._track_edges is not self._acq_edges and self._track_edges.occ_cache is not None:
            self._track_edges.occ_cache.sync()  # the first tracking frame finds the cells cast while acquiring
        T_sc = _rigid_inverse(verdict.T_camera_slope)
        self.frames += 1
        states = m.site_states
        hist = np.bincount(states.astype(np.intp), minlength=len(SiteState))
        counts = {name: int(hist[code]) for name, code in _SITE_COUNT_KEYS}
        cov = m.covariance
        cov_s = _cov_to_slope(cov, T_sc) if np.all(np.isfinite(cov)) else np.full((6, 6), np.nan)
        ms = (time.perf_counter() - t0) * 1e3
        cpu_ms = (time.thread_time() - c0) * 1e3
        return TrackResult(
            state=verdict.state,
            T_slope_camera=T_sc,
            covariance=cov_s,
            inlier_ratio=float(m.inlier_ratio),
            n_sites=m.n_visible,
            n_ok=m.n_ok,
            iterations=m.iterations,
            ms=ms,
            site_states=states,
            site_uv=m.site_uv,
            stamp_ns=int(stamp_ns),
            reason=verdict.reason,
            residual_px=m.residual_px,
            counts=counts,
            cpu_ms=cpu_ms,
        )

    # --- debug view -----------------------------------------------------------------------------
    def guide_text(self, result: TrackResult) -> list[str]:
        """How to move the camera to reach the predefined initial pose (from the current estimate)."""
        T_est = result.T_slope_camera
        T_init = self.model.T_slope_camera_init
        c_init_in_cam = invert(T_est) @ np.append(T_init[:3, 3], 1.0)
        d = c_init_in_cam[:3]
        lines = ["align the cyan outline with the rock edges"]
        moves = []
        for val, pos, neg in ((d[0], "right", "left"), (d[1], "down", "up"), (d[2], "forward", "back")):
            if abs(val) > 0.1:
                moves.append(f"move {pos if val > 0 else neg} {abs(val):.1f} m")
        w = so3_log(T_est[:3, :3].T @ T_init[:3, :3])
        for val, pos, neg in ((w[1], "pan right", "pan left"), (w[0], "tilt down", "tilt up")):
            if abs(np.rad2deg(val)) > 2.0:
                moves.append(f"{pos if val > 0 else neg} {abs(np.rad2deg(val)):.0f} deg")
        return lines + (moves or ["hold still"])

    def draw_debug(self, image: NDArray[Any], result: TrackResult) -> NDArray[np.uint8]:
        """BGR debug image: sites coloured by state, the projected model, state text and (not tracking) the guide."""
        img = np.asarray(image)
        if img.ndim == 2:
            out = cv2.cvtColor(img.astype(np.uint8), cv2.COLOR_GRAY2BGR)
        else:
            out = np.ascontiguousarray(img[:, :, :3][:, :, ::-1]).astype(np.uint8)
        T_cs = invert(result.T_slope_camera)
        if result.state != TrackerState.TRACKING:
            for pl in project_edges(self.model, self.camera, self.T_cs_init):
                cv2.polylines(out, [np.round(pl).astype(np.int32)], False, (255, 255, 0), 1, cv2.LINE_AA)
        for pl in project_edges(self.model, self.camera, T_cs):
            cv2.polylines(out, [np.round(pl).astype(np.int32)], False, (0, 200, 0), 1, cv2.LINE_AA)
        colours = {
            SiteState.OK: (0, 255, 0),
            SiteState.NO_CONTRAST: (0, 0, 255),
            SiteState.THRESHOLD: (0, 165, 255),
            SiteState.OUTLIER: (255, 0, 255),
            SiteState.OCCLUDED: (128, 128, 128),
        }
        for s, col in colours.items():
            for u, v in result.site_uv[result.site_states == s]:
                cv2.circle(out, (int(round(u)), int(round(v))), 2, col, -1)
        text = [
            f"{result.state.value}  inliers {result.inlier_ratio:.2f} ({result.n_ok}/{result.n_sites})  "
            f"{result.ms:.1f} ms"
        ]
        if result.state != TrackerState.TRACKING:
            text += self.guide_text(result)
        for i, line in enumerate(text):
            cv2.putText(out, line, (8, 18 + 16 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
            cv2.putText(out, line, (8, 18 + 16 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        return np.asarray(out, dtype=np.uint8)
