"""The statistics of ``rockar bench chain``'s VGSI sweep (issue 29 §4): rank correlations, pick ranks, the
summary and the re-scoring of saved sweeps. Pure functions of the sweep's rows; the sweep itself (recording
and tracking every candidate) is in :mod:`rockar_tools.bench_chain`."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.stats import spearmanr

from rock_geometry.errors import ConfigError

F64 = NDArray[np.float64]


def _stat(fn: Callable[[F64], Any], v: Sequence[float]) -> float:
    a = np.asarray(list(v), float)
    a = a[np.isfinite(a)]
    return float(fn(a)) if a.size else float("nan")


def _best_third(rows: list[dict[str, Any]], key: str, higher_better: bool) -> bool | None:
    """Whether the chosen candidate ranks among the best third of ``rows`` by ``key`` (ties share the rank)."""
    chosen = [r for r in rows if r["chosen"]]
    if not chosen or len(rows) < 3:
        return None
    vals = np.array([r[key] for r in rows], float)
    c = float(chosen[0][key])
    better = int(np.sum(vals > c)) if higher_better else int(np.sum(vals < c))
    return better < math.ceil(len(rows) / 3)


def _rho(a: Sequence[float], b: Sequence[float]) -> float:
    """Spearman's rho, NaN with fewer than 3 values or a constant series."""
    return float(spearmanr(a, b).statistic) if len(a) >= 3 and np.ptp(a) > 0 and np.ptp(b) > 0 else float("nan")


def _pick_rank(rows: list[dict[str, Any]], key: str) -> int | None:
    """1-based rank (1 = best, ties share the better rank) of the chosen candidate by ``key`` (higher is better)."""
    chosen = [r for r in rows if r["chosen"]]
    if not chosen:
        return None
    return 1 + int(sum(float(r[key]) > float(chosen[0][key]) for r in rows))


def _argmax_pick(rows: list[dict[str, Any]], scores: Sequence[float]) -> int:
    """Index VGSI picks by ``scores``: the highest, ties nearest the path's midpoint (as ``vgsi.sweep``)."""
    pos = np.abs(np.array([r["position_m"] for r in rows], float))
    return int(np.lexsort((pos, -np.asarray(scores, float)))[0])


def _rank_of(rows: list[dict[str, Any]], j: int, key: str) -> int:
    """1-based rank of candidate ``j`` by ``key`` (higher is better; ties share the better rank)."""
    return 1 + int(sum(float(r[key]) > float(rows[j][key]) for r in rows))


def vgsi_summary(vgsi_out: list[dict[str, Any]], args: argparse.Namespace) -> dict[str, Any]:
    """§4 figures: per seed Spearman's rho of the VGSI score against the tracked outcome, the pick's rank, the
    replicate ceiling and each diagnostic feature's rho (what predicts tracking)."""
    rho_inl, rho_err, rho_ctl, rho_rep, rank, in_third, in_third_err, in_third_ctl = [], [], [], [], [], [], [], []
    feat_rho: dict[str, list[float]] = {}
    paper_rho, paper_rank, paper_third = [], [], []
    for v in vgsi_out:
        rows = v["candidates"]
        # before: the paper's criteria alone (ViewScore.features["paper_score"]), on the same recordings
        ps = [float(r.get("features", {}).get("paper_score", r["score"])) for r in rows]
        paper_rho.append(_rho(ps, [r["inlier_all_frames_mean"] for r in rows]))
        jp = _argmax_pick(rows, ps)
        paper_rank.append(_rank_of(rows, jp, "inlier_all_frames_mean"))
        paper_third.append(paper_rank[-1] <= math.ceil(len(rows) / 3))
        sc = [r["score"] for r in rows]
        err = [-r["t_err_median_pct"] if math.isfinite(r["t_err_median_pct"]) else -1e9 for r in rows]
        inl = [r["inlier_all_frames_mean"] for r in rows]
        rho_inl.append(_rho(sc, inl))
        rho_err.append(_rho(sc, err))
        ok = [r for r in rows if "control_inlier_all_frames_mean" in r]
        rho_ctl.append(_rho([r["score"] for r in ok], [r["control_inlier_all_frames_mean"] for r in ok]))
        reps = [r.get("inlier_all_frames_per_replicate") or [] for r in rows]
        rho_rep.append(_rho([x[0] for x in reps], [x[1] for x in reps]) if all(len(x) >= 2 for x in reps) else math.nan)
        rank.append(_pick_rank(rows, "inlier_all_frames_mean"))
        in_third.append(_best_third(rows, "inlier_all_frames_mean", True))
        in_third_err.append(_best_third(rows, "t_err_median_pct", False))
        in_third_ctl.append(_best_third(ok, "control_inlier_all_frames_mean", True))
        names = sorted({k for r in rows for k in r.get("features", {})})
        for k in names:
            fv = [float(r.get("features", {}).get(k, math.nan)) for r in rows]
            pairs = [(f, y) for f, y in zip(fv, inl) if math.isfinite(f)]
            feat_rho.setdefault(k, []).append(_rho([p[0] for p in pairs], [p[1] for p in pairs]))
    return {
        "seeds": [v["seed"] for v in vgsi_out],
        "light": args.vgsi_light,
        "frames_per_candidate": args.vgsi_frames,
        "replicates": int(getattr(args, "vgsi_replicates", 1)),
        "what": "per seed, Spearman's rho between the VGSI score of each candidate position and the mean inlier "
        "ratio of every frame (also while initialising) of the chain's Pro-SP built for that view, averaged over "
        "the replicate recordings (every candidate's replicate r has the same recording seed); t_err: against the "
        "negated median translation error (candidates that never track rank last); control: the truth-mesh "
        "Pro-SP of the same view; replicate ceiling: rho between replicates 0 and 1; pick_rank: 1 = the best "
        "candidate by inlier ratio; feature_rank_corr: each diagnostic of ViewScore.features against the inlier "
        "ratio; paper_score_*: the same for the paper's criteria alone (the score before issue 29's observability "
        "factor, ViewScore.features['paper_score']) on the same recordings; vgsi_rank_corr is the mean over seeds "
        "of the first",
        "rank_corr_inlier_per_seed": rho_inl,
        "rank_corr_inlier_mean": _stat(np.mean, rho_inl),
        "rank_corr_replicate_ceiling_per_seed": rho_rep,
        "rank_corr_control_inlier_per_seed": rho_ctl,
        "pick_rank_by_inlier": rank,
        "paper_score_rank_corr_inlier_per_seed": paper_rho,
        "paper_score_rank_corr_inlier_mean": _stat(np.mean, paper_rho),
        "paper_score_pick_rank_by_inlier": paper_rank,
        "paper_score_pick_in_best_third_by_inlier": paper_third,
        "candidates_per_seed": [len(v["candidates"]) for v in vgsi_out],
        "pick_in_best_third_by_inlier": in_third,
        "pick_in_best_third_by_control_inlier": in_third_ctl,
        "rank_corr_neg_t_err_per_seed": rho_err,
        "rank_corr_neg_t_err_mean": _stat(np.mean, rho_err),
        "pick_in_best_third_by_t_err": in_third_err,
        "feature_rank_corr_per_seed": feat_rho,
        "candidates": sum(len(v["candidates"]) for v in vgsi_out),
        "per_seed": vgsi_out,
    }


def rescore_sweeps(per_seed: list[dict[str, Any]], params: Any) -> list[dict[str, Any]]:
    """The saved sweeps with every candidate's score recomputed from its features by the current
    :func:`~rock_susceptibility.template.vgsi.combine_score` and VGSI's pick re-made (the recordings stay)."""
    from rock_sim.dfn import default_dfn_spec
    from rock_susceptibility.template.vgsi import combine_score, isotropic_information

    out = []
    for v in per_seed:
        rows = [dict(r) for r in v["candidates"]]
        for r in rows:
            f = dict(r.get("features") or {})
            if "paper_score" not in f:
                raise ConfigError(f"seed {v.get('seed')}: a candidate has no features['paper_score'] to re-score")
            if "obs_lambda_iso" not in f:  # sweeps saved before it was a feature: the seed's DFN camera
                sp = default_dfn_spec(int(v["seed"]))
                f_px, w, h = float(sp.camera_focal_px), int(sp.camera_width), int(sp.camera_height)
                K = np.array([[f_px, 0.0, (w - 1) / 2.0], [0.0, f_px, (h - 1) / 2.0], [0.0, 0.0, 1.0]])
                f["obs_lambda_iso"] = isotropic_information(K, w, h)
            r["features"] = f
            r["score"] = combine_score(float(f["paper_score"]), f, params)
            for k in ("t_err_median_pct", "r_err_median_deg", "control_t_err_median_pct"):
                if k in r and r[k] is None:  # a saved JSON writes inf (never tracked) as null
                    r[k] = float("inf")
        j = _argmax_pick(rows, [r["score"] for r in rows])
        for i, r in enumerate(rows):
            r["chosen"] = i == j
        out.append({**v, "candidates": rows})
    return out
