"""Figures: the stereonet (paper fig. 5) and a 3-D view of the segmented cloud (paper fig. 6).

The stereonet uses ``mplstereonet`` (lower hemisphere, equal-area by default, equal-angle on request):
poles of a seeded random subsample of the coplanar points, filled contours of **this pipeline's** axial
spherical KDE (so the figure shows the density the sets were picked from, in multiples of uniform
density), the mean great circle and pole of every set, labelled J1…Jn.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

with warnings.catch_warnings():
    warnings.simplefilter("ignore", PendingDeprecationWarning)  # mplstereonet overrides Axes.cla
    import mplstereonet  # noqa: F401  (registers the projections)
from mplstereonet import stereonet_math as smath

from rock_susceptibility.discontinuities.colours import NONE_COLOUR, set_colours
from rock_susceptibility.discontinuities.pipeline import DiscontinuityResult
from rock_susceptibility.orientation import normal_to_dip_dipdir, trend_plunge_to_vector


def _strike_dip(dip: NDArray[Any], dd: NDArray[Any]) -> tuple[NDArray[np.float64], NDArray[Any]]:
    return np.mod(np.asarray(dd) - 90.0, 360.0), np.asarray(dip)


def plot_stereonet(
    result: DiscontinuityResult, path: str | Path, *, equal_angle: bool = False, max_poles: int = 4000, seed: int = 0
) -> None:
    """Write the stereonet PNG of ``result`` to ``path``."""
    proj = "equal_angle_stereonet" if equal_angle else "equal_area_stereonet"
    fig = plt.figure(figsize=(7.5, 7.5), dpi=110)
    ax: Any = fig.add_subplot(111, projection=proj)
    # density on a lon/lat grid of the projection
    lon = np.linspace(-np.pi / 2, np.pi / 2, 121)
    lat = np.linspace(-np.pi / 2, np.pi / 2, 121)
    glon, glat = np.meshgrid(lon, lat)
    plunge, bearing = smath.geographic2plunge_bearing(glon.ravel(), glat.ravel())
    vec = trend_plunge_to_vector(bearing, plunge)
    dens = result.detection.binned.density(vec, result.config.kde_kappa).reshape(glon.shape)
    cf = ax.contourf(glon, glat, dens, levels=12, cmap="viridis", alpha=0.85)
    fig.colorbar(cf, ax=ax, shrink=0.6, pad=0.08, label="pole density [multiples of uniform]")
    cop = np.flatnonzero(result.local.coplanar)
    rng = np.random.default_rng(seed)
    if len(cop) > max_poles:
        cop = np.sort(rng.choice(cop, max_poles, replace=False))
    strike, dip = _strike_dip(result.local.dip_deg[cop], result.local.dip_direction_deg[cop])
    ax.pole(strike, dip, "k.", markersize=1.0, alpha=0.35)
    cols = set_colours(len(result.joint_sets)) / 255.0
    for i, s in enumerate(result.joint_sets):
        st, dp = _strike_dip(np.array([s.dip_deg]), np.array([s.dip_direction_deg]))
        ax.plane(st, dp, color=cols[i], linewidth=1.8)
        ax.pole(st, dp, marker="o", color=cols[i], markeredgecolor="k", markersize=7)
        plon, plat = smath.pole(st, dp)
        ax.annotate(
            s.id,
            xy=(float(plon[0]), float(plat[0])),
            xytext=(6, 6),
            textcoords="offset points",
            fontsize=11,
            fontweight="bold",
            color="w",
            bbox={"boxstyle": "round,pad=0.15", "fc": cols[i], "ec": "k", "lw": 0.5},
        )
    if result.detection.slope_face is not None:
        fd, fa = normal_to_dip_dipdir(result.detection.slope_face)
        st, dp = _strike_dip(np.array([fd]), np.array([fa]))
        ax.pole(st, dp, marker="s", color="w", markeredgecolor="k", markersize=7)
        plon, plat = smath.pole(st, dp)
        ax.annotate(
            "slope face",
            xy=(float(plon[0]), float(plat[0])),
            xytext=(6, -12),
            textcoords="offset points",
            fontsize=9,
            color="k",
            bbox={"boxstyle": "round,pad=0.15", "fc": "w", "ec": "k", "lw": 0.5},
        )
    ax.grid(True, alpha=0.3)
    kind = "equal-angle" if equal_angle else "equal-area"
    ax.set_title(f"Poles, density and joint sets ({kind}, lower hemisphere)\n", fontsize=10)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)


def plot_segmented_3d(result: DiscontinuityResult, path: str | Path, *, max_points: int = 60000, seed: int = 0) -> None:
    """Write a 3-D scatter view of the cloud coloured by joint set (grey = none) to ``path``."""
    xyz = result.cloud.xyz
    n = len(xyz)
    rng = np.random.default_rng(seed)
    idx = np.sort(rng.choice(n, max_points, replace=False)) if n > max_points else np.arange(n)
    cols = set_colours(len(result.joint_sets)).astype(float) / 255.0
    lab = result.set_labels[idx]
    c = np.tile(np.array(NONE_COLOUR, dtype=float) / 255.0, (len(idx), 1))
    if len(cols):
        c[lab >= 0] = cols[lab[lab >= 0]]
    fig = plt.figure(figsize=(9, 7), dpi=110)
    ax = fig.add_subplot(111, projection="3d")
    p = xyz[idx]
    ax.scatter(p[:, 0], p[:, 1], p[:, 2], c=c, s=0.6, linewidths=0, depthshade=False)
    ext = np.ptp(p, axis=0)
    ax.set_box_aspect(np.maximum(ext, 1e-3 * max(ext.max(), 1e-9)))
    if len(p):
        # look at the slope from outside: azimuth opposite to the mean outward horizontal normal
        mean_n = result.local.normal[idx].astype(float).mean(axis=0)
        az = np.degrees(np.arctan2(mean_n[1], mean_n[0]))
        ax.view_init(elev=20, azim=az)
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.set_zlabel("z up [m]")
    for i, s in enumerate(result.joint_sets):
        ax.scatter([], [], [], color=cols[i], label=f"{s.id} {s.dip_deg:.0f}/{s.dip_direction_deg:03.0f}")
    ax.scatter([], [], [], color=np.array(NONE_COLOUR) / 255.0, label="none")
    ax.legend(loc="upper left", fontsize=8, markerscale=4)
    ax.set_title("Segmented point cloud (colour = joint set)")
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
