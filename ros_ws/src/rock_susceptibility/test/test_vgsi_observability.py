"""VGSI's observability term: the edge Jacobian's conditioning, and a view of parallel edges ranks last."""

from __future__ import annotations

import numpy as np

from rock_susceptibility.template.planes import StructuralPlane
from rock_susceptibility.template.vgsi import VgsiParams, analyse_view, edge_information
from rock_susceptibility.template.views import ViewRender

H, W = 240, 320
K = np.array([[300.0, 0.0, 159.5], [0.0, 300.0, 119.5], [0.0, 0.0, 1.0]])


def _normal(tilt_deg: float, axis: int) -> np.ndarray:
    """A plane facing the camera (-z), tilted about the x (axis 0) or y (axis 1) camera axis."""
    t = np.radians(tilt_deg)
    return np.array([0.0, np.sin(t), -np.cos(t)]) if axis == 0 else np.array([np.sin(t), 0.0, -np.cos(t)])


def _synthetic_view(label: np.ndarray, normals: list[np.ndarray], seed: int) -> tuple:
    """A rendered view whose face i is plane i: grey level by plane, 8 m away, a crease between neighbours."""
    rng = np.random.default_rng(seed)
    n = len(normals)
    grey = np.where(np.arange(n) % 2 == 0, 70.0, 180.0) + 10.0 * (np.arange(n) % 3)
    img = grey[label] + rng.normal(0.0, 3.0, label.shape)
    rgb = np.repeat(np.clip(img, 0, 255).astype(np.uint8)[..., None], 3, axis=2)
    depth = np.full(label.shape, 8.0, np.float32)
    view = ViewRender(rgb, depth, label.astype(np.int32), "synthetic")
    planes = {
        i: StructuralPlane(i, f"J{1 + i % 2}", np.array([0.0, 0.0, 8.0]), normals[i], points=5000) for i in range(n)
    }
    return view, np.arange(n, dtype=np.int64), np.asarray(normals, np.float64), planes


def _stripes() -> tuple:
    """Six horizontal bands: every plane outline is a horizontal line (sideways motion is invisible)."""
    label = np.repeat(np.arange(6), H // 6)[:, None].repeat(W, axis=1)
    return label, [_normal(15.0 if i % 2 else -15.0, 0) for i in range(6)]


def _tiles() -> tuple:
    """A 3 x 2 checker of tiles: horizontal and vertical outlines."""
    yy, xx = np.mgrid[0:H, 0:W]
    label = (yy // (H // 2)) * 3 + np.minimum(xx // (W // 3 + 1), 2)
    par = [(i // 3 + i % 3) % 2 for i in range(6)]
    return label, [_normal(15.0 if p else -15.0, 1) for p in par]


def test_edge_information_is_singular_for_parallel_edges_and_full_rank_otherwise():
    rng = np.random.default_rng(0)
    uv = rng.uniform([0, 0], [W, H], (400, 2))
    z = rng.uniform(7.0, 9.0, 400)
    horiz = np.tile([0.0, 1.0], (400, 1))  # every edge horizontal: its normal points up-down
    Hp = edge_information(uv, horiz, z, K)
    assert np.linalg.eigvalsh(Hp)[0] < 1e-9
    ang = rng.uniform(0, np.pi, 400)
    Hm = edge_information(uv, np.stack([np.cos(ang), np.sin(ang)], 1), z, K)
    ev = np.linalg.eigvalsh(Hm)
    assert ev[0] > 1e-5
    np.testing.assert_allclose(Hm, Hm.T)
    # a rotation of the edge directions by 90 deg in the image makes the horizontal motion observable
    Hv = edge_information(uv, np.tile([1.0, 0.0], (400, 1)), z, K)
    assert Hv[0, 0] > 0.9 and Hp[0, 0] < 1e-12


def test_improved_score_ranks_a_well_conditioned_view_above_parallel_edges():
    params = VgsiParams(render_scale=1.0)
    T = np.eye(4)
    scores = {}
    for name, (label, normals) in {"stripes": _stripes(), "tiles": _tiles()}.items():
        view, face_plane, face_normals, planes = _synthetic_view(label, normals, seed=3)
        vs, _ = analyse_view(view, face_plane, face_normals, planes, K, T, params)
        assert vs.n_prominent >= 4, name
        scores[name] = vs
    stripes, tiles = scores["stripes"], scores["tiles"]
    # the paper's criteria alone prefer the stripes (more supported sharp outline) ...
    assert stripes.features["paper_score"] > tiles.features["paper_score"]
    assert stripes.features["dir_spread"] < 0.05 < 0.5 < tiles.features["dir_spread"]
    assert stripes.features["obs_lambda_min_img"] < 1e-6 < tiles.features["obs_lambda_min_img"]
    # ... the observability term ranks the tiles first
    assert tiles.score > stripes.score
