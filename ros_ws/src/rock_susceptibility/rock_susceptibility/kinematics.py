"""Vectorised kinematic rockfall tests per point of a cliff cloud (paper §2.5, equations 3–11).

Frames and units: slope frame (x east, y north, z up), angles in degrees,
azimuths clockwise from north.  Orientation conventions are those of
:mod:`rock_susceptibility.orientation` (dip β ∈ [0, 90], dip direction α ∈ [0, 360),
trend / plunge of lines, plunge ≥ 0 downwards).

Overhang convention (written once, used everywhere)
---------------------------------------------------
Every point P has a unit **outward** surface normal ``n`` (pointing out of the
rock, into the air).  ``dz = n_z`` is its vertical component:

- ``dz > 0`` (and ``dz == 0``, an exactly vertical face) — a **normal** slope;
  ``n`` is already the plane's upward normal.
- ``dz < 0`` — an **overhang**: the face looks down.  Before α_p, β_p are
  computed the normal is **flipped to the upward sense**, ``n_up = -n``
  (:func:`~rock_susceptibility.orientation.normal_to_dip_dipdir`).  Hence for an
  overhang α_p points **into** the rock (opposite to the azimuth F the face
  looks towards, α_p = F + 180°) and β_p is the dip of the face plane measured
  on the upward normal (β_p = 180° − the overhang's slope angle measured through
  the rock).  For a normal slope α_p = F.

With this flip the paper's rows read physically (F: azimuth the face looks towards):

- **planar**, set i — normal slope (eqs. 3, 4): ``|α_p − α_i| < t`` and ``β_i < β_p``: the set
  dips out of the face, less steeply than the face, so it daylights.  Overhang (eq. 5):
  ``|α_p − (α_i + 180°)| < t`` ⇔ F ≈ α_i: the set dips out of the face; under an overhang any
  dip daylights.
- **wedge**, pair ij — normal (eqs. 6, 7): ``|α_p − α_ij| < t`` and ``β_ij < β_p``.  Overhang
  (eq. 8): ``|α_p − (α_ij + 180°)| < t`` ⇔ the wedge axis plunges out of the face.
- **toppling**, set i — normal (eqs. 9, 10): ``|α_p − (α_i + 180°)| < t`` and ``90° − β_i < β_p``:
  the set dips into the face, steeply enough.  Overhang (eq. 11): ``|α_p − α_i| < t`` ⇔
  F ≈ α_i + 180°: the set dips into the face.

``|a − b|`` is the smallest difference on the circle
(:func:`~rock_susceptibility.orientation.angle_diff_deg`), so ``α − t < α_p < α + t``
is evaluated with the wrap-around at 0°/360°; all inequalities are strict, as in
the paper.  A horizontal surface has α_p = 0 by convention (the dip direction is
undefined there); for a horizontal *ceiling* the overhang rows therefore depend
on that convention — such points are rare on cliffs and are reported as they
fall.

Options that default to the paper's behaviour (:class:`KinematicParams`):

- ``tolerance_deg`` t (20°), with per-mechanism overrides — the *lateral
  limits* of the classical Markland test;
- ``friction_deg`` φ (``None`` = no friction test, the paper): when set, planar
  sliding also needs β_i > φ and wedge sliding β_ij > φ (normal and overhanging
  slopes: the sliding plane / line must be steeper than φ whatever the face),
  and normal-slope toppling becomes Goodman–Bray's (90° − β_i) + φ < β_p; the
  overhang toppling row is unchanged;
- ``min_sliding_plunge_deg`` (5°), used only without a friction angle: planar sliding needs
  β_i ≥ it and wedge sliding β_ij ≥ it. A horizontal set (dip 0) or a horizontal wedge axis
  (plunge 0) has an arbitrary dip direction / trend and cannot slide; without this floor it was
  flagged wherever that arbitrary azimuth happened to face out of the slope (issue 29 §5).

Normals: the analysis takes any outward normals; :func:`segment_normals` optionally refines
per-point k-NN normals to facet scale (plane-constrained region growing) — see docs/METHOD.md (kinematics).

Wedges use the intersection line of sets i and j
(:func:`~rock_susceptibility.orientation.intersection_trend_plunge`); pairs of
(nearly) parallel sets (angle between the planes < ``min_wedge_angle_deg``,
default 5°, as the synthetic-site ground truth) have no meaningful axis and are
never feasible.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import combinations
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rock_geometry.errors import ConfigError
from rock_susceptibility.orientation import (
    angle_diff_deg,
    dip_dipdir_to_normal,
    intersection_trend_plunge,
    normal_to_dip_dipdir,
    trend_plunge_to_vector,
    wrap360,
)

#: Spacing [m] used when a joint set has none (hand-written lists); documented in docs/susceptibility.md.
DEFAULT_SPACING_M = 1.0
#: Persistence [m] used when a joint set has none.
DEFAULT_PERSISTENCE_M = 3.0

MECHANISMS = ("planar", "wedge", "toppling")


@dataclass(frozen=True)
class JointSet:
    """Mean orientation of one joint set; dip / dip direction [deg], spacing and persistence [m]."""

    id: str
    dip_deg: float
    dip_direction_deg: float
    spacing_m: float = DEFAULT_SPACING_M
    persistence_m: float = DEFAULT_PERSISTENCE_M

    def __post_init__(self) -> None:
        if not (0.0 <= self.dip_deg <= 90.0) or not np.isfinite(self.dip_deg):
            raise ConfigError(f"joint set {self.id}: dip_deg={self.dip_deg} must be in [0, 90]")
        if not np.isfinite(self.dip_direction_deg):
            raise ConfigError(f"joint set {self.id}: dip_direction_deg={self.dip_direction_deg} is not finite")
        if not (self.spacing_m > 0) or not np.isfinite(self.spacing_m):
            raise ConfigError(f"joint set {self.id}: spacing_m={self.spacing_m} must be a positive length [m]")
        if not (self.persistence_m > 0) or not np.isfinite(self.persistence_m):
            raise ConfigError(f"joint set {self.id}: persistence_m={self.persistence_m} must be a positive length [m]")


@dataclass(frozen=True)
class KinematicParams:
    """Parameters of the kinematic tests; the defaults are the paper's (t = 20°, no friction)."""

    tolerance_deg: float = 20.0
    planar_tolerance_deg: float | None = None
    wedge_tolerance_deg: float | None = None
    toppling_tolerance_deg: float | None = None
    friction_deg: float | None = None
    min_wedge_angle_deg: float = 5.0
    min_sliding_plunge_deg: float = 5.0

    def __post_init__(self) -> None:
        for name in ("tolerance_deg", "planar_tolerance_deg", "wedge_tolerance_deg", "toppling_tolerance_deg"):
            v = getattr(self, name)
            if v is not None and not (0.0 < v <= 180.0):
                raise ConfigError(f"kinematics: {name}={v} must be in (0, 180] degrees")
        if self.friction_deg is not None and not (0.0 <= self.friction_deg < 90.0):
            raise ConfigError(f"kinematics: friction_deg={self.friction_deg} must be in [0, 90) degrees or null")
        if not 0.0 <= self.min_sliding_plunge_deg < 90.0:
            raise ConfigError(
                f"kinematics: min_sliding_plunge_deg={self.min_sliding_plunge_deg} must be in [0, 90) degrees"
            )

    def tolerance(self, mechanism: str) -> float:
        """Dip-direction tolerance t [deg] of ``mechanism`` (its override or ``tolerance_deg``)."""
        v = getattr(self, f"{mechanism}_tolerance_deg")
        return float(self.tolerance_deg if v is None else v)


@dataclass(frozen=True)
class SetGeometry:
    """Per-set and per-pair quantities the tests and the index need (all [deg] unless noted)."""

    sets: tuple[JointSet, ...]
    dip: NDArray[np.float64]  # (S,)
    dipdir: NDArray[np.float64]  # (S,)
    pairs: NDArray[np.int64]  # (P, 2) indices into sets, i < j
    pair_trend: NDArray[np.float64]  # (P,) α_ij
    pair_plunge: NDArray[np.float64]  # (P,) β_ij
    pair_angle: NDArray[np.float64]  # (P,) angle between the two planes, [0, 90]
    pair_valid: NDArray[np.bool_]  # (P,) False for (nearly) parallel sets
    dip_vectors: NDArray[np.float64] = field(repr=False)  # (S, 3) unit down-dip lines
    poles: NDArray[np.float64] = field(repr=False)  # (S, 3) unit downward normals
    axis_vectors: NDArray[np.float64] = field(repr=False)  # (P, 3) unit downward wedge axes

    @property
    def pair_ids(self) -> list[str]:
        return [f"{self.sets[i].id}+{self.sets[j].id}" for i, j in self.pairs]


def set_geometry(sets: list[JointSet] | tuple[JointSet, ...], params: KinematicParams | None = None) -> SetGeometry:
    """Precompute the set / pair geometry (intersection lines via the lead's orientation module)."""
    params = params or KinematicParams()
    sets = tuple(sets)
    if not sets:
        raise ConfigError("kinematics: the joint-set list is empty; give at least one set (dip_deg, dip_direction_deg)")
    dip = np.array([s.dip_deg for s in sets], dtype=np.float64)
    dd = wrap360([s.dip_direction_deg for s in sets])
    pairs = np.array(list(combinations(range(len(sets)), 2)), dtype=np.int64).reshape(-1, 2)
    n_up = dip_dipdir_to_normal(dip, dd)
    if len(pairs):
        cosang = np.abs(np.einsum("pk,pk->p", n_up[pairs[:, 0]], n_up[pairs[:, 1]]))
        angle = np.degrees(np.arccos(np.clip(cosang, 0.0, 1.0)))
        valid = angle >= params.min_wedge_angle_deg
        with np.errstate(invalid="ignore", divide="ignore"):
            trend, plunge = intersection_trend_plunge(
                dip[pairs[:, 0]], dd[pairs[:, 0]], dip[pairs[:, 1]], dd[pairs[:, 1]]
            )
        trend = np.where(valid, trend, 0.0)
        plunge = np.where(valid, plunge, 0.0)
    else:
        angle = trend = plunge = np.zeros(0)
        valid = np.zeros(0, dtype=bool)
    return SetGeometry(
        sets=sets,
        dip=dip,
        dipdir=dd,
        pairs=pairs,
        pair_trend=np.asarray(trend, dtype=np.float64),
        pair_plunge=np.asarray(plunge, dtype=np.float64),
        pair_angle=np.asarray(angle, dtype=np.float64),
        pair_valid=np.asarray(valid, dtype=bool),
        dip_vectors=trend_plunge_to_vector(dd, dip).reshape(-1, 3),
        poles=(-n_up).reshape(-1, 3),
        axis_vectors=trend_plunge_to_vector(trend, plunge).reshape(-1, 3),
    )


def slope_orientation(
    normals_out: ArrayLike,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """β_p, α_p [deg] and the overhang flag (dz < 0) of outward surface normals (N, 3) (module convention)."""
    n = np.asarray(normals_out, dtype=np.float64).reshape(-1, 3)
    dip, dd = normal_to_dip_dipdir(n)
    return dip, dd, n[:, 2] < 0


def set_dipdir_diff(slope_dipdir: ArrayLike, geom: SetGeometry) -> NDArray[np.float64]:
    """|α_p − α_i| on the circle, (N, S) [deg] in [0, 180]; |α_p − (α_i + 180°)| is 180° minus it."""
    return angle_diff_deg(np.asarray(slope_dipdir, dtype=np.float64)[:, None], geom.dipdir[None, :])


def pair_trend_diff(slope_dipdir: ArrayLike, geom: SetGeometry) -> NDArray[np.float64]:
    """|α_p − α_ij| on the circle, (N, P) [deg] in [0, 180]."""
    return angle_diff_deg(np.asarray(slope_dipdir, dtype=np.float64)[:, None], geom.pair_trend[None, :])


def _sliding(
    slope_dip: ArrayLike,
    overhang: ArrayLike,
    diff: NDArray[np.float64],
    tol_deg: float,
    axis_plunge: NDArray[np.float64],
    friction_deg: float | None,
    min_plunge_deg: float = 0.0,
) -> NDArray[np.bool_]:
    """Sliding along an axis (a set's dip line, or a wedge's intersection line), (N, K) bool.

    Normal slope: the axis azimuth is within ``tol_deg`` of α_p (``diff`` = |α_p − α_axis|) and the
    axis plunges less steeply than the slope (it daylights). Overhang: the slope faces the opposite
    way, |α_p − (α_axis + 180°)| = 180° − ``diff`` < ``tol_deg``. An optional friction angle must be
    exceeded by the axis plunge; without one the plunge must be at least ``min_plunge_deg``.
    """
    bp = np.asarray(slope_dip, dtype=np.float64)[:, None]
    oh = np.asarray(overhang, dtype=bool)[:, None]
    normal = (diff < tol_deg) & (axis_plunge[None, :] < bp)
    over = (180.0 - diff) < tol_deg
    ok = np.where(oh, over, normal)
    if friction_deg is not None:
        ok &= (axis_plunge > friction_deg)[None, :]
    else:
        ok &= (axis_plunge >= min_plunge_deg)[None, :]
    return ok


def planar_feasible(
    slope_dip: ArrayLike,
    slope_dipdir: ArrayLike,
    overhang: ArrayLike,
    geom: SetGeometry,
    params: KinematicParams | None = None,
    diff: NDArray[np.float64] | None = None,
) -> NDArray[np.bool_]:
    """Planar sliding feasible, (N, S) bool: equations 3–4 (normal) and 5 (overhang).

    ``diff``: optional precomputed :func:`set_dipdir_diff` (N, S) (shared with toppling).
    """
    params = params or KinematicParams()
    d = set_dipdir_diff(slope_dipdir, geom) if diff is None else diff
    return _sliding(
        slope_dip, overhang, d, params.tolerance("planar"), geom.dip, params.friction_deg, params.min_sliding_plunge_deg
    )


def wedge_feasible(
    slope_dip: ArrayLike,
    slope_dipdir: ArrayLike,
    overhang: ArrayLike,
    geom: SetGeometry,
    params: KinematicParams | None = None,
    diff: NDArray[np.float64] | None = None,
) -> NDArray[np.bool_]:
    """Wedge sliding feasible, (N, P) bool over set pairs: equations 6–7 (normal) and 8 (overhang).

    ``diff``: optional precomputed :func:`pair_trend_diff` (N, P).
    """
    params = params or KinematicParams()
    d = pair_trend_diff(slope_dipdir, geom) if diff is None else diff
    ok = _sliding(
        slope_dip,
        overhang,
        d,
        params.tolerance("wedge"),
        geom.pair_plunge,
        params.friction_deg,
        params.min_sliding_plunge_deg,
    )
    return ok & geom.pair_valid[None, :]


def toppling_feasible(
    slope_dip: ArrayLike,
    slope_dipdir: ArrayLike,
    overhang: ArrayLike,
    geom: SetGeometry,
    params: KinematicParams | None = None,
    diff: NDArray[np.float64] | None = None,
) -> NDArray[np.bool_]:
    """Toppling feasible, (N, S) bool: equations 9–10 (normal) and 11 (overhang).

    ``diff``: optional precomputed :func:`set_dipdir_diff` (N, S) (shared with planar).
    """
    params = params or KinematicParams()
    bp = np.asarray(slope_dip, dtype=np.float64)[:, None]
    oh = np.asarray(overhang, dtype=bool)[:, None]
    d = set_dipdir_diff(slope_dipdir, geom) if diff is None else diff
    t = params.tolerance("toppling")
    phi = 0.0 if params.friction_deg is None else params.friction_deg
    normal = ((180.0 - d) < t) & ((90.0 - geom.dip[None, :]) + phi < bp)
    over = d < t
    return np.where(oh, over, normal)


def _grow_regions_py(
    p: NDArray[np.float64],
    n: NDArray[np.float64],
    order: NDArray[np.int64],
    graph: NDArray[np.int64],
    tol_m: float,
    cos_min: float,
    refit_growth: float,
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
    """Plane-constrained region growing over a k-NN graph (see :func:`segment_normals`, step 2).

    Seeds are taken in ``order``; a region grows breadth-first to graph neighbours that lie within
    ``tol_m`` of its current plane and whose normal is within acos(``cos_min``) of the plane normal;
    the plane (PCA of the members, from their sums Σp and Σppᵀ, signed like the previous one) is
    refitted whenever the region has grown by ``refit_growth`` and once at the end.  Returns the
    region per point and each region's normal, centroid and size.  Compiled with numba on first use
    (:func:`_grow_regions`), so importing this module does not load numba.
    """
    npts = p.shape[0]
    kk = graph.shape[1]
    lab = np.full(npts, -1, np.int64)
    queue = np.empty(npts, np.int64)
    planes = np.zeros((npts, 3))
    cents = np.zeros((npts, 3))
    counts = np.zeros(npts, np.int64)
    r = 0
    for s in order:
        if lab[s] >= 0:
            continue
        lab[s] = r
        queue[0] = s
        qlen = 1
        head = 0
        s1 = p[s].copy()
        s2 = np.outer(p[s], p[s])
        cnt = 1
        nr = n[s].copy()
        c = p[s].copy()
        nxt = 30
        done = False
        while not done:
            refit = False
            if head < qlen:
                i = queue[head]
                head += 1
                for m in range(kk):
                    j = graph[i, m]
                    if lab[j] >= 0:
                        continue
                    d = (p[j, 0] - c[0]) * nr[0] + (p[j, 1] - c[1]) * nr[1] + (p[j, 2] - c[2]) * nr[2]
                    if abs(d) >= tol_m:
                        continue
                    if abs(n[j, 0] * nr[0] + n[j, 1] * nr[1] + n[j, 2] * nr[2]) < cos_min:
                        continue
                    lab[j] = r
                    queue[qlen] = j
                    qlen += 1
                    s1 += p[j]
                    s2 += np.outer(p[j], p[j])
                    cnt += 1
                    if cnt >= nxt:
                        nxt = int(cnt * refit_growth) + 1
                        refit = True
                        break
            else:
                done = True
                refit = cnt >= 3
            if refit:
                c = s1 / cnt
                _, v = np.linalg.eigh(s2 / cnt - np.outer(c, c))
                nn = v[:, 0].copy()
                if nn[0] * nr[0] + nn[1] * nr[1] + nn[2] * nr[2] < 0:
                    nn = -nn
                nr = nn
                if not done:
                    head -= 1  # finish scanning that point's neighbours against the new plane
        planes[r] = nr
        cents[r] = c
        counts[r] = cnt
        r += 1
    return lab, planes[:r], cents[:r], counts[:r]


_GROW_JIT: Any = None


def _grow_regions(*args: Any) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
    """:func:`_grow_regions_py` compiled with numba (cached on disk), compiled on the first call."""
    global _GROW_JIT
    if _GROW_JIT is None:
        # lazy (measured): numba takes 0.6 s to import; the map server and overlay import this module
        import numba

        _GROW_JIT = numba.njit(cache=True)(_grow_regions_py)
    return _GROW_JIT(*args)  # type: ignore[no-any-return]


def _best_region(
    p: NDArray[np.float64],
    score_normals: NDArray[np.float64],
    cand: NDArray[np.int64],
    planes: NDArray[np.float64],
    cents: NDArray[np.float64],
    tol_m: float,
    by: str,
) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """Per point (rows of ``cand``, candidate region ids, −1 = none): the candidate whose plane passes within
    ``tol_m`` of the point and fits it best — ``by="angle"``: smallest angle to ``score_normals``;
    ``by="distance"``: smallest point-to-plane distance.  Returns (region, found)."""
    valid = cand >= 0
    cc = np.where(valid, cand, 0)
    dist = np.abs(np.einsum("nkc,nkc->nk", p[:, None, :] - cents[cc], planes[cc]))
    ok = valid & (dist < tol_m)
    if by == "angle":
        score = np.where(ok, np.abs(np.einsum("nc,nkc->nk", score_normals, planes[cc])), -1.0)
        best = np.argmax(score, axis=1)
    else:
        score = np.where(ok, dist, np.inf)
        best = np.argmin(score, axis=1)
    rows = np.arange(len(cand))
    return cand[rows, best], ok[rows, best]


def segment_normals(
    xyz: ArrayLike,
    normals: ArrayLike,
    eta: ArrayLike,
    *,
    k: int = 30,
    graph_k: int = 10,
    max_angle_deg: float = 12.0,
    plane_tol_m: float = 0.01,
    grow_tol_m: float = 0.03,
    min_points: int = 50,
    reassign_iters: int = 2,
    refit_growth: float = 1.2,
    workers: int = 2,
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Facet-scale outward normals: per-point k-NN normals replaced by the plane of their planar region.

    Optional refinement (``normals.mode: segment``; the paper's per-point normals are ``local``).  The
    kinematic ground truth of a cliff is a property of its facets, while a k-NN normal on a rough joint
    scatters by several degrees and, within a neighbourhood radius of an edge, blends the two facets.
    Steps:

    1. **edge-aware re-pick** — each point takes the normal of the least curved (min η) of its ``k``
       neighbours whose plane passes within ``plane_tol_m`` [m] of it, so points next to an edge use a
       neighbourhood on their own side;
    2. **plane-constrained region growing** over the ``graph_k``-NN graph, seeds in order of increasing η:
       a region takes a neighbour when the point lies within ``grow_tol_m`` [m] of the region's current
       plane (≈ 3σ of joint roughness plus noise) *and* its re-picked normal is within ``max_angle_deg`` of
       the plane normal; the plane is refitted by PCA each time the region grows by ``refit_growth``.
       Testing against the region's plane, not neighbour-to-neighbour normal differences, stops a
       region from creeping across a gentle edge through a chain of small normal changes;
    3. regions with fewer than ``min_points`` points are dissolved; their points (and any left over)
       join the neighbouring region whose plane passes closest to them, if within ``grow_tol_m``;
    4. **boundary re-assignment** (``reassign_iters`` rounds): every point moves to the region, among
       those of its ``k`` neighbours with a plane within ``grow_tol_m`` of it, whose normal is closest
       to the point's own k-NN normal — growth is greedy, so the first region to reach an edge also
       takes the strip of the other facet that lies within ``grow_tol_m`` of its plane; the k-NN normal
       of a point in that strip leans towards the facet it belongs to.

    Every labelled point gets its region's plane normal, signed like its own normal; points in no
    region keep the re-picked normal.  ``xyz`` (N, 3) [m], ``normals`` (N, 3) outward unit, ``eta`` (N,)
    coplanarity of the k-NN fits.  Returns the normals (N, 3) and the region label per point (−1 = kept
    its own normal).  Deterministic (stable seed order, breadth-first growth).
    """
    # lazy (measured): scipy.spatial takes 0.5 s to import; the map server and overlay import this module
    from scipy.spatial import cKDTree

    p = np.ascontiguousarray(xyz, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    e = np.asarray(eta, dtype=np.float64)
    npts = len(p)
    if p.ndim != 2 or p.shape[1] != 3 or n.shape != p.shape or e.shape != (npts,):
        raise ConfigError(
            f"segment_normals: xyz {p.shape}, normals {n.shape} and eta {e.shape} must be (N, 3), (N, 3), (N,)"
        )
    if not (2 <= graph_k <= k):
        raise ConfigError(f"segment_normals: graph_k={graph_k} must be in [2, k={k}]")
    if npts < max(k, min_points) + 1:
        return n.copy(), np.full(npts, -1, dtype=np.int64)
    tree = cKDTree(p)
    n2 = np.empty_like(n)
    nb_all = np.empty((npts, k), dtype=np.int64)
    step = 65536
    for a in range(0, npts, step):
        b = min(a + step, npts)
        _, nb = tree.query(p[a:b], k=k, workers=workers)
        off = np.abs(np.einsum("nkc,nkc->nk", p[a:b, None, :] - p[nb], n[nb]))
        cand = np.where(off < plane_tol_m, e[nb], np.inf)
        j = nb[np.arange(b - a), np.argmin(cand, axis=1)]
        sgn = np.sign(np.einsum("nc,nc->n", n[j], n[a:b]))
        n2[a:b] = n[j] * np.where(sgn == 0, 1.0, sgn)[:, None]
        nb_all[a:b] = nb
    order = np.argsort(e, kind="stable").astype(np.int64)
    graph = np.ascontiguousarray(nb_all[:, 1:graph_k])
    lab, planes, cents, counts = _grow_regions(
        p, n2, order, graph, float(grow_tol_m), float(np.cos(np.radians(max_angle_deg))), float(refit_growth)
    )
    lab = np.where(counts[lab] >= min_points, lab, -1)
    un = np.flatnonzero(lab < 0)
    for a in range(0, len(un), step):
        idx = un[a : a + step]
        reg, ok = _best_region(p[idx], n[idx], lab[nb_all[idx]], planes, cents, grow_tol_m, "distance")
        lab[idx[ok]] = reg[ok]
    for _ in range(reassign_iters):
        new = lab.copy()
        for a in range(0, npts, step):
            b = min(a + step, npts)
            reg, ok = _best_region(p[a:b], n[a:b], lab[nb_all[a:b]], planes, cents, grow_tol_m, "angle")
            new[a:b] = np.where(ok, reg, lab[a:b])
        lab = new
    out = n2.copy()
    use = lab >= 0
    pn = planes[lab[use]]
    sgn = np.sign(np.einsum("nc,nc->n", pn, n2[use]))
    out[use] = pn * np.where(sgn == 0, 1.0, sgn)[:, None]
    return out, lab.astype(np.int64)
