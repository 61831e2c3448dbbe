"""The joint sets of ``rockar bench chain`` (issue 29 §2): their scores against the truth, and
``rockar bench chain --sets-only SEEDS``, the chain's joint sets alone, without tracking.

:func:`score_sets` matches the prepared sets to the DFN truth and scores their spacing against the planes the
survey shows (:func:`rock_sim.dfn.visible_spacing`).  ``--sets-only``: per seed, the same truth
(:func:`rock_sim.dfn.generate_dfn_site` of ``default_dfn_spec(seed)``) and survey
(:func:`rock_sim.survey.simulate_survey`, the chain's error model and ``--survey-set`` overrides; a kept ``--work``
directory's survey of the same model is reused) as the full bench, then only the discontinuity stage of
``rockar prepare all`` (the default prepare config's ``discontinuities`` section) and :func:`score_sets`.  It
writes the four set keys of the chain bench and ``_sets_per_seed``; on seeds outside the committed run (e.g. 5-9)
it checks that the set figures are not tuned to the benched seeds.  A minute or two per seed (a kept survey: under
one) instead of the whole chain's five.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import asdict, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from rock_geometry.errors import ConfigError, RockARError
from rockar_tools import benchutil
from rockar_tools.bench_chain_vgsi import _stat

if TYPE_CHECKING:
    from rock_sim.site import Site

F64 = NDArray[np.float64]
SET_KEYS = ("chain_sets_found", "chain_sets_true", "chain_max_orientation_error_deg", "chain_spacing_err_max_pct")
SET_AIMS = {
    "chain_sets_found": "= chain_sets_true",
    "chain_max_orientation_error_deg": "<= 2 (separable sets)",
    "chain_spacing_err_max_pct": "<= 15",
}
SEPARABLE_DEG = 15.0  # a set counts for the orientation aim when its axis is this far from every other set's


class ChainBenchError(RockARError):
    """A stage of the chain bench could not run (the message names the stage, the seed and the fix)."""


def similarity_parts(T: F64) -> tuple[float, F64, F64]:
    """(s, R, t) of a 4x4 similarity ``p' = s R p + t``."""
    A = np.asarray(T, np.float64)[:3, :3]
    s = float(np.cbrt(np.linalg.det(A)))
    if not s > 0:
        raise ConfigError(f"georef transform has a non-positive scale (det {np.linalg.det(A):.3g}); expected s R")
    return s, A / s, np.asarray(T, np.float64)[:3, 3].copy()


def score_sets(
    joint_sets_json: Path,
    site: Site,
    T_model_true: F64,
    points_per_facet: NDArray[np.int64],
    min_points: int,
) -> dict[str, Any]:
    """Prepared joint sets against the DFN truth (orientations rotated into the model frame).

    True sets are those with an exposed facet; a set is separable when its normal's axis is at least
    :data:`SEPARABLE_DEG` from every other true set's.  Spacing: the set's reported mean spacing against the
    realised mean of the planes the survey shows (:func:`rock_sim.dfn.visible_spacing`: at least ``min_points``
    analysed points, ``points_per_facet`` from :func:`analysed_points_per_facet`; in the model frame's scale);
    the generator's volume mean (every plane of the modelled volume, most of them never exposed) is reported
    beside it (``volume_*``), with the 95 % interval of it that the visible gaps allow.
    """
    import json

    from rock_sim.dfn import visible_spacing
    from rock_sim.site import realised_set_orientations
    from rock_susceptibility.discontinuities.evaluate import match_sets
    from rock_susceptibility.discontinuities.kde import axial_angle_deg
    from rock_susceptibility.orientation import dip_dipdir_to_normal, normal_to_dip_dipdir

    doc = json.loads(joint_sets_json.read_text())
    det_sets = doc.get("joint_sets")
    if not isinstance(det_sets, list):
        raise ChainBenchError(f"{joint_sets_json}: no 'joint_sets' list; was it written by rockar prepare?")
    ground_truth = site.ground_truth
    dfn = ground_truth.get("dfn")
    if not isinstance(dfn, dict):
        raise ChainBenchError("the truth's ground_truth.json has no 'dfn' section; generate it with generate_dfn_site")
    orient = realised_set_orientations(ground_truth)
    scale, R, _ = similarity_parts(T_model_true)
    exposed = [k for k, s in enumerate(dfn["sets"]) if int(s.get("exposed_facets", 0)) > 0]
    n_true = dip_dipdir_to_normal(*np.array([orient[k] for k in exposed], np.float64).T).reshape(-1, 3) @ R.T
    truth = [(float(dd[0]), float(dd[1])) for dd in (normal_to_dip_dipdir(n) for n in n_true)]
    det = [(float(s["dip_deg"]), float(s["dip_direction_deg"])) for s in det_sets]
    m = match_sets(det, truth)
    ax = axial_angle_deg(n_true[:, None, :], n_true[None, :, :])
    np.fill_diagonal(ax, 180.0)
    separable = (ax.min(axis=1) >= SEPARABLE_DEG) if len(truth) > 1 else np.ones(len(truth), bool)
    sep_err = [float(a) for (ti, _), a in zip(m.pairs, m.angle_deg) if separable[ti]]
    spacing = []
    for ti, di in m.pairs:
        vis = visible_spacing(site, exposed[ti], points_per_facet, min_points)
        true_sp = scale * float(vis["mean_spacing_m"])
        vol = scale * float(vis["volume_mean_spacing_m"])
        got = det_sets[di].get("spacing_m", det_sets[di].get("mean_spacing_m"))
        if isinstance(got, dict):
            got = got.get("mean_m", got.get("mean"))
        found = float("nan") if got is None else float(got)
        spacing.append(
            {
                "set": dfn["sets"][exposed[ti]]["id"],
                "true_mean_m": true_sp,
                "found_m": None if got is None else found,
                "err_pct": 100.0 * abs(found - true_sp) / true_sp,  # NaN: no spacing, or < 2 visible planes
                "visible_planes": int(vis["planes"]),
                "found_planes": det_sets[di].get("spacing_scanline_planes"),
                "edge_strips": det_sets[di].get("spacing_edge_strips"),
                "narrow_planes": det_sets[di].get("spacing_narrow_planes"),
                "volume_mean_m": vol,
                "volume_err_pct": 100.0 * abs(found - vol) / vol,
                "volume_mean_ci95_m": [scale * float(v) for v in vis["volume_mean_ci95_m"]],
            }
        )
    return {
        "found": len(m.pairs),
        "true": len(truth),
        "max_sep_err_deg": max(sep_err) if sep_err else float("nan"),
        "max_err_deg": m.max_angle_deg,
        "spacing": spacing,
        "spacing_err_max_pct": max(
            (s["err_pct"] for s in spacing if math.isfinite(s["err_pct"])), default=float("nan")
        ),
        "spacing_volume_err_max_pct": max(
            (s["volume_err_pct"] for s in spacing if math.isfinite(s["volume_err_pct"])), default=float("nan")
        ),
        # fewer than 2 visible planes: no truth to score against; a truth but no spacing reported: a miss
        "spacing_unscored": [s["set"] for s in spacing if not s["visible_planes"] >= 2],
        "spacing_not_found": [
            s["set"] for s in spacing if s["visible_planes"] >= 2 and not math.isfinite(s["err_pct"])
        ],
        "invented": [det[i] for i in m.invented],
        "missed": [dfn["sets"][exposed[i]]["id"] for i in m.missed],
        "separable": [dfn["sets"][exposed[i]]["id"] for i in range(len(truth)) if separable[i]],
    }


SPACING_TRUTH = (
    "chain_spacing_err_max_pct: each matched set's spacing_m against the mean normal spacing of the set's planes "
    "the survey shows (rock_sim.dfn.visible_spacing: >= spacing_min_points points in the analysed cloud, each plane "
    "extended with its own normal to a scanline along the set normal through their exposure); "
    "_spacing_volume_err_max_pct: against the generator's volume mean (every plane of the modelled volume, most never "
    "exposed), which 2-8 visible planes per set cannot pin down (see volume_mean_ci95_m per set)"
)


def spacing_summary(sets: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The spacing details beside ``chain_spacing_err_max_pct``: the volume figure, the sets left unscored (under 2
    visible planes) or without a spacing, and the sets within 15 %."""
    rows = [r for s in sets for r in s["spacing"]]
    scored = [r for r in rows if r["visible_planes"] >= 2]
    return {
        "_spacing_truth": SPACING_TRUTH,
        "_spacing_volume_err_max_pct": _stat(np.max, [s["spacing_volume_err_max_pct"] for s in sets]),
        "_spacing_sets_within_15pct": f"{sum(1 for r in scored if r['err_pct'] <= 15.0)} of {len(scored)}",
        "_spacing_sets_unscored": sum(len(s["spacing_unscored"]) for s in sets),
        "_spacing_sets_not_found": sum(len(s["spacing_not_found"]) for s in sets),
    }


def analysed_points_per_facet(survey_dir: Path, n_facets: int, disc: dict[str, Any] | None) -> NDArray[np.int64]:
    """(F,) survey points per true facet in the cloud the discontinuity stage analyses: ``survey_dir``'s
    ``cloud.ply`` after that stage's subsample (:func:`~rock_susceptibility.discontinuities.pipeline.
    subsample_stage` with the prepare config's ``disc`` section), each point's facet from ``survey_truth.npz``."""
    from rock_sim.survey import CLOUD_FILE, TRUTH_FILE
    from rock_susceptibility.cloud_io import PointCloudData, read_cloud
    from rock_susceptibility.discontinuities.pipeline import DiscontinuityConfig, subsample_stage

    cfg = DiscontinuityConfig.from_dict(disc, "prepare config: discontinuities")
    cloud = read_cloud(survey_dir / CLOUD_FILE)
    with np.load(survey_dir / TRUTH_FILE) as z:
        facet = np.asarray(z["truth_facet"], np.int64)
    if len(facet) != len(cloud):
        raise ChainBenchError(
            f"{survey_dir}: {len(facet)} truth facets for {len(cloud)} cloud points; re-run the survey"
        )
    sub = subsample_stage(PointCloudData(cloud.xyz, fields={"orig": np.arange(len(cloud))}), cfg)
    f = facet[np.asarray(sub.fields["orig"], np.int64)]
    return np.bincount(f[f >= 0], minlength=n_facets).astype(np.int64)


def sets_of_seed(seed: int, work: Path, survey: dict[str, Any], log: Any = print) -> dict[str, Any]:
    """Truth, survey, discontinuity stage and :func:`score_sets` of one seed; times [s] under ``times``."""
    from rock_sim.dfn import default_dfn_spec, generate_dfn_site
    from rock_sim.survey import CLOUD_FILE, SurveyErrorModel, load_survey_meta, save_survey, simulate_survey
    from rock_susceptibility.cloud_io import read_cloud
    from rock_susceptibility.discontinuities.outputs import write_outputs
    from rock_susceptibility.discontinuities.pipeline import DiscontinuityConfig, run_pipeline
    from rockar_tools.cli_prepare_all import DEFAULT_CONFIG, load_prepare_config

    d = work / f"seed{seed}"
    times: dict[str, float] = {}
    t0 = time.perf_counter()
    site = generate_dfn_site(default_dfn_spec(seed))
    times["truth_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    em = replace(SurveyErrorModel(seed=seed), **survey)
    sdir = d / "survey"
    meta: dict[str, Any] | None = None
    if (sdir / "survey.json").is_file():
        old = load_survey_meta(sdir)
        if json.loads(json.dumps(old.get("error_model"))) == json.loads(json.dumps(asdict(em))):
            meta = old
    if meta is None:
        sv = simulate_survey(site, em)
        save_survey(sv, sdir)
        meta = dict(sv["meta"])
    times["survey_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    cfg, _ = load_prepare_config(DEFAULT_CONFIG)
    disc = cfg.get("discontinuities")
    dc = DiscontinuityConfig.from_dict(disc, "prepare config: discontinuities")
    result = run_pipeline(read_cloud(sdir / CLOUD_FILE), dc)
    write_outputs(result, d / "discontinuities")
    times["prepare_discontinuities_s"] = time.perf_counter() - t0
    counts = analysed_points_per_facet(sdir, len(site.facets), disc)
    T = np.asarray(meta["georef"]["T"], np.float64)
    sets = score_sets(d / "discontinuities" / "joint_sets.json", site, T, counts, dc.spacing_min_points)
    log(
        f"seed {seed}: sets {sets['found']}/{sets['true']}, max sep err {sets['max_sep_err_deg']:.2f} deg, spacing "
        f"{sets['spacing_err_max_pct']:.1f} % (volume {sets['spacing_volume_err_max_pct']:.0f} %); "
        + ", ".join(f"{k} {v:.0f}" for k, v in times.items())
    )
    return {"seed": seed, **sets, "times": times}


def run_sets_only(args: argparse.Namespace, seeds: list[int], survey: dict[str, Any]) -> int:
    """The set keys of the chain bench on ``seeds`` (see the module docstring)."""
    t_start = time.perf_counter()
    load_start = os.getloadavg()
    out: list[dict[str, Any]] = []
    failed: dict[str, str] = {}
    with contextlib.ExitStack() as stack:
        work = Path(args.work) if args.work else Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="chain_")))
        for seed in tqdm(seeds, desc="bench chain sets", unit="seed", file=sys.stderr):
            try:
                out.append(sets_of_seed(seed, work, survey, tqdm.write))
                if args.json:  # partial results after each seed (a run cut short still tells its seeds)
                    Path(str(args.json) + ".partial").write_text(json.dumps(out, default=float))
            except (RockARError, OSError) as exc:  # one failed seed is reported, the others still run
                tqdm.write(f"rockar bench chain: seed {seed}: {exc}", file=sys.stderr)
                failed[str(seed)] = str(exc)
    if not out:
        print(f"rockar bench chain: every seed failed ({failed}); nothing to report", file=sys.stderr)
        return 1
    results: dict[str, Any] = {
        "chain_sets_found": int(sum(s["found"] for s in out)),
        "chain_sets_true": int(sum(s["true"] for s in out)),
        "chain_max_orientation_error_deg": _stat(np.max, [s["max_sep_err_deg"] for s in out]),
        "chain_spacing_err_max_pct": _stat(np.max, [s["spacing_err_max_pct"] for s in out]),
    }
    extra = {
        "_mode": f"--sets-only {','.join(map(str, seeds))}: truth, survey and the discontinuity stage only",
        "_survey_overrides": survey,
        "_sets_per_seed": out,
        **spacing_summary(out),
        "_failed_seeds": failed,
        "_bench_s": time.perf_counter() - t_start,
        "_load_average_1m_start_end": [round(load_start[0], 2), round(os.getloadavg()[0], 2)],
        "_machine_note": benchutil.machine_note(),
    }
    benchutil.report({**results, **extra}, args.json, "rockar bench chain --sets-only", SET_AIMS)
    return 0
