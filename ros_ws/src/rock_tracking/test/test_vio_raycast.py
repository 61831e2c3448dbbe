"""Ray casting features onto the site model (mesh + ground) and the absolute landmarks it gives:
depths against analytic planes, silhouette / sky / grazing rejection, averaging of edge casts,
VIO casts never overwriting, PnP outliers forgotten, and PnP on cast landmarks recovering the pose."""

from __future__ import annotations

import numpy as np
import pytest

from rock_geometry.errors import ConfigError
from rock_geometry.pose import so3_exp
from rock_tracking.vio.geometry import SiteGeometry
from rock_tracking.vio.landmarks import LandmarkMap
from rock_tracking.vio.pnp import solve_pnp

K = np.array([[400.0, 0, 320], [0, 400.0, 240], [0, 0, 1]])
# camera_optical looking along +y (north) from 2 m above the ground: x east, y down, z forward
R_LOOK_NORTH = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])


def _wall(y: float, x0: float = -10.0, x1: float = 10.0, z0: float = 0.0, z1: float = 12.0) -> tuple:
    """A vertical wall y = const (two triangles), x in [x0, x1], z in [z0, z1]."""
    V = np.array([[x0, y, z0], [x1, y, z0], [x1, y, z1], [x0, y, z1]], float)
    F = np.array([[0, 1, 2], [0, 2, 3]])
    return V, F


def _pose(yaw: float = 0.0, tilt: float = 0.0, c: tuple = (0.0, 0.0, 2.0)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = so3_exp([0.0, 0.0, yaw]) @ R_LOOK_NORTH @ so3_exp([tilt, 0.0, 0.0])
    T[:3, 3] = c
    return T


def test_cast_hits_wall_and_ground_at_analytic_depths() -> None:
    V, F = _wall(10.0)
    geo = SiteGeometry(V, F, ground_z=0.0)
    T = _pose()
    rng = np.random.default_rng(1)
    xy = rng.uniform(-0.4, 0.4, (200, 2))
    X, depth, cos = geo.points(T, xy)
    d = np.column_stack([xy, np.ones(len(xy))]) @ T[:3, :3].T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t_wall = (10.0 - 0.0) / d[:, 1]
    t_ground = np.where(d[:, 2] < 0, -2.0 / np.minimum(d[:, 2], -1e-9), np.inf)
    t_true = np.minimum(t_wall, t_ground)
    ok = np.isfinite(depth)
    assert ok.sum() > 150  # most rays are well inside a surface
    np.testing.assert_allclose(depth[ok], t_true[ok], rtol=1e-4)
    np.testing.assert_allclose(X[ok], T[:3, 3] + t_true[ok, None] * d[ok], atol=2e-3)
    # rejected ones are near the wall / ground crease (depth discontinuity) or grazing
    bad = ~ok
    assert np.all(np.abs(t_wall[bad] - t_ground[bad]) / t_true[bad] < 0.2)
    assert np.all(cos[ok] >= geo.min_incidence_cos)


def test_sky_silhouette_and_grazing_are_rejected() -> None:
    V, F = _wall(10.0, x0=-1.0, x1=1.0, z0=1.0, z1=3.0)  # a small panel in front of nothing
    geo = SiteGeometry(V, F, ground_z=None)
    T = _pose()
    centre = np.array([[0.0, 0.0]])
    sky = np.array([[0.0, -0.5]])  # above the panel: no hit
    edge = np.array([[1.0 / 10.0, 0.0]])  # exactly on the panel's right edge: probes miss
    X, depth, _ = geo.points(T, np.vstack([centre, sky, edge]))
    assert np.isfinite(depth[0]) and depth[0] == pytest.approx(10.0, rel=1e-5)
    assert np.isnan(depth[1]) and np.isnan(depth[2]) and np.all(np.isnan(X[1:]))
    # a ground ray at ~5 deg below the horizon meets the ground at a grazing angle
    g = SiteGeometry(*_wall(10.0, x0=20.0, x1=21.0), ground_z=0.0, min_incidence_cos=0.15)
    _, d2, cos2 = g.points(T, np.array([[0.0, np.tan(np.deg2rad(5.0))]]))
    assert np.isnan(d2[0]) and cos2[0] < 0.15


def test_geometry_errors_name_the_problem(tmp_path) -> None:
    with pytest.raises(ConfigError, match="no such file"):
        SiteGeometry.from_file(tmp_path / "missing.obj")
    with pytest.raises(ConfigError, match="face index"):
        SiteGeometry(np.zeros((3, 3)), np.array([[0, 1, 5]]))
    mesh = tmp_path / "wall.obj"
    V, F = _wall(10.0)
    mesh.write_text(
        "".join(f"v {a} {b} {c}\n" for a, b, c in V) + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F)
    )
    geo = SiteGeometry.from_file(mesh, ground_z=-0.5)
    assert geo.n_faces == 2 and geo.ground_z == pytest.approx(-0.5)
    assert SiteGeometry.from_file(mesh, ground_z=None).ground_z is None


def test_absolute_landmarks_average_edge_casts_and_vio_casts_do_not_overwrite() -> None:
    m = LandmarkMap()
    ids = np.arange(4)
    X0 = np.array([[0.0, 10, 1], [1, 10, 2], [2, 10, 3], [3, 10, 4]])
    assert m.set_absolute(ids, X0, np.full(4, 0.05), from_edge=True) == 4
    m.set_absolute(ids, X0 + [0.02, 0, 0], np.full(4, 0.04), from_edge=True)  # second edge cast: averaged
    has, X, sig = m.lookup(ids)
    assert has.all()
    np.testing.assert_allclose(X, X0 + [0.01, 0, 0], atol=1e-12)
    np.testing.assert_allclose(sig, 0.04)
    # a VIO cast (drifting pose) never moves an existing point; a NaN cast is ignored
    assert m.set_absolute(ids, X0 + 1.0, np.full(4, 0.01), from_edge=False) == 0
    assert m.set_absolute(np.array([9]), np.full((1, 3), np.nan), np.ones(1), from_edge=False) == 0
    np.testing.assert_allclose(m.lookup(ids)[1], X0 + [0.01, 0, 0], atol=1e-12)
    assert m.absolute_mask(np.array([0, 9])).tolist() == [True, False]
    # triangulation never overrides a cast point, even with a lot of parallax
    T1, T2 = _pose(c=(-2.0, 0.0, 2.0)), _pose(c=(2.0, 0.0, 2.0))
    for T in (T1, T2):
        Pc = (X0 - T[:3, 3]) @ T[:3, :3]
        m.observe(ids, Pc[:, :2] / Pc[:, 2:3] + 0.01, T, 0.01, from_edge=True)
    np.testing.assert_allclose(m.lookup(ids)[1], X0 + [0.01, 0, 0], atol=1e-12)
    # three PnP rejections in a row forget a landmark; an inlier resets the count
    out = np.array([True, False, False, False])
    for _ in range(2):
        assert m.strike(ids, out) == 0
    m.strike(ids, np.zeros(4, bool))
    for _ in range(2):
        m.strike(ids, out)
    assert m.strike(ids, out) == 1
    assert m.lookup(ids)[0].tolist() == [False, True, True, True]
    # after a re-lock the VIO-cast points are dropped, the edge-cast ones kept
    m.set_absolute(np.array([7]), np.array([[5.0, 10, 2]]), np.ones(1) * 0.05, from_edge=False)
    assert m.drop_non_metric() == 1 and m.lookup(np.array([7, 1]))[0].tolist() == [False, True]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pnp_on_cast_landmarks_recovers_a_turned_away_pose(seed: int) -> None:
    """Cast at one pose, observe the same points from a pose turned 30 deg away and moved: PnP finds it."""
    rng = np.random.default_rng(seed)
    V, F = _wall(10.0, x0=-30.0, x1=30.0)
    geo = SiteGeometry(V, F, ground_z=0.0)
    T0 = _pose(tilt=-0.15)
    xy0 = rng.uniform(-0.6, 0.6, (150, 2))
    X, _, _ = geo.points(T0, xy0)
    ok = np.isfinite(X[:, 0])
    T1 = _pose(yaw=np.deg2rad(30.0 * (1 if seed % 2 else -1)), tilt=-0.2, c=(0.3, -0.2, 2.05))
    Pc = (X[ok] - T1[:3, 3]) @ T1[:3, :3]
    vis = Pc[:, 2] > 0.5
    xy1 = Pc[vis, :2] / Pc[vis, 2:3] + rng.normal(0.0, 0.7 / 400.0, (int(vis.sum()), 2))
    vis_xy = np.all(np.abs(xy1) < 0.8, axis=1)
    res = solve_pnp(X[ok][vis][vis_xy], xy1[vis_xy], K, None)
    assert res.ok and res.inliers.sum() > 30
    assert np.linalg.norm(res.T_slope_camera[:3, 3] - T1[:3, 3]) < 0.05
