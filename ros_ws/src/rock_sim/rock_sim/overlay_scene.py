"""Synthetic scenes and map layers for the overlay tests, reference images and bench.

Two scenes: the generated cliff of :mod:`rock_sim` (tests of occlusion and
registration against its renderer, the bench) and :func:`block_scene`, a wall with blocks defined
entirely here, for the committed reference images (so they do not change when the site
generator does).

The layers mimic what the map server publishes (``rock_susceptibility.kin_outputs``):
``joint_sets`` holds every cloud point with its facet's set index (-1 = no set),
``planar`` / ``wedge`` / ``toppling`` only the points of kinematically feasible facets with an
index in (0, 1] that grows with the ground-truth feasibility margin
(``kinematic_margin_deg`` of ``ground_truth.json``: ``0.3 + margin / 30``, clipped).  The
index here is a stand-in with the right layout, not the paper's susceptibility formula.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rock_geometry.camera import PinholeCamera

MECHANISMS = ("planar", "wedge", "toppling")


def small_site(seed: int = 3, spacing_m: float = 0.06, **overrides: Any) -> Any:
    """A small (8 x 6 m) DFN site (:mod:`rock_sim.dfn`); deterministic given ``seed``.

    ``overrides``: more :class:`~rock_sim.dfn.DfnSpec` fields (e.g. ``weathering_radius_m=0.02``).
    """
    from rock_sim.dfn import default_dfn_spec, generate_dfn_site

    spec = default_dfn_spec(seed, width_m=8.0, height_m=6.0, point_spacing_m=spacing_m, texel_m=0.03, **overrides)
    return generate_dfn_site(spec)


def sample_surface(site: Any, n: int, seed: int = 0) -> tuple[NDArray[np.float32], NDArray[np.int32]]:
    """``n`` points drawn uniformly (by area) on the site mesh: xyz (n, 3) float32 [m] and facet id (n,)."""
    rng = np.random.default_rng(seed)
    V, F = np.asarray(site.vertices, np.float64), np.asarray(site.faces, np.int64)
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    tri = rng.choice(len(F), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w0, w1, w2 = 1.0 - s, s * (1.0 - r2), s * r2
    xyz = (w0[:, None] * a[tri] + w1[:, None] * b[tri] + w2[:, None] * c[tri]).astype(np.float32)
    return xyz, np.asarray(site.face_facet, np.int32)[tri]


def facet_tables(site: Any) -> dict[str, NDArray[np.float64]]:
    """Per facet: ``set_id`` and, per mechanism, the stand-in index (0 = not feasible)."""
    facets = site.ground_truth["facets"]
    out: dict[str, NDArray[np.float64]] = {"set_id": np.array([f["set_id"] for f in facets], np.float64)}
    for mech in MECHANISMS:
        m = np.array([f.get("kinematic_margin_deg", {}).get(mech, -1.0) for f in facets], np.float64)
        out[mech] = np.where(m > 0, np.clip(0.3 + m / 30.0, 0.0, 1.0), 0.0)
    return out


def site_layers(
    site: Any, xyz: NDArray[np.floating] | None = None, facet: NDArray[np.integer] | None = None
) -> dict[str, dict[str, NDArray[Any]]]:
    """``{layer: {"xyz", "values"}}`` for joint_sets + the three mechanisms (feasible points only)."""
    if xyz is None:
        xyz, facet = np.asarray(site.cloud_xyz, np.float32), np.asarray(site.cloud_facet)
    assert facet is not None
    tab = facet_tables(site)
    layers = {"joint_sets": {"xyz": np.asarray(xyz, np.float32), "values": tab["set_id"][facet].astype(np.float32)}}
    for mech in MECHANISMS:
        v = tab[mech][facet]
        keep = v > 0
        layers[mech] = {"xyz": np.asarray(xyz, np.float32)[keep], "values": v[keep].astype(np.float32)}
    return layers


def site_camera(
    site: Any, scale: float = 1.0, distortion: tuple[float, ...] = (-0.08, 0.02, 0.0005, -0.0003, 0.0)
) -> PinholeCamera:
    """The site's camera (K, size) with a mild plumb_bob distortion, scaled by ``scale``."""
    w, h = site.camera_size
    cam = PinholeCamera(int(w), int(h), np.asarray(site.camera_K), np.asarray(distortion, np.float64))
    return cam if scale == 1.0 else cam.scaled(scale)


def oblique_pose(site: Any, yaw_deg: float = 35.0, shift_m: float = 2.5) -> NDArray[np.float64]:
    """The initial pose moved ``shift_m`` sideways and turned ``yaw_deg`` about the vertical so blocks hide
    parts of the face behind them (occlusion tests)."""
    from rock_geometry.pose import so3_exp

    T = np.array(site.T_slope_camera_init, np.float64).copy()
    x_axis = T[:3, 0]
    T[:3, 3] = T[:3, 3] - shift_m * x_axis
    Rz = so3_exp(np.radians(yaw_deg) * np.array([0.0, 0.0, -1.0]))
    T[:3, :3] = Rz @ T[:3, :3]
    return T


# --- a self-contained block scene for the reference images ---------------------------------------------
@dataclass
class BlockScene:
    """A wall with protruding blocks, fully defined here (independent of the site generator).

    ``vertices`` (V, 3) [m] and ``faces`` (F, 3) in the slope frame (x east, y north, z up; the wall
    faces south, -y); ``face_set`` (F,) joint-set index of each triangle (by orientation: J1 south
    faces, J2 tops, J3 east / west sides, J4 undersides); ``edges`` (M, 2, 3) block and wall
    outlines [m].
    """

    vertices: NDArray[np.float64]
    faces: NDArray[np.int64]
    face_set: NDArray[np.int64]
    edges: NDArray[np.float64]


F64 = NDArray[np.float64]


def _box(
    lo: tuple[float, float, float], hi: tuple[float, float, float]
) -> tuple[F64, NDArray[np.int64], F64, list[tuple[F64, F64]]]:
    """Triangles of an axis-aligned box, the outward normal of each, and its 12 edges."""
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    V = np.array([[x, y, z] for z in (z0, z1) for y in (y0, y1) for x in (x0, x1)], np.float64)
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    normals = [(0, 0, -1), (0, 0, 1), (0, -1, 0), (0, 1, 0), (-1, 0, 0), (1, 0, 0)]
    F, N = [], []
    for q, n in zip(quads, normals):
        F += [(q[0], q[1], q[2]), (q[0], q[2], q[3])]
        N += [n, n]
    pairs = [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)]
    return V, np.array(F, np.int64), np.array(N, np.float64), [(V[a], V[b]) for a, b in pairs]


def block_scene() -> BlockScene:
    """Wall 10 m x 7 m at y = 0 with four blocks standing out of it towards the camera (south)."""
    parts = [
        _box((-5.0, 0.0, 0.0), (5.0, 1.0, 7.0)),  # the wall (its south face at y = 0)
        _box((-3.2, -1.6, 0.0), (-1.4, 0.0, 2.6)),
        _box((-0.6, -1.0, 1.2), (1.2, 0.0, 2.4)),
        _box((1.8, -2.2, 0.0), (3.4, 0.0, 4.2)),
        _box((-1.6, -0.8, 3.8), (1.4, 0.0, 5.2)),
    ]
    V, F, N, E = [], [], [], []
    off = 0
    for v, f, n, e in parts:
        V.append(v)
        F.append(f + off)
        N.append(n)
        E += e
        off += len(v)
    Vs, Fs, Ns = np.vstack(V), np.vstack(F), np.vstack(N)
    # joint sets by face orientation: J1 faces south (the face), J2 tops, J3 east/west sides, J4 undersides
    face_set = np.select([Ns[:, 1] < -0.5, Ns[:, 2] > 0.5, np.abs(Ns[:, 0]) > 0.5, Ns[:, 2] < -0.5], [0, 1, 2, 3], -1)
    return BlockScene(Vs, Fs, face_set.astype(np.int64), np.array(E, np.float64))


def block_layers(scene: BlockScene, spacing_m: float = 0.05, seed: int = 0) -> dict[str, dict[str, NDArray[Any]]]:
    """Layers on the block scene: joint sets (every point) and the three mechanisms (feasible faces only).

    Points: area-uniform random samples thinned to one per ``spacing_m`` voxel, like a voxel-subsampled
    SfM cloud (the map server's ``voxel_size_m``).  Stand-in susceptibility varies with the point height
    (planar, toppling) or east coordinate (wedge).
    """
    rng = np.random.default_rng(seed)
    V, F = scene.vertices, scene.faces
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    n = int(4 * area.sum() / spacing_m**2)
    tri = rng.choice(len(F), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    xyz = (1 - s)[:, None] * a[tri] + (s * (1 - r2))[:, None] * b[tri] + (s * r2)[:, None] * c[tri]
    _, keep = np.unique(np.floor(xyz / spacing_m).astype(np.int64), axis=0, return_index=True)
    keep = np.sort(keep)
    xyz, tri = xyz[keep].astype(np.float32), tri[keep]
    sets = scene.face_set[tri]
    z, x = xyz[:, 2].astype(np.float64), xyz[:, 0].astype(np.float64)
    vals = {
        "planar": np.where(sets == 0, np.clip(0.1 + z / 6.0, 0, 1), 0.0),
        "wedge": np.where(sets == 2, np.clip(0.45 + x / 7.0, 0, 1), 0.0),
        "toppling": np.where(np.isin(sets, (0, 1)), np.clip(1.0 - z / 6.5, 0, 1), 0.0),
    }
    out: dict[str, dict[str, NDArray[Any]]] = {"joint_sets": {"xyz": xyz, "values": sets.astype(np.float32)}}
    for mech, v in vals.items():
        ok = v > 0
        out[mech] = {"xyz": xyz[ok], "values": v[ok].astype(np.float32)}
    return out


def block_view(scale: float = 0.5) -> tuple[PinholeCamera, NDArray[np.float64]]:
    """The reference camera (640x480 x ``scale``, f = 525 px, mild distortion) and an oblique pose 9 m south."""
    from rock_geometry.pose import so3_exp

    K = np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]], np.float64)
    cam = PinholeCamera(640, 480, K, np.array([-0.08, 0.02, 0.0005, -0.0003, 0], np.float64))
    R0 = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]).T  # camera x east, y down, z north
    R = so3_exp(np.radians(-22.0) * np.array([0.0, 0.0, 1.0])) @ R0
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = (-3.2, -9.0, 2.4)
    return (cam if scale == 1.0 else cam.scaled(scale)), T


def shade(
    scene: BlockScene, camera: PinholeCamera, T_slope_camera: NDArray[np.float64]
) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
    """A plain Lambert-shaded grey image of the scene (Open3D ray casting, exact per distorted pixel) and its
    z-depth [m] (inf = sky).  Deterministic; sky gradient and a dark ground where rays miss."""
    import open3d as o3d

    W, H = camera.width, camera.height
    uu, vv = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    xy = camera.undistort_points(np.stack([uu.ravel(), vv.ravel()], 1))
    d_cam = np.column_stack([xy, np.ones(len(xy))])
    R, t = T_slope_camera[:3, :3], T_slope_camera[:3, 3]
    rays = np.hstack([np.broadcast_to(t, d_cam.shape), d_cam @ R.T]).astype(np.float32)
    sc = o3d.t.geometry.RaycastingScene()
    tensor: Any = o3d.core.Tensor  # (the stubs do not know the ndarray constructor)
    sc.add_triangles(tensor(scene.vertices.astype(np.float32)), tensor(scene.faces.astype(np.uint32)))
    hit = sc.cast_rays(tensor(rays))
    t_hit = hit["t_hit"].numpy().reshape(H, W)
    prim = hit["primitive_ids"].numpy().reshape(H, W).astype(np.int64)
    nrm = hit["primitive_normals"].numpy().reshape(H, W, 3)
    light = np.array([0.75, -0.4, 0.55])
    lam = np.clip(nrm @ (light / np.linalg.norm(light)), 0, 1)
    ok = np.isfinite(t_hit) & (prim >= 0)
    grey = np.where(ok, 55 + 170 * lam, 0.0)
    sky = np.linspace(200, 150, H)[:, None] * np.ones((1, W))
    dir_z = (d_cam @ R.T)[:, 2].reshape(H, W)
    bg = np.where(dir_z > 0, sky, 90.0)
    img = np.where(ok, grey, bg)
    rgb = np.stack([img, img * 0.97, img * 0.92], -1).round().clip(0, 255).astype(np.uint8)
    depth = np.where(ok, t_hit, np.inf).astype(np.float32)  # directions have unit z: t = z-depth
    return rgb, depth
