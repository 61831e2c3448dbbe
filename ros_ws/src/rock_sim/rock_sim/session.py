"""Synthetic field sessions: trajectory + rendered camera + IMU + ground truth → rosbag2 MCAP (issue 3 §1, §4).

:class:`SyntheticSession` ties a site (mesh renderer, camera intrinsics, the
predefined initial pose and the Tracking Initialization Rectangle) to a
scenario trajectory (:mod:`rock_sim.trajectory`) and the IMU model
(:mod:`rock_sim.imu`).  Both the bag writer here (``rockar sim
session``) and the live synthetic sources of ``camera_imu_ingest`` use it,
so a recorded and a live synthetic session are the same data.

Clocks and stamps
-----------------
True time ``t`` [s] runs from 0 at the start of the trajectory.  Stamps are
``start_time_ns + t`` on the IMU clock:

- IMU sample k: true time ``k / rate_imu``; stamp = true time.
- Camera frame i: exposure (true) time ``i / rate_cam``; the image, its
  camera_info and its ground-truth pose are stamped
  ``exposure + camera_time_offset_s`` (default +12 ms, see
  :data:`rock_sim.imu.DEFAULT_CAMERA_TIME_OFFSET_S`): the ground truth
  is the pose *at exposure*, stamped like its image.
- Log time in the bag = header stamp (messages are written in stamp order).

Field camera (issue 23 §3)
--------------------------
With ``SessionConfig.field`` set, a frame goes through
:func:`rock_sim.camera_effects.render_field_frame` instead of the plain renderer: the sun of
``sun_utc`` at (``latitude_deg``, ``longitude_deg``) with cast shadows, rolling shutter, motion blur
sampled along the trajectory over the exposure time of the light level, lens distortion (the
``camera_info`` carries it), vignetting, auto-exposure and sensor noise.  Frame ``i``'s time is the
mid-exposure of its middle row, so the ground-truth pose is the pose at the image centre's exposure.
Auto-exposure has state: render the frames in order (as :func:`write_session_bag` does).

Model frame
-----------
``SessionConfig.T_model_true`` (a 4x4 similarity ``p_model = s R p_true + t``, e.g. a survey's
georeferencing error) expresses the ground-truth pose in the frame of the office's model: the pose
a perfect tracker registered to that model reports.  Rendering always uses the true pose.

Determinism: the trajectory, the IMU noise and the per-frame render noise
(``default_rng([seed, 31337, frame_index])``) depend only on the seed, and the
bag is written with size-only chunking, so the same arguments give the same
messages in the same order.  (The raw CDR bytes can still differ in alignment
padding, which ``rclpy.serialization`` leaves uninitialised; decoded messages
are identical.)
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field, replace
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray

from rock_geometry.camera import PinholeCamera
from rock_geometry.errors import ConfigError
from rock_msgs_py.camera_msgs import camera_to_info
from rock_sim.imu import (
    DEFAULT_CAMERA_TIME_OFFSET_S,
    ImuData,
    ImuModel,
    synthesize_imu,
)
from rock_sim.trajectory import SCENARIOS, HandheldTrajectory, make_trajectory

__all__ = [
    "DEFAULT_START_NS",
    "SESSION_FORMAT_VERSION",
    "RenderFn",
    "SessionConfig",
    "SyntheticFrame",
    "SyntheticSession",
    "exposure_time_s",
    "model_frame_pose",
    "resized_intrinsics",
    "write_session_bag",
]

if TYPE_CHECKING:  # camera_effects imports the renderer: the live ingest source loads it only in field mode
    from rock_sim.camera_effects import AutoExposure, FieldCameraConfig
    from rock_susceptibility.template.render import SiteRenderer

F64 = NDArray[np.float64]

#: format_version of ``session.json`` and of the ``rockar.session`` bag custom data.
SESSION_FORMAT_VERSION = 1
#: Default start of the session clock: 2026-06-01T08:00:00Z [ns since the Unix epoch].
DEFAULT_START_NS = 1_780_300_800_000_000_000


def resized_intrinsics(K: F64, size: tuple[int, int], new_size: tuple[int, int]) -> F64:
    """Camera matrix for ``new_size`` (width, height) [px] of a camera with ``K`` at ``size``: focal
    lengths scale by the width ratio (same horizontal field of view, square pixels stay square) and
    the principal point keeps its offset from the image centre, scaled likewise."""
    (w, h), (nw, nh) = size, new_size
    if min(w, h, nw, nh) <= 0:
        raise ConfigError(f"image sizes must be positive, got {size} -> {new_size}")
    f = nw / w
    out = np.array(K, dtype=np.float64)
    out[0, 0], out[1, 1], out[0, 1] = K[0, 0] * f, K[1, 1] * f, K[0, 1] * f
    out[0, 2] = (nw - 1) / 2 + (K[0, 2] - (w - 1) / 2) * f
    out[1, 2] = (nh - 1) / 2 + (K[1, 2] - (h - 1) / 2) * f
    return out


class RenderFn(Protocol):
    """``render(K, width, height, T_slope_camera, **kw) -> RGB uint8 (H, W, 3)``."""

    def __call__(self, K: F64, width: int, height: int, T_slope_camera: F64, **kw: Any) -> NDArray[np.uint8]: ...


def model_frame_pose(T_model_true: F64, T_true_camera: F64) -> F64:
    """The camera pose in the model frame of the similarity ``T_model_true`` (``p_model = s R p + t``).

    For ``T_true_camera = [Rc | c]`` it is ``[R Rc | s R c + t]``: every point projects to the same pixel.
    """
    S = np.asarray(T_model_true, np.float64)
    A = S[:3, :3]
    s = float(np.cbrt(np.linalg.det(A)))
    out = np.eye(4)
    out[:3, :3] = (A / s) @ T_true_camera[:3, :3]
    out[:3, 3] = A @ T_true_camera[:3, 3] + S[:3, 3]
    return out


def _check_similarity(T: Any) -> F64:
    S = np.asarray(T, np.float64)
    if S.shape != (4, 4) or not np.all(np.isfinite(S)):
        raise ConfigError(f"T_model_true must be a finite 4x4 matrix, got shape {S.shape}")
    A = S[:3, :3]
    det = float(np.linalg.det(A))
    if det <= 0:
        raise ConfigError(f"T_model_true: det of the 3x3 part is {det:.3g}; expected a proper similarity (> 0)")
    R = A / np.cbrt(det)
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or not np.allclose(S[3], [0, 0, 0, 1]):
        raise ConfigError("T_model_true is not a similarity s R | t (its 3x3 part is not a scaled rotation)")
    return S


def exposure_time_s(lux: float) -> float:
    """Auto-exposure time [s] of a tablet camera at illuminance ``lux``.

    4 ms at 6650 lux (bright overcast daylight, the top of the paper's range),
    inversely proportional to illuminance, capped at 33 ms (one frame at 30 Hz).
    """
    return float(np.clip(0.004 * 6650.0 / max(float(lux), 1e-3), 0.0005, 1.0 / 30.0))


@dataclass(frozen=True)
class SessionConfig:
    """How a session is simulated.

    scenario: key of :data:`~rock_sim.trajectory.SCENARIOS`; seconds:
    duration [s] (None: the scenario's default); seed: RNG seed; lux:
    illuminance [lux] (None: the scenario's); camera_rate_hz [Hz]; imu: the IMU
    model (rate, extrinsic, noise); camera_time_offset_s: image stamp minus
    exposure time [s]; start_time_ns: stamp of true time 0 [ns]; motion_blur:
    blur frames by the angular rate × exposure; noise: sensor noise in renders; field: field-camera
    effects (None: the plain renderer; see the module docstring); sun_utc, latitude_deg, longitude_deg:
    where the sun is (field mode only); T_model_true: 4x4 similarity putting the ground truth into a
    model's frame (None: the true frame).
    """

    scenario: str = "front"
    seconds: float | None = None
    seed: int = 0
    lux: float | None = None
    camera_rate_hz: float = 30.0
    imu: ImuModel = field(default_factory=ImuModel)
    camera_time_offset_s: float = DEFAULT_CAMERA_TIME_OFFSET_S
    start_time_ns: int = DEFAULT_START_NS
    motion_blur: bool = True
    noise: bool = True
    field: FieldCameraConfig | None = None
    sun_utc: str = "2026-06-01T08:00:00+00:00"
    latitude_deg: float = 46.0
    longitude_deg: float = 8.0
    T_model_true: Any = None

    def __post_init__(self) -> None:
        if self.field is not None:
            self.field.validate()
        if self.T_model_true is not None:
            object.__setattr__(self, "T_model_true", _check_similarity(self.T_model_true))
        try:
            when = datetime.fromisoformat(self.sun_utc)
        except ValueError:
            raise ConfigError(f"sun_utc {self.sun_utc!r} is not an ISO time, e.g. 2026-06-01T08:00:00+00:00") from None
        if when.tzinfo is None:
            raise ConfigError(f"sun_utc {self.sun_utc!r} has no time zone; append +00:00")
        if self.scenario not in SCENARIOS:
            raise ConfigError(f"unknown scenario {self.scenario!r}; choose one of {sorted(SCENARIOS)}")
        if not self.camera_rate_hz > 0:
            raise ConfigError(f"camera_rate_hz must be > 0, got {self.camera_rate_hz}")
        if self.lux is not None and not (np.isfinite(self.lux) and self.lux > 0):
            raise ConfigError(f"--lux must be > 0, got {self.lux}")

    @property
    def illuminance_lux(self) -> float:
        return float(self.lux if self.lux is not None else SCENARIOS[self.scenario].lux)


@dataclass
class SyntheticFrame:
    """A rendered frame: RGB (H,W,3) uint8, header stamp [ns], true exposure time [s], ``T_slope_camera``."""

    index: int
    image: NDArray[np.uint8]
    stamp_ns: int
    t: float
    T_slope_camera: F64


class SyntheticSession:
    """A simulated handheld session at a site.

    render: the renderer (:class:`RenderFn`); camera: intrinsics and image size;
    T_init: predefined initial pose ``T_slope_camera`` (4x4); tir_corners:
    (4,3) Tracking Initialization Rectangle corners [m] in the slope frame
    (target visibility; None disables it); config: :class:`SessionConfig`.
    """

    def __init__(
        self,
        render: RenderFn,
        camera: PinholeCamera,
        T_init: F64,
        config: SessionConfig,
        *,
        tir_corners: F64 | None = None,
        site_dir: str | Path | None = None,
        renderer: SiteRenderer | None = None,
    ) -> None:
        self.render_fn = render
        self.renderer = renderer
        self.camera = camera
        self.config = config
        self.site_dir = Path(site_dir) if site_dir is not None else None
        self.tir_corners = None if tir_corners is None else np.asarray(tir_corners, dtype=np.float64).reshape(-1, 3)
        self.traj: HandheldTrajectory = make_trajectory(
            config.scenario, T_init, seconds=config.seconds, seed=config.seed
        )
        n = int(np.floor(self.traj.duration * config.camera_rate_hz + 1e-9)) + 1
        self.frame_times: F64 = np.arange(n) / config.camera_rate_hz
        self._imu: ImuData | None = None
        self._ae: AutoExposure | None = None
        self._ae_last = -1
        if config.field is not None and renderer is None:
            raise ConfigError("SessionConfig.field needs the site renderer: build the session with from_site_dir")

    # -- construction from a site directory
    @classmethod
    def from_site_dir(
        cls, site_dir: str | Path, config: SessionConfig, size: tuple[int, int] | None = None
    ) -> SyntheticSession:
        """Load a site written by ``rockar sim site`` and build its renderer.

        ``size``: (width, height) [px] of another camera than the site's: its intrinsics scale by
        width / site width (square pixels, same horizontal field of view) and the image is centred
        (another aspect ratio crops or extends it vertically)."""
        site_dir = Path(site_dir)
        if not site_dir.is_dir():
            raise ConfigError(
                f"site directory {site_dir} does not exist; create it with `rockar sim site --out {site_dir}`"
            )
        from rock_sim.site_io import load_site
        from rock_susceptibility.template.render import SiteRenderer

        site = load_site(site_dir)
        renderer = SiteRenderer.from_site(site)
        w, h = (int(v) for v in site.camera_size)
        D = np.asarray(getattr(site, "camera_D", np.zeros(5)), dtype=np.float64)
        K = np.asarray(site.camera_K, dtype=np.float64)
        if size is not None and tuple(size) != (w, h):
            K, (w, h) = resized_intrinsics(K, (w, h), size), (int(size[0]), int(size[1]))
        if config.field is not None and config.field.dist is not None:
            D = np.asarray(config.field.dist, dtype=np.float64)  # the field lens: camera_info carries it
        camera = PinholeCamera(w, h, K, D, camera_name="rockar_sim")

        def render(K: F64, width: int, height: int, T_slope_camera: F64, **kw: Any) -> NDArray[np.uint8]:
            return renderer.render(K, width, height, T_slope_camera, **kw).rgb

        return cls(
            render,
            camera,
            np.asarray(site.T_slope_camera_init, dtype=np.float64),
            config,
            tir_corners=np.asarray(site.tir_corners, dtype=np.float64),
            site_dir=site_dir,
            renderer=renderer,
        )

    # -- clocks
    @property
    def n_frames(self) -> int:
        return len(self.frame_times)

    def frame_stamp_ns(self, i: int | NDArray[np.int64]) -> Any:
        """Header stamp(s) [ns] of frame(s) i: start + exposure + camera time offset."""
        t = np.asarray(i, dtype=np.int64) * (1e9 / self.config.camera_rate_hz)
        off = self.config.camera_time_offset_s * 1e9
        return self.config.start_time_ns + np.round(t + off).astype(np.int64)

    def imu(self) -> ImuData:
        """All IMU samples of the session (cached; deterministic for the seed)."""
        if self._imu is None:
            self._imu = synthesize_imu(self.traj, self.config.imu, t0=0.0, t1=self.traj.duration, seed=self.config.seed)
        return self._imu

    def imu_stamps_ns(self) -> NDArray[np.int64]:
        """IMU stamps [ns] (= start + true sample time)."""
        return self.config.start_time_ns + np.round(self.imu().t * 1e9).astype(np.int64)

    # -- frames
    def pose(self, i: int) -> F64:
        """Ground-truth ``T_slope_camera`` (4x4) at the exposure of frame ``i``."""
        T: F64 = self.traj.pose(self.frame_times[i])[0]
        return T

    def model_pose(self, i: int) -> F64:
        """The ground truth as recorded: frame ``i``'s pose in the model frame (``SessionConfig.T_model_true``)."""
        T = self.pose(i)
        return T if self.config.T_model_true is None else model_frame_pose(self.config.T_model_true, T)

    def sun_dir(self) -> F64:
        """Unit vector towards the sun (slope frame) at ``sun_utc`` and the configured place."""
        from rock_sim.camera_effects import sun_direction

        c = self.config
        return sun_direction(c.latitude_deg, c.longitude_deg, datetime.fromisoformat(c.sun_utc))

    def blur_px(self, i: int) -> float:
        """Motion blur length [px] of frame i: exposure × focal length × rate about the x / y axes."""
        return self.blur(i)[0]

    def blur(self, i: int) -> tuple[float, float]:
        """Motion blur of frame i: length [px] and direction [deg] in the image (0 = +u axis).

        A static point at the image centre moves at ``(u̇, v̇) = f · (−ω_y, ω_x)`` when the camera
        turns at body rate ω; over the exposure time that is the blur streak.
        """
        if not self.config.motion_blur:
            return 0.0, 0.0
        w = self.traj.angular_velocity(self.frame_times[i])[0]
        f = 0.5 * (self.camera.fx + self.camera.fy)
        length = float(exposure_time_s(self.config.illuminance_lux) * f * np.hypot(w[0], w[1]))
        return length, float(np.degrees(np.arctan2(w[0], -w[1])))

    def render(self, i: int) -> SyntheticFrame:
        """Render frame ``i`` (deterministic: its noise RNG is seeded by (seed, i))."""
        if not 0 <= i < self.n_frames:
            raise ConfigError(f"frame index {i} outside 0..{self.n_frames - 1}")
        T = self.pose(i)
        if self.config.field is not None:
            rgb = self._render_field(i)
            return SyntheticFrame(i, rgb, int(self.frame_stamp_ns(i)), float(self.frame_times[i]), T)
        blur_px, blur_deg = self.blur(i)
        rgb = self.render_fn(
            self.camera.K,
            self.camera.width,
            self.camera.height,
            T,
            dist=self.camera.D if self.camera.has_distortion else None,
            illuminance_lux=self.config.illuminance_lux,
            noise=self.config.noise,
            motion_blur_px=blur_px,
            motion_blur_angle_deg=blur_deg,
            rng=np.random.default_rng([self.config.seed, 31337, i]),
        )
        rgb = np.asarray(rgb)
        if rgb.shape != (self.camera.height, self.camera.width, 3) or rgb.dtype != np.uint8:
            raise ConfigError(
                f"renderer returned {rgb.shape} {rgb.dtype}; "
                f"expected ({self.camera.height}, {self.camera.width}, 3) uint8"
            )
        return SyntheticFrame(i, rgb, int(self.frame_stamp_ns(i)), float(self.frame_times[i]), T)

    def _render_field(self, i: int) -> NDArray[np.uint8]:
        from rock_sim.camera_effects import AutoExposure, render_field_frame

        cfg = self.config
        fc = cfg.field
        assert fc is not None and self.renderer is not None  # checked in __init__
        if fc.ae_tau_s > 0 and (self._ae is None or i <= self._ae_last):
            self._ae = AutoExposure(target=fc.ae_target, tau_s=fc.ae_tau_s)  # (re)start at frame 0's light
        self._ae_last = i
        exposure = exposure_time_s(cfg.illuminance_lux) if cfg.motion_blur else 0.0
        blur_px = self.blur(i)[0]
        # enough sub-frames that a streak is sampled every ~2 px (at most 6 renders per band)
        fci = replace(fc, exposure_s=exposure, blur_samples=int(np.clip(math.ceil(blur_px / 2.0), 1, 6)))
        t_mid = float(self.frame_times[i])
        t0 = t_mid - 0.5 * fci.readout_s - 0.5 * exposure  # the middle row's mid-exposure is at t_mid

        def pose_at(t: float) -> F64:
            T: F64 = self.traj.pose(np.clip(t, 0.0, self.traj.duration))[0]
            return T

        frame = render_field_frame(
            self.renderer,
            self.camera.K,
            self.camera.width,
            self.camera.height,
            pose_at,
            t0,
            fci,
            illuminance_lux=cfg.illuminance_lux,
            sun_dir=self.sun_dir(),
            rng=np.random.default_rng([cfg.seed, 31337, i]),
            auto_exposure=self._ae if fc.ae_tau_s > 0 else None,
        )
        return frame.rgb

    # -- ground-truth timeline
    def target_points(self, nu: int = 9, nv: int = 7) -> F64 | None:
        """The rock target [m, slope frame]: where a grid of rays of the *init* view meets the TIR plane.

        This is the patch of cliff the user frames at the predefined pose (what the
        edge template is built from), sampled at ``nu × nv`` pixels of the init image.
        None when the site gives no Tracking Initialization Rectangle.
        """
        if self.tir_corners is None or len(self.tir_corners) < 3:
            return None
        c = self.tir_corners
        n = np.cross(c[1] - c[0], c[2] - c[0])
        n /= np.linalg.norm(n)
        T0 = self.traj.T_init
        u, v = np.meshgrid(
            np.linspace(0.05, 0.95, nu) * self.camera.width, np.linspace(0.05, 0.95, nv) * self.camera.height
        )
        px = np.stack([u.ravel(), v.ravel()], axis=1)
        xy = self.camera.undistort_points(px)
        rays = np.column_stack([xy, np.ones(len(xy))]) @ T0[:3, :3].T
        o = T0[:3, 3]
        denom = rays @ n
        s = ((c[0] - o) @ n) / np.where(np.abs(denom) > 1e-9, denom, np.nan)
        pts = o + s[:, None] * rays
        pts = pts[np.isfinite(s) & (s > 0)]
        return pts if len(pts) else None

    def target_visible_fraction(self, times: F64) -> F64:
        """Fraction (N,) of the :meth:`target_points` that project into the image (no occlusion test)."""
        pts = self.target_points()
        if pts is None:
            return np.full(len(np.atleast_1d(times)), np.nan)
        T = self.traj.pose(times)
        out = np.empty(len(T))
        for k, Tk in enumerate(T):
            pc = (pts - Tk[:3, 3]) @ Tk[:3, :3]
            front = pc[:, 2] > 0.1
            uv = np.full((len(pc), 2), -1.0)
            if np.any(front):
                uv[front] = self.camera.project(pc[front])
            inside = front & (uv[:, 0] >= 0) & (uv[:, 0] < self.camera.width) & (uv[:, 1] >= 0)
            inside &= uv[:, 1] < self.camera.height
            out[k] = inside.mean()
        return out

    def timeline(self) -> dict[str, Any]:
        """What happens when: phases, target-in-view intervals (per camera frame), init-hold deviation."""
        t = self.frame_times
        vis = self.target_visible_fraction(t)
        dt = 1.0 / self.config.camera_rate_hz

        def intervals(mask: NDArray[np.bool_]) -> list[list[float]]:
            out: list[list[float]] = []
            start = None
            for k, m in enumerate(mask):
                if m and start is None:
                    start = t[k]
                if not m and start is not None:
                    out.append([round(float(start), 3), round(float(t[k - 1] + dt), 3)])
                    start = None
            if start is not None:
                out.append([round(float(start), 3), round(float(t[-1] + dt), 3)])
            return out

        T0 = self.traj.T_init
        hold = next((p for p in self.traj.phases if p.label == "init"), None)
        dev_deg = dev_m = 0.0
        if hold is not None:
            th = t[(t >= hold.t0) & (t < hold.t1)]
            Th = self.traj.pose(th)
            cosang = (np.trace(np.transpose(Th[:, :3, :3], (0, 2, 1)) @ T0[:3, :3], axis1=1, axis2=2) - 1) / 2
            dev_deg = float(np.rad2deg(np.arccos(np.clip(cosang, -1, 1))).max())
            dev_m = float(np.linalg.norm(Th[:, :3, 3] - T0[:3, 3], axis=1).max())
        finite = np.isfinite(vis)
        track = np.zeros(len(t), bool)
        for p in self.traj.phases:
            if p.label in ("init", "track"):
                track |= (t >= p.t0) & (t < p.t1)
        track &= finite
        k = self.traj.kinematics(t)
        rel = np.transpose(k["R"], (0, 2, 1)) @ T0[:3, :3]
        cos_end = (np.trace(rel[-1]) - 1) / 2
        return {
            "duration_s": round(float(self.traj.duration), 3),
            "peak_angular_rate_deg_s": round(float(np.rad2deg(np.linalg.norm(k["omega"], axis=1)).max()), 1),
            "peak_speed_m_s": round(float(np.linalg.norm(k["velocity"], axis=1).max()), 3),
            "end_offset_from_init": {
                "deg": round(float(np.rad2deg(np.arccos(np.clip(cos_end, -1, 1)))), 3),
                "m": round(float(np.linalg.norm(k["position"][-1] - T0[:3, 3])), 4),
            },
            "phases": [{"t0": round(p.t0, 3), "t1": round(p.t1, 3), "label": p.label} for p in self.traj.phases],
            "init_hold_max_deviation": {"deg": round(dev_deg, 3), "m": round(dev_m, 4)},
            # the init view's patch of cliff: >= 50 % in the image / 1-50 % / none of it
            "target_in_view": intervals(finite & (vis >= 0.5)),
            "target_partly_in_view": intervals(finite & (vis > 0.0) & (vis < 0.5)),
            "target_out_of_view": intervals(finite & (vis <= 0.0)),
            "target_visible_fraction_min_in_track": round(float(np.nanmin(vis[track])), 3) if track.any() else None,
        }

    def metadata(self) -> dict[str, Any]:
        """JSON-able description of the session (written to ``session.json`` and the bag's custom data)."""
        cfg = self.config
        imu = cfg.imu
        return {
            "format_version": SESSION_FORMAT_VERSION,
            "generator": "rockar sim session",
            "site_dir": str(self.site_dir) if self.site_dir else None,
            "scenario": cfg.scenario,
            "seed": cfg.seed,
            "seconds": round(float(self.traj.duration), 3),
            "illuminance_lux": cfg.illuminance_lux,
            "exposure_s": exposure_time_s(cfg.illuminance_lux),
            "camera": {
                "rate_hz": cfg.camera_rate_hz,
                "width": self.camera.width,
                "height": self.camera.height,
                "K": self.camera.K.tolist(),
                "D": self.camera.D.tolist(),
                "frames": self.n_frames,
            },
            "imu": {
                "rate_hz": imu.rate_hz,
                "gravity_m_s2": imu.gravity,
                "noise": imu.noise.as_dict(),
                "T_camera_imu": np.asarray(imu.T_camera_imu).tolist(),
            },
            "camera_time_offset_s": cfg.camera_time_offset_s,
            "timeshift_cam_imu_s": -cfg.camera_time_offset_s,
            "start_time_ns": cfg.start_time_ns,
            "T_slope_camera_init": self.traj.T_init.tolist(),
            "timeline": self.timeline(),
            "field_camera": None if cfg.field is None else asdict(cfg.field),
            "sun": None
            if cfg.field is None
            else {
                "utc": cfg.sun_utc,
                "latitude_deg": cfg.latitude_deg,
                "longitude_deg": cfg.longitude_deg,
                "direction": [round(float(v), 6) for v in self.sun_dir()],
            },
            "ground_truth_frame": "true" if cfg.T_model_true is None else "model",
            "T_model_true": None if cfg.T_model_true is None else np.asarray(cfg.T_model_true).tolist(),
        }


# ------------------------------------------------------------------------------------------ bag writing
def _imu_messages(session: SyntheticSession) -> Iterator[tuple[int, Any]]:
    from sensor_msgs.msg import Imu

    from rock_msgs_py.contract import FRAME_IMU
    from rock_msgs_py.pose_msgs import ns_to_stamp

    data = session.imu()
    stamps = session.imu_stamps_ns()
    nz = session.config.imu.noise
    rate = session.config.imu.rate_hz
    var_g = float((nz.gyro_noise_density * np.sqrt(rate)) ** 2)
    var_a = float((nz.accel_noise_density * np.sqrt(rate)) ** 2)
    cov_g = [var_g, 0.0, 0.0, 0.0, var_g, 0.0, 0.0, 0.0, var_g]
    cov_a = [var_a, 0.0, 0.0, 0.0, var_a, 0.0, 0.0, 0.0, var_a]
    for k in range(len(stamps)):
        msg = Imu()
        msg.header.stamp = ns_to_stamp(int(stamps[k]))
        msg.header.frame_id = FRAME_IMU
        msg.orientation_covariance[0] = -1.0  # no orientation estimate (REP 145)
        g, a = data.gyro[k], data.accel[k]
        msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = (float(v) for v in g)
        msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z = (float(v) for v in a)
        msg.angular_velocity_covariance = cov_g
        msg.linear_acceleration_covariance = cov_a
        yield int(stamps[k]), msg


def write_session_bag(
    session: SyntheticSession,
    out: str | Path,
    *,
    compressed: bool = True,
    jpeg_quality: int = 85,
    progress: bool = True,
    on_frame: Callable[[SyntheticFrame], None] | None = None,
) -> dict[str, Any]:
    """Render every frame and write the session as a rosbag2 MCAP directory ``out``.

    Topics (rock_msgs_py.contract): ``camera/image_raw/compressed`` (JPEG,
    ``compressed=True``) or ``camera/image_raw`` (rgb8), ``camera/camera_info``,
    ``imu/data_raw``, ``rock/ground_truth/camera_pose``.  Also writes
    ``out/session.json`` (:meth:`SyntheticSession.metadata`).  Returns a summary
    (message counts, bytes, seconds).
    """
    from rclpy.serialization import serialize_message
    from tqdm import tqdm

    from rock_msgs_py import contract as C
    from rock_msgs_py.image import array_to_compressed, array_to_image
    from rock_msgs_py.pose_msgs import matrix_to_pose_stamped
    from rock_tracking.bag import BagWriter

    out = Path(out)
    meta = session.metadata()
    # size-only chunking (no wall-clock chunk closing): the bag is deterministic
    writer = BagWriter(out, chunk_interval_s=1e9, custom_data={"rockar.session": json.dumps(meta, sort_keys=True)})
    image_topic = C.TOPIC_IMAGE_COMPRESSED if compressed else C.TOPIC_IMAGE
    image_type = "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
    writer.add_topic(image_topic, image_type, C.QOS_SENSOR)
    writer.add_topic(C.TOPIC_CAMERA_INFO, "sensor_msgs/msg/CameraInfo", C.QOS_SENSOR)
    writer.add_topic(C.TOPIC_IMU, "sensor_msgs/msg/Imu", C.QOS_IMU)
    writer.add_topic(C.TOPIC_GT_POSE, "geometry_msgs/msg/PoseStamped", C.QOS_RELIABLE)
    imu_iter = _imu_messages(session)
    pending = next(imu_iter, None)
    counts = {image_topic: 0, C.TOPIC_CAMERA_INFO: 0, C.TOPIC_IMU: 0, C.TOPIC_GT_POSE: 0}
    image_bytes = 0

    def flush_imu(until_ns: int | None) -> None:
        nonlocal pending
        while pending is not None and (until_ns is None or pending[0] <= until_ns):
            writer.write(C.TOPIC_IMU, serialize_message(pending[1]), pending[0])
            counts[C.TOPIC_IMU] += 1
            pending = next(imu_iter, None)

    try:
        bar = tqdm(
            range(session.n_frames), desc=f"render {session.config.scenario}", unit="frame", disable=not progress
        )
        for i in bar:
            fr = session.render(i)
            if on_frame is not None:
                on_frame(fr)
            flush_imu(fr.stamp_ns)
            if compressed:
                img = array_to_compressed(
                    fr.image, "jpeg", jpeg_quality, encoding="rgb8", stamp=fr.stamp_ns, frame_id=C.FRAME_CAMERA
                )
            else:
                img = array_to_image(fr.image, "rgb8", stamp=fr.stamp_ns, frame_id=C.FRAME_CAMERA)
            raw = serialize_message(img)
            image_bytes += len(raw)
            writer.write(image_topic, raw, fr.stamp_ns)
            writer.write(
                C.TOPIC_CAMERA_INFO,
                serialize_message(camera_to_info(session.camera, fr.stamp_ns, C.FRAME_CAMERA)),
                fr.stamp_ns,
            )
            gt = matrix_to_pose_stamped(session.model_pose(fr.index), fr.stamp_ns, C.FRAME_SLOPE)
            writer.write(C.TOPIC_GT_POSE, serialize_message(gt), fr.stamp_ns)
            counts[image_topic] += 1
            counts[C.TOPIC_CAMERA_INFO] += 1
            counts[C.TOPIC_GT_POSE] += 1
        flush_imu(None)
    finally:
        writer.close()
    (out / "session.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    total = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    return {
        "bag": str(out),
        "counts": counts,
        "image_bytes": image_bytes,
        "bag_bytes": total,
        "seconds": meta["seconds"],
        "timeline": meta["timeline"],
    }
