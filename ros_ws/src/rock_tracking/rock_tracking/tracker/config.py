"""Edge tracker parameters: one dataclass, validated, loadable from the node's YAML.

Defaults follow ViSP's vpMe (sample step 10 px, range ±4 px, Tukey, ≤ 30 Gauss–Newton
iterations) and VisionLib / the paper (init inlier ratio 0.6 > tracking ratio 0.5)
(paper §2.3, §3.1; DESIGN.md §4).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from rock_geometry.errors import ConfigError
from rock_msgs_py.paramspec import check_fields, coerce_numbers, flatten, param, specs_of

#: ROS prefix of the experiments: off by default, not measured by a bench or covered by a test
EXPERIMENTAL = "experimental."


@dataclass
class TrackerConfig:
    """All edge tracker parameters: the schema of the ``edge_tracker`` node's tuning section."""

    sample_step_px: float = param(
        7.0, "spacing of moving-edge sites along projected edges, at each pyramid level", unit="px", range=(2.0, 100.0)
    )
    search_range_px: int = param(
        6, "moving-edge search half-length along the edge normal while tracking", unit="px", range=(1, 50)
    )
    init_search_range_px: int = param(
        10, "search half-length while waiting for init / re-acquiring", unit="px", range=(1, 50)
    )
    pyramid_levels: int = param(2, "image pyramid levels while tracking (1 = full resolution only)", range=(1, 6))
    init_pyramid_levels: int = param(4, "image pyramid levels while waiting for init / re-acquiring", range=(1, 6))
    min_level_width_px: int = param(
        120, "coarser pyramid levels than this width are not used", unit="px", range=(16, 10000)
    )
    contrast_threshold: float = param(
        4.0,
        "minimum |gradient . normal| of an edge (VisionLib Laplace threshold) for an image of contrast_reference_std",
        unit="grey levels/px",
        range=(0.0, 255.0),
    )
    contrast_reference_std: float = param(
        25.0,
        "image grey-level std at which contrast_threshold applies; the threshold scales with the frame's std"
        " (an automatic gain; 0 = absolute threshold)",
        unit="grey levels",
        range=(0.0, 128.0),
    )
    contrast_floor: float = param(
        1.0, "lowest effective contrast threshold after scaling", unit="grey levels/px", range=(0.0, 255.0)
    )
    normal_threshold_deg: float = param(
        20.0, "max angle between image gradient and projected edge normal", unit="deg", range=(1.0, 90.0)
    )
    peak_nearest_ratio: float = param(
        0.5,
        "take the candidate nearest the predicted edge among those >= this fraction of the strongest"
        " (1 = strongest only, ViSP's rule; below 1 a cast shadow or a stronger neighbour edge pulls less)",
        range=(0.05, 1.0),
    )
    acquisition_nearest_ratio: float = param(
        0.0,
        "peak_nearest_ratio of the acquisition stages (waiting for init, lost) on the coarser pyramid levels"
        " (0 = peak_nearest_ratio; 1 = the strongest candidate, independent of the anchor pose the search starts"
        " from: it fixed the tracker bench's failing init trial but lost 3 of 15 CENTER inits on the chain)",
        range=(0.0, 1.0),
        name=EXPERIMENTAL + "acquisition_nearest_ratio",
    )
    acquisition_hypotheses: int = param(
        3,
        "hypotheses per site on the acquisition's coarser pyramid levels (waiting for init, lost): the chosen"
        " candidate and the next strongest local maxima of |g.n| (>= peak_nearest_ratio of the strongest); at"
        " every IRLS iteration each site takes the one nearest the model line at the current pose (1 = off)",
        range=(1, 4),
    )
    acquisition_hypothesis_iterations: int = param(
        30,
        "IRLS iterations of a stage with several hypotheses per site (the re-association converges in more"
        " iterations than a fit with fixed points)",
        range=(1, 100),
    )
    line_pair_px: float = param(
        6.0,
        "max distance of an opposite-polarity gradient peak that makes a thin line: the site goes to the pair's"
        " midpoint (full resolution; halved per pyramid level; 0 = off)",
        unit="px",
        range=(0.0, 10.0),
    )
    line_pair_ratio: float = param(
        0.5, "the paired peak must be at least this fraction of the strongest", range=(0.0, 1.0)
    )
    line_pair_contrast: str = param(
        "log",
        "how line_pair_ratio compares a line's two peaks: log (|g.n| over the mean grey level either side of"
        " the peak, the log-intensity gradient: a dark trace between a lit and a shaded face has two flanks of"
        " similar log-contrast but unequal grey-level steps) or grey (grey levels / px)",
        choices=("log", "grey"),
    )
    peak_climb: bool = param(
        True,
        "move the chosen search sample uphill to its gradient peak before the sub-pixel parabola (off: the"
        " parabola of a sample on a peak's flank sits at its +-0.5 px clamp, half a pixel from the prediction)",
    )
    acquisition_plain_search: bool = param(
        False,
        "the acquisition stages (waiting for init, lost) search without the climb and with grey-level line pairs"
        " (the rule init_inlier_ratio was set with)",
        name=EXPERIMENTAL + "acquisition_plain_search",
    )
    line_pair_polarity: str = param(
        "dark",
        "which thin lines pair: dark (joint traces; a bright ridge between two edges is left alone) or any",
        choices=("dark", "any"),
    )
    blur_sigma_px: float = param(
        0.0,
        "Gaussian smoothing of the full-resolution image before differentiation (0 = off)",
        unit="px",
        range=(0.0, 5.0),
        name=EXPERIMENTAL + "blur_sigma_px",
    )
    refine_passes: int = param(
        0,
        "extra full-resolution search + fit passes from the refined pose",
        range=(0, 5),
        name=EXPERIMENTAL + "refine_passes",
    )
    refine_range_px: int = param(
        3, "search half-length of the refine passes", unit="px", range=(1, 50), name=EXPERIMENTAL + "refine_range_px"
    )
    max_iterations: int = param(10, "Gauss-Newton iterations per pyramid level", range=(1, 100))
    sigma_min_px: float = param(0.5, "floor of the Tukey scale sigma = 1.4826 MAD", unit="px", range=(0.01, 10.0))
    inlier_max_px: float = param(
        2.0, "a matched site with a larger residual after the fit is an OUTLIER", unit="px", range=(0.1, 20.0)
    )
    outlier_weight: float = param(
        0.5, "a matched site with a smaller Tukey weight after the fit is an OUTLIER", range=(0.0, 1.0)
    )
    min_sites: int = param(
        20, "fewer visible sites than this = no usable measurement (inlier ratio 0)", range=(6, 100000)
    )
    max_sites_per_edge: int = param(200, "cap on sites sampled on one edge", range=(1, 10000))
    init_inlier_ratio: float = param(
        0.6, "inlier ratio needed on init_frames consecutive frames to start TRACKING", range=(0.0, 1.0)
    )
    init_frames: int = param(3, "consecutive good frames (N) needed to initialise", range=(1, 1000))
    tracking_inlier_ratio: float = param(
        0.5, "below this for lost_frames consecutive frames the tracker is LOST", range=(0.0, 1.0)
    )
    lost_frames: int = param(3, "consecutive low-quality frames before LOST", range=(1, 1000))
    max_jump_m: float = param(
        0.5, "largest plausible camera translation between consecutive tracked frames", unit="m", range=(0.0, 100.0)
    )
    max_jump_deg: float = param(
        10.0, "largest plausible camera rotation between consecutive tracked frames", unit="deg", range=(0.0, 180.0)
    )
    init_max_deviation_m: float = param(
        1.0,
        "while initialising, an estimate further than this from its anchor pose is reset",
        unit="m",
        range=(0.0, 100.0),
    )
    init_max_deviation_deg: float = param(15.0, "the same for rotation", unit="deg", range=(0.0, 180.0))
    reset_after_frames: int = param(
        30, "frames without initialising before the estimate is reset to the anchor pose", range=(1, 100000)
    )
    use_occlusion: bool = param(True, "depth-test sites against the template patches (when the template has them)")
    motion_model: str = param(
        "none",
        "pose prior while tracking: 'none' (last pose) or 'constant_velocity'",
        choices=("none", "constant_velocity"),
        name=EXPERIMENTAL + "motion_model",
    )

    def __post_init__(self) -> None:
        self.validate()

    def validate(self, source: str = "edge tracker config") -> None:
        """Raise :class:`ConfigError` naming the parameter, the value and the allowed range."""
        check_fields(self, source)
        if self.init_inlier_ratio < self.tracking_inlier_ratio:
            raise ConfigError(
                f"{source}: init_inlier_ratio={self.init_inlier_ratio} must be >= tracking_inlier_ratio="
                f"{self.tracking_inlier_ratio} (initialise stricter than you track)"
            )

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "<dict>") -> TrackerConfig:
        """Build from a mapping of ROS parameter names (or field names); unknown keys raise :class:`ConfigError`
        (typos must not pass silently)."""
        specs = specs_of(cls)
        by_name = {s.name: s.field for s in specs} | {s.field: s.field for s in specs}
        unknown = sorted(set(data) - set(by_name))
        if unknown:
            raise ConfigError(
                f"{source}: unknown edge tracker parameter(s) {unknown}; known: {sorted(s.name for s in specs)}"
            )
        kw = coerce_numbers(cls, {by_name[k]: v for k, v in data.items()})
        for s in specs:
            if s.type == "bool" and s.field in kw and not isinstance(kw[s.field], bool):
                raise ConfigError(f"{source}: {s.name}={kw[s.field]!r} must be true or false")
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
        names = {s.name for s in specs_of(cls)}
        core = {k: v for k, v in flatten(data).items() if k in names}
        return cls.from_dict(core, source=str(p))
