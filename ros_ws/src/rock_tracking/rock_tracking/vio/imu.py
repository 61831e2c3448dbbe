"""IMU buffer and gyro integration between frames.

Frames: the gyro measures the body rate in the ``imu`` frame [rad/s]; rotations are
returned for the *camera* frame: ``R_c0_c1`` maps camera coordinates at t1 into the
camera frame at t0, so ``R_slope_camera(t1) = R_slope_camera(t0) · R_c0_c1``.
With ``R_ci`` the rotation of ``T_camera_imu``, a body-frame rotation ``R_i0_i1``
becomes ``R_c0_c1 = R_ci · R_i0_i1 · R_ciᵀ``.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from rock_geometry.errors import ConversionError
from rock_geometry.pose import so3_exp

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
        self._t: deque[int] = deque()
        self._g: deque[F64] = deque()
        self._a: deque[F64] = deque()
        self.rejected = 0
        self._cache: tuple[int, NDArray[np.int64], F64, F64] | None = None

    def __len__(self) -> int:
        return len(self._t)

    def add(self, stamp_ns: int, gyro: F64, accel: F64) -> bool:
        """Append one sample (gyro [rad/s], accel [m/s²], IMU frame). Non-finite, impossible
        (:func:`imu_sample_ok`) or out-of-order samples are rejected (counted in :attr:`rejected`) and False
        is returned."""
        g = np.asarray(gyro, dtype=np.float64).reshape(-1)
        a = np.asarray(accel, dtype=np.float64).reshape(-1)
        if g.shape != (3,) or a.shape != (3,):
            raise ConversionError(f"imu/data_raw: gyro and accel must be 3-vectors, got {g.shape} and {a.shape}")
        if not imu_sample_ok(g, a) or (self._t and stamp_ns <= self._t[-1]):
            self.rejected += 1
            return False
        self._t.append(int(stamp_ns))
        self._g.append(g)
        self._a.append(a)
        while self._t and self._t[-1] - self._t[0] > self.horizon_ns:
            self._t.popleft()
            self._g.popleft()
            self._a.popleft()
        self._cache = None
        return True

    @property
    def last_stamp_ns(self) -> int | None:
        return self._t[-1] if self._t else None

    def _arrays(self) -> tuple[NDArray[np.int64], F64, F64]:
        if self._cache is None or self._cache[0] != len(self._t):
            self._cache = (
                len(self._t),
                np.fromiter(self._t, np.int64, len(self._t)),
                np.array(self._g),
                np.array(self._a),
            )
        return self._cache[1], self._cache[2], self._cache[3]

    def integrate(self, t0_ns: int, t1_ns: int, bias: F64, fallback_rate_cam: F64 | None = None) -> ImuInterval:
        """Camera-frame rotation ``R_c0_c1`` from the gyro (minus ``bias``, IMU frame [rad/s]) over [t0, t1].

        Samples are linearly interpolated at the interval ends (trapezoidal rule inside).
        Where samples are missing at the end, the last rate (or ``fallback_rate_cam``,
        camera frame [rad/s], when there are none) is held: ``extrapolated`` is then True.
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
        ts = [t0_ns]
        gs = [self._interp(t, g, t0_ns)]
        acs = [self._interp(t, acc, t0_ns)]
        ts += t[i0:i1].tolist()
        gs += list(g[i0:i1])
        acs += list(acc[i0:i1])
        extrap = t[-1] < t1_ns
        ts.append(t1_ns)
        gs.append(self._interp(t, g, t1_ns))
        acs.append(self._interp(t, acc, t1_ns))
        tt = np.asarray(ts, dtype=np.float64) * 1e-9
        gg = np.asarray(gs) - b
        aa = np.asarray(acs)
        dt = np.diff(tt)
        g_mid = 0.5 * (gg[1:] + gg[:-1])
        a_mid = 0.5 * (aa[1:] + aa[:-1])
        steps = g_mid * dt[:, None]
        R = np.eye(3)
        for s in steps:
            R = R @ so3_exp(s)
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
