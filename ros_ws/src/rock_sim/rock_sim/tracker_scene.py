"""A tiny synthetic test scene for the tracker: blocks protruding from a rock wall, ray-cast rendering.

Used by the tracker tests and as the fallback of ``rockar bench tracker`` when the
project's synthetic site (``rock_sim``) is not available.  The wall is
the plane y = 0 of the slope frame (x east, z up), outward normal -y; each block is a
prism on a rotated rectangular footprint with a tilted planar front face, so every
block edge is a true intersection of two planar facets (a ground-truth edge template).

Rendering casts one ray per (distorted) pixel with Open3D's RaycastingScene, shades
facets Lambertian under a sun direction with a procedural texture, scales by the
illuminance and adds seeded sensor noise.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rock_geometry.camera import PinholeCamera

F64 = NDArray[np.float64]


@dataclass
class BlockScene:
    """Triangles (``vertices`` (V, 3), ``faces`` (F, 3), ``tri_facet`` (F,)), facet normals
    ``facet_normals`` (K, 3) and albedos, and the edge template (``segments`` (M, 2, 3),
    ``face_normals`` (M, 2, 3), ``edge_block`` (M,) block index, -1 wall), plus a
    predefined camera pose ``T_slope_camera_init``."""

    vertices: F64
    faces: NDArray[np.int64]
    tri_facet: NDArray[np.int64]
    facet_normals: F64
    facet_albedo: F64
    segments: F64
    face_normals: F64
    edge_block: NDArray[np.int64]
    T_slope_camera_init: F64

    def template(
        self,
        camera: PinholeCamera | None = None,
        kind: str = "GT",
        with_patches: bool = True,
        edges: NDArray[np.bool_] | None = None,
    ) -> dict[str, Any]:
        """The scene's edges (all, or the ``edges`` mask) as a template dict (``template.json`` field names)."""
        sel = np.ones(self.segments.shape[0], bool) if edges is None else np.asarray(edges, bool)
        t = {
            "kind": kind,
            "segments": self.segments[sel],
            "face_normals": self.face_normals[sel],
            "plane_ids": self.edge_block[sel],
            "T_slope_camera_init": self.T_slope_camera_init,
            "camera": camera,
        }
        if with_patches:
            t["patches"] = {"vertices": self.vertices, "faces": self.faces}
        return t


def edge_contrast(scene: BlockScene, sun_dir: tuple[float, float, float] = (-0.45, -0.7, 0.55)) -> F64:
    """Expected grey-level step across each edge at full illuminance (shading of its two facets).

    Facets are matched to the edge's two face normals; the step is |shade_a - shade_b|
    with the renderer's Lambert model (texture ignored).  A visual-prominence score like
    the paper's criteria (§2.4), used to make Pro-SP-like test templates.
    """
    s = np.asarray(sun_dir, dtype=np.float64)
    s = s / np.linalg.norm(s)
    shade = 230.0 * scene.facet_albedo * (0.25 + 0.75 * np.clip(scene.facet_normals @ s, 0.0, None))
    out = np.zeros(scene.segments.shape[0])
    mid = scene.segments.mean(axis=1)
    for i in range(scene.segments.shape[0]):
        vals = []
        for n in scene.face_normals[i]:
            cand = np.flatnonzero(scene.facet_normals @ n > 0.9999)
            if cand.size == 0:
                continue
            # the facet of that orientation nearest to the edge (blocks share orientations rarely)
            cen = np.array([scene.vertices[scene.faces[scene.tri_facet == c]].reshape(-1, 3).mean(0) for c in cand])
            vals.append(shade[cand[np.argmin(np.linalg.norm(cen - mid[i], axis=1))]])
        out[i] = abs(vals[0] - vals[1]) if len(vals) == 2 else 0.0
    return out


def look_at_wall(x: float, z: float, distance: float, yaw_deg: float = 0.0, pitch_deg: float = 0.0) -> F64:
    """T_slope_camera of a camera at (x, -distance, z) looking at the wall (+y), optional yaw / pitch [deg]."""
    R0 = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # columns: camera x, y, z in slope
    ya, pa = np.deg2rad(yaw_deg), np.deg2rad(pitch_deg)
    Rz = np.array([[np.cos(ya), -np.sin(ya), 0], [np.sin(ya), np.cos(ya), 0], [0, 0, 1]])
    Rx = np.array([[1, 0, 0], [0, np.cos(pa), -np.sin(pa)], [0, np.sin(pa), np.cos(pa)]])
    T = np.eye(4)
    T[:3, :3] = Rz @ R0 @ Rx
    T[:3, 3] = (x, -distance, z)
    return T


def block_scene(seed: int = 0, n_x: int = 3, n_z: int = 3, cell_m: float = 1.6, distance_m: float = 6.0) -> BlockScene:
    """Random blocks on an n_x x n_z grid of ``cell_m`` cells (seeded), camera at ``distance_m``."""
    rng = np.random.default_rng(seed)
    verts: list[F64] = []
    faces: list[tuple[int, int, int]] = []
    tri_facet: list[int] = []
    fnormals: list[F64] = []
    albedo: list[float] = []
    segs: list[F64] = []
    segn: list[F64] = []
    eblock: list[int] = []

    def add_facet(poly: F64, normal: F64, alb: float) -> None:
        base = len(verts)
        verts.extend(poly)
        fid = len(fnormals)
        fnormals.append(normal / np.linalg.norm(normal))
        albedo.append(alb)
        for i in range(1, len(poly) - 1):
            faces.append((base, base + i, base + i + 1))
            tri_facet.append(fid)

    W, H = n_x * cell_m + 4.0, n_z * cell_m + 4.0
    x0, z0 = -W / 2, -H / 2
    wall = np.array([[x0, 0.0, z0], [x0 + W, 0.0, z0], [x0 + W, 0.0, z0 + H], [x0, 0.0, z0 + H]])
    add_facet(wall, np.array([0.0, -1.0, 0.0]), 0.55)
    wall_n = np.array([0.0, -1.0, 0.0])
    for bi in range(n_x * n_z):
        ix, iz = bi % n_x, bi // n_x
        cx = (ix - (n_x - 1) / 2) * cell_m + rng.uniform(-0.15, 0.15) * cell_m
        cz = (iz - (n_z - 1) / 2) * cell_m + rng.uniform(-0.15, 0.15) * cell_m
        hw, hh = rng.uniform(0.25, 0.4) * cell_m, rng.uniform(0.25, 0.4) * cell_m
        ang = rng.uniform(-0.5, 0.5)
        ca, sa = np.cos(ang), np.sin(ang)
        loc = np.array([[-hw, -hh], [hw, -hh], [hw, hh], [-hw, hh]])
        foot = np.stack([cx + ca * loc[:, 0] - sa * loc[:, 1], cz + sa * loc[:, 0] + ca * loc[:, 1]], axis=1)
        depth = rng.uniform(0.25, 0.6)
        a, b = rng.uniform(-0.25, 0.25, size=2)
        fy = -(depth + a * (foot[:, 0] - cx) + b * (foot[:, 1] - cz))  # front face y (< 0)
        back = np.stack([foot[:, 0], np.zeros(4), foot[:, 1]], axis=1)
        front = np.stack([foot[:, 0], fy, foot[:, 1]], axis=1)
        fn = np.cross(front[1] - front[0], front[2] - front[0])
        if fn[1] > 0:
            fn = -fn
        add_facet(
            front[::-1] if np.cross(front[1] - front[0], front[2] - front[0])[1] > 0 else front,
            fn,
            rng.uniform(0.6, 0.9),
        )
        for k in range(4):
            j = (k + 1) % 4
            e = foot[j] - foot[k]
            sn = np.array([e[1], 0.0, -e[0]])  # outward for counter-clockwise footprint in (x, z)
            mid = 0.5 * (foot[j] + foot[k]) - np.array([cx, cz])
            if sn[0] * mid[0] + sn[2] * mid[1] < 0:
                sn = -sn
            add_facet(np.stack([back[k], back[j], front[j], front[k]]), sn, rng.uniform(0.4, 0.9))
            # edges: front-side, side-wall; side-side (vertical ones) added below
            segs.append(np.stack([front[k], front[j]]))
            segn.append(np.stack([fn / np.linalg.norm(fn), sn / np.linalg.norm(sn)]))
            eblock.append(bi)
            segs.append(np.stack([back[k], back[j]]))
            segn.append(np.stack([sn / np.linalg.norm(sn), wall_n]))
            eblock.append(bi)
        for k in range(4):
            i = (k - 1) % 4
            j = (k + 1) % 4
            e1, e2 = foot[k] - foot[i], foot[j] - foot[k]
            n1 = np.array([e1[1], 0.0, -e1[0]])
            n2 = np.array([e2[1], 0.0, -e2[0]])
            c = np.array([cx, cz])
            if n1[0] * (0.5 * (foot[k] + foot[i]) - c)[0] + n1[2] * (0.5 * (foot[k] + foot[i]) - c)[1] < 0:
                n1 = -n1
            if n2[0] * (0.5 * (foot[k] + foot[j]) - c)[0] + n2[2] * (0.5 * (foot[k] + foot[j]) - c)[1] < 0:
                n2 = -n2
            segs.append(np.stack([back[k], front[k]]))
            segn.append(np.stack([n1 / np.linalg.norm(n1), n2 / np.linalg.norm(n2)]))
            eblock.append(bi)
    T0 = look_at_wall(0.0, 0.0, distance_m)
    return BlockScene(
        vertices=np.asarray(verts),
        faces=np.asarray(faces, dtype=np.int64),
        tri_facet=np.asarray(tri_facet),
        facet_normals=np.asarray(fnormals),
        facet_albedo=np.asarray(albedo),
        segments=np.asarray(segs),
        face_normals=np.asarray(segn),
        edge_block=np.asarray(eblock, dtype=np.int64),
        T_slope_camera_init=T0,
    )


class BlockRenderer:
    """Ray-cast renderer of a :class:`BlockScene` (grey uint8 images)."""

    def __init__(self, scene: BlockScene, sun_dir: tuple[float, float, float] = (-0.45, -0.7, 0.55)) -> None:
        import open3d as o3d

        self.scene = scene
        self._o3d = o3d
        self._rc = o3d.t.geometry.RaycastingScene()
        self._rc.add_triangles(
            o3d.core.Tensor(scene.vertices.astype(np.float32)),  # type: ignore[call-overload]
            o3d.core.Tensor(scene.faces.astype(np.uint32)),  # type: ignore[call-overload]
        )
        s = np.asarray(sun_dir, dtype=np.float64)
        self.sun = s / np.linalg.norm(s)
        self._rays_cache: dict[tuple[Any, ...], F64] = {}

    def _cam_rays(self, camera: PinholeCamera) -> F64:
        key = (camera.width, camera.height, tuple(camera.K.ravel()), tuple(camera.D))
        if key not in self._rays_cache:
            u, v = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
            xy = camera.undistort_points(np.stack([u.ravel(), v.ravel()], axis=1))
            d = np.concatenate([np.nan_to_num(xy, nan=1e3), np.ones((xy.shape[0], 1))], axis=1)
            self._rays_cache[key] = d / np.linalg.norm(d, axis=1, keepdims=True)
        return self._rays_cache[key]

    def render(
        self,
        camera: PinholeCamera,
        T_slope_camera: F64,
        illuminance_lux: float = 6650.0,
        noise_sigma: float = 2.0,
        rng: np.random.Generator | None = None,
    ) -> NDArray[np.uint8]:
        """Grey image (H, W) uint8 at ``T_slope_camera``; darker and noisier at low illuminance."""
        d_cam = self._cam_rays(camera)
        R, t = T_slope_camera[:3, :3], T_slope_camera[:3, 3]
        d = d_cam @ R.T
        rays = np.concatenate([np.broadcast_to(t, d.shape), d], axis=1).astype(np.float32)
        ans = self._rc.cast_rays(self._o3d.core.Tensor(rays))  # type: ignore[call-overload]
        tri = ans["primitive_ids"].numpy().astype(np.int64)
        thit = ans["t_hit"].numpy()
        hit = np.isfinite(thit)
        img = np.full(d.shape[0], 20.0)
        f = self.scene.tri_facet[tri[hit]]
        n = self.scene.facet_normals[f]
        p = t + d[hit] * thit[hit, None].astype(np.float64)
        shade = 0.25 + 0.75 * np.clip(n @ self.sun, 0.0, None)
        tex = (
            0.85
            + 0.08 * np.sin(7.1 * p[:, 0] + 3.3 * p[:, 2]) * np.sin(5.3 * p[:, 2] - 2.1 * p[:, 1])
            + 0.07 * (np.sin(23.0 * p[:, 0] + 17.0 * p[:, 1]) * np.cos(19.0 * p[:, 2]))
        )
        exposure = 230.0 * min(1.0, (illuminance_lux / 6650.0) ** 0.35)
        img[hit] = exposure * self.scene.facet_albedo[f] * shade * tex
        out = img.reshape(camera.height, camera.width)
        if noise_sigma > 0:
            g = rng if rng is not None else np.random.default_rng(0)
            sig = noise_sigma * (6650.0 / max(illuminance_lux, 1.0)) ** 0.25
            out = out + g.normal(0.0, sig, out.shape)
        img8: NDArray[np.uint8] = np.clip(out, 0, 255).astype(np.uint8)
        return img8
