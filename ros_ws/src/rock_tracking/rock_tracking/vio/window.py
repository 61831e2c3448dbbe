"""Out-of-view sliding window: camera-pose clones in the EKF and landmarks anchored to them on the mesh.

Why: out of view the VIO ray casts new features onto the site mesh from its own (drifting) pose.  Held as
fixed points with an independent 1-σ (:meth:`LandmarkMap.set_absolute`), the pose error at the cast is
baked into every such point and the filter treats it as new information on each later frame: the usual
odometry chain, and a confident one.

What (stochastic cloning, as an MSCKF clones the camera pose at key frames):

* At a key frame the camera pose ``(δθ_c, δc)`` (slope-frame left rotation increment [rad], camera
  centre [m]) is appended to the error state as a *clone*: ``x_clone = J x[0:6]`` with
  ``J = [[I, 0], [−[l]×, I]]`` (``l`` the camera's offset from the IMU, slope frame), so it starts fully
  correlated with the current pose and then stays fixed while the filter moves on (the propagation's
  transition is the identity on it).
* The features without a landmark are ray cast onto the mesh from that clone.  A point ``X`` is tied to its
  clone through the local surface plane (unit normal ``n``) and the cast ray ``u``: a clone error moves the
  hit along the plane, ``δX = P_u (δc − [X − c]× δθ_c)`` with ``P_u = I − u nᵀ / (nᵀ u)`` (oblique projection
  onto the plane along the ray).  So the mesh still constrains what it can (the height above a flat ground,
  the tilt) and the rest of the point's error *is* the clone's, correlated as it should be.
* Each frame the tracked features with landmarks (PnP RANSAC inliers) update the state with their
  reprojection residuals ``z = xy − π(R_scᵀ (X − c))``; the Jacobian has columns for the current pose and
  for the clone that placed the point.  Points with no clone in the window (cast from edge poses, or their
  clone marginalised) are fixed, with their map 1-σ as noise.  The rows are whitened and compressed by a
  thin QR (as an MSCKF does) before the update, so its cost grows with the state, not with the features.
* The points follow their clone's estimate (the linear formula above); when the window is full the oldest
  clone is marginalised (its rows and columns dropped) and its points become fixed ones with the clone's
  marginal 1-σ.

Noise left out (documented approximations): the cast pixel's own noise (depth · pixel angle / cos of
incidence) is added to each observation's noise, although it is the same on every frame.  With online
calibration the clones and the residuals get the calibration's columns (the camera pose through the
estimated extrinsic, as :meth:`PoseFilter._H`), and the calibration is considered (its gain zeroed), not
refined, by the VIO's own map.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from rock_geometry.pose import hat
from rock_tracking.vio.filter import PoseFilter
from rock_tracking.vio.kernels import so3_exp, so3_log

__all__ = ["CloneWindow", "calibration_map", "point_jacobian_clone", "reprojection_jacobians"]

F64 = NDArray[np.float64]


def _hats(d: F64) -> F64:
    """The skew matrices ``[d]×`` (N,3,3) of rows ``d`` (N,3)."""
    H = np.zeros((len(d), 3, 3))
    H[:, 0, 1], H[:, 0, 2] = -d[:, 2], d[:, 1]
    H[:, 1, 0], H[:, 1, 2] = d[:, 2], -d[:, 0]
    H[:, 2, 0], H[:, 2, 1] = -d[:, 1], d[:, 0]
    return H


def point_jacobian_clone(X: F64, c: F64, u: F64, n: F64) -> F64:
    """dX / d(δθ_c, δc) (N, 3, 6) of points ``X`` (N,3) ray cast along unit rays ``u`` (N,3) from camera
    centre ``c`` (3,) onto planes of unit normal ``n`` (N,3): ``P_u [−[X − c]×, I]``."""
    nu = np.einsum("ij,ij->i", n, u)
    nu = np.where(np.abs(nu) < 0.1, np.where(nu < 0, -0.1, 0.1), nu)  # grazing rays are rejected upstream
    Pu = np.eye(3)[None] - u[:, :, None] * n[:, None, :] / nu[:, None, None]
    Hd = _hats(X - c)
    out = np.empty((len(X), 3, 6))
    out[:, :, :3] = -np.einsum("nij,njk->nik", Pu, Hd)
    out[:, :, 3:] = Pu
    return out


def reprojection_jacobians(R_sc: F64, p_body: F64, c: F64, X: F64) -> tuple[F64, F64, F64, F64]:
    """Normalised projections of ``X`` (N,3) in the camera ``(R_sc, c)`` whose IMU body is at ``p_body``,
    and the Jacobians (N,2,3) of the projection with respect to the body's left rotation increment
    ``δθ``, its position ``δp`` and the point ``X``; returns (xy (N,2), J_theta, J_p, J_X)."""
    y = (X - c) @ R_sc  # R_scᵀ (X − c) per row
    z = y[:, 2]
    iz = 1.0 / z
    xy = y[:, :2] * iz[:, None]
    Jpi = np.zeros((len(X), 2, 3))
    Jpi[:, 0, 0] = iz
    Jpi[:, 1, 1] = iz
    Jpi[:, 0, 2] = -xy[:, 0] * iz
    Jpi[:, 1, 2] = -xy[:, 1] * iz
    JX = Jpi @ R_sc.T  # d xy / dX = Jπ R_scᵀ
    Hd = _hats(X - p_body)  # dy/dδθ = R_scᵀ [X − p]×
    Jt = np.einsum("nij,njk->nik", JX, Hd)
    Jp = -JX
    return xy, Jt, Jp, JX


def calibration_map(f: PoseFilter) -> F64:
    """(6, 7): how the online calibration's errors (δφ, δd, δt) shift the body pose (δθ, δp) that the camera
    implies, as in :meth:`PoseFilter._H`: ``δθ − R_sc δφ − ω δd``, ``δp − R_sc δt − v δd``."""
    R_sc = f.T[:3, :3]
    Hc = np.zeros((6, 7))
    Hc[:3, :3] = -R_sc
    Hc[:3, 3] = -f.omega_s
    Hc[3:, 3] = -f.v
    Hc[3:, 4:] = -R_sc
    return Hc


@dataclass
class _Clone:
    """One clone: its error-state rows start at ``row``; ``R``, ``c``: its camera pose estimate (slope);
    ``R0``, ``c0``: the estimate its points were cast from."""

    key: int
    row: int
    R: F64
    c: F64
    R0: F64
    c0: F64


@dataclass
class _Points:
    """Landmarks anchored to clones (parallel arrays)."""

    ids: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    key: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    X0: F64 = field(default_factory=lambda: np.zeros((0, 3)))
    u: F64 = field(default_factory=lambda: np.zeros((0, 3)))
    n: F64 = field(default_factory=lambda: np.zeros((0, 3)))
    sig: F64 = field(default_factory=lambda: np.zeros(0))  # the cast pixel's own noise [m]

    def keep(self, m: NDArray[np.bool_]) -> None:
        self.ids, self.key, self.X0, self.u, self.n, self.sig = (
            self.ids[m],
            self.key[m],
            self.X0[m],
            self.u[m],
            self.n[m],
            self.sig[m],
        )


class CloneWindow:
    """At most ``size`` camera clones appended to a :class:`PoseFilter`'s error state (see the module
    docstring); ``pixel_sigma_rad``: a feature's 1-σ as a ray angle [rad]."""

    def __init__(self, size: int, pixel_sigma_rad: float) -> None:
        self.size = int(size)
        self.pix = float(pixel_sigma_rad)
        self.clones: list[_Clone] = []
        self.pts = _Points()
        self._next = 0

    def __len__(self) -> int:
        return len(self.clones)

    # --- state bookkeeping -----------------------------------------------------------------------
    def clear(self, f: PoseFilter) -> tuple[NDArray[np.int64], F64]:
        """Marginalise every clone; returns the ids and 1-σ [m] their points get as fixed landmarks."""
        ids, sig = [], []
        while self.clones:
            i, s = self.marginalise(f, 0)
            ids.append(i)
            sig.append(s)
        if not ids:
            return np.zeros(0, np.int64), np.zeros(0)
        return np.concatenate(ids), np.concatenate(sig)

    def augment(self, f: PoseFilter) -> int:
        """Clone the current camera pose into the filter's error state; returns the clone's key."""
        N = f.P.shape[0]
        lever = f.R @ f.T_ic[:3, 3]
        J = np.zeros((6, N))
        J[:3, :3] = np.eye(3)
        J[3:, :3] = -hat(lever)
        J[3:, 3:6] = np.eye(3)
        if f.calibrate:
            J[:, 15:22] = J[:, :6] @ calibration_map(f)
        PJ = f.P @ J.T
        P = np.zeros((N + 6, N + 6))
        P[:N, :N] = f.P
        P[:N, N:] = PJ
        P[N:, :N] = PJ.T
        P[N:, N:] = J @ PJ
        f.P = 0.5 * (P + P.T)
        T = f.T
        key = self._next
        self._next += 1
        self.clones.append(_Clone(key, N, T[:3, :3].copy(), T[:3, 3].copy(), T[:3, :3].copy(), T[:3, 3].copy()))
        return key

    def marginalise(self, f: PoseFilter, index: int) -> tuple[NDArray[np.int64], F64]:
        """Drop clone ``index`` from the state; its points become fixed: (their ids, 1-σ [m]) with the
        clone's marginal position and rotation 1-σ at their depth plus the cast pixel noise."""
        cl = self.clones.pop(index)
        r = cl.row
        P_c = f.P[r : r + 6, r : r + 6]
        keep = np.ones(f.P.shape[0], bool)
        keep[r : r + 6] = False
        f.P = f.P[np.ix_(keep, keep)]
        for other in self.clones:
            if other.row > r:
                other.row -= 6
        mine = self.pts.key == cl.key
        X = self.points(np.flatnonzero(mine))
        depth = np.linalg.norm(X - cl.c, axis=1)
        sr = float(np.sqrt(np.max(np.diag(P_c)[:3])))
        sp = float(np.sqrt(np.max(np.diag(P_c)[3:])))
        sig = np.sqrt(sp**2 + (depth * sr) ** 2 + self.pts.sig[mine] ** 2)
        ids = self.pts.ids[mine].copy()
        self.pts.keep(~mine)
        return ids, sig

    def add_points(self, key: int, ids: NDArray[np.int64], X: F64, normals: F64, sig: F64) -> None:
        """Points ``X`` (N,3) cast from clone ``key`` onto surfaces of normals (N,3); ``sig``: their cast pixel
        noise [m]."""
        cl = self._clone(key)
        u = X - cl.c0
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        p = self.pts
        p.ids = np.concatenate([p.ids, np.asarray(ids, np.int64)])
        p.key = np.concatenate([p.key, np.full(len(ids), key, np.int64)])
        p.X0 = np.vstack([p.X0, X])
        p.u = np.vstack([p.u, u])
        p.n = np.vstack([p.n, normals])
        p.sig = np.concatenate([p.sig, sig])

    def forget(self, ids: NDArray[np.int64]) -> None:
        """Stop tracking these points (struck from the map)."""
        if len(ids) and len(self.pts.ids):
            self.pts.keep(~np.isin(self.pts.ids, ids))

    def _clone(self, key: int) -> _Clone:
        for cl in self.clones:
            if cl.key == key:
                return cl
        raise KeyError(key)

    def points(self, rows: NDArray[np.int64] | None = None) -> F64:
        """Current estimates (N,3) of the anchored points ``rows`` (all when None): the cast points moved with
        their clone's correction since the cast (linearised, see the module docstring)."""
        p = self.pts
        idx = np.arange(len(p.ids)) if rows is None else np.asarray(rows, np.int64)
        out = p.X0[idx].copy()
        for cl in self.clones:
            m = p.key[idx] == cl.key
            if not np.any(m):
                continue
            dth = so3_log(cl.R @ cl.R0.T)
            dc = cl.c - cl.c0
            Jx = point_jacobian_clone(p.X0[idx][m], cl.c0, p.u[idx][m], p.n[idx][m])
            out[m] += Jx[:, :, :3] @ dth + Jx[:, :, 3:] @ dc
        return out

    # --- the update ----------------------------------------------------------------------------
    def update(
        self,
        f: PoseFilter,
        ids: NDArray[np.int64],
        xy: F64,
        X_fixed: F64,
        sig_fixed: F64,
        chi2_px: float = 0.0,
        refine_calibration: bool = False,
    ) -> int:
        """EKF update with features ``ids`` seen at normalised ``xy`` (N,2): anchored ones use their clone,
        the others the fixed points ``X_fixed`` (N,3) with 1-σ ``sig_fixed`` (N,) [m] (rows with NaN are
        skipped).  Returns the number of features used."""
        p = self.pts
        N = f.P.shape[0]
        ids = np.asarray(ids, np.int64)
        if len(p.ids):
            order = np.argsort(p.ids, kind="stable")
            pos = np.minimum(np.searchsorted(p.ids[order], ids), len(p.ids) - 1)
            rows = order[pos]
            anchored = p.ids[rows] == ids
        else:
            rows = np.zeros(len(ids), np.int64)
            anchored = np.zeros(len(ids), bool)
        X = np.asarray(X_fixed, np.float64).copy()
        sig = np.asarray(sig_fixed, np.float64).copy()
        if np.any(anchored):
            X[anchored] = self.points(rows[anchored])
            sig[anchored] = p.sig[rows[anchored]]
        ok = np.all(np.isfinite(X), axis=1) & np.isfinite(sig)
        T = f.T
        R_sc, c = T[:3, :3], T[:3, 3]
        ok &= (X - c) @ R_sc[:, 2] > 0.2
        if ok.sum() < 3:
            return 0
        X, sig, xy, anchored, rows = X[ok], sig[ok], xy[ok], anchored[ok], rows[ok]
        proj, Jt, Jp, JX = reprojection_jacobians(R_sc, f.p, c, X)
        depth = np.linalg.norm(X - c, axis=1)
        s = np.sqrt(self.pix**2 + (sig / depth) ** 2)  # per feature, both coordinates
        r = (np.asarray(xy, np.float64) - proj) / s[:, None]
        M = len(X)
        H = np.zeros((M, 2, N))
        H[:, :, 0:3] = Jt
        H[:, :, 3:6] = Jp
        if f.calibrate:
            Hc = calibration_map(f)
            H[:, :, 15:22] = Jt @ Hc[:3] + Jp @ Hc[3:]
        key = p.key[rows] if len(p.ids) else np.full(M, -1, np.int64)
        for cl in self.clones:
            m = anchored & (key == cl.key)
            if not np.any(m):
                continue
            Jx = point_jacobian_clone(X[m], cl.c, p.u[rows[m]], p.n[rows[m]])
            H[m, :, cl.row : cl.row + 6] = JX[m] @ Jx
        H /= s[:, None, None]
        if chi2_px > 0:
            keep = np.sum(r**2, axis=1) < chi2_px
            H, r = H[keep], r[keep]
        Hm = H.reshape(-1, N)
        rv = r.reshape(-1)
        if len(rv) > N:  # compress: thin QR of the whitened rows
            Q, Rq = np.linalg.qr(Hm)
            rv = Q.T @ rv
            Hm = Rq
        S = Hm @ f.P @ Hm.T + np.eye(len(rv))
        K = np.linalg.solve(S, Hm @ f.P).T
        if f.calibrate and not refine_calibration:
            K[15:22] = 0.0  # the calibration is considered, not refined, by the VIO's own map
        dx = K @ rv
        self._apply(f, dx)
        if f.calibrate and refine_calibration:
            f.set_extrinsic(
                so3_exp(dx[15:18]) @ f.T_ci[:3, :3], f.time_offset + float(dx[18]), f.T_ci[:3, 3] + dx[19:22]
            )
        IKH = np.eye(N) - K @ Hm
        f.P = IKH @ f.P @ IKH.T + K @ K.T
        f.P = 0.5 * (f.P + f.P.T)
        return int(len(r))

    def _apply(self, f: PoseFilter, dx: F64) -> None:
        f.R = so3_exp(dx[:3]) @ f.R
        f.p = f.p + dx[3:6]
        f.v = f.v + dx[6:9]
        f.ba = f.ba + dx[9:12]
        f.bg = f.bg + dx[12:15]
        for cl in self.clones:
            d = dx[cl.row : cl.row + 6]
            cl.R = so3_exp(d[:3]) @ cl.R
            cl.c = cl.c + d[3:]
