"""The small seeded look-away session the VIO replay tests share: a 15 x 12 m DFN site (seed 7),
rendered at 160x120 (a quarter of its 640x480 camera) for 12.5 s, with the site mesh for ray casting."""

from __future__ import annotations

from functools import cache
from typing import Any

import numpy as np

from rock_geometry.camera import PinholeCamera
from rock_tracking.vio.geometry import SiteGeometry
from rock_tracking.vio.replay import ReplayFrame, render_session


@cache
def _site() -> Any:
    """The DFN site (up to a minute to build on a busy machine), built once per test process (read only)."""
    from rock_sim.dfn import default_dfn_spec, generate_dfn_site

    return generate_dfn_site(
        default_dfn_spec(7, width_m=15.0, height_m=12.0, point_spacing_m=0.1, texel_m=0.02, make_cloud=False)
    )


def small_look_away(seed: int) -> tuple[Any, list[ReplayFrame], SiteGeometry]:
    """(session, rendered frames, site geometry) of a look-away walk with trajectory / IMU seed ``seed``."""
    from rock_sim.session import SessionConfig, SyntheticSession
    from rock_susceptibility.template.render import SiteRenderer

    site = _site()
    ren = SiteRenderer.from_site(site)
    cam = PinholeCamera(640, 480, np.asarray(site.camera_K, dtype=np.float64), np.zeros(5)).scaled(0.25)

    def render(K, width, height, T, **kw):
        return ren.render(K, width, height, T, **kw).rgb

    sess = SyntheticSession(
        render,
        cam,
        np.asarray(site.T_slope_camera_init),
        SessionConfig(scenario="look_away", seconds=12.5, seed=seed),
        tir_corners=np.asarray(site.tir_corners),
    )
    geometry = SiteGeometry(site.vertices, site.faces, ground_z=float(ren.ground_z))
    return sess, render_session(sess), geometry


def replay_small(sess: Any, frames: list[ReplayFrame], geometry: SiteGeometry | None, **config: Any) -> list[Any]:
    """Replay a :func:`small_look_away` session through the fallback with the oracle edge (seed 3) and the
    look-away tests' VIO settings (160x120 front end, the sim calibration given); ``config``: more
    :class:`VioConfig` fields."""
    from rock_sim.imu import sim_calibration
    from rock_tracking.vio import VioConfig
    from rock_tracking.vio.replay import OracleEdgeSource, replay

    imu = sess.imu()
    cfg = VioConfig(
        process_scale=1.0, klt_window_px=15, feature_min_distance_px=8.0, none_after_s=15.0, **config
    ).with_calibration(sim_calibration())
    return replay(
        sess.camera, frames, sess.imu_stamps_ns(), imu.gyro, imu.accel, OracleEdgeSource(seed=3), cfg, geometry=geometry
    )
