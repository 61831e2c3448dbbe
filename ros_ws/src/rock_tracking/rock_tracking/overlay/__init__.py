"""AR overlay core (paper §2.6): project map layers onto the camera image; pure (no rclpy).

Public API::

    from rock_tracking.overlay import OverlayConfig, OverlayRenderer, PoseStatus, StampMatcher

    r = OverlayRenderer(camera, OverlayConfig(layers=["planar", "template_edges"]))
    r.set_layer("planar", xyz, values=susceptibility)        # slope frame [m]
    r.set_layer("joint_sets", xyz, values=set_id)            # 0-based set index, -1 none
    r.set_layer("template_edges", segments)                  # (M, 2, 3) or LINE_LIST (2M, 3)
    out = r.render(rgb, T_slope_camera, PoseStatus("EDGE", 0.8, 3.0))

The names resolve on first use (PEP 562): the field view, which needs only :mod:`.legend`'s colours, then
loads no renderer and no numba / LLVM (94 MB resident in its process, measured).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from rock_geometry.lazy import lazy_names

if TYPE_CHECKING:
    from rock_tracking.overlay.config import LAYER_NAMES, OverlayConfig, OverlayError
    from rock_tracking.overlay.renderer import OverlayRenderer, RenderInfo
    from rock_tracking.overlay.stamps import Matched, StampMatcher
    from rock_tracking.overlay.status import PoseStatus, pose_problem, position_std

#: public name -> its submodule, imported on first use
_LAZY = {
    "LAYER_NAMES": ".config",
    "OverlayConfig": ".config",
    "OverlayError": ".config",
    "OverlayRenderer": ".renderer",
    "RenderInfo": ".renderer",
    "Matched": ".stamps",
    "StampMatcher": ".stamps",
    "PoseStatus": ".status",
    "pose_problem": ".status",
    "position_std": ".status",
}


__getattr__ = lazy_names(__name__, _LAZY, globals())


__all__ = [
    "LAYER_NAMES",
    "Matched",
    "OverlayConfig",
    "OverlayError",
    "OverlayRenderer",
    "PoseStatus",
    "RenderInfo",
    "StampMatcher",
    "pose_problem",
    "position_std",
]
