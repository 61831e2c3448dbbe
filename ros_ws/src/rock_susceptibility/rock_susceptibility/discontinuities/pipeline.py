"""The DSE pipeline (paper §2.2) as named stages: subsample → local planes → sets → planes → statistics.

``run_pipeline(cloud, config)`` is pure (no file output) and runs the stages in order; each stage is a
function of the previous stages' results and can be run and tested on its own. :mod:`.outputs` writes the
results. Defaults follow Riquelme et al. (2014) as listed in DESIGN.md §4 and are documented, with units,
in ``config/discontinuities.yaml``.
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
from scipy.spatial import cKDTree

from rock_geometry.errors import ConfigError
from rock_susceptibility.cloud_io import PointCloudData, require_surface, subsample_indices
from rock_susceptibility.discontinuities.kde import BinnedPoles, axial_angle_deg
from rock_susceptibility.discontinuities.local_planes import (
    LocalPlanes,
    coarse_normal_field,
    global_outward,
    local_planes,
)
from rock_susceptibility.discontinuities.planes import (
    Plane,
    absorb_border_points,
    cluster_set_planes,
    creases_between_other_sets,
    edge_strips,
    exposure_points,
    narrow_set_planes,
    nearer_other_set,
    neighbourhood_radius,
    plane_width_m,
    set_spread_deg,
    spacing_full,
    spacing_nonpersistent,
    spacing_scanline,
)
from rock_susceptibility.discontinuities.sets import (
    SetDetection,
    SetSupport,
    assign_to_sets,
    detect_sets,
    fisher_k,
    fit_axial_mixture,
    merge_close_sets,
    merged_mode_entry,
    set_orientation,
    set_support,
)

STAGES = ("subsample", "local_planes", "sets", "planes", "statistics")
SPACING_MODES = ("scanline", "full", "nonpersistent")

Vec = NDArray[np.float64]


@dataclass
class ExperimentalConfig:
    """Off-by-default methods beyond DSE, measured on the synthetic sites (figures in ``discontinuities.yaml``).

    Each is off at its default; YAML key ``experimental``.

    Attributes:
        slope_face_shoulder_deg: search this far [deg] from the slope face for a face-parallel set that makes
            only a shoulder on the face's pole cluster (:func:`.sets.face_shoulder_modes`); 0 = off.
        slope_face_shoulder_excess: a shoulder node counts when its excess over its mirror image is at least
            this share of its density.
        split_rms_ratio: split a DBSCAN cluster whose own-plane rms exceeds this multiple of the set's median
            cluster rms (:func:`.planes.split_nonplanar`); 0 / None = off.
        merge_rms_ratio: co-planar clusters merge only if their union's rms is at most this multiple of their
            pooled own-plane rms; 0 / None = off.
        absorb_iterations: rounds of border completion (:func:`.planes.absorb_border_points`); 0 = off.
        absorb_rms_k: border points join a plane within this multiple of its rms residual.
    """

    slope_face_shoulder_deg: float = 0.0
    slope_face_shoulder_excess: float = 0.5
    split_rms_ratio: float | None = None
    merge_rms_ratio: float | None = None
    absorb_iterations: int = 0
    absorb_rms_k: float = 2.5

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None, source: str = "config") -> ExperimentalConfig:
        """Experimental group from a mapping; unknown keys raise :class:`ConfigError` naming ``source``."""
        if d is not None and not isinstance(d, dict):
            raise ConfigError(f"{source}: experimental must be a mapping, got {type(d).__name__}")
        d = dict(d or {})
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ConfigError(f"{source}: unknown experimental parameter(s) {unknown}; known: {sorted(names)}")
        return cls(**d)

    def validate(self, source: str = "config") -> None:
        """Raise :class:`ConfigError` naming ``source`` and the key for an out-of-range value."""

        def bad(name: str, why: str) -> ConfigError:
            return ConfigError(f"{source}: experimental.{name}={getattr(self, name)!r} {why}")

        if not 0 <= self.slope_face_shoulder_deg <= 45:
            raise bad("slope_face_shoulder_deg", "must be in [0, 45] (0 = no search for face-parallel sets)")
        if not 0 < self.slope_face_shoulder_excess <= 1:
            raise bad("slope_face_shoulder_excess", "must be in (0, 1]")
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


@dataclass
class DiscontinuityConfig:
    """Parameters of the pipeline; ``config/discontinuities.yaml`` documents each one with its unit.

    Set validation (automatic mode only; skipped when ``n_sets`` or ``seeds`` is given) accepts a density
    peak as a joint set only when its structural planes show repetition (``set_min_effective_planes``) and
    a parallel family (``set_parallel_*``, ``set_min_parallel_*``), see :func:`.sets.set_support`. Rejected
    peaks stay competitors in the assignment and are reported in ``DiscontinuityResult.rejected_sets``.
    Methods beyond DSE that are off by default sit in ``experimental`` (:class:`ExperimentalConfig`).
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
    slope_face_set_test: bool = True
    slope_face_single_plane_share: float = 0.8
    slope_exclusion_deg: float = 5.0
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
    chain_split_k: float | None = 2.5
    chain_split_parts: bool = True
    plane_merge_rms_ratio: float | None = 1.5
    plane_merge_each: bool = True
    # dominant planes / statistics
    dominant_min_points: int = 1500
    dominant_min_area_m2: float | None = None
    spacing_min_points: int = 100
    plane_exposure_k: float = 2.5
    spacing_mode: str = "scanline"
    spacing_coplanar_m: float = 0.05
    spacing_coplanar_deg: float = 2.0
    spacing_window_k: float = 3.0
    spacing_window_min_deg: float = 10.0
    spacing_strip_no_bridge: bool = True
    spacing_strip_width_k: float = 2.0
    spacing_strip_max_deg: float = 10.0
    spacing_strip_plane_k: float = 1.0
    spacing_crease_side_share: float = 0.25
    # set validation (automatic mode): a density peak is a joint set only with structural support
    set_min_effective_planes: float = 0.0
    set_parallel_cone_deg: float = 20.0
    set_parallel_window_deg: float = 20.0
    set_min_parallel_planes: int = 2
    set_min_parallel_share: float = 0.35
    set_min_parallel_point_share: float = 0.28
    set_axis_from_planes: bool = True
    seed: int = 0
    experimental: ExperimentalConfig = field(default_factory=ExperimentalConfig)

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
        if "experimental" in d:
            d["experimental"] = ExperimentalConfig.from_dict(d["experimental"], source)
        cfg = cls(**d)
        cfg.validate(source)
        return cfg

    @classmethod
    def from_yaml(cls, path: str | Path) -> DiscontinuityConfig:
        """Config from a YAML file (optionally under a ``discontinuities:`` key)."""
        try:
            data = yaml.safe_load(Path(path).read_text()) or {}
        except (OSError, yaml.YAMLError) as exc:
            raise ConfigError(f"{path}: cannot read YAML config ({exc})") from exc
        if not isinstance(data, dict):
            raise ConfigError(f"{path}: expected a mapping of parameters, got {type(data).__name__}")
        return cls.from_dict(data, str(path))

    def validate(self, source: str = "config") -> None:
        """Raise :class:`ConfigError` naming ``source`` and the key for an out-of-range value."""

        def bad(name: str, why: str) -> ConfigError:
            return ConfigError(f"{source}: {name}={getattr(self, name)!r} {why}")

        checks: list[tuple[str, bool, str]] = [
            ("k", self.k < 3, "must be ≥ 3"),
            ("eta_max", not 0 < self.eta_max <= 1 / 3 + 1e-9, "must be in (0, 1/3]"),
            ("kde_kappa", self.kde_kappa <= 0, "must be > 0"),
            ("cone_deg", not 0 < self.cone_deg <= 90, "must be in (0, 90]"),
            ("min_share", not 0 <= self.min_share < 1, "must be in [0, 1)"),
            ("max_sets", self.max_sets < 1, "must be ≥ 1"),
            ("n_sets", self.n_sets is not None and self.n_sets < 1, "must be ≥ 1 or null"),
            ("dbscan_eps_m", self.dbscan_eps_m is not None and self.dbscan_eps_m <= 0, "must be > 0 or null (auto)"),
            ("dbscan_min_pts", self.dbscan_min_pts < 1, "must be ≥ 1"),
            (
                "set_min_effective_planes",
                self.set_min_effective_planes < 0,
                "must be ≥ 0 (0 = no repetition test)",
            ),
            ("set_parallel_cone_deg", not 0 < self.set_parallel_cone_deg <= 90, "must be in (0, 90]"),
            ("set_parallel_window_deg", not 0 < self.set_parallel_window_deg <= 90, "must be in (0, 90]"),
            (
                "set_min_parallel_planes",
                self.set_min_parallel_planes < 0,
                "must be ≥ 0 (0 = no minimum group size)",
            ),
            (
                "set_min_parallel_share",
                not 0 <= self.set_min_parallel_share <= 1,
                "must be in [0, 1] (0 = no share-by-number test)",
            ),
            (
                "set_min_parallel_point_share",
                not 0 <= self.set_min_parallel_point_share <= 1,
                "must be in [0, 1] (0 = no share-by-points test)",
            ),
            ("spacing_coplanar_m", self.spacing_coplanar_m < 0, "must be ≥ 0"),
            (
                "chain_split_k",
                self.chain_split_k is not None and not (self.chain_split_k == 0 or self.chain_split_k >= 1),
                "must be >= 1 (RANSAC threshold / plane noise), or 0 / null for no split",
            ),
            (
                "plane_merge_rms_ratio",
                self.plane_merge_rms_ratio is not None
                and not (self.plane_merge_rms_ratio == 0 or self.plane_merge_rms_ratio >= 1),
                "must be >= 1 (union rms / pooled rms), or 0 / null for the set-axis test only (DSE)",
            ),
            (
                "spacing_mode",
                self.spacing_mode not in SPACING_MODES,
                f"must be one of {SPACING_MODES}",
            ),
            ("spacing_coplanar_deg", not 0 <= self.spacing_coplanar_deg < 45, "must be in [0, 45)"),
            ("spacing_crease_side_share", not 0 <= self.spacing_crease_side_share <= 1, "must be in [0, 1]"),
            (
                "spacing_window_k",
                not (math.isfinite(self.spacing_window_k) and self.spacing_window_k >= 0),
                "must be a finite number >= 0 (0 = off)",
            ),
            ("spacing_window_min_deg", not 0 <= self.spacing_window_min_deg <= 90, "must be in [0, 90]"),
            (
                "spacing_strip_width_k",
                not (math.isfinite(self.spacing_strip_width_k) and self.spacing_strip_width_k >= 0),
                "must be a finite number >= 0 (x the normal neighbourhood radius; 0 = keep edge strips)",
            ),
            ("spacing_strip_max_deg", not 0 <= self.spacing_strip_max_deg < 90, "must be in [0, 90)"),
            (
                "spacing_strip_plane_k",
                not (math.isfinite(self.spacing_strip_plane_k) and self.spacing_strip_plane_k >= 0),
                "must be a finite number >= 0 (x the set's angular spread; 0 = never put an edge strip back)",
            ),
            (
                "plane_exposure_k",
                not (math.isfinite(self.plane_exposure_k) and self.plane_exposure_k >= 0),
                "must be a finite number >= 0 (x the set's plane noise; 0 = count a plane's own points only)",
            ),
            (
                "slope_face_single_plane_share",
                not 0 < self.slope_face_single_plane_share <= 1,
                "must be in (0, 1] (share of the face's plane points on its largest plane)",
            ),
            (
                "subsample_m",
                self.subsample_m is not None and not (math.isfinite(self.subsample_m) and self.subsample_m > 0),
                "must be a finite number > 0 or null",
            ),
        ]
        for name, failed, why in checks:
            if failed:
                raise bad(name, why)
        self.experimental.validate(source)
        for s in self.seeds or []:
            if len(s) != 2:
                raise bad("seeds", "must be a list of [dip_deg, dip_direction_deg] pairs")
            if not (0 <= s[0] <= 90 and 0 <= s[1] <= 360):
                raise bad("seeds", f"has {s[0]:g}/{s[1]:g}: dip must be within 0-90 and dip direction 0-360 deg")

    def to_dict(self) -> dict[str, Any]:
        """All parameters as a JSON-ready mapping (``experimental`` nested)."""
        return dataclasses.asdict(self)


@dataclass
class JointSet:
    """Statistics of one joint set (J1…); lengths [m], angles [deg]."""

    id: str
    axis: Vec
    dip_deg: float
    dip_direction_deg: float
    fisher_k: float
    share: float
    points: int
    spacing_m: float
    spacing_full_m: float
    spacing_full_median_m: float
    spacing_nonpersistent_m: float
    spacing_scanline_m: float
    spacing_scanline_median_m: float
    spacing_scanline_planes: int
    persistence_m: float
    persistence_dip_m: float
    persistence_strike_m: float
    planes: int
    dominant_planes: int
    peak_density_mud: float
    forms_slope_face: bool = False
    spacing_edge_strips: int = 0
    spacing_narrow_planes: int = 0
    spacing_other_set_planes: int = 0


@dataclass
class SetStage:
    """Result of the sets stage.

    Attributes:
        detection: set axes, peak densities, binned poles and slope-face axis.
        set_labels: (N,) set index per point, -1 = none.
        slope_face_mask: (N,) points of the slope-face pole cluster.
        face_direction: (3,) large-scale direction of the slope face (mode of the coarse surface normals,
            :func:`large_scale_face_axis`), or None without slope-face analysis.
    """

    detection: SetDetection
    set_labels: NDArray[np.int32]
    slope_face_mask: NDArray[np.bool_]
    face_direction: Vec | None = None


@dataclass
class PlaneStage:
    """Result of the planes stage (sets validated, renumbered J1… by decreasing share).

    Attributes:
        set_labels: (N,) set index per point after validation and border completion, -1 = none.
        plane_labels: (N,) index into ``planes`` per point, -1 = none.
        planes: structural planes, P1… by decreasing size, ``dominant`` set.
        eps_m: DBSCAN radius [m] per set id ("J1"…).
        rejected_sets: density peaks the set validation rejected, with their figures.
    """

    set_labels: NDArray[np.int32]
    plane_labels: NDArray[np.int32]
    planes: list[Plane]
    eps_m: dict[str, float]
    rejected_sets: list[dict[str, Any]]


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
    face_direction: Vec | None = None
    timings_s: dict[str, float] = field(default_factory=dict)
    eps_m: dict[str, float] = field(default_factory=dict)
    rejected_sets: list[dict[str, Any]] = field(default_factory=list)

    @property
    def origin(self) -> Vec:
        """Georeferenced offset [m]: file coordinate = local + origin."""
        return self.cloud.origin


Progress = Callable[[str], None]


def estimate_spacing(xyz: NDArray[np.floating[Any]], seed: int = 0, sample: int = 5_000) -> float:
    """Median nearest-neighbour spacing [m] of a cloud, from a seeded random sample of query points."""
    n = len(xyz)
    if n < 3:
        return float("inf")
    q = xyz if n <= sample else xyz[np.random.default_rng(seed).choice(n, sample, replace=False)]
    d, _ = cKDTree(xyz, balanced_tree=False, compact_nodes=False).query(q, k=2, workers=2)
    return float(np.median(d[:, 1]))


def large_scale_face_axis(
    xyz: NDArray[np.floating[Any]], outward: Vec, coarse_radius_m: float | None, kappa: float
) -> Vec:
    """Main slope-face direction: the density mode (mean shift from ``outward``) of the coarse surface normals.

    Joints and block faces a few decimetres across do not tilt the coarse normals
    (:func:`.local_planes.coarse_normal_field`, radius as in :func:`.local_planes.local_planes`).

    Args:
        xyz: (N, 3) cloud [m].
        outward: (3,) global outward direction.
        coarse_radius_m: radius of the coarse surface [m]; None = max(1 m, 8 % of the bbox diagonal).
        kappa: KDE concentration.
    """
    pts = np.asarray(xyz, dtype=np.float64)
    if coarse_radius_m is None:
        coarse_radius_m = max(1.0, 0.08 * float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0))))
    coarse, _ = coarse_normal_field(pts, outward, float(coarse_radius_m))
    step = max(1, len(coarse) // 200_000)
    return np.asarray(
        BinnedPoles(coarse[::step]).mean_shift(np.asarray(outward, dtype=np.float64), kappa, 10.0), dtype=np.float64
    )


def _rejected_entry(axis: Vec, sup: SetSupport, points: int, n_total: int) -> dict[str, Any]:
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


# --- stage 1: subsample -------------------------------------------------------------------------------------


def subsample_stage(cloud: PointCloudData, cfg: DiscontinuityConfig) -> PointCloudData:
    """Check the cloud describes a surface and subsample it to ``cfg.subsample_m`` (when denser)."""
    if len(cloud) < cfg.k + 1:
        raise ConfigError(f"{cloud.path or 'cloud'}: {len(cloud)} points, need more than k={cfg.k}")
    require_surface(cloud)  # collinear or single-position clouds: an error, not an invented slope face
    if cfg.subsample_m and (not cfg.subsample_only_denser or estimate_spacing(cloud.xyz, cfg.seed) < cfg.subsample_m):
        cloud = cloud.select(subsample_indices(cloud.xyz, cfg.subsample_m, cfg.subsample_method))
    return cloud


# --- stage 2: local planes ----------------------------------------------------------------------------------


def _outward_hint(cfg: DiscontinuityConfig) -> Vec | None:
    return None if cfg.outward_hint is None else np.asarray(cfg.outward_hint, dtype=np.float64)


def local_planes_stage(cloud: PointCloudData, cfg: DiscontinuityConfig) -> LocalPlanes:
    """Per-point k-NN PCA normals, coplanarity and outward signs (DSE step i)."""
    return local_planes(cloud.xyz, cfg.k, cfg.eta_max, _outward_hint(cfg), coarse_radius=cfg.coarse_radius_m)


# --- stage 3: sets ------------------------------------------------------------------------------------------


def _fit_set_axes(det: SetDetection, normals: NDArray[np.floating[Any]], cfg: DiscontinuityConfig) -> None:
    """Refine ``det`` in place: axial vMF mixture fit from the modes, then the minimum separation again."""
    # set axes: EM of an axial vMF mixture (sets + slope face + uniform background) started at the modes
    init = det.axes if det.slope_face is None else np.vstack([det.axes, det.slope_face[None, :]])
    if len(init):
        mix = fit_axial_mixture(normals, init, kappa_init=cfg.mixture_kappa, fixed_kappa=True, seed=cfg.seed)
        det.axes = mix.axes[: len(det.axes)]
        if det.slope_face is not None:
            det.slope_face = mix.axes[len(det.axes)]
    if cfg.n_sets is None and not cfg.seeds and len(det.axes) > 1:
        # the fit may pull two peaks closer than the separation they were picked at: one set, not two
        n_fitted = len(det.axes)
        fitted = det.axes.copy()
        face = None if det.slope_face is None else det.slope_face[None, :]
        det.axes, groups = merge_close_sets(normals, det.axes, cfg.min_separation_deg, face, cfg.cone_deg)
        if len(groups) < n_fitted:  # (the sets are put in order of share at the end)
            dens = det.peak_density
            det.peak_density = det.binned.density(det.axes, cfg.kde_kappa)
            for g, members in enumerate(groups):  # reported, not silently absorbed
                for i in members if len(members) > 1 else []:
                    entry = merged_mode_entry(fitted[i], det.axes[g], float(dens[i]), "after the mixture fit")
                    det.merged.append(entry)
            if det.face_index is not None:
                det.face_index = next(g for g, members in enumerate(groups) if det.face_index in members)


def sets_stage(cloud: PointCloudData, lp: LocalPlanes, cfg: DiscontinuityConfig) -> SetStage:
    """Joint sets from the poles of the coplanar points, and each point's set (DSE step ii)."""
    cop = np.flatnonzero(lp.coplanar)
    # orientation statistics from the flattest part of the coplanar points (edges and rough spots have the
    # largest η and the most biased normals)
    best = cop[lp.eta[cop] <= np.quantile(lp.eta[cop], cfg.orientation_eta_quantile)] if len(cop) else cop
    slope_axis = global_outward(cloud.xyz, _outward_hint(cfg)) if cfg.slope_face else None
    exp = cfg.experimental
    face_axis = (
        large_scale_face_axis(cloud.xyz, slope_axis, cfg.coarse_radius_m, cfg.kde_kappa)
        if slope_axis is not None
        else None
    )
    automatic = cfg.n_sets is None and not cfg.seeds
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
        face_shoulder_deg=exp.slope_face_shoulder_deg,
        face_shoulder_min_excess=exp.slope_face_shoulder_excess,
        face_axis=face_axis if exp.slope_face_shoulder_deg > 0 else None,
        face_as_candidate=cfg.slope_face_set_test and automatic,
    )
    _fit_set_axes(det, lp.normal[best], cfg)
    competitors = det.axes if det.slope_face is None else np.vstack([det.axes, det.slope_face[None, :]])
    lab_cop = assign_to_sets(lp.normal[cop], competitors, cfg.cone_deg)
    slope_mask = np.zeros(len(cloud), dtype=bool)
    slope_mask[cop] = lab_cop == len(det.axes)
    lab_cop[lab_cop == len(det.axes)] = -1
    set_labels = np.full(len(cloud), -1, dtype=np.int32)
    set_labels[cop] = lab_cop
    return SetStage(det, set_labels, slope_mask, face_axis)


# --- stage 4: planes ----------------------------------------------------------------------------------------


@dataclass
class _PlaneBooks:
    """Working state of the planes stage; every list / dict is keyed by the current set index."""

    det: SetDetection
    set_labels: NDArray[np.int32]
    planes: list[Plane] = field(default_factory=list)
    eps_used: dict[int, float] = field(default_factory=dict)
    dbscan_cache: dict[int, dict[str, Any]] = field(default_factory=dict)  # eps and labels, reused on re-clustering

    def renumber(self, keep: list[int]) -> None:
        """Sets ``keep[0], keep[1], …`` become sets 0, 1, …; the others go (points -1, planes dropped).

        Updates ``det`` in place too.
        """
        det = self.det
        remap = np.full(len(det.axes) + 1, -1, dtype=np.int32)  # last slot: label -1 stays -1
        remap[keep] = np.arange(len(keep), dtype=np.int32)
        planes = [p for p in self.planes if remap[p.set_index] >= 0]
        for p in planes:
            p.set_index = int(remap[p.set_index])
        det.axes = det.axes[keep]
        det.peak_density = det.peak_density[keep] if len(det.peak_density) else det.peak_density
        self.set_labels = remap[self.set_labels]
        self.planes = planes
        self.eps_used = {int(remap[k]): v for k, v in self.eps_used.items() if remap[k] >= 0}
        self.dbscan_cache = {int(remap[k]): v for k, v in self.dbscan_cache.items() if remap[k] >= 0}


def _cluster_set(
    books: _PlaneBooks, cloud: PointCloudData, lp: LocalPlanes, cfg: DiscontinuityConfig, s: int, own_planes: bool
) -> tuple[list[Plane], float]:
    """Structural planes of set ``s`` and the DBSCAN eps [m]; ``own_planes`` adds the experimental split /
    own-plane merge tests."""
    idx = np.flatnonzero(books.set_labels == s)
    if len(idx) == 0:
        return [], float("nan")
    exp = cfg.experimental
    return cluster_set_planes(
        cloud.xyz[idx],
        lp.normal[idx].astype(np.float64),
        idx,
        books.det.axes[s],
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
        merge_rms_ratio=_merge_rms_ratio(cfg) if own_planes else None,
        split_rms_ratio=exp.split_rms_ratio if own_planes else None,
        split_min_points=cfg.spacing_min_points,
        chain_split_k=cfg.chain_split_k,
        chain_split_parts=cfg.chain_split_parts,
        merge_each_member=cfg.plane_merge_each,
        cache=books.dbscan_cache.setdefault(s, {}),
    )


def _merge_rms_ratio(cfg: DiscontinuityConfig) -> float | None:
    """The own-plane merge test's ratio: ``experimental.merge_rms_ratio`` when set, else ``plane_merge_rms_ratio``."""
    return cfg.experimental.merge_rms_ratio or cfg.plane_merge_rms_ratio or None


def _support(books: _PlaneBooks, s: int, cfg: DiscontinuityConfig) -> SetSupport:
    spl = [p for p in books.planes if p.set_index == s]
    return set_support(
        np.array([p.points for p in spl], dtype=np.float64),
        np.array([p.normal for p in spl], dtype=np.float64).reshape(-1, 3),
        books.det.axes[s],
        min_effective_planes=cfg.set_min_effective_planes,
        min_plane_points=cfg.spacing_min_points,
        parallel_cone_deg=cfg.set_parallel_cone_deg,
        parallel_window_deg=cfg.set_parallel_window_deg,
        min_parallel_planes=cfg.set_min_parallel_planes,
        min_parallel_share=cfg.set_min_parallel_share,
        min_parallel_point_share=cfg.set_min_parallel_point_share,
        plane_centroids=np.array([p.centroid for p in spl], dtype=np.float64).reshape(-1, 3),
        coplanar_m=cfg.spacing_coplanar_m,
        plane_exposure=np.array([p.exposure for p in spl], dtype=np.float64),
    )


def _count_exposures(
    books: _PlaneBooks,
    xyz: NDArray[np.floating[Any]],
    slope_mask: NDArray[np.bool_],
    cfg: DiscontinuityConfig,
    normals: NDArray[np.floating[Any]] | None = None,
) -> None:
    """Points on the exposure of every plane under ``spacing_min_points`` (:func:`.planes.exposure_points`).

    The free points are those on no plane of ``spacing_min_points`` or more and outside the slope-face cluster;
    per set, the radius is its DBSCAN eps and the tolerance ``plane_exposure_k`` x its plane noise (the median
    own-plane rms of its planes of ``spacing_min_points`` or more).  ``plane_exposure_k`` 0: off.
    """
    if not cfg.plane_exposure_k > 0:
        return
    free = ~slope_mask
    for p in books.planes:
        if p.points >= cfg.spacing_min_points:
            free[p.point_index] = False
    for s in range(len(books.det.axes)):
        spl = [p for p in books.planes if p.set_index == s]
        rms = [_own_rms(xyz[p.point_index]) for p in spl if p.points >= cfg.spacing_min_points]
        eps = books.eps_used.get(s, float("nan"))
        if not spl or not math.isfinite(eps):
            continue
        noise = float(np.median(rms)) if rms else 0.0
        others = np.delete(np.asarray(books.det.axes, np.float64).reshape(-1, 3), s, axis=0)
        exposure_points(
            spl,
            xyz,
            free,
            eps,
            cfg.plane_exposure_k * noise,
            cfg.spacing_min_points,
            normals=normals,
            other_axes=others if normals is not None else None,
            own=books.set_labels == s,
        )


def _own_rms(xyz: NDArray[np.floating[Any]]) -> float:
    """rms distance [m] of points to their own total-least-squares plane."""
    q = np.asarray(xyz, dtype=np.float64)
    q = q - q.mean(axis=0)
    return float(np.sqrt(max(float(np.linalg.eigvalsh(q.T @ q / len(q))[0]), 0.0)))


def _single_plane_face(books: _PlaneBooks, s: int, keep: list[int], xyz: Vec, cfg: DiscontinuityConfig) -> bool:
    """Is candidate ``s`` (the slope-face mode) one flat joint plane that makes the face?

    Its largest plane holds at least ``slope_face_single_plane_share`` of its plane points, and that plane is as
    flat as the accepted sets' planes: rms about its own plane at most 1.5 x their median (planes of
    ``spacing_min_points`` or more).  A rough face (an undulating surface, a talus) is not.
    """
    spl = sorted((p for p in books.planes if p.set_index == s), key=lambda p: -p.points)
    ref = [
        _own_rms(xyz[p.point_index]) for p in books.planes if p.set_index in keep and p.points >= cfg.spacing_min_points
    ]
    if not spl or not ref or spl[0].points < cfg.spacing_min_points:
        return False
    share = spl[0].points / sum(p.points for p in spl)
    flat = _own_rms(xyz[spl[0].point_index]) <= 1.5 * float(np.median(ref))
    return share >= cfg.slope_face_single_plane_share and flat


def _validate_sets(
    books: _PlaneBooks, cfg: DiscontinuityConfig, n_total: int, slope_mask: NDArray[np.bool_], xyz: Vec
) -> list[dict[str, Any]]:
    """Drop the density peaks without structural support (:func:`.sets.set_support`); returns their entries.

    The slope-face mode, when it is a candidate (``detection.face_index``), is judged like any peak: with
    support it is a joint set (the set the face is made of).  Without support it is still that set when the
    face is one flat joint plane (:func:`_single_plane_face`; its spacing is then unknown).  Otherwise it is the
    slope face apart (``detection.slope_face``, its points added to ``slope_mask``).
    """
    det = books.det
    sups = [_support(books, s, cfg) for s in range(len(det.axes))]
    keep = [s for s, sup in enumerate(sups) if sup.accepted]
    face = det.face_index
    if face is not None and face not in keep and _single_plane_face(books, face, keep, xyz, cfg):
        keep = sorted([*keep, face])
    rejected: list[dict[str, Any]] = []
    for s, sup in enumerate(sups):
        if s in keep:
            continue
        entry = _rejected_entry(det.axes[s], sup, int(np.sum(books.set_labels == s)), n_total)
        if s == face:
            det.slope_face = det.axes[s].copy()
            slope_mask |= books.set_labels == s
            entry["slope_face"] = True
        rejected.append(entry)
    det.face_index = None
    if len(keep) < len(det.axes):
        books.renumber(keep)
    return rejected


def _absorb_borders(
    books: _PlaneBooks, cloud: PointCloudData, lp: LocalPlanes, slope_mask: NDArray[np.bool_], cfg: DiscontinuityConfig
) -> None:
    """Experimental border completion: free points near a plane join it, and its set."""
    # points on no plane and outside the slope-face cluster (the face meets the face-parallel planes at a
    # few degrees; taking its points would grow them into the face)
    free = ~slope_mask
    for p in books.planes:
        free[p.point_index] = False
    finite_eps = [v for v in books.eps_used.values() if np.isfinite(v)]
    if not finite_eps:
        return
    absorb_border_points(
        cloud.xyz,
        lp.normal.astype(np.float64),
        books.planes,
        free,
        books.det.axes,
        float(np.median(finite_eps)),
        rms_k=cfg.experimental.absorb_rms_k,
        iterations=cfg.experimental.absorb_iterations,
    )
    for p in books.planes:
        books.set_labels[p.point_index] = p.set_index


def _axes_from_planes(books: _PlaneBooks, cfg: DiscontinuityConfig) -> None:
    """Each set's axis becomes the mean pole of its structural planes (in place).

    The principal axis of the planes' normals (axial: planes either side of the vertical count as one
    orientation), each weighted by its point count, over the planes within ``set_parallel_window_deg`` of
    the set axis (two rounds).  The density mode and the mixture fit find the orientation of the most
    populated plane(s); a set is the mean of its planes, which scatter by several degrees (Fisher K of a few
    hundred on clean joints, tens on real outcrops), and an outcrop exposes few of them (2-8 per set on a
    10 x 8 m face), so mode and mean differ by up to 5 deg (the local normals of the planes' points, tried
    instead, carry the survey's smoothing and edge bias: 2-4 deg on the fracture-network sites).  Sets with no
    plane keep their axis.
    """
    cos_w = math.cos(math.radians(cfg.set_parallel_window_deg))
    for s in range(len(books.det.axes)):
        spl = [p for p in books.planes if p.set_index == s]
        if not spl:
            continue
        n = np.array([p.normal for p in spl], dtype=np.float64)
        w = np.array([p.points for p in spl], dtype=np.float64)
        axis = books.det.axes[s]
        for _ in range(2):
            near = np.abs(n @ axis) >= cos_w
            if not near.any():
                break
            t = (n[near] * w[near, None]).T @ n[near]
            axis = np.linalg.eigh(t)[1][:, -1]
            axis = -axis if axis[2] < 0 else axis
        books.det.axes[s] = axis


def _merge_sets_closer_than_separation(books: _PlaneBooks, cfg: DiscontinuityConfig) -> None:
    """Two sets whose axes from their planes lie closer than ``min_separation_deg`` are one set (in place).

    The density modes are picked that far apart, but the axes from planes move each set onto the mean of its
    planes: two modes on the planes of one family (a face-parallel mode beside the set's own) end up a degree
    or two apart, as two sets that share the same planes.  The set holding fewer points joins the other (its
    points and planes), listed under ``merged_sets``; the merged set's axis is taken from its planes again.
    """
    while len(books.det.axes) > 1:
        axes = books.det.axes
        ang = axial_angle_deg(axes[:, None, :], axes[None, :, :]) + 360.0 * np.eye(len(axes))
        i, j = (int(v) for v in np.unravel_index(int(np.argmin(ang)), ang.shape))
        if ang[i, j] >= cfg.min_separation_deg:
            return
        held = np.bincount(books.set_labels[books.set_labels >= 0], minlength=len(axes))
        into, drop = (i, j) if held[i] >= held[j] else (j, i)
        dens = books.det.peak_density
        books.det.merged.append(
            merged_mode_entry(
                axes[drop], axes[into], float(dens[drop]) if drop < len(dens) else float("nan"), "after the planes"
            )
        )
        books.set_labels[books.set_labels == drop] = into
        for p in books.planes:
            if p.set_index == drop:
                p.set_index = into
        books.renumber([k for k in range(len(axes)) if k != drop])
        into -= int(drop < into)
        others = {k: books.det.axes[k].copy() for k in range(len(books.det.axes)) if k != into}
        _axes_from_planes(books, cfg)
        for k, a in others.items():
            books.det.axes[k] = a


def _label_planes(books: _PlaneBooks, n_points: int, cfg: DiscontinuityConfig) -> NDArray[np.int32]:
    """Sort the planes P1… by decreasing size, mark the dominant ones; returns the per-point plane index."""
    books.planes.sort(key=lambda p: (-p.points, p.set_index, p.d_m))
    plane_labels = np.full(n_points, -1, dtype=np.int32)
    for i, p in enumerate(books.planes):
        p.dominant = p.points >= cfg.dominant_min_points or (
            cfg.dominant_min_area_m2 is not None and p.area_m2 >= cfg.dominant_min_area_m2
        )
        plane_labels[p.point_index] = i
    return plane_labels


def planes_stage(cloud: PointCloudData, lp: LocalPlanes, sets: SetStage, cfg: DiscontinuityConfig) -> PlaneStage:
    """Structural planes per set (DBSCAN, co-planar merge), set validation, and the sets in order of share.

    Updates ``sets.detection`` in place (rejected sets dropped, J1… by decreasing share).
    """
    exp = cfg.experimental
    refine = bool(_merge_rms_ratio(cfg)) or bool(exp.split_rms_ratio)
    validate = cfg.n_sets is None and not cfg.seeds
    books = _PlaneBooks(sets.detection, sets.set_labels.copy())
    # set validation judges the DSE planes (set-axis merge only; its thresholds were chosen on them): the
    # split / own-plane merge also cuts fracture scatters into more, more parallel pieces
    for s in range(len(books.det.axes)):
        pl, eps = _cluster_set(books, cloud, lp, cfg, s, own_planes=not validate)
        if np.any(books.set_labels == s):
            books.eps_used[s] = eps
        books.planes.extend(pl)
    if validate:
        _count_exposures(books, cloud.xyz, sets.slope_face_mask, cfg, lp.normal)
    rejected = _validate_sets(books, cfg, len(cloud), sets.slope_face_mask, cloud.xyz) if validate else []
    if validate and refine:
        books.planes = []
        for s in range(len(books.det.axes)):
            books.planes.extend(_cluster_set(books, cloud, lp, cfg, s, own_planes=True)[0])
    if not validate or refine:  # the final planes' exposures (a set validated on them spaces them)
        _count_exposures(books, cloud.xyz, sets.slope_face_mask, cfg, lp.normal)
    if exp.absorb_iterations > 0 and books.planes:
        _absorb_borders(books, cloud, lp, sets.slope_face_mask, cfg)
    if cfg.set_axis_from_planes:
        _axes_from_planes(books, cfg)
        if validate:
            _merge_sets_closer_than_separation(books, cfg)
    held = np.bincount(books.set_labels[books.set_labels >= 0], minlength=len(books.det.axes))
    by_share = [int(k) for k in np.argsort(-held, kind="stable")]
    if by_share != list(range(len(books.det.axes))):  # J1… by decreasing share of the points
        books.renumber(by_share)
    eps_named = {f"J{k + 1}": v for k, v in sorted(books.eps_used.items())}
    plane_labels = _label_planes(books, len(cloud), cfg)
    return PlaneStage(books.set_labels, plane_labels, books.planes, eps_named, rejected)


# --- stage 5: statistics ------------------------------------------------------------------------------------


def joint_set_statistics(
    s: int,
    lp: LocalPlanes,
    det: SetDetection,
    planes: PlaneStage,
    cfg: DiscontinuityConfig,
    face_direction: Vec | None = None,
    xyz: NDArray[np.floating[Any]] | None = None,
    neighbourhood_m: float = float("nan"),
) -> JointSet:
    """Orientation, Fisher K, share, spacing and persistence of set ``s``; it forms the slope face when its axis
    lies within ``slope_face_max_deg`` of the face's large-scale direction ``face_direction``.

    The scanline spacing leaves out the clusters whose fitted plane lies nearer another set's axis than this
    set's (:func:`.planes.nearer_other_set`; count ``spacing_other_set_planes``) and, with the cloud ``xyz`` and
    the normal neighbourhood radius ``neighbourhood_m`` [m], edge strips (:func:`.planes.edge_strips`: narrower
    than ``spacing_strip_width_k`` x that radius and more than ``spacing_strip_max_deg`` off the axis; count
    ``spacing_edge_strips``).  An edge strip whose long axis lies within ``spacing_strip_plane_k`` x the set's angular
    spread of the set's mean plane is a narrow exposure of one of its planes (:func:`.planes.narrow_set_planes`):
    it stays on the scanline with the normal perpendicular to that axis nearest the set axis (count
    ``spacing_narrow_planes``)."""
    idx = np.flatnonzero(planes.set_labels == s)
    nrm = lp.normal[idx].astype(np.float64)
    axis = det.axes[s]
    dip, dd = set_orientation(axis)
    spl = [p for p in planes.planes if p.set_index == s]
    big = [p for p in spl if p.points >= cfg.spacing_min_points]
    if xyz is not None and math.isfinite(neighbourhood_m):  # small clusters of planes counted by their exposure
        wide = cfg.spacing_strip_width_k * neighbourhood_m
        big += [
            p
            for p in spl
            if p.points < cfg.spacing_min_points <= p.exposure and plane_width_m(xyz[p.point_index]) >= wide
        ]
    sp_mean, sp_med = spacing_full(big, cfg.spacing_coplanar_m)
    np_mean, _ = spacing_nonpersistent(big, cfg.spacing_coplanar_m)
    sl_mean, sl_med, sl_n, n_other, n_strips, n_narrow = _scanline_spacing(
        big, s, det, cfg, xyz, neighbourhood_m, planes.planes
    )
    exposed = [p for p in spl if p.exposure >= cfg.spacing_min_points]
    if sl_n < 2 and len(exposed) > len(big):  # the set stands on planes counted by their exposure: space them
        big = exposed
        sl_mean, sl_med, sl_n, n_other, n_strips, n_narrow = _scanline_spacing(
            big, s, det, cfg, xyz, neighbourhood_m, planes.planes
        )
    spacing = {"scanline": sl_mean, "full": sp_med, "nonpersistent": np_mean}[cfg.spacing_mode]
    ed = np.array([p.extent_dip_m for p in spl]) if spl else np.zeros(0)
    es = np.array([p.extent_strike_m for p in spl]) if spl else np.zeros(0)
    return JointSet(
        id=f"J{s + 1}",
        axis=axis,
        dip_deg=dip,
        dip_direction_deg=dd,
        fisher_k=fisher_k(nrm, axis) if len(idx) > 1 else float("nan"),
        share=float(len(idx) / len(planes.set_labels)),
        points=int(len(idx)),
        spacing_m=spacing,
        spacing_full_m=sp_mean,
        spacing_full_median_m=sp_med,
        spacing_nonpersistent_m=np_mean,
        spacing_scanline_m=sl_mean,
        spacing_scanline_median_m=sl_med,
        spacing_scanline_planes=sl_n,
        persistence_m=float(np.mean(np.maximum(ed, es))) if len(spl) else float("nan"),
        persistence_dip_m=float(ed.mean()) if len(ed) else float("nan"),
        persistence_strike_m=float(es.mean()) if len(es) else float("nan"),
        planes=len(spl),
        dominant_planes=sum(p.dominant for p in spl),
        peak_density_mud=float(det.peak_density[s]) if s < len(det.peak_density) else float("nan"),
        forms_slope_face=face_direction is not None
        and float(axial_angle_deg(axis, face_direction)) <= cfg.slope_face_max_deg,
        spacing_edge_strips=n_strips,
        spacing_narrow_planes=n_narrow,
        spacing_other_set_planes=n_other,
    )


def _narrow_mask(
    planes: list[Plane], xyz: NDArray[np.floating[Any]] | None, cfg: DiscontinuityConfig, neighbourhood_m: float
) -> NDArray[np.bool_] | None:
    """(P,) the planes narrower than ``spacing_strip_width_k`` x the normal neighbourhood radius, which may join a
    surface on the scanline but not link two (``spacing_strip_no_bridge``); None when off."""
    if not cfg.spacing_strip_no_bridge or xyz is None or not math.isfinite(neighbourhood_m):
        return None
    min_w = cfg.spacing_strip_width_k * neighbourhood_m
    return np.array([plane_width_m(xyz[p.point_index]) < min_w for p in planes], dtype=bool)


def _scanline_spacing(
    big: list[Plane],
    s: int,
    det: SetDetection,
    cfg: DiscontinuityConfig,
    xyz: NDArray[np.floating[Any]] | None,
    neighbourhood_m: float,
    all_planes: list[Plane] | None = None,
) -> tuple[float, float, int, int, int, int]:
    """Scanline spacing of set ``s`` over the planes ``big`` (see :func:`joint_set_statistics`): (mean [m],
    median [m], distinct planes, planes nearer another set, edge strips left out, narrow planes put back)."""
    axis = det.axes[s]
    others = np.delete(np.asarray(det.axes, np.float64).reshape(-1, 3), s, axis=0)
    line, strips, narrow = list(big), [], []
    if xyz is not None and cfg.spacing_strip_width_k > 0 and math.isfinite(neighbourhood_m) and line:
        # strips first: a strip's fitted normal is fixed only about its long axis, so its being nearer another
        # set's axis does not make it that set's plane (a 0.11 m wide strip of a J2 plane along a J1 plane's edge,
        # fitted 24 deg off J2 and 18 deg off J1, was dropped as J1's on the chain's seed 5)
        strip = edge_strips(line, xyz, axis, cfg.spacing_strip_width_k * neighbourhood_m, cfg.spacing_strip_max_deg)
        strips = [p for p, st in zip(line, strip) if st]
        line = [p for p, st in zip(line, strip) if not st]
    other = nearer_other_set(line, axis, others)
    line = [p for p, o in zip(line, other) if not o]
    n_other = int(other.sum())
    if strips and xyz is not None:
        # a strip fitted nearer another set stays that set's when it lies within that set's window floor (a strip
        # of its plane) or runs between planes of two other sets (their crease)
        o_strip = nearer_other_set(strips, axis, others)
        if o_strip.any():
            n_s = np.array([np.asarray(p.normal, dtype=np.float64) for p in strips])
            near_deg = np.degrees(np.arccos(np.minimum(np.abs(n_s @ others.T).max(axis=1), 1.0)))
            drop = o_strip & (near_deg <= cfg.spacing_window_min_deg)
            if cfg.spacing_crease_side_share > 0 and all_planes is not None:
                drop |= o_strip & creases_between_other_sets(
                    strips, xyz, all_planes, s, neighbourhood_m, cfg.spacing_min_points, cfg.spacing_crease_side_share
                )
            else:
                drop = o_strip
            n_other += int(drop.sum())
            strips = [p for p, d in zip(strips, drop) if not d]
    if strips and cfg.spacing_strip_plane_k > 0 and xyz is not None:
        spread = set_spread_deg(line, axis, cfg.set_parallel_window_deg) if line else float("nan")
        if math.isfinite(spread):
            narrow = narrow_set_planes(strips, xyz, axis, cfg.spacing_strip_plane_k * spread)
    sl_mean, sl_med, sl_n = spacing_scanline(
        line + narrow,
        axis,
        cfg.spacing_coplanar_m,
        cfg.spacing_coplanar_deg,
        cfg.set_parallel_window_deg,
        window_k=cfg.spacing_window_k,
        window_min_deg=cfg.spacing_window_min_deg,
        narrow=_narrow_mask(line + narrow, xyz, cfg, neighbourhood_m),
    )
    return sl_mean, sl_med, sl_n, n_other, len(strips) - len(narrow), len(narrow)


def statistics_stage(
    lp: LocalPlanes,
    det: SetDetection,
    planes: PlaneStage,
    cfg: DiscontinuityConfig,
    face_direction: Vec | None = None,
    xyz: NDArray[np.floating[Any]] | None = None,
) -> list[JointSet]:
    """Statistics of every set, J1… (see :func:`joint_set_statistics`); ``xyz`` (the analysed cloud) enables the
    edge-strip test of the scanline spacing."""
    r = float("nan")
    if xyz is not None and cfg.spacing_strip_width_k > 0:
        r = neighbourhood_radius(xyz, cfg.k, cfg.seed)
    return [joint_set_statistics(s, lp, det, planes, cfg, face_direction, xyz, r) for s in range(len(det.axes))]


# --- the whole pipeline -------------------------------------------------------------------------------------


class _Clock:
    """Per-stage wall times [s], reported to an optional progress callback."""

    def __init__(self, progress: Progress | None) -> None:
        self.timings: dict[str, float] = {}
        self._tick = time.perf_counter()
        self._progress = progress

    def done(self, stage: str) -> None:
        now = time.perf_counter()
        self.timings[stage] = now - self._tick
        self._tick = now
        if self._progress is not None:
            self._progress(stage)


def run_pipeline(
    cloud: PointCloudData, config: DiscontinuityConfig | None = None, progress: Progress | None = None
) -> DiscontinuityResult:
    """Run the DSE pipeline on a cloud (the stages of :data:`STAGES`, in order).

    Args:
        cloud: input cloud (local coordinates, metres).
        config: parameters (defaults if None).
        progress: optional callback called with the name of each finished stage (for progress bars).

    Returns:
        :class:`DiscontinuityResult`; set ids are J1… by decreasing share, plane ids P1… by decreasing size.
    """
    cfg = config or DiscontinuityConfig()
    cfg.validate()
    clock = _Clock(progress)
    cloud = subsample_stage(cloud, cfg)
    clock.done("subsample")
    lp = local_planes_stage(cloud, cfg)
    clock.done("local_planes")
    sets = sets_stage(cloud, lp, cfg)
    clock.done("sets")
    planes = planes_stage(cloud, lp, sets, cfg)
    clock.done("planes")
    joint_sets = statistics_stage(lp, sets.detection, planes, cfg, sets.face_direction, cloud.xyz)
    clock.done("statistics")
    return DiscontinuityResult(
        cloud=cloud,
        local=lp,
        set_labels=planes.set_labels,
        plane_labels=planes.plane_labels,
        joint_sets=joint_sets,
        planes=planes.planes,
        detection=sets.detection,
        config=cfg,
        slope_face_mask=sets.slope_face_mask,
        face_direction=sets.face_direction,
        timings_s=clock.timings,
        eps_m=planes.eps_m,
        rejected_sets=planes.rejected_sets,
    )
