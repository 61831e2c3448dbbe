"""``rockar bench template``: VGSI sweep (21 positions) and Pro-SP build on the committed synthetic site.

Uses ``bags/site/`` (``load_site``) when present, else generates the DFN site ``default_dfn_spec(0)``.
Structural planes: ``joint_sets.json`` + ``segmented_cloud.ply`` next to the site if
present (issue 4's outputs), else the site's ground-truth joint facets with their cloud
points.  ``edge_gt_median_m`` is the length-weighted median distance of the Pro-SP
edges (sampled every 1 cm) to the true facet intersection lines (``Site.edge_segments``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from rock_sim.dfn import default_dfn_spec, generate_dfn_site
from rock_sim.site_io import load_site
from rock_susceptibility.template.geometry import point_segment_distance, sample_segments
from rock_susceptibility.template.pipeline import build
from rock_susceptibility.template.planes import load_planes, planes_from_site
from rockar_tools import benchutil

KEYS = ("vgsi_s_per_position", "template_total_s", "prosp_planes", "prosp_edges", "edge_gt_median_m")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    benchutil.add_json_argument(parser)
    parser.add_argument("--site", default=None, help="site directory (default: bags/site, else generate seed 0)")
    parser.add_argument("--positions", type=int, default=21, help="VGSI positions (default 21)")
    parser.add_argument("--out", default=None, help="also write template + report here")


def edge_distances(segments: np.ndarray, gt_segments: np.ndarray, step: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Distance [m] of points sampled along ``segments`` to the nearest of ``gt_segments``, and their weights."""
    pts, w = sample_segments(segments, step)
    if len(pts) == 0 or len(gt_segments) == 0:
        return np.zeros(0), np.zeros(0)
    gpts, _ = sample_segments(gt_segments, 0.05)
    owner = np.repeat(
        np.arange(len(gt_segments)),
        np.maximum(1, np.ceil(np.linalg.norm(gt_segments[:, 1] - gt_segments[:, 0], axis=1) / 0.05).astype(int)),
    )
    k = min(16, len(gpts))
    _, nn = cKDTree(gpts).query(pts, k=k)
    nn = nn.reshape(len(pts), k)
    cand = owner[nn]  # (N, k) segment ids
    d = point_segment_distance(pts[:, None, :], gt_segments[cand, 0], gt_segments[cand, 1])
    return d.min(axis=1), w


def weighted_median(x: np.ndarray, w: np.ndarray) -> float:
    if len(x) == 0:
        return float("nan")
    o = np.argsort(x)
    c = np.cumsum(w[o])
    return float(x[o][np.searchsorted(c, 0.5 * c[-1])])


def _find_site_dir(arg: str | None) -> Path | None:
    if arg:
        return Path(arg)
    for base in (Path.cwd(), Path(__file__).resolve().parents[4]):
        cand = base / "bags" / "site"
        if (cand / "ground_truth.json").exists():
            return cand
    return None


def run(args: argparse.Namespace) -> int:
    site_dir = _find_site_dir(args.site)
    if site_dir is not None:
        site = load_site(site_dir)
        src = str(site_dir)
    else:
        site = generate_dfn_site(default_dfn_spec(0))
        src = "generated default_dfn_spec(0)"
    js = site_dir / "joint_sets.json" if site_dir else None
    if site_dir is not None and js is not None and js.exists():
        seg = site_dir / "segmented_cloud.ply"
        planes = load_planes(js, seg if seg.exists() else None)
        plane_src = str(js)
    else:
        planes = planes_from_site(site)
        plane_src = "ground-truth joint facets"
    w, h = site.camera_size
    cfg = {
        "camera": {"width": int(w), "height": int(h), "K": np.asarray(site.camera_K).tolist()},
        "tir": {
            "corners": np.asarray(site.tir_corners).tolist(),
            "observer_distance_m": float(site.spec.camera_distance_m),
        },
        "vgsi": {"positions": int(args.positions)},
        "report": {"enabled": args.out is not None},
    }
    t0 = time.perf_counter()
    res = build(
        site.vertices,
        site.faces,
        planes,
        cfg,
        "pro_sp",
        texture=site.texture,
        uv=site.uv,
        out_dir=args.out,
        progress=True,
    )
    total = time.perf_counter() - t0
    gt_seg, _, _gt_n = site.edge_segments()
    d, wt = edge_distances(res.template.segments, np.asarray(gt_seg, dtype=np.float64))
    t = res.template
    results = {
        "vgsi_s_per_position": res.timings["vgsi_s_per_position"],
        "template_total_s": total,
        "prosp_planes": len(set(t.plane_ids.tolist()) - {-1}),
        "prosp_edges": len(t),
        "edge_gt_median_m": weighted_median(d, wt),
    }
    print(f"site: {src}; planes: {plane_src}; rendering: {res.shading}; chosen {res.vgsi.chosen.position_m:+.2f} m")
    benchutil.report(
        results,
        args.json,
        "rockar bench template",
        {"template_total_s": "<= 120 (21 positions)", "edge_gt_median_m": "<= 0.02"},
    )
    return 0
