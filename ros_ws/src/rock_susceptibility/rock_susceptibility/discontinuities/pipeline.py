"""The DSE pipeline (paper §2.2): local planes → sets on the stereonet → DBSCAN planes → set statistics.

``run_pipeline(cloud, config)`` is pure (no file output); :mod:`.outputs` writes the results.
Defaults follow Riquelme et al. (2014) as listed in DESIGN.md §4 and are documented, with units, in
``config/discontinuities.yaml``.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from rock_geometry.errors import ConfigError

from ..cloud_io import PointCloudData, require_surface, subsample_indices
from .kde import BinnedPoles
from .local_planes import LocalPlanes, coarse_normal_field, global_outward, local_planes
from .planes import Plane, absorb_border_points, cluster_set_planes, spacing_full, spacing_nonpersistent
from .sets import (
    SetDetection,
    SetSupport,
    assign_to_sets,
    detect_sets,
    fisher_k,
    fit_axial_mixture,
    merge_close_sets,
    set_orientation,
    set_support,
)

STAGES = ("subsample", "local_planes", "sets", "planes", "statistics")


@dataclass
class DiscontinuityConfig:
    """Parameters of the pipeline (see ``config/discontinuities.yaml`` for the documented defaults).

    Set validation (automatic mode only; skipped when ``n_sets`` or ``seeds`` is given), see
    :func:`.sets.set_support`: a density peak becomes a joint set only if its structural planes show

    - ``set_min_effective_planes`` (4.0): effective number of planes (Σn)²/Σn² at least this — a peak held by
      one or two facets (a side wing, the crest, one big fracture) is a surface, not a set; 0 disables;
    - parallel family: of its planes with ≥ ``spacing_min_points`` points and a normal within
      ``set_parallel_window_deg`` (20°) of the axis, the largest group mutually parallel within
      ``set_parallel_cone_deg`` (5°) of one of them holds at least ``set_min_parallel_planes`` (5) distinct planes
      (offsets more than ``spacing_coplanar_m`` apart),
      ``set_min_parallel_share`` (0.35) of them by number and ``set_min_parallel_point_share`` (0.28) of their
      points — planes oriented each on its own (block-closing fractures) pile up into density peaks too, but
      few of them are parallel, or the parallel ones are crumbs; a threshold of 0 disables its test;
    - ``set_min_concentrated_share`` (0 = off): at least this share of the points of those planes on planes
      whose own normal is within ``set_plane_cone_deg`` (10°) of the set axis (the earlier criterion; it
      passes scatters whose density peak sits on their biggest planes and rejects true sets that share their
      cone with slope-face pieces).

    Rejected peaks stay competitors in the assignment (their points are unassigned, not given to a
    neighbouring set) and are reported in ``DiscontinuityResult.rejected_sets``.

    Face-parallel sets: ``slope_face_shoulder_deg`` (0 = off) looks for sets hidden in the slope face's pole
    cluster (an asymmetric excess of the density about the large-scale face direction, see
    :func:`.sets.face_shoulder_modes`) up to this angle from the face; off by default because on the synthetic
    sites it finds the face-parallel J1 of seeds 2 and 3 but 2.6-3.5° off in dip, and it adds a slope-face
    "set" on seeds 2 and 5 (measured figures in ``test/test_disc_site.py``).

    Structural planes (beyond DSE, off by default; measured figures in ``test/test_disc_site.py``; the
    suggested settings are split 2.0, merge 1.5, absorb 1: they raise the synthetic sites' dominant-plane
    counts but cut the committed demo site's from 9 to 7 and its tracking template from 51 to 10 edges):

    - ``split_rms_ratio``: a DBSCAN cluster of ≥ ``spacing_min_points`` points whose rms about its own
      plane exceeds this multiple of the set's median cluster rms is split into planar pieces
      (:func:`.planes.split_nonplanar`) — DBSCAN chains adjacent block faces of one set a few degrees apart;
    - ``merge_rms_ratio``: co-planar clusters (set-axis test) merge only if their union fits one plane
      with an rms at most this multiple of their pooled own-plane rms;
    - ``absorb_iterations`` / ``absorb_rms_k`` (2.5): border completion
      (:func:`.planes.absorb_border_points`): points on no plane and outside the slope-face cluster within
      one DBSCAN eps of a plane join it when within ``absorb_rms_k`` × its rms of its plane (the k-NN
      neighbourhoods of border points reach across the edge, so planes lose a border band); the absorbed
      points also join the plane's set (its points, share and Fisher K include them).

    In automatic mode the set validation judges the planes without the split and own-plane merge (its
    thresholds were chosen on those; the split cuts fracture scatters into more parallel pieces), and the
    accepted sets are clustered again with them.  0 (or null) turns each of the three off (DSE planes).

    Spacing: ``spacing_coplanar_m`` (0.05 m) — planes of one set whose offsets along the set axis differ by
    less than this are one physical plane split by DBSCAN (holes, roughness) and are taken together before
    the gaps are measured.
    """

    # input
    subsample_m: float | None = 0.02
    subsample_method: str = "min_distance"
    subsample_only_denser: bool = True
    # (i) local planes
    k: int = 30
    eta_max: float = 0.2
    outward_hint: list[float] | None = None
    coarse_radius_m: float | None = None
    # (ii) sets
    kde_kappa: float = 400.0
    kde_grid_points: int = 12000
    min_separation_deg: float = 15.0
    max_sets: int = 10
    min_share: float = 0.005
    cone_deg: float = 30.0
    refine_cone_deg: float = 10.0
    orientation_eta_quantile: float = 0.5
    mixture_kappa: float = 200.0
    slope_face: bool = True
    slope_face_max_deg: float = 8.0
    slope_exclusion_deg: float = 5.0
    slope_face_shoulder_deg: float = 0.0
    slope_face_shoulder_excess: float = 0.5
    n_sets: int | None = None
    seeds: list[list[float]] | None = None
    # (iii) planes
    dbscan_eps_m: float | None = None
    dbscan_eps_k: int = 4
    dbscan_eps_n_std: float = 2.0
    dbscan_min_pts: int = 4
    dbscan_normal_scale: float = 3.0
    min_cluster_points: int = 10
    merge_k: float = 2.0
    merge_gap_m: float | None = None
    merge_gap_eps: float | None = 6.0
    merge_rms_ratio: float | None = None
    split_rms_ratio: float | None = None
    absorb_iterations: int = 0
    absorb_rms_k: float = 2.5
    # dominant planes / statistics
    dominant_min_points: int = 1500
    dominant_min_area_m2: float | None = None
    spacing_min_points: int = 100
    spacing_mode: str = "full"
    spacing_coplanar_m: float = 0.05
    # set validation (automatic mode): a density peak is a joint set only with structural support
    set_min_effective_planes: float = 4.0
    set_plane_cone_deg: float = 10.0
    set_min_concentrated_share: float = 0.0
    set_parallel_cone_deg: float = 5.0
    set_parallel_window_deg: float = 20.0
    set_min_parallel_planes: int = 5
    set_min_parallel_share: float = 0.35
    set_min_parallel_point_share: float = 0.28
    seed: int = 0

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None, source: str = "config") -> DiscontinuityConfig:
        """Config from a mapping; unknown keys and bad values raise :class:`ConfigError` naming ``source``."""
        d = dict(d or {})
        if "discontinuities" in d and isinstance(d["discontinuities"], dict):
            d = dict(d["discontinuities"])
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ConfigError(f"{source}: unknown discontinuity parameter(s) {unknown}; known: {sorted(names)}")
        cfg = cls(**d)
        cfg.validate(source)
        return cfg

    @classmethod
    def from_yaml(cls, path: str | Path) -> DiscontinuityConfig:
        try:
            data = yaml.safe_load(Path(path).read_text()) or {}
        except (OSError, yaml.YAMLError) as exc:
            raise ConfigError(f"{path}: cannot read YAML config ({exc})") from exc
        if not isinstance(data, dict):
            raise ConfigError(f"{path}: expected a mapping of parameters, got {type(data).__name__}")
        return cls.from_dict(data, str(path))

    def validate(self, source: str = "config") -> None:
        def bad(name: str, why: str) -> ConfigError:
            return ConfigError(f"{source}: {name}={getattr(self, name)!r} {why}")

        if self.k < 3:
            raise bad("k", "must be ≥ 3")
        if not 0 < self.eta_max <= 1 / 3 + 1e-9:
            raise bad("eta_max", "must be in (0, 1/3]")
        if self.kde_kappa <= 0:
            raise bad("kde_kappa", "must be > 0")
        if not 0 < self.cone_deg <= 90:
            raise bad("cone_deg", "must be in (0, 90]")
        if not 0 <= self.min_share < 1:
            raise bad("min_share", "must be in [0, 1)")
        if self.max_sets < 1:
            raise bad("max_sets", "must be ≥ 1")
        if self.n_sets is not None and self.n_sets < 1:
            raise bad("n_sets", "must be ≥ 1 or null")
        if self.dbscan_eps_m is not None and self.dbscan_eps_m <= 0:
            raise bad("dbscan_eps_m", "must be > 0 or null (auto)")
        if self.dbscan_min_pts < 1:
            raise bad("dbscan_min_pts", "must be ≥ 1")
        if not 0 <= self.slope_face_shoulder_deg <= 45:
            raise bad("slope_face_shoulder_deg", "must be in [0, 45] (0 = no search for face-parallel sets)")
        if not 0 < self.slope_face_shoulder_excess <= 1:
            raise bad("slope_face_shoulder_excess", "must be in (0, 1]")
        if self.set_min_effective_planes < 0:
            raise bad("set_min_effective_planes", "must be ≥ 0 (0 = no repetition test)")
        if not 0 < self.set_plane_cone_deg <= 90:
            raise bad("set_plane_cone_deg", "must be in (0, 90]")
        if not 0 <= self.set_min_concentrated_share <= 1:
            raise bad("set_min_concentrated_share", "must be in [0, 1] (0 = no concentration test)")
        if not 0 < self.set_parallel_cone_deg <= 90:
            raise bad("set_parallel_cone_deg", "must be in (0, 90]")
        if not 0 < self.set_parallel_window_deg <= 90:
            raise bad("set_parallel_window_deg", "must be in (0, 90]")
        if self.set_min_parallel_planes < 0:
            raise bad("set_min_parallel_planes", "must be ≥ 0 (0 = no minimum group size)")
        if not 0 <= self.set_min_parallel_share <= 1:
            raise bad("set_min_parallel_share", "must be in [0, 1] (0 = no share-by-number test)")
        if not 0 <= self.set_min_parallel_point_share <= 1:
            raise bad("set_min_parallel_point_share", "must be in [0, 1] (0 = no share-by-points test)")
        if self.merge_rms_ratio is not None and not (self.merge_rms_ratio == 0 or self.merge_rms_ratio >= 1):
            raise bad(
                "merge_rms_ratio", "must be >= 1 (union rms / pooled rms), or 0 / null for the set-axis test only"
            )
        if self.split_rms_ratio is not None and not (self.split_rms_ratio == 0 or self.split_rms_ratio >= 1):
            raise bad("split_rms_ratio", "must be >= 1 (cluster rms / median cluster rms), or 0 / null for no split")
        if self.absorb_iterations < 0:
            raise bad("absorb_iterations", "must be >= 0 (0 = no border completion)")
        if self.absorb_rms_k <= 0:
            raise bad("absorb_rms_k", "must be > 0 (multiple of a plane's rms residual)")
        if self.spacing_coplanar_m < 0:
            raise bad("spacing_coplanar_m", "must be ≥ 0")
        if self.spacing_mode not in ("full", "nonpersistent"):
            raise bad("spacing_mode", "must be 'full' or 'nonpersistent'")
        if self.subsample_m is not None and not (math.isfinite(self.subsample_m) and self.subsample_m > 0):
            raise bad("subsample_m", "must be a finite number > 0 or null")
        if self.seeds is not None:
            for s in self.seeds:
                if len(s) != 2:
                    raise bad("seeds", "must be a list of [dip_deg, dip_direction_deg] pairs")
                if not (0 <= s[0] <= 90 and 0 <= s[1] <= 360):
                    raise bad("seeds", f"has {s[0]:g}/{s[1]:g}: dip must be within 0-90 and dip direction 0-360 deg")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass
class JointSet:
    """Statistics of one joint set (J1…)."""

    id: str
    axis: NDArray[np.float64]
    dip_deg: float
    dip_direction_deg: float
    fisher_k: float
    share: float
    points: int
    spacing_m: float
    spacing_full_m: float
    spacing_full_median_m: float
    spacing_nonpersistent_m: float
    persistence_m: float
    persistence_dip_m: float
    persistence_strike_m: float
    planes: int
    dominant_planes: int
    peak_density_mud: float


@dataclass
class DiscontinuityResult:
    """Everything the pipeline computed (slope frame, metres; ``origin`` is the georeferenced offset)."""

    cloud: PointCloudData
    local: LocalPlanes
    set_labels: NDArray[np.int32]
    plane_labels: NDArray[np.int32]
    joint_sets: list[JointSet]
    planes: list[Plane]
    detection: SetDetection
    config: DiscontinuityConfig
    slope_face_mask: NDArray[np.bool_] | None = None
    timings_s: dict[str, float] = field(default_factory=dict)
    eps_m: dict[str, float] = field(default_factory=dict)
    rejected_sets: list[dict[str, Any]] = field(default_factory=list)

    @property
    def origin(self) -> NDArray[np.float64]:
        return self.cloud.origin


Progress = Callable[[str], None]


def estimate_spacing(xyz: NDArray, seed: int = 0, sample: int = 5_000) -> float:
    """Median nearest-neighbour spacing [m] of a cloud, from a seeded random sample of query points."""
    from scipy.spatial import cKDTree

    n = len(xyz)
    if n < 3:
        return float("inf")
    q = xyz if n <= sample else xyz[np.random.default_rng(seed).choice(n, sample, replace=False)]
    d, _ = cKDTree(xyz, balanced_tree=False, compact_nodes=False).query(q, k=2, workers=2)
    return float(np.median(d[:, 1]))


def large_scale_face_axis(xyz: NDArray, outward: NDArray, coarse_radius_m: float | None, kappa: float) -> NDArray:
    """Direction of the main slope face from the large-scale surface alone: the density mode (mean shift from
    ``outward``) of the coarse surface normals (:func:`.local_planes.coarse_normal_field`, radius as in
    :func:`.local_planes.local_planes`), which joints and block faces a few decimetres across do not tilt.

    Args:
        xyz: (N, 3) cloud [m]; ``outward`` (3,) the global outward direction; ``kappa`` the KDE concentration.
    """
    pts = np.asarray(xyz, dtype=np.float64)
    if coarse_radius_m is None:
        coarse_radius_m = max(1.0, 0.08 * float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0))))
    coarse, _ = coarse_normal_field(pts, outward, float(coarse_radius_m))
    step = max(1, len(coarse) // 200_000)
    return BinnedPoles(coarse[::step]).mean_shift(np.asarray(outward, dtype=np.float64), kappa, 10.0)


def _rejected_entry(axis: NDArray, sup: SetSupport, points: int, n_total: int) -> dict[str, Any]:
    dip, dd = set_orientation(axis)
    return {
        "dip_deg": round(dip, 3),
        "dip_direction_deg": round(dd, 3),
        "share": round(points / max(n_total, 1), 6),
        "effective_planes": round(sup.effective_planes, 3),
        "concentrated_share": round(sup.concentrated_share, 4),
        "parallel_planes": sup.parallel_planes,
        "parallel_share": round(sup.parallel_share, 4),
        "parallel_point_share": round(sup.parallel_point_share, 4),
        "reason": sup.reason,
    }


def _renumber_sets(
    keep: list[int],
    det: SetDetection,
    set_labels: NDArray[np.int32],
    planes: list[Plane],
    eps_used: dict[int, float],
    dbscan_cache: dict[int, dict[str, Any]],
) -> tuple[NDArray[np.int32], list[Plane], dict[int, float], dict[int, dict[str, Any]]]:
    """Sets ``keep[0], keep[1], …`` become sets 0, 1, …; the others are dropped (their points get label -1,
    their planes go). Updates ``det`` in place and returns the renumbered labels, planes and per-set books."""
    remap = np.full(len(det.axes) + 1, -1, dtype=np.int32)  # last slot: label -1 stays -1
    remap[keep] = np.arange(len(keep), dtype=np.int32)
    planes = [p for p in planes if remap[p.set_index] >= 0]
    for p in planes:
        p.set_index = int(remap[p.set_index])
    det.axes = det.axes[keep]
    det.peak_density = det.peak_density[keep] if len(det.peak_density) else det.peak_density
    return (
        remap[set_labels],
        planes,
        {int(remap[k]): v for k, v in eps_used.items() if remap[k] >= 0},
        {int(remap[k]): v for k, v in dbscan_cache.items() if remap[k] >= 0},
    )


def run_pipeline(
    cloud: PointCloudData, config: DiscontinuityConfig | None = None, progress: Progress | None = None
) -> DiscontinuityResult:
    """Run the DSE pipeline on a cloud.

    Args:
        cloud: input cloud (local coordinates, metres).
        config: parameters (defaults if None).
        progress: optional callback called with the name of each finished stage (for progress bars).

    Returns:
        :class:`DiscontinuityResult`; set ids are J1… by decreasing share, plane ids P1… by decreasing size.
    """
    cfg = config or DiscontinuityConfig()
    cfg.validate()
    timings: dict[str, float] = {}
    tick = time.perf_counter()

    def done(stage: str) -> None:
        nonlocal tick
        now = time.perf_counter()
        timings[stage] = now - tick
        tick = now
        if progress is not None:
            progress(stage)

    if len(cloud) < cfg.k + 1:
        raise ConfigError(f"{cloud.path or 'cloud'}: {len(cloud)} points, need more than k={cfg.k}")
    require_surface(cloud)  # collinear or single-position clouds: an error, not an invented slope face
    if cfg.subsample_m and (not cfg.subsample_only_denser or estimate_spacing(cloud.xyz, cfg.seed) < cfg.subsample_m):
        cloud = cloud.select(subsample_indices(cloud.xyz, cfg.subsample_m, cfg.subsample_method))
    done("subsample")

    hint = None if cfg.outward_hint is None else np.asarray(cfg.outward_hint, dtype=np.float64)
    lp = local_planes(cloud.xyz, cfg.k, cfg.eta_max, hint, coarse_radius=cfg.coarse_radius_m)
    done("local_planes")

    cop = np.flatnonzero(lp.coplanar)
    ncop = lp.normal[cop]
    # orientation statistics from the flattest part of the coplanar points (edges and rough spots have the
    # largest η and the most biased normals)
    best = cop[lp.eta[cop] <= np.quantile(lp.eta[cop], cfg.orientation_eta_quantile)] if len(cop) else cop
    slope_axis = global_outward(cloud.xyz, hint) if cfg.slope_face else None
    face_axis = (
        large_scale_face_axis(cloud.xyz, slope_axis, cfg.coarse_radius_m, cfg.kde_kappa)
        if slope_axis is not None and cfg.slope_face_shoulder_deg > 0
        else None
    )
    det = detect_sets(
        lp.normal[best],
        kappa=cfg.kde_kappa,
        grid_points=cfg.kde_grid_points,
        min_separation_deg=cfg.min_separation_deg,
        max_sets=cfg.max_sets,
        min_share=cfg.min_share,
        cone_deg=cfg.cone_deg,
        n_sets=cfg.n_sets,
        seeds=[(float(a), float(b)) for a, b in cfg.seeds] if cfg.seeds else None,
        refine_cone_deg=cfg.refine_cone_deg,
        slope_axis=slope_axis,
        slope_face_max_deg=cfg.slope_face_max_deg,
        slope_exclusion_deg=cfg.slope_exclusion_deg,
        face_shoulder_deg=cfg.slope_face_shoulder_deg,
        face_shoulder_min_excess=cfg.slope_face_shoulder_excess,
        face_axis=face_axis,
    )
    # set axes: EM of an axial vMF mixture (sets + slope face + uniform background) started at the modes
    init = det.axes if det.slope_face is None else np.vstack([det.axes, det.slope_face[None, :]])
    mix = (
        fit_axial_mixture(lp.normal[best], init, kappa_init=cfg.mixture_kappa, fixed_kappa=True, seed=cfg.seed)
        if len(init)
        else None
    )
    if mix is not None:
        det.axes = mix.axes[: len(det.axes)]
        if det.slope_face is not None:
            det.slope_face = mix.axes[len(det.axes)]
    if cfg.n_sets is None and not cfg.seeds and len(det.axes) > 1:
        # the fit may pull two peaks closer than the separation they were picked at: one set, not two
        n_fitted = len(det.axes)
        det.axes, groups = merge_close_sets(
            lp.normal[best], det.axes, cfg.min_separation_deg,
            None if det.slope_face is None else det.slope_face[None, :], cfg.cone_deg,
        )  # fmt: skip
        if len(groups) < n_fitted:  # (the sets are put in order of share at the end)
            det.peak_density = det.binned.density(det.axes, cfg.kde_kappa)
    competitors = det.axes if det.slope_face is None else np.vstack([det.axes, det.slope_face[None, :]])
    lab_cop = assign_to_sets(ncop, competitors, cfg.cone_deg)
    slope_mask = np.zeros(len(cloud), dtype=bool)
    slope_mask[cop] = lab_cop == len(det.axes)
    lab_cop[lab_cop == len(det.axes)] = -1
    set_labels = np.full(len(cloud), -1, dtype=np.int32)
    set_labels[cop] = lab_cop
    done("sets")

    refine = bool(cfg.merge_rms_ratio) or bool(cfg.split_rms_ratio)
    validate = cfg.n_sets is None and not cfg.seeds

    dbscan_cache: dict[int, dict[str, Any]] = {}  # per set: eps and DBSCAN labels, reused by the re-clustering

    def cluster(s: int, own_planes: bool) -> tuple[list[Plane], float]:
        """Structural planes of set ``s``; ``own_planes`` adds the split / own-plane merge tests."""
        idx = np.flatnonzero(set_labels == s)
        if len(idx) == 0:
            return [], float("nan")
        return cluster_set_planes(
            cloud.xyz[idx],
            lp.normal[idx].astype(np.float64),
            idx,
            det.axes[s],
            s,
            eps=cfg.dbscan_eps_m,
            eps_k=cfg.dbscan_eps_k,
            eps_n_std=cfg.dbscan_eps_n_std,
            min_pts=cfg.dbscan_min_pts,
            normal_scale=cfg.dbscan_normal_scale,
            min_cluster_points=cfg.min_cluster_points,
            merge_k=cfg.merge_k,
            merge_gap_m=cfg.merge_gap_m,
            merge_gap_eps=cfg.merge_gap_eps,
            merge_rms_ratio=cfg.merge_rms_ratio if own_planes else None,
            split_rms_ratio=cfg.split_rms_ratio if own_planes else None,
            split_min_points=cfg.spacing_min_points,
            cache=dbscan_cache.setdefault(s, {}),
        )

    # set validation judges the DSE planes (set-axis merge only; its thresholds were chosen on them): the
    # split / own-plane merge also cuts fracture scatters into more, more parallel pieces
    planes: list[Plane] = []
    eps_used: dict[int, float] = {}
    for s in range(len(det.axes)):
        pl, eps = cluster(s, own_planes=not validate)
        if np.any(set_labels == s):
            eps_used[s] = eps
        planes.extend(pl)
    rejected: list[dict[str, Any]] = []
    if validate:
        keep: list[int] = []
        for s in range(len(det.axes)):
            spl = [p for p in planes if p.set_index == s]
            sup = set_support(
                np.array([p.points for p in spl], dtype=np.float64),
                np.array([p.normal for p in spl], dtype=np.float64).reshape(-1, 3),
                det.axes[s],
                min_effective_planes=cfg.set_min_effective_planes,
                plane_cone_deg=cfg.set_plane_cone_deg,
                min_concentrated_share=cfg.set_min_concentrated_share,
                min_plane_points=cfg.spacing_min_points,
                parallel_cone_deg=cfg.set_parallel_cone_deg,
                parallel_window_deg=cfg.set_parallel_window_deg,
                min_parallel_planes=cfg.set_min_parallel_planes,
                min_parallel_share=cfg.set_min_parallel_share,
                min_parallel_point_share=cfg.set_min_parallel_point_share,
                plane_centroids=np.array([p.centroid for p in spl], dtype=np.float64).reshape(-1, 3),
                coplanar_m=cfg.spacing_coplanar_m,
            )
            if sup.accepted:
                keep.append(s)
            else:
                rejected.append(_rejected_entry(det.axes[s], sup, int(np.sum(set_labels == s)), len(cloud)))
        if len(keep) < len(det.axes):
            set_labels, planes, eps_used, dbscan_cache = _renumber_sets(
                keep, det, set_labels, planes, eps_used, dbscan_cache
            )
    if validate and refine:
        planes = []
        for s in range(len(det.axes)):
            planes.extend(cluster(s, own_planes=True)[0])
    if cfg.absorb_iterations > 0 and planes:
        # border completion: points on no plane and outside the slope-face cluster (the face meets the
        # face-parallel planes at a few degrees; taking its points would grow them into the face)
        free = ~slope_mask
        for p in planes:
            free[p.point_index] = False
        finite_eps = [v for v in eps_used.values() if np.isfinite(v)]
        if finite_eps:
            radius = float(np.median(finite_eps))
            absorb_border_points(
                cloud.xyz,
                lp.normal.astype(np.float64),
                planes,
                free,
                det.axes,
                radius,
                rms_k=cfg.absorb_rms_k,
                iterations=cfg.absorb_iterations,
            )
            for p in planes:
                set_labels[p.point_index] = p.set_index
    held = np.bincount(set_labels[set_labels >= 0], minlength=len(det.axes))
    by_share = [int(k) for k in np.argsort(-held, kind="stable")]
    if by_share != list(range(len(det.axes))):  # J1… by decreasing share of the points
        set_labels, planes, eps_used, dbscan_cache = _renumber_sets(
            by_share, det, set_labels, planes, eps_used, dbscan_cache
        )
    eps_named = {f"J{k + 1}": v for k, v in sorted(eps_used.items())}
    planes.sort(key=lambda p: (-p.points, p.set_index, p.d_m))
    plane_labels = np.full(len(cloud), -1, dtype=np.int32)
    for i, p in enumerate(planes):
        p.dominant = p.points >= cfg.dominant_min_points or (
            cfg.dominant_min_area_m2 is not None and p.area_m2 >= cfg.dominant_min_area_m2
        )
        plane_labels[p.point_index] = i
    done("planes")

    sets: list[JointSet] = []
    n_total = len(cloud)
    for s in range(len(det.axes)):
        idx = np.flatnonzero(set_labels == s)
        nrm = lp.normal[idx].astype(np.float64)
        axis = det.axes[s]
        dip, dd = set_orientation(axis)
        spl = [p for p in planes if p.set_index == s]
        big = [p for p in spl if p.points >= cfg.spacing_min_points]
        sp_mean, sp_med = spacing_full(big, cfg.spacing_coplanar_m)
        np_mean, _ = spacing_nonpersistent(big, cfg.spacing_coplanar_m)
        ed = np.array([p.extent_dip_m for p in spl]) if spl else np.zeros(0)
        es = np.array([p.extent_strike_m for p in spl]) if spl else np.zeros(0)
        pers = float(np.mean(np.maximum(ed, es))) if len(spl) else float("nan")
        sets.append(
            JointSet(
                id=f"J{s + 1}",
                axis=axis,
                dip_deg=dip,
                dip_direction_deg=dd,
                fisher_k=fisher_k(nrm, axis) if len(idx) > 1 else float("nan"),
                share=float(len(idx) / n_total),
                points=int(len(idx)),
                spacing_m=sp_med if cfg.spacing_mode == "full" else np_mean,
                spacing_full_m=sp_mean,
                spacing_full_median_m=sp_med,
                spacing_nonpersistent_m=np_mean,
                persistence_m=pers,
                persistence_dip_m=float(ed.mean()) if len(ed) else float("nan"),
                persistence_strike_m=float(es.mean()) if len(es) else float("nan"),
                planes=len(spl),
                dominant_planes=sum(p.dominant for p in spl),
                peak_density_mud=float(det.peak_density[s]) if s < len(det.peak_density) else float("nan"),
            )
        )
    done("statistics")
    return DiscontinuityResult(
        cloud=cloud,
        local=lp,
        set_labels=set_labels,
        plane_labels=plane_labels,
        joint_sets=sets,
        planes=planes,
        detection=det,
        config=cfg,
        slope_face_mask=slope_mask,
        timings_s=timings,
        eps_m=eps_named,
        rejected_sets=rejected,
    )
