"""Joint sets (DSE step ii): axial spherical KDE, peaks, assignment (vs a per-point oracle), Fisher K."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import vonmises_fisher

from rock_geometry.errors import ConfigError
from rock_susceptibility.discontinuities.kde import BinnedPoles, axial_angle_deg, fibonacci_hemisphere
from rock_susceptibility.discontinuities.sets import (
    assign_to_sets,
    detect_sets,
    fisher_k,
    merge_close_sets,
    parallel_group,
    set_support,
)
from rock_susceptibility.orientation import angle_diff_deg, dip_dipdir_to_normal, normal_to_dip_dipdir


def _set_normals(dip: float, dd: float, kappa: float, n: int, seed: int) -> np.ndarray:
    mu = dip_dipdir_to_normal(dip, dd)
    v = vonmises_fisher(mu, kappa).rvs(n, random_state=np.random.default_rng(seed))
    flip = np.random.default_rng(seed + 1).random(n) < 0.5  # PCA normals have arbitrary sign
    v[flip] *= -1
    return v


def _reference_assign(normals: np.ndarray, axes: np.ndarray, cone: float) -> np.ndarray:
    """Slow per-point oracle: angle to each set axis (sign-blind), nearest within the cone else -1."""
    out = np.full(len(normals), -1)
    for i, n in enumerate(normals):
        best, best_ang = -1, 1e9
        for s, a in enumerate(axes):
            c = abs(float(np.dot(n, a))) / (np.linalg.norm(n) * np.linalg.norm(a))
            ang = np.degrees(np.arccos(min(1.0, c)))
            if ang < best_ang:
                best, best_ang = s, ang
        out[i] = best if best_ang <= cone else -1
    return out


def test_assignment_matches_oracle() -> None:
    rng = np.random.default_rng(0)
    normals = rng.normal(size=(3000, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    axes = dip_dipdir_to_normal(np.array([20, 70, 88]), np.array([10, 130, 250]))
    fast = assign_to_sets(normals, axes, 30.0)
    ref = _reference_assign(normals, axes, 30.0)
    # float32 inside the fast version: allow disagreement only within 1e-3° of a decision boundary
    diff = np.flatnonzero(fast != ref)
    for i in diff:
        ang = np.sort(axial_angle_deg(normals[i], axes))
        assert abs(ang[0] - 30.0) < 1e-3 or abs(ang[1] - ang[0]) < 1e-3
    assert len(diff) <= 3
    assert (fast == -1).any() and (fast >= 0).any()


def test_kde_is_axial_and_normalised() -> None:
    normals = _set_normals(60, 100, 80, 5000, 1)
    b = BinnedPoles(normals)
    grid = fibonacci_hemisphere(3000)
    d = b.density(grid, 100.0)
    np.testing.assert_allclose(b.density(-grid, 100.0), d, rtol=1e-12)  # ±x identical
    # mean over the hemisphere of the density in multiples of uniform ≈ 1 (integrates to 1)
    assert np.mean(d) == pytest.approx(1.0, rel=0.02)
    b2 = BinnedPoles(-normals)
    np.testing.assert_allclose(b2.density(grid, 100.0), d, rtol=1e-12)


def test_subvertical_set_crossing_primitive_circle_is_one_set() -> None:
    # dip 88 ± ~3°: about a third of the poles are on the "other side" of the net
    normals = _set_normals(88, 40, 300, 8000, 2)
    dips, _ = normal_to_dip_dipdir(normals)
    assert (dips > 90 - 1e-9).sum() == 0 and (np.abs(normals[:, 2]) < np.cos(np.radians(88))).mean() > 0.2
    det = detect_sets(normals)
    assert len(det.axes) == 1
    dip, dd = normal_to_dip_dipdir(det.axes[0])
    assert abs(dip - 88) < 1.0 and angle_diff_deg(dd, 40) < 1.0


def test_close_axes_after_the_fit_become_one_set_with_the_mean_of_both() -> None:
    """A sub-vertical set whose planes are tilted both ways across the vertical (three modes: 93°, 85°, 78°)
    left as two axes 11° apart (one on each side of the primitive circle): merged, axis at the set's mean."""
    parts = [
        _set_normals(87.0, 350.0, 2000, 3000, 10),
        _set_normals(85.0, 170.0, 2000, 3000, 11),
        _set_normals(78.0, 170.0, 2000, 3000, 12),
    ]
    other = _set_normals(45.0, 90.0, 400, 3000, 13)
    face = dip_dipdir_to_normal(70.0, 170.0)
    normals = np.vstack([*parts, other])
    two_halves = np.array([dip_dipdir_to_normal(87.0, 350.0), dip_dipdir_to_normal(81.5, 170.0)])
    axes = np.vstack([two_halves, dip_dipdir_to_normal(45.0, 90.0)])
    assert axial_angle_deg(axes[0], axes[1]) < 15.0
    out, groups = merge_close_sets(normals, axes, 15.0, face[None, :], 30.0)
    assert groups == [[0, 1], [2]]
    dip, dd = normal_to_dip_dipdir(out[0])
    # the three modes' mean (93 + 85 + 78) / 3 = 85.3° towards 170°
    assert abs(dip - 85.3) < 1.0 and angle_diff_deg(dd, 170.0) < 1.0
    assert axial_angle_deg(out[1], axes[2]) == pytest.approx(0.0, abs=1e-9)  # untouched
    # axes at least the separation apart, and the competitor (the slope face 11° from the set), stay apart
    kept, groups = merge_close_sets(normals, np.vstack([axes[1:]]), 15.0, face[None, :], 30.0)
    assert groups == [[0], [1]] and np.allclose(kept, axes[1:])


def test_planar_kde_would_split_it() -> None:
    """Control: folding poles to the lower hemisphere and using a planar (x, y) KDE gives two peaks."""
    from scipy.stats import gaussian_kde

    normals = _set_normals(88, 40, 300, 4000, 3)
    p = np.where(normals[:, 2:] > 0, -normals, normals)
    # equal-area (Lambert) projection of the lower-hemisphere poles
    r = np.sqrt(2 / (1 - p[:, 2]))
    xy = p[:, :2] * r[:, None] * np.sqrt(0.5)
    kde = gaussian_kde(xy.T)
    t = np.radians(40.0)
    line = np.outer(np.linspace(-1, 1, 201), [np.sin(t), np.cos(t)])
    dens = kde(line.T)
    peaks = [
        i for i in range(1, 200) if dens[i] > dens[i - 1] and dens[i] >= dens[i + 1] and dens[i] > 0.1 * dens.max()
    ]
    assert len(peaks) == 2  # DSE's planar KDE splits the set; ours (previous test) does not


def test_three_sets_automatic_semi_automatic_and_min_share() -> None:
    parts = [
        _set_normals(30, 200, 150, 6000, 4),
        _set_normals(75, 80, 150, 4000, 5),
        _set_normals(89, 330, 150, 3000, 6),
        _set_normals(50, 0, 150, 100, 7),  # < 1 % of points: not a set
    ]
    normals = np.concatenate(parts)
    det = detect_sets(normals, min_share=0.03)
    assert len(det.axes) == 3
    truth = dip_dipdir_to_normal(np.array([30, 75, 89]), np.array([200, 80, 330]))
    for a, t in zip(det.axes, truth):  # ordered by share: J1 = largest set
        assert axial_angle_deg(a, t) < 1.0
    two = detect_sets(normals, n_sets=2)
    assert len(two.axes) == 2 and axial_angle_deg(two.axes[0], truth[0]) < 1.0
    seeded = detect_sets(normals, seeds=[(80, 75), (40, 190)])  # rough guesses, 5-10° off
    assert axial_angle_deg(seeded.axes[0], truth[1]) < 1.0
    assert axial_angle_deg(seeded.axes[1], truth[0]) < 1.0
    with pytest.raises(ConfigError, match="no coplanar"):
        detect_sets(np.zeros((0, 3)))


def test_fisher_k_estimate() -> None:
    for kappa in (20.0, 100.0, 500.0):
        normals = _set_normals(45, 90, kappa, 20000, int(kappa))
        k = fisher_k(normals, dip_dipdir_to_normal(45, 90))
        assert k == pytest.approx(kappa, rel=0.05)


def test_detection_is_deterministic() -> None:
    normals = np.concatenate([_set_normals(30, 200, 100, 3000, 8), _set_normals(80, 20, 100, 3000, 9)])
    a = detect_sets(normals)
    b = detect_sets(normals)
    np.testing.assert_array_equal(a.axes, b.axes)


def _tilted(axis: np.ndarray, deg: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Unit vectors at ``deg`` from ``axis`` in random azimuths."""
    ref = np.cross(axis, rng.normal(size=(len(deg), 3)))
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    t = np.radians(deg)[:, None]
    return np.cos(t) * axis[None, :] + np.sin(t) * ref


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_set_support_family_of_parallel_planes_is_a_set(seed: int) -> None:
    rng = np.random.default_rng(seed)
    axis = dip_dipdir_to_normal(60.0, 130.0)
    pts = rng.integers(300, 3000, size=15).astype(float)
    normals = _tilted(axis, np.abs(rng.normal(0.0, 3.0, 15)), rng)
    normals[::2] *= -1  # plane normals are outward: either sign
    sup = set_support(pts, normals, axis)
    assert sup.accepted, sup.reason
    assert sup.effective_planes > 5 and sup.parallel_planes >= 12 and sup.parallel_share > 0.8
    assert sup.parallel_point_share > 0.8


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_set_support_rejects_one_facet_and_broad_scatter(seed: int) -> None:
    rng = np.random.default_rng(seed)
    axis = dip_dipdir_to_normal(80.0, 235.0)
    # one big facet (a side wing, a crest) with a few crumbs around it: a surface, not a set
    pts = np.r_[20000.0, rng.integers(20, 300, size=6)]
    one = set_support(pts, _tilted(axis, np.abs(rng.normal(0.0, 2.0, 7)), rng), axis)
    assert not one.accepted and one.effective_planes < 2 and "effective planes" in one.reason
    # many planes, each oriented on its own, evenly over a 25° cap (block-closing fractures): a density peak,
    # not a set
    pts = rng.integers(300, 3000, size=40).astype(float)
    broad = set_support(pts, _tilted(axis, 25.0 * np.sqrt(rng.uniform(size=40)), rng), axis)
    assert not broad.accepted and broad.effective_planes > 20 and "parallel family" in broad.reason
    # thresholds at 0 disable the tests
    assert set_support(
        pts,
        _tilted(axis, rng.uniform(0.0, 25.0, 40), rng),
        axis,
        min_effective_planes=0,
        min_parallel_planes=0,
        min_parallel_share=0,
        min_parallel_point_share=0,
    ).accepted
    with pytest.raises(ValueError, match="3 point counts but 2 normals"):
        set_support(np.ones(3), np.ones((2, 3)), axis)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_set_support_rejects_scatter_peaked_on_its_biggest_planes(seed: int) -> None:
    """A scatter of individually oriented planes (area-uniform over a 20° disc) whose biggest planes sit at
    the density peak: counted by plane, few are mutually parallel, so it is no set; the point-weighted
    concentration test alone cannot tell it from a set once the big planes dominate."""
    rng = np.random.default_rng(seed)
    axis = dip_dipdir_to_normal(80.0, 235.0)
    tilt = 20.0 * np.sqrt(rng.uniform(size=40))
    pts = np.where(tilt < 4.0, 8000.0, rng.integers(300, 1500, size=40).astype(float))
    sup = set_support(pts, _tilted(axis, tilt, rng), axis)
    assert sup.effective_planes > 4  # passes the repetition test ...
    assert not sup.accepted and sup.parallel_share < 0.3  # ... but not the parallel-family test


def test_parallel_group_counts_planes_of_either_sign() -> None:
    axis = dip_dipdir_to_normal(70.0, 10.0)
    rng = np.random.default_rng(5)
    group = _tilted(axis, np.full(6, 1.0), rng)  # pairwise <= 2° apart
    group[::2] *= -1
    lone = _tilted(axis, np.array([30.0]), rng)
    mask = parallel_group(np.vstack([group, lone]), np.full(7, 100.0), 5.0)
    np.testing.assert_array_equal(mask, [True] * 6 + [False])
    # equally many planes in two groups: the one with more points wins
    other = _tilted(dip_dipdir_to_normal(20.0, 200.0), np.full(6, 1.0), rng)
    pts = np.r_[np.full(6, 100.0), np.full(6, 300.0)]
    np.testing.assert_array_equal(parallel_group(np.vstack([group, other]), pts, 5.0), [False] * 6 + [True] * 6)
    assert parallel_group(np.zeros((0, 3)), np.zeros(0), 5.0).shape == (0,)
    with pytest.raises(ValueError, match="2 point counts but 1 normals"):
        parallel_group(lone, np.ones(2), 5.0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_set_support_parallel_crumbs_beside_big_planes_are_no_set(seed: int) -> None:
    """Ten small parallel planes beside a few big planes oriented each on its own (12-20° from the group):
    the group holds enough planes by number, but not the points."""
    rng = np.random.default_rng(seed)
    axis = dip_dipdir_to_normal(85.0, 225.0)
    crumbs = _tilted(axis, np.abs(rng.normal(0.0, 1.0, 10)), rng)
    big = _tilted(axis, rng.uniform(12.0, 19.0, 8), rng)
    pts = np.r_[rng.integers(100, 300, size=10), rng.integers(2000, 8000, size=8)].astype(float)
    sup = set_support(pts, np.vstack([crumbs, big]), axis)
    assert sup.parallel_planes >= 10 and sup.parallel_share > 0.5
    assert not sup.accepted and "of its plane points" in sup.reason


def _cluster(axis: np.ndarray, sigma_deg: float, n: int, rng: np.random.Generator) -> np.ndarray:
    return _tilted(axis, np.abs(rng.normal(0.0, sigma_deg, n)), rng)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_face_shoulder_finds_face_parallel_set_merged_with_the_face(seed: int) -> None:
    """A set 9° from a broad slope-face cluster has no density mode of its own; the shoulder search finds it
    from the asymmetric excess about the face axis, and adds nothing to a symmetric face cluster."""
    rng = np.random.default_rng(seed)
    face = dip_dipdir_to_normal(75.0, 180.0)
    j1 = dip_dipdir_to_normal(84.0, 181.0)
    other = _cluster(dip_dipdir_to_normal(40.0, 90.0), 3.0, 5000, rng)
    normals = np.vstack([_cluster(face, 6.0, 20000, rng), _cluster(j1, 2.5, 2500, rng), other])
    plain = detect_sets(normals, slope_axis=face)
    assert np.all(axial_angle_deg(plain.axes, j1[None, :]) > 5.0)  # merged with the face
    found = detect_sets(normals, slope_axis=face, face_shoulder_deg=25.0, face_axis=face)
    assert np.min(axial_angle_deg(found.axes, j1[None, :])) < 2.0
    symmetric = np.vstack([_cluster(face, 6.0, 20000, rng), other])
    assert len(detect_sets(symmetric, slope_axis=face, face_shoulder_deg=25.0, face_axis=face).axes) == 1


def test_slope_face_mode_as_candidate_set() -> None:
    """With ``face_as_candidate`` the mode at the slope face stays a candidate set (``face_index``) for the set
    validation to judge; without it, it is reported apart and is no set (the earlier behaviour)."""
    face = dip_dipdir_to_normal(84.0, 180.0)
    normals = np.vstack([_set_normals(84.0, 180.0, 300, 8000, 20), _set_normals(40.0, 90.0, 300, 3000, 21)])
    apart = detect_sets(normals, slope_axis=face)
    assert apart.slope_face is not None and apart.face_index is None and len(apart.axes) == 1
    cand = detect_sets(normals, slope_axis=face, face_as_candidate=True)
    assert cand.slope_face is None and len(cand.axes) == 2 and cand.face_index is not None
    assert axial_angle_deg(cand.axes[cand.face_index], face) < 1.0


def test_modes_absorbed_closer_than_the_separation_are_reported() -> None:
    """Two sets 10° apart (closer than the 15° separation) end as one set; the weaker mode is listed in
    ``merged`` with its orientation, the set it went to and the angle between them, not silently absorbed."""
    a, b = (60.0, 120.0), (60.0, 131.5)
    normals = np.vstack(
        [_set_normals(*a, 2000, 6000, 30), _set_normals(*b, 2000, 3000, 31), _set_normals(30, 300, 300, 3000, 32)]
    )
    det = detect_sets(normals, min_separation_deg=15.0)
    assert len(det.axes) == 2
    assert len(det.merged) >= 1
    m = det.merged[0]
    assert {"mode", "into", "angle_deg", "density_mud", "stage"} <= set(m)
    assert 8.0 <= m["angle_deg"] < 15.0
    assert axial_angle_deg(dip_dipdir_to_normal(*m["mode"]), dip_dipdir_to_normal(*b)) < 2.0
    assert axial_angle_deg(dip_dipdir_to_normal(*m["into"]), dip_dipdir_to_normal(*a)) < 2.0
    # at a 5° separation they are two sets and nothing is merged
    det5 = detect_sets(normals, min_separation_deg=5.0)
    assert len(det5.axes) == 3 and not [x for x in det5.merged if x["angle_deg"] > 5.0]
