"""The RockAR TF tree as plain data (no rclpy, no message packages): what ``tf_publisher`` publishes and
what a recording gets when ``tf2_msgs`` is missing (docs/tf.md).

Frames are those of :mod:`rock_msgs_py.contract` (REP 103: metres, right-handed; ``camera_optical`` z
forward, x right, y down).  A :class:`FrameTransform` ``parent -> child`` is the pose of ``child`` in
``parent`` — it maps child coordinates into the parent frame, like ``geometry_msgs/TransformStamped``
(``header.frame_id`` = parent, ``child_frame_id`` = child) and like RockAR's ``T_parent_child``:

- ``survey -> slope``: the translation by the georeference ``origin`` subtracted on load (static);
- ``camera_optical -> imu``: ``T_camera_imu``, the IMU mounting from the calibration (static);
- ``slope -> camera_optical``: ``T_slope_camera``, the camera pose (``rock/camera_pose``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from rock_geometry.errors import ConfigError
from rock_geometry.pose import matrix_to_quat, quat_to_matrix
from rock_msgs_py import contract as C

TF_MSGTYPE = "tf2_msgs/msg/TFMessage"


@dataclass(frozen=True)
class FrameTransform:
    """``parent -> child``: translation [m] (x, y, z) and rotation quaternion (x, y, z, w), child in parent."""

    parent: str
    child: str
    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]

    def matrix(self) -> np.ndarray:
        """The 4x4 ``T_parent_child``."""
        T = np.eye(4)
        T[:3, :3] = quat_to_matrix(self.rotation)
        T[:3, 3] = self.translation
        return T


def from_matrix(parent: str, child: str, T: ArrayLike, *, what: str = "transform") -> FrameTransform:
    """A :class:`FrameTransform` from a rigid 4x4 ``T_parent_child``; :class:`ConfigError` naming ``what``
    when it is not 16 finite numbers with an orthonormal, right-handed rotation."""
    M = np.asarray(T, dtype=np.float64)
    if M.size != 16:
        raise ConfigError(f"{what}: needs 16 numbers (row-major 4x4), got {M.size}")
    M = M.reshape(4, 4)
    if not np.all(np.isfinite(M)):
        raise ConfigError(f"{what}: has non-finite values")
    R = M[:3, :3]
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0 or np.abs(M[3] - [0, 0, 0, 1]).max() > 1e-9:
        raise ConfigError(f"{what}: is not a rigid transform (orthonormal right-handed rotation, last row 0 0 0 1)")
    q = matrix_to_quat(R)  # w >= 0
    return FrameTransform(parent, child, tuple(float(v) for v in M[:3, 3]), tuple(float(v) for v in q))  # type: ignore[arg-type]


def survey_to_slope(origin: ArrayLike) -> FrameTransform:
    """``survey -> slope``: the georeference ``origin`` [m] (slope = survey - origin, no rotation)."""
    o = np.asarray(origin, dtype=np.float64).ravel()
    if o.shape != (3,) or not np.all(np.isfinite(o)):
        raise ConfigError(f"survey origin must be 3 finite numbers [m], got {o.tolist()}")
    return FrameTransform(C.FRAME_SURVEY, C.FRAME_SLOPE, (float(o[0]), float(o[1]), float(o[2])), (0.0, 0.0, 0.0, 1.0))


def camera_to_imu(T_camera_imu: ArrayLike) -> FrameTransform:
    """``camera_optical -> imu`` from the calibration's ``T_camera_imu`` (IMU coordinates -> camera_optical)."""
    return from_matrix(C.FRAME_CAMERA, C.FRAME_IMU, T_camera_imu, what="T_camera_imu")


def origin_from_template(path: str | Path) -> np.ndarray:
    """The georeference ``origin`` [m] recorded in a ``template.json`` (format_version 1)."""
    p = Path(path).expanduser()
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{p}: cannot read the template for its origin ({exc}); set template_path or origin") from exc
    if not isinstance(data, dict) or data.get("format_version") != 1:
        raise ConfigError(f"{p}: not a template.json of format_version 1 (got {data.get('format_version')!r})")
    origin = data.get("origin", [0.0, 0.0, 0.0])
    try:
        return survey_to_slope(origin).matrix()[:3, 3]
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from exc


def pose_transform(
    frame_id: str, position: tuple[float, float, float], orientation: tuple[float, float, float, float]
) -> FrameTransform | None:
    """``frame_id -> camera_optical`` from a camera pose (position [m], quaternion x y z w) copied as is, so
    /tf equals the pose topic exactly; None when a value is not finite or the quaternion is not unit
    (|q| off by more than 1e-6)."""
    values = (*position, *orientation)
    if not all(math.isfinite(v) for v in values):
        return None
    if abs(math.sqrt(sum(v * v for v in orientation)) - 1.0) > 1e-6:
        return None
    return FrameTransform(frame_id or C.FRAME_SLOPE, C.FRAME_CAMERA, tuple(position), tuple(orientation))  # type: ignore[arg-type]


def tf_message_cdr(transforms: list[tuple[int, FrameTransform]]) -> bytes:
    """A ``tf2_msgs/msg/TFMessage`` as CDR bytes from (stamp [ns], transform) pairs, serialized with rosbags'
    Jazzy typestore: how recordings get /tf and /tf_static where ``tf2_msgs`` is not built."""
    # lazy: only the recorder's fallback needs rosbags; the tf publisher imports this module for the frames
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    T = store.types
    items: list[Any] = []
    for stamp_ns, tr in transforms:
        sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
        items.append(
            T["geometry_msgs/msg/TransformStamped"](
                header=T["std_msgs/msg/Header"](
                    stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=tr.parent
                ),
                child_frame_id=tr.child,
                transform=T["geometry_msgs/msg/Transform"](
                    translation=T["geometry_msgs/msg/Vector3"](
                        x=tr.translation[0], y=tr.translation[1], z=tr.translation[2]
                    ),
                    rotation=T["geometry_msgs/msg/Quaternion"](
                        x=tr.rotation[0], y=tr.rotation[1], z=tr.rotation[2], w=tr.rotation[3]
                    ),
                ),
            )
        )
    return bytes(store.serialize_cdr(T[TF_MSGTYPE](transforms=items), TF_MSGTYPE))
