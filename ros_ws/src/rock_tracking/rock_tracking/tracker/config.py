"""Edge tracker parameters: one dataclass, validated, loadable from the node's YAML.

Defaults follow ViSP's vpMe (sample step 10 px, range ±4 px, Tukey, ≤ 30 Gauss–Newton
iterations) and VisionLib / the paper (init inlier ratio 0.6 > tracking ratio 0.5)
(paper §2.3, §3.1; DESIGN.md §4).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import yaml

from rock_geometry.errors import ConfigError

#: (description with units, (min, max) or choices) per parameter; the node declares these.
PARAMETER_DOCS: dict[str, tuple[str, Any]] = {
    "sample_step_px": ("spacing of moving-edge sites along projected edges [px at each pyramid level]", (2.0, 100.0)),
    "search_range_px": ("moving-edge search half-length along the edge normal while tracking [px]", (1, 50)),
    "init_search_range_px": ("search half-length while waiting for init / re-acquiring [px]", (1, 50)),
    "pyramid_levels": ("image pyramid levels while tracking (1 = full resolution only)", (1, 6)),
    "init_pyramid_levels": ("image pyramid levels while waiting for init / re-acquiring", (1, 6)),
    "min_level_width_px": ("coarser pyramid levels than this width are not used [px]", (16, 10000)),
    "contrast_threshold": (
        "minimum |gradient . normal| of an edge [grey levels / px] (VisionLib Laplace threshold)"
        " for an image of contrast_reference_std",
        (0.0, 255.0),
    ),
    "contrast_reference_std": (
        "image grey-level std at which contrast_threshold applies; the threshold scales with "
        "the frame's std (an automatic gain; 0 = absolute threshold)",
        (0.0, 128.0),
    ),
    "contrast_floor": ("lowest effective contrast threshold after scaling [grey levels / px]", (0.0, 255.0)),
    "normal_threshold_deg": (
        "max angle between image gradient and projected edge normal [deg] (Normal threshold)",
        (1.0, 90.0),
    ),
    "peak_nearest_ratio": (
        "take the candidate nearest the predicted edge among those >= this fraction of the "
        "strongest (1 = strongest only, ViSP's rule)",
        (0.05, 1.0),
    ),
    "line_pair_px": (
        "max distance of an opposite-polarity gradient peak that makes a thin line: the site "
        "goes to the pair's midpoint [px at full resolution; halved per pyramid level] (0 = off)",
        (0.0, 10.0),
    ),
    "line_pair_ratio": ("the paired peak must be at least this fraction of the strongest", (0.0, 1.0)),
    "line_pair_polarity": (
        "which thin lines pair: dark (joint traces; a bright ridge between two edges is left alone) or any",
        ("dark", "any"),
    ),
    "blur_sigma_px": (
        "Gaussian smoothing of the full-resolution image before differentiation [px] (0 = off)",
        (0.0, 5.0),
    ),
    "refine_passes": ("extra full-resolution search + fit passes from the refined pose", (0, 5)),
    "refine_range_px": ("search half-length of the refine passes [px]", (1, 50)),
    "max_iterations": ("Gauss–Newton iterations per pyramid level", (1, 100)),
    "sigma_min_px": ("floor of the Tukey scale sigma = 1.4826 MAD [px]", (0.01, 10.0)),
    "inlier_max_px": ("a matched site with a larger residual after the fit is an OUTLIER [px]", (0.1, 20.0)),
    "outlier_weight": ("a matched site with a smaller Tukey weight after the fit is an OUTLIER", (0.0, 1.0)),
    "min_sites": ("fewer visible sites than this = no usable measurement (inlier ratio 0)", (6, 100000)),
    "max_sites_per_edge": ("cap on sites sampled on one edge", (1, 10000)),
    "init_inlier_ratio": ("inlier ratio needed on init_frames consecutive frames to start TRACKING", (0.0, 1.0)),
    "init_frames": ("consecutive good frames (N) needed to initialise", (1, 1000)),
    "tracking_inlier_ratio": ("below this for lost_frames consecutive frames the tracker is LOST", (0.0, 1.0)),
    "lost_frames": ("consecutive low-quality frames before LOST", (1, 1000)),
    "max_jump_m": ("largest plausible camera translation between consecutive tracked frames [m]", (0.0, 100.0)),
    "max_jump_deg": ("largest plausible camera rotation between consecutive tracked frames [deg]", (0.0, 180.0)),
    "init_max_deviation_m": (
        "while initialising, an estimate further than this from its anchor pose is reset [m]",
        (0.0, 100.0),
    ),
    "init_max_deviation_deg": ("the same for rotation [deg]", (0.0, 180.0)),
    "reset_after_frames": ("frames without initialising before the estimate is reset to the anchor pose", (1, 100000)),
    "use_occlusion": ("depth-test sites against the template patches (when the template has them)", None),
    "motion_model": (
        "pose prior while tracking: 'none' (last pose) or 'constant_velocity'",
        ("none", "constant_velocity"),
    ),
}


@dataclass
class TrackerConfig:
    """All edge tracker parameters (see :data:`PARAMETER_DOCS` for units and ranges)."""

    sample_step_px: float = 10.0
    search_range_px: int = 6
    init_search_range_px: int = 10
    pyramid_levels: int = 2
    init_pyramid_levels: int = 4
    min_level_width_px: int = 120
    contrast_threshold: float = 4.0
    contrast_reference_std: float = 25.0
    contrast_floor: float = 1.0
    normal_threshold_deg: float = 20.0
    peak_nearest_ratio: float = 1.0
    line_pair_px: float = 6.0
    line_pair_ratio: float = 0.5
    line_pair_polarity: str = "dark"
    blur_sigma_px: float = 0.0
    refine_passes: int = 0
    refine_range_px: int = 3
    max_iterations: int = 10
    sigma_min_px: float = 0.5
    inlier_max_px: float = 2.0
    outlier_weight: float = 0.5
    min_sites: int = 20
    max_sites_per_edge: int = 200
    init_inlier_ratio: float = 0.6
    init_frames: int = 3
    tracking_inlier_ratio: float = 0.5
    lost_frames: int = 3
    max_jump_m: float = 0.5
    max_jump_deg: float = 10.0
    init_max_deviation_m: float = 1.0
    init_max_deviation_deg: float = 15.0
    reset_after_frames: int = 30
    use_occlusion: bool = True
    motion_model: str = "none"

    def __post_init__(self) -> None:
        self.validate()

    def validate(self, source: str = "edge tracker config") -> None:
        """Raise :class:`ConfigError` naming the parameter, the value and the allowed range."""
        for f in fields(self):
            value = getattr(self, f.name)
            doc, rng = PARAMETER_DOCS[f.name]
            if isinstance(rng, tuple) and rng and isinstance(rng[0], str):
                if value not in rng:
                    raise ConfigError(f"{source}: {f.name}={value!r} must be one of {rng} ({doc})")
            elif isinstance(rng, tuple):
                if isinstance(value, bool) or not isinstance(value, int | float):
                    raise ConfigError(f"{source}: {f.name}={value!r} must be a number ({doc})")
                if not (rng[0] <= value <= rng[1]):
                    raise ConfigError(f"{source}: {f.name}={value!r} is outside [{rng[0]}, {rng[1]}] ({doc})")
        if self.init_inlier_ratio < self.tracking_inlier_ratio:
            raise ConfigError(
                f"{source}: init_inlier_ratio={self.init_inlier_ratio} must be >= tracking_inlier_ratio="
                f"{self.tracking_inlier_ratio} (initialise stricter than you track)"
            )

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "<dict>") -> TrackerConfig:
        """Build from a mapping; unknown keys raise :class:`ConfigError` (typos must not pass silently)."""
        names = {f.name: f for f in fields(cls)}
        unknown = sorted(set(data) - set(names))
        if unknown:
            raise ConfigError(f"{source}: unknown edge tracker parameter(s) {unknown}; known: {sorted(names)}")
        kw: dict[str, Any] = {}
        for k, v in data.items():
            default = names[k].default
            if isinstance(default, bool):
                if not isinstance(v, bool):
                    raise ConfigError(f"{source}: {k}={v!r} must be true or false")
                kw[k] = v
            elif isinstance(default, int) and isinstance(v, float) and v.is_integer():
                kw[k] = int(v)
            elif isinstance(default, float) and isinstance(v, int) and not isinstance(v, bool):
                kw[k] = float(v)
            else:
                kw[k] = v
        cfg = cls(**{**dataclasses.asdict(cls()), **kw})
        cfg.validate(source)
        return cfg

    @classmethod
    def from_yaml(cls, path: str | Path) -> TrackerConfig:
        """Read a ROS parameter file (``edge_tracker: ros__parameters: {...}``) or a flat mapping.

        Keys that are node-only (topics, rates) are ignored here; see ``config/edge_tracker.yaml``.
        """
        p = Path(path)
        try:
            data = yaml.safe_load(p.read_text()) or {}
        except (OSError, yaml.YAMLError) as exc:
            raise ConfigError(f"{p}: cannot read the tracker config: {exc}") from exc
        if isinstance(data, dict) and len(data) == 1:
            inner = next(iter(data.values()))
            if isinstance(inner, dict) and "ros__parameters" in inner:
                data = inner["ros__parameters"]
        if not isinstance(data, dict):
            raise ConfigError(f"{p}: expected a mapping of parameters, got {type(data).__name__}")
        core = {k: v for k, v in data.items() if k in PARAMETER_DOCS}
        return cls.from_dict(core, source=str(p))
