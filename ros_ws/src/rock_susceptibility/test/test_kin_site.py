"""Kinematic maps on synthetic DFN sites (rock_sim.dfn) against their ground-truth failure zones.

1. With the generator's exact outward normals the vectorised tests reproduce its per-facet
   ground truth *exactly* (every point, every set / pair, overhang mask): the conventions agree.
2. With normals estimated from the cloud (local_planes k = 30, refined to facet scale by
   segment_normals — the default), precision and recall of the feasible region per point, leaving
   out facets the generator lists as ambiguous, are ≥ 0.9 for every mechanism, and the per-point
   overhang flag agrees with the generator's mask on ≥ 98 % of the points — all points, and the points
   off the facets the generator itself lists as overhang-ambiguous (docs/METHOD.md, kinematics).
   Seed 0 runs by default, seeds 1–3 with ``--runslow``.
"""

from __future__ import annotations

import numpy as np
import pytest

from rock_susceptibility.kinematics import MECHANISMS, set_geometry
from rock_susceptibility.susceptibility import analyse
from rockar_tools.bench_kinematics import site_scores, site_sets, site_truth
from tests.support.sites import default_site


@pytest.fixture(scope="module")
def site0():
    return default_site(0)


def check_exact(site) -> None:
    geom = set_geometry(site_sets(site))
    res = analyse(site.cloud_normal, geom)
    truth = site_truth(site)
    np.testing.assert_array_equal(res.overhang, truth["overhang"])
    fz = site.ground_truth["failure_zones"]
    for m in MECHANISMS:
        np.testing.assert_array_equal(res.mechanisms[m].feasible, truth[m], err_msg=m)
        assert 0.01 < truth[m].mean() < 0.99, m  # non-trivial zones
        # the feasible sets / pairs per facet match the generator's lists
        combos = (
            [tuple(int(i) for i in c) for c in geom.pairs] if m == "wedge" else [(k,) for k in range(len(geom.sets))]
        )
        key = "set_pairs" if m == "wedge" else "set_ids"
        bits = res.mechanisms[m].bits
        for zone in fz[m][:200]:
            pts = np.flatnonzero(site.cloud_facet == zone["facet_id"])
            if not len(pts):
                continue
            want = {tuple(c) if m == "wedge" else (c,) for c in zone[key]}
            got = {combos[k] for k in range(len(combos)) if int(bits[pts[0]]) >> k & 1}
            assert got == want, (m, zone)


def test_exact_normals_reproduce_the_ground_truth(site0):
    check_exact(site0)


def check_estimated(site) -> None:
    s = site_scores(site, mode="segment")
    for m in MECHANISMS:
        assert s[m]["precision"] >= 0.9 and s[m]["recall"] >= 0.9, (m, s[m])
    assert s["overhang"]["agreement"] >= 0.98, s["overhang"]
    assert s["overhang"]["agreement_unambiguous"] >= 0.98, s["overhang"]
    assert s["overhang"]["agreement_facet_vote"] >= 0.98, s["overhang"]


def test_estimated_normals_precision_recall_and_overhangs(site0):
    check_estimated(site0)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_more_seeds(seed):
    from rock_sim.dfn import default_dfn_spec, generate_dfn_site

    site = generate_dfn_site(default_dfn_spec(seed))
    check_exact(site)
    check_estimated(site)
