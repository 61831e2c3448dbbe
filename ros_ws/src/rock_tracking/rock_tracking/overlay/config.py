"""Configuration of the overlay renderer (paper §2.6): layers, blending, splat size, colour map.

One :class:`OverlayConfig` drives the pure core (:class:`~rock_tracking.overlay.renderer.OverlayRenderer`),
the ``overlay_renderer`` node (its parameters have the same names, defaults in
``config/overlay_renderer.yaml``) and ``rockar overlay-video``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from rock_geometry.errors import ConfigError

#: Layers the renderer knows, in their default drawing order (first drawn first, later ones on top).
LAYER_NAMES = ("joint_sets", "planar", "wedge", "toppling", "template_edges")
#: Where the occluding depth comes from: every loaded point layer, only the drawn ones, or nothing.
OCCLUSION_SOURCES = ("all", "drawn", "none")


class OverlayError(ConfigError):
    """Invalid overlay input or configuration (layer arrays, camera, config values)."""


def colormap_names() -> list[str]:
    """Names accepted for ``colormap`` (matplotlib's registered colour maps)."""
    import matplotlib

    return sorted(matplotlib.colormaps)


@dataclass
class OverlayConfig:
    """Everything that changes how the overlay looks; every field can change between frames.

    Attributes:
        layers: layers to draw, in drawing order (subset of :data:`LAYER_NAMES`).
        alpha: opacity of the map over the image, 0 (invisible) .. 1 (opaque).
        point_size_m: splat diameter on the rock surface [m]; the splat is ``point_size_m * fx / Z``
            pixels wide, so it scales with depth and the surface looks closed.  0 = automatic:
            ``auto_size_factor`` x the local point spacing (per chunk of the map).
        auto_size_factor: multiplier of the median point spacing when ``point_size_m`` is 0.
        min_point_px / max_point_px: clamp of the splat diameter [px].
        lod_px: level of detail: where a layer's points are closer than this on the image [px], only a
            uniform share of them is drawn with wider splats (0 = always every point).
        threshold: susceptibility below this is not drawn (still occludes what lies behind it).
        value_min / value_max: range of the colour map for susceptibility layers (index units).
        colormap: matplotlib colour map name for susceptibility layers.
        occlusion: ``all`` = every loaded point layer (and an extra occluder cloud) hides what is
            behind it, ``drawn`` = only the drawn layers, ``none`` = no cross-layer occlusion (each
            drawn layer still hides its own far points through its z-buffer).
        occlusion_rel / occlusion_abs_m: a fragment at depth Z is hidden when
            ``Z > Z_occluder * (1 + occlusion_rel) + occlusion_abs_m``.
        edge_width_px: line width of template edges [px]; edge_step_m: edges are cut into pieces of
            this length [m] whose visibility is tested one by one.
        legend / status_line: draw the legend (colour bar, layer names, J1..Jn) and the status line.
        max_position_std_m: the pose is not trusted when its position standard deviation (from the
            covariance) exceeds this [m]; 0 = do not check.
        near_m / far_m: depth range drawn [m].
        map_max_width_px: the map layers are splatted on a raster at most this wide (the camera
            scaled down, same field of view) and drawn on the full-size image by nearest-neighbour
            upsampling; the splat pixel sizes (``min_point_px``, ``max_point_px``, ``lod_px``) are
            pixels of that raster.  Splatting costs grow with the raster area (4x from 640x480 to
            1280x720), while the map's own detail (its point spacing, 2-5 cm) rarely needs more
            than ~640 px across a tablet view.  0 = always the camera's own size.
    """

    layers: list[str] = field(default_factory=lambda: ["planar"])
    alpha: float = 0.6
    point_size_m: float = 0.0
    auto_size_factor: float = 1.6
    min_point_px: float = 1.0
    max_point_px: float = 24.0
    lod_px: float = 1.5
    threshold: float = 0.05
    value_min: float = 0.0
    value_max: float = 1.0
    colormap: str = "turbo"
    occlusion: str = "all"
    occlusion_rel: float = 0.02
    occlusion_abs_m: float = 0.05
    edge_width_px: int = 2
    edge_step_m: float = 0.1
    legend: bool = True
    status_line: bool = True
    max_position_std_m: float = 0.0
    near_m: float = 0.1
    far_m: float = 1000.0
    map_max_width_px: int = 640

    def __post_init__(self) -> None:
        self.validate()

    def validate(self, source: str = "overlay config") -> None:
        """Raise :class:`OverlayError` naming ``source``, the field, its value and the allowed range."""

        def bad(name: str, allowed: str) -> OverlayError:
            return OverlayError(f"{source}: {name} = {getattr(self, name)!r} is invalid; {allowed}")

        self.layers = list(self.layers)
        unknown = [x for x in self.layers if x not in LAYER_NAMES]
        if unknown:
            raise OverlayError(f"{source}: unknown layer(s) {unknown} in layers; known: {list(LAYER_NAMES)}")
        if len(set(self.layers)) != len(self.layers):
            raise bad("layers", "name each layer once")
        for name in ("alpha",):
            if not 0.0 <= float(getattr(self, name)) <= 1.0:
                raise bad(name, "use a value in [0, 1]")
        if not 0.0 <= self.point_size_m <= 100.0:
            raise bad("point_size_m", "use 0 (automatic) or a splat diameter in (0, 100] m")
        if not 0.1 <= self.auto_size_factor <= 20.0:
            raise bad("auto_size_factor", "use a value in [0.1, 20]")
        if not 0.5 <= self.min_point_px <= self.max_point_px <= 256.0:
            raise bad("min_point_px", "need 0.5 <= min_point_px <= max_point_px <= 256")
        if not 0.0 <= self.lod_px <= 64.0:
            raise bad("lod_px", "use 0 (off) or a spacing in (0, 64] px")
        if not self.value_max > self.value_min:
            raise bad("value_max", f"must be greater than value_min = {self.value_min}")
        if self.colormap not in colormap_names():
            raise bad("colormap", "use a matplotlib colour map name such as turbo, viridis, inferno, RdYlGn_r")
        if self.occlusion not in OCCLUSION_SOURCES:
            raise bad("occlusion", f"use one of {list(OCCLUSION_SOURCES)}")
        if not 0.0 <= self.occlusion_rel <= 1.0:
            raise bad("occlusion_rel", "use a value in [0, 1]")
        if not 0.0 <= self.occlusion_abs_m <= 100.0:
            raise bad("occlusion_abs_m", "use a value in [0, 100] m")
        if not 1 <= int(self.edge_width_px) <= 32:
            raise bad("edge_width_px", "use 1..32 px")
        if not 0.001 <= self.edge_step_m <= 100.0:
            raise bad("edge_step_m", "use a value in [0.001, 100] m")
        if not 0.0 <= self.max_position_std_m <= 1000.0:
            raise bad("max_position_std_m", "use 0 (off) or a limit in m")
        if not (int(self.map_max_width_px) == 0 or 32 <= int(self.map_max_width_px) <= 16384):
            raise bad("map_max_width_px", "use 0 (the camera's size) or a raster width in [32, 16384] px")
        if not 0.0 < self.near_m < self.far_m:
            raise bad("near_m", f"need 0 < near_m < far_m = {self.far_m}")

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "<dict>") -> OverlayConfig:
        """Build from a mapping (YAML ``ros__parameters`` style); unknown keys raise :class:`OverlayError`."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise OverlayError(f"{source}: unknown overlay option(s) {unknown}; known: {sorted(names)}")
        cfg = cls.__new__(cls)
        base = cls()
        for f in dataclasses.fields(cls):
            value = data.get(f.name, getattr(base, f.name))
            default = getattr(base, f.name)
            try:
                if isinstance(default, bool):
                    value = bool(value)
                elif isinstance(default, int):
                    value = int(value)
                elif isinstance(default, float):
                    value = float(value)
                elif isinstance(default, list):
                    value = [str(v) for v in value]
            except (TypeError, ValueError) as exc:
                raise OverlayError(f"{source}: {f.name} = {value!r} has the wrong type ({exc})") from exc
            setattr(cfg, f.name, value)
        cfg.validate(source)
        return cfg

    def replace(self, **changes: Any) -> OverlayConfig:
        """A validated copy with ``changes`` applied."""
        return OverlayConfig.from_dict({**dataclasses.asdict(self), **changes}, source="overlay config change")
