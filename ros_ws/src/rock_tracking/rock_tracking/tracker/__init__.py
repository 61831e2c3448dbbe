"""Model-based edge tracker core (paper §2.3; ViSP mbt-like split), no rclpy.

- :mod:`.projection`: template edges -> visible sites (back-face culling, occlusion, clipping)
- :mod:`.moving_edges`: 1-D oriented-gradient search along site normals, site states
- :mod:`.robust`: point-to-line residuals, se(3) Jacobians, IRLS Tukey Gauss–Newton
- :mod:`.tracker`: coarse-to-fine loop, inlier ratio -> :class:`Measurement`
- :mod:`.supervisor`: WAITING_FOR_INIT / TRACKING / LOST over measurements (pure)
"""

from rock_msgs_py.contract import TrackerState
from rock_tracking.tracker.config import TrackerConfig
from rock_tracking.tracker.moving_edges import SiteState
from rock_tracking.tracker.projection import TemplateError, TrackerModel, load_tracker_model
from rock_tracking.tracker.supervisor import Measurement, TrackerSupervisor, pose_delta
from rock_tracking.tracker.tracker import EdgeTracker, TrackResult

__all__ = [
    "EdgeTracker",
    "Measurement",
    "SiteState",
    "TemplateError",
    "TrackResult",
    "TrackerConfig",
    "TrackerModel",
    "TrackerState",
    "TrackerSupervisor",
    "load_tracker_model",
    "pose_delta",
]
