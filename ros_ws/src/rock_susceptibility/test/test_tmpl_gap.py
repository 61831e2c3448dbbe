"""Pro-SP on a reconstructed mesh (issue 29): holes in a plane's faces, zigzag contours, edges on plane lines.

A survey mesh is blunt and noisy: the face normals scatter, so a plane's faces come out as a sieve, and its
contour follows the triangles in a zigzag.  These tests build a noisy triangulated step (two planes meeting
at a 90° crease) and check that the template's edge lands on the crease, straight, in few segments.
"""

from __future__ import annotations

import numpy as np

from rock_susceptibility.template.geometry import MeshTopology
from rock_susceptibility.template.planes import StructuralPlane, fill_label_holes
from rock_susceptibility.template.prosp import ContourParams, _fit_segment, extract_prosp


def grid(nx: int, ny: int, step: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """A flat (nx x ny cells) triangulated grid in z = 0: vertices (V, 3), faces (2 nx ny, 3)."""
    xs, ys = np.meshgrid(np.arange(nx + 1) * step, np.arange(ny + 1) * step)
    v = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], axis=1)
    f = []
    for j in range(ny):
        for i in range(nx):
            a = j * (nx + 1) + i
            f += [[a, a + 1, a + nx + 2], [a, a + nx + 2, a + nx + 1]]
    return v, np.asarray(f, np.int64)


def face_areas(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    return 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)


def test_fill_label_holes_closes_holes_and_moves_no_face_between_planes() -> None:
    v, f = grid(20, 10)
    topo = MeshTopology.from_mesh(v, f)
    cx = v[f].mean(axis=1)[:, 0]
    labels = np.where(cx < 1.0, 0, 1).astype(np.int64)  # plane 0 left half, plane 1 right half
    strip = (cx > 0.9) & (cx < 1.1)
    labels[strip] = -1  # the free strip between the two planes (a rounded crease): stays free
    rng = np.random.default_rng(0)
    inner0 = np.flatnonzero((cx > 0.2) & (cx < 0.7) & (v[f].mean(axis=1)[:, 1] > 0.2) & (v[f].mean(axis=1)[:, 1] < 0.8))
    holes = rng.choice(inner0, 25, replace=False)
    labels[holes] = -1
    out = fill_label_holes(labels, topo.edge_faces, face_areas(v, f), max_hole_m2=0.5)
    assert (out[holes] == 0).all()
    assert (out[strip] == -1).all()  # touches two planes: not a hole of either
    assert np.array_equal(out[labels >= 0], labels[labels >= 0])
    # a big free region is not a hole
    big = (cx > 0.1) & (cx < 0.8)
    lab2 = np.where(big, -1, labels)
    out2 = fill_label_holes(lab2, topo.edge_faces, face_areas(v, f), max_hole_m2=0.05)
    assert (out2[big & ~strip] == -1).mean() > 0.9


def test_fit_segment_is_the_least_squares_line() -> None:
    t = np.linspace(0, 1, 21)
    zig = np.stack([t, 0.01 * (-1.0) ** np.arange(21), np.zeros(21)], axis=1)
    a, b = _fit_segment(zig)
    assert abs(a[1]) < 0.002 and abs(b[1]) < 0.002  # through the middle of the zigzag, not on a tooth
    assert np.isclose(a[0], 0, atol=1e-9) and np.isclose(b[0], 1, atol=1e-9)


def noisy_step(seed: int, noise_m: float = 0.006) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A floor z = 0 (y < 1) and a wall y = 1 (z > 0) made of one grid folded at y = 1, jittered."""
    v, f = grid(30, 20, 0.1)  # x 0..3, y 0..2
    y = v[:, 1].copy()
    folded = v.copy()
    up = y > 1.0
    folded[up, 1] = 1.0
    folded[up, 2] = y[up] - 1.0
    rng = np.random.default_rng(seed)
    folded += rng.normal(0, noise_m, folded.shape) * np.array([1, 1, 1])
    labels = np.where(v[f].mean(axis=1)[:, 1] < 1.0, 0, 1).astype(np.int64)
    return folded, f, labels


def test_prosp_edge_of_a_noisy_crease_is_straight_and_on_the_plane_line() -> None:
    floor = StructuralPlane(0, "J1", np.array([1.5, 0.5, 0.0]), np.array([0.0, 0.0, 1.0]), 500, 3.0, True)
    wall = StructuralPlane(1, "J2", np.array([1.5, 1.0, 0.5]), np.array([0.0, -1.0, 0.0]), 500, 3.0, True)
    planes = {0: floor, 1: wall}
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    T = np.eye(4)  # camera at (1.5, -2.5, 1.5) looking along +y, slightly down
    T[:3, :3] = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
    T[:3, 3] = (1.5, -2.5, 1.0)
    for seed in range(3):
        v, f, labels = noisy_step(seed)
        topo = MeshTopology.from_mesh(v, f)
        edges = extract_prosp(v, f, topo, labels, planes, [0], K, 640, 480, T, ContourParams(min_edge_angle_deg=20.0))
        # the floor's contour along the crease (y = 1, z = 0), away from the grid's own borders
        seg = edges.segments
        mid = seg.mean(axis=1)
        crease = (np.abs(mid[:, 1] - 1.0) < 0.05) & (np.abs(mid[:, 2]) < 0.05)
        assert crease.any(), seg
        on = seg[crease]
        length = np.linalg.norm(on[:, 1] - on[:, 0], axis=1)
        assert length.sum() > 2.0  # most of the 3 m crease (border vertices are not snapped)
        # on the line of the two planes within a few mm (the jitter is 6 mm), not on a zigzag tooth
        assert np.abs(on[..., 1] - 1.0).max() < 0.006 and np.abs(on[..., 2]).max() < 0.006, on
        assert crease.sum() <= 6  # a few straight pieces, not one per triangle
