"""Configuration of the overlay renderer (paper §2.6): layers, blending, splat size, colour map.

One :class:`OverlayConfig` drives the pure core (:class:`~rock_tracking.overlay.renderer.OverlayRenderer`),
the ``overlay_renderer`` node (its parameters have the same names, defaults in
``config/overlay_renderer.yaml``, generated from these fields) and ``rockar overlay-video``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from rock_geometry.errors import ConfigError
from rock_msgs_py.paramspec import check_fields, param

#: Layers the renderer knows, in their default drawing order (first drawn first, later ones on top).
LAYER_NAMES = ("joint_sets", "planar", "wedge", "toppling", "template_edges")
#: Where the occluding depth comes from: every loaded point layer, only the drawn ones, or nothing.
OCCLUSION_SOURCES = ("all", "drawn", "none")


class OverlayError(ConfigError):
    """Invalid overlay input or configuration (layer arrays, camera, config values)."""


def colormap_names() -> list[str]:
    """Names accepted for ``colormap`` (matplotlib's colour maps, from the committed table of
    :mod:`rock_tracking.overlay.colormaps`: no matplotlib import)."""
    from rock_tracking.overlay.colormaps import colormap_names as names

    return names()


@dataclass
class OverlayConfig:
    """Everything that changes how the overlay looks; every field can change between frames.

    Each field is a parameter of the ``overlay_renderer`` node (its description, unit and range below).
    Notes the one-liners leave out:

    - ``point_size_m``: the splat is ``point_size_m * fx / Z`` pixels wide, so it scales with depth and the
      surface looks closed; 0 = ``auto_size_factor`` x the local point spacing (per chunk of the map).
    - ``occlusion``: ``all`` = every loaded point layer (and an extra occluder cloud) hides what is behind it,
      ``drawn`` = only the drawn layers, ``none`` = no cross-layer occlusion (each drawn layer still hides its
      own far points through its z-buffer).  A fragment at depth Z is hidden when
      ``Z > Z_occluder * (1 + occlusion_rel) + occlusion_abs_m``.
    - ``map_max_width_px``: the splat pixel sizes (``min_point_px``, ``max_point_px``, ``lod_px``) are pixels
      of that raster.  Splatting costs grow with the raster area (4x from 640x480 to 1280x720), while the
      map's own detail (its point spacing, 2-5 cm) rarely needs more than ~640 px across a tablet view.
    """

    layers: list[str] = param(["planar"], f"layers drawn, in order (any of {', '.join(LAYER_NAMES)})")
    alpha: float = param(0.6, "map opacity over the image, 0 (invisible) .. 1 (opaque)", range=(0.0, 1.0))
    point_size_m: float = param(
        0.0,
        "splat diameter on the rock; 0 = auto_size_factor x the layer's point spacing",
        unit="m",
        range=(0.0, 100.0),
    )
    auto_size_factor: float = param(
        1.6, "splat diameter / median point spacing when point_size_m is 0", range=(0.1, 20.0)
    )
    min_point_px: float = param(1.0, "smallest splat diameter", unit="px", range=(0.5, 256.0))
    max_point_px: float = param(24.0, "largest splat diameter", unit="px", range=(0.5, 256.0))
    lod_px: float = param(
        1.5,
        "draw a uniform share of a layer's points, with wider splats, where they are denser than this on the"
        " image; 0 = every point",
        unit="px",
        range=(0.0, 64.0),
    )
    reuse_px: float = param(
        0.25,
        "re-use the last frame's map raster (only the blend is redone) while the map moved at most this on it"
        " since it was splatted (a camera held still); 0 = splat every frame",
        unit="px",
        range=(0.0, 4.0),
    )
    threshold: float = param(0.05, "susceptibility below this is not drawn (still occludes)", unit="index")
    value_min: float = param(0.0, "susceptibility at the bottom of the colour map", unit="index")
    value_max: float = param(1.0, "susceptibility at the top of the colour map", unit="index")
    colormap: str = param(
        "turbo", "matplotlib colour map of the susceptibility layers (turbo, viridis, inferno, RdYlGn_r, ...)"
    )
    occlusion: str = param(
        "all", "what hides map points: all loaded layers, the drawn ones, or none", choices=OCCLUSION_SOURCES
    )
    occlusion_rel: float = param(0.02, "relative depth slack of the occlusion test", range=(0.0, 1.0))
    occlusion_abs_m: float = param(0.05, "absolute depth slack of the occlusion test", unit="m", range=(0.0, 100.0))
    edge_width_px: int = param(2, "template edge line width", unit="px", range=(1, 32))
    edge_step_m: float = param(
        0.1, "template edges are tested for occlusion in pieces of this length", unit="m", range=(0.001, 100.0)
    )
    legend: bool = param(True, "draw the legend (colour bar, layer names, J1..Jn)")
    status_line: bool = param(True, "draw the pose status line")
    max_position_std_m: float = param(
        0.0,
        "hide the map when the pose position std (from the covariance) exceeds this; 0 = off",
        unit="m",
        range=(0.0, 1000.0),
    )
    near_m: float = param(0.1, "nearest depth drawn", unit="m", range=(0.001, 1000.0))
    far_m: float = param(1000.0, "farthest depth drawn", unit="m", range=(0.01, 100000.0))
    map_max_width_px: int = param(
        640,
        "map layers are splatted on a raster at most this wide (the camera scaled down, same field of view)"
        " and upsampled to the image (nearest neighbour); 0 = the camera's own size",
        unit="px",
        range=(0, 16384),
    )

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
        check_fields(self, source, error=OverlayError)
        if not self.min_point_px <= self.max_point_px:
            raise bad("min_point_px", "need 0.5 <= min_point_px <= max_point_px <= 256")
        if not self.value_max > self.value_min:
            raise bad("value_max", f"must be greater than value_min = {self.value_min}")
        from rock_tracking.overlay.colormaps import is_colormap  # imports config: not at module top

        if not is_colormap(self.colormap):
            raise bad("colormap", "use a matplotlib colour map name such as turbo, viridis, inferno, RdYlGn_r")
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
