"""rock_geometry.raycast (Embree through embreex) against Open3D's RaycastingScene, which the graph used before.

Seeded random rays on the committed site mesh (bags/site/site.obj) and on synthetic meshes (a torus, a random
triangle soup): the same hits, distances, triangles and normals; the VIO's SiteGeometry and the tracker's
OcclusionTester give what their Open3D versions gave; bad meshes and files raise ConfigErrors naming them.
Open3D stays installed for the offline tools, so the test may import it (the nodes do not: test_node_imports).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import trimesh
from numpy.typing import NDArray

from rock_geometry.errors import ConfigError
from rock_geometry.raycast import RayCaster, RayHits, read_triangles
from rock_tracking.tracker.projection import OcclusionTester
from rock_tracking.vio.geometry import SiteGeometry

ROOT = Path(__file__).resolve().parent.parent
SITE_MESH = ROOT / "bags" / "site" / "site.obj"
F64 = NDArray[np.float64]


def _open3d_cast(V: F64, F: NDArray[np.int64], o: F64, d: F64) -> dict[str, np.ndarray]:
    """The reference: Open3D's RaycastingScene, single-threaded, as the graph called it before."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(V.astype(np.float32)), o3d.core.Tensor(F.astype(np.uint32)))
    rays = np.concatenate([np.broadcast_to(o, d.shape), d], axis=1).astype(np.float32)
    ans = scene.cast_rays(o3d.core.Tensor(rays), nthreads=1)
    return {k: ans[k].numpy() for k in ("t_hit", "primitive_ids", "primitive_normals")}


def _random_rays(rng: np.random.Generator, V: F64, n: int) -> tuple[F64, F64]:
    """Rays from a box 40 % larger than the mesh's towards random points of its box, plus random directions."""
    lo, hi = V.min(axis=0), V.max(axis=0)
    span = hi - lo
    o = lo - 0.2 * span + rng.random((n, 3)) * 1.4 * span
    d = lo + rng.random((n, 3)) * span - o
    d[n // 2 :] = rng.normal(size=(n - n // 2, 3))  # half of them in any direction (many miss)
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


def _assert_same_hits(ours: RayHits, ref: dict[str, np.ndarray], scale: float) -> None:
    hit_ref = np.isfinite(ref["t_hit"])
    n = len(hit_ref)
    # the two are the same Embree kernel on the same float32 data: a ray may only flip on a triangle's edge
    assert np.count_nonzero(ours.hit != hit_ref) <= max(1, n // 1000)
    both = ours.hit & hit_ref
    assert both.sum() > n // 5
    np.testing.assert_allclose(ours.t[both], ref["t_hit"][both], rtol=1e-5, atol=1e-6 * scale)
    same_prim = ours.prim[both] == ref["primitive_ids"][both].astype(np.int64)
    assert same_prim.mean() > 0.999
    cosang = np.einsum("ij,ij->i", ours.normal[both][same_prim], ref["primitive_normals"][both][same_prim])
    assert np.all(cosang > 1.0 - 1e-6)  # the same unit normal, the same orientation
    assert np.all(ours.prim[~ours.hit] == -1) and np.all(np.isinf(ours.t[~ours.hit]))
    assert np.all(ours.normal[~ours.hit] == 0.0)


def _torus() -> tuple[F64, NDArray[np.int64]]:
    m = o3d.geometry.TriangleMesh.create_torus(torus_radius=2.0, tube_radius=0.6, radial_resolution=40)
    return np.asarray(m.vertices), np.asarray(m.triangles, dtype=np.int64)


def _soup(rng: np.random.Generator, n: int = 400) -> tuple[F64, NDArray[np.int64]]:
    """Random, mutually intersecting triangles of 0.2–2 m in a 10 m box."""
    c = rng.random((n, 1, 3)) * 10.0
    V = (c + rng.normal(scale=0.6, size=(n, 3, 3))).reshape(-1, 3)
    return V, np.arange(3 * n, dtype=np.int64).reshape(n, 3)


def test_site_mesh_reads_like_open3d_and_casts_the_same_hits() -> None:
    V, F = read_triangles(SITE_MESH)
    ref_mesh = o3d.io.read_triangle_mesh(str(SITE_MESH))
    V_ref, F_ref = np.asarray(ref_mesh.vertices), np.asarray(ref_mesh.triangles)
    assert F.shape == F_ref.shape  # the same triangles in the same order (Open3D splits shared vertices)
    np.testing.assert_allclose(V[F], V_ref[F_ref], atol=1e-6)
    rng = np.random.default_rng(28)
    o, d = _random_rays(rng, V, 3000)
    caster = RayCaster.from_file(SITE_MESH)
    assert caster.n_faces == len(F) and caster.source == str(SITE_MESH)
    _assert_same_hits(caster.cast(o, d), _open3d_cast(V, F, o, d), float(np.ptp(V, axis=0).max()))


@pytest.mark.parametrize("mesh", ["torus", "soup"])
def test_synthetic_meshes_cast_the_same_hits_as_open3d(mesh: str) -> None:
    rng = np.random.default_rng(7)
    V, F = _torus() if mesh == "torus" else _soup(rng)
    o, d = _random_rays(rng, V, 3000)
    ours = RayCaster(V, F).cast(o, d)
    _assert_same_hits(ours, _open3d_cast(V, F, o, d), float(np.ptp(V, axis=0).max()))


def test_distance_in_direction_units_limits_shared_origin_and_bad_rays() -> None:
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    c = RayCaster(V, [[0, 1, 2]])
    o = np.array([0.2, 0.2, 1.0])
    d = np.array([[0.0, 0, -1], [0, 0, -2], [0, 0, 1], [np.nan, 0, -1], [0, 0, 0], [0, 0, -1]])
    h = c.cast(o, d)
    np.testing.assert_allclose(h.t[:2], [1.0, 0.5], rtol=1e-6)
    assert list(h.prim) == [0, 0, -1, -1, -1, 0] and np.all(np.isinf(h.t[2:5]))
    np.testing.assert_allclose(h.normal[0], [0.0, 0.0, 1.0])
    assert not c.cast(o, d, t_max=0.9).hit[0] and c.cast(o, d, t_max=1.1).hit[0]
    assert c.cast(o, np.zeros((0, 3))).t.shape == (0,)
    with pytest.raises(ValueError, match="origins of shape"):
        c.cast(np.zeros((2, 3)), d)


def test_casts_are_deterministic_and_large_coordinates_keep_their_precision() -> None:
    rng = np.random.default_rng(3)
    V, F = _torus()
    o, d = _random_rays(rng, V, 2000)
    a, b = RayCaster(V, F).cast(o, d), RayCaster(V, F).cast(o, d)
    assert np.array_equal(a.t, b.t) and np.array_equal(a.prim, b.prim) and np.array_equal(a.normal, b.normal)
    # the same torus at UTM-like coordinates (float32 resolves 6e5 m to ~6 cm): the hits stay within 1 mm
    shift = np.array([6.0e5, 5.2e6, 300.0])
    far = RayCaster(V + shift, F).cast(o + shift, d)
    assert np.count_nonzero(far.hit != a.hit) <= 2
    both = far.hit & a.hit
    np.testing.assert_allclose(far.t[both], a.t[both], atol=1e-3)


def test_bad_meshes_raise_config_errors_naming_the_source() -> None:
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    cases = [
        (np.zeros((0, 3)), [[0, 1, 2]], "vertices of shape"),
        (V, np.zeros((0, 3), int), "faces of shape"),
        (V[:, :2], [[0, 1, 2]], "vertices of shape"),
        (V, [[0, 1]], "faces of shape"),
        (np.vstack([V, [np.nan, 0, 0]]), [[0, 1, 2]], "not finite"),
        (V, [[0, 1, 3]], "face index 3 outside"),
        (V, [[0, -1, 2]], "face index -1 outside"),
        (V, [[0.0, 1.5, 2.0]], "not vertex indices"),
    ]
    for verts, faces, message in cases:
        with pytest.raises(ConfigError, match=message) as exc:
            RayCaster(verts, faces, source="cliff.obj")
        assert "cliff.obj" in str(exc.value)
    assert RayCaster(V, np.array([[0.0, 1.0, 2.0]])).n_faces == 1  # integral floats are indices


def test_read_triangles_obj_polygons_relative_indices_other_formats_and_errors(tmp_path: Path) -> None:
    obj = tmp_path / "quad.obj"
    obj.write_text("# a quad and a triangle\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0 0.5 0.5 0.5\nvt 0 0\n")
    obj.write_text(obj.read_text() + "f 1/1 2/1 3/1 4/1\nf -4//1 -3//1 -1//1\n")
    V, F = read_triangles(obj)
    assert V.shape == (4, 3) and F.tolist() == [[0, 1, 2], [0, 2, 3], [0, 1, 3]]
    ply = tmp_path / "quad.ply"
    trimesh.Trimesh(V, F, process=False).export(ply)
    V2, F2 = read_triangles(ply)
    np.testing.assert_allclose(V2[F2], V[F])
    with pytest.raises(ConfigError, match="no such file"):
        read_triangles(tmp_path / "missing.obj")
    for name, text, message in [
        ("empty.obj", "# nothing\n", "no triangles read"),
        ("line.obj", "v 0 0 0\nv 1 0 0\nf 1 2\n", "at least 3"),
        ("word.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 x\n", "non-integer index"),
        ("short.obj", "v 0 0\n", "fewer than 3 coordinates"),
        ("nan.obj", "v 0 0 zero\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "not a number"),
        ("garbage.ply", "ply\nformat nonsense\n", "trimesh cannot read it|no triangle mesh"),
    ]:
        p = tmp_path / name
        p.write_text(text)
        with pytest.raises(ConfigError, match=message) as exc:
            read_triangles(p)
        assert name in str(exc.value)
    with pytest.raises(ConfigError, match="face index"):
        RayCaster.from_file(_write(tmp_path / "far.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n"))


def _write(p: Path, text: str) -> Path:
    p.write_text(text)
    return p


def test_site_geometry_and_occlusion_behave_as_with_open3d() -> None:
    """SiteGeometry.cast (depth, |cos incidence|) and OcclusionTester.occluded on the site mesh, against the
    same computation on Open3D's hits."""
    V, F = read_triangles(SITE_MESH)
    rng = np.random.default_rng(11)
    lo, hi = V.min(axis=0), V.max(axis=0)
    geo = SiteGeometry.from_file(SITE_MESH, ground_z=None, max_range_m=1e6)
    occ = OcclusionTester(V, F)
    for _ in range(5):
        c = lo + rng.random(3) * (hi - lo) * np.array([1.0, 1.0, 0.5]) - np.array([0.0, 0.6, 0.0]) * (hi - lo)
        targets = lo + rng.random((600, 3)) * (hi - lo)
        d = targets - c
        dist = np.linalg.norm(d, axis=1)
        d /= dist[:, None]
        ref = _open3d_cast(V, F, c, d)
        t, cos = geo.cast(c, d)
        hit = np.isfinite(ref["t_hit"])
        assert np.count_nonzero(np.isfinite(t) != hit) <= 1
        both = np.isfinite(t) & hit
        np.testing.assert_allclose(t[both], ref["t_hit"][both], rtol=1e-5)
        cos_ref = np.abs(np.einsum("ij,ij->i", ref["primitive_normals"], d))
        np.testing.assert_allclose(cos[both], cos_ref[both], atol=1e-5)
        tol = np.maximum(occ.abs_tol_m, occ.rel_tol * dist)
        expected = ref["t_hit"] < dist - tol
        got = occ.occluded(targets, c)
        assert np.count_nonzero(got != expected) <= 1 and expected.any() and (~expected).any()
