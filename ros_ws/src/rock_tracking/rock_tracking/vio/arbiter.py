"""Pose arbitration: one authoritative ``rock/camera_pose`` from the edge tracker and the VIO.

State machine (paper §2.3, fig. 9; DESIGN.md §4 "short horizon, re-anchor on every re-lock"):

- **EDGE** while the edge tracker is TRACKING with a finite, rigid pose: its pose is
  the output and the VIO is re-anchored to it (``reanchor=True``).
- **VIO** when the edge tracker is not TRACKING (LOST / WAITING_FOR_INIT after a lock):
  the VIO pose, which was anchored on the last edge pose, so there is no jump at the loss.
- **NONE** before the first edge lock, more than ``none_after_s`` after the last lock,
  or when the VIO is unusable (failed, or its 1-σ exceeds ``max_position_sigma_m`` /
  ``max_rotation_sigma_deg``): the pose is not trustworthy and the overlay must say so.

At a re-lock (EDGE after VIO / NONE) the correction ``VIO → edge`` is reported as
``jump_m`` / ``jump_deg``.  Non-finite or non-rigid inputs are rejected (counted in
``rejected``) and never reach the output.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from rock_geometry.pose import invert
from rock_msgs_py.contract import POSE_SOURCE_EDGE, POSE_SOURCE_NONE, POSE_SOURCE_VIO, TrackerState
from rock_tracking.vio.kernels import floored_covariance, is_rigid_pose, so3_log

__all__ = ["ArbiterOutput", "EdgeObservation", "PoseArbiter", "VioEstimate", "pose_is_valid"]

F64 = NDArray[np.float64]
TRACKING = TrackerState.TRACKING


def pose_is_valid(T: F64 | None, cov: F64 | None = None) -> bool:
    """True for a finite rigid 4x4 (and, when given, a finite 6x6 covariance with a non-negative diagonal);
    compiled (:func:`~rock_tracking.vio.kernels.is_rigid_pose`: a few µs instead of ~20 per call)."""
    return is_rigid_pose(T, cov)


@dataclass
class EdgeObservation:
    """The edge tracker's result for one frame: ``state`` (WAITING_FOR_INIT / TRACKING / LOST),
    ``T_slope_camera`` (4,4), ``covariance`` (6,6, may be NaN: a floor is used), ``inlier_ratio``."""

    state: str
    T_slope_camera: F64 | None = None
    covariance: F64 | None = None
    inlier_ratio: float = float("nan")


@dataclass
class VioEstimate:
    """The VIO's pose for one frame: ``T_slope_camera`` (4,4), ``covariance`` (6,6) (position [m²],
    rotation [rad²], slope frame), ``ok`` (usable at all) and degraded-input ``flags``."""

    T_slope_camera: F64
    covariance: F64
    ok: bool = True
    flags: list[str] = field(default_factory=list)


@dataclass
class ArbiterOutput:
    """The authoritative pose of one frame.

    ``source`` EDGE / VIO / NONE; ``T_slope_camera`` (4,4) (the best available even for NONE,
    identity if there is none); ``covariance`` (6,6); ``time_since_edge_s`` (inf before the first
    lock); ``relock`` True on the frame the edge tracker takes over again, with the correction
    ``jump_m`` [m] / ``jump_deg`` [deg] (NaN when there was no VIO pose to compare);
    ``reanchor``: the VIO must be re-anchored to this pose; ``reason`` why the source is what it is.
    """

    stamp_ns: int
    source: str
    T_slope_camera: F64
    covariance: F64
    time_since_edge_s: float
    relock: bool = False
    jump_m: float = float("nan")
    jump_deg: float = float("nan")
    reanchor: bool = False
    reason: str = ""
    flags: list[str] = field(default_factory=list)


class PoseArbiter:
    """See the module docstring.

    ``none_after_s`` [s], ``max_position_sigma_m`` [m], ``max_rotation_sigma_deg`` [deg];
    ``edge_cov_floor`` (6,) 1-σ floors (position [m] ×3, rotation [rad] ×3) used for edge poses
    whose covariance is missing or smaller.
    """

    def __init__(
        self,
        none_after_s: float = 12.0,
        max_position_sigma_m: float = 0.5,
        max_rotation_sigma_deg: float = 5.0,
        edge_cov_floor: tuple[float, ...] = (0.005, 0.005, 0.005, 1e-3, 1e-3, 1e-3),
    ) -> None:
        self.none_after_s = float(none_after_s)
        self.max_pos_sigma = float(max_position_sigma_m)
        self.max_rot_sigma = float(np.deg2rad(max_rotation_sigma_deg))
        self.edge_floor = np.asarray(edge_cov_floor, dtype=np.float64) ** 2
        self.source = POSE_SOURCE_NONE
        self.last_edge_ns: int | None = None
        self.last_jump_m = float("nan")
        self.last_jump_deg = float("nan")
        self.rejected = 0
        self.relocks = 0

    def edge_covariance(self, cov: F64 | None) -> F64:
        """The edge covariance symmetrised, with the floor applied (the floor alone when NaN / missing)."""
        return floored_covariance(cov, self.edge_floor)

    def update(self, stamp_ns: int, edge: EdgeObservation | None, vio: VioEstimate | None) -> ArbiterOutput:
        """Arbitrate one frame (see the module docstring)."""
        flags = list(vio.flags) if vio is not None else []
        T_edge: F64 | None = None
        if edge is not None and edge.state == TRACKING:
            if pose_is_valid(edge.T_slope_camera):
                T_edge = np.asarray(edge.T_slope_camera, dtype=np.float64)
            else:
                self.rejected += 1
                flags.append("EDGE_POSE_REJECTED")
        T_vio: F64 | None = None
        cov_vio: F64 | None = None
        if vio is not None and vio.ok:
            if pose_is_valid(vio.T_slope_camera, vio.covariance):
                T_vio, cov_vio = vio.T_slope_camera, vio.covariance
            else:
                self.rejected += 1
                flags.append("VIO_POSE_REJECTED")
        vio_ok = T_vio is not None
        if T_edge is not None and edge is not None:
            T = T_edge
            relock = self.source != POSE_SOURCE_EDGE and self.last_edge_ns is not None
            jump_m = jump_deg = float("nan")
            if relock:
                self.relocks += 1
                if T_vio is not None:
                    D = invert(T_vio) @ T
                    jump_m = float(np.linalg.norm(T[:3, 3] - T_vio[:3, 3]))
                    jump_deg = float(np.rad2deg(np.linalg.norm(so3_log(D[:3, :3]))))
                self.last_jump_m, self.last_jump_deg = jump_m, jump_deg
            self.source = POSE_SOURCE_EDGE
            self.last_edge_ns = int(stamp_ns)
            reason = "edge tracker re-locked" if relock else "edge tracker TRACKING"
            return ArbiterOutput(
                int(stamp_ns),
                POSE_SOURCE_EDGE,
                T,
                self.edge_covariance(edge.covariance),
                0.0,
                relock,
                jump_m,
                jump_deg,
                True,
                reason,
                flags,
            )
        since = float("inf") if self.last_edge_ns is None else (int(stamp_ns) - self.last_edge_ns) * 1e-9
        T_out = np.eye(4)
        cov_out = np.eye(6) * 1e6
        if T_vio is not None and cov_vio is not None:
            T_out, cov_out = T_vio, cov_vio
        if self.last_edge_ns is None:
            source, reason = POSE_SOURCE_NONE, "waiting for the first edge lock"
        elif not vio_ok:
            source, reason = POSE_SOURCE_NONE, "edge tracker not tracking and no usable VIO pose"
        elif since > self.none_after_s:
            source, reason = (
                POSE_SOURCE_NONE,
                f"{since:.1f} s since the last edge lock > none_after_s {self.none_after_s:g} s",
            )
        elif self.source == POSE_SOURCE_NONE:
            source, reason = POSE_SOURCE_NONE, "VIO not trusted again until the edge tracker re-locks"
        else:
            sp = float(np.sqrt(max(np.max(np.diag(cov_out)[:3]), 0.0)))
            sr = float(np.sqrt(max(np.max(np.diag(cov_out)[3:]), 0.0)))
            if sp > self.max_pos_sigma or sr > self.max_rot_sigma:
                source = POSE_SOURCE_NONE
                reason = f"VIO 1-sigma {sp:.2f} m / {np.rad2deg(sr):.1f} deg above the limits"
            else:
                source, reason = POSE_SOURCE_VIO, "edge tracker not tracking: VIO"
        self.source = source
        return ArbiterOutput(int(stamp_ns), source, T_out, cov_out, since, reason=reason, flags=flags)
