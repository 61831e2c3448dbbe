"""Synthetic fractured-cliff field site with exact ground truth (issue 3 §1; paper §2.1–2.5).

Frames and conventions
----------------------
Slope frame: x east, y north, z up [m], local origin ``[0, 0, 0]`` at the foot of
the main face, in the middle.  The main face is steep (default dip 75°) and
faces south (outward normal ≈ -y, dip direction 180°); the observer stands at
``y < 0`` looking north.  Dip / dip direction follow
:mod:`rock_susceptibility.orientation`; facet normals are *outward* (out of the
rock), so an overhanging facet has ``normal[2] < 0``.

Construction
------------
The surface is an exact polyhedral height field over the main-face frame
(:class:`~rock_sim.geometry.FaceFrame`): a rough non-joint base
(a Delaunay TIN with a few decimetres of relief, ``set_id = -1``) united with
convex rock blocks cut by joint planes (``{w <= min_k L_k}``).  Joint planes
are drawn from each set's family of parallel planes (spacing ``spacing_m``,
orientation scatter ``dispersion_deg``), blocks are sized after the sets'
``persistence_m``.  Every facet is a connected planar region of one plane, its
boundaries are exact plane intersections (sharp edges), and the mesh is
conforming.  The layout follows the paper's field site (fig. 8, 11): a
Tracking Initialization Rectangle (TIR) at the observer's altitude holding a
"prominent" region with large dominant planes in front of the predefined
camera pose, a "clutter" region with many small facets on its left and a
"single_plane" region dominated by one big plane on its right; the upper
cliff holds medium blocks plus a few *designed* non-joint faces oriented so
that planar, wedge and toppling failure are kinematically possible there.

Ground truth failure zones are computed per facet from the exact facet
orientation and the designed joint-set means with the paper's equations 3–11
(:mod:`~rock_sim.kinematics_gt`); facets within
``ambiguity_deg`` of a decision boundary are listed as ambiguous.

Joint roughness (``roughness_m``) is applied to the point cloud as a smooth
normal displacement (and to the texture through its noise), not to the mesh,
which stays exactly planar per facet so that the intersection edges are exact.
"""

from __future__ import annotations

import itertools
import logging
import math
from dataclasses import asdict, dataclass, replace
from typing import Any

import cv2
import numba
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import Delaunay, cKDTree

from rock_sim.geometry import (
    FaceFrame,
    HeightMesh,
    boundary_loop,
    build_arrangement,
    conforming_mesh,
    face_components,
)
from rock_sim.kinematics_gt import facet_margins, wedge_axes
from rock_sim.site_spec import JointSetSpec, LayoutSpec, SiteSpec, _validate, default_spec
from rock_sim.texture import make_rock_texture
from rock_susceptibility.orientation import dip_dipdir_to_normal, normal_to_dip_dipdir

log = logging.getLogger(__name__)

FORMAT_VERSION = 1
KIND = "rockar_synthetic_site"
GT_FILE = "ground_truth.json"
OBJ_FILE = "site.obj"
MTL_FILE = "site.mtl"
TEXTURE_FILE = "site_texture.png"
CLOUD_FILE = "cloud.ply"
LABELS_FILE = "mesh_labels.npz"

_MIN_NW = 0.15  # planes whose outward normal makes > ~81° with the main face normal are not used


# --------------------------------------------------------------------------- data model


@dataclass
class Facet:
    """One planar facet of the cliff surface (a connected region of one plane).

    ``normal`` is outward (unit, slope frame); ``point`` the area-weighted centroid [m];
    ``polygon`` (K, 3) the outer boundary [m] (holes are not listed); ``set_id`` the joint-set
    index, or -1 for non-joint surfaces (rough main face, irregular fractures, designed faces);
    ``plane_id`` the generating plane (facets of one joint plane share it).
    """

    id: int
    set_id: int
    normal: NDArray[np.float64]
    point: NDArray[np.float64]
    dip_deg: float
    dip_direction_deg: float
    overhang: bool
    area_m2: float
    polygon: NDArray[np.float64]
    plane_id: int = -1
    kind: str = "joint"

    def to_json(self) -> dict[str, Any]:
        return {
            "id": int(self.id),
            "set_id": int(self.set_id),
            "plane_id": int(self.plane_id),
            "kind": self.kind,
            "normal": [float(x) for x in self.normal],
            "point": [float(x) for x in self.point],
            "dip_deg": float(self.dip_deg),
            "dip_direction_deg": float(self.dip_direction_deg),
            "overhang": bool(self.overhang),
            "area_m2": float(self.area_m2),
            "polygon": [[float(x) for x in p] for p in self.polygon],
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Facet:
        return cls(
            id=int(d["id"]),
            set_id=int(d["set_id"]),
            normal=np.asarray(d["normal"], np.float64),
            point=np.asarray(d["point"], np.float64),
            dip_deg=float(d["dip_deg"]),
            dip_direction_deg=float(d["dip_direction_deg"]),
            overhang=bool(d["overhang"]),
            area_m2=float(d["area_m2"]),
            polygon=np.asarray(d["polygon"], np.float64).reshape(-1, 3),
            plane_id=int(d.get("plane_id", -1)),
            kind=str(d.get("kind", "joint")),
        )


@dataclass
class Site:
    """A generated (or loaded) synthetic site; see the module docstring for frames.

    Mesh: ``vertices`` (V, 3) float64 [m], ``faces`` (F, 3) int32 (outward CCW winding),
    ``face_facet`` (F,) int32, ``uv`` (F, 3, 2) float32 per-face-corner texture coordinates
    (OBJ convention: (0, 0) = bottom-left of ``texture``), ``texture`` (H, W, 3) uint8 sRGB.
    Cloud: ``cloud_xyz`` (N, 3) float64 (values representable in float32), ``cloud_rgb`` (N, 3)
    uint8, ``cloud_normal`` (N, 3) float32 true outward normals, ``cloud_facet`` (N,) int32.
    Camera: ``T_slope_camera_init`` 4x4 (camera_optical -> slope), ``camera_K`` 3x3,
    ``camera_size`` (width, height), ``camera_D`` (5,) plumb_bob.
    """

    spec: SiteSpec
    vertices: NDArray[np.float64]
    faces: NDArray[np.int32]
    face_facet: NDArray[np.int32]
    uv: NDArray[np.float32]
    texture: NDArray[np.uint8]
    cloud_xyz: NDArray[np.float64]
    cloud_rgb: NDArray[np.uint8]
    cloud_normal: NDArray[np.float32]
    cloud_facet: NDArray[np.int32]
    facets: list[Facet]
    joint_sets: list[JointSetSpec]
    ground_truth: dict[str, Any]
    T_slope_camera_init: NDArray[np.float64]
    tir_corners: NDArray[np.float64]
    camera_K: NDArray[np.float64]
    camera_size: tuple[int, int]
    camera_D: NDArray[np.float64]
    frame: FaceFrame
    _edges: tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64]] | None = None

    # ---------------------------------------------------------------- derived
    @property
    def facet_normals(self) -> NDArray[np.float64]:
        """(n_facets, 3) outward unit normals, indexed by facet id."""
        return np.array([f.normal for f in self.facets], np.float64).reshape(-1, 3)

    @property
    def face_normals(self) -> NDArray[np.float64]:
        """(F, 3) outward unit normals of the mesh triangles (their facet's exact normal)."""
        return self.facet_normals[self.face_facet]

    @property
    def overhang_mask(self) -> NDArray[np.bool_]:
        """(N,) True for cloud points on overhanging facets (outward normal z < 0)."""
        return np.array([f.overhang for f in self.facets], bool)[self.cloud_facet]

    def edge_segments(self) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64]]:
        """True facet boundaries as maximal straight segments.

        Returns:
            segments (M, 2, 3) [m, slope frame]; facet_pairs (M, 2) int (sorted, -1 second for a
            contour edge of the mesh with one facet); normals (M, 2, 3) outward normals of the two
            facets (NaN for -1).  Includes low-angle edges between nearly coplanar facets:
            filter by the angle between the two normals if only sharp edges are wanted.
        """
        if self._edges is None:
            self._edges = _edge_segments(self.vertices, self.faces, self.face_facet, self.facet_normals)
        return self._edges


# --------------------------------------------------------------------------- generation internals


class _Planes:
    """Plane table: outward normal (slope frame), offset (n.p = d), set id, family key, height coeffs."""

    def __init__(self, frame: FaceFrame) -> None:
        self.frame = frame
        self.normal: list[NDArray[np.float64]] = []
        self.offset: list[float] = []
        self.set_id: list[int] = []
        self.kind: list[str] = []
        self.abc: list[tuple[float, float, float]] = []
        self.family: dict[tuple[int, int], int] = {}

    def add(self, n: NDArray[np.float64], d: float, set_id: int, kind: str) -> int:
        n = np.asarray(n, np.float64) / np.linalg.norm(n)
        self.normal.append(n)
        self.offset.append(float(d))
        self.set_id.append(int(set_id))
        self.kind.append(kind)
        self.abc.append(self.frame.height_coeffs(n, d))
        return len(self.normal) - 1


def _visible(n: NDArray[np.float64], e_w: NDArray[np.float64]) -> NDArray[np.float64]:
    """The sign of plane normal ``n`` that faces out of the main face."""
    return n if float(n @ e_w) >= 0 else -n


def _rotate(v: NDArray[np.float64], axis: NDArray[np.float64], angle_rad: float) -> NDArray[np.float64]:
    axis = axis / np.linalg.norm(axis)
    return (
        v * math.cos(angle_rad)
        + np.cross(axis, v) * math.sin(angle_rad)
        + axis * float(axis @ v) * (1 - math.cos(angle_rad))
    )


class _Builder:
    def __init__(self, spec: SiteSpec) -> None:
        self.spec = spec
        self.rng = np.random.default_rng([int(spec.seed), 1])
        n0 = dip_dipdir_to_normal(spec.main_face_dip_deg, spec.main_face_dip_direction_deg)
        self.frame = FaceFrame.from_outward_normal(n0)
        self.planes = _Planes(self.frame)
        self.u0, self.u1 = -spec.width_m / 2, spec.width_m / 2
        self.v0 = 0.0
        self.v1 = spec.height_m / math.sin(math.radians(spec.main_face_dip_deg))
        # mesh domain: the cliff plus receding side wings and a crest strip
        self.du0, self.du1 = self.u0 - max(0.0, spec.wing_m), self.u1 + max(0.0, spec.wing_m)
        self.dv1 = self.v1 + max(0.0, spec.crest_m) * math.cos(math.radians(spec.main_face_dip_deg))
        self.sets = spec.joint_sets
        self.mean_up = [dip_dipdir_to_normal(s.dip_deg, s.dip_direction_deg) for s in self.sets]
        self.center3 = self.frame.to_slope(np.array([[0.0, 0.5 * (self.v0 + self.v1), 0.0]]))[0]
        self._j1_count = 0
        self.subvertical = [i for i, s in enumerate(self.sets) if s.dip_deg >= 80.0]
        self.blocks: list[list[int]] = []
        self.block_info: list[dict[str, Any]] = []

    # -------------------------------------------------------------- joint planes
    def member_normal(self, k: int, rng: np.random.Generator) -> NDArray[np.float64]:
        """Upward normal of one plane of set k (mean perturbed by the set's dispersion)."""
        s = self.sets[k]
        n = self.mean_up[k]
        if k in self.subvertical:
            # spread symmetrically across the vertical: a third near the mean, a third tilted past
            # vertical (pole across the primitive circle), a third tilted the other way
            strike = np.cross([0.0, 0.0, 1.0], n)
            strike /= np.linalg.norm(strike)
            a = 90.0 - s.dip_deg
            mode = self._j1_count % 3
            self._j1_count += 1
            if mode == 0:
                delta = rng.normal(0.0, 0.5 * max(s.dispersion_deg, 0.5))
            else:
                mag = rng.uniform(a + 2.0, a + 4.5)  # crosses the vertical by 2–4.5°
                delta = mag if mode == 1 else -mag
            # positive delta steepens the plane through vertical
            m = _rotate(n, strike, math.radians(-delta))
            m = _rotate(m, np.array([0.0, 0.0, 1.0]), math.radians(rng.normal(0.0, 1.0)))
            return m / np.linalg.norm(m)
        axis = np.cross(n, rng.normal(size=3))
        ang = math.radians(abs(rng.normal(0.0, s.dispersion_deg)))
        m = _rotate(n, axis, ang)
        return m / np.linalg.norm(m)

    def joint_plane(self, k: int, point: NDArray[np.float64], dist: float, rng: np.random.Generator) -> int | None:
        """A plane of set k bounding a block around ``point`` at about ``dist`` [m] (outward side)."""
        s = self.sets[k]
        e_w = self.frame.e_w
        n_mean = _visible(self.mean_up[k], e_w)
        if float(n_mean @ e_w) < _MIN_NW:
            return None
        if dist >= 0.75 * s.spacing_m:
            # snap to the set's family of parallel planes: plane m is n_m.(p - c) = m * spacing + phase
            phase = (int(self.spec.seed) * 7919 + k * 104729) % 1000 / 1000.0 * s.spacing_m
            proj = float(n_mean @ (point - self.center3))
            m = int(round((proj + dist - phase) / s.spacing_m))
            for _ in range(3):
                key = (k, m)
                if key not in self.planes.family:
                    frng = np.random.default_rng([int(self.spec.seed), 11, k, m + 100000])
                    nm = _visible(self.member_normal(k, frng), e_w)
                    if float(nm @ e_w) < _MIN_NW:
                        nm = n_mean
                    self.planes.family[key] = self.planes.add(
                        nm, float(nm @ self.center3) + m * s.spacing_m + phase, k, "joint"
                    )
                pi = self.planes.family[key]
                d_act = self.planes.offset[pi] - float(self.planes.normal[pi] @ point)
                if d_act > 0.3 * dist:
                    return pi
                m += 1
            return None
        nm = _visible(self.member_normal(k, rng), e_w)
        if float(nm @ e_w) < _MIN_NW:
            nm = n_mean
        return self.planes.add(nm, float(nm @ point) + dist, k, "joint")

    # -------------------------------------------------------------- blocks
    def add_block(
        self,
        u: float,
        v: float,
        size_u: float,
        size_v: float,
        protrusion: float,
        rng: np.random.Generator,
        front: str | NDArray[np.float64] = "J1",
        p_include: float = 0.85,
        tag: str = "",
        on_surface: bool = False,
    ) -> None:
        """A convex block centred at face coords (u, v) on the base (or, with ``on_surface``, on the
        blocks already placed there), footprint ~size_u x size_v [m], protruding ~``protrusion`` [m]."""
        fr = self.frame
        w_base = self.surface_height(u, v) - 0.05 if on_surface else self.base_height(u, v)
        C = fr.to_slope(np.array([[u, v, w_base]]))[0]
        e_w = fr.e_w
        planes: list[int] = []

        def half_extent(n: NDArray[np.float64]) -> tuple[float, float]:
            nu, nv = float(n @ fr.e_u), float(n @ fr.e_v)
            r = math.hypot(nu, nv)
            if r < 1e-9:
                return 0.0, 0.0
            cu, cv = nu / r, nv / r
            ext = 1.0 / math.sqrt((cu / (0.5 * size_u)) ** 2 + (cv / (0.5 * size_v)) ** 2)
            return ext, r

        # candidate bounding sets and the protrusion they allow
        bound_sets = []
        for k in range(len(self.sets)):
            n = _visible(self.mean_up[k], e_w)
            if float(n @ e_w) < _MIN_NW or (isinstance(front, str) and front == f"J{k + 1}"):
                continue
            if k in self.subvertical:
                continue  # face-parallel set: used as the front, not as a side
            if rng.uniform() < p_include:
                bound_sets.append(k)
        # front plane
        if isinstance(front, str) and front.startswith("J"):
            k_front = int(front[1:]) - 1
            n_front = _visible(self.mean_up[k_front], e_w)
        elif isinstance(front, str):
            k_front, n_front = -1, e_w
        else:
            k_front, n_front = -1, _visible(np.asarray(front, np.float64), e_w)
        # cap the protrusion so the front facet keeps at least ~40 % of the footprint
        cap = protrusion
        for k in bound_sets:
            n = _visible(self.mean_up[k], e_w)
            ext, r = half_extent(n)
            nw = float(n @ e_w)
            cap = min(cap, 0.6 * ext * r / max(nw, 1e-3) * max(float(n_front @ e_w), 0.2))
        P = max(0.03, cap)
        if k_front >= 0:
            pf = self.joint_plane(k_front, C, P, rng)
            if pf is None:
                return
        else:
            pf = self.planes.add(n_front, float(n_front @ C) + P, -1, "designed" if tag else "fracture")
        planes.append(pf)
        dirs = []
        for k in bound_sets:
            n = _visible(self.mean_up[k], e_w)
            ext, r = half_extent(n)
            if r < 1e-6:
                continue
            dist = ext * r * rng.uniform(0.8, 1.2)
            pi = self.joint_plane(k, C, dist, rng)
            if pi is None:
                continue
            planes.append(pi)
            nn = self.planes.normal[pi]
            dirs.append(math.atan2(float(nn @ fr.e_v), float(nn @ fr.e_u)))
        # close the block with irregular fractures where no set bounds it
        for target in (0.0, 0.5 * math.pi, math.pi, 1.5 * math.pi):
            covered = any(abs((d - target + math.pi) % (2 * math.pi) - math.pi) < math.radians(60) for d in dirs)
            if covered:
                continue
            phi = target + math.radians(rng.uniform(-20, 20))
            tilt = math.radians(rng.uniform(40, 62))
            n = math.cos(tilt) * e_w + math.sin(tilt) * (math.cos(phi) * fr.e_u + math.sin(phi) * fr.e_v)
            ext, r = half_extent(n)
            dist = ext * r * rng.uniform(0.8, 1.2)
            planes.append(self.planes.add(n, float(n @ C) + dist, -1, "fracture"))
            dirs.append(phi)
        self.blocks.append(planes)
        self.block_info.append({"u": u, "v": v, "size_u": size_u, "size_v": size_v, "P": P, "tag": tag})

    # -------------------------------------------------------------- base TIN
    def make_base(self) -> None:
        """The base TIN over the whole domain: the rough main face, plus receding side wings and a
        horizontal crest (so the cliff does not end as a free-standing slab)."""
        s = self.spec
        rng = np.random.default_rng([int(s.seed), 2])
        sp = s.base_spacing_m
        nu = max(2, int(round((self.u1 - self.u0) / sp)))
        nv = max(2, int(round((self.v1 - self.v0) / sp)))
        us = np.linspace(self.u0, self.u1, nu + 1)
        vs = np.linspace(self.v0, self.v1, nv + 1)
        if s.wing_m > 0:
            nw = max(1, int(round(s.wing_m / sp)))
            us = np.concatenate(
                [np.linspace(self.du0, self.u0, nw + 1)[:-1], us, np.linspace(self.u1, self.du1, nw + 1)[1:]]
            )
        if s.crest_m > 0:
            nc = max(1, int(round(s.crest_m / sp)))
            vs = np.concatenate([vs, np.linspace(self.v1, self.dv1, nc + 1)[1:]])
        U, V = np.meshgrid(us, vs)
        du, dv = sp, sp
        # jitter the nodes, but keep the domain border and the fold lines (cliff edges, crest edge) straight
        fold_u = np.isclose(U, self.du0) | np.isclose(U, self.du1) | np.isclose(U, self.u0) | np.isclose(U, self.u1)
        fold_v = np.isclose(V, self.v0) | np.isclose(V, self.dv1) | np.isclose(V, self.v1)
        U = U + (~fold_u) * rng.uniform(-0.3, 0.3, U.shape) * du
        V = V + (~fold_v) * rng.uniform(-0.3, 0.3, V.shape) * dv
        pts = np.stack([U.ravel(), V.ravel()], axis=1)
        # relief: decimetre noise + a metre-scale undulation of the whole face
        k1, k2 = rng.uniform(0.15, 0.35, 2)
        ph = rng.uniform(0, 2 * np.pi, 2)
        w = rng.normal(0.0, s.base_relief_m, len(pts)) + 0.25 * np.sin(k1 * pts[:, 0] + ph[0]) * np.sin(
            k2 * pts[:, 1] + ph[1]
        )
        # wings recede into the hillside; the crest is horizontal (w = -tan(dip) * dv)
        x = np.maximum(0.0, np.abs(pts[:, 0]) - 0.5 * (self.u1 - self.u0))
        w -= 1.1 * x + 0.12 * x**2
        w -= math.tan(math.radians(s.main_face_dip_deg)) * np.maximum(0.0, pts[:, 1] - self.v1)
        tri = Delaunay(pts)
        self.tin_pts = pts
        self.tin_w = w
        self.tin_tris = tri.simplices.astype(np.int64)
        self.tin_plane = np.zeros(len(self.tin_tris), np.int64)
        fr = self.frame
        for t, (a, b, c) in enumerate(self.tin_tris):
            P3 = fr.to_slope(np.array([[*pts[a], w[a]], [*pts[b], w[b]], [*pts[c], w[c]]]))
            n = np.cross(P3[1] - P3[0], P3[2] - P3[0])
            n = _visible(n / np.linalg.norm(n), fr.e_w)
            cen = pts[[a, b, c]].mean(axis=0)
            inside = self.u0 <= cen[0] <= self.u1 and cen[1] <= self.v1
            self.tin_plane[t] = self.planes.add(n, float(n @ P3[0]), -1, "main_face" if inside else "surround")

    def surface_height(self, u: float, v: float) -> float:
        """Height w [m] of the union of the base and the blocks placed so far at (u, v)."""
        w = self.base_height(u, v)
        for planes in self.blocks:
            w = max(w, min(a * u + b * v + c for a, b, c in (self.planes.abc[k] for k in planes)))
        return w

    def base_height(self, u: float, v: float) -> float:
        """Height w [m] of the base TIN at face coordinates (u, v)."""
        P = self.tin_pts[self.tin_tris]  # (K, 3, 2)
        A, B, C = P[:, 0], P[:, 1], P[:, 2]
        v0, v1 = B - A, C - A
        den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
        qa, qb = u - A[:, 0], v - A[:, 1]
        l1 = (qa * v1[:, 1] - v1[:, 0] * qb) / den
        l2 = (v0[:, 0] * qb - qa * v0[:, 1]) / den
        inside = np.flatnonzero((l1 >= -1e-9) & (l2 >= -1e-9) & (l1 + l2 <= 1 + 1e-9))
        if len(inside) == 0:
            return 0.0
        a, b, c = self.planes.abc[int(self.tin_plane[inside[0]])]
        return a * u + b * v + c


# --------------------------------------------------------------------------- designed failure faces


def _design_zone_normals(spec: SiteSpec, frame: FaceFrame) -> list[tuple[str, NDArray[np.float64], float]]:
    """For each mechanism, the visible non-joint face orientation with the largest feasibility margin.

    Returns (mechanism, outward normal, margin [deg]) for every mechanism with a design of margin >= 5°.
    """
    sets = [(s.dip_deg, s.dip_direction_deg) for s in spec.joint_sets]
    axes = wedge_axes(sets)
    best: dict[str, tuple[float, NDArray[np.float64]]] = {}
    for dip in np.arange(20.0, 89.0, 3.0):
        for dd in np.arange(0.0, 360.0, 4.0):
            up = dip_dipdir_to_normal(dip, dd)
            for n in (up, -up):
                nw = float(n @ frame.e_w)
                if nw < 0.3:
                    continue
                m = facet_margins(tuple(n), sets, spec.tolerance_deg, axes)
                for mech, mm in m.items():
                    if mm.ambiguous(5.0) or mm.margin <= 0:
                        continue
                    score = min(mm.margin, 15.0) + 10.0 * nw
                    if mech not in best or score > best[mech][0]:
                        best[mech] = (score, n.copy())
    return [(mech, n, s) for mech, (s, n) in sorted(best.items())]


# --------------------------------------------------------------------------- edges


def _edge_segments(
    vertices: NDArray[np.float64],
    faces: NDArray[np.int32],
    face_facet: NDArray[np.int32],
    fnormals: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64]]:
    F = len(faces)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], axis=0).astype(np.int64)
    fid = np.tile(np.arange(F), 3)
    es = np.sort(e, axis=1)
    key = es[:, 0] * (len(vertices) + 1) + es[:, 1]
    order = np.argsort(key, kind="stable")
    ks = key[order]
    uniq_start = np.concatenate([[True], ks[1:] != ks[:-1]])
    starts = np.flatnonzero(uniq_start)
    counts = np.diff(np.concatenate([starts, [len(ks)]]))
    edges_v, pairs = [], []
    for s0, c in zip(starts, counts):
        idx = order[s0 : s0 + c]
        fa = int(face_facet[fid[idx[0]]])
        if c == 1:
            pairs.append((fa, -1))
            edges_v.append(es[idx[0]])
        elif c == 2:
            fb = int(face_facet[fid[idx[1]]])
            if fa != fb:
                pairs.append((min(fa, fb), max(fa, fb)))
                edges_v.append(es[idx[0]])
    if not pairs:
        return np.zeros((0, 2, 3)), np.zeros((0, 2), np.int64), np.zeros((0, 2, 3))
    pairs_a = np.array(pairs, np.int64)
    ev = np.array(edges_v, np.int64)
    # sort so that (-1) contour edges come out as (facet, -1)
    segs_out, pairs_out = [], []
    pk = pairs_a[:, 0] * (len(fnormals) + 2) + (pairs_a[:, 1] + 1)
    order = np.argsort(pk, kind="stable")
    bounds = np.flatnonzero(np.concatenate([[True], pk[order][1:] != pk[order][:-1], [True]]))
    for g0, g1 in itertools.pairwise(bounds):
        idx = order[g0:g1]
        P0, P1 = vertices[ev[idx, 0]], vertices[ev[idx, 1]]
        for s, t in _merge_collinear(P0, P1):
            segs_out.append((s, t))
            pairs_out.append(pairs_a[idx[0]])
    segs = np.array(segs_out, np.float64).reshape(-1, 2, 3)
    fp = np.array(pairs_out, np.int64).reshape(-1, 2)
    nrm = np.full((len(fp), 2, 3), np.nan)
    nrm[:, 0] = fnormals[fp[:, 0]]
    ok = fp[:, 1] >= 0
    nrm[ok, 1] = fnormals[fp[ok, 1]]
    return segs, fp, nrm


def _merge_collinear(P0: NDArray[np.float64], P1: NDArray[np.float64], tol: float = 1e-6) -> list[tuple[Any, ...]]:
    """Merge mesh edges (P0[i], P1[i]) into maximal straight segments."""
    remaining = list(range(len(P0)))
    out = []
    while remaining:
        i0 = remaining[0]
        d = P1[i0] - P0[i0]
        d = d / np.linalg.norm(d)
        o = P0[i0]
        group: list[Any] = []
        rest: list[Any] = []
        for i in remaining:
            r0, r1 = P0[i] - o, P1[i] - o
            off0 = np.linalg.norm(r0 - (r0 @ d) * d)
            off1 = np.linalg.norm(r1 - (r1 @ d) * d)
            (group if off0 < tol and off1 < tol else rest).append(i)
        remaining = rest
        iv = sorted(
            (min(P0[i] @ d - o @ d, P1[i] @ d - o @ d), max(P0[i] @ d - o @ d, P1[i] @ d - o @ d)) for i in group
        )
        cur = list(iv[0])
        for a, b in iv[1:]:
            if a <= cur[1] + tol:
                cur[1] = max(cur[1], b)
            else:
                out.append((o + cur[0] * d, o + cur[1] * d))
                cur = [a, b]
        out.append((o + cur[0] * d, o + cur[1] * d))
    return out


# --------------------------------------------------------------------------- cloud


def _sample_cloud(
    vertices: NDArray[np.float64],
    faces: NDArray[np.int32],
    face_facet: NDArray[np.int32],
    facets: list[Facet],
    spacing: float,
    seed: int,
) -> tuple[NDArray[np.float64], NDArray[np.int32]]:
    """Jittered-grid sampling at ``spacing`` [m] on each facet's plane; exact facet membership.

    Each facet gets its own grid (random phase) in its plane; nodes are jittered by up to
    ±0.4 spacing and kept when they fall inside one of the facet's triangles.
    """
    order = np.argsort(face_facet, kind="stable")
    ff = face_facet[order]
    bounds = np.flatnonzero(np.concatenate([[True], ff[1:] != ff[:-1], [True]]))
    pts_all, lab_all = [], []
    for g0, g1 in itertools.pairwise(bounds):
        fid = int(ff[g0])
        f = facets[fid]
        rng = np.random.default_rng([int(seed), 7, fid])
        n = f.normal
        e1 = np.cross(n, [0.0, 0.0, 1.0])
        if np.linalg.norm(e1) < 1e-6:
            e1 = np.array([1.0, 0.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        o = f.point
        tris = vertices[faces[order[g0:g1]]]  # (k, 3, 3)
        ab = np.stack([(tris - o) @ e1, (tris - o) @ e2], axis=-1)  # (k, 3, 2)
        lo = ab.reshape(-1, 2).min(axis=0)
        hi = ab.reshape(-1, 2).max(axis=0)
        ph = rng.uniform(0, spacing, 2)
        ga = np.arange(np.floor((lo[0] - ph[0]) / spacing), np.ceil((hi[0] - ph[0]) / spacing) + 1) * spacing + ph[0]
        gb = np.arange(np.floor((lo[1] - ph[1]) / spacing), np.ceil((hi[1] - ph[1]) / spacing) + 1) * spacing + ph[1]
        GA, GB = np.meshgrid(ga, gb, indexing="ij")
        pa = GA.ravel() + rng.uniform(-0.4, 0.4, GA.size) * spacing
        pb = GB.ravel() + rng.uniform(-0.4, 0.4, GB.size) * spacing
        A = ab[:, 0]
        v0 = ab[:, 1] - A
        v1 = ab[:, 2] - A
        den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
        good = np.abs(den) > 1e-16
        A, v0, v1, den = A[good], v0[good], v1[good], den[good]
        inside = np.zeros(len(pa), bool)
        chunk = max(1, 2_000_000 // max(1, len(A)))
        for c0 in range(0, len(pa), chunk):
            qa = pa[c0 : c0 + chunk, None] - A[None, :, 0]
            qb = pb[c0 : c0 + chunk, None] - A[None, :, 1]
            l1 = (qa * v1[None, :, 1] - v1[None, :, 0] * qb) / den
            l2 = (v0[None, :, 0] * qb - qa * v0[None, :, 1]) / den
            hit = (l1 >= 0) & (l2 >= 0) & (l1 + l2 < 1)
            inside[c0 : c0 + chunk] = hit.any(axis=1)
        if not inside.any():
            continue
        P = o + pa[inside, None] * e1 + pb[inside, None] * e2
        pts_all.append(P)
        lab_all.append(np.full(len(P), fid, np.int32))
    if not pts_all:
        return np.zeros((0, 3)), np.zeros(0, np.int32)
    return np.concatenate(pts_all), np.concatenate(lab_all)


def _smooth_field(
    x: NDArray[np.float64], rng: np.random.Generator, wavelengths: tuple[float, ...]
) -> NDArray[np.float64]:
    """A smooth random field of unit std at points (N, 3), from random plane waves."""
    out = np.zeros(len(x))
    for lam in wavelengths:
        for _ in range(3):
            k = rng.normal(size=3)
            k *= 2 * np.pi / lam / np.linalg.norm(k)
            out += np.sin(x @ k + rng.uniform(0, 2 * np.pi))
    return out / math.sqrt(0.5 * 3 * len(wavelengths))


def _texture_lookup(texture: NDArray[np.uint8], s: NDArray[np.float64], t: NDArray[np.float64]) -> NDArray[np.uint8]:
    """Bilinear lookup at OBJ texture coordinates (s, t) in [0, 1]."""
    H, W = texture.shape[:2]
    n = len(s)
    cols = 4096
    rows = max(1, -(-n // cols))
    mx = np.zeros(rows * cols, np.float32)
    my = np.zeros(rows * cols, np.float32)
    mx[:n] = s * W - 0.5
    my[:n] = (1.0 - t) * H - 0.5
    out = cv2.remap(
        texture, mx.reshape(rows, cols), my.reshape(rows, cols), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )
    return np.asarray(out.reshape(-1, texture.shape[2])[:n], np.uint8)


# --------------------------------------------------------------------------- main entry


@dataclass
class _Layout:
    """Stage 1: where the regions lie on the face (face coordinates u along strike, v up the dip [m])."""

    tir_half: float
    tv0: float
    tv1: float
    regions_uv: dict[str, tuple[float, float]]
    up_v0: float
    up_v1: float
    min_upper_band: float

    @property
    def has_upper(self) -> bool:
        """Whether the upper cliff band is tall enough for blocks."""
        return self.up_v1 > self.up_v0 + self.min_upper_band


@dataclass
class _Mesh:
    """Stage 3: the exact arrangement meshed (slope-frame vertices, faces, facet of each face)."""

    hm: HeightMesh  # uv (V, 2) face coordinates, w (V,), face_plane (F,)
    vertices: NDArray[np.float64]
    faces: NDArray[np.int32]
    face_facet: NDArray[np.int32]
    n_facets: int


@dataclass
class _Facets:
    """Stage 4: one :class:`Facet` per connected planar region, and the designed zone tag of each plane."""

    facets: list[Facet]
    tag_of_plane: dict[int, str]


@dataclass
class _Texture:
    """Stage 5: the texture over the face domain and its mapping (OBJ coordinates per face corner)."""

    texture: NDArray[np.uint8]
    uv: NDArray[np.float32]
    u0: float
    v1: float
    width_px: int
    height_px: int
    facet_set: NDArray[np.int32]


@dataclass
class _Cloud:
    """Stage 6: the sampled point cloud (empty when ``make_cloud`` is off)."""

    xyz: NDArray[np.float64]
    rgb: NDArray[np.uint8]
    normal: NDArray[np.float32]
    facet: NDArray[np.int32]


def _plan_layout(spec: SiteSpec, b: _Builder) -> _Layout:
    """TIR at the observer's altitude with three regions across it; the upper cliff above it."""
    L = spec.layout
    sin_f = math.sin(math.radians(spec.main_face_dip_deg))
    tir_half = min(L.tir_half_width_max_m, L.tir_half_width_fraction * spec.width_m)
    tir_z0 = L.tir_base_m
    tir_z1 = min(tir_z0 + spec.tir_height_m, L.tir_top_max_fraction * spec.height_m)
    tv0, tv1 = tir_z0 / sin_f, tir_z1 / sin_f
    third = 2 * tir_half / 3
    regions_uv = {
        "clutter": (-tir_half, -tir_half + third),
        "prominent": (-tir_half + third, tir_half - third),
        "single_plane": (tir_half - third, tir_half),
    }
    return _Layout(tir_half, tv0, tv1, regions_uv, tv1 + L.upper_gap_m, b.v1 - L.upper_gap_m, L.upper_min_band_m)


def _upper_blocks(spec: SiteSpec, b: _Builder, lay: _Layout, rng: np.random.Generator) -> None:
    """Medium blocks over the upper cliff."""
    L = spec.layout
    if not lay.has_upper:
        return
    pers = float(np.mean([s.persistence_m for s in spec.joint_sets]))
    area = (b.u1 - b.u0) * (lay.up_v1 - lay.up_v0)
    n_up = int(round(spec.block_density * area / L.upper_area_per_block_m2))
    m = L.upper_edge_margin_m
    for _ in range(n_up):
        su = float(np.clip(pers * rng.uniform(*L.upper_size_factor), *L.upper_size_clip_m))
        sv = float(np.clip(su * rng.uniform(*L.upper_aspect), *L.upper_size_clip_m))
        b.add_block(
            rng.uniform(b.u0 + m, b.u1 - m),
            rng.uniform(lay.up_v0, lay.up_v1),
            su,
            sv,
            rng.uniform(*L.upper_protrusion_m),
            rng,
            front="J1" if rng.uniform() < L.upper_j1_front_probability and b.subvertical else "fracture",
            on_surface=rng.uniform() < L.upper_on_surface_probability,
        )


def _designed_blocks(spec: SiteSpec, b: _Builder, lay: _Layout, rng: np.random.Generator) -> list[str]:
    """Designed failure faces on the upper cliff (non-joint faces oriented so each mechanism is feasible).

    Returns:
        The zone tags placed, ``designed_<mechanism>_<r>``.
    """
    L = spec.layout
    zone_tags = []
    for mech, n, _margin in _design_zone_normals(spec, b.frame):
        for r in range(L.designed_per_mechanism):
            if not lay.has_upper:
                break
            zu = b.u0 + (b.u1 - b.u0) * (
                L.designed_u_start + L.designed_u_step * r + L.designed_u_jitter * rng.uniform()
            )
            zv = lay.up_v0 + (lay.up_v1 - lay.up_v0) * rng.uniform(*L.designed_v_range)
            tag = f"designed_{mech}_{r}"
            b.add_block(
                zu,
                zv,
                rng.uniform(*L.designed_size_m),
                rng.uniform(*L.designed_size_m),
                rng.uniform(*L.designed_protrusion_m),
                rng,
                front=n,
                tag=tag,
            )
            zone_tags.append(tag)
    return zone_tags


def _prominent_blocks(spec: SiteSpec, b: _Builder, lay: _Layout, rng: np.random.Generator) -> None:
    """Large blocks of varied size (large dominant planes, long sharp edges), a few smaller ones stacked on them."""
    L = spec.layout
    tv0, tv1 = lay.tv0, lay.tv1
    cu0, cu1 = lay.regions_uv["prominent"]
    ncols = max(1, int(round((cu1 - cu0) / L.prominent_column_m)))
    nrows = max(1, int(round((tv1 - tv0) / L.prominent_row_m)))
    col_w = rng.dirichlet(np.full(ncols, L.prominent_dirichlet_alpha)) * (cu1 - cu0)
    col_e = np.concatenate([[cu0], cu0 + np.cumsum(col_w)])
    jit = L.prominent_jitter_m
    for i in range(ncols):
        row_h = rng.dirichlet(np.full(nrows, L.prominent_dirichlet_alpha)) * (tv1 - tv0)
        row_e = np.concatenate([[tv0], tv0 + np.cumsum(row_h)])
        for j in range(nrows):
            b.add_block(
                0.5 * (col_e[i] + col_e[i + 1]) + rng.uniform(-jit, jit),
                0.5 * (row_e[j] + row_e[j + 1]) + rng.uniform(-jit, jit),
                col_w[i] * rng.uniform(*L.prominent_oversize),
                row_h[j] * rng.uniform(*L.prominent_oversize),
                rng.uniform(*L.prominent_protrusion_m),
                rng,
                front="J1" if b.subvertical else "fracture",
                p_include=1.0,
                tag="prominent",
            )
    m, top = L.stacked_margin_m, L.stacked_top_margin_m
    for _ in range(int(rng.integers(*L.stacked_count))):
        sz = rng.uniform(*L.stacked_size_m)
        b.add_block(
            rng.uniform(cu0 + m, cu1 - m),
            rng.uniform(tv0 + m, tv1 - top),
            sz,
            sz * rng.uniform(*L.stacked_aspect),
            rng.uniform(*L.stacked_protrusion_m),
            rng,
            front="J1" if b.subvertical and rng.uniform() < L.stacked_j1_front_probability else "fracture",
            p_include=1.0,
            tag="prominent",
            on_surface=True,
        )


def _single_plane_block(spec: SiteSpec, b: _Builder, lay: _Layout, rng: np.random.Generator) -> None:
    """One big block filling the single_plane region."""
    L = spec.layout
    tv0, tv1 = lay.tv0, lay.tv1
    su0, su1 = lay.regions_uv["single_plane"]
    b.add_block(
        0.5 * (su0 + su1),
        0.5 * (tv0 + tv1),
        L.single_plane_width_fraction * (su1 - su0),
        L.single_plane_height_fraction * (tv1 - tv0),
        L.single_plane_protrusion_m,
        rng,
        front="J1" if b.subvertical else "fracture",
        p_include=L.single_plane_p_include,
        tag="single_plane",
    )


def _clutter_blocks(spec: SiteSpec, b: _Builder, lay: _Layout, rng: np.random.Generator) -> None:
    """Many small blocks, fronted by any set or by a fracture."""
    L = spec.layout
    tv0, tv1 = lay.tv0, lay.tv1
    lu0, lu1 = lay.regions_uv["clutter"]
    n_cl = int(round(spec.block_density * (lu1 - lu0) * (tv1 - tv0) / L.clutter_area_per_block_m2))
    vis_sets = list(range(len(spec.joint_sets)))
    for _ in range(n_cl):
        s = rng.uniform(*L.clutter_size_m)
        front = f"J{int(rng.choice(vis_sets)) + 1}" if rng.uniform() < L.clutter_joint_front_probability else "fracture"
        b.add_block(
            rng.uniform(lu0, lu1),
            rng.uniform(tv0, tv1),
            s,
            s * rng.uniform(*L.clutter_aspect),
            rng.uniform(*L.clutter_protrusion_m),
            rng,
            front=front,
            p_include=L.clutter_p_include,
            tag="clutter",
        )


def _place_blocks(spec: SiteSpec, b: _Builder, lay: _Layout) -> list[str]:
    """Stage 2: every block, region by region, from one generator (the order fixes the random draws).

    Returns:
        The designed zone tags.
    """
    rng = np.random.default_rng([int(spec.seed), 3])
    _upper_blocks(spec, b, lay, rng)
    zone_tags = _designed_blocks(spec, b, lay, rng)
    _prominent_blocks(spec, b, lay, rng)
    _single_plane_block(spec, b, lay, rng)
    _clutter_blocks(spec, b, lay, rng)
    return zone_tags


def _build_mesh(b: _Builder) -> _Mesh:
    """Stage 3: the exact plane arrangement of base and blocks, meshed conformingly, split into facets."""
    abc = np.array(b.planes.abc, np.float64)
    arr = build_arrangement(abc, b.tin_pts, b.tin_tris, b.tin_plane, b.blocks, (b.du0, b.v0, b.du1, b.dv1))
    hm = conforming_mesh(arr, abc)
    comp = face_components(hm.faces, hm.face_plane)
    uvw = np.column_stack([hm.uv, hm.w])
    vertices = b.frame.to_slope(uvw)
    faces = hm.faces.astype(np.int32)
    face_facet = comp.astype(np.int32)
    return _Mesh(hm, vertices, faces, face_facet, int(face_facet.max()) + 1)


def _build_facets(b: _Builder, mesh: _Mesh) -> _Facets:
    """Stage 4: area, centroid, orientation and outline of every facet."""
    vertices, faces, face_facet, n_fac, hm = mesh.vertices, mesh.faces, mesh.face_facet, mesh.n_facets, mesh.hm
    tri = vertices[faces]
    cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    tri_area = 0.5 * np.linalg.norm(cr, axis=1)
    tri_cent = tri.mean(axis=1)
    facet_area = np.bincount(face_facet, tri_area, n_fac).astype(np.float64)
    sums = [np.bincount(face_facet, tri_area * tri_cent[:, k], n_fac) for k in range(3)]
    cent: NDArray[np.float64] = np.stack(sums, axis=1).astype(np.float64)
    cent /= np.maximum(facet_area, 1e-300)[:, None]
    plane_of = np.zeros(n_fac, np.int64)
    plane_of[face_facet] = hm.face_plane
    order = np.argsort(face_facet, kind="stable")
    bounds = np.flatnonzero(np.concatenate([[True], face_facet[order][1:] != face_facet[order][:-1], [True]]))
    tag_of_plane: dict[int, str] = {}
    for bi, planes in enumerate(b.blocks):
        tag = b.block_info[bi]["tag"]
        if tag.startswith("designed"):
            tag_of_plane[planes[0]] = tag
    facets: list[Facet] = []
    for fid in range(n_fac):
        pi = int(plane_of[fid])
        n = b.planes.normal[pi]
        dip, dd = normal_to_dip_dipdir(n)
        fidx = order[bounds[fid] : bounds[fid + 1]]
        loop = boundary_loop(faces[fidx], hm.uv)
        facets.append(
            Facet(
                id=fid,
                set_id=int(b.planes.set_id[pi]),
                normal=n.copy(),
                point=cent[fid],
                dip_deg=float(dip),
                dip_direction_deg=float(dd),
                overhang=bool(n[2] < 0),
                area_m2=float(facet_area[fid]),
                polygon=vertices[loop] if loop else np.zeros((0, 3)),
                plane_id=pi,
                kind=b.planes.kind[pi],
            )
        )
    return _Facets(facets, tag_of_plane)


def _build_texture(spec: SiteSpec, b: _Builder, mesh: _Mesh, facets: list[Facet]) -> _Texture:
    """Stage 5: facet labels rasterised over the face domain, a rock texture drawn on them, per-corner uv."""
    hm, faces, face_facet = mesh.hm, mesh.faces, mesh.face_facet
    texel = spec.texel_m
    TW = int(math.ceil((b.du1 - b.du0) / texel))
    TH = int(math.ceil((b.dv1 - b.v0) / texel))
    tex_u0, tex_v1 = b.du0, b.dv1
    labels = np.full((TH, TW), -1, np.int32)
    px = (hm.uv[:, 0] - tex_u0) / texel - 0.5
    py = (tex_v1 - hm.uv[:, 1]) / texel - 0.5
    _raster_labels(labels, np.stack([px, py], axis=1), np.asarray(faces, np.int64), np.asarray(face_facet, np.int32))
    labels = _fill_unlabelled(labels)
    facet_set = np.array([f.set_id for f in facets], np.int32)
    texture = make_rock_texture(
        labels,
        facet_set,
        texel,
        np.random.default_rng([int(spec.seed), 4]),
        np.array([f.normal for f in facets]),
        facet_area_m2=np.array([f.area_m2 for f in facets]),
    )
    s_v = (hm.uv[:, 0] - tex_u0) / (TW * texel)
    t_v = 1.0 - (tex_v1 - hm.uv[:, 1]) / (TH * texel)
    vert_st = np.stack([s_v, t_v], axis=1).astype(np.float32)
    return _Texture(texture, vert_st[faces], tex_u0, tex_v1, TW, TH, facet_set)


def _build_cloud(spec: SiteSpec, fr: FaceFrame, mesh: _Mesh, facets: list[Facet], tex: _Texture) -> _Cloud:
    """Stage 6: sampled facets, coloured from the texture, with noise, joint roughness and holes."""
    if not spec.make_cloud:
        return _Cloud(np.zeros((0, 3)), np.zeros((0, 3), np.uint8), np.zeros((0, 3), np.float32), np.zeros(0, np.int32))
    texel = spec.texel_m
    cloud_xyz, cloud_facet = _sample_cloud(
        mesh.vertices, mesh.faces, mesh.face_facet, facets, spec.point_spacing_m, int(spec.seed)
    )
    crng = np.random.default_rng([int(spec.seed), 5])
    fn = np.array([f.normal for f in facets])
    cn = fn[cloud_facet]
    st_face = fr.to_face(cloud_xyz)
    cs = (st_face[:, 0] - tex.u0) / (tex.width_px * texel)
    ct = 1.0 - (tex.v1 - st_face[:, 1]) / (tex.height_px * texel)
    cloud_rgb = _texture_lookup(tex.texture, cs, ct)
    disp = crng.normal(0.0, spec.noise_m, len(cloud_xyz))
    set_of_pt = tex.facet_set[cloud_facet]
    for k in range(-1, len(spec.joint_sets)):
        sel = set_of_pt == k
        if not sel.any():
            continue
        amp = spec.main_face_roughness_m if k < 0 else spec.joint_sets[k].roughness_m
        if amp > 0:
            disp[sel] += amp * _smooth_field(
                cloud_xyz[sel], np.random.default_rng([int(spec.seed), 6, k + 1]), (0.15, 0.4, 1.2)
            )
    cloud_xyz = cloud_xyz + disp[:, None] * cn
    keep = _holes(cloud_xyz, np.array([f.overhang for f in facets])[cloud_facet], spec.hole_fraction, crng)
    return _Cloud(
        cloud_xyz[keep].astype(np.float32).astype(np.float64),
        cloud_rgb[keep],
        cn[keep].astype(np.float32),
        cloud_facet[keep].astype(np.int32),
    )


def _regions(fr: FaceFrame, lay: _Layout) -> list[dict[str, Any]]:
    """Ground-truth entry of each TIR region: slope-frame bounding box and face-coordinate rectangle."""
    tv0, tv1 = lay.tv0, lay.tv1
    regions = []
    for name, (ru0, ru1) in lay.regions_uv.items():
        box = fr.to_slope(
            np.array([[x, y, z] for x in (ru0, ru1) for y in (tv0, tv1) for z in (-0.5, 1.5)], np.float64)
        )
        regions.append(
            {
                "name": name,
                "kind": name,
                "bbox": [box.min(axis=0).tolist(), box.max(axis=0).tolist()],
                "uv_rect": [ru0, tv0, ru1, tv1],
            }
        )
    return regions


def generate_site(spec: SiteSpec | None = None) -> Site:
    """Build the site described by ``spec`` (deterministic: same spec -> identical arrays).

    Stages: base TIN, layout, blocks, mesh, facets, texture, cloud, camera and TIR, ground truth.
    """
    spec = spec if spec is not None else default_spec(0)
    if not spec.joint_sets:
        spec = replace(spec, joint_sets=default_spec(spec.seed).joint_sets)
    _validate(spec)
    b = _Builder(spec)
    fr = b.frame
    b.make_base()
    lay = _plan_layout(spec, b)
    zone_tags = _place_blocks(spec, b, lay)
    mesh = _build_mesh(b)
    fac = _build_facets(b, mesh)
    tex = _build_texture(spec, b, mesh, fac.facets)
    cloud = _build_cloud(spec, fr, mesh, fac.facets, tex)

    # camera, TIR, init pose
    tir_uv = np.array(
        [
            [-lay.tir_half, lay.tv0, 0.0],
            [lay.tir_half, lay.tv0, 0.0],
            [lay.tir_half, lay.tv1, 0.0],
            [-lay.tir_half, lay.tv1, 0.0],
        ]
    )
    tir_corners = fr.to_slope(tir_uv)
    tir_center = tir_corners.mean(axis=0)
    K = np.array(
        [
            [spec.camera_focal_px, 0.0, (spec.camera_width - 1) / 2.0],
            [0.0, spec.camera_focal_px, (spec.camera_height - 1) / 2.0],
            [0.0, 0.0, 1.0],
        ]
    )
    T = init_pose(tir_center, fr.e_w, spec.camera_distance_m, spec.camera_height_m)

    site = Site(
        spec=spec,
        vertices=mesh.vertices,
        faces=mesh.faces,
        face_facet=mesh.face_facet,
        uv=tex.uv,
        texture=tex.texture,
        cloud_xyz=cloud.xyz,
        cloud_rgb=cloud.rgb,
        cloud_normal=cloud.normal,
        cloud_facet=cloud.facet,
        facets=fac.facets,
        joint_sets=list(spec.joint_sets),
        ground_truth={},
        T_slope_camera_init=T,
        tir_corners=tir_corners,
        camera_K=K,
        camera_size=(int(spec.camera_width), int(spec.camera_height)),
        camera_D=np.zeros(5),
        frame=fr,
    )
    site.ground_truth = _ground_truth(
        site, b, _regions(fr, lay), zone_tags, fac.tag_of_plane, (tex.u0, tex.v1, tex.width_px, tex.height_px)
    )
    return site


def init_pose(
    tir_center: NDArray[np.float64], face_normal: NDArray[np.float64], distance_m: float, height_m: float
) -> NDArray[np.float64]:
    """T_slope_camera of a level camera ``distance_m`` in front of the TIR centre, at ``height_m`` [m].

    The optical axis is horizontal and points at the face (against the horizontal part of the
    face's outward normal); image x runs along the face strike (to the right), image y down.
    """
    h = np.array([face_normal[0], face_normal[1], 0.0])
    h /= np.linalg.norm(h)
    z_c = -h
    x_c = np.cross(z_c, [0.0, 0.0, 1.0])
    x_c /= np.linalg.norm(x_c)
    y_c = np.cross(z_c, x_c)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2] = x_c, y_c, z_c
    T[:3, 3] = [tir_center[0] + distance_m * h[0], tir_center[1] + distance_m * h[1], height_m]
    return T


@numba.njit(cache=True, nogil=True)
def _raster_labels(labels, uv, faces, face_label):  # type: ignore[no-untyped-def]  # pragma: no cover - numba
    """Label every texel whose centre (integer coordinates of ``uv``) lies in a triangle with its face's label.

    Centre sampling puts a boundary between two faces exactly where the mesh edge is; a conservative fill
    (``cv2.fillConvexPoly``) gave the later face the texels the edge only touches, moving the joint traces
    drawn along facet boundaries by up to a texel."""
    H, W = labels.shape
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        ax, ay, bx, by, cx, cy = uv[a, 0], uv[a, 1], uv[b, 0], uv[b, 1], uv[c, 0], uv[c, 1]
        area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
        if area == 0.0:
            continue
        x0 = max(int(np.ceil(min(ax, bx, cx))), 0)
        x1 = min(int(np.floor(max(ax, bx, cx))), W - 1)
        y0 = max(int(np.ceil(min(ay, by, cy))), 0)
        y1 = min(int(np.floor(max(ay, by, cy))), H - 1)
        for y in range(y0, y1 + 1):
            for x in range(x0, x1 + 1):
                w0 = ((bx - x) * (cy - y) - (by - y) * (cx - x)) / area
                w1 = ((cx - x) * (ay - y) - (cy - y) * (ax - x)) / area
                w2 = 1.0 - w0 - w1
                if w0 >= 0.0 and w1 >= 0.0 and w2 >= 0.0:
                    labels[y, x] = face_label[f]


def _fill_unlabelled(labels: NDArray[np.int32]) -> NDArray[np.int32]:
    """Give unlabelled texels (rasterisation gaps) the label of the nearest labelled texel."""
    miss = labels < 0
    if not miss.any() or miss.all():
        return labels
    _, idx = cv2.distanceTransformWithLabels(miss.astype(np.uint8), cv2.DIST_L2, 3, labelType=cv2.DIST_LABEL_PIXEL)
    lab_of_idx = np.full(int(idx.max()) + 1, -1, np.int32)
    lab_of_idx[idx[~miss]] = labels[~miss]
    return np.where(miss, lab_of_idx[idx], labels).astype(np.int32)


def _holes(
    xyz: NDArray[np.float64], overhang: NDArray[np.bool_], fraction: float, rng: np.random.Generator
) -> NDArray[np.bool_]:
    """Keep-mask that removes round patches (half of them centred on overhangs, as UAV occlusion does)."""
    keep = np.ones(len(xyz), bool)
    if fraction <= 0 or len(xyz) == 0:
        return keep
    tree = cKDTree(xyz)
    target = fraction * len(xyz)
    removed = 0
    ov = np.flatnonzero(overhang)
    for it in range(2000):
        if removed >= target:
            break
        pool = ov if (it % 2 == 0 and len(ov)) else None
        c = int(rng.choice(pool)) if pool is not None else int(rng.integers(len(xyz)))
        r = rng.uniform(0.12, 0.45)
        idx = np.asarray(tree.query_ball_point(xyz[c], r), np.int64)
        idx = idx[keep[idx]]
        keep[idx] = False
        removed += len(idx)
    return keep


def realised_orientation(site: Site, k: int) -> dict[str, float | int]:
    """Mean orientation of set k as generated: the principal axis of its joint facets' normals (axial, so
    planes on both sides of the vertical count as one orientation), each facet weighted by its cloud points
    (by its area when the site has no cloud).  It differs from the designed mean by the sampling of the set's
    finite number of planes and by what the cloud sees of them (occluded and overhanging facets get fewer
    points): 0.1-1.8 deg between the two axes on seeds 0-6 at 3 cm.  This is the orientation a method can
    recover from the cloud."""
    fs = [f for f in site.facets if f.set_id == k and f.kind == "joint"]
    if not fs:
        return {"dip_deg": float("nan"), "dip_direction_deg": float("nan"), "facets": 0, "points": 0}
    w = np.zeros(len(fs))
    if len(site.cloud_facet):
        counts = np.bincount(site.cloud_facet, minlength=max(f.id for f in site.facets) + 1)
        w = counts[[f.id for f in fs]].astype(np.float64)
    if w.sum() <= 0:
        w = np.array([f.area_m2 for f in fs])
    n = np.array([f.normal for f in fs], np.float64)
    T = (n * w[:, None]).T @ n
    axis = np.linalg.eigh(T)[1][:, -1]
    dip, dd = normal_to_dip_dipdir(axis)
    return {"dip_deg": float(dip), "dip_direction_deg": float(dd), "facets": len(fs), "points": int(w.sum())}


def realised_set_orientations(ground_truth: dict[str, Any]) -> list[tuple[float, float]]:
    """(dip, dip direction) [deg] per joint set as realised in the site (``realised``; ground truth written
    before it existed: the designed means)."""
    out = []
    for js in ground_truth["joint_sets"]:
        r = js.get("realised") or js
        out.append((float(r["dip_deg"]), float(r["dip_direction_deg"])))
    return out


def _ground_truth(
    site: Site,
    b: _Builder,
    regions: list[dict[str, Any]],
    zone_tags: list[str],
    tag_of_plane: dict[int, str],
    tex: tuple[float, float, int, int],
) -> dict[str, Any]:
    spec = site.spec
    sets = [(s.dip_deg, s.dip_direction_deg) for s in spec.joint_sets]
    axes = wedge_axes(sets)
    planar, wedge, topp = [], [], []
    amb: dict[str, list[int]] = {"planar": [], "wedge": [], "toppling": []}
    margins = []
    for f in site.facets:
        m = facet_margins(tuple(f.normal), sets, spec.tolerance_deg, axes)
        margins.append({k: float(v.margin) for k, v in m.items()})
        for mech in amb:
            if m[mech].ambiguous(spec.ambiguity_deg):
                amb[mech].append(f.id)
        if m["planar"].feasible_items:
            planar.append({"facet_id": f.id, "set_ids": [int(i[0]) for i in m["planar"].feasible_items]})
        if m["toppling"].feasible_items:
            topp.append({"facet_id": f.id, "set_ids": [int(i[0]) for i in m["toppling"].feasible_items]})
        if m["wedge"].feasible_items:
            pairs = [[int(i), int(j)] for i, j in m["wedge"].feasible_items]
            wedge.append({"facet_id": f.id, "set_pair": pairs[0], "set_pairs": pairs})
    designed = []
    for f in site.facets:
        tag = tag_of_plane.get(f.plane_id)
        if tag:
            designed.append({"facet_id": f.id, "mechanism": tag.split("_")[1], "tag": tag})
    facets_json = []
    for f, mg in zip(site.facets, margins):
        d = f.to_json()
        d["kinematic_margin_deg"] = mg
        facets_json.append(d)
    spec_d = asdict(spec)
    if spec.layout == LayoutSpec():
        del spec_d["layout"]  # the default layout: ground truth as before it could be configured
    tir_c = site.tir_corners
    K = site.camera_K
    return {
        "format_version": FORMAT_VERSION,
        "kind": KIND,
        "seed": int(spec.seed),
        "spec": spec_d,
        "origin": [0.0, 0.0, 0.0],
        "frame": "slope (x east, y north, z up) [m]; outward normals; dip: rock_susceptibility.orientation",
        "main_face": {
            "dip_deg": float(spec.main_face_dip_deg),
            "dip_direction_deg": float(spec.main_face_dip_direction_deg),
            "normal": site.frame.e_w.tolist(),
            "cliff_uv": [b.u0, b.v0, b.u1, b.v1],
            "domain_uv": [b.du0, b.v0, b.du1, b.dv1],
            "face_frame": {
                "origin": site.frame.origin.tolist(),
                "e_u": site.frame.e_u.tolist(),
                "e_v": site.frame.e_v.tolist(),
                "e_w": site.frame.e_w.tolist(),
            },
        },
        "joint_sets": [
            {
                "id": f"J{i + 1}",
                "index": i,
                "dip_deg": float(s.dip_deg),
                "dip_direction_deg": float(s.dip_direction_deg),
                "spacing_m": float(s.spacing_m),
                "persistence_m": float(s.persistence_m),
                "roughness_m": float(s.roughness_m),
                "dispersion_deg": float(s.dispersion_deg),
                "subvertical": bool(s.dip_deg >= 80.0),
                "realised": realised_orientation(site, i),
            }
            for i, s in enumerate(spec.joint_sets)
        ],
        "facets": facets_json,
        "failure_zones": {
            "tolerance_deg": float(spec.tolerance_deg),
            "ambiguity_deg": float(spec.ambiguity_deg),
            "convention": "alpha_p, beta_p from the upward normal; dz = outward normal z (dz<0: overhang rows)",
            "planar": planar,
            "wedge": wedge,
            "toppling": topp,
            "ambiguous_facet_ids": sorted(set(amb["planar"]) | set(amb["wedge"]) | set(amb["toppling"])),
            "ambiguous": amb,
            "designed": designed,
        },
        "overhang_facet_ids": [f.id for f in site.facets if f.overhang],
        # facets whose normal is within ambiguity_deg of horizontal: the overhang flag may flip there
        "overhang_ambiguous_facet_ids": [
            f.id for f in site.facets if abs(math.degrees(math.asin(min(1.0, abs(f.normal[2]))))) < spec.ambiguity_deg
        ],
        "tir": {
            "corners": tir_c.tolist(),
            "center": tir_c.mean(axis=0).tolist(),
            "normal": site.frame.e_w.tolist(),
        },
        "init_pose": {"T_slope_camera": site.T_slope_camera_init.tolist()},
        "camera": {
            "width": int(site.camera_size[0]),
            "height": int(site.camera_size[1]),
            "K": K.tolist(),
            "D": site.camera_D.tolist(),
            "distortion_model": "plumb_bob",
        },
        "regions": regions,
        "texture": {
            "file": TEXTURE_FILE,
            "u0": float(tex[0]),
            "v1": float(tex[1]),
            "width_px": int(tex[2]),
            "height_px": int(tex[3]),
            "texel_m": float(spec.texel_m),
            "mapping": "s = (u - u0) / (width_px * texel_m), t = 1 - (v1 - v) / (height_px * texel_m)",
        },
        "files": {
            "mesh": OBJ_FILE,
            "material": MTL_FILE,
            "texture": TEXTURE_FILE,
            "cloud": CLOUD_FILE,
            "mesh_labels": LABELS_FILE,
        },
        "counts": {
            "vertices": len(site.vertices),
            "faces": len(site.faces),
            "facets": len(site.facets),
            "cloud_points": len(site.cloud_xyz),
        },
    }
