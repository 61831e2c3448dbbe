"""VIO fallback and pose arbitration (paper §2.3 fig. 9, conclusion 3; issue 8), no rclpy.

- :mod:`.imu`: IMU buffer, gyro integration between frames
- :mod:`.frontend`: gyro-aided KLT feature tracking
- :mod:`.landmarks`: landmark map in the slope frame (triangulated from edge or VIO poses)
- :mod:`.pnp`: PnP RANSAC + LM refinement with covariance
- :mod:`.filter`: small error-state EKF (rotation, position, velocity)
- :mod:`.estimator`: the VIO tying them together
- :mod:`.arbiter`: EDGE / VIO / NONE pose arbitration, re-lock jumps
- :mod:`.pipeline`: :class:`VioFallback` = VIO + arbiter (used by the node and ``rockar eval vio``)
- :mod:`.sync`: the edge tracker's pose + status joined per frame stamp, the clock-jump restart policy
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from rock_geometry.lazy import lazy_names

if TYPE_CHECKING:
    from rock_tracking.vio.arbiter import ArbiterOutput, EdgeObservation, PoseArbiter, VioEstimate, pose_is_valid
    from rock_tracking.vio.config import VioConfig
    from rock_tracking.vio.estimator import FrameStats, VisualInertialOdometry
    from rock_tracking.vio.pipeline import FallbackOutput, VioFallback

#: public name -> its module, imported on first use (PEP 562): ``import rock_tracking.vio.config`` (the tf
#: publisher's) then loads no estimator, OpenCV or numba
_LAZY = {
    "ArbiterOutput": ".arbiter",
    "EdgeObservation": ".arbiter",
    "PoseArbiter": ".arbiter",
    "VioEstimate": ".arbiter",
    "pose_is_valid": ".arbiter",
    "VioConfig": ".config",
    "FrameStats": ".estimator",
    "VisualInertialOdometry": ".estimator",
    "FallbackOutput": ".pipeline",
    "VioFallback": ".pipeline",
}


__getattr__ = lazy_names(__name__, _LAZY, globals())


__all__ = [
    "ArbiterOutput",
    "EdgeObservation",
    "FallbackOutput",
    "FrameStats",
    "PoseArbiter",
    "VioConfig",
    "VioEstimate",
    "VioFallback",
    "VisualInertialOdometry",
    "pose_is_valid",
]
