"""``rockar bench chain --sets-only SEEDS``: the chain's joint sets alone (issue 29 §2), without tracking.

Per seed, the same truth (:func:`rock_sim.dfn.generate_dfn_site` of ``default_dfn_spec(seed)``) and survey
(:func:`rock_sim.survey.simulate_survey`, the chain's error model and ``--survey-set`` overrides; a kept ``--work``
directory's survey of the same model is reused) as the full bench, then only the discontinuity stage of
``rockar prepare all`` (the default prepare config's ``discontinuities`` section) and
:func:`rockar_tools.bench_chain.score_sets`.  It writes the four set keys of the chain bench and
``_sets_per_seed``; on seeds outside the committed run (e.g. 5-9) it checks that the set figures are not tuned to
the benched seeds.  A few minutes for five seeds instead of the whole chain's 25.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import tempfile
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from rock_geometry.errors import RockARError
from rockar_tools import benchutil
from rockar_tools.bench_chain import AIMS, analysed_points_per_facet, score_sets, spacing_summary
from rockar_tools.bench_chain_vgsi import _stat

SET_KEYS = ("chain_sets_found", "chain_sets_true", "chain_max_orientation_error_deg", "chain_spacing_err_max_pct")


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
        "_machine_note": "2-core VM shared with other helpers running at the same time; times are wall clock",
    }
    aims = {k: AIMS[k] for k in SET_KEYS if k in AIMS}
    benchutil.report({**results, **extra}, args.json, "rockar bench chain --sets-only", aims)
    return 0
