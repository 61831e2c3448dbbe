"""The template report: VGSI table, synthetic images (figure 11), chosen pose, prominent planes, template preview."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from rock_geometry.template import EdgeTemplate
from rock_susceptibility.template.result import BuildResult
from rock_susceptibility.template.vgsi import compose_synthetic, segment_gradient_support, set_colour
from rock_susceptibility.template.views import MeshView, project_points

__all__ = ["draw_template", "edge_gradient_support", "write_report"]


def _png(path: Path, rgb: NDArray[np.uint8]) -> None:
    cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def draw_template(
    rgb: NDArray[np.uint8],
    t: EdgeTemplate,
    K: NDArray[np.float64],
    T_slope_camera: NDArray[np.float64],
    colour_by_plane: bool = True,
) -> NDArray[np.uint8]:
    """The template's segments projected (no distortion) over an RGB image of size matching ``K``."""
    out = rgb.copy()
    if len(t) == 0:
        return out
    uv, z = project_points(t.segments.reshape(-1, 3), T_slope_camera, K)
    uv = uv.reshape(-1, 2, 2)
    z = z.reshape(-1, 2)
    ids = sorted(set(t.plane_ids.tolist()))
    for i, (seg, zz) in enumerate(zip(uv, z)):
        if (zz <= 0.05).any():
            continue
        c = (255, 255, 0)
        if colour_by_plane and t.plane_ids[i] >= 0:
            c = set_colour(ids.index(int(t.plane_ids[i])) + 1)
        p0, p1 = tuple(int(round(x)) for x in seg[0]), tuple(int(round(x)) for x in seg[1])
        cv2.line(out, p0, p1, c, 2, cv2.LINE_AA)
    return out


def edge_gradient_support(
    t: EdgeTemplate,
    rgb: NDArray[np.uint8],
    depth: NDArray[np.floating[Any]],
    K: NDArray[np.float64],
    T_slope_camera: NDArray[np.float64],
    radius_px: float = 2.0,
    canny: tuple[int, int] = (40, 110),
    blur_px: int = 3,
    depth_tol_m: float = 0.05,
) -> tuple[float, float]:
    """Share of the visible template edge length with a Canny edge within ``radius_px`` in ``rgb``.

    Returns (supported fraction, visible length [m]); see :func:`segment_gradient_support`.
    """
    vis, sup = segment_gradient_support(
        t.segments, rgb, depth, K, T_slope_camera, radius_px, canny, blur_px, depth_tol_m
    )
    total = float(vis.sum())
    return (float(sup.sum()) / total if total > 0 else 0.0), total


def _fmt_pose(T: NDArray[np.float64]) -> str:
    rows = ["    " + "  ".join(f"{x:+9.4f}" for x in r) for r in T]
    return "\n".join(rows)


def write_report(result: BuildResult, mesh_view: MeshView, out_dir: str | Path, images: bool = True) -> Path:
    """Write ``report.md`` (+ PNGs under ``report/``) into ``out_dir``; returns the markdown path."""
    out = Path(out_dir)
    img_dir = out / "report"
    img_dir.mkdir(parents=True, exist_ok=True)
    res = result.vgsi
    numbering = res.numbering()
    t = result.template
    lines: list[str] = []
    lines.append(f"# Tracking template ({t.kind})\n")
    lines.append(
        "Built by `rockar prepare template` following the paper's §2.4 (VGSI search, Pro-SP template). "
        f"Rendering: {result.shading}.\n"
    )
    c = result.tir
    lines.append("## Tracking Initialization Rectangle\n")
    lines.append(
        f"- size {c.width_m:.2f} m × {c.height_m:.2f} m, centre {np.round(c.center, 3).tolist()} (slope frame)"
    )
    lines.append(f"- outward normal {np.round(c.normal, 3).tolist()}, observer distance {c.distance_m:.2f} m")
    lines.append(f"- corners (BL, BR, TR, TL): {np.round(c.corners, 3).tolist()}\n")
    lines.append("## VGSI sweep\n")
    lines.append(
        "c1: share of Canny edges on sharp dominant-plane boundaries (criterion 1); c2: boundary length of "
        "non-grazing planes with edge support (criterion 2); c3: share of plane boundaries that are creases or "
        "depth jumps, i.e. extractable contours (criterion 3).\n"
    )
    lines.append("| position [m] | score | c1 | c2 | c3 | dominant | prominent | Canny px | image |")
    lines.append("|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    for i, vs in enumerate(res.views):
        name = f"vgsi_{i:02d}_{vs.position_m:+.2f}m.png"
        mark = " **(chosen)**" if i == res.best else ""
        img_link = f"[png](report/{name})" if images and res.images else ""
        lines.append(
            f"| {vs.position_m:+.2f}{mark} | {vs.score:.3f} | {vs.c1:.2f} | {vs.c2:.2f} | {vs.c3:.2f} | "
            f"{vs.n_dominant} | {vs.n_prominent} | {vs.canny_px} | {img_link} |"
        )
        if images and res.images:
            _png(img_dir / name, compose_synthetic(res.images[i], vs, result.planes, numbering))
    ch = res.chosen
    lines.append(f"\n## Chosen initial pose: {ch.position_m:+.2f} m\n")
    lines.append("`T_slope_camera_init` (camera → slope, OpenCV camera axes):\n")
    lines.append("```\n" + _fmt_pose(ch.T_slope_camera) + "\n```\n")
    lines.append("ViSP `cMo` is its inverse.\n")
    lines.append("## Prominent structural planes in the chosen view\n")
    lines.append("| no. | plane id | set | pixels | view angle [°] | boundary support | sharp |")
    lines.append("|---:|---:|---|---:|---:|---:|---:|")
    for ps in sorted(ch.planes, key=lambda p: numbering.get(p.plane_id, 10**9)):
        if ps.prominent:
            lines.append(
                f"| {numbering[ps.plane_id]} | {ps.plane_id} | {ps.set_id} | {ps.pixels} | {ps.view_angle_deg:.1f} | "
                f"{ps.supported_frac:.2f} | {ps.sharp_frac:.2f} |"
            )
    lines.append("\n## Template\n")
    lines.append(
        f"- kind {t.kind}: {len(t)} segments, total length {t.total_length:.2f} m, "
        f"{len(set(t.plane_ids.tolist()) - {-1})} planes"
    )
    tm = result.timings
    lines.append("- timings: " + ", ".join(f"{k} {v:.2f} s" for k, v in tm.items() if k.endswith("_s")))
    if images:
        K = t.K
        r = mesh_view.render(K, t.camera["width"], t.camera["height"], t.T_slope_camera_init)
        frac, vis_len = edge_gradient_support(t, r.rgb, r.depth, K, t.T_slope_camera_init)
        lines.append(
            f"- edge length with image gradient support within 2 px from the chosen pose: {frac:.1%} "
            f"of {vis_len:.2f} m visible"
        )
        _png(img_dir / "template_overlay.png", draw_template(r.rgb, t, K, t.T_slope_camera_init))
        lines.append("\n![template over the chosen view](report/template_overlay.png)\n")
        if res.images:
            best_name = f"vgsi_{res.best:02d}_{ch.position_m:+.2f}m.png"
            lines.append(f"![chosen synthetic image](report/{best_name})\n")
    md = out / "report.md"
    md.write_text("\n".join(lines) + "\n")
    return md


def summary(result: BuildResult) -> dict[str, Any]:
    """A few numbers for CLI summaries and benches."""
    t = result.template
    return {
        "kind": t.kind,
        "segments": len(t),
        "planes": len(set(t.plane_ids.tolist()) - {-1}),
        "length_m": t.total_length,
        "chosen_position_m": result.vgsi.chosen.position_m,
        "score": result.vgsi.chosen.score,
    }
