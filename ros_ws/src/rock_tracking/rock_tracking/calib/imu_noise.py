"""IMU noise densities from a static recording: overlapping Allan deviation, issue 24 §2.

For a rate signal (gyro [rad/s] or accelerometer [m/s^2]) the Allan deviation is ``N / sqrt(tau)`` where white
noise dominates (slope -1/2: ``N`` is the noise density, Kalibr / OpenVINS ``*_noise_density``) and
``K * sqrt(tau / 3)`` where the bias random walk does (slope +1/2: ``K`` = ``*_random_walk``).  Each is read off
the taus where the local log-log slope is within 0.1 of its value; a random walk that never shows (a recording
too short) is reported as not observed.  The bias instability is the curve's minimum / 0.664.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rock_geometry.errors import ConfigError

__all__ = ["AllanResult", "allan_noise", "plot_allan"]

F64 = NDArray[np.float64]


@dataclass
class AllanAxis:
    """One sensor: taus [s], Allan deviation (3, n) per axis, fitted N (white) and K (random walk), each the
    mean of the axes (NaN when not observed)."""

    taus: F64
    adev: F64
    noise_density: float
    random_walk: float
    bias_instability: float


@dataclass
class AllanResult:
    gyro: AllanAxis
    accel: AllanAxis
    rate_hz: float
    seconds: float
    warnings: list[str] = field(default_factory=list)

    def report(self) -> str:
        def fmt(v: float) -> str:
            return "not observed" if not np.isfinite(v) else f"{v:.3g}"

        g, a = self.gyro, self.accel
        lines = [
            f"static recording: {self.seconds:.0f} s at {self.rate_hz:.1f} Hz",
            f"gyro:  noise density {fmt(g.noise_density)} rad/s/sqrt(Hz), bias random walk {fmt(g.random_walk)} "
            f"rad/s^2/sqrt(Hz), bias instability {fmt(g.bias_instability)} rad/s",
            f"accel: noise density {fmt(a.noise_density)} m/s^2/sqrt(Hz), bias random walk {fmt(a.random_walk)} "
            f"m/s^3/sqrt(Hz), bias instability {fmt(a.bias_instability)} m/s^2",
        ]
        return "\n".join(lines + [f"WARNING: {w}" for w in self.warnings])


def _fit(taus: F64, adev: F64) -> tuple[float, float, float]:
    """(N, K, bias instability) of one axis's Allan deviation curve."""
    ok = np.isfinite(adev) & (adev > 0)
    t, s = taus[ok], adev[ok]
    if len(t) < 3:
        return float("nan"), float("nan"), float("nan")
    lt, ls = np.log(t), np.log(s)
    slope = np.gradient(ls, lt)
    white = np.abs(slope + 0.5) <= 0.1
    # the white-noise region starts at the shortest taus: take the first run of slope -1/2
    if not white[:3].any():
        white = np.zeros_like(white)
        white[:3] = True
    first = int(np.argmax(white))
    run_end = first
    while run_end < len(white) and white[run_end]:
        run_end += 1
    N = float(np.exp(np.median(ls[first:run_end] + 0.5 * lt[first:run_end])))
    walk = (np.abs(slope - 0.5) <= 0.15) & (np.arange(len(t)) > run_end)
    K = float(np.exp(np.median(ls[walk] - 0.5 * lt[walk] + 0.5 * np.log(3.0)))) if walk.sum() >= 2 else float("nan")
    return N, K, float(np.min(s) / 0.664)


def overlapping_adev(y: F64, rate: float, taus: F64) -> tuple[F64, F64]:
    """Overlapping Allan deviation of a rate signal ``y`` sampled at ``rate`` [Hz] at the averaging times
    ``taus`` [s] (rounded to whole samples, duplicates dropped): (taus used, deviations).

    IEEE Std 952 / 1554 estimator on the integrated signal ``x``:
    ``sigma^2(tau) = sum_i (x[i+2m] - 2 x[i+m] + x[i])^2 / (2 tau^2 (N - 2m))`` with ``m = tau * rate``.
    (``allantools.oadev`` computes the same; it is not a dependency because it pulls in a documentation
    toolchain, numpydoc and Sphinx, that breaks setuptools' command discovery.)
    """
    x = np.concatenate([[0.0], np.cumsum(np.asarray(y, dtype=np.float64))]) / rate
    n = len(x)
    ms = np.unique(np.clip(np.round(np.asarray(taus, dtype=np.float64) * rate), 1, None).astype(np.int64))
    ms = ms[2 * ms < n]
    devs = np.empty(len(ms))
    for k, m in enumerate(ms):
        d = x[2 * m :] - 2.0 * x[m : n - m] + x[: n - 2 * m]
        devs[k] = np.sqrt(np.sum(d * d) / (2.0 * (m / rate) ** 2 * (n - 2 * m)))
    return ms / rate, devs


def _axes(x: F64, rate: float) -> AllanAxis:
    n = len(x)
    taus = np.logspace(np.log10(2.0 / rate), np.log10(n / rate / 5.0), 40)
    devs, fits = [], []
    t_out: F64 = taus
    for j in range(3):
        t_out, ad = overlapping_adev(np.asarray(x[:, j], dtype=np.float64), rate, taus)
        devs.append(np.asarray(ad, dtype=np.float64))
        fits.append(_fit(t_out, devs[-1]))
    f = np.asarray(fits)
    K = float(np.nanmean(f[:, 1])) if np.any(np.isfinite(f[:, 1])) else float("nan")  # the axes that show it
    return AllanAxis(t_out, np.vstack(devs), float(np.mean(f[:, 0])), K, float(np.mean(f[:, 2])))


def allan_noise(t_s: ArrayLike, gyro: ArrayLike, accel: ArrayLike, *, max_rate_rad_s: float = 0.05) -> AllanResult:
    """Allan-variance noise model of a static recording: t_s (N,) [s], gyro (N,3) [rad/s], accel (N,3) [m/s^2].

    ConfigError when the recording is too short (< 60 s) or clearly not static.
    """
    t = np.asarray(t_s, dtype=np.float64)
    g = np.asarray(gyro, dtype=np.float64)
    a = np.asarray(accel, dtype=np.float64)
    if len(t) < 1000 or g.shape != (len(t), 3) or a.shape != (len(t), 3):
        raise ConfigError(f"imu-noise: need >= 1000 IMU samples with (N,3) gyro and accel, got {len(t)}")
    order = np.argsort(t, kind="stable")
    t, g, a = t[order], g[order], a[order]
    dt = np.diff(t)
    rate = 1.0 / float(np.median(dt))
    seconds = float(t[-1] - t[0])
    if seconds < 60.0:
        raise ConfigError(
            f"imu-noise: the recording is {seconds:.0f} s; record >= 60 s (better 20 min or more for "
            "the bias random walk) with the tablet lying still"
        )
    warnings = []
    gaps = int(np.count_nonzero(dt > 2.5 / rate))
    if gaps:
        warnings.append(f"{gaps} gaps in the IMU stream: the Allan deviation treats it as uniformly sampled")
    moving = float(np.mean(np.linalg.norm(g - np.median(g, axis=0), axis=1) > max_rate_rad_s))
    if moving > 0.01:
        raise ConfigError(
            f"imu-noise: the tablet moved ({moving:.0%} of the samples turn faster than "
            f"{max_rate_rad_s} rad/s): lay it still on a table for the whole recording"
        )
    res = AllanResult(_axes(g, rate), _axes(a, rate), rate, seconds, warnings)
    for name, ax in (("gyro", res.gyro), ("accel", res.accel)):
        if not np.isfinite(ax.random_walk):
            res.warnings.append(
                f"{name} bias random walk not observed ({seconds:.0f} s recording; the +1/2 slope "
                "needs ~20 min or more): keeping the VIO's value"
            )
    return res


def plot_allan(res: AllanResult, path: str | Path) -> Path:
    """Log-log Allan deviation per axis with the fitted white-noise and random-walk lines (PNG)."""
    # Imported here: matplotlib with pyplot takes about 1.4 s to import (measured), and only this function plots.
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    fig, axs = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, (name, a, unit) in zip(axs, (("gyro", res.gyro, "rad/s"), ("accel", res.accel, "m/s²"))):
        for j, c in enumerate("xyz"):
            ax.loglog(a.taus, a.adev[j], label=f"{c}")
        if np.isfinite(a.noise_density):
            ax.loglog(
                a.taus, a.noise_density / np.sqrt(a.taus), "k--", lw=1, label=f"N = {a.noise_density:.3g} {unit}/√Hz"
            )
        if np.isfinite(a.random_walk):
            ax.loglog(a.taus, a.random_walk * np.sqrt(a.taus / 3.0), "k:", lw=1, label=f"K = {a.random_walk:.3g}")
        ax.set_xlabel("τ [s]")
        ax.set_ylabel(f"Allan deviation [{unit}]")
        ax.set_title(name)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
