"""``rockar bench kinematics --json PATH``: kinematic tests + index at 1 M and 5 M points, 5 sets (10 pairs).

Keys (issue 5): ``kinematics_1m_s`` / ``kinematics_5m_s`` — wall time [s] of
:func:`rock_susceptibility.susceptibility.analyse` (orientation, the three tests,
the index, the combination, the per-set statistics) on 1 M / 5 M points;
``peak_rss_5m_mb`` — peak resident memory [MiB] of a fresh process running the 5 M
case (input normals included).  The machine is shared: wall times follow its load; the CPU
times are printed and written to ``PATH.detail.json`` with the per-site scores.
``min_precision`` / ``min_recall`` — the smallest
precision / recall of the feasible region over the three mechanisms and the
synthetic sites (seeds ``--seeds``, default 0–3), per point of the site cloud, with the
normals estimated by ``local_planes`` (k = 30) and refined to facet scale by
``segment_normals`` (``--mode segment``, the default; ``local`` skips the refinement),
against the generator's designed failure zones (:func:`site_scores`).
``min_overhang_agreement`` / ``min_overhang_agreement_unambiguous`` — the smallest per-point
agreement of the overhang flag with the generator's mask over the sites, all points / leaving
out the facets the generator marks as overhang-ambiguous (``overhang_ambiguous_facet_ids``).

The timing clouds are unit normals drawn from a cliff-like distribution (seeded);
the work per point does not depend on the values.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import resource
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rock_susceptibility.kinematics import MECHANISMS, JointSet, KinematicParams, segment_normals, set_geometry
from rock_susceptibility.susceptibility import analyse
from rockar_tools import benchutil

BENCH_SETS = [
    JointSet("J1", 75.0, 120.0, 0.8, 4.0),
    JointSet("J2", 40.0, 200.0, 1.2, 6.0),
    JointSet("J3", 85.0, 300.0, 0.5, 2.5),
    JointSet("J4", 25.0, 10.0, 2.0, 8.0),
    JointSet("J5", 65.0, 250.0, 1.0, 3.0),
]


def cliff_normals(n: int, seed: int = 0) -> np.ndarray:
    """(n, 3) float32 unit outward normals scattered around an east-facing 75° cliff, ~10 % overhanging."""
    rng = np.random.default_rng(seed)
    out = np.empty((n, 3), dtype=np.float32)
    for a in range(0, n, 1 << 20):
        m = min(1 << 20, n - a)
        facing = np.radians(90.0 + rng.normal(0, 40, m))
        slope = np.radians(np.clip(rng.normal(75, 20, m), 0, 180))
        out[a : a + m] = np.stack(
            [np.sin(slope) * np.sin(facing), np.sin(slope) * np.cos(facing), np.cos(slope)], axis=1
        )
    return out


def time_case(n: int, seed: int = 0) -> dict[str, float]:
    """Wall and CPU time [s] of ``analyse`` on ``n`` points and this process's peak RSS [MiB]."""
    normals = cliff_normals(n, seed)
    geom = set_geometry(BENCH_SETS)
    t0 = time.perf_counter()
    c0 = time.process_time()
    res = analyse(normals, geom)
    dt = time.perf_counter() - t0
    cpu = time.process_time() - c0
    assert len(res.overhang) == n  # the result is used (not optimised away)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux
    return {
        "seconds": dt,
        "cpu_seconds": cpu,
        "peak_rss_mb": rss,
        "feasible_planar": float(res.mechanisms["planar"].feasible.mean()),
    }


def _child(n: int, seed: int, q: Any) -> None:
    q.put(time_case(n, seed))


def time_in_fresh_process(n: int, seed: int = 0) -> dict[str, float]:
    """:func:`time_case` in a spawned process, so its peak RSS is that case's alone."""
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=_child, args=(n, seed, q))
    p.start()
    try:
        out: dict[str, float] = q.get(timeout=1800)
    finally:
        p.join(timeout=60)
        if p.is_alive():
            p.kill()
    return out


def site_truth(site: Any) -> dict[str, Any]:
    """Per-point truth of a synthetic site: feasible / ambiguous masks per mechanism and the overhang mask."""
    gt = site.ground_truth
    fz = gt["failure_zones"]
    nf = len(site.facets)
    out: dict[str, Any] = {"overhang": np.asarray(site.overhang_mask, dtype=bool)}
    for m in MECHANISMS:
        fac = np.zeros(nf, dtype=bool)
        fac[[z["facet_id"] for z in fz[m]]] = True
        amb = np.zeros(nf, dtype=bool)
        amb[list(fz["ambiguous"][m])] = True
        out[m] = fac[site.cloud_facet]
        out[m + "_ambiguous"] = amb[site.cloud_facet]
    return out


def site_sets(site: Any) -> list[JointSet]:
    """The designed joint sets of a synthetic site as :class:`JointSet` (ids J1…)."""
    return [
        JointSet(s["id"], s["dip_deg"], s["dip_direction_deg"], s["spacing_m"], s["persistence_m"])
        for s in site.ground_truth["joint_sets"]
    ]


def precision_recall(pred: np.ndarray, truth: np.ndarray, keep: np.ndarray) -> tuple[float, float]:
    """Precision and recall of ``pred`` vs ``truth`` over the points ``keep`` (NaN when undefined)."""
    tp = int(np.count_nonzero(pred & truth & keep))
    fp = int(np.count_nonzero(pred & ~truth & keep))
    fn = int(np.count_nonzero(~pred & truth & keep))
    return (tp / (tp + fp) if tp + fp else float("nan"), tp / (tp + fn) if tp + fn else float("nan"))


def facet_vote(pred: NDArray[np.bool_], facet: NDArray[np.int64]) -> NDArray[np.bool_]:
    """Per point: True where most points of its (ground-truth) facet are predicted True."""
    nf = int(facet.max()) + 1 if len(facet) else 0
    share = np.bincount(facet, weights=pred.astype(float), minlength=nf) / np.maximum(
        np.bincount(facet, minlength=nf), 1
    )
    return np.asarray(share[facet] > 0.5, dtype=np.bool_)


def site_scores(
    site: Any, mode: str = "segment", params: KinematicParams | None = None, k: int = 30
) -> dict[str, dict[str, float]]:
    """Precision / recall of the feasible region per mechanism on a synthetic site, and overhang agreement.

    Predicted: :func:`analyse` per point of the site cloud with normals estimated by ``local_planes``
    (``mode="local"``, the paper's per-point normals) or refined by
    :func:`~rock_susceptibility.kinematics.segment_normals` (``mode="segment"``), with the site's
    designed joint sets; truth: the point's facet is in the generator's ``failure_zones``.  Points on
    facets the generator lists as ambiguous for that mechanism (within ``ambiguity_deg`` of a decision
    boundary) are left out.  ``precision`` / ``recall`` score every other point; ``*_facet_vote`` gives
    each facet the majority of its points' predictions first (the ground truth is per facet);
    ``*_interior`` keeps only points whose ``k`` nearest neighbours all lie on their own facet (the
    rest are within a neighbourhood radius of a facet edge, where a k-NN normal blends two facets).

    Overhang: ``agreement`` — per point, against the generator's mask (``site.overhang_mask``);
    ``agreement_unambiguous`` — the same leaving out the facets the generator lists in
    ``overhang_ambiguous_facet_ids`` (outward normal within ``ambiguity_deg`` of horizontal, where it says
    the flag may flip), the overhang counterpart of the mechanisms' ambiguity rule;
    ``agreement_facet_vote`` — per-facet majority first.
    """
    # not at module top: the timing children (time_in_fresh_process) import this module, and their peak RSS
    # is to count the analysis alone, not numba / scipy / the simulator
    from scipy.spatial import cKDTree

    from rock_susceptibility.discontinuities.local_planes import local_planes

    lp = local_planes(site.cloud_xyz, k=k, eta_max=0.2)
    normals = np.asarray(lp.normal, dtype=np.float64)
    if mode == "segment":
        normals, _ = segment_normals(site.cloud_xyz, normals, lp.eta, k=k)
    elif mode != "local":
        raise ValueError(f"mode must be 'local' or 'segment', got {mode!r}")
    res = analyse(normals, set_geometry(site_sets(site), params), params)
    truth = site_truth(site)
    facet = np.asarray(site.cloud_facet)
    _, nb = cKDTree(site.cloud_xyz).query(site.cloud_xyz, k=k, workers=2)
    interior = (facet[nb] == facet[:, None]).all(axis=1)
    oh_amb = np.zeros(len(site.facets), dtype=bool)
    oh_amb[list(site.ground_truth.get("overhang_ambiguous_facet_ids", []))] = True
    oh_keep = ~oh_amb[facet]
    oh_ok = res.overhang == truth["overhang"]
    out: dict[str, dict[str, float]] = {
        "overhang": {
            "agreement": float(np.mean(oh_ok)),
            "agreement_unambiguous": float(np.mean(oh_ok[oh_keep])),
            "agreement_facet_vote": float(np.mean(facet_vote(res.overhang, facet) == truth["overhang"])),
            "ambiguous_share": float(1.0 - oh_keep.mean()),
        }
    }
    for m in MECHANISMS:
        pred = res.mechanisms[m].feasible
        keep = ~truth[m + "_ambiguous"]
        p, r = precision_recall(pred, truth[m], keep)
        pv, rv = precision_recall(facet_vote(pred, facet), truth[m], keep)
        pi, ri = precision_recall(pred, truth[m], keep & interior)
        out[m] = {
            "precision": p,
            "recall": r,
            "precision_facet_vote": pv,
            "recall_facet_vote": rv,
            "precision_interior": pi,
            "recall_interior": ri,
            "truth_share": float(truth[m].mean()),
        }
    out["points"] = {"n": float(len(facet)), "interior_share": float(interior.mean())}
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    benchutil.add_json_argument(parser)
    parser.add_argument("--seeds", default="0,1,2,3", help="synthetic-site seeds for precision / recall")
    parser.add_argument("--mode", choices=("segment", "local"), default="segment", help="normals for the site scores")
    parser.add_argument("--sizes", default="1000000,5000000", help="point counts to time (first two are reported)")


def run(args: argparse.Namespace) -> int:
    sizes = [int(s) for s in args.sizes.split(",")]
    timings = {}
    for n in sizes:
        print(f"timing {n} points ...", file=sys.stderr, flush=True)
        timings[n] = time_in_fresh_process(n)
    scores = {}
    for seed in [int(s) for s in args.seeds.split(",") if s.strip()]:
        print(f"synthetic site seed {seed} ...", file=sys.stderr, flush=True)
        from rock_sim.dfn import default_dfn_spec, generate_dfn_site  # see site_scores

        scores[seed] = site_scores(generate_dfn_site(default_dfn_spec(seed)), mode=args.mode)
    results: dict[str, Any] = {
        "kinematics_1m_s": timings[sizes[0]]["seconds"],
        "kinematics_5m_s": timings[sizes[1]]["seconds"] if len(sizes) > 1 else None,
        "peak_rss_5m_mb": timings[sizes[1]]["peak_rss_mb"] if len(sizes) > 1 else None,
        "min_precision": min(s[m]["precision"] for s in scores.values() for m in MECHANISMS) if scores else None,
        "min_recall": min(s[m]["recall"] for s in scores.values() for m in MECHANISMS) if scores else None,
        "min_overhang_agreement": min(s["overhang"]["agreement"] for s in scores.values()) if scores else None,
        "min_overhang_agreement_unambiguous": (
            min(s["overhang"]["agreement_unambiguous"] for s in scores.values()) if scores else None
        ),
        "seeds": sorted(scores),
        "normals_mode": args.mode,
    }
    benchutil.report(
        results,
        args.json,
        "kinematics (5 sets, 10 pairs)",
        {
            "kinematics_1m_s": "≤ 10",
            "kinematics_5m_s": "≤ 60",
            "peak_rss_5m_mb": "bounded (chunked)",
            "min_precision": "≥ 0.9",
            "min_recall": "≥ 0.9",
            "min_overhang_agreement": "≥ 0.98",
            "min_overhang_agreement_unambiguous": "≥ 0.98",
        },
    )
    detail = {"timings": {str(k): v for k, v in timings.items()}, "sites": {str(k): v for k, v in scores.items()}}
    print(json.dumps(detail, indent=1))
    if args.json:
        side = Path(args.json).with_suffix(".detail.json")
        side.write_text(json.dumps(benchutil._plain(detail), indent=1) + "\n")
        print(f"wrote {side} (per-site scores incl. facet-vote figures, CPU times)")
    return 0
