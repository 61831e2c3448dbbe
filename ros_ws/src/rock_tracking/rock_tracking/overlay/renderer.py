"""The AR overlay core (paper §2.6, figs. 18–19): map layers projected onto the live camera image.

:class:`OverlayRenderer` holds the map layers (susceptibility clouds, the joint-set cloud, the
template edges) in the ``slope`` frame and draws them on one camera image for the pose
``T_slope_camera`` of *that* image (maps camera_optical coordinates into the slope frame):

1. frustum culling of the chunked point index (:mod:`rock_tracking.overlay.splat`);
2. occlusion: the loaded point layers (and an optional extra occluder cloud or depth map) are
   splatted into an occluder depth buffer, so points behind nearer rock are not drawn even when
   that rock is not part of the drawn layer (e.g. infeasible rock in front of a planar-feasible
   zone); with one layer and nothing else this pre-pass is skipped (its own z-buffer suffices);
   the pass runs at half resolution (``half_res_occluder``) and its depth, with the occlusion slack,
   is the drawn z-buffer's initial floor;
3. per drawn layer, z-buffer splatting with a splat of ``point_size_m * fx / Z`` pixels,
   colours from the colour map (susceptibility below ``threshold`` is not drawn but occludes)
   or the joint-set palette, alpha blending over the image;
4. template edges cut into short pieces, each drawn when it is not behind the occluder depth;
5. the legend (colour bar with the index range, layer names, J1..Jn), the status line, and an
   amber warning strip when an enabled layer has not been received or is empty.

When the pose is not trustworthy (:func:`rock_tracking.overlay.status.pose_problem`) no map is
drawn, only a banner saying why.  Pure numpy / OpenCV / the C kernels of ``_splat.c`` (no numba): no rclpy.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from rock_geometry.camera import PinholeCamera
from rock_geometry.pose import invert
from rock_geometry.threads import set_native_name
from rock_tracking.overlay.config import LAYER_NAMES, OverlayConfig, OverlayError
from rock_tracking.overlay.legend import (
    EDGE_RGB,
    LAYER_TITLES,
    LegendEntry,
    categorical_colors,
    draw_legend,
    scalar_colors,
)
from rock_tracking.overlay.splat import (
    ChunkIndex,
    blend,
    blend_tables,
    blend_weights,
    build_index,
    chunk_spacing,
    first_per_voxel,
    near_any,
    project_points,
    splat,
    upsample_map,
    visible_chunks,
)
from rock_tracking.overlay.splat import raster as splat_raster
from rock_tracking.overlay.stages import StageClock
from rock_tracking.overlay.status import PoseStatus, draw_banner, draw_status_line, draw_warning, pose_problem

U8 = NDArray[np.uint8]
F32 = NDArray[np.float32]
F64 = NDArray[np.float64]

KINDS = ("scalar", "sets", "rgb", "lines")
DEFAULT_KIND = {"joint_sets": "sets", "planar": "scalar", "wedge": "scalar", "toppling": "scalar"}


def estimate_spacing(index: ChunkIndex) -> float:
    """Median over the chunks of their point spacing [m] (:func:`~rock_tracking.overlay.splat.chunk_spacing`)."""
    sp = index.spacing if index.spacing is not None else chunk_spacing(index)
    return float(np.median(sp)) if sp.size else 0.05


@dataclass
class Layer:
    """One map layer, points sorted by the chunk index (``values`` / ``rgb_in`` in the same order)."""

    name: str
    kind: str
    index: ChunkIndex | None = None
    values: F32 | None = None
    rgb_in: U8 | None = None
    spacing_m: float = 0.05
    labels: tuple[str, ...] = ()
    pieces: tuple[F64, F64, F64] | None = None  # lines: piece start, end, middle (K, 3)
    piece_step_m: float = 0.0
    segments: F64 | None = None
    _color_key: tuple[Any, ...] | None = None
    rgb: U8 | None = None
    weight: U8 | None = None
    a256: NDArray[np.uint16] | None = None
    tables: tuple[NDArray[np.uint16], NDArray[np.uint16]] | None = None  # blend_tables(rgb, a256)
    probe: F64 | None = None  # the first PROBE_PER_CHUNK points of every chunk (a uniform sample: chunks are shuffled)

    @property
    def n_points(self) -> int:
        if self.kind == "lines":
            return 0 if self.segments is None else int(self.segments.shape[0])
        return 0 if self.index is None else self.index.n_points


@dataclass
class _Raster:
    """The map raster of one width: its camera, z / occluder / index / scratch buffers, image-to-raster maps."""

    map_camera: PinholeCamera
    zbuf: F32
    zocc: F32
    ibuf: NDArray[np.int32]
    scratch: NDArray[np.int32]
    rows: NDArray[np.int64]
    cols: NDArray[np.int64]
    #: the raster's camera at half the size and the occluder depth on it (the depth pass at half resolution;
    #: None for odd raster sizes)
    half_camera: PinholeCamera | None = None
    zocc_half: F32 | None = None
    scratch_half: NDArray[np.int32] | None = None
    #: where the last splat left ``zbuf`` / ``ibuf`` non-empty ((v0, v1, u0, u1) inclusive; None: empty everywhere),
    #: so the next splat resets only that box (:meth:`OverlayRenderer._clear`)
    zdirty: tuple[int, int, int, int] | None = None
    idirty: tuple[int, int, int, int] | None = None


@dataclass
class _SplatCache:
    """The drawn layer's splat left in the raster's buffers by the last frame that splatted it (``reuse_px``)."""

    key: tuple[Any, ...]
    probe_uv: F64  # the layer's probe points on the raster at that frame's pose [px]
    box: NDArray[np.int64]
    has_occ: bool  # the occluder depth (raster zocc) was used
    visible_chunks: int
    points_in_view: int


#: probe points per chunk whose image motion decides whether the last splat can be re-used (``reuse_px``)
PROBE_PER_CHUNK = 16


@dataclass
class RenderInfo:
    """What the last :meth:`OverlayRenderer.render` did (for diagnostics and tests)."""

    drawn: bool = False
    problem: str = ""
    warnings: list[str] = field(default_factory=list)
    visible_chunks: dict[str, int] = field(default_factory=dict)
    points_in_view: dict[str, int] = field(default_factory=dict)
    pixels_drawn: dict[str, int] = field(default_factory=dict)
    edges_drawn: int = 0
    raster_px: tuple[int, int] = (0, 0)  # width, height of the map raster used
    ms: float = 0.0
    #: drawn while the merged occluder of the other layers was still being built (``background_occluder``)
    occluder_pending: bool = False
    #: CPU time [ms] of this thread per stage (copy, occluder, splat, blend, edges, legend, status, banner)
    stage_ms: dict[str, float] = field(default_factory=dict)
    #: the map raster of the last splat was re-used (the map moved at most ``reuse_px`` on it since)
    reused: bool = False
    #: how far [raster px] the map's probe points moved since the splat in the buffers (NaN: not measured)
    moved_px: float = float("nan")


class OverlayRenderer:
    """Draws map layers on camera images (see the module docstring).

    Args:
        camera: the calibrated camera of the images (size, K, plumb_bob D).
        config: how to draw; may be replaced between frames with :meth:`set_config`.
    """

    def __init__(
        self,
        camera: PinholeCamera,
        config: OverlayConfig | None = None,
        *,
        background_occluder: bool = False,
        half_res_occluder: bool = True,
    ) -> None:
        """``background_occluder``: build the merged occluder cloud (after a layer change; a few hundred ms
        for million-point maps) in a thread and draw without it meanwhile, instead of stalling a frame
        (the live node); False builds it on the spot (tools, tests: every frame fully occluded).
        ``half_res_occluder``: splat the separate occluder depth pass on a raster half as wide and high (a
        quarter of its fragments; silhouettes of the occluding rock to within one map-raster pixel) when no
        extra depth map is given; False: at the map raster's own size."""
        self.config = config or OverlayConfig()
        self.half_res_occluder = half_res_occluder
        self.layers: dict[str, Layer] = {}
        self.occluder: Layer | None = None
        self._merged: tuple[tuple[Any, ...], Layer] | None = None  # union of the occluding layers (cache)
        self.background_occluder = background_occluder
        self._building: threading.Thread | None = None
        self._version = 0  # bumped by every layer change
        self.info = RenderInfo()
        self.detail = 1.0  # raster scale (set_detail)
        self._rasters: dict[int, _Raster] = {}
        self._cache: _SplatCache | None = None  # the splat in the raster buffers, for reuse_px
        self._occ_last: F32 | None = None  # the occluder depth buffer the last occluder_depth filled
        self.set_camera(camera)

    # --- setup ----------------------------------------------------------------------
    def set_camera(self, camera: PinholeCamera) -> None:
        """Use ``camera`` from now on (images must be camera.width x camera.height)."""
        if not isinstance(camera, PinholeCamera):
            raise OverlayError(f"camera must be a rock_geometry.camera.PinholeCamera, got {type(camera).__name__}")
        self.camera = camera
        self._bounds_core = self._normalised_bounds(camera)
        self._rasters.clear()
        self._cache = None
        self._setup_raster()

    def _setup_raster(self) -> None:
        """The map raster (:attr:`map_camera`: at most ``map_max_width_px`` wide, times :attr:`detail`), its
        buffers and the nearest-neighbour maps from image pixels to raster pixels.  Rasters are kept per
        width, so changing :attr:`detail` back and forth allocates nothing."""
        camera, mw = self.camera, int(self.config.map_max_width_px)
        base = min(mw, camera.width) if mw > 0 else camera.width
        width = min(max(int(round(base * self.detail)), 32), camera.width)
        raster = self._rasters.get(width)
        if raster is None:
            map_camera = camera.scaled(width / camera.width) if width < camera.width else camera
            W, H = map_camera.width, map_camera.height
            raster = _Raster(
                map_camera,
                splat_raster(H, W, np.float32, np.inf),
                splat_raster(H, W, np.float32, np.inf),
                splat_raster(H, W, np.int32, -1),
                splat_raster(H, W, np.int32, -1),
                upsample_map(camera.height, H),
                upsample_map(camera.width, W),
            )
            if H % 2 == 0 and W % 2 == 0 and H >= 64:
                raster.half_camera = map_camera.scaled(0.5)
                raster.zocc_half = splat_raster(H // 2, W // 2, np.float32, np.inf)
                raster.scratch_half = splat_raster(H // 2, W // 2, np.int32, -1)
            self._rasters[width] = raster
        self._raster = raster
        self.map_camera = raster.map_camera
        self._zbuf, self._zocc, self._ibuf, self._scratch = raster.zbuf, raster.zocc, raster.ibuf, raster.scratch
        self._rows, self._cols = raster.rows, raster.cols
        self._half_camera, self._zocc_half = raster.half_camera, raster.zocc_half
        self._scratch_half = raster.scratch_half
        self._bounds = self._bounds_with_margin()

    def set_detail(self, detail: float) -> None:
        """Splat the map on a raster ``detail`` (0 < detail <= 1) times as wide as the configured one: 0.5
        quarters the splatting work (the live node's dynamic resolution when the CPU is short; splat
        sizes in raster pixels scale with it, so the map looks the same, only coarser)."""
        detail = float(detail)
        if not 0.0 < detail <= 1.0:
            raise OverlayError(f"detail = {detail!r} is invalid; use a raster scale in (0, 1]")
        if detail != self.detail:
            self.detail = detail
            self._setup_raster()

    def set_config(self, config: OverlayConfig) -> None:
        """Replace the drawing configuration (validated)."""
        config.validate()
        resize = int(config.map_max_width_px) != int(self.config.map_max_width_px)
        self.config = config
        if resize:
            self._rasters.clear()
            self._setup_raster()
        self._bounds = self._bounds_with_margin()

    @staticmethod
    def _normalised_bounds(camera: PinholeCamera) -> F64:
        """(xmin, xmax, ymin, ymax) of the undistorted normalised coordinates of the image border."""
        W, H = camera.width, camera.height
        n = 64
        us, vs = np.linspace(-0.5, W - 0.5, n), np.linspace(-0.5, H - 0.5, n)
        border = np.concatenate(
            [
                np.stack([us, np.full(n, -0.5)], 1),
                np.stack([us, np.full(n, H - 0.5)], 1),
                np.stack([np.full(n, -0.5), vs], 1),
                np.stack([np.full(n, W - 0.5), vs], 1),
            ]
        )
        xy = camera.undistort_points(border)
        ok = np.isfinite(xy).all(axis=1)
        if not ok.any():
            raise OverlayError("camera: the distortion model does not invert at the image border; check D")
        xy = xy[ok]
        return np.array([xy[:, 0].min(), xy[:, 0].max(), xy[:, 1].min(), xy[:, 1].max()], np.float64)

    def _bounds_with_margin(self) -> F64:
        # splats of points just outside the field still reach into the image
        mx = (0.5 * self.config.max_point_px + 1.0) / self.map_camera.fx
        my = (0.5 * self.config.max_point_px + 1.0) / self.map_camera.fy
        b = self._bounds_core
        return np.array([b[0] - mx, b[1] + mx, b[2] - my, b[3] + my], np.float64)

    def set_layer(
        self,
        name: str,
        xyz: ArrayLike,
        values: ArrayLike | None = None,
        rgb: ArrayLike | None = None,
        kind: str | None = None,
        labels: list[str] | tuple[str, ...] | None = None,
    ) -> Layer:
        """Load (or replace) map layer ``name``.

        Args:
            name: one of :data:`~rock_tracking.overlay.config.LAYER_NAMES`.
            xyz: (N, 3) points [m, slope frame]; for ``template_edges`` (M, 2, 3) segments or a
                LINE_LIST (2M, 3).
            values: (N,) susceptibility index (``scalar``) or joint-set index 0.. (``sets``, -1 = none).
            rgb: (N, 3) uint8 colours (``rgb`` kind).
            kind: ``scalar`` / ``sets`` / ``rgb`` / ``lines``; default by name.
            labels: joint-set names (default J1..Jn).
        """
        if name not in LAYER_NAMES:
            raise OverlayError(f"unknown layer {name!r}; known: {list(LAYER_NAMES)}")
        kind = kind or ("lines" if name == "template_edges" else DEFAULT_KIND.get(name, "scalar"))
        if kind not in KINDS:
            raise OverlayError(f"layer {name}: kind {kind!r} is unknown; use one of {list(KINDS)}")
        if kind == "lines":
            layer = self._lines_layer(name, xyz)
        else:
            index = build_index(np.asarray(xyz, dtype=np.float32).reshape(-1, 3), name=f"layer {name}")
            n = index.n_points
            layer = Layer(name=name, kind=kind, index=index)
            if kind in ("scalar", "sets"):
                if values is None:
                    raise OverlayError(f"layer {name}: kind {kind} needs values (susceptibility or set ids)")
                v = np.asarray(values, dtype=np.float32).reshape(-1)
                if v.shape[0] != n:
                    raise OverlayError(f"layer {name}: {v.shape[0]} values for {n} points")
                layer.values = v[index.order]
            if kind == "rgb" or rgb is not None:
                if rgb is None:
                    raise OverlayError(f"layer {name}: kind rgb needs rgb colours")
                c = np.asarray(rgb, dtype=np.uint8).reshape(-1, 3)
                if c.shape[0] != n:
                    raise OverlayError(f"layer {name}: {c.shape[0]} colours for {n} points")
                layer.rgb_in = np.ascontiguousarray(c[index.order])
            layer.spacing_m = estimate_spacing(index)
            if kind == "sets":
                vals = layer.values if layer.values is not None else np.zeros(0, np.float32)
                n_sets = int(np.nanmax(vals)) + 1 if n and np.isfinite(vals).any() else 0
                n_sets = max(n_sets, len(labels or ()))
                layer.labels = tuple(labels) if labels else tuple(f"J{k + 1}" for k in range(max(n_sets, 0)))
        self.layers[name] = layer
        self._version += 1
        return layer

    def _lines_layer(self, name: str, xyz: ArrayLike) -> Layer:
        S = np.asarray(xyz, dtype=np.float64)
        if S.ndim == 2 and S.shape[1] == 3 and S.shape[0] % 2 == 0:
            S = S.reshape(-1, 2, 3)
        if S.ndim != 3 or S.shape[1:] != (2, 3):
            raise OverlayError(f"layer {name}: segments must be (M, 2, 3) or a LINE_LIST (2M, 3), got {S.shape}")
        if not np.all(np.isfinite(S)):
            raise OverlayError(f"layer {name}: segments contain NaN / inf")
        layer = Layer(name=name, kind="lines", segments=S)
        self._cut_pieces(layer)
        return layer

    def _cut_pieces(self, layer: Layer) -> None:
        S = layer.segments
        assert S is not None
        step = self.config.edge_step_m
        length = np.linalg.norm(S[:, 1] - S[:, 0], axis=1)
        n = np.maximum(np.ceil(length / step).astype(np.int64), 1)
        seg = np.repeat(np.arange(len(S)), n)
        k = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
        t0 = (k / n[seg])[:, None]
        t1 = ((k + 1) / n[seg])[:, None]
        A = S[seg, 0] + t0 * (S[seg, 1] - S[seg, 0])
        B = S[seg, 0] + t1 * (S[seg, 1] - S[seg, 0])
        layer.pieces = (A, B, 0.5 * (A + B))
        layer.piece_step_m = step

    def set_occluder(self, xyz: ArrayLike | None) -> None:
        """An extra cloud [m, slope] that hides map points behind it (e.g. the full SfM cloud); None = none."""
        self._version += 1
        if xyz is None:
            self.occluder = None
            return
        index = build_index(np.asarray(xyz, dtype=np.float32).reshape(-1, 3), name="occluder")
        self.occluder = Layer(name="occluder", kind="rgb", index=index, spacing_m=estimate_spacing(index))

    def remove_layer(self, name: str) -> None:
        """Forget layer ``name`` (no error if it is not loaded)."""
        self.layers.pop(name, None)
        self._version += 1

    # --- colours ----------------------------------------------------------------------
    def _colors(self, layer: Layer) -> tuple[U8, NDArray[np.uint16]]:
        """Per-point colours and blend factors (cached until the colour settings change)."""
        cfg = self.config
        key = (cfg.colormap, cfg.value_min, cfg.value_max, cfg.threshold, cfg.alpha)
        if layer._color_key != key or layer.rgb is None or layer.a256 is None:
            n = layer.n_points
            values = layer.values if layer.values is not None else np.zeros(n, np.float32)
            if layer.kind == "scalar":
                layer.rgb, layer.weight = scalar_colors(
                    values, cfg.colormap, cfg.value_min, cfg.value_max, cfg.threshold
                )
            elif layer.kind == "sets":
                layer.rgb, layer.weight, _ = categorical_colors(values, len(layer.labels))
            else:
                layer.rgb = layer.rgb_in if layer.rgb_in is not None else np.full((n, 3), 255, np.uint8)
                layer.weight = np.full(n, 255, np.uint8)
            layer.a256 = blend_weights(layer.weight, cfg.alpha)
            layer.tables = blend_tables(layer.rgb, layer.a256)
            layer._color_key = key
        return layer.rgb, layer.a256

    def size_m(self, layer: Layer) -> float:
        """Typical splat diameter [m] of ``layer`` (automatic sizes follow each chunk's own spacing)."""
        cfg = self.config
        return cfg.point_size_m if cfg.point_size_m > 0 else cfg.auto_size_factor * layer.spacing_m

    # --- rendering ----------------------------------------------------------------------
    def _splat_into(
        self,
        layer: Layer,
        T_cs: F64,
        zbuf: F32,
        ibuf: NDArray[np.int32],
        occ: F32 | None,
        box: NDArray[np.int64] | None = None,
        camera: PinholeCamera | None = None,
    ) -> tuple[int, int]:
        """Splat ``layer`` on the map raster (or on ``camera``, the same view at ``scale`` x its size: pixel sizes
        scale with it, so the splats cover the same rock)."""
        cfg = self.config
        assert layer.index is not None
        cam = camera if camera is not None else self.map_camera
        scale = cam.width / self.map_camera.width
        vis = visible_chunks(layer.index, T_cs, self._bounds, cfg.near_m, cfg.far_m)
        n_in = splat(
            layer.index,
            vis,
            T_cs,
            cam.K,
            cam.D,
            self._bounds,
            cfg.near_m,
            cfg.far_m,
            cfg.point_size_m,
            cfg.auto_size_factor,
            max(cfg.min_point_px * scale, 0.5),
            cfg.max_point_px * scale,
            zbuf,
            ibuf,
            occ,
            cfg.occlusion_rel,
            cfg.occlusion_abs_m,
            cfg.lod_px * scale,
            box,
        )
        return int(vis[0].size), n_in

    def _depth_pass_layers(self) -> list[Layer]:
        """The point layers of the separate occluder depth pass for the current layers and configuration (the
        merged occluder when it is ready; with ``background_occluder`` its build is started if need be)."""
        cfg = self.config
        drawn_pts = [self.layers[n] for n in cfg.layers if n in self.layers and self.layers[n].kind != "lines"]
        if cfg.occlusion == "none":
            occs: list[Layer] = []
        elif cfg.occlusion == "drawn":
            occs = list(drawn_pts)
        else:
            occs = [ly for ly in self.layers.values() if ly.kind != "lines"]
        if self.occluder is not None and cfg.occlusion != "none":
            occs.append(self.occluder)
        occs = [ly for ly in occs if ly.n_points]
        # With one drawn layer, its own z-buffer already hides what lies behind its points: only occluder
        # points away from it (e.g. where a susceptibility layer has no value) need the separate depth pass.
        own = drawn_pts[0] if len(drawn_pts) == 1 and drawn_pts[0].n_points else None
        if own is not None and occs:
            occs = self._occluders_ready(occs, own)
        elif len(occs) > 1:
            occs = self._occluders_ready(occs, None)
        return [ly for ly in occs if ly.n_points and ly is not own]

    def prepare_occluder(self) -> bool:
        """Build (or, with ``background_occluder``, start building) the merged occluder for the current layers
        and configuration now rather than at the first frame; True when no build is left running."""
        self._depth_pass_layers()
        return self._building is None or not self._building.is_alive()

    def occluder_depth(self, T_slope_camera: ArrayLike, depth: F32 | None = None) -> F32 | None:
        """The occluder z-depth buffer [m] (inf = free) on the map raster (:attr:`map_camera`) for this pose, or
        None if there is none; with ``half_res_occluder`` and no ``depth``, on that raster at half the width and
        height (:func:`~rock_tracking.overlay.splat.splat` samples it at ``(v // 2, u // 2)``).  ``depth``: an
        extra z-depth map at the camera's or the raster's size."""
        T_cs = invert(np.asarray(T_slope_camera, dtype=np.float64))
        occs = self._depth_pass_layers()
        self._cache = None  # the raster's occluder buffer is about to change
        if depth is None and not occs:
            return None  # the drawn layer occludes itself through its own z-buffer
        half = depth is None and self.half_res_occluder and self._zocc_half is not None
        zocc, scratch = self._zocc, self._scratch
        if half and self._zocc_half is not None and self._scratch_half is not None:
            zocc, scratch = self._zocc_half, self._scratch_half
        zocc.fill(np.inf)
        for ly in occs:
            self._splat_into(ly, T_cs, zocc, scratch, None, camera=self._half_camera if half else None)
        if depth is not None:
            d = np.asarray(depth, dtype=np.float32)
            full = (self.camera.height, self.camera.width)
            if d.shape == full and d.shape != zocc.shape:
                d = d[self._rows_down()][:, self._cols_down()]
            if d.shape != zocc.shape:
                raise OverlayError(f"depth map is {d.shape}, the camera is {full}; render it at the camera size")
            np.minimum(zocc, np.where(np.isfinite(d) & (d > 0), d, np.inf), out=zocc)
        self._occ_last = zocc
        return zocc

    def _rows_down(self) -> NDArray[np.int64]:
        """Image row sampled for each map-raster row (its pixel centre), for resampling full-size inputs."""
        return upsample_map(self.map_camera.height, self.camera.height)

    def _cols_down(self) -> NDArray[np.int64]:
        return upsample_map(self.map_camera.width, self.camera.width)

    def _occluders_ready(self, layers: list[Layer], minus: Layer | None) -> list[Layer]:
        """[the merged occluder] when it is built for the current layers; with ``background_occluder`` and
        while it is being built: [] (the drawn layer still hides what is behind its own points)."""
        key = self._merged_key(layers, minus)
        if not self.background_occluder or (self._merged is not None and self._merged[0] == key):
            return [self._merged_occluder(layers, minus)]
        if self._building is None or not self._building.is_alive():
            self._building = threading.Thread(
                target=self._build_occluder, args=(list(layers), minus), name="occluder-build", daemon=True
            )
            self._building.start()
        return []

    def _build_occluder(self, layers: list[Layer], minus: Layer | None) -> None:
        set_native_name()
        self._merged_occluder(layers, minus)

    def _merged_key(self, layers: list[Layer], minus: Layer | None) -> tuple[Any, ...]:
        return (self._version, *(ly.name for ly in layers), minus.name if minus is not None else None)

    def _merged_occluder(self, layers: list[Layer], minus: Layer | None = None) -> Layer:
        """One occluder cloud for several layers: their union thinned to one point per voxel of half the
        smallest spacing (the map layers share most points: one depth pass instead of one per layer).
        ``minus``: leave out the points within one spacing of this layer's points (the drawn layer, which
        hides what is behind it through its own z-buffer). Cached until a layer changes."""
        key = self._merged_key(layers, minus)
        if self._merged is not None and self._merged[0] == key:
            return self._merged[1]
        P = np.concatenate([ly.index.points for ly in layers if ly.index is not None])
        P = P[first_per_voxel(P, 0.5 * min(ly.spacing_m for ly in layers))]
        if minus is not None and minus.index is not None and len(P):
            P = P[~near_any(P, minus.index.points, minus.spacing_m)]
        if len(P):
            index = build_index(P, name="merged occluder")
            merged = Layer(name="occluder", kind="rgb", index=index, spacing_m=estimate_spacing(index))
        else:
            merged = Layer(name="occluder", kind="rgb")
        self._merged = (key, merged)
        return merged

    def splat_layer(
        self, name: str, T_slope_camera: ArrayLike, depth: F32 | None = None
    ) -> tuple[F32, NDArray[np.int64]]:
        """Z-buffer ``(h, w)`` [m] and the winning point per pixel ``(h, w)`` as an index into the points given
        to :meth:`set_layer` (-1 = none), with the occlusion of :meth:`render`, on the map raster
        (:attr:`map_camera`: the camera's size unless it is wider than ``map_max_width_px``).  For tests
        and tools."""
        layer = self._layer(name)
        T = np.asarray(T_slope_camera, dtype=np.float64)
        occ = self.occluder_depth(T, depth)
        H, W = self._zbuf.shape
        zbuf = splat_raster(H, W, np.float32, np.inf)
        ibuf = splat_raster(H, W, np.int32, -1)
        self._splat_into(layer, invert(T), zbuf, ibuf, occ)
        assert layer.index is not None
        out = np.where(ibuf >= 0, layer.index.order[np.maximum(ibuf, 0)], -1)
        return np.where(ibuf >= 0, zbuf, np.float32(np.inf)), out  # (with an occluder, its floor where empty)

    def project_layer(self, name: str, T_slope_camera: ArrayLike) -> F64:
        """Sub-pixel image positions ``(N, 2)`` [px] of a point layer's points (original order; NaN behind)."""
        layer = self._layer(name)
        assert layer.index is not None
        uv = project_points(self.camera, layer.index.points, invert(np.asarray(T_slope_camera, dtype=np.float64)))
        out: F64 = np.empty_like(uv, dtype=np.float64)
        out[layer.index.order] = uv
        return out

    def _layer(self, name: str) -> Layer:
        if name not in self.layers or self.layers[name].kind == "lines":
            raise OverlayError(f"point layer {name!r} is not loaded; loaded: {sorted(self.layers)}")
        return self.layers[name]

    def render(
        self,
        image: U8,
        T_slope_camera: ArrayLike | None,
        status: PoseStatus | None = None,
        depth: F32 | None = None,
        *,
        in_place: bool = False,
    ) -> U8:
        """The overlay of the enabled layers on ``image`` (H, W, 3) uint8 RGB for pose ``T_slope_camera``.

        ``T_slope_camera`` (4x4, camera_optical -> slope) must be the pose computed for this very image
        (see :class:`~rock_tracking.overlay.stamps.StampMatcher`); None = no pose.  ``status``: pose
        source etc. (default: EDGE, numbers unknown).  ``depth``: optional (H, W) z-depth [m] of the
        scene that also occludes map points.  Returns a new RGB image; :attr:`info` says what was drawn.
        ``in_place``: draw on ``image`` itself when it is a writable C-contiguous array (saves a copy of the
        frame: the live node's decoded frames are its own), and return it.
        """
        t0 = time.perf_counter()
        clock = StageClock()
        cfg = self.config
        img = np.asarray(image)
        W, H = self.camera.width, self.camera.height
        if img.dtype != np.uint8 or img.shape != (H, W, 3):
            raise OverlayError(
                f"overlay image must be ({H}, {W}, 3) uint8 RGB for the {W}x{H} camera, got {img.shape} {img.dtype}"
            )
        writable = in_place and img.flags.writeable and img.flags.c_contiguous and isinstance(image, np.ndarray)
        out = img if writable else img.copy()
        st = status if status is not None else PoseStatus(source="EDGE")
        info = RenderInfo(stage_ms=clock.ms)
        self.info = info
        info.problem = pose_problem(
            None if T_slope_camera is None else np.asarray(T_slope_camera), st, cfg.max_position_std_m
        )
        for name in cfg.layers:
            if name not in self.layers:
                info.warnings.append(f"layer {name} is enabled but has not been received")
            elif self.layers[name].n_points == 0:
                info.warnings.append(f"layer {name} is empty")
        clock.lap("copy")
        if info.problem:
            draw_banner(out, "MAP HIDDEN - POSE NOT TRUSTED", info.problem)
            if info.warnings:
                draw_warning(out, "; ".join(info.warnings))
            if cfg.status_line:
                draw_status_line(out, st)
            clock.lap("banner")
            info.ms = (time.perf_counter() - t0) * 1e3
            return out
        T = np.asarray(T_slope_camera, dtype=np.float64)
        T_cs = invert(T)
        points = [
            ly for n in cfg.layers if (ly := self.layers.get(n)) is not None and ly.kind != "lines" and ly.n_points > 0
        ]
        # one drawn point layer (the usual case) whose splat is still in the raster buffers: re-used while the
        # map moved at most reuse_px on the raster since (a camera held still redraws nothing but the blend)
        cache, probe_uv = self._reusable(points, T_cs, depth, info)
        occ = (self._occ_last if cache.has_occ else None) if cache is not None else self.occluder_depth(T, depth)
        info.occluder_pending = self._building is not None and self._building.is_alive()
        info.reused = cache is not None
        clock.lap("occluder")
        drawn_z: F32 | None = None
        for layer in points:
            name = layer.name
            if cache is not None:
                nvis, n_in, box = cache.visible_chunks, cache.points_in_view, cache.box
            else:
                self._clear(self._raster, floor=occ is not None)
                rh, rw = self._zbuf.shape
                box = np.array([rh, -1, rw, -1], np.int64)
                nvis, n_in = self._splat_into(layer, T_cs, self._zbuf, self._ibuf, occ, box)
                self._raster.idirty = (int(box[0]), int(box[1]), int(box[2]), int(box[3]))
                self._raster.zdirty = (0, rh - 1, 0, rw - 1) if occ is not None else self._raster.idirty
                if probe_uv is not None:
                    key = self._splat_key(layer)
                    self._cache = _SplatCache(key, probe_uv, box, occ is not None, nvis, n_in)
            rgb, a256 = self._colors(layer)
            clock.lap("splat")
            info.visible_chunks[name] = nvis
            info.points_in_view[name] = n_in
            info.pixels_drawn[name] = blend(out, self._ibuf, rgb, a256, self._rows, self._cols, box, layer.tables)
            if occ is None:  # (a copy when the next layer's splat reuses the buffer)
                z = self._zbuf if len(points) == 1 else self._zbuf.copy()
                drawn_z = z if drawn_z is None else np.minimum(drawn_z, z)
            clock.lap("blend")
        edges = self.layers.get("template_edges")
        if "template_edges" in cfg.layers and edges is not None and edges.n_points:
            info.edges_drawn = self._draw_edges(out, edges, T_cs, occ if occ is not None else drawn_z)
            clock.lap("edges")
        if cfg.legend:
            draw_legend(out, self.legend_entries())
            clock.lap("legend")
        if info.warnings:
            draw_warning(out, "; ".join(info.warnings))
        if cfg.status_line:
            draw_status_line(out, st)
        clock.lap("status")
        info.drawn = True
        info.raster_px = (self.map_camera.width, self.map_camera.height)
        info.ms = (time.perf_counter() - t0) * 1e3
        return out

    @staticmethod
    def _clear(raster: _Raster, floor: bool) -> None:
        """Empty the raster's z / index buffers for a new splat: only the boxes the last splat wrote (the rest is
        still empty).  ``floor``: the splat replaces the whole z-buffer by the occluder's floor anyway."""
        if raster.idirty is not None:
            v0, v1, u0, u1 = raster.idirty
            if v1 >= v0 and u1 >= u0:
                raster.ibuf[v0 : v1 + 1, u0 : u1 + 1] = -1
            raster.idirty = None
        if raster.zdirty is not None and not floor:
            v0, v1, u0, u1 = raster.zdirty
            if v1 >= v0 and u1 >= u0:
                raster.zbuf[v0 : v1 + 1, u0 : u1 + 1] = np.inf
            raster.zdirty = None

    def _splat_key(self, layer: Layer) -> tuple[Any, ...]:
        """What a splat in the raster buffers depends on besides the pose (``reuse_px``)."""
        cfg = self.config
        merged = self._merged[1] if self._merged is not None else None
        return (
            layer.name,
            self._version,
            id(self.camera),
            self.map_camera.width,
            self.map_camera.height,
            self._building is not None and self._building.is_alive(),  # drawn without the merged occluder
            id(merged),
            tuple(cfg.layers),
            cfg.point_size_m,
            cfg.auto_size_factor,
            cfg.min_point_px,
            cfg.max_point_px,
            cfg.lod_px,
            cfg.occlusion,
            cfg.occlusion_rel,
            cfg.occlusion_abs_m,
            cfg.near_m,
            cfg.far_m,
        )

    def _probe(self, layer: Layer) -> F64:
        """The layer's probe points (the first :data:`PROBE_PER_CHUNK` of each chunk: a uniform sample) [m]."""
        if layer.probe is None:
            index = layer.index
            assert index is not None
            n = np.minimum(index.end - index.start, PROBE_PER_CHUNK)
            take = np.repeat(index.start, n) + (np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n))
            layer.probe = np.ascontiguousarray(index.points[take], dtype=np.float64)
        return layer.probe

    def _reusable(
        self, points: list[Layer], T_cs: F64, depth: F32 | None, info: RenderInfo
    ) -> tuple[_SplatCache | None, F64 | None]:
        """(the cached splat if it can be drawn again for pose ``T_cs``, else None; the probe points' raster
        positions at ``T_cs`` when this frame's splat may be cached, else None).  Reuse needs ``reuse_px`` > 0,
        one drawn point layer, no extra depth map, the same layers / configuration / raster / occluder as the
        cached splat, and every probe point in or near the raster to have moved at most ``reuse_px`` on it."""
        cfg = self.config
        if cfg.reuse_px <= 0 or len(points) != 1 or depth is not None:
            self._cache = None
            return None, None
        layer = points[0]
        uv = project_points(self.map_camera, self._probe(layer), T_cs)
        cache = self._cache
        if cache is None or cache.key != self._splat_key(layer):
            return None, uv
        W, H, m = self.map_camera.width, self.map_camera.height, float(cfg.max_point_px)
        old = cache.probe_uv
        with np.errstate(invalid="ignore"):
            near = (old[:, 0] >= -m) & (old[:, 0] <= W + m) & (old[:, 1] >= -m) & (old[:, 1] <= H + m)
            near |= (uv[:, 0] >= -m) & (uv[:, 0] <= W + m) & (uv[:, 1] >= -m) & (uv[:, 1] <= H + m)
            d = np.hypot(uv[near, 0] - old[near, 0], uv[near, 1] - old[near, 1])
        if d.size == 0:
            moved = 0.0 if cache.points_in_view == 0 else float("inf")
        else:  # a probe in view on one side and behind the camera on the other: NaN, re-splat
            moved = float(np.max(d)) if np.all(np.isfinite(d)) else float("inf")
        info.moved_px = moved
        return (cache, None) if moved <= cfg.reuse_px else (None, uv)

    def _draw_edges(self, out: U8, layer: Layer, T_cs: F64, zdepth: F32 | None) -> int:
        cfg = self.config
        if layer.piece_step_m != cfg.edge_step_m:
            self._cut_pieces(layer)
        assert layer.pieces is not None
        A, B, M = layer.pieces
        R, t = T_cs[:3, :3], T_cs[:3, 3]
        Ac, Bc, Mc = A @ R.T + t, B @ R.T + t, M @ R.T + t
        b = self._bounds
        with np.errstate(invalid="ignore", divide="ignore"):
            ok = (Ac[:, 2] > cfg.near_m) & (Bc[:, 2] > cfg.near_m)
            for P in (Ac, Bc):
                x, y = P[:, 0] / P[:, 2], P[:, 1] / P[:, 2]
                ok &= (x >= b[0]) & (x <= b[1]) & (y >= b[2]) & (y <= b[3])
        if not ok.any():
            return 0
        ua, ub, um = (project_points(self.camera, P[ok]) for P in (Ac, Bc, Mc))
        if zdepth is not None:  # on the map raster: image pixel centres scaled by the raster's factor
            H, W = zdepth.shape
            sx, sy = W / self.camera.width, H / self.camera.height
            iu = np.clip(np.floor((um[:, 0] + 0.5) * sx).astype(np.int64), 0, W - 1)
            iv = np.clip(np.floor((um[:, 1] + 0.5) * sy).astype(np.int64), 0, H - 1)
            # an edge lies on the boundary of its faces: allow twice the occlusion slack
            zo = zdepth[iv, iu]
            vis = Mc[ok, 2] <= zo * (1.0 + 2 * cfg.occlusion_rel) + 2 * cfg.occlusion_abs_m
            ua, ub = ua[vis], ub[vis]
        if not len(ua):
            return 0
        shift = 4
        pts = np.round(np.stack([ua, ub], axis=1) * (1 << shift)).astype(np.int32)
        cv2.polylines(out, list(pts), False, EDGE_RGB, int(cfg.edge_width_px), cv2.LINE_AA, shift)
        return int(len(pts))

    def legend_entries(self) -> tuple[LegendEntry, ...]:
        """Legend blocks of the enabled, loaded layers (one colour bar shared by susceptibility layers)."""
        cfg = self.config
        entries: list[LegendEntry] = []
        scalar = [n for n in cfg.layers if n in self.layers and self.layers[n].kind == "scalar"]
        if scalar:
            title = " + ".join(LAYER_TITLES.get(n, n) for n in scalar)
            entries.append(LegendEntry("bar", title, cfg.colormap, cfg.value_min, cfg.value_max, cfg.threshold))
        for n in cfg.layers:
            ly = self.layers.get(n)
            if ly is None:
                continue
            if ly.kind == "sets":
                _, _, k = categorical_colors(np.arange(len(ly.labels)), len(ly.labels))
                pal, _, _ = categorical_colors(np.arange(k), k)
                entries.append(
                    LegendEntry(
                        "sets", LAYER_TITLES.get(n, n), labels=ly.labels, colors=tuple(map(tuple, pal.tolist()))
                    )
                )
            elif ly.kind == "lines":
                entries.append(LegendEntry("line", LAYER_TITLES.get(n, n), colors=(EDGE_RGB,)))
        return tuple(entries)
