"""Virtual camera views of the mesh: poses, projection and rendering (RGB, z-depth, face ids).

Frames: ``T_slope_camera`` maps camera coordinates (OpenCV: x right, y down, z
forward) into the slope frame (x east, y north, z up) [m].  Depth is z-depth [m]
(inf where no surface), ``face_id`` is -1 where no surface.

Rendering uses ``rock_susceptibility.template.render.SiteRenderer`` (the field-data
renderer) when the mesh has a texture or vertex colours; otherwise, or when that
module is missing, a flat Lambertian shading from an Open3D ray cast is used and
``ViewRender.shading`` says so.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rock_geometry.template import TemplateError
from rock_susceptibility.template.geometry import face_normals

__all__ = ["MeshView", "ViewRender", "horizontal_pose", "project_points"]

DEFAULT_SUN = (0.35, -0.55, 0.76)  # from the south-east, high: direction *towards* the sun (slope frame)


def horizontal_pose(position: ArrayLike, forward: ArrayLike) -> NDArray[np.float64]:
    """``T_slope_camera`` of a level camera at ``position`` [m] looking along the horizontal part of ``forward``.

    Camera z = forward (horizontal), y = down (-z of the slope frame), x = y × z (to the right).
    """
    f = np.asarray(forward, dtype=np.float64).copy()
    f[2] = 0.0
    n = np.linalg.norm(f)
    if n < 1e-9:
        raise TemplateError(f"camera forward direction {np.asarray(forward).tolist()} has no horizontal part")
    z = f / n
    y = np.array([0.0, 0.0, -1.0])
    x = np.cross(y, z)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2] = x, y, z
    T[:3, 3] = np.asarray(position, dtype=np.float64)
    return T


def project_points(
    points_slope: ArrayLike, T_slope_camera: NDArray[np.float64], K: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Pinhole projection (no distortion) of slope-frame points (N, 3): pixels (N, 2) and z-depth (N,) [m]."""
    p = np.asarray(points_slope, dtype=np.float64).reshape(-1, 3)
    R, t = T_slope_camera[:3, :3], T_slope_camera[:3, 3]
    pc = (p - t) @ R  # R^T (p - t)
    z = pc[:, 2]
    zs = np.where(np.abs(z) > 1e-12, z, 1e-12)
    uv = np.stack([K[0, 0] * pc[:, 0] / zs + K[0, 2], K[1, 1] * pc[:, 1] / zs + K[1, 2]], axis=1)
    return uv, z


@dataclass
class ViewRender:
    """One rendered view: ``rgb`` (H, W, 3) uint8, ``depth`` (H, W) float32 z-depth [m] (inf = none),
    ``face_id`` (H, W) int32 (-1 = none), and how the colour was made (``shading``)."""

    rgb: NDArray[np.uint8]
    depth: NDArray[np.float32]
    face_id: NDArray[np.int32]
    shading: str


class MeshView:
    """Renders a triangle mesh from virtual cameras.

    ``vertices`` (V, 3) [m] slope frame, ``faces`` (F, 3); optional ``texture`` (H, W, 3) uint8 with ``uv``
    ((V, 2) per vertex or (F, 3, 2) per corner, origin bottom-left like OBJ), optional ``vertex_colors``
    (V, 3) uint8 or float in [0, 1].
    """

    def __init__(
        self,
        vertices: ArrayLike,
        faces: ArrayLike,
        texture: NDArray[np.uint8] | None = None,
        uv: NDArray[np.float64] | None = None,
        vertex_colors: NDArray[np.uint8] | None = None,
        prefer_site_renderer: bool = True,
    ) -> None:
        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3 or len(self.vertices) == 0:
            raise TemplateError(f"mesh vertices must be (V, 3) with V > 0, got {self.vertices.shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or len(self.faces) == 0:
            raise TemplateError(f"mesh faces must be (F, 3) with F > 0, got {self.faces.shape}")
        if self.faces.min() < 0 or self.faces.max() >= len(self.vertices):
            raise TemplateError(f"mesh faces index outside 0..{len(self.vertices) - 1}")
        self.texture = texture if texture is not None and np.size(texture) > 0 else None
        self.uv = uv if uv is not None and np.size(uv) > 0 else None
        if self.texture is None or self.uv is None:
            self.texture, self.uv = None, None
        self.vertex_colors = vertex_colors if vertex_colors is not None and np.size(vertex_colors) > 0 else None
        self.normals = face_normals(self.vertices, self.faces)
        self._scene: Any = None
        self._site_renderer = None
        self.colour_source = (
            "texture" if self.texture is not None else "vertex colours" if self.vertex_colors is not None else "flat"
        )
        if prefer_site_renderer and self.colour_source != "flat":
            try:
                # lazy: the simulator's renderer is optional here (the ImportError below falls back); issue 27
                # moves the renderer out of the simulator
                from rock_susceptibility.template.render import SiteRenderer

                uv_corners = None
                if self.uv is not None:
                    uv_arr = np.asarray(self.uv, dtype=np.float32)
                    uv_corners = uv_arr[self.faces] if uv_arr.ndim == 2 else uv_arr  # (F, 3, 2) per corner
                self._site_renderer = SiteRenderer(
                    self.vertices, self.faces, texture=self.texture, uv=uv_corners, vertex_colors=self.vertex_colors
                )
            except ImportError:
                self._site_renderer = None
            except Exception as exc:
                warnings.warn(f"SiteRenderer unavailable ({exc}); using flat ray-cast shading", stacklevel=2)
                self._site_renderer = None

    # -- geometry ray cast -------------------------------------------------------
    def _raycast_scene(self) -> Any:  # an open3d RaycastingScene (open3d is untyped)
        if self._scene is None:
            # lazy (measured): open3d takes 1.6 s to import; only ray casting needs it
            import open3d as o3d

            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(
                o3d.core.Tensor(self.vertices.astype(np.float32)),  # type: ignore[call-overload]
                o3d.core.Tensor(self.faces.astype(np.uint32)),  # type: ignore[call-overload]
            )
            self._scene = scene
        return self._scene

    def raycast(
        self, K: NDArray[np.float64], width: int, height: int, T_slope_camera: NDArray[np.float64]
    ) -> tuple[NDArray[np.float32], NDArray[np.int32], NDArray[np.float32]]:
        """Z-depth (H, W) [m], face id (H, W) and barycentric (u, v) (H, W, 2) by ray casting (no distortion)."""
        # lazy (measured): open3d takes 1.6 s to import; only ray casting needs it
        import open3d as o3d

        u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
        x = (u - K[0, 2]) / K[0, 0]
        y = (v - K[1, 2]) / K[1, 1]
        d_cam = np.stack([x, y, np.ones_like(x)], axis=-1).reshape(-1, 3)
        R, t = T_slope_camera[:3, :3], T_slope_camera[:3, 3]
        d = d_cam @ R.T  # z component 1 in the camera -> t_hit is z-depth
        rays = np.concatenate([np.broadcast_to(t, d.shape), d], axis=1).astype(np.float32)
        ans = self._raycast_scene().cast_rays(o3d.core.Tensor(rays))  # type: ignore[call-overload]
        depth = ans["t_hit"].numpy().reshape(height, width).astype(np.float32)
        fid = ans["primitive_ids"].numpy().astype(np.int64).reshape(height, width)
        bary = ans["primitive_uvs"].numpy().reshape(height, width, 2).astype(np.float32)
        miss = ~np.isfinite(depth) | (fid >= len(self.faces))
        depth[miss] = np.inf
        fid = np.where(miss, -1, fid).astype(np.int32)
        return depth, fid, bary

    def _colour(self, fid: NDArray[np.signedinteger[Any]], bary: NDArray[np.floating[Any]]) -> NDArray[np.float64]:
        hit = fid >= 0
        out = np.full(fid.shape + (3,), 0.55)
        f = fid[hit]
        w1, w2 = bary[hit, 0].astype(np.float64), bary[hit, 1].astype(np.float64)
        w0 = 1.0 - w1 - w2
        if self.texture is not None and self.uv is not None:
            uvc = self.uv[self.faces[f]] if self.uv.ndim == 2 else self.uv[f]
            uvp = w0[:, None] * uvc[:, 0] + w1[:, None] * uvc[:, 1] + w2[:, None] * uvc[:, 2]
            th, tw = self.texture.shape[:2]
            px = np.clip((uvp[:, 0] % 1.0) * (tw - 1), 0, tw - 1).astype(np.int64)
            py = np.clip((1.0 - uvp[:, 1] % 1.0) * (th - 1), 0, th - 1).astype(np.int64)
            out[hit] = self.texture[py, px, :3] / 255.0
        elif self.vertex_colors is not None:
            vc = np.asarray(self.vertex_colors, dtype=np.float64)[:, :3]
            if vc.max() > 1.0:
                vc = vc / 255.0
            c = vc[self.faces[f]]
            out[hit] = w0[:, None] * c[:, 0] + w1[:, None] * c[:, 1] + w2[:, None] * c[:, 2]
        return out

    def render(
        self,
        K: NDArray[np.float64],
        width: int,
        height: int,
        T_slope_camera: NDArray[np.float64],
        sun_dir: ArrayLike | None = None,
        rng: np.random.Generator | None = None,
    ) -> ViewRender:
        """Render the view without sensor noise (a clean virtual camera); ``sun_dir`` towards the sun
        (slope frame), None = the renderer's default."""
        K = np.asarray(K, dtype=np.float64)
        if self._site_renderer is not None:
            try:
                kw: dict[str, Any] = {} if sun_dir is None else {"sun_dir": np.asarray(sun_dir, dtype=np.float64)}
                r = self._site_renderer.render(K, int(width), int(height), T_slope_camera, noise=False, rng=rng, **kw)
                return ViewRender(
                    np.asarray(r.rgb, dtype=np.uint8),
                    np.asarray(r.depth, dtype=np.float32),
                    np.asarray(r.face_id, dtype=np.int32),
                    f"SiteRenderer ({self.colour_source})",
                )
            except Exception as exc:
                warnings.warn(f"SiteRenderer.render failed ({exc}); using flat ray-cast shading", stacklevel=2)
                self._site_renderer = None
        depth, fid, bary = self.raycast(K, width, height, T_slope_camera)
        s = np.asarray(DEFAULT_SUN if sun_dir is None else sun_dir, dtype=np.float64)
        s = s / np.linalg.norm(s)
        hit = fid >= 0
        lam = np.zeros(fid.shape)
        lam[hit] = np.clip(self.normals[fid[hit]] @ s, 0.0, 1.0)
        shade = 0.25 + 0.75 * lam
        rgb = self._colour(fid, bary) * shade[..., None]
        rgb[~hit] = (0.62, 0.72, 0.85)  # sky
        shading = "ray cast, " + (
            "flat shading (mesh has no texture or vertex colours)"
            if self.colour_source == "flat"
            else self.colour_source
        )
        return ViewRender((np.clip(rgb, 0, 1) * 255).astype(np.uint8), depth, fid, shading)
