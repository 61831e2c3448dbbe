"""Field-camera effects on frames rendered from the true rock (issue 23 §3).

:class:`~rock_susceptibility.template.render.SiteRenderer` gives a global-shutter pinhole frame with Lambert
+ sky light, cast shadows (a shadow ray per pixel towards ``sun_dir``) and an illuminance-driven exposure.
This module adds what a tablet camera in the field does on top, applied in this order by
:func:`render_field_frame`:

1. **sun position** from the time of day and the site's latitude / longitude (:func:`sun_direction`, the
   NOAA general solar-position equations, ~0.5° accuracy) -> the renderer's ``sun_dir`` and its shadows;
2. **light level**: the paper's three illuminances (:data:`LIGHT_LEVELS`, 141 / 790 / 6650 lux);
3. **rolling shutter**: row ``r`` is exposed at ``t + r / H * readout_s``; the frame is rendered in
   ``rs_bands`` horizontal bands, each at the pose of its mid-row time;
4. **motion blur** from the trajectory: each band is the mean (in linear light) of ``blur_samples``
   renders spread over the exposure time ``exposure_s``;
5. **lens distortion** (plumb_bob, OpenCV's model): the undistorted render is resampled so that the
   output pixel ``p`` shows what the ideal camera saw at ``undistort(p)``;
6. **vignetting**: ``1 - vignetting * (r / r_corner)^2`` in linear light;
7. **auto-exposure** (:class:`AutoExposure`): a gain that drifts towards a target mean brightness with a
   time constant ``ae_tau_s`` (so a change of light shows, then fades);
8. **sensor noise**: shot noise ``sqrt(shot_gain * signal)`` + read noise ``read_noise`` [DN], seeded;
9. **JPEG** compression at ``jpeg_quality`` (None: raw).

All times in seconds, angles in degrees; a pose function maps a time to a 4x4 ``T_slope_camera``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from rock_geometry.errors import ConfigError
from rock_susceptibility.template.render import SiteRenderer, _linear_to_srgb, _srgb_to_linear

LIGHT_LEVELS = {"dusk": 141.0, "overcast": 790.0, "sun": 6650.0}  # paper §3.1 / fig. 17 [lux]
PoseFn = Callable[[float], NDArray[np.float64]]


class CameraEffectsError(ConfigError):
    """Invalid camera-effect configuration."""


@dataclass
class FieldCameraConfig:
    """Field-camera effects (see the module docstring for the model of each)."""

    readout_s: float = 0.0  # rolling-shutter readout time of the whole frame (0: global shutter)
    rs_bands: int = 16
    exposure_s: float = 0.0  # motion-blur exposure (0: none)
    blur_samples: int = 3
    dist: tuple[float, float, float, float, float] | None = None  # plumb_bob k1 k2 p1 p2 k3
    vignetting: float = 0.0  # relative fall-off at the image corner, in [0, 1)
    read_noise: float = 0.0  # [DN]
    shot_gain: float = 0.0  # [DN per DN of signal]
    jpeg_quality: int | None = None
    ae_tau_s: float = 0.0  # auto-exposure time constant (0: fixed gain)
    ae_target: float = 0.45  # target mean of the sRGB-encoded image, in [0, 1]

    def validate(self) -> None:
        if self.readout_s < 0 or self.exposure_s < 0 or self.ae_tau_s < 0:
            raise CameraEffectsError(f"FieldCameraConfig: times must be >= 0, got {self}")
        if self.rs_bands < 1 or self.blur_samples < 1:
            raise CameraEffectsError(f"FieldCameraConfig: rs_bands and blur_samples must be >= 1, got {self}")
        if not 0.0 <= self.vignetting < 1.0:
            raise CameraEffectsError(f"FieldCameraConfig.vignetting={self.vignetting} outside [0, 1)")
        if self.jpeg_quality is not None and not 1 <= self.jpeg_quality <= 100:
            raise CameraEffectsError(f"FieldCameraConfig.jpeg_quality={self.jpeg_quality} outside 1..100")


def tablet_field_camera() -> FieldCameraConfig:
    """The simulator's rugged-tablet camera (sim only: never a calibration default).

    A CMOS rolling shutter read out in 20 ms, a mild barrel lens, 20 % corner fall-off, a few DN of
    read noise with shot noise, and auto-exposure settling in about half a second.  Motion blur comes
    from the session's exposure time; JPEG from the bag writer.
    """
    return FieldCameraConfig(
        readout_s=0.02,
        rs_bands=12,
        dist=(-0.05, 0.01, 0.0, 0.0, 0.0),
        vignetting=0.2,
        read_noise=1.5,
        shot_gain=0.3,
        ae_tau_s=0.4,
    )


# --------------------------------------------------------------------------- sun


def sun_direction(lat_deg: float, lon_deg: float, when: datetime) -> NDArray[np.float64]:
    """Unit vector towards the sun in the slope frame (x east, y north, z up) at UTC time ``when``.

    NOAA general solar-position equations (fractional year, equation of time, declination, hour angle);
    accurate to about half a degree, enough for shadows.
    """
    if when.tzinfo is None:
        raise CameraEffectsError(f"sun_direction: {when!r} has no time zone; pass a UTC-aware datetime")
    t = when.astimezone(UTC)
    doy = t.timetuple().tm_yday
    hour = t.hour + t.minute / 60 + t.second / 3600
    g = 2 * math.pi / 365 * (doy - 1 + (hour - 12) / 24)
    eqt = 229.18 * (
        0.000075
        + 0.001868 * math.cos(g)
        - 0.032077 * math.sin(g)
        - 0.014615 * math.cos(2 * g)
        - 0.040849 * math.sin(2 * g)
    )
    decl = (
        0.006918
        - 0.399912 * math.cos(g)
        + 0.070257 * math.sin(g)
        - 0.006758 * math.cos(2 * g)
        + 0.000907 * math.sin(2 * g)
        - 0.002697 * math.cos(3 * g)
        + 0.00148 * math.sin(3 * g)
    )
    tst = hour * 60 + eqt + 4 * lon_deg  # true solar time [min]
    ha = math.radians(tst / 4 - 180)
    lat = math.radians(lat_deg)
    sin_el = math.sin(lat) * math.sin(decl) + math.cos(lat) * math.cos(decl) * math.cos(ha)
    el = math.asin(max(-1.0, min(1.0, sin_el)))
    # azimuth from north, clockwise
    az = math.atan2(math.sin(ha), math.cos(ha) * math.sin(lat) - math.tan(decl) * math.cos(lat)) + math.pi
    return np.array([math.sin(az) * math.cos(el), math.cos(az) * math.cos(el), math.sin(el)])


# --------------------------------------------------------------------------- per-image effects


@functools.lru_cache(maxsize=8)
def _distortion_map(W: int, H: int, K: tuple[float, ...], dist: tuple[float, ...]) -> NDArray[np.float32]:
    uu, vv = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    px = np.stack([uu.ravel(), vv.ravel()], axis=1).reshape(-1, 1, 2)
    Km = np.asarray(K, np.float64).reshape(3, 3)
    und = cv2.undistortPoints(px, Km, np.asarray(dist, np.float64), P=Km).reshape(H, W, 2).astype(np.float32)
    und.setflags(write=False)
    return und


def distort(img: NDArray[Any], K: NDArray[np.float64], dist: tuple[float, ...], nearest: bool = False) -> NDArray[Any]:
    """Resample an ideal (undistorted) image so that it shows what a plumb_bob lens ``dist`` records."""
    H, W = img.shape[:2]
    und = _distortion_map(W, H, tuple(np.asarray(K, np.float64).ravel()), tuple(float(d) for d in dist))
    interp = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    return cv2.remap(img, und[..., 0], und[..., 1], interp, borderMode=cv2.BORDER_REPLICATE)


def vignette(lin: NDArray[np.float32], strength: float) -> NDArray[np.float32]:
    """Multiply a linear image by ``1 - strength * (r / r_corner)^2`` (r from the image centre)."""
    H, W = lin.shape[:2]
    y, x = np.mgrid[0:H, 0:W].astype(np.float32)
    r2 = ((x - (W - 1) / 2) ** 2 + (y - (H - 1) / 2) ** 2) / (((W - 1) / 2) ** 2 + ((H - 1) / 2) ** 2)
    f = 1.0 - np.float32(strength) * r2
    out: NDArray[np.float32] = lin * (f[..., None] if lin.ndim == 3 else f)
    return out


def sensor_noise(
    rgb: NDArray[np.float32], read_noise: float, shot_gain: float, rng: np.random.Generator
) -> NDArray[np.float32]:
    """Add shot (variance ``shot_gain * signal``) and read (std ``read_noise``) noise to an image in DN."""
    sigma = np.sqrt(np.float32(read_noise) ** 2 + np.float32(shot_gain) * np.clip(rgb, 0, None))
    noisy: NDArray[np.float32] = rgb + sigma * rng.standard_normal(rgb.shape, dtype=np.float32)
    return noisy


def jpeg(rgb: NDArray[np.uint8], quality: int) -> NDArray[np.uint8]:
    """Encode and decode with OpenCV's JPEG at ``quality`` (1–100)."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise CameraEffectsError("jpeg: OpenCV could not encode the frame")
    bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    if bgr is None:
        raise CameraEffectsError("jpeg: OpenCV could not decode the frame it encoded")
    decoded: NDArray[np.uint8] = np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), np.uint8)
    return decoded


class AutoExposure:
    """Gain that drifts towards ``target`` mean brightness: ``g <- g * (target / mean)^(1 - exp(-dt / tau))``."""

    def __init__(
        self, target: float = 0.45, tau_s: float = 0.5, gain: float = 1.0, limits: tuple[float, float] = (0.125, 8.0)
    ) -> None:
        self.target, self.tau_s, self.gain, self.limits = float(target), float(tau_s), float(gain), limits
        self._t: float | None = None

    def apply(self, lin: NDArray[np.float32], t: float) -> NDArray[np.float32]:
        """Linear image x the current gain; then update the gain from this frame's brightness."""
        out = lin * np.float32(self.gain)
        if self.tau_s > 0:
            dt = 0.0 if self._t is None else max(0.0, t - self._t)
            self._t = t
            mean = float(np.mean(_linear_to_srgb(np.clip(out, 0, 1))))
            a = 1.0 - math.exp(-dt / self.tau_s) if dt > 0 else 0.0
            if mean > 1e-4:
                self.gain = float(np.clip(self.gain * (self.target / mean) ** a, *self.limits))
        return out


# --------------------------------------------------------------------------- poses


def interpolate_pose(T0: NDArray[np.float64], T1: NDArray[np.float64], s: float) -> NDArray[np.float64]:
    """Pose at fraction ``s`` between ``T0`` and ``T1`` (slerp of the rotation, lerp of the position)."""
    rots = Rotation.from_matrix(np.stack([T0[:3, :3], T1[:3, :3]]))
    T = np.eye(4)
    T[:3, :3] = Slerp([0.0, 1.0], rots)([s]).as_matrix()[0]
    T[:3, 3] = (1 - s) * T0[:3, 3] + s * T1[:3, 3]
    return T


# --------------------------------------------------------------------------- the frame


@dataclass
class FieldFrame:
    """A field frame: ``rgb`` (H, W, 3) uint8, ``depth`` / ``face_id`` at the first row's pose (ideal lens)."""

    rgb: NDArray[np.uint8]
    depth: NDArray[np.float32]
    face_id: NDArray[np.int32]


def render_field_frame(
    renderer: SiteRenderer,
    K: NDArray[np.float64],
    width: int,
    height: int,
    pose_at: PoseFn,
    t: float,
    cfg: FieldCameraConfig,
    illuminance_lux: float = LIGHT_LEVELS["sun"],
    sun_dir: NDArray[np.float64] | tuple[float, float, float] | None = None,
    rng: np.random.Generator | None = None,
    auto_exposure: AutoExposure | None = None,
    shadows: bool = True,
) -> FieldFrame:
    """Render the frame whose first row starts exposing at time ``t`` [s] along ``pose_at``."""
    cfg.validate()
    g = rng if rng is not None else np.random.default_rng(0)
    kw: dict[str, Any] = {"illuminance_lux": illuminance_lux, "noise": False, "shadows": shadows}
    if sun_dir is not None:
        kw["sun_dir"] = sun_dir
    bands = cfg.rs_bands if cfg.readout_s > 0 else 1
    edges = np.linspace(0, height, bands + 1).round().astype(int)
    lin = np.zeros((height, width, 3), np.float32)
    depth = np.full((height, width), np.inf, np.float32)
    face = np.full((height, width), -1, np.int32)
    n_sub = cfg.blur_samples if cfg.exposure_s > 0 else 1
    for b in range(bands):
        r0, r1 = int(edges[b]), int(edges[b + 1])
        if r1 <= r0:
            continue
        Kb = np.asarray(K, np.float64).copy()
        Kb[1, 2] -= r0
        t_row = t + cfg.readout_s * (0.5 * (r0 + r1) / height)
        acc = np.zeros((r1 - r0, width, 3), np.float32)
        for j in range(n_sub):
            tj = t_row + (cfg.exposure_s * (j + 0.5) / n_sub if n_sub > 1 else 0.0)
            res = renderer.render(Kb, width, r1 - r0, pose_at(tj), **kw)
            acc += _srgb_to_linear(res.rgb.astype(np.float32) / 255.0)
            if j == 0:
                depth[r0:r1], face[r0:r1] = res.depth, res.face_id
        lin[r0:r1] = acc / n_sub
    if cfg.dist is not None and any(cfg.dist):
        lin = distort(lin, K, cfg.dist)
    if cfg.vignetting > 0:
        lin = vignette(lin, cfg.vignetting)
    if auto_exposure is not None:
        lin = auto_exposure.apply(lin, t)
    out = _linear_to_srgb(np.clip(lin, 0, 1)) * 255.0
    if cfg.read_noise > 0 or cfg.shot_gain > 0:
        out = sensor_noise(out, cfg.read_noise, cfg.shot_gain, g)
    rgb = np.clip(out + 0.5, 0, 255).astype(np.uint8)
    if cfg.jpeg_quality is not None:
        rgb = jpeg(rgb, cfg.jpeg_quality)
    return FieldFrame(rgb, depth, face)
