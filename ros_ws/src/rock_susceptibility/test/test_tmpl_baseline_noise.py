"""ALL / CENTER on a noisy surveyed mesh (issue 29 §3): the crease test reads denoised normals.

A 40° fold between two flat faces, meshed at 4 cm with 5 mm of seeded vertex noise (a Poisson survey mesh's
triangle-to-triangle scatter, median dihedral about 10°).  The per-triangle crease test marks edges all over both
faces; with the bilateral normal filter the crease edges lie on the fold.
"""

from __future__ import annotations

import numpy as np
import pytest

from rock_susceptibility.template.baselines import BaselineParams, extract_baseline, filter_normals
from rock_susceptibility.template.geometry import MeshTopology, face_normals
from rock_susceptibility.template.views import MeshView

FOLD_DEG = 40.0
W, H = 640, 480
K = np.array([[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]])


def folded_sheet(noise_m: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Vertices / faces of z = 0 (x < 0) and z = x tan(FOLD_DEG) (x > 0) on [-1, 1]^2, 4 cm grid, noise on z."""
    g = np.linspace(-1.0, 1.0, 51)
    x, y = np.meshgrid(g, g, indexing="ij")
    z = np.where(x > 0, x * np.tan(np.radians(FOLD_DEG)), 0.0)
    z = z + np.random.default_rng(seed).normal(0.0, noise_m, z.shape)
    v = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    n = len(g)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    b, c, d = a + n, a + n + 1, a + 1
    f = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])  # counter-clockwise from +z: normals up
    return v, f.astype(np.int64)


def camera_above() -> np.ndarray:
    """T_slope_camera of a camera 5 m above the sheet, looking down (-z)."""
    T = np.eye(4)
    T[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    T[:3, 3] = [0.0, 0.0, 5.0]
    return T


def crease_edges(v: np.ndarray, f: np.ndarray, **params: float) -> np.ndarray:
    """Midpoints (M, 3) and lengths of the CENTER edges inside the sheet (mesh borders left out)."""
    T = camera_above()
    topo = MeshTopology.from_mesh(v, f)
    depth, _, _ = MeshView(v, f).raycast(K, W, H, T)
    es = extract_baseline(v, f, topo, K, W, H, T, depth, "CENTER", BaselineParams(**params))
    seg = es.segments
    mid = seg.mean(axis=1)
    inner = (np.abs(mid[:, 0]) < 0.9) & (np.abs(mid[:, 1]) < 0.9)
    length = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1)
    return np.column_stack([mid[inner], length[inner]])


@pytest.fixture(scope="module")
def sheet() -> tuple[np.ndarray, np.ndarray]:
    return folded_sheet(0.005)


def test_noisy_mesh_creases_lie_on_the_fold(sheet):
    v, f = sheet
    e = crease_edges(v, f)
    on_fold = np.abs(e[:, 0]) < 0.12
    assert e[on_fold, 3].sum() >= 1.2  # most of the 1.8 m of fold inside the sheet
    assert e[~on_fold, 3].sum() <= 0.2 * e[:, 3].sum()  # little noise on the flat faces


def test_per_triangle_test_marks_the_noise(sheet):
    """The old behaviour (normal_filter_edges 0): most crease length lies off the fold, on the noise."""
    v, f = sheet
    e = crease_edges(v, f, normal_filter_edges=0.0)
    on_fold = np.abs(e[:, 0]) < 0.12
    assert e[~on_fold, 3].sum() > e[on_fold, 3].sum()


def test_filter_keeps_an_exact_fold_and_flattens_noise(sheet):
    v0, f0 = folded_sheet(0.0)
    n0 = face_normals(v0, f0)
    out = filter_normals(v0, f0, n0, 0.12, 15.0, 2)
    c0 = v0[f0].mean(axis=1)
    far = np.abs(c0[:, 0]) > 0.25  # two passes of 0.12 m
    np.testing.assert_allclose(out[far], n0[far], atol=1e-9)  # two exact planes: away from the fold nothing moves
    left = out[(c0[:, 0] < 0) & (c0[:, 0] > -0.04)].mean(axis=0)
    right = out[(c0[:, 0] > 0) & (c0[:, 0] < 0.04)].mean(axis=0)
    fold = np.degrees(np.arccos(left @ right / np.linalg.norm(left) / np.linalg.norm(right)))
    assert fold >= 0.9 * FOLD_DEG  # the fold stays sharp (the range weight keeps the other face out)
    v, f = sheet
    n = face_normals(v, f)
    out = filter_normals(v, f, n, 0.12, 15.0, 2)
    c = v[f].mean(axis=1)
    flat = c[:, 0] < -0.2
    before = np.degrees(np.arccos(np.clip(n[flat, 2], -1, 1)))
    after = np.degrees(np.arccos(np.clip(out[flat, 2], -1, 1)))
    assert np.median(after) < 0.4 * np.median(before)
