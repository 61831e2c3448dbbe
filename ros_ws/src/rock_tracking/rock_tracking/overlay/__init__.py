"""AR overlay core (paper §2.6): project map layers onto the camera image; pure (no rclpy).

Public API::

    from rock_tracking.overlay import OverlayConfig, OverlayRenderer, PoseStatus, StampMatcher

    r = OverlayRenderer(camera, OverlayConfig(layers=["planar", "template_edges"]))
    r.set_layer("planar", xyz, values=susceptibility)        # slope frame [m]
    r.set_layer("joint_sets", xyz, values=set_id)            # 0-based set index, -1 none
    r.set_layer("template_edges", segments)                  # (M, 2, 3) or LINE_LIST (2M, 3)
    out = r.render(rgb, T_slope_camera, PoseStatus("EDGE", 0.8, 3.0))
"""

from rock_tracking.overlay.config import LAYER_NAMES, OverlayConfig, OverlayError
from rock_tracking.overlay.renderer import OverlayRenderer, RenderInfo
from rock_tracking.overlay.stamps import Matched, StampMatcher
from rock_tracking.overlay.status import PoseStatus, pose_problem, position_std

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
