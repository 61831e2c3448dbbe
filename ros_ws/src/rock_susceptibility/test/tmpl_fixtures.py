"""Tiny synthetic cliff for the template tests (seeded; built in memory in well under a second).

A wall facing -y (observer on the -y side) with three regions along x, like the
paper's figure 11 a–c:

- x in [-12, -4]: *prominent* — a sawtooth of large planar facets (period 1.6 m in x,
  2.0 m in z), creases on grid lines, four facet orientations (sets J1–J4);
- x in [-4, 4]: *clutter* — small facets (0.2 m x 1 m) plus vertex noise and a noisy texture;
- x in [4, 12]: *single plane* — one flat facet (set J5) with a few dark fissure lines.

Faces are counter-clockwise seen from outside (outward normals point to -y).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rock_susceptibility.template.planes import StructuralPlane

STEP = 0.1
X0, X1, Z0, Z1 = -12.0, 12.0, 0.0, 5.0
PA, AA = 1.6, 0.4  # prominent region: x period, amplitude [m]
PZ, AZ = 2.0, 0.3  # z period, amplitude [m]


def _tri(t: np.ndarray) -> np.ndarray:
    """Triangle wave with period 1, 0 at integers, peak 0.5 at half periods."""
    f = t - np.floor(t)
    return np.minimum(f, 1.0 - f)


@dataclass
class Wall:
    vertices: np.ndarray
    faces: np.ndarray
    vertex_colors: np.ndarray
    planes: list[StructuralPlane]
    gt_segments: np.ndarray  # (G, 2, 3) true facet boundary lines of the prominent region
    regions: dict[str, float]  # region name -> centre x [m]


def surface_y(x: np.ndarray, z: np.ndarray) -> np.ndarray:
    y = np.zeros_like(x)
    a = (x >= X0) & (x <= -4.0 + 1e-9)
    y = np.where(a, 2 * AA * _tri((x - X0) / PA) + 2 * AZ * _tri(z / PZ), y)
    b = (x > -4.0 + 1e-9) & (x < 4.0 - 1e-9)
    return np.where(b, 0.16 * _tri((x + 4.0) / 0.4), y)


def make_wall(seed: int = 0) -> Wall:
    rng = np.random.default_rng(seed)
    xs = np.round(np.arange(X0, X1 + 1e-9, STEP), 6)
    zs = np.round(np.arange(Z0, Z1 + 1e-9, STEP), 6)
    X, Z = np.meshgrid(xs, zs, indexing="ij")  # (nx, nz)
    Y = surface_y(X, Z)
    clutter = (X > -4.0 + 1e-9) & (X < 4.0 - 1e-9)
    Y = Y + np.where(clutter, rng.normal(0, 0.03, X.shape), 0.0)
    V = np.stack([X, Y, Z], axis=-1).reshape(-1, 3)
    nx, nz = X.shape
    idx = np.arange(nx * nz).reshape(nx, nz)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    col = 0.55 + rng.normal(0, 0.03, len(V))
    col = np.where(clutter.ravel(), 0.5 + rng.normal(0, 0.15, len(V)), col)
    right = V[:, 0] >= 4.0
    for _ in range(4):  # fissures on the single plane
        x0 = rng.uniform(5.0, 11.0)
        line = right & (np.abs(V[:, 0] - x0 - 0.3 * (V[:, 2] - 2.5)) < 0.06)
        col = np.where(line, 0.25, col)
    vc = (np.clip(col, 0, 1)[:, None] * np.array([255, 245, 230])).astype(np.uint8)

    planes: list[StructuralPlane] = []
    gt: list[list[list[float]]] = []
    pid = 0
    # prominent region facets
    for i in range(int(round((-4.0 - X0) / (PA / 2)))):
        xa, xb = X0 + i * PA / 2, X0 + (i + 1) * PA / 2
        fx = 2 * AA / PA * (1 if i % 2 == 0 else -1)
        for j in range(int(round((Z1 - Z0) / (PZ / 2)))):
            za, zb = Z0 + j * PZ / 2, Z0 + (j + 1) * PZ / 2
            fz = 2 * AZ / PZ * (1 if j % 2 == 0 else -1)
            n = np.array([fx, -1.0, fz])
            n /= np.linalg.norm(n)
            set_no = 1 + (0 if fx > 0 else 1) + (0 if fz > 0 else 2)
            u, w = rng.random(400), rng.random(400)
            px, pz = xa + u * (xb - xa), za + w * (zb - za)
            pts = np.stack([px, surface_y(px, pz), pz], axis=1)
            area = (xb - xa) * (zb - za) / abs(n[1])
            planes.append(StructuralPlane(pid, f"J{set_no}", pts.mean(0), n, len(pts), area, None, pts))
            pid += 1
            corners = [[xa, za], [xb, za], [xb, zb], [xa, zb]]
            for (x_a, z_a), (x_b, z_b) in zip(corners, corners[1:] + corners[:1]):
                if (z_a == z_b and z_a in (Z0, Z1)) or (x_a == x_b and x_a == X0):
                    continue  # mesh border
                p0 = [x_a, float(surface_y(np.array(x_a), np.array(z_a))), z_a]
                p1 = [x_b, float(surface_y(np.array(x_b), np.array(z_b))), z_b]
                gt.append([p0, p1])
    # clutter facets (small, non-dominant)
    for i in range(int(round(8.0 / 0.2))):
        xa = -4.0 + i * 0.2
        fx = 0.8 * (1 if i % 2 == 0 else -1)
        n = np.array([fx, -1.0, 0.0]) / np.hypot(fx, 1.0)
        for j in range(5):
            pts = np.stack([xa + 0.2 * rng.random(50), np.zeros(50), j + rng.random(50)], 1)
            pts[:, 1] = surface_y(pts[:, 0], pts[:, 2])
            planes.append(StructuralPlane(pid, "J6", pts.mean(0), n, 50, 0.2 / abs(n[1]), None, pts))
            pid += 1
    # single plane
    u, w = rng.random(3000), rng.random(3000)
    pts = np.stack([4.0 + 8.0 * u, np.zeros(3000), 5.0 * w], 1)
    planes.append(StructuralPlane(pid, "J5", pts.mean(0), np.array([0.0, -1.0, 0.0]), 3000, 40.0, None, pts))
    return Wall(V, F, vc, planes, np.asarray(gt), {"prominent": -8.0, "clutter": 0.0, "single_plane": 8.0})


def wall_config(center_x: float, positions: int = 1, path_length_m: float = 0.0, **over) -> dict:
    """Template config for the wall: a 640x360 camera 6 m in front, TIR centred at ``center_x``."""
    cfg = {
        "camera": {"width": 640, "height": 360, "K": [[500.0, 0, 319.5], [0, 500.0, 179.5], [0, 0, 1]]},
        "tir": {
            "corners": [[center_x - 3, 0, 0.5], [center_x + 3, 0, 0.5], [center_x + 3, 0, 4.5], [center_x - 3, 0, 4.5]],
            "observer_distance_m": 6.0,
        },
        "dominant": {"min_points": None, "min_area_m2": 0.5},
        "vgsi": {"positions": positions, "path_length_m": path_length_m, "render_scale": 1.0},
        "report": {"enabled": over.pop("report_enabled", False)},
    }
    for k, v in over.items():
        cfg.setdefault(k, {}).update(v) if isinstance(v, dict) else cfg.__setitem__(k, v)
    return cfg
