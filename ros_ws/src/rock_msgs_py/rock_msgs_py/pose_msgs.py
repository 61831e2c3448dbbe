"""ROS messages <-> the 4x4 transforms of :mod:`rock_geometry.pose`: ``geometry_msgs`` poses, ``nav_msgs/Odometry``
and ``builtin_interfaces/Time`` stamps (the conventions are stated once, in :mod:`rock_geometry.pose`).

Functions taking a ``stamp`` accept a ``Time``, an ``int`` (nanoseconds) or ``None`` (zero time).  Bad input
raises :class:`rock_geometry.errors.ConversionError` naming the value.  No rclpy here: only the message classes.
"""

from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from numpy.typing import ArrayLike, NDArray

from rock_geometry.errors import ConversionError
from rock_geometry.pose import check_finite, check_rigid, matrix_to_quat, quat_to_matrix

__all__ = [
    "as_stamp",
    "matrix_to_odometry",
    "matrix_to_pose",
    "matrix_to_pose_cov_stamped",
    "matrix_to_pose_stamped",
    "ns_to_stamp",
    "odometry_to_matrix",
    "pose_cov_stamped_to_matrix",
    "pose_stamped_to_matrix",
    "pose_to_matrix",
    "stamp_to_ns",
]

_NS = 1_000_000_000


# --- stamps -------------------------------------------------------------------
def stamp_to_ns(stamp: Time) -> int:
    """``builtin_interfaces/Time`` -> integer nanoseconds since the epoch of the clock."""
    return int(stamp.sec) * _NS + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    """Integer nanoseconds -> ``builtin_interfaces/Time`` (sec may be negative, nanosec in [0, 1e9))."""
    if isinstance(ns, (float, np.floating)):
        raise ConversionError(f"ns_to_stamp: expected integer nanoseconds, got float {ns!r}; use int(seconds * 1e9)")
    ns = int(ns)
    sec, nsec = divmod(ns, _NS)
    if not -(2**31) <= sec < 2**31:
        raise ConversionError(f"ns_to_stamp: {ns} ns is outside the int32 seconds range of builtin_interfaces/Time")
    return Time(sec=sec, nanosec=nsec)


def as_stamp(stamp: Time | int | None) -> Time:
    """Normalise a stamp argument: ``Time`` as is, ``int`` nanoseconds, ``None`` -> zero time."""
    if stamp is None:
        return Time()
    if isinstance(stamp, Time):
        return stamp
    if isinstance(stamp, (int, np.integer)) and not isinstance(stamp, bool):
        return ns_to_stamp(int(stamp))
    raise ConversionError(
        f"stamp must be builtin_interfaces/Time, int nanoseconds or None, got {type(stamp).__name__} {stamp!r}"
    )


# --- messages --------------------------------------------------------------------------
def matrix_to_pose(T: ArrayLike) -> Pose:
    """4x4 ``T_a_b`` -> ``geometry_msgs/Pose`` (position [m], orientation (x, y, z, w))."""
    M = check_rigid(T, "matrix_to_pose(T)")
    q = matrix_to_quat(M[:3, :3])
    p = Pose()
    p.position.x, p.position.y, p.position.z = (float(v) for v in M[:3, 3])
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = (float(v) for v in q)
    return p


def pose_to_matrix(pose: Pose) -> NDArray[np.float64]:
    """``geometry_msgs/Pose`` -> 4x4.  The quaternion must have norm within 1 % of 1 (then it is normalised)."""
    o, t = pose.orientation, pose.position
    return pose_values_to_matrix((t.x, t.y, t.z), (o.x, o.y, o.z, o.w))


def pose_values_to_matrix(position: ArrayLike, orientation: ArrayLike) -> NDArray[np.float64]:
    """Position (x, y, z) and quaternion (x, y, z, w) -> 4x4, with the checks of :func:`pose_to_matrix`."""
    q = np.array(orientation, dtype=np.float64)
    pos = np.array(position, dtype=np.float64)
    check_finite(np.concatenate([pos, q]), "pose (position, orientation)")
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > 0.01:
        raise ConversionError(
            f"pose orientation quaternion (x, y, z, w) = {q} has norm {n:.6g}, expected 1; "
            "the sender must publish a unit quaternion"
        )
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(q)
    T[:3, 3] = pos
    return T


def matrix_to_pose_stamped(T: ArrayLike, stamp: Time | int | None, frame_id: str) -> PoseStamped:
    """``T_frame_child`` -> ``PoseStamped`` with ``header.frame_id = frame_id``."""
    msg = PoseStamped()
    msg.header.stamp = as_stamp(stamp)
    msg.header.frame_id = frame_id
    msg.pose = matrix_to_pose(T)
    return msg


def pose_stamped_to_matrix(msg: PoseStamped) -> NDArray[np.float64]:
    """``PoseStamped`` -> 4x4 (stamp and frame stay in the message: ``msg.header``)."""
    return pose_to_matrix(msg.pose)


def _cov6(cov: ArrayLike | None, name: str) -> NDArray[np.float64]:
    if cov is None:
        return np.zeros(36)
    C = np.asarray(cov, dtype=np.float64)
    if C.size != 36:
        raise ConversionError(f"{name} must be 6x6 (or 36 values, row-major), got shape {C.shape}")
    C = C.reshape(6, 6)
    check_finite(C, name)
    if float(np.max(np.abs(C - C.T))) > 1e-9 * max(1.0, float(np.max(np.abs(C)))):
        raise ConversionError(f"{name} is not symmetric:\n{np.array2string(C, precision=4)}")
    return C.reshape(36)


def matrix_to_pose_cov_stamped(
    T: ArrayLike, cov6x6: ArrayLike | None, stamp: Time | int | None, frame_id: str
) -> PoseWithCovarianceStamped:
    """``T_frame_child`` + 6x6 covariance -> ``PoseWithCovarianceStamped``.

    Covariance order (x, y, z, rot x, rot y, rot z) [m^2, rad^2], the same order as
    the tangent vector (v, w) of :func:`se3_exp`; ``None`` -> all zeros.
    """
    msg = PoseWithCovarianceStamped()
    msg.header.stamp = as_stamp(stamp)
    msg.header.frame_id = frame_id
    msg.pose.pose = matrix_to_pose(T)
    msg.pose.covariance = _cov6(cov6x6, "pose covariance")
    return msg


def pose_cov_stamped_to_matrix(msg: PoseWithCovarianceStamped) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``PoseWithCovarianceStamped`` -> (T 4x4, covariance 6x6)."""
    T = pose_to_matrix(msg.pose.pose)
    C = np.asarray(msg.pose.covariance, dtype=np.float64).reshape(6, 6).copy()
    check_finite(C, "pose covariance")
    return T, C


def matrix_to_odometry(
    T: ArrayLike,
    stamp: Time | int | None,
    frame_id: str,
    child_frame_id: str,
    cov: ArrayLike | None = None,
    twist: ArrayLike | None = None,
    twist_cov: ArrayLike | None = None,
) -> Odometry:
    """``T_frame_child`` -> ``nav_msgs/Odometry``.

    ``twist``: 6 values (vx, vy, vz [m/s], wx, wy, wz [rad/s]) in ``child_frame_id`` (the
    nav_msgs convention), ``None`` -> zeros.  ``cov`` / ``twist_cov``: 6x6 as in
    :func:`matrix_to_pose_cov_stamped`.
    """
    msg = Odometry()
    msg.header.stamp = as_stamp(stamp)
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    msg.pose.pose = matrix_to_pose(T)
    msg.pose.covariance = _cov6(cov, "odometry pose covariance")
    if twist is not None:
        tw = np.asarray(twist, dtype=np.float64).reshape(-1)
        if tw.shape != (6,):
            raise ConversionError(f"odometry twist must be 6 values (vx, vy, vz, wx, wy, wz), got shape {tw.shape}")
        check_finite(tw, "odometry twist")
        lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
        lin.x, lin.y, lin.z, ang.x, ang.y, ang.z = (float(v) for v in tw)
    msg.twist.covariance = _cov6(twist_cov, "odometry twist covariance")
    return msg


def odometry_to_matrix(msg: Odometry) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``nav_msgs/Odometry`` -> (T 4x4, pose covariance 6x6, twist (6,) in the child frame)."""
    T = pose_to_matrix(msg.pose.pose)
    C = np.asarray(msg.pose.covariance, dtype=np.float64).reshape(6, 6).copy()
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    tw = np.array([lin.x, lin.y, lin.z, ang.x, ang.y, ang.z], dtype=np.float64)
    check_finite(C, "odometry pose covariance")
    check_finite(tw, "odometry twist")
    return T, C, tw
