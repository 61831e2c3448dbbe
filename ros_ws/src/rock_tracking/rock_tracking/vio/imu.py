"""IMU buffer and gyro integration between frames.

Frames: the gyro measures the body rate in the ``imu`` frame [rad/s]; rotations are
returned for the *camera* frame: ``R_c0_c1`` maps camera coordinates at t1 into the
camera frame at t0, so ``R_slope_camera(t1) = R_slope_camera(t0) · R_c0_c1``.
With ``R_ci`` the rotation of ``T_camera_imu``, a body-frame rotation ``R_i0_i1``
becomes ``R_c0_c1 = R_ci · R_i0_i1 · R_ciᵀ``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from rock_geometry.errors import ConversionError
from rock_geometry.pose import so3_exp
from rock_tracking.vio.kernels import gyro_rotation, native

__all__ = ["MAX_ACCEL_M_S2", "MAX_GYRO_RAD_S", "ImuBuffer", "ImuInterval", "imu_sample_ok"]

F64 = NDArray[np.float64]

#: largest angular rate taken from an IMU sample [rad/s] (MEMS gyros saturate at ~35 rad/s, 2000 °/s)
MAX_GYRO_RAD_S = 100.0
#: largest acceleration taken from an IMU sample [m/s²] (~100 g; MEMS accelerometers saturate at 16 g)
MAX_ACCEL_M_S2 = 1000.0


def imu_sample_ok(gyro: F64, accel: F64) -> bool:
    """A sample a real IMU can report: finite, |gyro| <= MAX_GYRO_RAD_S, |accel| <= MAX_ACCEL_M_S2 (per axis).
    A larger value is a corrupt message; integrated, it would leave NaN in the filter for good."""
    g, a = np.asarray(gyro, dtype=np.float64), np.asarray(accel, dtype=np.float64)
    return bool(np.all(np.abs(g) <= MAX_GYRO_RAD_S) and np.all(np.abs(a) <= MAX_ACCEL_M_S2))


@dataclass
class ImuInterval:
    """Gyro integration over [t0, t1]: ``R_c0_c1`` (3,3), the longest gap between samples [s],
    the peak rate [rad/s], the number of samples used and whether it had to extrapolate."""

    R_c0_c1: F64
    max_gap_s: float
    max_rate: float
    n_samples: int
    extrapolated: bool
    dts: F64 = field(default_factory=lambda: np.zeros(0))
    gyro_mid: F64 = field(default_factory=lambda: np.zeros((0, 3)))
    accel_mid: F64 = field(default_factory=lambda: np.zeros((0, 3)))


class ImuBuffer:
    """Time-ordered gyro / accelerometer samples (IMU frame) with integration between stamps.

    ``R_camera_imu``: rotation of the extrinsic; ``horizon_s``: samples older than this
    behind the newest are dropped [s].
    """

    def __init__(self, R_camera_imu: F64, horizon_s: float = 30.0) -> None:
        self.R_ci = np.asarray(R_camera_imu, dtype=np.float64)
        self.horizon_ns = int(horizon_s * 1e9)
        # samples [lo, hi) of preallocated arrays, grown (doubled) or compacted when full: no per-frame copy
        self._t = np.zeros(256, np.int64)
        self._g = np.zeros((256, 3))
        self._a = np.zeros((256, 3))
        self._lo = 0
        self._hi = 0
        self.rejected = 0

    def __len__(self) -> int:
        return self._hi - self._lo

    def add(self, stamp_ns: int, gyro: F64, accel: F64) -> bool:
        """Append one sample (gyro [rad/s], accel [m/s²], IMU frame). Non-finite, impossible
        (:func:`imu_sample_ok`) or out-of-order samples are rejected (counted in :attr:`rejected`) and False
        is returned."""
        g = np.asarray(gyro, dtype=np.float64).reshape(-1)
        a = np.asarray(accel, dtype=np.float64).reshape(-1)
        if g.shape != (3,) or a.shape != (3,):
            raise ConversionError(f"imu/data_raw: gyro and accel must be 3-vectors, got {g.shape} and {a.shape}")
        stamp_ns = int(stamp_ns)
        if not imu_sample_ok(g, a) or (self._hi > self._lo and stamp_ns <= int(self._t[self._hi - 1])):
            self.rejected += 1
            return False
        if self._hi == len(self._t):
            self._make_room()
        i = self._hi
        self._t[i] = stamp_ns
        self._g[i] = g
        self._a[i] = a
        self._hi = i + 1
        if stamp_ns - int(self._t[self._lo]) > self.horizon_ns:  # drop what is older than the horizon
            self._lo += int(np.searchsorted(self._t[self._lo : self._hi], stamp_ns - self.horizon_ns, side="left"))
        return True

    def add_many(self, stamps_ns: NDArray[np.int64], gyro: F64, accel: F64) -> int:
        """Append samples in their order, as :meth:`add` one by one would (the same ones rejected, the same
        buffer after): ``stamps_ns`` (N,), ``gyro`` and ``accel`` (N, 3), IMU frame. Returns how many were
        rejected (counted in :attr:`rejected`)."""
        t = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
        g = np.asarray(gyro, dtype=np.float64)
        a = np.asarray(accel, dtype=np.float64)
        n = len(t)
        if g.shape != (n, 3) or a.shape != (n, 3):
            raise ConversionError(f"imu/data_raw: {n} stamps need (N, 3) gyro and accel, got {g.shape} and {a.shape}")
        if n == 0:
            return 0
        ok = np.all(np.abs(g) <= MAX_GYRO_RAD_S, axis=1) & np.all(np.abs(a) <= MAX_ACCEL_M_S2, axis=1)
        # one by one, a sample is taken when it is newer than every sample taken before it; the taken ones
        # increase, so that is the newest of the buffer and of the valid samples before it in the batch
        last = int(self._t[self._hi - 1]) if self._hi > self._lo else np.iinfo(np.int64).min
        newest = np.maximum.accumulate(np.where(ok, t, np.iinfo(np.int64).min))
        before = np.empty(n, np.int64)
        before[0] = last
        np.maximum(newest[:-1], last, out=before[1:])
        take = ok & (t > before)
        k = int(take.sum())
        self.rejected += n - k
        if k == 0:
            return n - k
        while self._hi + k > len(self._t):
            self._make_room(k)
        i = self._hi
        self._t[i : i + k] = t[take]
        self._g[i : i + k] = g[take]
        self._a[i : i + k] = a[take]
        self._hi = i + k
        t_new = int(self._t[self._hi - 1])
        if t_new - int(self._t[self._lo]) > self.horizon_ns:  # drop what is older than the horizon
            self._lo += int(np.searchsorted(self._t[self._lo : self._hi], t_new - self.horizon_ns, side="left"))
        return n - k

    def _make_room(self, more: int = 1) -> None:
        """Move the live samples to the front, doubling the arrays when more than half are live (or when
        ``more`` new samples would not fit)."""
        n = self._hi - self._lo
        cap = len(self._t) * 2 if n > len(self._t) // 2 or n + more > len(self._t) else len(self._t)
        t, g, a = np.zeros(cap, np.int64), np.zeros((cap, 3)), np.zeros((cap, 3))
        t[:n] = self._t[self._lo : self._hi]
        g[:n] = self._g[self._lo : self._hi]
        a[:n] = self._a[self._lo : self._hi]
        self._t, self._g, self._a = t, g, a
        self._lo, self._hi = 0, n

    @property
    def last_stamp_ns(self) -> int | None:
        return int(self._t[self._hi - 1]) if self._hi > self._lo else None

    def _arrays(self) -> tuple[NDArray[np.int64], F64, F64]:
        lo, hi = self._lo, self._hi
        return self._t[lo:hi], self._g[lo:hi], self._a[lo:hi]

    def integrate(
        self, t0_ns: int, t1_ns: int, bias: F64, fallback_rate_cam: F64 | None = None, *, compiled: bool = True
    ) -> ImuInterval:
        """Camera-frame rotation ``R_c0_c1`` from the gyro (minus ``bias``, IMU frame [rad/s]) over [t0, t1].

        Samples are linearly interpolated at the interval ends (trapezoidal rule inside).
        Where samples are missing at the end, the last rate (or ``fallback_rate_cam``,
        camera frame [rad/s], when there are none) is held: ``extrapolated`` is then True.

        The C kernel (``rock_tracking.vio._native``, issue 28 §2) does the numpy code's arithmetic (every output
        the same bits); ``compiled=False`` runs that numpy code (the reference of ``test_vio_kernels.py``).
        """
        b = np.asarray(bias, dtype=np.float64)
        if t1_ns <= t0_ns:
            return ImuInterval(np.eye(3), 0.0, 0.0, 0, False)
        t, g, acc = self._arrays()
        if len(t) == 0 or t[-1] <= t0_ns or t[0] >= t1_ns:
            w = np.zeros(3) if fallback_rate_cam is None else np.asarray(fallback_rate_cam, dtype=np.float64)
            return ImuInterval(
                so3_exp(w * (t1_ns - t0_ns) * 1e-9), (t1_ns - t0_ns) * 1e-9, float(np.linalg.norm(w)), 0, True
            )
        i0 = int(np.searchsorted(t, t0_ns, side="right"))
        i1 = int(np.searchsorted(t, t1_ns, side="left"))
        m = i1 - i0
        if not compiled:
            return self._integrate_numpy(t, g, acc, t0_ns, t1_ns, b, i0, i1)
        # the interval's ends interpolated around the samples inside it, trapezoidal mid-points, the product of
        # the steps' exponentials
        R = np.empty((3, 3))
        dt = np.empty(m + 1)
        g_mid = np.empty((m + 1, 3))
        a_mid = np.empty((m + 1, 3))
        max_gap, rate, finite = native().integrate(
            t, g, acc, int(t0_ns), int(t1_ns), i0, i1, np.ascontiguousarray(b).reshape(3), R, dt, g_mid, a_mid
        )
        if not finite:
            gyro_rotation(g_mid * dt[:, None])  # raises naming the non-finite samples
        R_c = self.R_ci @ R @ self.R_ci.T
        return ImuInterval(R_c, float(max_gap), float(rate), m, bool(t[-1] < t1_ns), dt, g_mid, a_mid)

    def _integrate_numpy(
        self, t: NDArray[np.int64], g: F64, acc: F64, t0_ns: int, t1_ns: int, b: F64, i0: int, i1: int
    ) -> ImuInterval:
        """:meth:`integrate`'s former numpy code over the samples ``t[i0:i1]`` inside the interval."""
        m = i1 - i0
        extrap = bool(t[-1] < t1_ns)
        # the interval's ends (interpolated) around the samples inside it
        tt = np.empty(m + 2)
        tt[0] = t0_ns
        tt[1 : m + 1] = t[i0:i1]
        tt[m + 1] = t1_ns
        tt *= 1e-9
        gg = np.empty((m + 2, 3))
        gg[0] = self._interp(t, g, t0_ns)
        gg[1 : m + 1] = g[i0:i1]
        gg[m + 1] = self._interp(t, g, t1_ns)
        gg -= b
        aa = np.empty((m + 2, 3))
        aa[0] = self._interp(t, acc, t0_ns)
        aa[1 : m + 1] = acc[i0:i1]
        aa[m + 1] = self._interp(t, acc, t1_ns)
        dt = np.diff(tt)
        g_mid = 0.5 * (gg[1:] + gg[:-1])
        a_mid = 0.5 * (aa[1:] + aa[:-1])
        R = gyro_rotation(g_mid * dt[:, None])
        R_c = self.R_ci @ R @ self.R_ci.T
        inner = np.concatenate([[t0_ns], t[i0:i1], [min(t1_ns, int(t[-1])) if not extrap else int(t[-1])]])
        gaps = np.diff(inner.astype(np.float64)) * 1e-9
        max_gap = float(gaps.max()) if gaps.size else 0.0
        if extrap:
            max_gap = max(max_gap, (t1_ns - int(t[-1])) * 1e-9)
        rate = float(np.max(np.linalg.norm(gg, axis=1)))
        return ImuInterval(R_c, max_gap, rate, int(i1 - i0), bool(extrap), dt, g_mid, a_mid)

    @staticmethod
    def _interp(t: NDArray[np.int64], g: F64, tq: int) -> F64:
        """Gyro at time tq by linear interpolation (held constant outside the samples)."""
        if tq <= t[0]:
            out: F64 = g[0].copy()
        elif tq >= t[-1]:
            out = g[-1].copy()
        else:
            j = int(np.searchsorted(t, tq))
            a = (tq - t[j - 1]) / (t[j] - t[j - 1])
            out = (1 - a) * g[j - 1] + a * g[j]
        return out
