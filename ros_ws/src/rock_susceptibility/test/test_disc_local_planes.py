"""Local planes (DSE step i): vectorised k-NN PCA against a slow per-point oracle, orientation, coplanarity."""

from __future__ import annotations

import numpy as np
import pytest

from rock_geometry.errors import ConfigError
from rock_susceptibility.discontinuities.local_planes import local_planes, pca_normals
from rock_susceptibility.orientation import dip_dipdir_to_normal, normal_to_dip_dipdir


def _reference_local_planes(xyz: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Obviously-correct per-point version: brute-force k-NN, covariance, eigh."""
    normals = np.empty((len(xyz), 3))
    eta = np.empty(len(xyz))
    for i, p in enumerate(xyz):
        d = np.sqrt(((xyz - p) ** 2).sum(axis=1))
        nb = xyz[np.argsort(d)[: k + 1]]  # the point itself + k neighbours
        c = np.cov(nb.T, bias=True)
        w, v = np.linalg.eigh(c)
        normals[i] = v[:, 0]
        eta[i] = w[0] / w.sum()
    return normals, eta


def _noisy_surface(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    u, v = rng.uniform(-1, 1, (2, n))
    z = 0.3 * np.sin(2 * u) + 0.2 * v**2 + rng.normal(0, 0.01, n)
    return np.c_[u, v, z]


def test_pca_matches_per_point_oracle() -> None:
    xyz = np.r_[_noisy_surface(300, 0), np.random.default_rng(1).uniform(-1, 1, (60, 3))]
    n_fast, eta_fast = pca_normals(xyz, k=12)
    n_ref, eta_ref = _reference_local_planes(xyz, 12)
    np.testing.assert_allclose(eta_fast, eta_ref, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(np.abs(np.sum(n_fast * n_ref, axis=1)), 1.0, atol=1e-6)


def test_dip_and_dip_direction_of_a_plane() -> None:
    rng = np.random.default_rng(2)
    for dip, dd in [(10, 45), (60, 200), (85, 300), (45, 0.5)]:
        n = dip_dipdir_to_normal(dip, dd)
        a = np.cross(n, [0, 0, 1.0]) if dip > 1 else np.array([1.0, 0, 0])
        a /= np.linalg.norm(a)
        b = np.cross(n, a)
        uv = rng.uniform(-2, 2, (2000, 2))
        xyz = uv[:, :1] * a + uv[:, 1:] * b + rng.normal(0, 0.002, (2000, 1)) * n
        lp = local_planes(xyz, k=30, outward_hint=n)
        assert np.all(lp.coplanar)
        assert np.median(np.abs(lp.dip_deg - dip)) < 0.5
        ddiff = np.abs((lp.dip_direction_deg - dd + 180) % 360 - 180)
        assert np.median(ddiff) < 0.5 / np.sin(np.radians(dip))  # dip direction is ill-defined as dip → 0
        assert np.all(lp.normal @ n > 0)  # oriented along the hint
        assert lp.normal.dtype == np.float32 and lp.dip_deg.dtype == np.float32


def test_coplanarity_flag_separates_plane_from_blob() -> None:
    rng = np.random.default_rng(3)
    plane = np.c_[rng.uniform(0, 2, (1500, 2)), rng.normal(0, 0.003, 1500)]
    blob = rng.normal(0, 0.5, (1500, 3)) + [10, 10, 10]
    lp = local_planes(np.r_[plane, blob], k=30, eta_max=0.2)
    assert lp.coplanar[:1500].mean() > 0.99
    # η ≤ 0.2 is DSE's lenient tolerance (η ≤ 1/3 always): a 3-D blob is mostly, not wholly, rejected
    assert lp.coplanar[1500:].mean() < 0.4
    assert np.median(lp.eta[:1500]) < 0.01 < 0.15 < np.median(lp.eta[1500:])
    assert np.all((lp.eta >= 0) & (lp.eta <= 1 / 3 + 1e-6))


def _step_cliff(seed: int, step: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """A cliff with three faces: a 75°-dipping main face towards +y, a bench (top) and an overhang roof."""
    rng = np.random.default_rng(seed)
    pts, nrm = [], []
    # main face: dip 75 towards north (+y); outward normal points north-up
    n_face = dip_dipdir_to_normal(75, 0)
    a = np.array([1.0, 0, 0])
    b = np.cross(n_face, a)
    uv = rng.uniform(0, 1, (4000, 2)) * [8, 6]
    pts.append(uv[:, :1] * a + uv[:, 1:] * b + [0, 0, 2])
    nrm.append(np.tile(n_face, (4000, 1)))
    # horizontal bench at the top, behind (south of) the crest at y = 0, z = 2 (outward = up)
    uv = rng.uniform(0, 1, (2500, 2)) * [8, 3]
    pts.append(np.c_[uv[:, 0], -uv[:, 1], np.full(2500, 2.0)])
    nrm.append(np.tile([0, 0, 1.0], (2500, 1)))
    # a small overhang roof sticking out of the face near its base (outward = down)
    uv = rng.uniform(0, 1, (800, 2)) * [3, 0.8]
    base = b * 3.0 + [0, 0, 2]
    pts.append(np.c_[2 + uv[:, 0], base[1] + uv[:, 1], np.full(800, base[2])])
    nrm.append(np.tile([0, 0, -1.0], (800, 1)))
    xyz = np.concatenate(pts) + rng.normal(0, 0.005, (7300, 3))
    return xyz, np.concatenate(nrm)


def test_outward_orientation_on_a_cliff_without_hint() -> None:
    xyz, n_true = _step_cliff(4)
    lp = local_planes(xyz, k=30)
    agree = np.sum(lp.normal * n_true, axis=1) > 0
    face, top = slice(0, 4000), slice(4000, 6500)
    assert agree[face].mean() > 0.97
    assert agree[top].mean() > 0.97


def test_per_point_hint_is_followed() -> None:
    xyz, n_true = _step_cliff(5)
    lp = local_planes(xyz, k=30, outward_hint=n_true)
    agree = np.sum(lp.normal * n_true, axis=1) > 0
    assert agree.mean() > 0.995  # edge points may disagree
    roof = slice(6500, 7300)
    assert agree[roof].mean() > 0.97
    d_up, _ = normal_to_dip_dipdir(n_true[roof])
    assert np.all(d_up == 0)


def test_deterministic_and_validated() -> None:
    xyz = _noisy_surface(800, 6)
    a = local_planes(xyz, k=20)
    b = local_planes(xyz, k=20)
    np.testing.assert_array_equal(a.normal, b.normal)
    np.testing.assert_array_equal(a.eta, b.eta)
    with pytest.raises(ConfigError, match="eta_max"):
        local_planes(xyz, eta_max=0.5)
    with pytest.raises(ConfigError, match="outward_hint"):
        local_planes(xyz, outward_hint=[1, 2])
    with pytest.raises(ConfigError, match=r"\(N, 3\)"):
        local_planes(xyz[:, :2])
