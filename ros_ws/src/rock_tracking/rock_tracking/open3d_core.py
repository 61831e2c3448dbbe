"""Open3D for the graph's ray casting (the VIO's site mesh, the tracker's occlusion), without its web drawing.

``import open3d`` runs ``open3d.visualization``, whose ``draw_plotly`` imports plotly and Dash: about 720
modules that no node uses. Measured on the 2-core VM (open3d 0.20): ``import open3d`` took 1.15 s of CPU and
254 MB of RSS with them, 0.58 s and 206 MB without. Importing Open3D through this module (``from
rock_tracking.open3d_core import open3d as o3d``) puts a stand-in for ``open3d.visualization.draw_plotly``
in ``sys.modules`` first, whose functions raise :class:`RuntimeError`; everything else of Open3D is the
real one. When Open3D was already imported (e.g. by the survey preparation in the same process) it is used
as it is.

Pure (no rclpy).
"""

from __future__ import annotations

import sys
import types
from typing import Any, NoReturn

PLOTLY_MODULE = "open3d.visualization.draw_plotly"


def _unavailable(*_args: Any, **_kwargs: Any) -> NoReturn:
    raise RuntimeError(
        f"{PLOTLY_MODULE} is not loaded in this process (rock_tracking.open3d_core skips plotly / Dash); "
        "draw with Open3D in a process that imports open3d before rock_tracking.open3d_core"
    )


if "open3d" not in sys.modules and PLOTLY_MODULE not in sys.modules:
    _stub = types.ModuleType(PLOTLY_MODULE, "Stand-in for Open3D's plotly drawing (rock_tracking.open3d_core).")
    for _name in ("get_plotly_fig", "draw_plotly", "draw_plotly_server"):
        setattr(_stub, _name, _unavailable)
    sys.modules[PLOTLY_MODULE] = _stub

import open3d  # noqa: E402  (after the stand-in, on purpose)

__all__ = ["PLOTLY_MODULE", "open3d"]
