"""The template build: TIR -> VGSI sweep -> chosen pose -> Pro-SP (or ALL / CENTER) -> template file + report.

``build(...)`` works on arrays; :func:`build_template` (also exported by
``rockar_tools.cli_template``) takes file paths or loaded objects.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from rock_geometry.errors import ConfigError
from rock_geometry.template import EdgeTemplate, TemplateError, camera_dict, save_template
from rock_susceptibility.template.baselines import BaselineParams, extract_baseline
from rock_susceptibility.template.geometry import MeshTopology, weld_vertices
from rock_susceptibility.template.planes import (
    StructuralPlane,
    assign_faces,
    grow_patches,
    load_planes,
    select_dominant,
)
from rock_susceptibility.template.prosp import ContourParams, EdgeSet, extract_prosp, faces_in_view
from rock_susceptibility.template.tir import TIR, camera_path, tir_from_config
from rock_susceptibility.template.vgsi import VgsiParams, VgsiResult, sweep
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
    "assign": {"dist_tol_m": 0.05, "angle_tol_deg": 12.0, "radius_m": 0.15, "grow_m": 0.4, "grow_smooth_deg": 10.0},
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
        "sun_dir": None,
    },
    "prosp": {
        "min_edge_angle_deg": 20.0,
        "simplify_tol_m": 0.01,
        "min_polyline_m": 0.15,
        "majority_window": 5,
        "snap_to_crease": True,
        "snap_max_m": 0.03,
        "min_segment_support": 0.5,  # drop segments with less Canny support in the chosen view (0 = keep all)
    },
    "baseline": {"laplace_mm": 12.0, "normal_threshold_deg": 30.0, "center_fraction": 0.5, "simplify_tol_m": 0.01},
    "report": {"enabled": True, "images": True},
}


def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in (over or {}).items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def load_config(config: str | Path | dict | None) -> dict[str, Any]:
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
class BuildResult:
    """Everything the build made: the template, the sweep, the TIR, face assignment and timings [s]."""

    template: EdgeTemplate
    vgsi: VgsiResult
    tir: TIR
    planes: dict[int, StructuralPlane]
    face_plane: NDArray[np.int64]
    edges: EdgeSet
    timings: dict[str, float] = field(default_factory=dict)
    shading: str = ""
    report_path: Path | None = None


def build(
    vertices: NDArray,
    faces: NDArray,
    planes: list[StructuralPlane],
    config: dict[str, Any] | str | Path | None = None,
    kind: str = "pro_sp",
    *,
    texture: NDArray | None = None,
    uv: NDArray | None = None,
    vertex_colors: NDArray | None = None,
    origin: NDArray | None = None,
    out_dir: str | Path | None = None,
    progress: bool = True,
    source: dict[str, Any] | None = None,
) -> BuildResult:
    """Build a template of ``kind`` (pro_sp | center | all) from a mesh and its structural planes."""
    t_start = time.perf_counter()
    cfg = load_config(config)
    kind_u = str(kind).upper().replace("-", "_")
    if kind_u not in ("PRO_SP", "CENTER", "ALL"):
        raise ConfigError(f"template kind {kind!r} is unknown; use pro_sp, center or all")
    timings: dict[str, float] = {}
    cam = _design_camera(cfg)
    K = np.asarray(cam["K"], dtype=np.float64)
    W, H = int(cam["width"]), int(cam["height"])
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    t0 = time.perf_counter()
    mesh_view = MeshView(v, f, texture=texture, uv=uv, vertex_colors=vertex_colors)
    # geometry works on the welded mesh (same faces, shared vertices); rendering on the original
    v, f = weld_vertices(v, f)
    topo = MeshTopology.from_mesh(v, f)
    tir = tir_from_config(cfg["tir"], v, f)
    if cfg["vgsi"].get("init_pose") is not None:
        # a predefined initial pose (where the geologist stands): VGSI scores that one view
        T_given = np.asarray(cfg["vgsi"]["init_pose"], dtype=np.float64)
        if T_given.shape != (4, 4) or not np.isfinite(T_given).all():
            raise ConfigError(f"vgsi.init_pose must be a finite 4x4 T_slope_camera, got shape {T_given.shape}")
        positions, poses = np.zeros(1), [T_given]
    else:
        positions, poses = camera_path(
            tir, int(cfg["vgsi"]["positions"]), cfg["vgsi"].get("path_length_m"), cfg["vgsi"].get("step_m")
        )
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
    plane_map = {p.id: p for p in dominant}
    timings["setup_s"] = time.perf_counter() - t0
    # any dominant plane inside the views of the TIR path?
    seen = np.zeros(len(f), dtype=bool)
    for T in poses:
        seen |= faces_in_view(v, f, K, W, H, T)
    n_dom_seen = len(np.unique(face_plane[seen & (face_plane >= 0)]))
    thresholds = f"dominant.min_points={dom_cfg.get('min_points')}, dominant.min_area_m2={dom_cfg.get('min_area_m2')}"
    if n_dom_seen == 0:
        raise TemplateError(
            f"no dominant structural planes inside the Tracking Initialization Rectangle ({len(planes)} planes, "
            f"{len(dominant)} dominant with {thresholds}); lower the dominance thresholds, loosen assign.dist_tol_m / "
            "angle_tol_deg, or choose another rectangle (tir.corners / tir.center_xy)"
        )
    vp = VgsiParams.from_dict(cfg["vgsi"])
    t0 = time.perf_counter()
    sun = cfg["vgsi"].get("sun_dir")
    res = sweep(mesh_view, face_plane, plane_map, K, W, H, positions, poses, vp, progress=progress, sun_dir=sun)
    timings["vgsi_s"] = time.perf_counter() - t0
    timings["vgsi_s_per_position"] = timings["vgsi_s"] / max(1, len(positions))
    chosen = res.chosen
    if chosen.n_prominent == 0:
        raise TemplateError(
            f"VGSI found no prominent structural plane at any of {len(positions)} positions ({n_dom_seen} dominant "
            f"planes in view, {thresholds}); lower the dominance thresholds or vgsi.min_support "
            f"({vp.min_support}), or choose another rectangle"
        )
    T_init = chosen.T_slope_camera
    t0 = time.perf_counter()
    if kind_u == "PRO_SP":
        cp = ContourParams.from_dict(cfg["prosp"])
        edges = extract_prosp(v, f, topo, face_plane, plane_map, chosen.prominent_ids, K, W, H, T_init, cp)
        params_used: dict[str, Any] = {"prosp": cfg["prosp"], "assign": cfg["assign"], "dominant": cfg["dominant"]}
        if len(edges.segments) == 0:
            raise TemplateError(
                f"Pro-SP: the {chosen.n_prominent} prominent planes at {chosen.position_m:+.2f} m have no sharp "
                f"contour edges; lower prosp.min_edge_angle_deg ({cp.min_edge_angle_deg}) or min_polyline_m"
            )
        min_sup = float(cfg["prosp"].get("min_segment_support", 0.0) or 0.0)
        if min_sup > 0:
            # criterion 2 on the final edges: keep segments with image gradient support in the chosen view
            from rock_susceptibility.template.report import segment_gradient_support

            r = mesh_view.render(K, W, H, T_init, **({} if sun is None else {"sun_dir": sun}))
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
        pf = edges.patch_faces
        used = np.unique(f[pf])
        remap = -np.ones(len(v), dtype=np.int64)
        remap[used] = np.arange(len(used))
        patches = {"vertices": v[used], "faces": remap[f[pf]]}
    else:
        bp = BaselineParams.from_dict(cfg["baseline"])
        depth, _, _ = mesh_view.raycast(K, W, H, T_init)
        edges = extract_baseline(v, f, topo, K, W, H, T_init, depth, kind_u, bp)
        params_used = {"baseline": cfg["baseline"]}
        if len(edges.segments) == 0:
            raise TemplateError(
                f"{kind_u}: no mesh edges pass the thresholds (laplace_mm={bp.laplace_mm}, "
                f"normal_threshold_deg={bp.normal_threshold_deg}); lower them"
            )
        patches = None
    timings["extract_s"] = time.perf_counter() - t0
    params_used.update(
        {
            "vgsi": {k: cfg["vgsi"][k] for k in cfg["vgsi"]},
            "tir_corners": tir.corners.tolist(),
            "chosen_position_m": chosen.position_m,
            "prominent_plane_ids": chosen.prominent_ids,
            "shading": chosen.shading,
            "source": source or {},
        }
    )
    template = EdgeTemplate(
        kind=kind_u,
        segments=edges.segments,
        face_normals=edges.normals,
        plane_ids=edges.plane_ids,
        T_slope_camera_init=T_init,
        camera=cam,
        origin=np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64),
        params=params_used,
        patches=patches,
    )
    result = BuildResult(template, res, tir, plane_map, face_plane, edges, timings, chosen.shading)
    if out_dir is not None:
        out = Path(out_dir)
        save_template(template, out / "template.json")
        if cfg["report"].get("enabled", True):
            from rock_susceptibility.template.report import write_report

            t0 = time.perf_counter()
            result.report_path = write_report(result, mesh_view, out, images=cfg["report"].get("images", True))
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
        from rock_susceptibility.cloud_io import read_mesh

        source["mesh"] = str(mesh)
        # read the mesh into the joint sets' local frame, so the slope frame is the same for both
        js_origin: Any = "auto"
        if isinstance(joint_sets, (str, Path)):
            try:
                import json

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
