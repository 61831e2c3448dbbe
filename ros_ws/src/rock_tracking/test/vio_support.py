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
