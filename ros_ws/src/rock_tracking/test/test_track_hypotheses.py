"""Several hypotheses per site on the acquisition's coarse levels (issue 28 §1).

The search keeps, besides the candidate its rule chose, the next strongest local maxima of ``|g.n|``
(:func:`.fused.search_edges_nb` ``cand`` / ``ncand``); the IRLS then re-associates each site, at every
iteration after the first, with its hypothesis nearest the model line at the current pose
(:func:`.robust._irls_nb` ``xk`` / ``nk``).
"""

from __future__ import annotations

import math

import numpy as np

from rock_geometry.camera import PinholeCamera
from rock_geometry.pose import invert, se3_exp
from rock_tracking.tracker import TrackerConfig
from rock_tracking.tracker.fused import search_edges_nb
from rock_tracking.tracker.moving_edges import SiteState
from rock_tracking.tracker.robust import _irls_nb, camera_vector, line_residuals_fast
from rock_tracking.tracker.tracker import search_rule_args

W, H = 64, 40


def _two_steps() -> np.ndarray:
    """Grey 40 | 100 at x = 27.5 (a weak step), 100 | 230 at x = 37.5 (a strong one), blurred."""
    xs = np.arange(W, dtype=float)
    row = np.where(xs < 27.5, 40.0, np.where(xs < 37.5, 100.0, 230.0))
    k = np.exp(-0.5 * (np.arange(-4, 5) / 0.8) ** 2)
    row = np.convolve(np.pad(row, 4, mode="edge"), k / k.sum(), "valid")
    return np.ascontiguousarray(np.tile(np.round(row).astype(np.uint8), (H, 1)))


def _search(img: np.ndarray, u: float, kmax: int, nearest_ratio: float):
    n = 8
    uv = np.c_[np.full(n, u), np.linspace(12.0, 27.0, n)]
    nrm = np.tile([1.0, 0.0], (n, 1))
    state = np.zeros(n, np.int8)
    x, off, strength = np.zeros((n, 2)), np.zeros(n), np.zeros(n)
    cand, ncand = np.full((n, kmax), np.nan), np.zeros(n, np.int64)
    cfg = TrackerConfig(peak_nearest_ratio=nearest_ratio, line_pair_px=0.0)
    sites = (n, uv, nrm, state)  # the first n sites, their pixels, normals and states
    cos_t = math.cos(math.radians(cfg.normal_threshold_deg))
    rule = search_rule_args(cfg, 0)
    # no log pairs, no flags, no climb; the hypotheses of at least 0.3 of the strongest
    search_edges_nb(img, 0.125, *sites, 10, 3.0, cos_t, *rule, x, off, strength, 0.0, None, False, cand, ncand, 0.3)
    assert np.all(state == SiteState.OK)
    return off, cand, ncand


def test_search_keeps_the_chosen_candidate_first_and_the_other_edge_as_a_hypothesis() -> None:
    img = _two_steps()
    # prediction at x = 29: the weak step is 1.5 px away, the strong one 8.5 px
    off, cand, ncand = _search(img, 29.0, 3, 0.3)
    np.testing.assert_array_equal(ncand, 2)  # the two steps, nothing else
    np.testing.assert_allclose(cand[:, 0], off)
    np.testing.assert_allclose(off, -1.5, atol=0.3)  # the nearest rule: the weak step
    np.testing.assert_allclose(cand[:, 1], 8.5, atol=0.3)  # the strong step is kept as a hypothesis
    # the strongest rule chooses the strong step; the weak one becomes the hypothesis
    off, cand, ncand = _search(img, 29.0, 3, 1.0)
    np.testing.assert_allclose(off, 8.5, atol=0.3)
    np.testing.assert_allclose(cand[:, 1], -1.5, atol=0.3)
    # one slot: the chosen candidate only
    off, cand, ncand = _search(img, 29.0, 1, 0.3)
    np.testing.assert_array_equal(ncand, 1)
    np.testing.assert_allclose(cand[:, 0], off)


CAM = PinholeCamera(320, 240, np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]]), [0, 0, 0, 0, 0])


def _lines(rng: np.random.Generator, n_edges: int = 24):
    """Model segments on a plane 3 m ahead (the camera at the origin), four sites each, and the sites' true
    image points."""
    P, Q = [], []
    cv = camera_vector(CAM)
    for _ in range(n_edges):
        a = np.r_[rng.uniform(-0.8, 0.8, 2), 3.0]
        d = np.r_[np.cos(th := rng.uniform(0, np.pi)), np.sin(th), 0.0] * 0.4
        for s in np.linspace(0.1, 0.9, 4):
            p, q = a + s * d, a + s * d + 0.05 * d
            P.append(p)
            Q.append(q)
    P, Q = np.array(P), np.array(Q)
    true = np.c_[300.0 * P[:, 0] / P[:, 2] + 159.5, 300.0 * P[:, 1] / P[:, 2] + 119.5]
    assert np.abs(line_residuals_fast(cv, np.eye(4), P, Q, true)[0]).max() < 1e-9
    return P, Q, true, cv


def _fit(T0, P, Q, x, cv, xk=None, nk=None):
    args = (T0, P, Q, x.copy(), np.ones(len(P)), cv, 40, 0.5, 1e-3, 0.01, 0.5, 0.0)
    T, _, ok = _irls_nb(*args) if xk is None else _irls_nb(*args, xk, nk)
    return T, ok


def _case(seed: int) -> tuple[float, float, float]:
    """One random line set; median |residual| [px] of the true points after the plain fit, after the fit with
    two hypotheses per site, and after the fit with one (which must be the plain one)."""
    rng = np.random.default_rng(seed)
    P, Q, true, cv = _lines(rng)
    n = len(P)
    T0 = invert(se3_exp(np.r_[0.04, -0.02, 0.0, *np.deg2rad([0.0, 0.0, 1.0])]))
    r0 = line_residuals_fast(cv, T0, P, Q, true)[0]
    e = Q[:, :2] / Q[:, 2:] - P[:, :2] / P[:, 2:]
    nrm = np.c_[-e[:, 1], e[:, 0]] / np.linalg.norm(e, axis=1, keepdims=True)
    dr = line_residuals_fast(cv, T0, P, Q, true + nrm)[0] - r0  # residual per px along the normal
    ghost = true + (-r0 / dr + rng.uniform(-2.0, 2.0, n))[:, None] * nrm
    wrong = rng.random(n) < 0.45
    chosen = np.where(wrong[:, None], ghost, true)
    xk = np.stack([chosen, np.where(wrong[:, None], true, ghost)], axis=1)
    T_single, ok1 = _fit(T0, P, Q, chosen, cv)
    T_hyp, ok2 = _fit(T0, P, Q, chosen, cv, xk, np.full(n, 2, np.int64))
    T_one, _ = _fit(T0, P, Q, chosen, cv, chosen[:, None, :].copy(), np.ones(n, np.int64))
    assert ok1 and ok2
    np.testing.assert_allclose(T_one, T_single, atol=1e-12)

    def err(T: np.ndarray) -> float:
        return float(np.median(np.abs(line_residuals_fast(cv, T, P, Q, true)[0])))

    return err(T_single), err(T_hyp), err(T_one)


def test_re_association_recovers_the_pose_when_near_half_the_chosen_points_are_a_neighbour_edge() -> None:
    """As on trial 14's coarse level (44 % of the sites right): the start pose is ~2.5 px off, and at 45 % of
    the sites the search chose a neighbour edge within 2 px of the start pose's model line (the true edge
    is the site's other hypothesis; at the others the neighbour edge is).  12 random line sets."""
    errs = np.array([_case(seed)[:2] for seed in range(12)])
    single, hyp = errs[:, 0], errs[:, 1]
    assert np.sum(hyp < 0.05) >= 9  # re-associated with the true edges: the true pose (10 of 12 here)
    assert np.sum(single < 0.05) == 0  # the fixed points hold the plain fit off (0.07-1.5 px)
    assert np.median(hyp) < 0.1 * np.median(single)
