"""Rockfall susceptibility index per mechanism and the chunked per-point analysis (paper §2.5).

The paper grades kinematically feasible points with the indexes of Matasci et
al. (2018), whose exact formulas are not available to us.  **What follows is
the project's own formulation** of the factors the paper lists (average spacing
and persistence of each set, incidence angle between the set / wedge axis and
the local slope surface, slope angle of the set / wedge axis, and for wedges
the angle between the two sets).  It is documented in
``docs/susceptibility.md`` as well.

Factors (each in [0, 1]; angles [deg], lengths [m])
---------------------------------------------------
For a point P with unit outward normal ``n`` (overhang convention: see
:mod:`rock_susceptibility.kinematics`) and a joint set i (or pair ij):

``F_S = s_ref / (s_ref + s)``
    spacing factor — closer spaced joints cut smaller, more numerous blocks
    (``s`` mean spacing, ``s_ref`` = ``spacing_ref_m``, 1 m).
``F_P = p / (p + p_ref)``
    persistence factor — more persistent joints leave fewer rock bridges
    (``p`` mean persistence, ``p_ref`` = ``persistence_ref_m``, 3 m).
``F_I = max(0, d · n) = sin ψ``
    incidence factor: ψ is the incidence angle between the *release line* ``d``
    and the slope surface, i.e. how steeply that line leaves (daylights out of)
    the face — 0 when it runs along the face, 1 when it points straight out.
    ``d`` is the down-dip line of the set (planar), the downward wedge axis
    (wedge) or the set's pole, the downward normal (toppling: d · n > 0 is
    exactly Goodman's 90° − β_i < β_p in the aligned section, and d ∥ n when the
    columns are parallel to the face).  The lateral misalignment |α_p − α| is
    part of this angle.
``F_B = sin β``
    slope-angle factor: the dip of the set (planar, toppling) or the plunge of
    the wedge axis (wedge) — steeper sliding planes / axes carry more of the
    weight downslope, steeper columns topple more easily.
``F_W = sin ω`` (wedges only)
    ω ∈ [0°, 90°] is the angle between the two planes: near-parallel sets give
    thin slivers and an ill-defined axis, near-perpendicular sets well-formed
    wedges.

For wedges F_S and F_P are the geometric means over the two sets.

Index of one set / pair at a feasible point: the weighted geometric mean

    s = Π_k F_k^(w_k / Σ w)            (k over the factors of the mechanism)

with weights ``weights`` (all 1 by default).  It is bounded in [0, 1], does not
decrease when any factor grows, and is 0 where the point is not feasible.

Combining sets / pairs at a point (``combine``): ``"prob_or"`` (default)
``S = 1 − Π_k (1 − s_k)`` over the feasible sets / pairs, the probability that
at least one of several independent release paths acts; ``"max"`` keeps the
most susceptible one.  Both lie in [0, 1] and never lower a point's index when
a set is added.  The *dominant* set / pair (largest s_k) is reported per point.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from tqdm import tqdm

from rock_geometry.errors import ConfigError
from rock_susceptibility.kinematics import (
    MECHANISMS,
    KinematicParams,
    SetGeometry,
    pair_trend_diff,
    planar_feasible,
    set_dipdir_diff,
    slope_orientation,
    toppling_feasible,
    wedge_feasible,
)

FACTORS = ("spacing", "persistence", "incidence", "slope_angle", "wedge_angle")
COMBINE_MODES = ("prob_or", "max")
#: Most set combinations a point's bit mask can hold (uint64).
MAX_COMBOS = 64


@dataclass(frozen=True)
class SusceptibilityParams:
    """Parameters of the project's susceptibility index (see the module docstring)."""

    spacing_ref_m: float = 1.0
    persistence_ref_m: float = 3.0
    weights: dict[str, float] = field(default_factory=lambda: dict.fromkeys(FACTORS, 1.0))
    combine: str = "prob_or"

    def __post_init__(self) -> None:
        if not (self.spacing_ref_m > 0 and self.persistence_ref_m > 0):
            raise ConfigError(
                f"susceptibility: spacing_ref_m={self.spacing_ref_m} and persistence_ref_m={self.persistence_ref_m} "
                "must be positive lengths [m]"
            )
        if self.combine not in COMBINE_MODES:
            raise ConfigError(f"susceptibility: combine={self.combine!r} must be one of {COMBINE_MODES}")
        unknown = set(self.weights) - set(FACTORS)
        if unknown:
            raise ConfigError(f"susceptibility: unknown weight(s) {sorted(unknown)}; known factors: {FACTORS}")
        for k, v in self.weights.items():
            if not (np.isfinite(v) and v >= 0):
                raise ConfigError(f"susceptibility: weight {k}={v} must be a finite number ≥ 0")

    def weight(self, name: str) -> float:
        return float(self.weights.get(name, 1.0))


def mechanism_factors(mechanism: str) -> tuple[str, ...]:
    """Names of the factors the index of ``mechanism`` uses."""
    base = ("spacing", "persistence", "incidence", "slope_angle")
    return base + ("wedge_angle",) if mechanism == "wedge" else base


def spacing_factor(spacing_m: ArrayLike, ref_m: float) -> NDArray[np.float64]:
    """F_S = ref / (ref + s) ∈ (0, 1]."""
    s = np.asarray(spacing_m, dtype=np.float64)
    return ref_m / (ref_m + s)


def persistence_factor(persistence_m: ArrayLike, ref_m: float) -> NDArray[np.float64]:
    """F_P = p / (p + ref) ∈ [0, 1)."""
    p = np.asarray(persistence_m, dtype=np.float64)
    return p / (p + ref_m)


def combo_constants(
    mechanism: str, geom: SetGeometry, sp: SusceptibilityParams
) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """Per set / pair: the point-independent part of the index, release lines (K, 3), incidence exponent.

    ``s_k(P) = const_k · F_I(P)^exponent``.
    """
    names = mechanism_factors(mechanism)
    wsum = sum(sp.weight(n) for n in names)
    if wsum <= 0:
        raise ConfigError(f"susceptibility: the weights of the {mechanism} factors {names} sum to 0")
    spacing = np.array([s.spacing_m for s in geom.sets])
    persistence = np.array([s.persistence_m for s in geom.sets])
    fs = spacing_factor(spacing, sp.spacing_ref_m)
    fp = persistence_factor(persistence, sp.persistence_ref_m)
    if mechanism == "wedge":
        i, j = geom.pairs[:, 0], geom.pairs[:, 1]
        fs = np.sqrt(fs[i] * fs[j])
        fp = np.sqrt(fp[i] * fp[j])
        fb = np.sin(np.radians(geom.pair_plunge))
        fw = np.sin(np.radians(geom.pair_angle))
        lines = geom.axis_vectors
    else:
        fb = np.sin(np.radians(geom.dip))
        fw = np.ones_like(fb)
        lines = geom.dip_vectors if mechanism == "planar" else geom.poles
    const = (
        np.power(fs, sp.weight("spacing") / wsum)
        * np.power(fp, sp.weight("persistence") / wsum)
        * np.power(np.clip(fb, 0.0, 1.0), sp.weight("slope_angle") / wsum)
    )
    if mechanism == "wedge":
        const = const * np.power(np.clip(fw, 0.0, 1.0), sp.weight("wedge_angle") / wsum)
    return const, lines, sp.weight("incidence") / wsum


def combine(s: NDArray[np.float64], feasible: NDArray[np.bool_], mode: str) -> NDArray[np.float64]:
    """Combined index (N,) of the feasible entries of s (N, K): ``prob_or`` 1 − Π(1 − s_k) or ``max``."""
    sf = np.where(feasible, s, 0.0)
    if sf.shape[1] == 0:
        return np.zeros(sf.shape[0])
    if mode == "max":
        return np.asarray(sf.max(axis=1), dtype=np.float64)
    return np.asarray(1.0 - np.prod(1.0 - sf, axis=1), dtype=np.float64)


def pack_bits(flags: NDArray[np.bool_]) -> NDArray[np.uint64]:
    """(N, K ≤ 64) bool → (N,) uint64 with bit k set where ``flags[:, k]``."""
    n, _k = flags.shape
    packed = np.packbits(flags, axis=1, bitorder="little")  # (N, ceil(K/8)) uint8
    buf = np.zeros((n, 8), dtype=np.uint8)
    buf[:, : packed.shape[1]] = packed
    return buf.view("<u8").reshape(n).astype(np.uint64)


@dataclass
class MechanismResult:
    """Per-point result of one mechanism over N points and K sets / pairs."""

    name: str
    combo_ids: list[str]
    feasible: NDArray[np.bool_]  # (N,) any set / pair feasible
    index: NDArray[np.float64]  # (N,) combined index, 0 where not feasible
    dominant: NDArray[np.int16]  # (N,) index of the most susceptible feasible set / pair, -1 none
    bits: NDArray[np.uint64]  # (N,) bit k set when set / pair k is feasible
    count: NDArray[np.int64]  # (K,) feasible points per set / pair
    area_m2: NDArray[np.float64]  # (K,) feasible area per set / pair (point_area summed)
    feasible_area_m2: float = 0.0


@dataclass
class KinematicResult:
    """Output of :func:`analyse`: slope orientation and the three mechanisms."""

    slope_dip: NDArray[np.float64]
    slope_dipdir: NDArray[np.float64]
    overhang: NDArray[np.bool_]
    mechanisms: dict[str, MechanismResult]
    total_area_m2: float
    overhang_area_m2: float


_FEASIBLE: dict[str, Callable[..., NDArray[np.bool_]]] = {
    "planar": planar_feasible,
    "wedge": wedge_feasible,
    "toppling": toppling_feasible,
}


def _unit_normals(n: NDArray[Any], a: int, b: int) -> NDArray[np.float64]:
    """Points ``a``…``b - 1`` of the normals, normalised; :class:`ConfigError` for zero or non-finite ones."""
    nc = np.asarray(n[a:b], dtype=np.float64)
    norm = np.linalg.norm(nc, axis=1)
    if not np.all(np.isfinite(norm)) or np.any(norm < 1e-12):
        bad = int(np.count_nonzero(~np.isfinite(norm) | (norm < 1e-12)))
        raise ConfigError(
            f"kinematics: {bad} normals in points {a}–{b - 1} are zero or not finite; clean the cloud's normals"
        )
    return np.asarray(nc / norm[:, None], dtype=np.float64)


def _score_chunk(
    r: MechanismResult,
    a: int,
    b: int,
    feas: NDArray[np.bool_],
    nc: NDArray[np.float64],
    consts: tuple[NDArray[np.float64], NDArray[np.float64], float],
    mode: str,
    area: NDArray[np.float64] | None,
) -> None:
    """Write one chunk's feasibility, index, dominant combination, bits, counts and areas into ``r``.

    ``area`` is None for unit areas (the areas are then the counts, filled in by :func:`analyse`).
    """
    const, lines, expo = consts
    anyf = feas.any(axis=1)
    rows = np.flatnonzero(anyf)
    r.feasible[a:b] = anyf
    if rows.size:  # the index only where something is feasible
        f = feas[rows]
        inc = np.clip(nc[rows] @ lines.T, 0.0, 1.0)
        s = np.zeros_like(inc)
        np.power(inc, expo, out=s, where=f)
        s *= const[None, :]
        r.index[a + rows] = combine(s, f, mode)
        r.dominant[a + rows] = np.argmax(np.where(f, s, -1.0), axis=1)
    r.bits[a:b] = pack_bits(feas)
    r.count += np.count_nonzero(feas, axis=0)
    if area is None:
        r.feasible_area_m2 += float(rows.size)
    else:
        r.area_m2 += area @ feas
        r.feasible_area_m2 += float(area[anyf].sum())


def analyse(
    normals_out: ArrayLike,
    geom: SetGeometry,
    kparams: KinematicParams | None = None,
    sparams: SusceptibilityParams | None = None,
    point_area_m2: ArrayLike | None = None,
    chunk: int = 131072,
    progress: bool = False,
) -> KinematicResult:
    """Kinematic tests and susceptibility index for every point, processed in chunks of ``chunk`` points.

    ``normals_out`` (N, 3): unit outward normals in the slope frame (they are
    normalised here); ``point_area_m2`` (N,): surface area each point stands
    for [m²] (default 1 per point, so "area" becomes point counts).  Memory
    grows with ``chunk × (sets + pairs)`` on top of the (N,) outputs.
    """
    kparams = kparams or KinematicParams()
    sparams = sparams or SusceptibilityParams()
    n = np.asarray(normals_out)
    if n.ndim != 2 or n.shape[1] != 3:
        raise ConfigError(f"kinematics: normals must be (N, 3), got shape {n.shape}")
    npts = len(n)
    area = np.ones(npts) if point_area_m2 is None else np.asarray(point_area_m2, dtype=np.float64).reshape(-1)
    if len(area) != npts:
        raise ConfigError(f"kinematics: point_area_m2 has {len(area)} entries for {npts} points")
    ncombo = {"planar": len(geom.sets), "toppling": len(geom.sets), "wedge": len(geom.pairs)}
    if max(ncombo.values()) > MAX_COMBOS:
        raise ConfigError(
            f"kinematics: {len(geom.sets)} joint sets give {len(geom.pairs)} pairs; at most {MAX_COMBOS} "
            "fit the per-point bit mask — keep the main sets only (≤ 11)"
        )
    ids = {"planar": [s.id for s in geom.sets], "toppling": [s.id for s in geom.sets], "wedge": geom.pair_ids}
    dip = np.empty(npts)
    dd = np.empty(npts)
    oh = np.empty(npts, dtype=bool)
    res = {
        m: MechanismResult(
            name=m,
            combo_ids=ids[m],
            feasible=np.zeros(npts, dtype=bool),
            index=np.zeros(npts),
            dominant=np.full(npts, -1, dtype=np.int16),
            bits=np.zeros(npts, dtype=np.uint64),
            count=np.zeros(ncombo[m], dtype=np.int64),
            area_m2=np.zeros(ncombo[m]),
        )
        for m in MECHANISMS
    }
    consts = {m: combo_constants(m, geom, sparams) for m in MECHANISMS}
    starts = range(0, npts, max(1, int(chunk)))
    if progress:
        starts = tqdm(starts, desc="kinematics", unit="chunk")
    for a in starts:
        b = min(a + int(chunk), npts)
        nc = _unit_normals(n, a, b)
        cdip, cdd, coh = slope_orientation(nc)
        dip[a:b], dd[a:b], oh[a:b] = cdip, cdd, coh
        diffs = {"planar": set_dipdir_diff(cdd, geom), "wedge": pair_trend_diff(cdd, geom)}
        diffs["toppling"] = diffs["planar"]
        for m in MECHANISMS:
            if ncombo[m] == 0:
                continue
            feas = _FEASIBLE[m](cdip, cdd, coh, geom, kparams, diff=diffs[m])
            chunk_area = None if point_area_m2 is None else area[a:b]
            _score_chunk(res[m], a, b, feas, nc, consts[m], sparams.combine, chunk_area)
    if point_area_m2 is None:
        for r in res.values():
            r.area_m2 = r.count.astype(np.float64)
    return KinematicResult(
        slope_dip=dip,
        slope_dipdir=dd,
        overhang=oh,
        mechanisms=res,
        total_area_m2=float(area.sum()),
        overhang_area_m2=float(area[oh].sum()),
    )
