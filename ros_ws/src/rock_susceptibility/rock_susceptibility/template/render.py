"""Ray-cast renderer of the synthetic cliff (Open3D ``RaycastingScene``; no GL needed).

Camera convention: ``camera_optical`` (z forward, x right, y down); ``T_slope_camera``
(4x4) maps camera coordinates into the slope frame (x east, y north, z up).  Pixel
(u, v) has its centre at integer coordinates, the plumb_bob model of
``rock_geometry.camera.PinholeCamera`` / OpenCV applies.  With distortion the rays are
cast through the *undistorted* direction of every distorted pixel (exact, no image
resampling), so ``face_id`` and ``depth`` stay exact per pixel.

Shading: texture albedo (sRGB -> linear) x (direct sun x Lambert x cast shadow (a
second ray towards the sun) + sky light x (0.6 + 0.4 n_z) + ground bounce), then an
exposure that follows the illuminance, a tone curve, sensor noise (shot + read,
gain grows as the light falls), optional motion blur, sRGB encoding.  Rays that miss
the mesh see a sky gradient above the horizon or a flat gravel ground at the foot
of the cliff below it (ground pixels have ``depth = inf`` and ``face_id = -1``).

Illuminance model (paper §3.1, fig. 17: 141–6650 lux during one day): the share of
direct sun grows with log illuminance (none at dusk, ~80 % at noon); the image gets
darker (``(E / 6650) ** 0.3``), noisier (gain ``sqrt(6650 / E)``) and flatter
(veiling glare) as the light falls.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np
import open3d as o3d
from numpy.typing import ArrayLike, NDArray

from rock_geometry.camera import PinholeCamera
from rock_geometry.errors import ConfigError


class TexturedMesh(Protocol):
    """What :meth:`SiteRenderer.from_site` reads of a site (``rock_sim.site.Site`` has these fields)."""

    @property
    def vertices(self) -> NDArray[np.float64]: ...

    @property
    def faces(self) -> NDArray[np.int32]: ...

    @property
    def texture(self) -> NDArray[np.uint8] | None: ...

    @property
    def uv(self) -> NDArray[np.float32] | None: ...


log = logging.getLogger(__name__)

E_NOON_LUX = 6650.0
DEFAULT_SUN_DIR = (0.45, -0.55, 0.70)  # towards the sun: from the south-east, ~45° up
GROUND_TEXEL_M = 0.02  # texel of the procedural gravel ground [m] (keep in sync with _shade.py)


class RenderError(ConfigError):
    """Invalid renderer input (mesh, camera, pose)."""


@dataclass
class RenderResult:
    """One rendered frame: ``rgb`` (H, W, 3) uint8, ``depth`` (H, W) float32 z-depth along the optical
    axis [m] (inf: no mesh hit), ``face_id`` (H, W) int32 mesh triangle index (-1: no hit),
    ``ms`` wall time of the render [ms]."""

    rgb: NDArray[np.uint8]
    depth: NDArray[np.float32]
    face_id: NDArray[np.int32]
    ms: float = 0.0


def _srgb_to_linear(x: NDArray[np.float32]) -> NDArray[np.float32]:
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4).astype(np.float32)


def _linear_to_srgb(x: NDArray[np.float32]) -> NDArray[np.float32]:
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055).astype(np.float32)


_LUT_N = 8192
_LUT_MAX = 4.0
_lin = np.linspace(0.0, _LUT_MAX, _LUT_N, dtype=np.float32)
_ENCODE_LUT = (_linear_to_srgb(_lin / (1.0 + 0.15 * _lin)) * 255.0).astype(np.float32)


def _encode(img: NDArray[np.float32]) -> NDArray[np.float32]:
    """Tone curve ``x / (1 + 0.15 x)`` then sRGB encoding to [0, 255] (table lookup)."""
    idx = np.clip(img * ((_LUT_N - 1) / _LUT_MAX), 0, _LUT_N - 1).astype(np.int32)
    return np.asarray(_ENCODE_LUT[idx], np.float32)


class SiteRenderer:
    """Render RGB, depth and triangle ids of a textured triangle mesh from any camera pose.

    Args:
        vertices: (V, 3) [m] in the slope frame.
        faces: (F, 3) vertex indices.
        texture: (H, W, 3) uint8 sRGB albedo, used with ``uv``.
        uv: (F, 3, 2) per-face-corner texture coordinates (OBJ convention, (0, 0) bottom-left).
        vertex_colors: (V, 3) uint8 albedo, used when there is no texture.
        ground_z: height [m] of the flat ground drawn below the horizon (default: lowest vertex;
            :meth:`from_site` uses 0, the foot of the cliff).  The ground hides mesh parts below it.
    """

    def __init__(
        self,
        vertices: ArrayLike,
        faces: ArrayLike,
        texture: NDArray[np.uint8] | None = None,
        uv: ArrayLike | None = None,
        vertex_colors: ArrayLike | None = None,
        ground_z: float | None = None,
    ) -> None:
        V = np.asarray(vertices, np.float64)
        F = np.asarray(faces)
        if V.ndim != 2 or V.shape[1] != 3 or len(V) == 0:
            raise RenderError(f"SiteRenderer: vertices must be (V, 3), got {V.shape}")
        if F.ndim != 2 or F.shape[1] != 3 or len(F) == 0 or F.min() < 0 or F.max() >= len(V):
            raise RenderError(f"SiteRenderer: faces must be (F, 3) indices into {len(V)} vertices, got {F.shape}")
        self.vertices = V
        self.faces = F.astype(np.int64)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(
            o3d.core.Tensor(V.astype(np.float32)),  # type: ignore[call-overload]  # open3d stubs: dtype, device required
            o3d.core.Tensor(F.astype(np.uint32)),  # type: ignore[call-overload]
        )
        self.texture_lin: NDArray[np.float32] | None = None
        self.uv: NDArray[np.float32] | None = None
        self.vertex_lin: NDArray[np.float32] | None = None
        if texture is not None and uv is not None:
            tex = np.asarray(texture)
            if tex.ndim != 3 or tex.shape[2] != 3 or tex.dtype != np.uint8:
                raise RenderError(f"SiteRenderer: texture must be (H, W, 3) uint8, got {tex.shape} {tex.dtype}")
            uvv = np.asarray(uv, np.float32)
            if uvv.shape != (len(F), 3, 2):
                raise RenderError(f"SiteRenderer: uv must be (F, 3, 2) = ({len(F)}, 3, 2), got {uvv.shape}")
            self.texture_lin = _srgb_to_linear(tex.astype(np.float32) / 255.0)
            self.uv = uvv
            H, W = tex.shape[:2]
            # texel coordinates of corner 0 and the edge vectors: pixel = c0 + b1 * e1 + b2 * e2
            px = np.stack([uvv[..., 0] * W - 0.5, (1.0 - uvv[..., 1]) * H - 0.5], axis=-1).astype(np.float32)
            self._tc0 = np.ascontiguousarray(px[:, 0])
            self._te1 = np.ascontiguousarray(px[:, 1] - px[:, 0])
            self._te2 = np.ascontiguousarray(px[:, 2] - px[:, 0])
        elif vertex_colors is not None:
            vc = np.asarray(vertex_colors)
            if vc.shape != (len(V), 3):
                raise RenderError(f"SiteRenderer: vertex_colors must be (V, 3) = ({len(V)}, 3), got {vc.shape}")
            self.vertex_lin = _srgb_to_linear(vc.astype(np.float32) / 255.0)
        else:
            log.warning("SiteRenderer: no texture and no vertex colours; rendering a flat grey albedo")
        self.ground_z = float(V[:, 2].min()) if ground_z is None else float(ground_z)
        tri = V[self.faces]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        self.face_normals = (n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)).astype(np.float32)
        self._ray_cache: dict[bytes, NDArray[np.float32]] = {}
        # gravel ground: a 1024^2 tile of 2 cm texels (20 m period): three octaves, pebbles and grain
        grng = np.random.default_rng(12345)
        g = np.zeros((1024, 1024), np.float32)
        for cells, amp in ((16, 0.3), (64, 0.25), (256, 0.2)):
            base = grng.uniform(0, 1, (cells, cells)).astype(np.float32)
            base = np.concatenate([base, base[:, :1]], axis=1)
            base = np.concatenate([base, base[:1, :]], axis=0)  # periodic
            up = cv2.resize(base, (1024 + 1024 // cells, 1024 + 1024 // cells), interpolation=cv2.INTER_LINEAR)
            g += amp * up[:1024, :1024]
        peb = np.pad(grng.uniform(0, 1, (1024, 1024)).astype(np.float32), 8, mode="wrap")
        peb = np.asarray(cv2.GaussianBlur(peb, (0, 0), 1.2), np.float32)[8:-8, 8:-8]  # periodic blur
        peb = (peb - peb.mean()) / (peb.std() + 1e-6)
        g += 0.12 * np.clip(peb, -2.5, 2.5)
        g += 0.1 * grng.uniform(0, 1, (1024, 1024)).astype(np.float32)
        self._ground_tex = np.clip(g, 0, 1)

    @classmethod
    def from_site(cls, site: TexturedMesh) -> SiteRenderer:
        """Renderer of a generated or loaded site (:class:`rock_sim.site.Site`)."""
        return cls(site.vertices, site.faces, texture=site.texture, uv=site.uv, ground_z=0.0)

    # ------------------------------------------------------------------ rays
    def _camera_rays(
        self, K: NDArray[np.float64], width: int, height: int, dist: NDArray[np.float64] | None
    ) -> NDArray[np.float32]:
        """Unit-z ray directions (H*W, 3) in camera_optical for every pixel (cached)."""
        key = K.tobytes() + np.asarray([width, height]).tobytes() + (b"" if dist is None else dist.tobytes())
        cached = self._ray_cache.get(key)
        if cached is not None:
            return cached
        uu, vv = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
        px = np.stack([uu.ravel(), vv.ravel()], axis=1)
        if dist is None or not np.any(dist):
            x = (px[:, 0] - K[0, 2]) / K[0, 0]
            y = (px[:, 1] - K[1, 2]) / K[1, 1]
            xy = np.stack([x, y], axis=1)
        else:
            # the project's camera model (the tracker projects with the same one)
            cam = PinholeCamera(width, height, K, dist)
            xy = cam.undistort_points(px)
            bad = ~np.isfinite(xy).all(axis=1)
            if bad.any():  # outside the invertible field of the model: rays go nowhere (sky)
                xy[bad] = 1e3
        d = np.column_stack([xy, np.ones(len(xy))]).astype(np.float32)
        if len(self._ray_cache) > 8:
            self._ray_cache.clear()
        self._ray_cache[key] = d
        return d

    # ------------------------------------------------------------------ render
    def render(
        self,
        K: ArrayLike,
        width: int,
        height: int,
        T_slope_camera: ArrayLike,
        dist: ArrayLike | None = None,
        sun_dir: ArrayLike = DEFAULT_SUN_DIR,
        illuminance_lux: float = E_NOON_LUX,
        noise: bool = True,
        motion_blur_px: float = 0.0,
        rng: np.random.Generator | None = None,
        motion_blur_angle_deg: float = 0.0,
        shadows: bool = True,
        backend: str = "numba",
    ) -> RenderResult:
        """Render one frame.

        Args:
            K: 3x3 intrinsics [px]; width, height: image size [px].
            T_slope_camera: 4x4 camera pose (camera_optical -> slope).
            dist: plumb_bob (k1, k2, p1, p2, k3) or None.
            sun_dir: direction *towards* the sun in the slope frame (normalised here).
            illuminance_lux: scene illuminance at the camera [lux] (paper: 141–6650).
            noise: add sensor noise (uses ``rng``; a default-seeded one if None).
            motion_blur_px: length of a linear motion blur [px] (0: none), along ``motion_blur_angle_deg``.
            shadows: cast shadows with a second ray per pixel towards the sun.
            backend: "numba" (compiled shading, default) or "numpy" (the plain reference).
        """
        t0 = time.perf_counter()
        Km = np.asarray(K, np.float64).reshape(3, 3)
        T = np.asarray(T_slope_camera, np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise RenderError(f"render: T_slope_camera must be a finite 4x4 matrix, got shape {T.shape}")
        if width <= 0 or height <= 0:
            raise RenderError(f"render: image size must be positive, got {width}x{height}")
        if illuminance_lux <= 0:
            raise RenderError(f"render: illuminance_lux must be > 0, got {illuminance_lux}")
        D = None if dist is None else np.asarray(dist, np.float64).ravel()
        sun = np.asarray(sun_dir, np.float64)
        sun = sun / np.linalg.norm(sun)
        R, t = T[:3, :3], T[:3, 3]

        d_cam = self._camera_rays(Km, int(width), int(height), D)
        Rf = R.astype(np.float32)
        d_world = d_cam[:, 0:1] * Rf[:, 0] + d_cam[:, 1:2] * Rf[:, 1] + d_cam[:, 2:3] * Rf[:, 2]
        rays = np.empty((len(d_cam), 6), np.float32)
        rays[:, :3] = t.astype(np.float32)
        rays[:, 3:] = d_world
        hit = self.scene.cast_rays(o3d.core.Tensor(rays))  # type: ignore[call-overload]  # open3d stubs
        t_hit: NDArray[np.float32] = hit["t_hit"].numpy()
        prim: NDArray[np.uint32] = hit["primitive_ids"].numpy()
        bary: NDArray[np.float32] = hit["primitive_uvs"].numpy()
        # the flat ground hides whatever mesh lies below it
        dzw = d_world[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            t_ground = np.where(dzw < -1e-6, (self.ground_z - t[2]) / dzw, np.inf)
        under = (t_ground > 0) & (t_ground < t_hit)
        if under.any():
            t_hit = np.where(under, np.float32(np.inf), t_hit)
        is_hit = np.isfinite(t_hit)
        face_id = np.where(is_hit, prim.astype(np.int64), -1).astype(np.int32)
        depth = np.where(is_hit, t_hit, np.inf).astype(np.float32)  # directions have unit z: t = z-depth

        # light
        E = float(illuminance_lux)
        s = float(np.clip(np.log(E / 300.0) / np.log(E_NOON_LUX / 300.0), 0.0, 1.0))
        sun_share = 0.8 * s
        sky_share = 1.0 - sun_share
        do_shadows = bool(shadows and sun_share > 0 and sun[2] > -0.2)
        if backend == "numba":
            radiance = self._radiance_numba(t, d_world, t_hit, prim, bary, sun, s, sun_share, sky_share, do_shadows)
        elif backend == "numpy":
            radiance = self._radiance_numpy(t, d_world, t_hit, prim, bary, sun, s, sun_share, sky_share, do_shadows)
        else:
            raise RenderError(f"render: backend must be 'numba' or 'numpy', got {backend!r}")

        img = radiance.reshape(int(height), int(width), 3)
        # exposure: auto-exposure only partly compensates for low light
        expo = 0.42 * (E / E_NOON_LUX) ** 0.3
        img = img * expo
        if motion_blur_px and motion_blur_px > 0.5:
            img = _motion_blur(img, float(motion_blur_px), float(motion_blur_angle_deg))
        # veiling glare / haze flattens the contrast in low light
        haze = 0.02 + 0.10 * (1.0 - s)
        img = img * (1.0 - haze) + haze * float(np.mean(img))
        out = _encode(img)
        if noise:
            g = rng if rng is not None else np.random.default_rng(0)
            gain = float(np.sqrt(E_NOON_LUX / E))
            sigma = np.sqrt(np.float32((0.8 * gain) ** 2) + np.float32(0.03 * gain) * out)
            out = out + sigma * g.standard_normal(out.shape, dtype=np.float32)
        rgb = np.clip(out + 0.5, 0, 255).astype(np.uint8)
        ms = (time.perf_counter() - t0) * 1e3
        return RenderResult(rgb, depth.reshape(int(height), int(width)), face_id.reshape(int(height), int(width)), ms)

    # ------------------------------------------------------------------ shading backends
    def _radiance_numpy(
        self,
        t: NDArray[np.float64],
        d_world: NDArray[np.float32],
        t_hit: NDArray[np.float32],
        prim: NDArray[np.uint32],
        bary: NDArray[np.float32],
        sun: NDArray[np.float64],
        s: float,
        sun_share: float,
        sky_share: float,
        do_shadows: bool,
    ) -> NDArray[np.float32]:
        """Reference shading in plain numpy: linear radiance (N, 3)."""
        is_hit = np.isfinite(t_hit)
        radiance = np.zeros((len(t_hit), 3), np.float32)
        hi = np.flatnonzero(is_hit)
        fid = prim[hi].astype(np.int64)
        P = t.astype(np.float32) + d_world[hi] * t_hit[hi, None]
        albedo = self._albedo(fid, bary[hi])
        nrm = self.face_normals[fid]
        dh = d_world[hi]
        flip = (nrm[:, 0] * dh[:, 0] + nrm[:, 1] * dh[:, 1] + nrm[:, 2] * dh[:, 2]) > 0  # seen from behind
        if flip.any():
            nrm[flip] *= -1.0

        # ground (below the horizon, not part of the mesh)
        dz = d_world[:, 2]
        gi = np.flatnonzero(~is_hit & (dz < -1e-6))
        tg = (self.ground_z - t[2]) / dz[gi]
        gi, tg = gi[tg > 0], tg[tg > 0]
        Pg = t.astype(np.float32) + d_world[gi] * tg[:, None]

        sun32 = sun.astype(np.float32)
        lam = np.clip(nrm[:, 0] * sun32[0] + nrm[:, 1] * sun32[1] + nrm[:, 2] * sun32[2], 0.0, None)
        g_lam = max(float(sun[2]), 0.0)
        vis = np.ones(len(hi), np.float32)
        g_vis = np.ones(len(gi), np.float32)
        if do_shadows:
            # shadow rays only where the sun could light the surface at all
            lit = np.flatnonzero(lam > 0)
            n_g = len(gi) if g_lam > 0 else 0
            srays = np.empty((len(lit) + n_g, 6), np.float32)
            srays[: len(lit), :3] = P[lit] + nrm[lit] * np.float32(2e-3)
            if n_g:
                srays[len(lit) :, :3] = Pg + np.array([0, 0, 2e-3], np.float32)
            srays[:, 3:] = sun32
            occ = self.scene.test_occlusions(o3d.core.Tensor(srays)).numpy()  # type: ignore[call-overload]
            vis[lit] = ~occ[: len(lit)]
            if n_g:
                g_vis = (~occ[len(lit) :]).astype(np.float32)
        direct = sun_share * 3.2 * lam * vis
        sky = sky_share * 1.1 * (0.6 + 0.4 * nrm[:, 2]) + 0.12 * np.clip(-nrm[:, 2], 0, None)
        radiance[hi] = albedo * (direct + sky)[:, None]
        # ground shading
        gal = self._ground_albedo(Pg)
        g_direct = sun_share * 3.2 * g_lam * g_vis
        radiance[gi] = gal * (g_direct + sky_share * 1.1)[:, None]
        # sky
        sky_mask = ~is_hit
        sky_mask[gi] = False
        si = np.flatnonzero(sky_mask)
        elev = d_world[si, 2] / np.linalg.norm(d_world[si], axis=1)
        a = np.clip(elev, 0.0, 1.0)[:, None] ** 0.6
        horizon = np.array([0.75, 0.80, 0.86], np.float32)
        zenith = np.array([0.28, 0.45, 0.75], np.float32)
        dusk = 1.0 - s
        sky_col = (1 - a) * horizon + a * zenith
        sky_col = sky_col * (1 - 0.35 * dusk) + np.array([0.9, 0.6, 0.45], np.float32) * 0.35 * dusk * (1 - a)
        radiance[si] = sky_col * 1.6
        # distant hills along the horizon (features at infinity for look-away views)
        dx, dy = d_world[si, 0], d_world[si, 1]
        az = np.arctan2(dx, dy)
        hill = hill_profile(az)
        on = elev < hill
        if on.any():
            tone = 0.75 + 0.25 * np.sin(37.0 * az[on]) * np.sin(211.0 * elev[on] + 3.0 * az[on])
            e = sun_share * 1.6 + sky_share * 1.1
            col = np.array([0.16, 0.17, 0.12], np.float32)[None, :] * (tone * e)[:, None]
            haze_col = np.array([0.75, 0.80, 0.86], np.float32) * 1.6
            radiance[si[on]] = 0.6 * col + 0.4 * 0.5 * haze_col

        return radiance

    def _radiance_numba(
        self,
        t: NDArray[np.float64],
        d_world: NDArray[np.float32],
        t_hit: NDArray[np.float32],
        prim: NDArray[np.uint32],
        bary: NDArray[np.float32],
        sun: NDArray[np.float64],
        s: float,
        sun_share: float,
        sky_share: float,
        do_shadows: bool,
    ) -> NDArray[np.float32]:
        """Compiled shading (same model as :meth:`_radiance_numpy`): linear radiance (N, 3)."""
        from rock_susceptibility.template import _shade

        sun32 = sun.astype(np.float32)
        kind, P, nrm, lam, need = _shade.geometry_pass(
            t_hit, prim, d_world, t.astype(np.float32), self.face_normals, sun32, np.float32(self.ground_z), True
        )
        vis = np.ones(len(kind), np.float32)
        if do_shadows:
            idx = np.flatnonzero(need)
            srays = np.empty((len(idx), 6), np.float32)
            srays[:, :3] = P[idx] + nrm[idx] * np.float32(2e-3)
            srays[:, 3:] = sun32
            occ = self.scene.test_occlusions(o3d.core.Tensor(srays)).numpy()  # type: ignore[call-overload]
            vis[idx] = ~occ
        use_tex = self.texture_lin is not None and self.uv is not None
        if use_tex:
            tc0, te1, te2, tex = self._tc0, self._te1, self._te2, self.texture_lin
            alb = np.zeros((1, 3), np.float32)
        else:
            tc0 = te1 = te2 = np.zeros((1, 2), np.float32)
            tex = np.zeros((1, 1, 3), np.float32)
            alb = np.zeros((len(kind), 3), np.float32)
            hi = np.flatnonzero(kind == _shade.KIND_MESH)
            alb[hi] = self._albedo(prim[hi].astype(np.int64), bary[hi])
        rad: NDArray[np.float32] = _shade.radiance_pass(
            kind,
            P,
            nrm,
            lam,
            vis,
            prim,
            bary,
            tc0,
            te1,
            te2,
            tex,
            alb,
            use_tex,
            self._ground_tex,
            d_world,
            np.float32(sun_share),
            np.float32(sky_share),
            np.float32(1.0 - s),
        )
        return rad

    # ------------------------------------------------------------------ helpers
    def _albedo(self, fid: NDArray[np.int64], bary: NDArray[np.float32]) -> NDArray[np.float32]:
        if self.texture_lin is not None and self.uv is not None:
            b1, b2 = bary[:, 0:1], bary[:, 1:2]
            pix = self._tc0[fid] + b1 * self._te1[fid] + b2 * self._te2[fid]
            n = len(pix)
            cols = 4096
            rows = max(1, -(-n // cols))
            mx = np.zeros(rows * cols, np.float32)
            my = np.zeros(rows * cols, np.float32)
            mx[:n] = pix[:, 0]
            my[:n] = pix[:, 1]
            out = cv2.remap(
                self.texture_lin,
                mx.reshape(rows, cols),
                my.reshape(rows, cols),
                cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_REPLICATE,
            )
            return np.asarray(out, np.float32).reshape(-1, 3)[:n]
        if self.vertex_lin is not None:
            vc: NDArray[np.float32] = self.vertex_lin[self.faces[fid]]  # (n, 3, 3)
            b1, b2 = bary[:, 0:1], bary[:, 1:2]
            return np.asarray((1 - b1 - b2) * vc[:, 0] + b1 * vc[:, 1] + b2 * vc[:, 2], np.float32)
        return np.full((len(fid), 3), 0.3, np.float32)

    def _ground_albedo(self, Pg: NDArray[np.float32]) -> NDArray[np.float32]:
        if len(Pg) == 0:
            return np.zeros((0, 3), np.float32)
        n = len(Pg)
        cols = 4096
        rows = max(1, -(-n // cols))
        mx = np.zeros(rows * cols, np.float32)
        my = np.zeros(rows * cols, np.float32)
        mx[:n] = Pg[:, 0] / GROUND_TEXEL_M
        my[:n] = Pg[:, 1] / GROUND_TEXEL_M
        g = np.asarray(
            cv2.remap(
                self._ground_tex,
                mx.reshape(rows, cols),
                my.reshape(rows, cols),
                cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_WRAP,
            ),
            np.float32,
        ).reshape(-1)[:n]
        base = np.array([0.20, 0.18, 0.15], np.float32)
        return base[None, :] * (0.7 + 0.6 * g[:, None])


def hill_profile(az: NDArray[np.float32]) -> NDArray[np.float32]:
    """Elevation (sine) of the distant hill line at azimuth ``az`` [rad] (0 = north, clockwise)."""
    hill = 0.035 + 0.02 * np.sin(3.0 * az + 1.0) + 0.012 * np.sin(7.0 * az + 2.0) + 0.006 * np.sin(17.0 * az + 0.5)
    return np.asarray(hill, np.float32)


def _motion_blur(img: NDArray[np.float32], length_px: float, angle_deg: float) -> NDArray[np.float32]:
    """Linear motion blur of ``length_px`` [px] along ``angle_deg`` (0 = image x axis)."""
    k = int(np.ceil(length_px)) | 1
    kern = np.zeros((k, k), np.float32)
    c = k // 2
    a = np.radians(angle_deg)
    for s in np.linspace(-length_px / 2, length_px / 2, 4 * k):
        x, y = int(round(c + s * np.cos(a))), int(round(c + s * np.sin(a)))
        if 0 <= x < k and 0 <= y < k:
            kern[y, x] += 1.0
    kern /= kern.sum()
    return np.asarray(cv2.filter2D(img, -1, kern, borderType=cv2.BORDER_REFLECT), np.float32)
