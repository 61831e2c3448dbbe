"""segment_normals: facet-scale normals from per-point k-NN normals (rock_susceptibility.kinematics)."""

from __future__ import annotations

import numpy as np
import pytest

from rock_susceptibility.discontinuities.local_planes import local_planes
from rock_susceptibility.kinematics import segment_normals


def rough_step(seed: int = 0, spacing: float = 0.03, lower_tilt_deg: float = -30.0, rough_m: float = 0.005):
    """A sub-vertical face 2° past vertical (overhang, facing south) above a slope face.

    Both 3 m × 1.5 m, joined along a horizontal edge at z = 0, with a smooth ``rough_m`` roughness
    (wavelengths 0.15 m and 0.4 m) along the normal and 1 mm noise: the per-point normals of the
    upper face scatter across the vertical, its facet normal does not.  The lower face leans
    ``lower_tilt_deg`` from vertical (−30°: a 60° slope; the dihedral angle at the edge is 2° minus it).
    """
    rng = np.random.default_rng(seed)
    u, v = np.meshgrid(np.arange(-1.5, 1.5, spacing), np.arange(0, 1.5, spacing), indexing="ij")
    u, v = u.ravel(), v.ravel()
    pts, nrm, lab = [], [], []
    for k, (tilt, sign) in enumerate(((2.0, 1.0), (lower_tilt_deg, -1.0))):
        t = np.radians(tilt)
        n = np.array([0.0, -np.cos(t), -np.sin(t)])  # outward, facing south; tilt > 0: overhang (n_z < 0)
        up = np.array([0.0, -np.sin(t), np.cos(t)])  # in-plane, upwards
        p = np.stack([u, np.zeros_like(u), np.zeros_like(u)], 1) + (sign * v)[:, None] * up
        rough = sum(
            rough_m * np.sin(p @ (2 * np.pi / lam * d / np.linalg.norm(d)) + ph)
            for lam, d, ph in ((0.15, rng.normal(size=3), 0.3), (0.4, rng.normal(size=3), 1.1))
        )
        p = p + (rough + rng.normal(0, 0.001, len(p)))[:, None] * n
        pts.append(p)
        nrm.append(np.tile(n, (len(p), 1)))
        lab.append(np.full(len(p), k))
    return np.vstack(pts), np.vstack(nrm), np.concatenate(lab)


def test_segment_normals_recover_the_facet_orientation():
    xyz, n_true, lab = rough_step()
    lp = local_planes(xyz, k=30, eta_max=0.2, outward_hint=np.array([0.0, -1.0, 0.0]))
    n_seg, seg = segment_normals(xyz, lp.normal, lp.eta)

    def err(n):
        return np.degrees(np.arccos(np.clip(np.abs((n * n_true).sum(1)), 0, 1)))

    overhang_true = n_true[:, 2] < 0
    local_agree = np.mean((lp.normal[:, 2] < 0) == overhang_true)
    seg_agree = np.mean((n_seg[:, 2] < 0) == overhang_true)
    assert np.median(err(n_seg)) < 0.5 * np.median(err(lp.normal))
    assert seg_agree > local_agree and seg_agree > 0.97, (local_agree, seg_agree)
    assert (seg >= 0).mean() > 0.8
    # segments do not straddle the two facets
    for s in np.unique(seg[seg >= 0]):
        members = lab[seg == s]
        assert np.bincount(members).max() / len(members) > 0.95
    # outward sense kept
    assert np.all((n_seg * n_true).sum(1) > 0)


def test_segment_normals_deterministic_and_small_input():
    xyz, _, _ = rough_step(seed=1)
    lp = local_planes(xyz, k=30, eta_max=0.2, outward_hint=np.array([0.0, -1.0, 0.0]))
    a = segment_normals(xyz, lp.normal, lp.eta)
    b = segment_normals(xyz, lp.normal, lp.eta)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    few, labels = segment_normals(xyz[:10], lp.normal[:10], lp.eta[:10])
    np.testing.assert_array_equal(few, lp.normal[:10])
    assert np.all(labels == -1)


def _err_deg(n, n_true):
    return np.degrees(np.arccos(np.clip(np.abs((n * n_true).sum(1)), 0, 1)))


def test_gentle_edge_is_not_crossed():
    """Two faces 10° apart (dihedral), 8 mm roughness: regions stay on their face, edge points get their own plane.

    Region growing tests each point against the region's plane, so a region cannot creep over a gentle
    edge through a chain of small normal changes; the boundary re-assignment gives the strip along the
    edge that the first region reached back to the face it lies on.
    """
    for seed in (0, 1, 2):
        xyz, n_true, lab = rough_step(seed=seed, lower_tilt_deg=-8.0, rough_m=0.008)
        lp = local_planes(xyz, k=30, eta_max=0.2, outward_hint=np.array([0.0, -1.0, 0.0]))
        n_seg, seg = segment_normals(xyz, lp.normal, lp.eta)
        for s in np.unique(seg[seg >= 0]):
            members = lab[seg == s]
            assert np.bincount(members, minlength=2).max() / len(members) > 0.95, seed
        # the strip 3-12 cm from the edge (about one k-NN radius; closer than 3 cm the side is a coin toss
        # at this roughness): most points carry their own face's plane, far more than their k-NN normals
        z = np.abs(xyz[:, 2])
        near = (z >= 0.03) & (z < 0.12)
        e_seg, e_loc = _err_deg(n_seg, n_true), _err_deg(lp.normal.astype(float), n_true)
        good_seg, good_loc = np.mean(e_seg[near] < 3.0), np.mean(e_loc[near] < 3.0)
        assert good_seg > 0.8 and good_seg > good_loc + 0.3, (seed, good_seg, good_loc)
        assert np.median(e_seg) < 1.0, seed


def test_segment_normals_rejects_bad_shapes():
    from rock_geometry.errors import ConfigError

    xyz, n, _ = rough_step()
    with pytest.raises(ConfigError, match="must be"):
        segment_normals(xyz, n[:-1], np.zeros(len(xyz)))
    with pytest.raises(ConfigError, match="graph_k"):
        segment_normals(xyz, n, np.zeros(len(xyz)), graph_k=40)
