"""Joint-set detection from pole density peaks, assignment of points to sets, and Fisher statistics.

Sets are represented by a unit **axis** (the upward plane normal ``n_up``, n_z ≥ 0; sign-free in all
comparisons).  The **slope face** — the pole cluster of the main slope surface itself (DSE users often
list it as J1, "the main slope direction", paper §2.2) — is recognised as the density mode nearest the
cloud's large-scale outward direction and reported apart from the joint sets, because it is not a
discontinuity set (kinematic tests must not use it as one).  Automatic mode takes density peaks
≥ ``min_separation_deg`` apart (up to ``max_sets``) and keeps those whose share of the coplanar points is
at least ``min_share``; semi-automatic mode takes the ``n_sets`` strongest peaks or refines user-given
approximate orientations ``seeds`` (dip, dip direction).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from rock_geometry.errors import ConfigError
from rock_susceptibility.discontinuities.kde import BinnedPoles, axial_angle_deg, fibonacci_hemisphere, find_peaks
from rock_susceptibility.orientation import dip_dipdir_to_normal, normal_to_dip_dipdir

Vec = NDArray[np.float64]


@dataclass
class SetDetection:
    """Result of the stereonet analysis.

    Attributes:
        axes: (S, 3) unit upward normals of the sets, ordered J1… by decreasing share.
        peak_density: (S,) KDE density at each set's axis [MUD].
        binned: the binned poles (for plotting the density).
        slope_face: (3,) upward normal of the slope-face mode when it is reported apart (not a joint set), or None.
        face_index: index in ``axes`` of the slope-face mode when it is a candidate set (``face_as_candidate``):
            set validation decides whether it is a joint set that forms the face or the face apart; else None.
        merged: density modes absorbed into a set closer than the minimum separation, each with its figures
            (``mode`` and ``into`` (dip, dip direction) [deg], ``angle_deg``, ``density_mud``, ``stage``).
    """

    axes: NDArray[np.float64]
    peak_density: NDArray[np.float64]
    binned: BinnedPoles
    slope_face: NDArray[np.float64] | None = None
    face_index: int | None = None
    merged: list[dict[str, Any]] = field(default_factory=list)


def _up(v: NDArray[np.float64]) -> NDArray[np.float64]:
    v = np.asarray(v, dtype=np.float64)
    v = v / np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(v[..., 2:3] < 0, -v, v)


def assign_to_sets(
    normals: NDArray[np.floating[Any]], axes: NDArray[np.float64], cone_deg: float = 30.0, chunk: int = 1_000_000
) -> NDArray[np.int32]:
    """Index of the nearest set axis (axial angle) for each normal, or -1 when none lies within ``cone_deg``.

    Args:
        normals: (N, 3) unit normals (either sign).
        axes: (S, 3) unit set axes.
        cone_deg: assignment cone half-angle [deg] (DSE default 30°).

    Returns:
        (N,) int32 set index (-1 = none).
    """
    n = np.asarray(normals)
    out = np.full(len(n), -1, dtype=np.int32)
    if len(axes) == 0 or len(n) == 0:
        return out
    a = np.asarray(axes, dtype=np.float32)
    cmin = np.cos(np.radians(cone_deg))
    for s in range(0, len(n), chunk):
        d = np.abs(n[s : s + chunk].astype(np.float32) @ a.T)
        best = np.argmax(d, axis=1)
        ok = d[np.arange(len(best)), best] >= cmin
        out[s : s + chunk] = np.where(ok, best, -1)
    return out


def axial_mean(normals: NDArray[np.floating[Any]]) -> NDArray[np.float64]:
    """Principal axis (upward) of the scatter matrix of axial unit vectors (N, 3)."""
    v = np.asarray(normals, dtype=np.float64)
    t = v.T @ v
    _, e = np.linalg.eigh(t)
    return _up(e[:, -1])


def merge_close_sets(
    normals: NDArray[np.floating[Any]],
    axes: NDArray[np.float64],
    min_separation_deg: float,
    competitors: NDArray[np.float64] | None = None,
    cone_deg: float = 30.0,
) -> tuple[NDArray[np.float64], list[list[int]]]:
    """Enforce the minimum separation between set axes after they were refined (mixture fit).

    Density peaks are ``min_separation_deg`` apart when they are picked, but the mixture fit can pull two of
    them closer: a broad set (a sub-vertical one whose planes scatter across the vertical, so its poles
    lie on both sides of the primitive circle) makes two peaks that end up as two halves of one set.  While
    the closest pair of axes is nearer than ``min_separation_deg``, it becomes one set whose axis is the
    axial mean (principal axis) of the normals either of them holds (nearest axis within ``cone_deg``,
    ``competitors``, e.g. the slope face, taking theirs).

    Args:
        normals: (N, 3) unit normals (either sign), e.g. the flattest coplanar points.
        axes: (S, 3) set axes; ``competitors`` (C, 3) other axes that hold points but are never merged.

    Returns:
        (axes (S', 3), groups): ``groups[i]`` lists the input sets merged into output set i (input order kept).
    """
    out = [np.asarray(a, dtype=np.float64) for a in axes]
    groups = [[i] for i in range(len(out))]
    comp = np.zeros((0, 3)) if competitors is None else np.asarray(competitors, dtype=np.float64).reshape(-1, 3)
    v = np.asarray(normals, dtype=np.float64)
    while len(out) > 1:
        arr = np.array(out)
        ang = axial_angle_deg(arr[:, None, :], arr[None, :, :])
        ang[np.diag_indices(len(out))] = np.inf
        i, j = np.unravel_index(int(np.argmin(ang)), ang.shape)
        if ang[i, j] >= min_separation_deg:
            break
        i, j = min(i, j), max(i, j)
        lab = assign_to_sets(v, np.vstack([arr, comp]), cone_deg)
        members = v[(lab == i) | (lab == j)]
        out[i] = axial_mean(members) if len(members) else _up(arr[i] + np.sign(arr[i] @ arr[j]) * arr[j])
        groups[i] = sorted(groups[i] + groups[j])
        del out[j], groups[j]
    return np.array(out).reshape(-1, 3), groups


def fisher_k(normals: NDArray[np.floating[Any]], axis: NDArray[np.float64]) -> float:
    """Fisher concentration K = (N − 1) / (N − R) of normals (N, 3), each signed towards ``axis``."""
    v = np.asarray(normals, dtype=np.float64)
    n = len(v)
    if n < 2:
        return float("nan")
    s = np.sign(v @ axis)
    s[s == 0] = 1
    r = float(np.linalg.norm((v * s[:, None]).sum(axis=0)))
    return float((n - 1) / max(n - r, 1e-12))


def detect_sets(
    normals: NDArray[np.floating[Any]],
    *,
    kappa: float = 400.0,
    grid_points: int = 12000,
    min_separation_deg: float = 15.0,
    max_sets: int = 10,
    min_share: float = 0.005,
    cone_deg: float = 30.0,
    n_sets: int | None = None,
    seeds: list[tuple[float, float]] | None = None,
    refine_cone_deg: float = 10.0,
    slope_axis: NDArray[np.float64] | None = None,
    slope_face_max_deg: float = 8.0,
    slope_exclusion_deg: float = 5.0,
    face_shoulder_deg: float = 0.0,
    face_shoulder_min_excess: float = 0.5,
    face_axis: NDArray[np.float64] | None = None,
    face_as_candidate: bool = False,
) -> SetDetection:
    """Principal orientations of the joint sets from the coplanar points' normals.

    Steps: axial KDE on a hemisphere grid → every local maximum → axial mean shift of each (cone
    ``refine_cone_deg``) → optional **slope face** (the mode nearest ``slope_axis`` if within
    ``slope_face_max_deg``; it is reported apart, not as a joint set, and modes within
    ``slope_exclusion_deg`` of it are dropped; with ``face_shoulder_deg`` > 0 face-parallel sets hidden in its
    pole cluster are added, :func:`face_shoulder_modes`) → non-maximum suppression at ``min_separation_deg`` → at most
    ``max_sets`` → drop sets with a share below ``min_share``.

    Args:
        normals: (N, 3) unit normals of the coplanar points (either sign).
        kappa: axial Fisher kernel concentration (bandwidth ≈ 1/√κ rad; 200 → 4°).
        grid_points: nodes of the lower-hemisphere evaluation grid.
        min_separation_deg: minimum angle between two joint sets (DSE uses 30°; see the YAML for why 15°).
        max_sets: at most this many sets (DSE 10).
        min_share: automatic mode — drop sets with fewer than this fraction of the coplanar points.
        cone_deg: assignment cone used for the shares [deg].
        n_sets: semi-automatic — keep exactly the n strongest peaks (no share filter).
        seeds: semi-automatic — approximate (dip, dip direction) [deg] of each set, refined by mean shift.
        refine_cone_deg: cone of the mean-shift refinement [deg].
        slope_axis: large-scale outward direction of the slope (None = no slope-face separation).
        face_shoulder_deg: look for a face-parallel set hidden in the slope face's pole cluster up to this
            angle from the face mode [deg] (0 = off), see :func:`face_shoulder_modes`.
        face_shoulder_min_excess: a shoulder node counts when the density's excess over its mirror image is
            at least this fraction of the density there.
        face_axis: large-scale direction of the slope face (e.g. the mode of the coarse surface normals), used
            with ``face_shoulder_deg``: it replaces the face mode (which a merged face-parallel set pulls
            towards itself) as the reported face and as the mirror axis.
        face_as_candidate: keep the slope-face mode among the candidate sets (``face_index``) instead of
            reporting it apart: on many cliffs the face is made of one set's planes (the paper's J1, "the main
            slope direction"), which a face taken apart swallows whole.  The caller's set validation decides.
    """
    v = np.asarray(normals, dtype=np.float64)
    if len(v) == 0:
        raise ConfigError("detect_sets: no coplanar points; raise eta_max or check the cloud")
    binned = BinnedPoles(v)
    if seeds:
        start = [dip_dipdir_to_normal(d, a) for d, a in seeds]
        axes_arr = np.array([_up(binned.mean_shift(s, kappa, refine_cone_deg)) for s in start])
        return SetDetection(axes_arr, binned.density(axes_arr, kappa), binned)
    grid = fibonacci_hemisphere(grid_points)
    dens_grid = binned.density(grid, kappa)
    limit = n_sets if n_sets is not None else max_sets
    if limit < 1:
        raise ConfigError(f"detect_sets: n_sets/max_sets must be ≥ 1, got {limit}")
    mode_arr, mode_dens = _density_modes(binned, grid, dens_grid, kappa, refine_cone_deg, limit)
    face = None
    if slope_axis is not None and len(mode_arr):
        face, mode_arr, mode_dens = _separate_slope_face(
            mode_arr, mode_dens, np.asarray(slope_axis, dtype=np.float64), slope_face_max_deg, slope_exclusion_deg
        )
        if face is not None and face_as_candidate:
            mode_arr = np.vstack([mode_arr, face[None, :]])
            mode_dens = np.r_[mode_dens, binned.density(face[None, :], kappa)]
            order = np.argsort(-mode_dens, kind="stable")
            mode_arr, mode_dens = mode_arr[order], mode_dens[order]
        elif face is not None and face_shoulder_deg > 0:
            mirror_axis = face if face_axis is None else _up(np.asarray(face_axis, dtype=np.float64))
            extra = face_shoulder_modes(
                grid, dens_grid, mirror_axis, slope_face_max_deg, face_shoulder_deg, face_shoulder_min_excess
            )
            if len(extra):
                mode_arr = np.vstack([mode_arr, extra])
                mode_dens = np.r_[mode_dens, binned.density(extra, kappa)]
                order = np.argsort(-mode_dens, kind="stable")
                mode_arr, mode_dens = mode_arr[order], mode_dens[order]
    chosen: list[int] = []
    merged: list[dict[str, Any]] = []
    for i in range(len(mode_arr)):  # non-maximum suppression, strongest first
        near = [j for j in chosen if axial_angle_deg(mode_arr[i], mode_arr[j]) < min_separation_deg]
        if not near and len(chosen) < limit:
            chosen.append(i)
        elif near:  # reported, not silently absorbed
            merged.append(merged_mode_entry(mode_arr[i], mode_arr[near[0]], float(mode_dens[i]), "peak suppression"))
    # only the absorbed modes as strong as a chosen set are reported (the weak ripples of every peak are not)
    weakest = float(mode_dens[chosen].min()) if chosen else np.inf
    merged = [m for m in merged if m["density_mud"] >= weakest]
    competitors = np.zeros((0, 3)) if face is None or face_as_candidate else face[None, :]
    axes_arr = _by_share(
        v, mode_arr[chosen].reshape(-1, 3), competitors, cone_deg, min_share if n_sets is None else None
    )
    dens = binned.density(axes_arr, kappa) if len(axes_arr) else np.zeros(0)
    if face is not None and face_as_candidate:
        ang = axial_angle_deg(axes_arr, face[None, :]) if len(axes_arr) else np.zeros(0)
        idx = int(np.argmin(ang)) if len(ang) else -1
        return SetDetection(axes_arr, dens, binned, None, idx if idx >= 0 and ang[idx] < 1e-6 else None, merged)
    return SetDetection(axes_arr, dens, binned, face, None, merged)


def merged_mode_entry(mode: Vec, into: Vec, density: float, stage: str) -> dict[str, Any]:
    """A ``SetDetection.merged`` entry: ``mode`` absorbed into the set at ``into``."""
    md, ma = set_orientation(_up(mode))
    idp, ida = set_orientation(_up(into))
    return {
        "mode": [round(md, 3), round(ma, 3)],
        "into": [round(idp, 3), round(ida, 3)],
        "angle_deg": round(float(axial_angle_deg(mode, into)), 3),
        "density_mud": round(float(density), 4),
        "stage": stage,
    }


def _density_modes(
    binned: BinnedPoles, grid: Vec, dens_grid: Vec, kappa: float, refine_cone_deg: float, limit: int
) -> tuple[Vec, Vec]:
    """Distinct density modes (mean shift from every grid maximum), strongest first, and their densities."""
    peaks = find_peaks(grid, dens_grid, 0.0, max_peaks=10 * max(limit, 10), neighbour_deg=3.0)
    modes: list[Vec] = []
    for p in peaks:  # strongest first; mean shift, drop duplicates that converge to the same mode
        m = _up(binned.mean_shift(grid[p], kappa, refine_cone_deg))
        if all(axial_angle_deg(m, o) >= 3.0 for o in modes):
            modes.append(m)
    mode_arr = np.array(modes).reshape(-1, 3)
    mode_dens = binned.density(mode_arr, kappa) if len(mode_arr) else np.zeros(0)
    order = np.argsort(-mode_dens, kind="stable")
    return mode_arr[order], mode_dens[order]


def _separate_slope_face(
    mode_arr: Vec, mode_dens: Vec, slope_axis: Vec, max_deg: float, exclusion_deg: float
) -> tuple[Vec | None, Vec, Vec]:
    """The mode nearest ``slope_axis`` is the slope face if within ``max_deg``; modes within
    ``exclusion_deg`` of it are dropped. Returns (face or None, modes, densities)."""
    ang = axial_angle_deg(mode_arr, slope_axis[None, :])
    best = int(np.argmin(ang))
    if ang[best] > max_deg:
        return None, mode_arr, mode_dens
    face = mode_arr[best]
    keep_m = axial_angle_deg(mode_arr, face[None, :]) > exclusion_deg
    return face, mode_arr[keep_m], mode_dens[keep_m]


def _by_share(v: Vec, axes: Vec, competitors: Vec, cone_deg: float, min_share: float | None) -> Vec:
    """Set axes in order of decreasing share; with ``min_share``, the weakest set below it is dropped
    repeatedly (its points may move to a neighbour)."""

    def shares(ax: Vec) -> Vec:
        lab = assign_to_sets(v, np.vstack([ax, competitors]), cone_deg)
        counts = np.bincount(lab[lab >= 0], minlength=len(ax) + len(competitors))[: len(ax)]
        return np.asarray(counts / len(v), dtype=np.float64)

    if min_share is not None:
        while len(axes):
            sh = shares(axes)
            worst = int(np.argmin(sh))
            if sh[worst] >= min_share:
                break
            axes = np.delete(axes, worst, axis=0)
    if len(axes):
        axes = axes[np.argsort(-shares(axes), kind="stable")]
    return axes


def face_shoulder_modes(
    grid: NDArray[np.float64],
    dens: NDArray[np.float64],
    face: NDArray[np.float64],
    min_deg: float,
    max_deg: float,
    min_excess: float = 0.5,
) -> NDArray[np.float64]:
    """Candidate axes of face-parallel sets that make only a shoulder on the slope face's pole cluster.

    The poles of the slope surface itself (roughness, relief) scatter about the face mode roughly
    symmetrically; a joint set a few degrees off the face (a sub-vertical set sub-parallel to a steep face)
    merges with that cluster into one density maximum and has no mode of its own.  It shows as an
    *asymmetric excess*: the density at x minus the density at x mirrored through the face axis,
    r(x) = f(x) − f(2(a·x)a − x).  The local maxima of r at ``min_deg``–``max_deg`` from the face whose excess
    is at least ``min_excess`` of f(x) (and 1 % of the density at the face, to ignore the far tails) are
    returned (strongest first); like every candidate they still have to pass the set validation on their
    planes.

    Args:
        grid: (G, 3) hemisphere nodes; ``dens`` (G,) the density there.
        face: (3,) axis of the slope-face mode.
        min_deg / max_deg: ring about the face that is searched [deg].
        min_excess: minimum r(x) / f(x) of a candidate.

    Returns:
        (C, 3) unit axes (C may be 0).
    """
    g = np.asarray(grid, dtype=np.float64)
    d = np.asarray(dens, dtype=np.float64)
    a = _up(np.asarray(face, dtype=np.float64))
    ang = axial_angle_deg(g, a[None, :])
    ring = np.flatnonzero((ang > min_deg) & (ang <= max_deg))
    if len(ring) == 0:
        return np.zeros((0, 3))
    x = g[ring]
    sgn = np.sign(x @ a)
    sgn[sgn == 0] = 1.0
    x = x * sgn[:, None]  # on the face's side of the sphere
    mirror = 2.0 * (x @ a)[:, None] * a[None, :] - x
    tree = cKDTree(np.vstack([g, -g]))
    _, near = tree.query(mirror, k=1)
    resid = d[ring] - d[np.asarray(near) % len(g)]
    full = np.zeros(len(g))
    floor = 0.01 * float(d[np.argmax(np.abs(g @ a))])  # ignore the far tails: 1 % of the density at the face
    full[ring] = np.where((resid >= min_excess * d[ring]) & (resid >= floor), resid, 0.0)
    peaks = find_peaks(g, full, 0.0, max_peaks=5, neighbour_deg=3.0)
    return g[peaks].reshape(-1, 3) if peaks else np.zeros((0, 3))


def set_orientation(axis: NDArray[np.float64]) -> tuple[float, float]:
    """(dip, dip direction) [deg] of a set axis."""
    d, a = normal_to_dip_dipdir(axis)
    return float(d), float(a)


@dataclass
class MixtureFit:
    """Axial von Mises–Fisher mixture (+ uniform background) fitted to the normals.

    Attributes:
        axes: (C, 3) unit upward mean axes of the components (the joint sets, then the slope face if any).
        kappa: (C,) concentrations.
        weights: (C + 1,) mixing weights, the last one for the uniform background.
        iterations: EM iterations run.
    """

    axes: NDArray[np.float64]
    kappa: NDArray[np.float64]
    weights: NDArray[np.floating[Any]]
    iterations: int


def _log_axial_vmf(t: NDArray[np.float64], kappa: float) -> NDArray[np.float64]:
    """log density of an axial vMF at |x·μ| = t (both lobes, normalised on the sphere)."""
    k = max(float(kappa), 1e-6)
    log_norm = np.log(k) - np.log(2.0 * np.pi) - np.log1p(-np.exp(-2.0 * k))
    return np.asarray(log_norm + k * (t - 1.0) + np.log(0.5 * (1.0 + np.exp(-2.0 * k * t))), dtype=np.float64)


def fit_axial_mixture(
    normals: NDArray[np.floating[Any]],
    axes_init: NDArray[np.float64],
    *,
    kappa_init: float = 100.0,
    iters: int = 20,
    max_points: int = 50_000,
    seed: int = 0,
    tol_deg: float = 1e-3,
    fixed_kappa: bool = False,
) -> MixtureFit:
    """EM fit of C axial von Mises–Fisher components plus a uniform background to axial normals.

    Each point's responsibility is shared between all components, so a set's mean is not pulled by the
    tail of a neighbouring set or of the slope face (unlike a cone mean), and scattered normals (edges,
    rough non-joint surfaces) fall to the background.

    Args:
        normals: (N, 3) unit normals (either sign).
        axes_init: (C, 3) initial axes (e.g. the density modes).
        max_points: a seeded random subsample of at most this many normals is used.
        fixed_kappa: keep every component's κ at ``kappa_init`` (components cannot widen to swallow a
            broad neighbouring cluster; only the means and weights move).
    """
    v = np.asarray(normals, dtype=np.float64)
    if len(v) > max_points:
        v = v[np.random.default_rng(seed).choice(len(v), max_points, replace=False)]
    axes = _up(np.asarray(axes_init, dtype=np.float64).reshape(-1, 3))
    c = len(axes)
    if c == 0 or len(v) == 0:
        return MixtureFit(axes, np.zeros(0), np.ones(1), 0)
    kappa = np.full(c, float(kappa_init))
    w = np.full(c + 1, 1.0 / (c + 1))
    log_bg = -np.log(4.0 * np.pi)
    it = 0
    for it in range(1, iters + 1):  # noqa: B007  (reported)
        t = np.abs(v @ axes.T)  # (N, C)
        logp = np.empty((len(v), c + 1))
        for j in range(c):
            logp[:, j] = np.log(w[j] + 1e-300) + _log_axial_vmf(t[:, j], kappa[j])
        logp[:, c] = np.log(w[c] + 1e-300) + log_bg
        logp -= logp.max(axis=1, keepdims=True)
        r = np.exp(logp)
        r /= r.sum(axis=1, keepdims=True)
        w = r.mean(axis=0)
        new_axes = axes.copy()
        for j in range(c):
            rj = r[:, j]
            if rj.sum() < 3:
                continue
            scatter = (v * rj[:, None]).T @ v
            _, e = np.linalg.eigh(scatter)
            new_axes[j] = _up(e[:, -1])
            rbar = float(np.sum(rj * np.abs(v @ new_axes[j])) / rj.sum())
            rbar = min(max(rbar, 1e-6), 1 - 1e-9)
            if not fixed_kappa:
                kappa[j] = rbar * (3.0 - rbar * rbar) / (1.0 - rbar * rbar)  # Banerjee et al. 2005
        moved = float(np.max(axial_angle_deg(new_axes, axes)))
        axes = new_axes
        if moved < tol_deg:
            break
    return MixtureFit(axes, kappa, w, it)


@dataclass
class SetSupport:
    """Structural support of a candidate joint set, from its DBSCAN planes (see :func:`set_support`).

    Attributes:
        effective_planes: effective number of planes (Σn)² / Σn² over the set's planes (point counts n):
            a candidate carried by one facet scores ≈ 1, by m equal planes m.
        concentrated_share: share of the points of the set's planes with ≥ ``min_plane_points`` points whose
            own plane normal lies within ``plane_cone_deg`` of the set axis.
        accepted: every enabled test passes.
        reason: why a candidate was rejected ("" when accepted).
        parallel_planes: number of distinct planes (offsets along the normal more than ``coplanar_m`` apart)
            in the candidate's largest group of mutually parallel planes (see :func:`parallel_group`).
        parallel_share: that group's share of the candidate's planes (by number).
        parallel_point_share: that group's share of the points of those planes.
    """

    effective_planes: float
    concentrated_share: float
    accepted: bool
    reason: str = ""
    parallel_planes: int = 0
    parallel_share: float = float("nan")
    parallel_point_share: float = float("nan")


def distinct_offsets(centroids: NDArray[np.float64], normal: NDArray[np.floating[Any]], coplanar_m: float) -> int:
    """Number of distinct planes along ``normal``: plane centroids (P, 3) whose offsets n·c differ by at
    most ``coplanar_m`` [m] from the previous one (sorted) are pieces of one plane (0 when P = 0)."""
    c = np.asarray(centroids, dtype=np.float64).reshape(-1, 3)
    if len(c) == 0:
        return 0
    d = np.sort(c @ (np.asarray(normal, dtype=np.float64) / np.linalg.norm(normal)))
    return 1 + int(np.sum(np.diff(d) > coplanar_m))


def parallel_group(
    normals: NDArray[np.floating[Any]], points: NDArray[np.float64], cone_deg: float
) -> NDArray[np.bool_]:
    """Largest group of sub-parallel planes: the planes within ``cone_deg`` of the plane that has most of them.

    Args:
        normals: (P, 3) unit plane normals (either sign).
        points: (P,) point count of each plane (breaks ties between equally populated groups).
        cone_deg: half-angle of the group [deg].

    Returns:
        (P,) bool mask of the group (all False when P = 0).
    """
    v = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(points, dtype=np.float64).reshape(-1)
    if len(v) != len(n):
        raise ValueError(f"parallel_group: {len(n)} point counts but {len(v)} normals")
    if len(v) == 0:
        return np.zeros(0, dtype=bool)
    close = np.abs(v @ v.T) >= np.cos(np.radians(cone_deg))
    cnt = close.sum(axis=1)
    pts = close.astype(np.float64) @ n
    best = int(np.lexsort((-pts, -cnt))[0])  # most planes, then most points
    return np.asarray(close[best], dtype=np.bool_)


def set_support(
    plane_points: NDArray[np.float64],
    plane_normals: NDArray[np.float64],
    axis: NDArray[np.float64],
    *,
    min_effective_planes: float = 4.0,
    plane_cone_deg: float = 10.0,
    min_plane_points: int = 100,
    parallel_cone_deg: float = 5.0,
    parallel_window_deg: float = 20.0,
    min_parallel_planes: int = 5,
    min_parallel_share: float = 0.35,
    min_parallel_point_share: float = 0.28,
    plane_centroids: NDArray[np.float64] | None = None,
    coplanar_m: float = 0.05,
    plane_exposure: NDArray[np.float64] | None = None,
) -> SetSupport:
    """Is a density peak a joint set?  A set is a *family of several sub-parallel planes*.

    Tests on the structural planes found for the candidate (not on its points, whose normals carry
    roughness and edge noise); a threshold of 0 disables its test:

    - **repetition** — the effective number of planes (inverse Simpson index of the planes' point
      counts) is at least ``min_effective_planes``.  A peak made by one or two large facets (a side wing,
      a crest, a single big fracture) is a surface, not a set, however many points it has.
    - **parallel family** — take the candidate's planes with ≥ ``min_plane_points`` points and a normal
      within ``parallel_window_deg`` of the axis, and their largest group of mutually parallel planes (all
      within ``parallel_cone_deg`` of one of them, :func:`parallel_group`).  The group must hold at least
      ``min_parallel_planes`` distinct planes (offsets along the normal more than ``coplanar_m`` apart: the
      co-planar pieces of one surface, such as a crest, count once), ``min_parallel_share`` of the planes by
      number and
      ``min_parallel_point_share`` of their points.  The planes of a joint set repeat one orientation (a
      few degrees of dispersion); planes oriented each on its own (block-closing fractures scattered over
      tens of degrees) pile up into a density maximum too, but few of them are parallel, or the parallel
      ones are crumbs beside big planes oriented otherwise.  The group is centred on a plane, not on the
      axis, so a sub-vertical set whose planes fall on both sides of the vertical still counts its main
      group.

    The share of plane points on planes within ``plane_cone_deg`` of the axis is reported
    (``concentrated_share``), not tested.

    Args:
        plane_points: (P,) point count of each plane of the candidate.
        plane_normals: (P, 3) unit normals of those planes (either sign).
        axis: (3,) the candidate's axis.
        plane_centroids: (P, 3) plane centroids [m] for the distinct-plane count; None counts every plane of
            the group as distinct.
        coplanar_m: offset tolerance of the distinct-plane count [m].
        plane_exposure: (P,) points on each plane's exposure (:func:`.planes.exposure_points`); a plane counts
            for the family when this reaches ``min_plane_points`` (None: its own point count).
    """
    n = np.asarray(plane_points, dtype=np.float64).reshape(-1)
    nv = np.asarray(plane_normals, dtype=np.float64).reshape(-1, 3)
    if len(n) != len(nv):
        raise ValueError(f"set_support: {len(n)} point counts but {len(nv)} normals")
    ax = np.asarray(axis, dtype=np.float64)
    eff = float(n.sum() ** 2 / np.sum(n * n)) if len(n) and n.sum() > 0 else 0.0
    big = (n if plane_exposure is None else np.maximum(n, np.asarray(plane_exposure).reshape(-1))) >= min_plane_points
    ang = axial_angle_deg(nv, ax[None, :]) if len(nv) else np.zeros(0)
    conc = float(n[big & (ang <= plane_cone_deg)].sum() / n[big].sum()) if big.any() else 0.0
    win = big & (ang <= parallel_window_deg)
    grp = parallel_group(nv[win], n[win], parallel_cone_deg)
    if plane_centroids is None or not grp.any():
        g = int(grp.sum())
    else:
        cen = np.asarray(plane_centroids, dtype=np.float64).reshape(-1, 3)
        if len(cen) != len(n):
            raise ValueError(f"set_support: {len(n)} point counts but {len(cen)} centroids")
        ref = nv[win][grp][int(np.argmax(n[win][grp]))]
        g = distinct_offsets(cen[win][grp], ref, coplanar_m)
    par = int(grp.sum()) / int(win.sum()) if win.any() else 0.0
    par_pts = float(n[win][grp].sum() / n[win].sum()) if win.any() else 0.0
    reasons = []
    if eff < min_effective_planes:
        reasons.append(f"{eff:.1f} effective planes < {min_effective_planes:g}")
    family = f"parallel family (within {parallel_cone_deg:g}°)"
    if g < min_parallel_planes:
        reasons.append(f"{family} of {g} distinct planes < {min_parallel_planes}")
    if min_parallel_share > 0 and par < min_parallel_share:
        reasons.append(f"{family} holds {100 * par:.0f} % of its planes < {100 * min_parallel_share:.0f} %")
    if min_parallel_point_share > 0 and par_pts < min_parallel_point_share:
        reasons.append(
            f"{family} holds {100 * par_pts:.0f} % of its plane points < {100 * min_parallel_point_share:.0f} %"
        )
    return SetSupport(eff, conc, not reasons, "; ".join(reasons), g, par, par_pts)
