"""Structural planes (DSE step iii): DBSCAN vs a textbook oracle, plane geometry, co-planar merge, spacing."""

from __future__ import annotations

import numpy as np
import pytest
from disc_synth import patch_cloud

from rock_susceptibility.discontinuities.kde import axial_angle_deg
from rock_susceptibility.discontinuities.planes import (
    Plane,
    absorb_border_points,
    cluster_set_planes,
    dbscan,
    edge_strips,
    exposure_points,
    kth_neighbour_eps,
    make_plane,
    narrow_set_planes,
    nearer_other_set,
    neighbourhood_radius,
    plane_geometry,
    plane_width_m,
    scanline_positions,
    set_frame,
    set_spread_deg,
    spacing_full,
    spacing_nonpersistent,
    spacing_scanline,
    split_chained,
    split_nonplanar,
)
from rock_susceptibility.orientation import dip_dipdir_to_normal


def _reference_dbscan(x: np.ndarray, eps: float, min_pts: int) -> np.ndarray:
    """Textbook DBSCAN (Ester et al. 1996) with brute-force neighbourhoods."""
    n = len(x)
    d = np.sqrt(((x[:, None, :] - x[None, :, :]) ** 2).sum(-1))
    nbrs = [np.flatnonzero(d[i] <= eps) for i in range(n)]
    core = np.array([len(nb) >= min_pts for nb in nbrs])
    labels = np.full(n, -1)
    c = 0
    for i in range(n):
        if labels[i] != -1 or not core[i]:
            continue
        labels[i] = c
        stack = [i]
        while stack:
            j = stack.pop()
            for q in nbrs[j]:
                if labels[q] == -1:
                    labels[q] = c
                    if core[q]:
                        stack.append(q)
        c += 1
    return labels


def _same_partition(a: np.ndarray, b: np.ndarray) -> bool:
    if not np.array_equal(a == -1, b == -1):
        return False
    pairs = set(zip(a[a >= 0].tolist(), b[b >= 0].tolist()))
    return len(pairs) == len(set(a[a >= 0].tolist())) == len(set(b[b >= 0].tolist()))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dbscan_matches_textbook_oracle(seed: int) -> None:
    rng = np.random.default_rng(seed)
    blobs = [rng.normal(c, 0.15, (80, 3)) for c in ([0, 0, 0], [2, 0, 0], [0, 2, 1])]
    line = np.c_[np.linspace(4, 6, 60), np.zeros(60), np.zeros(60)]
    noise = rng.uniform(-2, 8, (30, 3))
    x = np.concatenate(blobs + [line, noise])
    fast = dbscan(x, eps=0.2, min_pts=4, max_neighbours=64)
    ref = _reference_dbscan(x, 0.2, 4)
    assert _same_partition(fast, ref)
    counts = np.bincount(fast[fast >= 0])
    assert np.all(np.diff(counts) <= 0)  # numbered by decreasing size


def test_eps_auto_is_mean_plus_two_std() -> None:
    rng = np.random.default_rng(3)
    x = rng.uniform(0, 1, (500, 3))
    from scipy.spatial import cKDTree

    d, _ = cKDTree(x).query(x, k=5)
    assert kth_neighbour_eps(x, 4, 2.0) == pytest.approx(d[:, 4].mean() + 2 * d[:, 4].std())


def test_plane_geometry_of_a_rectangle() -> None:
    dip, dd = 60.0, 135.0
    n = dip_dipdir_to_normal(dip, dd)
    rot = set_frame(n)  # rows u (strike), v (up-dip), w
    g = np.stack(np.meshgrid(np.linspace(0, 4, 81), np.linspace(0, 2, 41), indexing="ij"), -1).reshape(-1, 2)
    xyz = g[:, :1] * rot[0] + g[:, 1:] * rot[1] + [5, 5, 5]
    c, nn, area, ext_dip, ext_strike, rms = plane_geometry(xyz, np.tile(n, (len(xyz), 1)))
    assert area == pytest.approx(8.0, rel=1e-6)
    assert ext_strike == pytest.approx(4.0, rel=1e-6) and ext_dip == pytest.approx(2.0, rel=1e-6)
    assert nn @ n == pytest.approx(1.0) and rms < 1e-9
    np.testing.assert_allclose(c, [5, 5, 5] + 2 * rot[0] + 1 * rot[1], atol=1e-9)


def test_coplanar_clusters_merge_parallel_ones_do_not() -> None:
    rng = np.random.default_rng(4)
    n = dip_dipdir_to_normal(70, 20)
    rot = set_frame(n)

    def patch(u0: float, w: float) -> np.ndarray:
        uv = rng.uniform(0, 1, (1500, 2)) * [1.5, 1.5] + [u0, 0]
        return uv[:, :1] * rot[0] + uv[:, 1:] * rot[1] + (w + rng.normal(0, 0.004, (1500, 1))) * rot[2]

    xyz = np.concatenate([patch(0, 0), patch(3, 0), patch(0, 0.3)])  # 1 & 2 co-planar, 3 parallel 30 cm off
    normals = np.tile(n, (len(xyz), 1))
    planes, eps = cluster_set_planes(xyz, normals, np.arange(len(xyz)), n, 0)
    assert len(planes) == 2 and eps > 0
    sizes = sorted(p.points for p in planes)
    assert 1485 <= sizes[0] <= 1500 and 2970 <= sizes[1] <= 3000  # a few isolated random points are noise
    # with an in-plane gap limit the separated co-planar patches stay apart
    planes_gap, _ = cluster_set_planes(xyz, normals, np.arange(len(xyz)), n, 0, merge_gap_m=0.5)
    assert len(planes_gap) == 3


def test_spacing_on_patch_cloud() -> None:
    pc = patch_cloud([(70, 40, 0.9)], planes_per_set=6, seed=5)
    n = dip_dipdir_to_normal(70, 40)
    planes, _ = cluster_set_planes(pc.xyz, np.tile(n, (len(pc.xyz), 1)), np.arange(len(pc.xyz)), n, 0)
    assert len(planes) == 6
    mean, median = spacing_full(planes)
    assert mean == pytest.approx(0.9, rel=0.02) and median == pytest.approx(0.9, rel=0.02)
    npm, _ = spacing_nonpersistent(planes)
    assert npm >= mean - 1e-9  # non-persistent gaps skip planes that do not overlap


def _tilted_patch(rng, rot, normal_w, u0, u1, v0, v1, w0, spacing=0.03, noise=0.004):
    """Points on a plane through (u0, v0, w0) (set frame ``rot``) whose normal in that frame is ``normal_w``."""
    nu = int((u1 - u0) / spacing)
    nv = int((v1 - v0) / spacing)
    uu, vv = np.meshgrid(u0 + spacing * (np.arange(nu) + 0.5), v0 + spacing * (np.arange(nv) + 0.5))
    uu = uu.ravel() + rng.uniform(-0.3, 0.3, uu.size) * spacing
    vv = vv.ravel() + rng.uniform(-0.3, 0.3, vv.size) * spacing
    a, b, c = normal_w
    ww = w0 - (a * (uu - u0) + b * (vv - v0)) / c + rng.normal(0, noise, uu.size)
    loc = np.c_[uu, vv, ww]
    return loc @ rot, np.tile(np.asarray(normal_w) @ rot, (len(loc), 1))


def _tilt(deg: float) -> np.ndarray:
    t = np.radians(deg)
    return np.array([np.sin(t), 0.0, np.cos(t)])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_split_separates_a_crease_dbscan_chains(seed: int) -> None:
    """Two faces of one set meeting at an 8° crease are one DBSCAN cluster; the split makes them two planes
    with their own orientations, and flat patches are not split."""
    rng = np.random.default_rng(seed)
    axis = dip_dipdir_to_normal(70, 20)
    rot = set_frame(axis)
    a_xyz, a_n = _tilted_patch(rng, rot, _tilt(-4.0), 0.0, 1.5, 0.0, 1.5, 0.0)
    # the second face starts where the first ends (continuous surface, crease along u = 1.5)
    b_xyz, b_n = _tilted_patch(rng, rot, _tilt(4.0), 1.5, 3.0, 0.0, 1.5, 1.5 * np.tan(np.radians(-4.0)) * -1)
    flats = [_tilted_patch(rng, rot, _tilt(0.0), 0.0, 1.0, 3.0 + 1.5 * k, 4.0 + 1.5 * k, 0.0) for k in range(3)]
    xyz = np.concatenate([a_xyz, b_xyz] + [f[0] for f in flats])
    nrm = np.concatenate([a_n, b_n] + [f[1] for f in flats])
    idx = np.arange(len(xyz))
    dse, _ = cluster_set_planes(xyz, nrm, idx, axis, 0, normal_scale=3.0, merge_gap_eps=6.0)
    assert len(dse) == 4  # the crease pair is one cluster
    split, _ = cluster_set_planes(
        xyz, nrm, idx, axis, 0, normal_scale=3.0, merge_gap_eps=6.0, split_rms_ratio=2.0, merge_rms_ratio=1.5
    )
    assert len(split) == 5
    big = [p for p in split if p.points > 2000]
    assert len(big) == 2
    truth = [_tilt(-4.0) @ rot, _tilt(4.0) @ rot]
    for p in big:
        assert min(axial_angle_deg(p.normal, t) for t in truth) < 1.0
        assert 0.85 * len(a_xyz) <= p.points <= 1.15 * len(a_xyz)
    # a flat patch stays whole
    f_loc = flats[0][0] @ rot.T
    lab = split_nonplanar(f_loc, flats[0][1] @ rot.T, max_rms=0.002, eps=0.06)
    assert set(np.unique(lab)) == {0}


@pytest.mark.parametrize("seed", [3, 4, 5])
def test_own_plane_merge_keeps_tilted_neighbours_apart(seed: int) -> None:
    """Two faces 6° apart and 10 cm apart in the plane pass the set-axis co-planar test (their spread along
    the axis is large); the own-plane test keeps them apart but still joins two pieces of one plane."""
    rng = np.random.default_rng(seed)
    axis = dip_dipdir_to_normal(60, 200)
    rot = set_frame(axis)
    a = _tilted_patch(rng, rot, _tilt(-3.0), 0.0, 1.5, 0.0, 1.5, 0.0)
    b = _tilted_patch(rng, rot, _tilt(3.0), 1.6, 3.1, 0.0, 1.5, 0.0)
    c = _tilted_patch(rng, rot, _tilt(0.0), 0.0, 1.5, 2.0, 3.5, 0.5)  # one plane in two pieces 10 cm apart
    d = _tilted_patch(rng, rot, _tilt(0.0), 1.6, 3.1, 2.0, 3.5, 0.5)
    xyz = np.concatenate([a[0], b[0], c[0], d[0]])
    nrm = np.concatenate([a[1], b[1], c[1], d[1]])
    idx = np.arange(len(xyz))
    dse, _ = cluster_set_planes(xyz, nrm, idx, axis, 0, normal_scale=3.0, merge_gap_eps=6.0)
    own, _ = cluster_set_planes(xyz, nrm, idx, axis, 0, normal_scale=3.0, merge_gap_eps=6.0, merge_rms_ratio=1.5)
    assert len(dse) == 2  # set-axis test: both pairs merge
    assert len(own) == 3  # own-plane test: the tilted pair stays apart, the pieces of one plane merge
    assert max(p.points for p in own) >= 0.98 * (len(c[0]) + len(d[0]))


@pytest.mark.parametrize("seed", [6, 7])
def test_absorb_border_points_completes_plane_only(seed: int) -> None:
    rng = np.random.default_rng(seed)
    axis = dip_dipdir_to_normal(50, 90)
    rot = set_frame(axis)
    xyz, nrm = _tilted_patch(rng, rot, _tilt(0.0), 0.0, 2.0, 0.0, 2.0, 0.0)
    loc = xyz @ rot.T
    border = (loc[:, 0] < 0.1) | (loc[:, 0] > 1.9)
    # an off-plane band 3 cm in front of the border (another surface) must not be taken
    off, off_n = _tilted_patch(rng, rot, _tilt(0.0), -0.1, 0.0, 0.0, 2.0, 0.03)
    all_xyz = np.concatenate([xyz, off])
    all_n = np.concatenate([nrm, off_n])
    inner = np.flatnonzero(~border)
    planes, eps = cluster_set_planes(all_xyz[inner], all_n[inner], inner, axis, 0)
    assert len(planes) == 1
    free = np.zeros(len(all_xyz), dtype=bool)
    free[np.flatnonzero(border)] = True
    free[len(xyz) :] = True
    n_in = planes[0].points
    got = absorb_border_points(all_xyz, all_n, planes, free, axis[None, :], eps, rms_k=2.5, iterations=6)
    assert got >= 0.95 * border.sum()
    assert planes[0].points == n_in + got
    assert not np.isin(np.arange(len(xyz), len(all_xyz)), planes[0].point_index).any()
    assert not free[planes[0].point_index].any()


@pytest.mark.parametrize("seed", [3, 4])
def test_exposure_counts_the_free_points_of_a_small_plane_only(seed: int) -> None:
    """A plane's cluster holds the middle of its exposure: the exposure grows it over the free points on its
    fitted plane, ring by ring (a thin tail too), not over points 4 cm in front of it, points on a big plane or
    a co-planar patch beyond the radius; no point changes plane; a big plane keeps its count.  A cluster that
    would grow to more than twice its size is a crumb: its count stays its own."""
    rng = np.random.default_rng(seed)
    axis = dip_dipdir_to_normal(60, 120)
    rot = set_frame(axis)
    sheet, nrm = _tilted_patch(rng, rot, _tilt(0.0), 0.0, 0.3, 0.0, 0.3, 0.0, noise=0.002)  # 100 points
    tail, _ = _tilted_patch(rng, rot, _tilt(0.0), 0.3, 0.9, 0.12, 0.16, 0.0, noise=0.002)  # 20 points, one row
    front, _ = _tilted_patch(rng, rot, _tilt(0.0), 0.0, 0.3, 0.0, 0.3, 0.04, noise=0.002)  # 4 cm in front
    far, _ = _tilted_patch(rng, rot, _tilt(0.0), 1.2, 1.5, 0.0, 0.3, 0.0, noise=0.002)  # co-planar, 0.3 m on
    big, big_n = _tilted_patch(rng, rot, _tilt(0.0), -0.57, 0.0, 0.0, 0.3, 0.0, noise=0.002)  # 3 cm beside it
    xyz = np.concatenate([sheet, tail, front, far, big])
    loc = sheet @ rot.T
    core = np.flatnonzero((np.abs(loc[:, 0] - 0.15) < 0.12) & (np.abs(loc[:, 1] - 0.15) < 0.12))
    assert len(sheet) + len(tail) <= 2 * len(core)
    o_big = len(xyz) - len(big)
    small = make_plane(sheet[core], nrm[core], core, rot, 0)
    large = make_plane(big, big_n, np.arange(o_big, len(xyz)), rot, 0)
    free = np.ones(len(xyz), dtype=bool)
    free[o_big:] = False
    before = small.point_index.copy()
    exposure_points([small, large], xyz, free, 0.06, 0.012, 100)
    assert small.points < 100 and small.exposure == small.support_points == len(sheet) + len(tail)
    assert np.array_equal(small.point_index, before)
    assert large.support_points == 0 and large.exposure == large.points == len(big)
    free[:] = True  # the big plane's points free too: the sheet reaches them across a 3 cm gap
    exposure_points([small], xyz, free, 0.06, 0.012, 100)
    assert small.exposure == small.points == len(core)


@pytest.mark.parametrize("seed", [5, 6])
def test_exposure_leaves_another_sets_crease_out_and_takes_the_planes_own_sparse_parts(seed: int) -> None:
    """With the local normals and the other sets' axes, the points of another set's plane where it meets this
    one (within the tolerance near the crease) are not the plane's exposure; with the set's labels, the plane's
    own sparse points on its fitted plane count though no ring reaches them, within the cluster's extent of it
    and not beyond, and not off the plane.  Without them the crease's points count (the old count)."""
    rng = np.random.default_rng(seed)
    axis = dip_dipdir_to_normal(60, 120)
    rot = set_frame(axis)
    sheet, nrm = _tilted_patch(rng, rot, _tilt(0.0), 0.0, 0.3, 0.0, 0.3, 0.0, noise=0.002)  # 100 points
    crease, crease_n = _tilted_patch(rng, rot, _tilt(25.0), 0.3, 0.6, 0.0, 0.3, 0.0, noise=0.002)  # J2 meets it
    near = _tilted_patch(rng, rot, _tilt(0.0), -0.18, -0.06, 0.0, 0.3, 0.0, spacing=0.06, noise=0.002)[0]
    beyond = _tilted_patch(rng, rot, _tilt(0.0), -0.9, -0.72, 0.0, 0.3, 0.0, spacing=0.06, noise=0.002)[0]
    ahead = _tilted_patch(rng, rot, _tilt(0.0), -0.18, -0.06, 0.0, 0.3, 0.05, spacing=0.06, noise=0.002)[0]
    parts = [sheet, crease, near, beyond, ahead]
    xyz = np.concatenate(parts)
    start = np.cumsum([0] + [len(q) for q in parts])
    normals = np.concatenate([nrm, crease_n, *[np.tile(nrm[0], (len(q), 1)) for q in parts[2:]]])
    own = np.ones(len(xyz), dtype=bool)
    own[start[1] : start[2]] = False  # the crease's points carry J2's label
    loc = sheet @ rot.T
    core = np.flatnonzero((np.abs(loc[:, 0] - 0.15) < 0.12) & (np.abs(loc[:, 1] - 0.15) < 0.12))
    free = np.ones(len(xyz), dtype=bool)
    other = (_tilt(25.0) @ rot)[None, :]

    def count(neighbour: bool = False, **kw: object) -> int:
        p = make_plane(sheet[core], nrm[core], core, rot, 0)
        # a co-planar cluster of the set just beyond ``near``: those points lie nearer it than this plane's cluster
        q_xyz, q_n = _tilted_patch(
            np.random.default_rng(seed), rot, _tilt(0.0), -0.27, -0.21, 0.0, 0.3, 0.0, noise=0.002
        )
        q = make_plane(q_xyz, q_n, np.arange(len(xyz), len(xyz) + len(q_xyz)), rot, 0)
        allx = np.concatenate([xyz, q_xyz]) if neighbour else xyz
        kw2 = {
            k: (
                np.concatenate([v, np.ones(len(q_xyz), bool) if k == "own" else q_n])
                if neighbour and k in ("own", "normals")
                else v
            )
            for k, v in kw.items()
        }
        fr = np.concatenate([free, np.zeros(len(q_xyz), bool)]) if neighbour else free
        exposure_points([p, q] if neighbour else [p], allx, fr, 0.06, 0.012, 1000, core_k=10.0, **kw2)  # type: ignore[arg-type]
        assert np.array_equal(p.point_index, core)
        assert max(p.extent_dip_m, p.extent_strike_m) < 0.5  # ``beyond`` lies 0.7 m or more from the core
        return p.exposure

    crease_d = np.abs((crease - sheet[core].mean(axis=0)) @ axis)
    in_tol = int((crease_d[: len(crease)] <= 0.012).sum())
    assert in_tol >= 5  # the crease's first column lies within the tolerance
    old = count()
    assert len(sheet) < old <= len(sheet) + in_tol
    assert count(normals=normals, other_axes=other) == len(sheet)
    assert count(normals=normals, other_axes=other, own=own) == len(sheet) + len(near)
    # with the neighbour's cluster, a point of ``near`` counts only when this plane's cluster is the nearer
    q_xyz = _tilted_patch(np.random.default_rng(seed), rot, _tilt(0.0), -0.27, -0.21, 0.0, 0.3, 0.0, noise=0.002)[0]
    nearer = np.linalg.norm(near[:, None] - sheet[core][None], axis=2).min(axis=1) < np.linalg.norm(
        near[:, None] - q_xyz[None], axis=2
    ).min(axis=1)
    assert 0 < nearer.sum() < len(near)
    assert count(True, normals=normals, other_axes=other, own=own) == len(sheet) + int(nearer.sum())


def _plane(normal, centroid, points: int = 500):
    """A bare :class:`Plane` of a set whose axis is z (only normal, centroid, points and d_m are read)."""
    n = np.asarray(normal, dtype=np.float64) / np.linalg.norm(normal)
    c = np.asarray(centroid, dtype=np.float64)
    return Plane(0, np.arange(points), c, n, 0.0, 0.0, 1.0, 1.0, 1.0, float(c[2]), 0.0, (0.0, 1.0, 0.0, 1.0))


def test_scanline_spacing_extends_each_plane_with_its_own_normal() -> None:
    """Three planes 1 m apart on the scanline, each tilted 6° off the set axis and exposed 4 m away from the line:
    their centroid offsets along the axis are 0.4 m off, their scanline positions are exact; two pieces of the
    middle plane, 3 m apart, count once."""
    axis = np.array([0.0, 0.0, 1.0])
    t = np.radians(6.0)
    planes = []
    for k, (sx, u) in enumerate([(1, 4.0), (-1, 4.0), (1, 4.0)]):
        n = np.array([sx * np.sin(t), 0.0, np.cos(t)])
        c = np.array([u, 0.0, k - (n[0] * u) / n[2]])  # on the plane n . (x - (0, 0, k)) = 0
        planes.append(_plane(n, c))
    n1 = planes[1].normal
    c_piece = np.array([1.0, 0.0, 1.0 - n1[0] * 1.0 / n1[2]])
    planes.append(_plane(n1, c_piece, 200))
    pos = scanline_positions(planes, axis, 0.05, 2.0, origin=np.zeros(3))
    assert pos == pytest.approx([0.0, 1.0, 2.0], abs=1e-9)
    mean, median, n_distinct = spacing_scanline(planes, axis)
    assert mean == pytest.approx(1.0, abs=1e-9) and median == pytest.approx(1.0, abs=1e-9) and n_distinct == 3
    full_mean, _ = spacing_full(planes, 0.05)
    assert abs(full_mean - 1.0) > 0.1  # the centroid offsets (DSE's full spacing) are off on tilted planes


def test_scanline_spacing_leaves_out_planes_far_off_the_axis() -> None:
    axis = np.array([0.0, 0.0, 1.0])
    planes = [_plane(axis, [0.0, 0.0, float(k)]) for k in range(4)]
    steep = _plane([np.sin(np.radians(40)), 0.0, np.cos(np.radians(40))], [2.0, 0.0, 0.5])
    mean, _, n_distinct = spacing_scanline([*planes, steep], axis, window_deg=20.0)
    assert n_distinct == 4 and mean == pytest.approx(1.0)
    assert np.isnan(spacing_scanline([planes[0]], axis)[0])


def test_scanline_spacing_leaves_out_pieces_tilted_far_past_the_set_spread() -> None:
    """Four planes 1 m apart, tilted 2-4° off the axis (spread ~3°), and a small piece 15° off between the last
    two: within the fixed 20° window it counts as a fifth plane; with ``window_k`` 3 (15° > 3 x 3° and > the 10°
    floor) it is left out, and the spacing is the four planes' 1 m.  A set whose planes all scatter widely keeps
    them all, and so does a tight set with one real plane a few degrees off (the floor)."""
    axis = np.array([0.0, 0.0, 1.0])

    def tilted(deg: float, z: float, points: int) -> Plane:
        n = np.array([np.sin(np.radians(deg)), 0.0, np.cos(np.radians(deg))])
        return _plane(n, [0.0, 0.0, z], points)

    planes = [tilted(d, float(k), 5000) for k, d in enumerate([2.0, -3.0, 4.0, -3.5])]
    piece = tilted(15.0, 2.5, 300)
    mean, _, n_distinct = spacing_scanline([*planes, piece], axis)
    assert n_distinct == 5 and mean == pytest.approx(0.75)
    mean, _, n_distinct = spacing_scanline([*planes, piece], axis, window_k=3.0, window_min_deg=10.0)
    assert n_distinct == 4 and mean == pytest.approx(1.0)
    wide = [tilted(d, float(k), 5000) for k, d in enumerate([12.0, -14.0, 15.0, -13.0])]
    assert spacing_scanline(wide, axis, window_k=3.0)[2] == 4
    tight = [tilted(d, float(k), 5000) for k, d in enumerate([0.5, -0.5, 0.4])] + [tilted(6.0, 3.0, 500)]  # spread 1.2°
    assert spacing_scanline(tight, axis, window_k=3.0)[2] == 4
    assert spacing_scanline(tight, axis, window_k=3.0, window_min_deg=0.0)[2] == 3


def test_scanline_window_takes_the_set_scatter_of_its_other_planes_each_one_sample() -> None:
    """One big plane near the axis makes the point-weighted spread small (~1°), though the set's joints scatter
    4-6°: a real joint 12° off stays on the line, by the rms of the *other* planes within the first window, each
    one sample (4.6° x 3); a piece 16° off stays out (the 12° joint, past the first window, does not widen it)."""
    axis = np.array([0.0, 0.0, 1.0])

    def tilted(deg: float, z: float, points: int) -> Plane:
        n = np.array([np.sin(np.radians(deg)), 0.0, np.cos(np.radians(deg))])
        return _plane(n, [0.0, 0.0, z], points)

    planes = [tilted(0.5, 0.0, 40_000)] + [tilted(d, float(k + 1), 300) for k, d in enumerate([4.0, -5.0, 5.5, -6.0])]
    assert set_spread_deg(planes, axis) < 1.5
    joint = tilted(12.0, 5.0, 300)
    piece = tilted(-16.0, 2.5, 300)
    mean, _, n = spacing_scanline([*planes, joint, piece], axis, window_k=3.0, window_min_deg=10.0)
    assert n == 6 and mean == pytest.approx(1.0)


def test_planes_nearer_another_set_are_flagged() -> None:
    """A set along z with a neighbour 25° away: a cluster tilted 20° towards the neighbour (5° from it) is the
    neighbour's plane; one tilted 20° the other way, or 10° towards it, stays the set's; no other set: none."""
    axis = np.array([0.0, 0.0, 1.0])
    other = np.array([[np.sin(np.radians(25.0)), 0.0, np.cos(np.radians(25.0))]])

    def tilted(deg: float):
        return _plane([np.sin(np.radians(deg)), 0.0, np.cos(np.radians(deg))], [0.0, 0.0, 0.0])

    planes = [tilted(0.0), tilted(20.0), tilted(-20.0), tilted(10.0)]
    assert nearer_other_set(planes, axis, other).tolist() == [False, True, False, False]
    assert nearer_other_set(planes, axis, -other).tolist() == [False, True, False, False]  # axial
    assert not nearer_other_set(planes, axis, np.zeros((0, 3))).any()


def test_edge_strips_are_left_out_of_the_scanline_spacing() -> None:
    """Three 2 x 2 m planes of a set 1 m apart (normal z) and, between the first two, a 6 cm wide, 2 m long strip
    tilted 20° (a rounded crease whose points look like the set): the strip is an edge strip (narrower than the
    normal neighbourhood's diameter, far off the axis), it is left out and the spacing is 1 m.  Planes are
    kept however narrow when they lie along the axis, and however tilted when they are wide."""
    rng = np.random.default_rng(3)
    axis = np.array([0.0, 0.0, 1.0])
    blocks, planes = [], []
    start = 0

    def add(pts: np.ndarray, normal: np.ndarray) -> None:
        nonlocal start
        blocks.append(pts)
        n = normal / np.linalg.norm(normal)
        planes.append(
            Plane(0, np.arange(start, start + len(pts)), pts.mean(axis=0), n, 0, 0, 1, 1, 1, 0, 0, (0, 1, 0, 1))
        )
        start += len(pts)

    grid = np.stack(np.meshgrid(np.arange(0, 2, 0.02), np.arange(0, 2, 0.02)), -1).reshape(-1, 2)
    for k in range(3):
        add(np.c_[grid, np.full(len(grid), float(k))] + rng.normal(0, 0.003, (len(grid), 3)), axis)
    t = np.radians(20.0)
    u = np.arange(0.0, 0.06, 0.02)
    v = np.arange(0.0, 2.0, 0.02)
    uu, vv = (a.ravel() for a in np.meshgrid(u, v))
    strip = np.c_[2.5 + uu * np.cos(t), vv, 0.4 + uu * np.sin(t)]
    add(strip, np.array([-np.sin(t), 0.0, np.cos(t)]))
    xyz = np.concatenate(blocks)
    r = neighbourhood_radius(xyz, 30)
    assert 0.05 < r < 0.08  # 30 neighbours on a 2 cm grid: radius ~ sqrt(30 / pi) x 2 cm
    assert plane_width_m(strip) == pytest.approx(0.06, rel=0.35) and plane_width_m(xyz[: len(grid)]) > 1.5
    mask = edge_strips(planes, xyz, axis, 2.0 * r, 10.0)
    assert mask.tolist() == [False, False, False, True]
    assert spacing_scanline(planes, axis)[0] < 0.8  # the strip takes a position of its own
    kept = [p for p, m in zip(planes, mask) if not m]
    assert spacing_scanline(kept, axis)[0] == pytest.approx(1.0, abs=0.01)
    assert not edge_strips(planes, xyz, axis, 2.0 * r, 25.0).any()  # within the window: a narrow plane of the set
    assert not edge_strips(planes, xyz, axis, 0.05, 10.0).any()  # wider than the width bound: a plane


def test_narrow_exposures_of_a_set_plane_go_back_on_the_scanline() -> None:
    """Planes of a set (axis z) at z = 0, 1, 3 and two 6 cm wide, 2 m long strips whose fitted normals are 20° off
    (both edge strips).  One runs along y, inside the set's plane: a narrow exposure of the missing plane at z = 2;
    it goes back with the normal perpendicular to its long axis nearest the axis (z), and the spacing is 1 m.  The
    other's long axis climbs 20° out of the set's plane (a crease along another set's planes): it stays out."""
    rng = np.random.default_rng(7)
    axis = np.array([0.0, 0.0, 1.0])
    t = np.radians(20.0)
    uu, vv = (a.ravel() for a in np.meshgrid(np.arange(0.0, 0.06, 0.01), np.arange(0.0, 2.0, 0.01)))
    in_plane = np.c_[1.0 + uu * np.cos(t), vv, 2.0 + uu * np.sin(t)]  # long axis y, across-tilt 20°
    long = np.array([0.0, np.cos(t), np.sin(t)])
    across = np.array([np.cos(t), 0.0, np.sin(t)])
    climbing = np.array([4.0, 0.0, 0.5]) + uu[:, None] * across + vv[:, None] * long
    xyz = np.concatenate([in_plane, climbing]) + rng.normal(0.0, 0.002, (len(uu) * 2, 3))
    n_fit = np.array([-np.sin(t), 0.0, np.cos(t)])
    strips = [
        Plane(0, np.arange(k * len(uu), (k + 1) * len(uu)), xyz[k * len(uu) : (k + 1) * len(uu)].mean(axis=0), n_fit,
              0, 0, 1, 1, 1, 0, 0, (0, 1, 0, 1))
        for k in range(2)
    ]  # fmt: skip
    planes = [_plane(axis, [0.5, 0.5, z], 5000) for z in (0.0, 1.0, 3.0)]
    spread = set_spread_deg(planes, axis)
    assert spread == pytest.approx(0.0, abs=1e-6)
    back = narrow_set_planes(strips, xyz, axis, 3.0)
    assert len(back) == 1 and back[0].point_index[0] == 0
    assert axial_angle_deg(back[0].normal, axis) < 1.0  # the set's normal, not the strip's 20° tilt
    assert spacing_scanline(planes, axis)[0] == pytest.approx(1.5)  # the plane at z = 2 is missing
    mean, _, n_distinct = spacing_scanline([*planes, *back], axis)
    assert n_distinct == 4 and mean == pytest.approx(1.0, abs=0.02)
    assert len(narrow_set_planes(strips, xyz, axis, 25.0)) == 2  # a wide bound takes the climbing strip too
    tilted = [
        _plane([np.sin(np.radians(d)), 0.0, np.cos(np.radians(d))], [0.0, 0.0, 0.0], n) for d, n in ((3, 100), (6, 300))
    ]
    assert set_spread_deg(tilted, axis) == pytest.approx(np.sqrt((9 * 100 + 36 * 300) / 400), rel=1e-6)


@pytest.mark.parametrize("seed", [0, 1])
def test_split_chained_cuts_two_planes_dbscan_joins_at_their_crease(seed: int) -> None:
    """Two planes of one set 10° apart meeting along a line are one DBSCAN cluster; the RANSAC cut separates
    them (each part > 85 % one plane: the points within the 2 cm threshold of both planes, a band 11 cm wide
    along the crease, go to the first plane found), and a single plane stays whole."""
    rng = np.random.default_rng(seed)
    u, v = rng.uniform(0, 3, 6000), rng.uniform(0, 2, 6000)
    tilt = np.where(u > 1.5, np.tan(np.radians(10.0)) * (u - 1.5), 0.0)
    local = np.c_[u, v, tilt + rng.normal(0, 0.005, len(u))]
    truth = (u > 1.5).astype(int)
    lab = dbscan(local * np.array([1.0, 1.0, 3.0]), 0.08, 4)
    assert lab.max() == 0  # one chained cluster
    out = split_chained(local, lab, 0.02, 0.08, normal_scale=3.0, seed=seed)
    parts = [k for k in range(int(out.max()) + 1) if (out == k).sum() >= 500]
    assert len(parts) == 2
    for k in parts:
        share = np.bincount(truth[out == k], minlength=2).max() / (out == k).sum()
        assert share > 0.85
    flat = np.c_[u, v, rng.normal(0, 0.005, len(u))]
    whole = split_chained(flat, dbscan(flat * np.array([1.0, 1.0, 3.0]), 0.08, 4), 0.02, 0.08, normal_scale=3.0)
    assert whole.max() == 0 and (whole == 0).mean() > 0.99


@pytest.mark.parametrize("seed", [0, 1])
def test_split_chained_cuts_a_small_plane_off_a_large_one(seed: int) -> None:
    """A 400-point plane branching 8° off the edge of an 8000-point one is one DBSCAN cluster whose RANSAC plane
    holds over 90 % of it: the share test keeps it whole, the part test (``part_min_points``) cuts the small plane
    out (its points off the large plane's threshold, one connected part), and a single plane stays whole."""
    rng = np.random.default_rng(seed)
    u, v = rng.uniform(0, 4, 8000), rng.uniform(0, 3, 8000)
    flat = np.c_[u, v, rng.normal(0, 0.005, len(u))]
    a, b = rng.uniform(0, 1.0, 400), rng.uniform(0, 1.0, 400)
    branch = np.c_[4 + a * np.cos(np.radians(8)), b, a * np.sin(np.radians(8)) + rng.normal(0, 0.005, 400)]
    local = np.r_[flat, branch]
    truth = np.r_[np.zeros(len(flat), int), np.ones(len(branch), int)]
    lab = dbscan(local * np.array([1.0, 1.0, 3.0]), 0.08, 4)
    assert (lab == 0).mean() > 0.99  # one chained cluster
    whole = split_chained(local, lab, 0.02, 0.08, normal_scale=3.0, seed=seed)
    assert [int((whole == k).sum()) for k in range(int(whole.max()) + 1) if (whole == k).sum() >= 50] == [
        int((lab == 0).sum())
    ]
    out = split_chained(local, lab, 0.02, 0.08, normal_scale=3.0, seed=seed, part_min_points=100)
    parts = sorted((k for k in range(int(out.max()) + 1) if (out == k).sum() >= 50), key=lambda k: -(out == k).sum())
    assert len(parts) == 2
    assert (truth[out == parts[0]] == 0).sum() == ((lab == 0) & (truth == 0)).sum()  # the large plane is not cut
    small = truth[out == parts[1]]
    assert small.mean() == 1.0 and len(small) >= 0.7 * len(branch)  # most of the small plane, nothing else
    single = split_chained(flat, dbscan(flat * np.array([1.0, 1.0, 3.0]), 0.08, 4), 0.02, 0.08, normal_scale=3.0,
                           part_min_points=100)  # fmt: skip
    assert single.max() == 0 and (single == 0).mean() > 0.99


@pytest.mark.parametrize("each", [False, True])
def test_coplanar_merge_keeps_a_small_plane_offset_from_a_large_one(each: bool) -> None:
    """A 150-point plane 10 cm off a 6000-point one (both 3° off the set axis, side by side): the pair is co-planar
    by the set-axis test and their union's rms is within 1.5 x the pooled rms (the large plane dominates both);
    only the test of each member against the union's plane (``merge_each_member``) keeps them apart."""
    rng = np.random.default_rng(0)
    t = np.tan(np.radians(3.0))
    u, v = rng.uniform(0, 4, 6000), rng.uniform(0, 3, 6000)
    us, vs = rng.uniform(1.8, 2.2, 150), rng.uniform(3.15, 3.65, 150)
    large = np.c_[u, v, t * u + rng.normal(0, 0.02, len(u))]
    xyz = np.r_[large, np.c_[us, vs, t * us + 0.1 + rng.normal(0, 0.02, 150)]]
    planes, _ = cluster_set_planes(
        xyz, np.tile([0.0, 0.0, 1.0], (len(xyz), 1)), np.arange(len(xyz)), np.array([0.0, 0.0, 1.0]), 0, eps=0.1,
        normal_scale=1.0, merge_gap_m=0.3, merge_rms_ratio=1.5, merge_each_member=each,
    )  # fmt: skip
    assert sorted(p.points for p in planes) == ([150, 6000] if each else [6150])


def test_scanline_narrow_piece_joins_a_surface_but_does_not_link_two() -> None:
    """Two planes 0.1 m apart on the line (two surfaces: 0.1 m > the 5 cm tolerance at a short distance) and a
    small piece between them within the tolerance of both: linked transitively the three are one position; with the
    piece marked narrow it joins the larger plane and the two planes stay two."""
    axis = np.array([0.0, 0.0, 1.0])
    planes = [_plane(axis, [0.0, 0.0, 0.0], 5000), _plane(axis, [0.3, 0.0, 0.1], 3000)]
    planes.append(_plane(axis, [0.15, 0.0, 0.05], 100))
    assert spacing_scanline(planes, axis)[2] == 1
    mean, _, n = spacing_scanline(planes, axis, narrow=np.array([False, False, True]))
    assert n == 2 and mean == pytest.approx(0.1 - 0.05 * 100 / 5100, rel=1e-6)
    assert spacing_scanline(planes[:2], axis)[2] == 2
