"""A discrete-fracture-network (DFN) rock mass with a cliff excavated through it (issue 23 §1).

Construction (all seeded, deterministic):

1. **Joint planes.**  Per set, plane positions along the set's mean normal are drawn with gaps from a
   negative-exponential (shifted by ``min_spacing_m``) or a log-normal distribution whose mean is
   ``spacing_m``; each plane's normal is drawn from a Fisher (von Mises–Fisher) distribution about the
   set mean with concentration ``fisher_kappa``.  The planes pass through the drawn points of a line
   along the mean normal through the centre of the modelled volume.
2. **Block system.**  The planes cut the rock into convex cells (identified by their side of every plane,
   found on a 3-D sample grid of step ``sample_step_m``).  Persistence: the face shared by two cells on
   a joint plane is present with probability ``p`` (per face, hashed from the plane and the face), so a
   trace runs across other sets' planes and terminates at one of them; where the face is absent the two
   cells belong to one (non-convex) block.  ``p`` follows from the set's mean trace length
   ``persistence_m`` and the frequency of other-set planes crossing it (see :func:`persistence_probability`).
3. **Excavation.**  A block is removed when its centroid lies outside the erosion envelope (the main face
   plane, a smooth relief, an overhanging upper part, a per-block random erosion depth).  The exposed
   rock is the outer boundary of the kept cells, as a height field over the face frame
   (:func:`~rock_sim.geometry.build_arrangement` with cell floors), so every exposed face
   is a joint face, labelled with its set and plane, and the crease edges are exact plane intersections.
   ``face_set`` makes the envelope parallel to one set, which then forms most of the face.
4. **Residue.**  Only the talus apron at the foot (a rough TIN) is labelled "no set" (``set_id = -1``,
   kind ``talus``); gaps where a cell was too small for the sample grid show the surface behind it.

The result is a :class:`~rock_sim.site.Site` (the mesh, texture, labels and cloud formats
that :class:`~rock_susceptibility.template.render.SiteRenderer` and ``site_io`` read) whose ground truth also
records what the geometry realises (``ground_truth["dfn"]``): per set the mean / median spacing on
scanlines along its normal, the exposed trace lengths, the exposed area; per face its set and plane; the
kinematic mechanisms per facet from the exact facet normals (:mod:`.kinematics_gt`), per point via
:func:`point_mechanisms`.

Weathering (``weathering_radius_m``, 0–5 cm): every piece is split into bands along its edges and every
convex crease is filleted with a circular arc (:func:`_round_convex_edges`); the moved triangles are listed
in ``ground_truth["dfn"]["weathered_face_ids"]`` (they keep their facet label but no longer lie on its
plane).  Fillets are not blended where three faces meet: a small area folds there
(``weathered_folded_area_fraction``, about 0.1 %).
"""

from __future__ import annotations

import math
import zlib
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
import open3d as o3d
from numpy.typing import NDArray
from scipy.cluster.hierarchy import DisjointSet
from scipy.spatial import Delaunay, HalfspaceIntersection, QhullError, cKDTree
from scipy.stats import vonmises_fisher

from rock_sim.geometry import (
    Arrangement,
    FaceFrame,
    boundary_loop,
    build_arrangement,
    clip,
    conforming_mesh,
    face_components,
    poly_area,
    subtract_convex,
)
from rock_sim.site import (
    Facet,
    Site,
    _fill_unlabelled,
    _raster_labels,
    _sample_cloud,
    _smooth_field,
    _texture_lookup,
    init_pose,
    site_ground_truth,
)
from rock_sim.site_spec import JointSetSpec, SiteError, SiteSpec
from rock_sim.texture import make_rock_texture
from rock_susceptibility.orientation import dip_dipdir_to_normal, normal_to_dip_dipdir

SPACING_DISTRIBUTIONS = ("exponential", "lognormal")
MECH_BITS = {"planar": 1, "wedge": 2, "toppling": 4}
_MIN_NW = 0.08  # planes closer than ~4.6° to perpendicular to the face cannot be height-field faces


@dataclass
class DfnSetSpec:
    """One joint set of the fracture network.

    Attributes:
        dip_deg, dip_direction_deg: mean orientation [deg].
        spacing_m: mean normal spacing [m] (the mean of the gap distribution).
        fisher_kappa: Fisher concentration of the plane normals about the mean (100: ~8° mean angle).
        spacing_distribution: "exponential" (shifted by ``min_spacing_m``) or "lognormal".
        spacing_cv: coefficient of variation of the log-normal gaps.
        min_spacing_m: smallest gap [m] (keeps cells above the sample-grid scale).
        persistence_m: mean trace length [m].
        aperture_m: joint aperture [m] (recorded; drawn as nothing yet).
        jrc_amplitude_m, jrc_wavelength_m: roughness of the joint surfaces (a JRC-like std of the
            normal displacement [m] and its dominant wavelength [m]), applied to the point cloud.
    """

    dip_deg: float
    dip_direction_deg: float
    spacing_m: float
    fisher_kappa: float = 300.0
    spacing_distribution: str = "lognormal"
    spacing_cv: float = 0.5
    min_spacing_m: float = 0.05
    persistence_m: float = 3.0
    aperture_m: float = 0.002
    jrc_amplitude_m: float = 0.004
    jrc_wavelength_m: float = 0.25


@dataclass
class DfnSpec:
    """Everything :func:`generate_dfn_site` needs; lengths in metres, angles in degrees.

    ``face_set``: index of the set the envelope is parallel to (that set forms most of the face), or
    None (the envelope has the ``face_dip_deg`` / ``face_dip_direction_deg`` orientation).
    ``max_block_m3``: largest block that absent joint faces may join cells into (larger ones keep the
    face: without a bound the blocks percolate into one at high persistence and the excavation removes
    all or nothing).
    """

    seed: int = 0
    width_m: float = 10.0
    height_m: float = 8.0
    joint_sets: list[DfnSetSpec] = field(default_factory=list)
    face_dip_deg: float = 75.0
    face_dip_direction_deg: float = 180.0
    face_set: int | None = None
    model_depth_m: float = 1.5
    max_block_m3: float = 3.0
    envelope_relief_m: float = 0.3
    erosion_m: float = 0.2
    overhang_m: float = 0.5
    talus_height_m: float = 0.7
    talus_extent_m: float = 1.2
    weathering_radius_m: float = 0.0
    sample_step_m: float = 0.07
    point_spacing_m: float = 0.04
    noise_m: float = 0.002
    texel_m: float = 0.01
    tolerance_deg: float = 20.0
    ambiguity_deg: float = 3.0
    camera_distance_m: float = 6.0
    camera_height_m: float = 1.7
    camera_width: int = 640
    camera_height: int = 480
    camera_focal_px: float = 525.0
    make_cloud: bool = True


def default_dfn_spec(seed: int = 0, face_set: int | None = None, n_sets: int = 4, **overrides: Any) -> DfnSpec:
    """Sets drawn per ``seed`` in designed ranges: J1 sub-vertical and
    face-parallel, J2 out-dipping, J3 into the slope (overhanging undersides), J4 oblique (wedges) and,
    with ``n_sets=5``, J5 a gentle bedding dipping into the slope (its planes form roofs)."""
    if n_sets not in (4, 5):
        raise SiteError(f"default_dfn_spec: n_sets must be 4 or 5, got {n_sets}")
    rng = np.random.default_rng([int(seed), 177])
    u = rng.uniform
    sets = [
        DfnSetSpec(u(84, 88), u(170, 190), u(0.6, 0.9), persistence_m=u(3.0, 5.0), fisher_kappa=400.0),
        DfnSetSpec(u(35, 50), u(168, 192), u(0.8, 1.2), persistence_m=u(2.0, 3.5)),
        DfnSetSpec(u(60, 72), float(np.mod(u(-12, 12), 360)), u(0.8, 1.2), persistence_m=u(2.0, 3.5)),
        DfnSetSpec(u(55, 70), u(115, 135), u(0.9, 1.4), persistence_m=u(2.0, 3.5), spacing_distribution="exponential"),
    ]
    j5 = DfnSetSpec(u(24, 32), float(np.mod(u(-15, 15), 360)), u(0.9, 1.3), persistence_m=u(2.5, 4.0))
    if n_sets == 5:
        sets.append(j5)
    spec = DfnSpec(seed=int(seed), joint_sets=sets, face_set=face_set)
    for k, v in overrides.items():
        if not hasattr(spec, k):
            raise SiteError(f"default_dfn_spec: unknown DfnSpec field {k!r}")
        setattr(spec, k, v)
    return spec


def _validate(spec: DfnSpec) -> None:
    if not spec.joint_sets:
        raise SiteError("DfnSpec.joint_sets is empty; give at least one DfnSetSpec (or use default_dfn_spec)")
    if spec.width_m <= 1 or spec.height_m <= 1:
        raise SiteError(f"DfnSpec: width_m/height_m must exceed 1 m, got {spec.width_m} x {spec.height_m}")
    if spec.face_set is not None and not 0 <= spec.face_set < len(spec.joint_sets):
        raise SiteError(f"DfnSpec.face_set={spec.face_set} is not a set index (0..{len(spec.joint_sets) - 1})")
    if not 0.0 <= spec.weathering_radius_m <= 0.05:
        raise SiteError(f"DfnSpec.weathering_radius_m={spec.weathering_radius_m} outside [0, 0.05] m (0-5 cm)")
    if not 0.02 <= spec.sample_step_m <= 0.3:
        raise SiteError(f"DfnSpec.sample_step_m={spec.sample_step_m} outside [0.02, 0.3] m")
    for i, s in enumerate(spec.joint_sets):
        if s.spacing_distribution not in SPACING_DISTRIBUTIONS:
            raise SiteError(
                f"DfnSpec.joint_sets[{i}].spacing_distribution={s.spacing_distribution!r}; "
                f"choose one of {SPACING_DISTRIBUTIONS}"
            )
        if not (s.spacing_m > s.min_spacing_m > 0 and s.fisher_kappa > 0 and s.persistence_m > 0):
            raise SiteError(f"DfnSpec.joint_sets[{i}] invalid: {s}; need spacing_m > min_spacing_m > 0, kappa > 0")


# --------------------------------------------------------------------------- joint planes


@dataclass
class JointPlanes:
    """The generated planes: ``normal`` (P, 3) unit, oriented out of the face (``normal . e_w > 0``);
    ``offset`` (P,) with ``normal . x = offset`` [m]; ``set_id`` (P,); ``origin`` / ``axis`` the line of
    each set along which the positions were drawn (per set)."""

    normal: NDArray[np.float64]
    offset: NDArray[np.float64]
    set_id: NDArray[np.int32]
    origin: NDArray[np.float64]
    axis: NDArray[np.float64]  # (n_sets, 3) mean normals (oriented like the planes)
    extent: NDArray[np.float64]  # (n_sets, 2) range of positions along the axis [m]


def draw_gaps(s: DfnSetSpec, n: int, rng: np.random.Generator) -> NDArray[np.float64]:
    """``n`` gaps [m] of the set's spacing distribution (mean ``spacing_m``)."""
    if s.spacing_distribution == "exponential":
        return s.min_spacing_m + rng.exponential(s.spacing_m - s.min_spacing_m, n)
    sig = math.sqrt(math.log1p(s.spacing_cv**2))
    mu = math.log(s.spacing_m) - 0.5 * sig * sig
    return np.maximum(s.min_spacing_m, rng.lognormal(mu, sig, n))


def generate_planes(spec: DfnSpec, frame: FaceFrame, box_uvw: NDArray[np.float64]) -> JointPlanes:
    """Joint planes of every set covering the face-frame box ``box_uvw`` ((2, 3): min, max corner)."""
    corners = np.array([[box_uvw[i, 0], box_uvw[j, 1], box_uvw[k, 2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    cx = frame.to_slope(corners)
    centre = cx.mean(axis=0)
    normals, offsets, sids, axes, ext = [], [], [], [], []
    for k, s in enumerate(spec.joint_sets):
        rng = np.random.default_rng([int(spec.seed), 31, k])
        mean = dip_dipdir_to_normal(s.dip_deg, s.dip_direction_deg)
        if mean @ frame.e_w < 0:
            mean = -mean
        if float(mean @ frame.e_w) < _MIN_NW:
            raise SiteError(
                f"DfnSpec.joint_sets[{k}] ({s.dip_deg:.1f}/{s.dip_direction_deg:.1f}) is within 5° of perpendicular "
                "to the face; its planes cannot be exposed faces of the height field: turn the set or the face"
            )
        proj = (cx - centre) @ mean
        t0, t1 = float(proj.min()), float(proj.max())
        n = int(math.ceil((t1 - t0) / s.spacing_m)) + 1
        gaps = draw_gaps(s, n, rng)
        # normalise the sample so its mean is exactly spacing_m (the distribution's shape is kept): the
        # realised spacing then equals the configured one up to what the scatter and the scanline change
        g0 = s.min_spacing_m
        gaps = g0 + (gaps - g0) * (s.spacing_m - g0) / max(float(gaps.mean()) - g0, 1e-9)
        t = t0 - rng.uniform(0.0, 0.5 * s.spacing_m) + np.concatenate([[0.0], np.cumsum(gaps[:-1])])
        vmf = vonmises_fisher(mean, s.fisher_kappa)
        nrm = np.asarray(vmf.rvs(len(t), random_state=rng), np.float64).reshape(-1, 3)
        for _ in range(50):  # redraw members too close to perpendicular to the face (documented bias, rare)
            bad = nrm @ frame.e_w < _MIN_NW
            if not bad.any():
                break
            nrm[bad] = np.asarray(vmf.rvs(int(bad.sum()), random_state=rng), np.float64).reshape(-1, 3)
        nrm[nrm @ frame.e_w < _MIN_NW] = mean
        pts = centre + t[:, None] * mean
        normals.append(nrm)
        offsets.append(np.einsum("ij,ij->i", nrm, pts))
        sids.append(np.full(len(t), k, np.int32))
        axes.append(mean)
        ext.append((t0, t1))
    return JointPlanes(
        np.concatenate(normals),
        np.concatenate(offsets),
        np.concatenate(sids),
        centre,
        np.array(axes),
        np.array(ext),
    )


def scanline_gaps(planes: JointPlanes, k: int, origin: NDArray[np.float64], length_m: float) -> NDArray[np.float64]:
    """Gaps [m] between successive set-``k`` planes along a scanline ``origin + t * axis_k``, t in
    [-length/2, length/2] (every plane counted: the spacing of the set, ISRM-style)."""
    d = planes.axis[k]
    sel = planes.set_id == k
    n, off = planes.normal[sel], planes.offset[sel]
    den = n @ d
    ok = np.abs(den) > 0.2
    t = (off[ok] - n[ok] @ origin) / den[ok]
    t = np.sort(t[np.abs(t) <= 0.5 * length_m])
    return np.diff(t)


def realised_spacing(planes: JointPlanes, k: int, frame: FaceFrame, n_lines: int = 5) -> dict[str, Any]:
    """Mean / median spacing of set ``k`` on ``n_lines`` parallel scanlines along its mean normal: the central
    line and lines offset by a quarter of the drawn extent along the face strike and dip directions."""
    t0, t1 = planes.extent[k]
    L = 0.9 * (t1 - t0)
    d = planes.axis[k]
    a = np.cross(d, frame.e_v)
    if np.linalg.norm(a) < 0.2:
        a = np.cross(d, frame.e_u)
    a /= np.linalg.norm(a)
    b = np.cross(d, a)
    off = 0.25 * (t1 - t0)
    lines = [planes.origin]
    for da, db in ((1, 0), (-1, 0), (0, 1), (0, -1))[: max(0, n_lines - 1)]:
        lines.append(planes.origin + off * (da * a + db * b))
    gaps = [scanline_gaps(planes, k, o, L) for o in lines]
    allg = np.concatenate(gaps) if gaps else np.zeros(0)
    return {
        "scanlines": [
            {"origin": o.tolist(), "direction": d.tolist(), "length_m": float(L), "intersections": len(g) + 1}
            for o, g in zip(lines, gaps)
        ],
        "planes_per_scanline_min": int(min(len(g) + 1 for g in gaps)),
        "mean_spacing_m": float(allg.mean()) if len(allg) else float("nan"),
        "median_spacing_m": float(np.median(allg)) if len(allg) else float("nan"),
    }


def visible_spacing(
    site: Site, k: int, points_per_facet: NDArray[np.integer[Any]], min_points: int = 100
) -> dict[str, Any]:
    """Normal-set spacing of set ``k``'s planes that a survey shows: the truth a spacing measured on the outcrop
    can be scored against.

    ``ground_truth["dfn"]["sets"][k]["spacing"]`` counts every plane of the modelled volume, most of them
    behind the face or never exposed on it.  Here a plane counts when the analysed cloud holds at least
    ``min_points`` points on its joint facets (``points_per_facet``: (F,) points per facet id).  Each such plane,
    with its own normal, crosses a scanline along the set's mean normal through the point-weighted centroid of
    those facets (the exposure, where a scanline survey would lie); the spacing is the mean gap between the
    sorted positions (ISRM).

    ``volume_mean_ci95_m`` is the 95 % Student-t interval of the set's mean spacing that the visible gaps allow
    (its lower end clipped at 0; NaN with fewer than 3 planes): the sampling error of the window itself, against
    the volume figure.

    Returns a mapping with ``mean_spacing_m``, ``median_spacing_m``, ``planes`` (count), ``plane_ids``,
    ``positions_m``, ``gaps_m``, ``min_points``, ``origin``, ``direction``, ``volume_mean_spacing_m`` and
    ``volume_mean_ci95_m``.
    """
    from scipy.stats import t as student_t

    dfn = site.ground_truth["dfn"]
    cnt = np.asarray(points_per_facet)
    if cnt.ndim != 1 or len(cnt) < len(site.facets):
        raise SiteError(
            f"visible_spacing: points_per_facet has shape {cnt.shape}; need one count per facet ({len(site.facets)})"
        )
    facets = [f for f in site.facets if f.kind == "joint" and f.set_id == k]
    per_plane: dict[int, int] = {}
    for f in facets:
        per_plane[f.plane_id] = per_plane.get(f.plane_id, 0) + int(cnt[f.id])
    vis = sorted(p for p, n in per_plane.items() if n >= min_points)
    a = np.asarray(dfn["sets"][k]["spacing"]["scanlines"][0]["direction"], np.float64)
    w = np.array([cnt[f.id] for f in facets if f.plane_id in vis], np.float64)
    pts = np.array([f.point for f in facets if f.plane_id in vis], np.float64).reshape(-1, 3)
    o = (pts * w[:, None]).sum(axis=0) / w.sum() if w.sum() > 0 else np.zeros(3)
    planes = dfn["planes"]
    pos = []
    for p in vis:
        n = np.asarray(planes[p]["normal"], np.float64)
        den = float(n @ a)
        if abs(den) > 0.2:  # as scanline_gaps: a plane nearly parallel to the line crosses it far away
            pos.append((float(planes[p]["offset"]) - float(n @ o)) / den)
    t = np.sort(np.array(pos, np.float64))
    g = np.diff(t)
    ci = [float("nan"), float("nan")]
    if len(g) >= 2:
        half = float(student_t.ppf(0.975, len(g) - 1)) * float(np.std(g, ddof=1)) / math.sqrt(len(g))
        ci = [max(0.0, float(g.mean()) - half), float(g.mean()) + half]  # a spacing is positive
    return {
        "mean_spacing_m": float(g.mean()) if len(g) else float("nan"),
        "median_spacing_m": float(np.median(g)) if len(g) else float("nan"),
        "planes": len(t),
        "plane_ids": vis,
        "positions_m": t.tolist(),
        "gaps_m": g.tolist(),
        "min_points": int(min_points),
        "origin": o.tolist(),
        "direction": a.tolist(),
        "volume_mean_spacing_m": float(dfn["sets"][k]["spacing"]["mean_spacing_m"]),
        "volume_mean_ci95_m": ci,
    }


def persistence_probability(spec: DfnSpec, k: int) -> float:
    """Probability that a cell face on a set-``k`` plane is present.

    A trace of set k crosses the planes of set j at a frequency ``sin(angle(k, j)) / spacing_j`` per metre,
    and ends at each crossing with probability ``1 - p``: the mean trace length is ``1 / (lambda (1 - p))``,
    so ``p = 1 - 1 / (lambda persistence_m)`` (clipped to [0, 0.98]).  Approximate: the realised trace
    lengths are measured and recorded.
    """
    sk = spec.joint_sets[k]
    nk = dip_dipdir_to_normal(sk.dip_deg, sk.dip_direction_deg)
    lam = 0.0
    for j, sj in enumerate(spec.joint_sets):
        if j == k:
            continue
        nj = dip_dipdir_to_normal(sj.dip_deg, sj.dip_direction_deg)
        lam += float(np.linalg.norm(np.cross(nk, nj))) / sj.spacing_m
    if lam <= 0:
        return 0.98
    return float(np.clip(1.0 - 1.0 / (lam * sk.persistence_m), 0.0, 0.98))


def _hash_uniform(*parts: int | bytes) -> float:
    """A uniform number in [0, 1) from integers / bytes (deterministic across runs and platforms)."""
    h = 0
    for p in parts:
        b = p if isinstance(p, bytes) else int(p).to_bytes(8, "little", signed=True)
        h = zlib.crc32(b, h)
    h = (h * 2654435761) & 0xFFFFFFFF
    return h / 2.0**32


# --------------------------------------------------------------------------- envelope


class _Envelope:
    """Erosion envelope ``w = e(u, v)`` in the face frame: relief + an overhanging upper part."""

    def __init__(self, spec: DfnSpec, v1: float) -> None:
        rng = np.random.default_rng([int(spec.seed), 41])
        self.k = rng.uniform(0.3, 0.8, (3, 2))
        self.ph = rng.uniform(0, 2 * np.pi, (3, 2))
        self.amp = spec.envelope_relief_m * np.array([0.6, 0.3, 0.1])
        self.oh_u = rng.uniform(-0.25, 0.25) * spec.width_m
        self.oh_half = 0.25 * spec.width_m
        self.oh_v = rng.uniform(0.45, 0.6) * v1
        self.oh = spec.overhang_m

    def __call__(self, u: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
        w = np.zeros(np.broadcast(u, v).shape)
        for i in range(3):
            w += (
                self.amp[i]
                * np.sin(self.k[i, 0] * (i + 1) * u + self.ph[i, 0])
                * np.sin(self.k[i, 1] * (i + 1) * v + self.ph[i, 1])
            )
        su = np.clip(1.0 - np.abs(u - self.oh_u) / self.oh_half, 0.0, 1.0)
        sv = np.clip((v - self.oh_v) / 0.8, 0.0, 1.0)
        return w + self.oh * (su * su * (3 - 2 * su)) * (sv * sv * (3 - 2 * sv))


# --------------------------------------------------------------------------- generation


def _band_pieces(arr: Arrangement, abc: NDArray[np.float64], radius: float) -> Arrangement:
    """Split every piece into an inner part and bands along its edges (at 0.3, 0.6, 1 and 1.5 x
    ``radius`` [m] from the edge, measured in the piece's plane), so that rounding has vertices to move."""
    pieces: list[list[tuple[float, float]]] = []
    plane: list[int] = []
    for poly, k in zip(arr.pieces, arr.piece_plane):
        a, b = float(abc[k, 0]), float(abc[k, 1])
        n = len(poly)
        rings = [poly]
        for frac in (0.3, 0.6, 1.0, 1.5):
            hs = []
            for i in range(n):
                (x0, y0), (x1, y1) = poly[i], poly[(i + 1) % n]
                ex, ey = x1 - x0, y1 - y0
                L = math.hypot(ex, ey)
                if L < 1e-12:
                    continue
                nx, ny = -ey / L, ex / L  # inward normal of a CCW ring
                d = frac * radius / math.sqrt(1.0 + (a * nx + b * ny) ** 2)  # in-plane distance -> (u, v)
                hs.append((nx, ny, -(nx * x0 + ny * y0) - d))
            inner = rings[-1]
            for h in hs:
                inner = clip(inner, h)
                if len(inner) < 3:
                    break
            band = subtract_convex([rings[-1]], hs) if len(inner) >= 3 else [rings[-1]]
            for q in band:
                if len(q) >= 3 and poly_area(q) > 1e-12:
                    pieces.append(q)
                    plane.append(k)
            if len(inner) < 3 or poly_area(inner) <= 1e-12:
                rings = []
                break
            rings.append(inner)
        if rings:
            pieces.append(rings[-1])
            plane.append(k)
    return Arrangement(pieces, plane)


def _round_convex_edges(
    V: NDArray[np.float64],
    faces: NDArray[np.int32],
    face_plane: NDArray[np.int32],
    normals: NDArray[np.float64],
    r: float,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Fillet every convex crease with a circular arc of radius ``r`` [m] (a 2-D section across the edge).

    A vertex at in-plane distance ``s`` from a crease whose normals differ by ``phi`` moves into the rock
    along its plane's normal by ``r - sqrt(r^2 - (t - s)^2)`` when ``s < t = r tan(phi / 2)``; a vertex on
    the crease moves along the bisector by ``r (1 / cos(phi / 2) - 1)``.  Returns the new vertices and the
    triangles that moved (weathered, no longer on their plane).
    """
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    f = np.tile(np.arange(len(faces)), 3)
    key = np.minimum(e[:, 0], e[:, 1]).astype(np.int64) * len(V) + np.maximum(e[:, 0], e[:, 1])
    order = np.argsort(key, kind="stable")
    ks, fs, es = key[order], f[order], e[order]
    pair = np.flatnonzero(ks[1:] == ks[:-1])
    fa, fb = fs[pair], fs[pair + 1]
    diff = face_plane[fa] != face_plane[fb]
    fa, fb, ed = fa[diff], fb[diff], es[pair[diff]]
    na, nb = normals[face_plane[fa]], normals[face_plane[fb]]
    cb = V[faces[fb]].mean(axis=1)
    convex = np.einsum("ij,ij->i", na, cb - V[ed[:, 0]]) < -1e-9
    cosphi = np.clip(np.einsum("ij,ij->i", na, nb), -1, 1)
    phi = np.arccos(cosphi)
    keep = convex & (phi > math.radians(5.0))
    if not keep.any():
        return V, np.zeros(len(faces), bool)
    p0, p1, na, nb, phi = V[ed[keep, 0]], V[ed[keep, 1]], na[keep], nb[keep], phi[keep]
    pla, plb = face_plane[fa[keep]], face_plane[fb[keep]]
    # dense samples along the crease segments
    seg_len = np.linalg.norm(p1 - p0, axis=1)
    nsamp = np.maximum(2, np.ceil(seg_len / (0.25 * r)).astype(int))
    sid = np.repeat(np.arange(len(p0)), nsamp)
    tt = np.concatenate([np.linspace(0, 1, n) for n in nsamp])
    S = p0[sid] + tt[:, None] * (p1 - p0)[sid]
    tree = cKDTree(S)
    dvert = np.zeros((len(V), 3))
    moved = np.zeros(len(V), bool)
    vplane = np.full(len(V), -1, np.int64)
    vplane[faces.ravel()] = np.repeat(face_plane, 3)
    # the fillet of a sharp edge would reach beyond the bands (1.5 r): its radius shrinks to fit them
    r_e = r * np.minimum(1.0, 1.4 / np.maximum(np.tan(0.5 * phi), 1e-9))
    t_max = r_e * np.tan(0.5 * phi)
    cand = tree.query_ball_point(V, float(t_max.max()) + 1e-9)
    for vi, idx in enumerate(cand):
        if not idx:
            continue
        best = 0.0
        for j in {int(sid[i]) for i in idx}:
            a, b = p0[j], p1[j]
            ab = b - a
            tpar = float(np.clip((V[vi] - a) @ ab / max(float(ab @ ab), 1e-30), 0.0, 1.0))
            s = float(np.linalg.norm(V[vi] - (a + tpar * ab)))
            t = float(t_max[j])
            if s >= t or (s >= 1e-9 and vplane[vi] not in (pla[j], plb[j])):
                continue  # beyond the fillet, or on a third face near the crease's end
            if s < 1e-9:  # on the crease: along the bisector
                bis = -(na[j] + nb[j])
                depth = float(r_e[j]) * (1.0 / math.cos(0.5 * float(phi[j])) - 1.0)
                vec = depth * bis / max(float(np.linalg.norm(bis)), 1e-12)
            else:
                n = normals[vplane[vi]]
                rj = float(r_e[j])
                vec = -(rj - math.sqrt(max(rj * rj - (t - s) ** 2, 0.0))) * n
            if float(np.linalg.norm(vec)) > best:
                best = float(np.linalg.norm(vec))
                dvert[vi] = vec
                moved[vi] = best > 0
    moved_faces = np.asarray(moved[faces].any(axis=1), dtype=bool)
    return V + dvert, moved_faces


def _split_steps(
    uv: NDArray[np.float64],
    faces: NDArray[np.int32],
    face_plane: NDArray[np.int32],
    abc: NDArray[np.float64],
    step_plane: int,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int32], NDArray[np.int32]]:
    """Make every triangle lie exactly on its plane: where the height field jumps (a cell too thin for the
    sample grid left a step), a vertex is split per height and the crack is closed by wall triangles
    (plane ``step_plane``).  Returns (uv, w, faces, face_plane)."""
    F = len(faces)
    cu, cv = uv[faces, 0], uv[faces, 1]
    a, b, c = abc[face_plane, 0:1], abc[face_plane, 1:2], abc[face_plane, 2:3]
    wc = a * cu + b * cv + c  # (F, 3) height of each corner on its face's plane
    key = np.column_stack([faces.ravel().astype(np.float64), np.round(wc.ravel() / 1e-7)])
    uk, new = np.unique(key, axis=0, return_inverse=True)
    new = new.ravel()
    nuv = uv[uk[:, 0].astype(np.int64)]
    nw = np.zeros(len(uk))
    nw[new] = wc.ravel()
    nfaces = new.reshape(F, 3).astype(np.int32)
    # edges: original (sorted) vertex pair -> the (new a, new b) copies on each side
    e_old = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e_new = np.concatenate([nfaces[:, [0, 1]], nfaces[:, [1, 2]], nfaces[:, [2, 0]]])
    swap = e_old[:, 0] > e_old[:, 1]
    e_old = np.where(swap[:, None], e_old[:, ::-1], e_old)
    e_new = np.where(swap[:, None], e_new[:, ::-1], e_new)
    order = np.lexsort((e_old[:, 1], e_old[:, 0]))
    eo, en = e_old[order], e_new[order]
    same = (eo[1:] == eo[:-1]).all(axis=1)
    walls = []
    for i in np.flatnonzero(same):
        (a1, b1), (a2, b2) = en[i], en[i + 1]
        if a1 == a2 and b1 == b2:
            continue
        for t in ((a1, b1, b2), (a1, b2, a2)):
            if len(set(t)) == 3:
                walls.append(t)
    if walls:
        nfaces = np.vstack([nfaces, np.array(walls, np.int32)])
        face_plane = np.concatenate([face_plane, np.full(len(walls), step_plane, np.int32)])
    return nuv, nw, nfaces, face_plane.astype(np.int32)


def _bounding_planes(
    planes: JointPlanes,
    fr: FaceFrame,
    cell_bits: NDArray[np.bool_],
    cell_of: NDArray[np.int64],
    pts: NDArray[np.float64],
    cen: NDArray[np.float64],
    h: float,
    box: NDArray[np.float64],
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]]:
    """The planes that bound each convex cell (exact: facets of its half-space intersection).

    Candidates are the planes nearer to the cell's sample centroid than its sampled radius + 2 grid steps;
    the box of the modelled volume closes the cells cut by it.  Returns (cell, plane) pairs and, per cell,
    whether the box's outer face (w max) bounds it (a cell reaching beyond the modelled volume).
    """
    nC = len(cell_bits)
    d2 = np.linalg.norm(pts - cen[cell_of], axis=1)
    rad = np.zeros(nC)
    np.maximum.at(rad, cell_of, d2)
    rad += 2.0 * h
    cen_x = fr.to_slope(cen)
    sd = cen_x @ planes.normal.T - planes.offset  # (nC, P)
    R = fr.rotation
    rows = []  # the box in face coordinates as slope-frame half-spaces a.x + b <= 0
    for i in range(3):
        e = R[:, i]
        rows.append(np.r_[-e, box[0, i] + float(e @ fr.origin)])  # e.x >= lo  ->  -e.x + lo + e.o <= 0
        rows.append(np.r_[e, -box[1, i] - float(e @ fr.origin)])  # e.x <= hi
    box_h = np.array(rows)
    out_c: list[int] = []
    out_p: list[int] = []
    beyond = np.zeros(nC, bool)
    for c in range(nC):
        cand = np.flatnonzero(np.abs(sd[c]) < rad[c])
        sgn = np.where(cell_bits[c, cand], -1.0, 1.0)  # bit True: n.x > d  ->  -n.x + d <= 0
        H = np.vstack([np.column_stack([sgn[:, None] * planes.normal[cand], -sgn * planes.offset[cand]]), box_h])
        try:
            hs = HalfspaceIntersection(H, cen_x[c])
        except (QhullError, ValueError):
            continue  # degenerate (sliver) cell: it bounds nothing the mesh would show
        V = hs.intersections
        act_all = (np.abs(V @ H[:, :3].T + H[:, 3]) < 1e-7).sum(axis=0) >= 3
        act = act_all[: len(cand)]
        beyond[c] = bool(act_all[-1])  # the last box row: e_w . x <= w max
        for p in cand[act].tolist():
            out_c.append(c)
            out_p.append(p)
    return np.array(out_c, np.int64), np.array(out_p, np.int64), beyond


def generate_dfn_site(spec: DfnSpec | None = None, max_gap_fraction: float = 0.01) -> Site:
    """Build the DFN site described by ``spec`` (deterministic: same spec -> identical arrays).

    If more than ``max_gap_fraction`` of the surface shows the back of the modelled volume (blocks that
    fell, resting on cells that reach beyond the sampled slab), the volume is modelled twice as deep and
    built again (twice at most; ``ground_truth["dfn"]["model_depth_used_m"]`` says which depth was used);
    raises SiteError if it still does.
    """
    spec = spec if spec is not None else default_dfn_spec(0)
    _validate(spec)
    depth = spec.model_depth_m
    for _ in range(3):
        site = _generate(replace(spec, model_depth_m=depth))
        d = site.ground_truth["dfn"]
        if d["gap_area_fraction"] <= max_gap_fraction:
            d["spec"]["model_depth_m"] = spec.model_depth_m
            d["model_depth_used_m"] = depth
            return site
        depth *= 2.0
    raise SiteError(
        f"generate_dfn_site: seed {spec.seed}: {d['gap_area_fraction']:.1%} of the surface shows the back of the "
        f"modelled volume even at model_depth_m={depth / 2:g}; raise DfnSpec.model_depth_m or erosion_m, or "
        "choose another seed"
    )


def _generate(spec: DfnSpec) -> Site:
    sets = spec.joint_sets
    if spec.face_set is not None:
        fs = sets[spec.face_set]
        n0 = dip_dipdir_to_normal(fs.dip_deg, fs.dip_direction_deg)
        face_dip, face_dd = fs.dip_deg, fs.dip_direction_deg
    else:
        n0 = dip_dipdir_to_normal(spec.face_dip_deg, spec.face_dip_direction_deg)
        face_dip, face_dd = spec.face_dip_deg, spec.face_dip_direction_deg
    if face_dip < 45.0:
        raise SiteError(f"DfnSpec: the face dips {face_dip:.1f}°; a cliff needs >= 45°")
    fr = FaceFrame.from_outward_normal(n0)
    sin_f = math.sin(math.radians(face_dip))
    u0, u1 = -spec.width_m / 2, spec.width_m / 2
    v0, v1 = 0.0, spec.height_m / sin_f
    env = _Envelope(spec, v1)
    h = spec.sample_step_m
    out_margin = spec.erosion_m + max(s.spacing_m for s in sets) + 2 * h
    e_min = float(env(np.linspace(u0, u1, 50)[:, None], np.linspace(v0, v1, 50)[None, :]).min())
    e_max = float(env(np.linspace(u0, u1, 50)[:, None], np.linspace(v0, v1, 50)[None, :]).max())
    box = np.array([[u0, v0, e_min - spec.model_depth_m - 0.5], [u1, v1, e_max + out_margin + 0.5]])
    planes = generate_planes(spec, fr, box)
    P = len(planes.offset)

    # ---- cells on a 3-D sample grid (face coords), identified by their side of every plane
    us = np.arange(u0 + h / 2, u1, h)
    vs = np.arange(v0 + h / 2, v1, h)
    # one slab for every column (not one that follows the envelope: a cell cut off by a lower slab top
    # next to a bulge would be taken for an outside cell and drop the rock above it)
    ws = np.arange(e_min - spec.model_depth_m, e_max + out_margin, h)
    UU, VV = np.meshgrid(us, vs, indexing="ij")
    keys_l, sum_l = [], []
    for dw in ws:
        uvw = np.column_stack([UU.ravel(), VV.ravel(), np.full(UU.size, dw)])
        X = fr.to_slope(uvw)
        sd = X @ planes.normal.T - planes.offset  # (n, P) signed distance [m]
        keys_l.append(np.packbits(sd > 0, axis=1))
        sum_l.append(uvw)
    packed = np.concatenate(keys_l)
    pts = np.concatenate(sum_l)
    void = np.ascontiguousarray(packed).view(np.dtype((np.void, packed.shape[1]))).ravel()
    _, first, cell_of = np.unique(void, return_index=True, return_inverse=True)
    cell_of = cell_of.ravel()
    nC = len(first)
    cell_bits = np.unpackbits(packed[first], axis=1)[:, :P].astype(bool)  # (nC, P): True = outer side
    cnt = np.bincount(cell_of, minlength=nC).astype(np.float64)
    cen = np.stack([np.bincount(cell_of, pts[:, i], nC) for i in range(3)], axis=1) / cnt[:, None]
    near_c, near_p, beyond = _bounding_planes(planes, fr, cell_bits, cell_of, pts, cen, h, box)
    key_index = {bytes(packed[first[c]]): c for c in range(nC)}

    # ---- neighbours across near planes, persistence merges
    p_present = np.array([persistence_probability(spec, k) for k in range(len(sets))])
    if spec.face_set is not None:  # the cliff formed along this set: its joints are (almost) fully persistent
        p_present[spec.face_set] = 0.98
    neigh = np.full(len(near_c), -1, np.int64)
    ds = DisjointSet(range(nC))
    vol = {c: float(cnt[c]) * h**3 for c in range(nC)}  # block volume per root [m^3], from the samples
    n_faces = np.zeros(len(sets), np.int64)
    n_absent = np.zeros(len(sets), np.int64)
    for idx, (c, p) in enumerate(zip(near_c.tolist(), near_p.tolist())):
        bits = cell_bits[c].copy()
        bits[p] = ~bits[p]
        nb = key_index.get(bytes(np.packbits(bits)))
        if nb is None:
            continue
        neigh[idx] = nb
        if c < nb:
            bits[p] = False  # the face: the two cells' common sides of every other plane
            k = int(planes.set_id[p])
            n_faces[k] += 1
            if _hash_uniform(int(spec.seed), p, bytes(np.packbits(bits))) >= p_present[k]:
                ra, rb = ds[c], ds[nb]
                if ra == rb:
                    n_absent[k] += 1
                elif vol[ra] + vol[rb] <= spec.max_block_m3:  # a larger block would hold the face
                    n_absent[k] += 1
                    ds.merge(ra, rb)
                    vol[ds[ra]] = vol[ra] + vol[rb]
    group = np.array([ds[c] for c in range(nC)], np.int64)
    _, group = np.unique(group, return_inverse=True)
    nG = int(group.max()) + 1
    gcnt = np.bincount(group, cnt, nG)
    gcen = np.stack([np.bincount(group, cnt * cen[:, i], nG) for i in range(3)], axis=1) / gcnt[:, None]
    g_noise = np.array([_hash_uniform(int(spec.seed), 53, g) for g in range(nG)]) * 2.0 - 1.0
    # erosion depth per block: its centroid must lie below the envelope by a random margin
    g_kept = gcen[:, 2] + spec.erosion_m * g_noise < env(gcen[:, 0], gcen[:, 1])
    # a cell reaching the top of the sampled slab extends beyond what was sampled (its centroid and upper
    # planes are unknown): its block is removed
    top = np.zeros(nC, bool)
    top[cell_of[(len(ws) - 1) * UU.size :]] = True
    top |= beyond
    # no cavity behind a kept block (a height field over the face cannot hold one): the removed block
    # behind a kept cell's floor is kept as well (the cavity is filled with rock), iterated to closure.
    # Blocks reaching the top of the sampled slab (extent unknown) stay removed, and a block resting on
    # one of them is removed too (it falls); each block changes at most twice, so this ends.
    locked = np.zeros(nG, bool)
    locked[np.unique(group[top])] = True
    g_kept &= ~locked
    kept = g_kept[group]
    is_floor = cell_bits[near_c, near_p]
    fl_c, fl_nb = near_c[is_floor & (neigh >= 0)], neigh[is_floor & (neigh >= 0)]
    n_fallen = n_filled = 0
    for _ in range(4 * nG + 1):
        bad = kept[fl_c] & ~kept[fl_nb]
        if not bad.any():
            break
        on_locked = bad & locked[group[fl_nb]]
        fall = np.unique(group[fl_c[on_locked]])
        fill = np.setdiff1d(np.unique(group[fl_nb[bad & ~on_locked]]), fall)
        n_filled += len(fill)
        n_fallen += len(fall)
        locked[fall] = True
        g_kept[fall] = False
        g_kept[fill] = True
        kept = g_kept[group]

    # ---- exposed cells -> blocks (upper planes, floors)
    upper_open = np.zeros(nC, bool)
    is_upper = ~cell_bits[near_c, near_p]
    open_nb = is_upper & ((neigh < 0) | ~kept[np.maximum(neigh, 0)])
    np.logical_or.at(upper_open, near_c[open_nb], True)
    # cells just behind an exposed one can show through where several planes meet in cells too small for
    # the sample grid (their status unknown): they compete too (a block that is covered costs only time)
    exp1 = kept & upper_open
    behind = np.zeros(nC, bool)
    nb_exp = is_upper & (neigh >= 0) & exp1[np.maximum(neigh, 0)]
    np.logical_or.at(behind, near_c[nb_exp], True)
    exposed = np.flatnonzero(exp1 | (kept & behind))
    order = np.argsort(near_c, kind="stable")
    bnd = np.searchsorted(near_c[order], np.arange(nC + 1))
    blocks, floors = [], []
    for c in exposed.tolist():
        rows = order[bnd[c] : bnd[c + 1]]
        up = near_p[rows][is_upper[rows]].tolist()
        lo = near_p[rows][~is_upper[rows]].tolist()
        if up:
            blocks.append(up)
            floors.append(lo)

    # ---- plane table: joints, then the talus / back TIN
    abc = [fr.height_coeffs(planes.normal[i], planes.offset[i]) for i in range(P)]
    pl_normal = [planes.normal[i] for i in range(P)]
    pl_set = planes.set_id.tolist()
    pl_kind = ["joint"] * P
    trng = np.random.default_rng([int(spec.seed), 43])
    sp = 0.4
    tu = np.linspace(u0, u1, max(2, int(round((u1 - u0) / sp))) + 1)
    tv = np.linspace(v0, v1, max(2, int(round((v1 - v0) / sp))) + 1)
    TU, TV = np.meshgrid(tu, tv, indexing="ij")
    inner = (u0 < TU) & (u1 > TU) & (v0 < TV) & (v1 > TV)
    TU = TU + inner * trng.uniform(-0.3, 0.3, TU.shape) * sp
    TV = TV + inner * trng.uniform(-0.3, 0.3, TV.shape) * sp
    tpts = np.column_stack([TU.ravel(), TV.ravel()])
    hu = spec.talus_height_m * (0.6 + 0.4 * np.sin(trng.uniform(0.4, 0.9) * tpts[:, 0] + trng.uniform(0, 6.3)))
    vt = max(spec.talus_extent_m, 1e-3) / sin_f
    back = env(tpts[:, 0], tpts[:, 1]) - spec.model_depth_m
    thin = np.clip(1.0 - tpts[:, 1] / vt, 0, 1) ** 1.5  # the apron thins out up the face
    talus = back + (hu + spec.model_depth_m) * thin + trng.normal(0.0, 0.03, len(tpts)) * (thin > 0)
    tw = np.maximum(back, talus)
    tri = Delaunay(tpts).simplices.astype(np.int64)
    tin_plane = np.zeros(len(tri), np.int64)
    for t, (a, b, c) in enumerate(tri):
        P3 = fr.to_slope(np.array([[*tpts[a], tw[a]], [*tpts[b], tw[b]], [*tpts[c], tw[c]]]))
        n = np.cross(P3[1] - P3[0], P3[2] - P3[0])
        n = n / np.linalg.norm(n)
        if n @ fr.e_w < 0:
            n = -n
        tin_plane[t] = len(abc)
        abc.append(fr.height_coeffs(n, float(n @ P3[0])))
        pl_normal.append(n)
        pl_set.append(-1)
        pl_kind.append("talus" if max(talus[a] - back[a], talus[b] - back[b], talus[c] - back[c]) > 0 else "residue")
    abc_a = np.array(abc, np.float64)
    arr = build_arrangement(abc_a, tpts, tri, tin_plane, blocks, (u0, v0, u1, v1), block_floors=floors)
    if spec.weathering_radius_m > 0:
        arr = _band_pieces(arr, abc_a, spec.weathering_radius_m)
    hm = conforming_mesh(arr, abc_a)
    STEP = len(abc)  # pseudo-plane of the step walls
    mesh_uv, mesh_w, faces, face_plane = _split_steps(hm.uv, hm.faces, hm.face_plane, abc_a, STEP)
    pl_normal.append(fr.e_w)
    pl_set.append(-1)
    pl_kind.append("step")
    comp = face_components(faces, face_plane)
    vertices = fr.to_slope(np.column_stack([mesh_uv, mesh_w]))
    face_facet = comp.astype(np.int32)
    rounded = np.zeros(len(faces), bool)
    if spec.weathering_radius_m > 0:
        vertices, rounded = _round_convex_edges(
            vertices, faces, face_plane, np.asarray(pl_normal), spec.weathering_radius_m
        )
    n_fac = int(face_facet.max()) + 1

    # ---- facets
    trv = vertices[faces]
    cr = np.cross(trv[:, 1] - trv[:, 0], trv[:, 2] - trv[:, 0])
    tri_area = 0.5 * np.linalg.norm(cr, axis=1)
    tri_cent = trv.mean(axis=1)
    area = np.bincount(face_facet, tri_area, n_fac)
    sums = [np.bincount(face_facet, tri_area * tri_cent[:, k], n_fac) for k in range(3)]
    cent: NDArray[np.float64] = np.stack(sums, axis=1).astype(np.float64)
    cent /= np.maximum(area, 1e-300)[:, None]
    plane_of = np.zeros(n_fac, np.int64)
    plane_of[face_facet] = face_plane
    nsum = np.stack([np.bincount(face_facet, cr[:, k], n_fac) for k in range(3)], axis=1)
    forder = np.argsort(face_facet, kind="stable")
    fb = np.flatnonzero(np.concatenate([[True], face_facet[forder][1:] != face_facet[forder][:-1], [True]]))
    facets: list[Facet] = []
    for fid in range(n_fac):
        pi = int(plane_of[fid])
        if pi == STEP:  # a step wall: not planar in general, its mean normal
            n = nsum[fid] / max(float(np.linalg.norm(nsum[fid])), 1e-300)
            loop = []
        else:
            n = np.asarray(pl_normal[pi], np.float64)
            loop = boundary_loop(faces[forder[fb[fid] : fb[fid + 1]]], mesh_uv)
        dip, dd = normal_to_dip_dipdir(n)
        facets.append(
            Facet(
                id=fid,
                set_id=int(pl_set[pi]),
                normal=n.copy(),
                point=cent[fid],
                dip_deg=float(dip),
                dip_direction_deg=float(dd),
                overhang=bool(n[2] < 0),
                area_m2=float(area[fid]),
                polygon=vertices[loop] if loop else np.zeros((0, 3)),
                plane_id=pi if pi < P else -1,
                kind=pl_kind[pi],
            )
        )

    # ---- texture, cloud
    texel = spec.texel_m
    TW = int(math.ceil((u1 - u0) / texel))
    TH = int(math.ceil((v1 - v0) / texel))
    labels = np.full((TH, TW), -1, np.int32)
    px = (mesh_uv[:, 0] - u0) / texel - 0.5
    py = (v1 - mesh_uv[:, 1]) / texel - 0.5
    _raster_labels(labels, np.stack([px, py], axis=1), np.asarray(faces, np.int64), np.asarray(face_facet, np.int32))
    labels = _fill_unlabelled(labels)
    facet_set = np.array([f.set_id for f in facets], np.int32)
    fnormals = np.array([f.normal for f in facets])
    texture = make_rock_texture(
        labels,
        facet_set,
        texel,
        np.random.default_rng([int(spec.seed), 44]),
        fnormals,
        facet_area_m2=np.array([f.area_m2 for f in facets]),
    )
    s_v = (mesh_uv[:, 0] - u0) / (TW * texel)
    t_v = 1.0 - (v1 - mesh_uv[:, 1]) / (TH * texel)
    uv = np.stack([s_v, t_v], axis=1).astype(np.float32)[faces]
    if spec.make_cloud:
        cxyz, cfac = _sample_cloud(vertices, faces, face_facet, facets, spec.point_spacing_m, int(spec.seed))
        crng = np.random.default_rng([int(spec.seed), 45])
        cn = fnormals[cfac]
        cf = fr.to_face(cxyz)
        crgb = _texture_lookup(texture, (cf[:, 0] - u0) / (TW * texel), 1.0 - (v1 - cf[:, 1]) / (TH * texel))
        disp = crng.normal(0.0, spec.noise_m, len(cxyz))
        sop = facet_set[cfac]
        for k, s in enumerate(sets):
            sel = sop == k
            if sel.any() and s.jrc_amplitude_m > 0:
                lam = s.jrc_wavelength_m
                field_k = _smooth_field(cxyz[sel], np.random.default_rng([int(spec.seed), 46, k]), (lam, 0.4 * lam))
                disp[sel] += s.jrc_amplitude_m * field_k
        if rounded.any():  # samples on the weathered edges: onto the rounded surface
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32)))  # type: ignore[call-overload]  # open3d's stubs have no ndarray overload
            cxyz = scene.compute_closest_points(o3d.core.Tensor(cxyz.astype(np.float32)))["points"].numpy()  # type: ignore[call-overload]  # open3d's stubs have no ndarray overload
            cxyz = cxyz.astype(np.float64)
        cloud_xyz = (cxyz + disp[:, None] * cn).astype(np.float32).astype(np.float64)
        cloud_rgb, cloud_facet, cloud_normal = crgb, cfac.astype(np.int32), cn.astype(np.float32)
    else:
        cloud_xyz, cloud_rgb = np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
        cloud_facet, cloud_normal = np.zeros(0, np.int32), np.zeros((0, 3), np.float32)

    # ---- camera, TIR, a SiteSpec view for the shared ground-truth writer
    tv0, tv1 = 0.4 / sin_f, min(4.4, 0.6 * spec.height_m) / sin_f
    tir_half = 0.45 * spec.width_m
    tir_uv = np.array([[-tir_half, tv0, 0.0], [tir_half, tv0, 0.0], [tir_half, tv1, 0.0], [-tir_half, tv1, 0.0]])
    tir_corners = fr.to_slope(tir_uv)
    K = np.array(
        [
            [spec.camera_focal_px, 0.0, (spec.camera_width - 1) / 2.0],
            [0.0, spec.camera_focal_px, (spec.camera_height - 1) / 2.0],
            [0.0, 0.0, 1.0],
        ]
    )
    T = init_pose(tir_corners.mean(axis=0), fr.e_w, spec.camera_distance_m, spec.camera_height_m)
    site_spec = SiteSpec(
        seed=int(spec.seed),
        width_m=spec.width_m,
        height_m=spec.height_m,
        joint_sets=[
            JointSetSpec(
                s.dip_deg,
                s.dip_direction_deg,
                s.spacing_m,
                s.persistence_m,
                s.jrc_amplitude_m,
                math.degrees(1.0 / math.sqrt(s.fisher_kappa)),
            )
            for s in sets
        ],
        point_spacing_m=spec.point_spacing_m,
        noise_m=spec.noise_m,
        hole_fraction=0.0,
        main_face_dip_deg=float(face_dip),
        main_face_dip_direction_deg=float(face_dd),
        texel_m=texel,
        tolerance_deg=spec.tolerance_deg,
        ambiguity_deg=spec.ambiguity_deg,
        camera_distance_m=spec.camera_distance_m,
        camera_height_m=spec.camera_height_m,
        camera_width=spec.camera_width,
        camera_height=spec.camera_height,
        camera_focal_px=spec.camera_focal_px,
        tir_height_m=(tv1 - tv0) * sin_f,
        wing_m=0.0,
        crest_m=0.0,
        make_cloud=spec.make_cloud,
    )
    site = Site(
        spec=site_spec,
        vertices=vertices,
        faces=faces,
        face_facet=face_facet,
        uv=uv,
        texture=texture,
        cloud_xyz=cloud_xyz,
        cloud_rgb=cloud_rgb,
        cloud_normal=cloud_normal,
        cloud_facet=cloud_facet,
        facets=facets,
        joint_sets=list(site_spec.joint_sets),
        ground_truth={},
        T_slope_camera_init=T,
        tir_corners=tir_corners,
        camera_K=K,
        camera_size=(int(spec.camera_width), int(spec.camera_height)),
        camera_D=np.zeros(5),
        frame=fr,
    )
    gt = site_ground_truth(site, (u0, v0, u1, v1), (u0, v0, u1, v1), (u0, v1, TW, TH))
    gt["generator"] = "dfn"
    gt["dfn"] = _dfn_truth(
        spec, planes, fr, facets, p_present, n_faces, n_absent, nC, nG, len(blocks), float(tri_area[rounded].sum())
    )
    gt["dfn"]["weathered_face_ids"] = np.flatnonzero(rounded).tolist()
    fnr = cr / np.maximum(np.linalg.norm(cr, axis=1, keepdims=True), 1e-30)
    folded = np.einsum("ij,ij->i", fnr, np.array([f.normal for f in facets])[face_facet]) < 0
    gt["dfn"]["weathered_folded_area_fraction"] = float(tri_area[folded].sum() / max(float(tri_area.sum()), 1e-30))
    site.ground_truth = gt
    return site


def _dfn_truth(
    spec: DfnSpec,
    planes: JointPlanes,
    fr: FaceFrame,
    facets: list[Facet],
    p_present: NDArray[np.float64],
    n_faces: NDArray[np.int64],
    n_absent: NDArray[np.int64],
    n_cells: int,
    n_blocks: int,
    n_exposed: int,
    weathered_area: float = 0.0,
) -> dict[str, Any]:
    """What the geometry realises: per set spacing on scanlines, exposed traces and area; planes; counts."""
    total = sum(f.area_m2 for f in facets) or 1.0
    sets_out = []
    for k, s in enumerate(spec.joint_sets):
        fk = [f for f in facets if f.set_id == k]
        traces = []
        for f in fk:
            if len(f.polygon) >= 2:
                d = np.linalg.norm(f.polygon[:, None, :] - f.polygon[None, :, :], axis=2)
                traces.append(float(d.max()))
        sp = realised_spacing(planes, k, fr)
        sets_out.append(
            {
                "id": f"J{k + 1}",
                "index": k,
                "configured": asdict(s),
                "planes": int((planes.set_id == k).sum()),
                "spacing": sp,
                "persistence_probability": float(p_present[k]),
                "cell_faces": int(n_faces[k]),
                "cell_faces_absent": int(n_absent[k]),
                "exposed_facets": len(fk),
                "exposed_planes": len({f.plane_id for f in fk}),
                "exposed_area_m2": float(sum(f.area_m2 for f in fk)),
                "exposed_area_fraction": float(sum(f.area_m2 for f in fk) / total),
                "trace_length_m": {
                    "mean": float(np.mean(traces)) if traces else float("nan"),
                    "median": float(np.median(traces)) if traces else float("nan"),
                    "max": float(np.max(traces)) if traces else float("nan"),
                    "definition": "largest extent of each exposed facet (one plane, one connected region)",
                },
            }
        )
    return {
        "spec": asdict(spec),
        "sets": sets_out,
        "residue_area_fraction": float(sum(f.area_m2 for f in facets if f.set_id < 0) / total),
        "talus_area_fraction": float(sum(f.area_m2 for f in facets if f.kind == "talus") / total),
        "gap_area_fraction": float(sum(f.area_m2 for f in facets if f.kind == "residue") / total),
        "step_area_fraction": float(sum(f.area_m2 for f in facets if f.kind == "step") / total),
        "weathered_area_fraction": float(weathered_area / total),
        "planes": [
            {"id": i, "set_id": int(planes.set_id[i]), "normal": planes.normal[i].tolist(), "offset": float(o)}
            for i, o in enumerate(planes.offset)
        ],
        "counts": {"cells": n_cells, "blocks": n_blocks, "exposed_cells": n_exposed},
        "mechanisms_note": "failure_zones: per facet from its exact normal and the set means (kinematics_gt)",
    }


def point_mechanisms(site: Site) -> NDArray[np.uint8]:
    """Per cloud point, the feasible mechanisms of its facet as bits (planar 1, wedge 2, toppling 4)."""
    fz = site.ground_truth["failure_zones"]
    bits = np.zeros(len(site.facets), np.uint8)
    for mech, bit in MECH_BITS.items():
        for row in fz[mech]:
            bits[int(row["facet_id"])] |= bit
    return bits[site.cloud_facet]
