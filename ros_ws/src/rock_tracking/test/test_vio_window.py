"""The out-of-view sliding window (:mod:`rock_tracking.vio.window`): its Jacobians against finite differences,
its clone bookkeeping, and its update on synthetic views with known truth."""

from __future__ import annotations

import numpy as np

from rock_geometry.pose import hat, so3_exp
from rock_tracking.vio.filter import PoseFilter
from rock_tracking.vio.window import CloneWindow, point_jacobian_clone, reprojection_jacobians


def _ray_plane(c: np.ndarray, u: np.ndarray, X0: np.ndarray, n: np.ndarray) -> np.ndarray:
    t = (n @ (X0 - c)) / (n @ u)
    return c + t * u


def test_point_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(3)
    n = np.array([0.2, -0.3, 1.0])
    n /= np.linalg.norm(n)
    X0 = np.array([1.0, 4.0, 0.3])  # a point of the plane
    c = np.array([0.5, -1.0, 1.6])
    Xs, us = [], []
    for _ in range(5):
        u = rng.normal(size=3) * 0.2 + (X0 - c)
        u /= np.linalg.norm(u)
        Xs.append(_ray_plane(c, u, X0, n))
        us.append(u)
    X, U = np.array(Xs), np.array(us)
    J = point_jacobian_clone(X, c, U, np.tile(n, (5, 1)))
    eps = 1e-6
    for k in range(6):
        d = np.zeros(6)
        d[k] = eps
        # the clone's camera turned by d[:3] (slope-frame left increment, about its centre) and moved by d[3:]
        Rp, Rm = so3_exp(d[:3]), so3_exp(-d[:3])
        num = np.array(
            [(_ray_plane(c + d[3:], Rp @ u, X0, n) - _ray_plane(c - d[3:], Rm @ u, X0, n)) / (2 * eps) for u in U]
        )
        np.testing.assert_allclose(J[:, :, k], num, atol=1e-6)


def _camera(R_si: np.ndarray, p: np.ndarray, T_ic: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R_si, p
    out: np.ndarray = T @ T_ic
    return out


def test_reprojection_jacobians_match_finite_differences() -> None:
    rng = np.random.default_rng(4)
    T_ic = np.eye(4)
    T_ic[:3, :3] = so3_exp([0.1, 0.2, -0.3]) @ np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], float)
    T_ic[:3, 3] = [0.03, -0.05, 0.02]
    R_si, p = so3_exp([0.05, -0.1, 0.2]), np.array([0.2, -3.0, 1.5])
    T = _camera(R_si, p, T_ic)
    Pc = np.column_stack([rng.uniform(-0.4, 0.4, (6, 2)), np.ones(6)]) * rng.uniform(2, 8, (6, 1))
    X = Pc @ T[:3, :3].T + T[:3, 3]

    def proj(Tc: np.ndarray, Y: np.ndarray) -> np.ndarray:
        y = (Y - Tc[:3, 3]) @ Tc[:3, :3]
        return y[:, :2] / y[:, 2:3]

    xy, Jt, Jp, JX = reprojection_jacobians(T[:3, :3], p, T[:3, 3], X)
    np.testing.assert_allclose(xy, proj(T, X), atol=1e-12)
    eps = 1e-6
    for k in range(3):
        d = np.zeros(3)
        d[k] = eps
        num_t = (proj(_camera(so3_exp(d) @ R_si, p, T_ic), X) - xy) / eps
        num_p = (proj(_camera(R_si, p + d, T_ic), X) - xy) / eps
        num_x = (proj(T, X + d) - xy) / eps
        np.testing.assert_allclose(Jt[:, :, k], num_t, atol=1e-5)
        np.testing.assert_allclose(Jp[:, :, k], num_p, atol=1e-5)
        np.testing.assert_allclose(JX[:, :, k], num_x, atol=1e-5)


def _filter(rng: np.random.Generator) -> PoseFilter:
    T_ci = np.eye(4)
    T_ci[:3, :3] = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)
    T_ci[:3, 3] = [0.02, 0.01, -0.03]
    f = PoseFilter(T_ci)
    T = np.eye(4)
    T[:3, :3] = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], float)  # looking along +y
    T[:3, 3] = [0.0, -5.0, 1.5]
    f.set_pose(T, np.diag([1e-4] * 3 + [1e-5] * 3))
    return f


def test_clone_bookkeeping_and_marginalisation() -> None:
    f = _filter(np.random.default_rng(0))
    w = CloneWindow(2, 1e-3)
    n0 = f.P.shape[0]
    k0 = w.augment(f)
    assert f.P.shape == (n0 + 6, n0 + 6)
    # a fresh clone is the camera pose: its covariance is the camera pose's (ROS order swapped)
    C = f.pose_covariance
    np.testing.assert_allclose(f.P[n0 : n0 + 3, n0 : n0 + 3], C[3:, 3:], atol=1e-12)
    np.testing.assert_allclose(f.P[n0 + 3 :, n0 + 3 :], C[:3, :3], atol=1e-12)
    assert np.all(np.linalg.eigvalsh(f.P) > -1e-12)
    w.add_points(
        k0,
        np.array([1, 2]),
        np.array([[0.0, 1.0, 0.0], [0.5, 1.0, 0.0]]),
        np.tile([0.0, 0, 1], (2, 1)),
        np.full(2, 0.01),
    )
    w.augment(f)
    ids, sig = w.marginalise(f, 0)
    assert f.P.shape == (n0 + 6, n0 + 6) and w.clones[0].row == n0
    assert list(ids) == [1, 2] and np.all(sig > 0.01) and len(w.pts.ids) == 0


def _ground_view(f: PoseFilter, rng: np.random.Generator, n: int = 80) -> tuple[np.ndarray, np.ndarray]:
    """Normalised image points of camera ``f.T`` whose rays hit the ground z = 0, and the hits."""
    T = f.T
    xy = rng.uniform(-0.35, 0.35, (n, 2))
    d = np.column_stack([xy, np.ones(n)]) @ T[:3, :3].T
    t = -T[2, 3] / d[:, 2]
    keep = t > 0
    X = T[:3, 3] + t[keep, None] * d[keep]
    return xy[keep], X


def test_clone_anchored_points_give_no_absolute_in_plane_position() -> None:
    """Points cast onto a flat ground from a clone: seen again from a moved camera, they constrain the motion
    relative to the clone and the height, but not where the pair is along the ground.  The same points
    treated as fixed landmarks (the baseline) would pull the in-plane variance far down."""
    rng = np.random.default_rng(7)
    out = {}
    for anchored in (True, False):
        f = _filter(rng)
        f.R = so3_exp([-0.5, 0.0, 0.0]) @ f.R  # tilted down at the ground
        f.P[:6, :6] = np.diag([1e-4] * 3 + [4e-4] * 3)  # 2 cm position, 0.6 deg rotation (body)
        w = CloneWindow(3, 1e-3)
        key = w.augment(f)
        _, X = _ground_view(f, rng)
        ids = np.arange(len(X))
        if anchored:
            w.add_points(key, ids, X, np.tile([0.0, 0.0, 1.0], (len(ids), 1)), np.zeros(len(ids)))
        P0 = f.P[3:5, 3:5].copy()
        # the camera moves 10 cm (known exactly here: no propagation), sees the same points
        f.p = f.p + np.array([0.1, 0.0, 0.0])
        T = f.T
        y = (X - T[:3, 3]) @ T[:3, :3]
        xy = y[:, :2] / y[:, 2:3]
        used = w.update(f, ids, xy, X, np.full(len(ids), 1e-3))
        assert used == len(ids)
        out[anchored] = (P0, f.P[3:5, 3:5].copy(), w, f)
    P0, P1, w, f = out[True]
    assert np.all(np.linalg.eigvalsh(f.P) > -1e-9)
    # in-plane (x, y) position variance: kept by the anchored points, lost by the fixed ones
    assert np.all(np.diag(P1) > 0.8 * np.diag(P0))
    assert np.all(np.diag(out[False][1]) < 0.2 * np.diag(P0))
    # the motion relative to the clone is what they measure: its variance is small
    r = w.clones[0].row
    rel = f.P[3:5, 3:5] + f.P[r + 3 : r + 5, r + 3 : r + 5] - f.P[3:5, r + 3 : r + 5] - f.P[r + 3 : r + 5, 3:5]
    assert np.all(np.diag(rel) < 0.2 * np.diag(P0))


def test_window_update_is_deterministic_and_moves_points_with_their_clone() -> None:
    res = []
    for _ in range(2):
        f = _filter(np.random.default_rng(0))
        f.R = so3_exp([-0.5, 0.0, 0.0]) @ f.R
        w = CloneWindow(3, 1e-3)
        key = w.augment(f)
        xy0, X = _ground_view(f, np.random.default_rng(1))
        ids = np.arange(len(X))
        w.add_points(key, ids, X, np.tile([0.0, 0.0, 1.0], (len(ids), 1)), np.zeros(len(ids)))
        noise = np.random.default_rng(2).normal(0, 1e-3, xy0.shape)
        w.update(f, ids, xy0 + noise, X, np.full(len(ids), 1e-3))
        res.append((f.p.copy(), w.points()))
    np.testing.assert_array_equal(res[0][0], res[1][0])
    np.testing.assert_array_equal(res[0][1], res[1][1])
    # the points stay on the ground however the clone was corrected
    np.testing.assert_allclose(res[0][1][:, 2], 0.0, atol=1e-9)


def test_propagation_with_clones_matches_the_full_state_kernel() -> None:
    """The clone-aware propagation (the kernel on the 2n block) equals the kernel run on the whole state."""
    from rock_tracking.vio.kernels import propagate

    rng = np.random.default_rng(5)
    f = _filter(rng)
    f.v = np.array([0.1, -0.05, 0.02])
    w = CloneWindow(3, 1e-3)
    w.augment(f)
    f.P[:15, :15] += np.diag(rng.uniform(1e-6, 1e-4, 15))
    w.augment(f)
    dts = np.full(7, 1 / 200)
    gyro = rng.normal(0, 0.2, (7, 3))
    accel = rng.normal(0, 0.3, (7, 3)) + np.array([0.0, 0.0, 9.81])
    R, p, v, P, om = f.R.copy(), f.p.copy(), f.v.copy(), f.P.copy(), f.omega_s.copy()
    propagate(
        R,
        p,
        v,
        f.ba.copy(),
        f.bg.copy(),
        P,
        om,
        dts,
        gyro,
        accel,
        f.g,
        use_acc=True,
        tau_acc=0.0,
        tau=1.0,
        noise=(f.ng, f.nbg, f.na, f.nba, f.qv),
    )
    f.propagate(dts, gyro, accel)
    np.testing.assert_allclose(f.P, P, atol=1e-13)
    np.testing.assert_allclose(f.p, p, atol=1e-13)


def test_calibration_columns_match_the_filter_pose_jacobian() -> None:
    """With online calibration a fresh clone's cross-covariance with the calibration states is the camera pose's
    (the filter's own camera-pose Jacobian, :meth:`PoseFilter._H`)."""
    T_ci = np.eye(4)
    T_ci[:3, :3] = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)
    f = PoseFilter(T_ci, calibrate=True, rotation_prior_sigma=0.01, offset_prior_sigma=0.002, lever_prior_sigma=0.03)
    T = np.eye(4)
    T[:3, :3] = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], float)
    f.set_pose(T, np.diag([1e-4] * 3 + [1e-5] * 3))
    f.v = np.array([0.2, 0.0, -0.1])
    f.omega_s = np.array([0.0, 0.3, 0.1])
    w = CloneWindow(2, 1e-3)
    w.augment(f)
    # the camera pose implied by the state: body (δθ, δp) read through H, then to (δθ_c, δc)
    H = f._H(f.T)[:, :22]
    lever = f.R @ f.T_ic[:3, 3]
    Jc = np.zeros((6, 6))
    Jc[:3, :3] = np.eye(3)
    Jc[3:, :3] = -hat(lever)
    Jc[3:, 3:] = np.eye(3)
    A = Jc @ H
    np.testing.assert_allclose(f.P[22:, :22], A @ f.P[:22, :22], atol=1e-12)
    np.testing.assert_allclose(f.P[22:, 22:], A @ f.P[:22, :22] @ A.T, atol=1e-12)


def test_window_through_a_look_away_session_is_bounded_honest_and_deterministic() -> None:
    """The window on (``window_size`` 10) through the small rendered look-away (160x120, seeded): the pose out of
    view stays within the ray-cast test's bounds, its covariance is not overconfident at the re-lock, nothing is
    NaN, and the same input gives the same poses."""
    from vio_support import replay_small, small_look_away

    from rock_geometry.pose import so3_log
    from rock_tracking.vio.metrics import segment_metrics, summarise

    sess, frames, geometry = small_look_away(3)
    recs = replay_small(sess, frames, geometry, window_size=10)
    seg = segment_metrics(recs)[0]
    assert seg["relocked"] and seg["sources"]["VIO"] >= 150
    first = next(i for i, r in enumerate(recs) if r.source == "EDGE")
    out = [r for r in recs[first + 1 :] if r.source != "EDGE"]
    pos = np.array([np.linalg.norm(r.T_vio[:3, 3] - r.T_gt[:3, 3]) for r in out])
    rot = np.array([np.rad2deg(np.linalg.norm(so3_log(r.T_gt[:3, :3].T @ r.T_vio[:3, :3]))) for r in out])
    assert max(pos) < 0.2 and max(rot) < 1.0
    assert np.sqrt(np.max(np.diag(out[-1].cov_vio)[:3])) > pos[-1] / 3.0
    s = summarise(recs)
    assert s["nan_poses"] == 0 and s["covariance_ok"]
    again = replay_small(sess, frames, geometry, window_size=10)
    assert all(np.array_equal(a.T_out, b.T_out) for a, b in zip(recs, again, strict=True))
