"""The template build: TIR -> VGSI sweep -> chosen pose -> Pro-SP (or ALL / CENTER) -> template file + report.

``build(...)`` works on arrays; :func:`build_template` (also exported by
``rockar_tools.cli_template``) takes file paths or loaded objects.
"""

from __future__ import annotations

import copy
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from rock_geometry.errors import ConfigError
from rock_geometry.template import EdgeTemplate, TemplateError, camera_dict, save_template
from rock_susceptibility.cloud_io import read_mesh
from rock_susceptibility.template.baselines import BaselineParams, extract_baseline
from rock_susceptibility.template.geometry import MeshTopology, weld_vertices
from rock_susceptibility.template.planes import (
    StructuralPlane,
    assign_faces,
    fill_label_holes,
    grow_patches,
    load_planes,
    select_dominant,
)
from rock_susceptibility.template.prosp import ContourParams, EdgeSet, extract_prosp, faces_in_view
from rock_susceptibility.template.report import write_report
from rock_susceptibility.template.result import BuildResult
from rock_susceptibility.template.tir import TIR, camera_path, tir_from_config
from rock_susceptibility.template.vgsi import VgsiParams, VgsiResult, ViewScore, segment_gradient_support, sweep
from rock_susceptibility.template.views import MeshView

__all__ = ["DEFAULTS", "BuildResult", "build", "build_template", "load_config"]

DEFAULTS: dict[str, Any] = {
    "format_version": 1,
    # design camera (the tablet): K 3x3 [px], size [px]; or camera_yaml: a camera_calibration_parsers file
    "camera": {"width": 1280, "height": 720, "K": [[1050.0, 0.0, 639.5], [0.0, 1050.0, 359.5], [0.0, 0.0, 1.0]]},
    "camera_yaml": None,
    "tir": {
        "corners": None,  # 4 x [x, y, z] slope frame [m]; None = derive from the main slope plane
        "width_m": 12.0,
        "height_m": 4.0,
        "observer_height_m": 1.6,
        "observer_distance_m": 8.0,
        "center_xy": None,
        "ground_z": None,
    },
    "dominant": {"min_points": 1500, "min_area_m2": None},
    "assign": {
        "dist_tol_m": 0.05,
        "angle_tol_deg": 12.0,
        "radius_m": 0.15,
        "grow_m": 0.4,
        "grow_smooth_deg": 10.0,
        "max_hole_m2": 0.5,
    },
    "vgsi": {
        "positions": 21,
        "step_m": None,
        "path_length_m": None,
        "render_scale": 0.5,
        "canny_low": 40,
        "canny_high": 110,
        "blur_px": 3,
        "support_px": 2.0,
        "crease_deg": 20.0,
        "laplace_mm": 12.0,
        "max_view_angle_deg": 75.0,
        "min_plane_frac": 0.003,
        "min_support": 0.5,
        "min_boundary_frac": 0.2,
        "obs_exponent": 0.5,  # score = paper score x observability^obs_exponent (vgsi.combine_score; 0 = paper)
        "sun_dir": None,
    },
    "prosp": {
        "min_edge_angle_deg": 20.0,
        "simplify_tol_m": 0.01,
        "simplify_step_frac": 0.3,
        "simplify_max_m": 0.05,
        "min_polyline_m": 0.15,
        "majority_window": 5,
        "snap_to_crease": True,
        "snap_max_m": 0.03,
        "snap_plane_max_m": 0.10,
        "min_segment_support": 0.5,  # drop segments with less Canny support in the chosen view (0 = keep all)
    },
    "baseline": {"laplace_mm": 12.0, "normal_threshold_deg": 30.0, "center_fraction": 0.5, "simplify_tol_m": 0.01},
    "report": {"enabled": True, "images": True},
}


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in (over or {}).items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def load_config(config: str | Path | dict[str, Any] | None) -> dict[str, Any]:
    """template.yaml (format_version 1) merged over :data:`DEFAULTS`; a dict is merged the same way."""
    if config is None:
        return copy.deepcopy(DEFAULTS)
    if isinstance(config, dict):
        doc = config
        src = "<dict>"
    else:
        src = str(config)
        try:
            doc = yaml.safe_load(Path(config).read_text()) or {}
        except FileNotFoundError as exc:
            raise ConfigError(f"{src}: template config not found") from exc
        except yaml.YAMLError as exc:
            raise ConfigError(f"{src}: not valid YAML ({exc})") from exc
        if not isinstance(doc, dict):
            raise ConfigError(f"{src}: expected a mapping at top level")
        if "template" in doc and isinstance(doc["template"], dict) and "format_version" not in doc:
            doc = doc["template"]  # a section of a `rockar prepare all` config
    version = doc.get("format_version", 1)
    if version != 1:
        from rock_geometry.errors import FormatVersionError

        raise FormatVersionError(f"{src}: template config format_version {version!r} is not supported (expected 1)")
    unknown = set(doc) - set(DEFAULTS)
    if unknown:
        raise ConfigError(f"{src}: unknown template config keys {sorted(unknown)}; known: {sorted(DEFAULTS)}")
    return _merge(DEFAULTS, doc)


def _design_camera(cfg: dict[str, Any]) -> dict[str, Any]:
    if cfg.get("camera_yaml"):
        # lazy: rock_geometry.camera loads ROS message packages (sensor_msgs), which need rosenv applied first
        # and which a build from a K matrix does not need
        from rock_msgs_py import rosenv

        rosenv.apply()
        from rock_geometry.camera import PinholeCamera

        cam = PinholeCamera.from_yaml(cfg["camera_yaml"])
        return camera_dict(cam.K, cam.width, cam.height, cam.D, cam.distortion_model)
    c = cfg["camera"]
    try:
        return camera_dict(c["K"], c["width"], c["height"], c.get("D"), c.get("distortion_model", "plumb_bob"))
    except (KeyError, TemplateError) as exc:
        raise ConfigError(f"template config camera is invalid ({exc}); give width, height and K (3x3)") from exc


@dataclass
class MeshSetup:
    """The mesh prepared for the build: the render view, the welded geometry and the face assignment.

    Attributes:
        view: renders the original mesh (texture / colours).
        vertices, faces: the welded mesh (shared vertices) the geometry works on.
        topology: its edge topology.
        tir: the Tracking Initialization Rectangle.
        positions: (P,) positions along the TIR camera path [m]; ``poses`` the T_slope_camera there.
        dominant: the dominant structural planes, by id in ``plane_map``.
        face_plane: (F,) dominant plane id per face, -1 = none.
    """

    view: MeshView
    vertices: NDArray[np.float64]
    faces: NDArray[np.int64]
    topology: MeshTopology
    tir: TIR
    positions: NDArray[np.float64]
    poses: list[NDArray[np.float64]]
    dominant: list[StructuralPlane]
    plane_map: dict[int, StructuralPlane]
    face_plane: NDArray[np.int64]


@dataclass
class Extraction:
    """The template edges of one kind and the parameters that made them."""

    edges: EdgeSet
    params: dict[str, Any]
    patches: dict[str, NDArray[Any]] | None


def _camera_path(cfg: dict[str, Any], tir: TIR) -> tuple[NDArray[np.float64], list[NDArray[np.float64]]]:
    """Positions [m] and poses VGSI scores: the given ``vgsi.init_pose``, or the TIR camera path."""
    if cfg["vgsi"].get("init_pose") is not None:
        # a predefined initial pose (where the geologist stands): VGSI scores that one view
        T_given = np.asarray(cfg["vgsi"]["init_pose"], dtype=np.float64)
        if T_given.shape != (4, 4) or not np.isfinite(T_given).all():
            raise ConfigError(f"vgsi.init_pose must be a finite 4x4 T_slope_camera, got shape {T_given.shape}")
        return np.zeros(1), [T_given]
    positions, poses = camera_path(
        tir, int(cfg["vgsi"]["positions"]), cfg["vgsi"].get("path_length_m"), cfg["vgsi"].get("step_m")
    )
    return np.asarray(positions, dtype=np.float64), list(poses)


def setup_stage(
    vertices: NDArray[Any],
    faces: NDArray[Any],
    planes: list[StructuralPlane],
    cfg: dict[str, Any],
    texture: NDArray[Any] | None,
    uv: NDArray[Any] | None,
    vertex_colors: NDArray[Any] | None,
) -> MeshSetup:
    """Weld the mesh, build the TIR and its camera path, and assign faces to the dominant planes."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    mesh_view = MeshView(v, f, texture=texture, uv=uv, vertex_colors=vertex_colors)
    # geometry works on the welded mesh (same faces, shared vertices); rendering on the original
    v, f = weld_vertices(v, f)
    topo = MeshTopology.from_mesh(v, f)
    tir = tir_from_config(cfg["tir"], v, f)
    positions, poses = _camera_path(cfg, tir)
    dom_cfg = cfg["dominant"]
    dominant = select_dominant(planes, dom_cfg.get("min_points"), dom_cfg.get("min_area_m2"))
    a = cfg["assign"]
    face_plane = assign_faces(v, f, mesh_view.normals, dominant, a["dist_tol_m"], a["angle_tol_deg"], a["radius_m"])
    face_plane = grow_patches(
        face_plane,
        topo.edge_faces,
        v,
        f,
        mesh_view.normals,
        dominant,
        float(a.get("grow_m", 0.0) or 0.0),
        float(a.get("grow_smooth_deg", 10.0)),
        a["angle_tol_deg"],
    )
    if float(a.get("max_hole_m2", 0.0) or 0.0) > 0:
        e1, e2 = v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]
        area = 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)
        face_plane = fill_label_holes(face_plane, topo.edge_faces, area, float(a["max_hole_m2"]))
    plane_map = {p.id: p for p in dominant}
    return MeshSetup(mesh_view, v, f, topo, tir, positions, poses, dominant, plane_map, face_plane)


def _thresholds(cfg: dict[str, Any]) -> str:
    dom_cfg = cfg["dominant"]
    return f"dominant.min_points={dom_cfg.get('min_points')}, dominant.min_area_m2={dom_cfg.get('min_area_m2')}"


def dominant_in_view(setup: MeshSetup, cam: dict[str, Any], n_planes: int, cfg: dict[str, Any]) -> int:
    """Number of dominant planes seen from the TIR path; :class:`TemplateError` when there is none."""
    K = np.asarray(cam["K"], dtype=np.float64)
    W, H = int(cam["width"]), int(cam["height"])
    seen = np.zeros(len(setup.faces), dtype=bool)
    for T in setup.poses:
        seen |= faces_in_view(setup.vertices, setup.faces, K, W, H, T)
    n_dom_seen = len(np.unique(setup.face_plane[seen & (setup.face_plane >= 0)]))
    if n_dom_seen == 0:
        raise TemplateError(
            f"no dominant structural planes inside the Tracking Initialization Rectangle ({n_planes} planes, "
            f"{len(setup.dominant)} dominant with {_thresholds(cfg)}); lower the dominance thresholds, loosen "
            "assign.dist_tol_m / angle_tol_deg, or choose another rectangle (tir.corners / tir.center_xy)"
        )
    return n_dom_seen


def vgsi_stage(
    setup: MeshSetup, cam: dict[str, Any], cfg: dict[str, Any], n_dom_seen: int, progress: bool
) -> VgsiResult:
    """The VGSI sweep over the camera path; :class:`TemplateError` when no position shows a prominent plane."""
    K = np.asarray(cam["K"], dtype=np.float64)
    W, H = int(cam["width"]), int(cam["height"])
    vp = VgsiParams.from_dict(cfg["vgsi"])
    sun = cfg["vgsi"].get("sun_dir")
    res = sweep(
        setup.view,
        setup.face_plane,
        setup.plane_map,
        K,
        W,
        H,
        setup.positions,
        setup.poses,
        vp,
        progress=progress,
        sun_dir=sun,
    )
    if res.chosen.n_prominent == 0:
        raise TemplateError(
            f"VGSI found no prominent structural plane at any of {len(setup.positions)} positions ({n_dom_seen} "
            f"dominant planes in view, {_thresholds(cfg)}); lower the dominance thresholds or vgsi.min_support "
            f"({vp.min_support}), or choose another rectangle"
        )
    return res


def _drop_unsupported(
    edges: EdgeSet,
    setup: MeshSetup,
    cam: dict[str, Any],
    T_init: NDArray[np.float64],
    cfg: dict[str, Any],
    min_sup: float,
    timings: dict[str, float],
) -> EdgeSet:
    """VGSI criterion 2 on the final edges: keep segments with image gradient support in the chosen view."""
    K = np.asarray(cam["K"], dtype=np.float64)
    W, H = int(cam["width"]), int(cam["height"])
    vp = VgsiParams.from_dict(cfg["vgsi"])
    sun = cfg["vgsi"].get("sun_dir")
    r = setup.view.render(K, W, H, T_init, **({} if sun is None else {"sun_dir": sun}))
    vis, sup = segment_gradient_support(
        edges.segments, r.rgb, r.depth, K, T_init, vp.support_px, (vp.canny_low, vp.canny_high), vp.blur_px
    )
    keep = (vis > 0) & (sup >= min_sup * np.maximum(vis, 1e-12))
    timings["dropped_unsupported_m"] = float(
        np.linalg.norm(edges.segments[~keep, 1] - edges.segments[~keep, 0], axis=1).sum()
    )
    edges = EdgeSet(edges.segments[keep], edges.normals[keep], edges.plane_ids[keep], edges.patch_faces)
    if len(edges.segments) == 0:
        raise TemplateError(
            f"Pro-SP: no contour segment has image gradient support ≥ {min_sup} in the chosen view; "
            "lower prosp.min_segment_support"
        )
    return edges


def prosp_stage(
    setup: MeshSetup, cam: dict[str, Any], chosen: ViewScore, cfg: dict[str, Any], timings: dict[str, float]
) -> Extraction:
    """Pro-SP contours of the prominent planes in the chosen view, with their mesh patches."""
    K = np.asarray(cam["K"], dtype=np.float64)
    W, H = int(cam["width"]), int(cam["height"])
    v, f = setup.vertices, setup.faces
    T_init = chosen.T_slope_camera
    cp = ContourParams.from_dict(cfg["prosp"])
    edges = extract_prosp(
        v, f, setup.topology, setup.face_plane, setup.plane_map, chosen.prominent_ids, K, W, H, T_init, cp
    )
    params: dict[str, Any] = {"prosp": cfg["prosp"], "assign": cfg["assign"], "dominant": cfg["dominant"]}
    if len(edges.segments) == 0:
        raise TemplateError(
            f"Pro-SP: the {chosen.n_prominent} prominent planes at {chosen.position_m:+.2f} m have no sharp "
            f"contour edges; lower prosp.min_edge_angle_deg ({cp.min_edge_angle_deg}) or min_polyline_m"
        )
    min_sup = float(cfg["prosp"].get("min_segment_support", 0.0) or 0.0)
    if min_sup > 0:
        edges = _drop_unsupported(edges, setup, cam, T_init, cfg, min_sup, timings)
    pf = edges.patch_faces
    used = np.unique(f[pf])
    remap = -np.ones(len(v), dtype=np.int64)
    remap[used] = np.arange(len(used))
    return Extraction(edges, params, {"vertices": v[used], "faces": remap[f[pf]]})


def baseline_stage(
    setup: MeshSetup, cam: dict[str, Any], chosen: ViewScore, kind_u: str, cfg: dict[str, Any]
) -> Extraction:
    """ALL / CENTER baseline edges of the mesh in the chosen view."""
    K = np.asarray(cam["K"], dtype=np.float64)
    W, H = int(cam["width"]), int(cam["height"])
    T_init = chosen.T_slope_camera
    bp = BaselineParams.from_dict(cfg["baseline"])
    depth, _, _ = setup.view.raycast(K, W, H, T_init)
    edges = extract_baseline(setup.vertices, setup.faces, setup.topology, K, W, H, T_init, depth, kind_u, bp)
    if len(edges.segments) == 0:
        raise TemplateError(
            f"{kind_u}: no mesh edges pass the thresholds (laplace_mm={bp.laplace_mm}, "
            f"normal_threshold_deg={bp.normal_threshold_deg}); lower them"
        )
    return Extraction(edges, {"baseline": cfg["baseline"]}, None)


def build(
    vertices: NDArray[Any],
    faces: NDArray[Any],
    planes: list[StructuralPlane],
    config: dict[str, Any] | str | Path | None = None,
    kind: str = "pro_sp",
    *,
    texture: NDArray[Any] | None = None,
    uv: NDArray[Any] | None = None,
    vertex_colors: NDArray[Any] | None = None,
    origin: NDArray[Any] | None = None,
    out_dir: str | Path | None = None,
    progress: bool = True,
    source: dict[str, Any] | None = None,
) -> BuildResult:
    """Build a template of ``kind`` (pro_sp | center | all) from a mesh and its structural planes.

    Stages: :func:`setup_stage` → :func:`dominant_in_view` → :func:`vgsi_stage` → :func:`prosp_stage` or
    :func:`baseline_stage` → the template (and, with ``out_dir``, ``template.json`` and the report).
    """
    t_start = time.perf_counter()
    cfg = load_config(config)
    kind_u = str(kind).upper().replace("-", "_")
    if kind_u not in ("PRO_SP", "CENTER", "ALL"):
        raise ConfigError(f"template kind {kind!r} is unknown; use pro_sp, center or all")
    timings: dict[str, float] = {}
    cam = _design_camera(cfg)
    t0 = time.perf_counter()
    setup = setup_stage(vertices, faces, planes, cfg, texture, uv, vertex_colors)
    timings["setup_s"] = time.perf_counter() - t0
    n_dom_seen = dominant_in_view(setup, cam, len(planes), cfg)
    t0 = time.perf_counter()
    res = vgsi_stage(setup, cam, cfg, n_dom_seen, progress)
    timings["vgsi_s"] = time.perf_counter() - t0
    timings["vgsi_s_per_position"] = timings["vgsi_s"] / max(1, len(setup.positions))
    chosen = res.chosen
    t0 = time.perf_counter()
    if kind_u == "PRO_SP":
        ex = prosp_stage(setup, cam, chosen, cfg, timings)
    else:
        ex = baseline_stage(setup, cam, chosen, kind_u, cfg)
    timings["extract_s"] = time.perf_counter() - t0
    params_used = dict(ex.params)
    params_used.update(
        {
            "vgsi": {k: cfg["vgsi"][k] for k in cfg["vgsi"]},
            "tir_corners": setup.tir.corners.tolist(),
            "chosen_position_m": chosen.position_m,
            "prominent_plane_ids": chosen.prominent_ids,
            "shading": chosen.shading,
            "source": source or {},
        }
    )
    template = EdgeTemplate(
        kind=kind_u,
        segments=ex.edges.segments,
        face_normals=ex.edges.normals,
        plane_ids=ex.edges.plane_ids,
        T_slope_camera_init=chosen.T_slope_camera,
        camera=cam,
        origin=np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64),
        params=params_used,
        patches=ex.patches,
    )
    result = BuildResult(template, res, setup.tir, setup.plane_map, setup.face_plane, ex.edges, timings, chosen.shading)
    if out_dir is not None:
        out = Path(out_dir)
        save_template(template, out / "template.json")
        if cfg["report"].get("enabled", True):
            t0 = time.perf_counter()
            result.report_path = write_report(result, setup.view, out, images=cfg["report"].get("images", True))
            timings["report_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - t_start
    return result


def build_template(
    mesh: Any,
    joint_sets: Any,
    segmented_cloud: Any = None,
    config: Any = None,
    out_dir: str | Path | None = None,
    kind: str = "pro_sp",
    progress: bool = True,
) -> EdgeTemplate:
    """Build and (with ``out_dir``) write ``template.json`` + report.

    ``mesh``: a mesh path (OBJ / PLY, read by ``cloud_io.read_mesh``) or a ``MeshData``-like object;
    ``joint_sets``: ``joint_sets.json`` path or a list of :class:`StructuralPlane`;
    ``segmented_cloud``: ``segmented_cloud.ply`` path (cluster outlines) or None;
    ``config``: template.yaml path, dict or None (defaults).
    """
    return build_template_full(mesh, joint_sets, segmented_cloud, config, out_dir, kind, progress).template


def build_template_full(
    mesh: Any,
    joint_sets: Any,
    segmented_cloud: Any = None,
    config: Any = None,
    out_dir: str | Path | None = None,
    kind: str = "pro_sp",
    progress: bool = True,
) -> BuildResult:
    """Like :func:`build_template` but returns the whole :class:`BuildResult`."""
    source: dict[str, Any] = {}
    if isinstance(mesh, (str, Path)):
        source["mesh"] = str(mesh)
        # read the mesh into the joint sets' local frame, so the slope frame is the same for both
        js_origin: Any = "auto"
        if isinstance(joint_sets, (str, Path)):
            try:
                o = json.loads(Path(joint_sets).read_text()).get("origin")
                if o is not None:
                    js_origin = np.asarray(o, dtype=np.float64)
            except (OSError, ValueError, AttributeError):
                pass  # load_planes below reports a bad joint sets file
        mesh = read_mesh(mesh, origin=js_origin)
    origin = np.asarray(getattr(mesh, "origin", np.zeros(3)), dtype=np.float64)
    if isinstance(joint_sets, (str, Path)):
        source["joint_sets"] = str(joint_sets)
        if segmented_cloud is not None:
            source["segmented_cloud"] = str(segmented_cloud)
        planes = load_planes(joint_sets, segmented_cloud, mesh_origin=origin)
    else:
        planes = list(joint_sets)
    return build(
        mesh.vertices,
        mesh.faces,
        planes,
        config,
        kind,
        texture=getattr(mesh, "texture", None),
        uv=getattr(mesh, "uv", None),
        vertex_colors=getattr(mesh, "vertex_colors", None),
        origin=origin,
        out_dir=out_dir,
        progress=progress,
        source=source,
    )
