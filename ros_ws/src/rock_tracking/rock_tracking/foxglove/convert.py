"""Arrays -> Foxglove SDK messages (pure: no rclpy, no ROS message types).

Frames are the contract's (:mod:`rock_msgs_py.contract`); poses are 4x4 ``T_parent_child`` matrices
(``T_slope_camera`` maps camera coordinates into the slope frame); stamps are integer nanoseconds.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from foxglove.messages import (
    Color,
    CompressedImage,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    LinePrimitiveLineType,
    PackedElementField,
    PackedElementFieldNumericType,
    Point3,
    PointCloud,
    Pose,
    PoseInFrame,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    Timestamp,
    Vector3,
)
from numpy.typing import ArrayLike, NDArray

from rock_geometry.errors import ConversionError
from rock_geometry.pose import check_rigid, matrix_to_quat, quat_to_matrix

_NUMERIC = {
    np.dtype(np.uint8): PackedElementFieldNumericType.Uint8,
    np.dtype(np.int8): PackedElementFieldNumericType.Int8,
    np.dtype(np.uint16): PackedElementFieldNumericType.Uint16,
    np.dtype(np.int16): PackedElementFieldNumericType.Int16,
    np.dtype(np.uint32): PackedElementFieldNumericType.Uint32,
    np.dtype(np.int32): PackedElementFieldNumericType.Int32,
    np.dtype(np.float32): PackedElementFieldNumericType.Float32,
    np.dtype(np.float64): PackedElementFieldNumericType.Float64,
}


def timestamp(stamp_ns: int) -> Timestamp:
    """Integer nanoseconds -> Foxglove ``Timestamp``."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return Timestamp(sec=sec, nsec=nsec)


def _parts(T: ArrayLike, name: str) -> tuple[Vector3, Quaternion]:
    M = check_rigid(T, name)
    q = matrix_to_quat(M[:3, :3])  # (x, y, z, w) like ROS
    return (
        Vector3(x=float(M[0, 3]), y=float(M[1, 3]), z=float(M[2, 3])),
        Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
    )


def _pose(T: ArrayLike, name: str) -> Pose:
    t, q = _parts(T, name)
    return Pose(position=t, orientation=q)


def pose_in_frame(T_frame_child: ArrayLike, stamp_ns: int, frame_id: str) -> PoseInFrame:
    """A pose in ``frame_id`` (e.g. ``T_slope_camera`` in ``slope``); raises ``ConversionError`` if not rigid."""
    return PoseInFrame(timestamp=timestamp(stamp_ns), frame_id=frame_id, pose=_pose(T_frame_child, "pose"))


def frame_transform(T_parent_child: ArrayLike, stamp_ns: int, parent: str, child: str) -> FrameTransform:
    """``T_parent_child`` as a Foxglove ``FrameTransform`` (the child frame's pose in the parent)."""
    t, q = _parts(T_parent_child, f"T_{parent}_{child}")
    return FrameTransform(
        timestamp=timestamp(stamp_ns), parent_frame_id=parent, child_frame_id=child, translation=t, rotation=q
    )


def frame_transforms(transforms: list[tuple[str, str, NDArray[np.float64]]], stamp_ns: int) -> FrameTransforms:
    """``[(parent, child, T_parent_child), ...]`` -> one ``FrameTransforms`` message stamped ``stamp_ns``."""
    return FrameTransforms(transforms=[frame_transform(T, stamp_ns, p, c) for p, c, T in transforms])


def check_rigid_from_parts(translation: ArrayLike, quat_xyzw: ArrayLike) -> NDArray[np.float64]:
    """``T`` from a translation [m] and a unit quaternion (x, y, z, w); ``ConversionError`` if not finite / unit."""
    t = np.asarray(translation, dtype=np.float64).reshape(-1)
    q = np.asarray(quat_xyzw, dtype=np.float64).reshape(-1)
    if t.shape != (3,) or q.shape != (4,) or not (np.all(np.isfinite(t)) and np.all(np.isfinite(q))):
        raise ConversionError(f"transform must be 3 + 4 finite numbers, got {translation!r} {quat_xyzw!r}")
    if abs(np.linalg.norm(q) - 1.0) > 1e-3:
        raise ConversionError(f"rotation quaternion {q.tolist()} is not unit length (|q| = {np.linalg.norm(q):.4f})")
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(q / np.linalg.norm(q))
    T[:3, 3] = t
    return T


def survey_transform(origin: ArrayLike) -> NDArray[np.float64]:
    """``T_survey_slope`` for a slope frame whose origin sits at ``origin`` (survey coordinates, float64 [m]).

    The slope frame is the survey frame shifted by ``origin`` (no rotation): ``p_survey = p_slope + origin``.
    """
    o = np.asarray(origin, dtype=np.float64).reshape(-1)
    if o.shape != (3,) or not np.all(np.isfinite(o)):
        raise ConversionError(f"survey origin must be 3 finite numbers [m], got {origin!r}")
    T = np.eye(4)
    T[:3, 3] = o
    return T


def compressed_image(data: bytes, stamp_ns: int, frame_id: str, fmt: str = "jpeg") -> CompressedImage:
    """Already-compressed bytes -> Foxglove ``CompressedImage``.

    ``fmt``: ``"jpeg"``, ``"png"`` or an image_transport format string (``"rgb8; jpeg compressed bgr8"``:
    the codec is the word before ``compressed``).
    """
    key = fmt.lower()
    if "compressed" in key:
        key = key.split("compressed")[0].replace(";", " ").split()[-1]
    if key not in ("jpeg", "png", "webp"):
        raise ConversionError(f"compressed image format {fmt!r} is not jpeg, png or webp")
    return CompressedImage(timestamp=timestamp(stamp_ns), frame_id=frame_id, data=bytes(data), format=key)


def point_cloud(layer: dict[str, NDArray[Any]], stamp_ns: int, frame_id: str) -> PointCloud:
    """A map layer (``msg_to_map_cloud`` layout) -> Foxglove ``PointCloud``.

    ``layer``: ``xyz`` (N, 3) [m], optional ``rgb`` (N, 3) uint8 — sent as ``red``, ``green``, ``blue``,
    ``alpha`` fields, which Foxglove shows in its "RGBA (separate fields)" colour mode — and any other
    (N,) numeric field (``set_id``, ``susceptibility``), kept under its own name for "colour by field".
    """
    xyz = np.asarray(layer.get("xyz"))
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise ConversionError(f"map layer xyz must be (N, 3), got {xyz.shape}")
    n = xyz.shape[0]
    names: list[tuple[str, np.dtype[Any]]] = [("x", np.dtype(np.float32)), ("y", np.dtype(np.float32))]
    names.append(("z", np.dtype(np.float32)))
    rgb = layer.get("rgb")
    if rgb is not None:
        rgb = np.asarray(rgb)
        if rgb.shape != (n, 3) or rgb.dtype != np.uint8:
            raise ConversionError(f"map layer rgb must be ({n}, 3) uint8, got {rgb.shape} {rgb.dtype}")
        names += [(c, np.dtype(np.uint8)) for c in ("red", "green", "blue", "alpha")]
    extras: dict[str, NDArray[Any]] = {}
    for key, values in layer.items():
        if key in ("xyz", "rgb"):
            continue
        v = np.asarray(values)
        if v.shape != (n,):
            continue  # count > 1 fields have no Foxglove equivalent
        if v.dtype not in _NUMERIC:
            v = v.astype(np.float32)
        extras[key] = v
        names.append((key, v.dtype))
    dt = np.dtype({"names": [k for k, _ in names], "formats": [d for _, d in names]})  # packed, no padding
    rec = np.empty(n, dtype=dt)
    for i, c in enumerate("xyz"):
        rec[c] = xyz[:, i]
    if rgb is not None:
        rec["red"], rec["green"], rec["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
        rec["alpha"] = 255
    for key, v in extras.items():
        rec[key] = v
    fields = [
        PackedElementField(name=k, offset=int(dt.fields[k][1]), type=_NUMERIC[d])  # type: ignore[index]
        for k, d in names
    ]
    return PointCloud(
        timestamp=timestamp(stamp_ns),
        frame_id=frame_id,
        pose=_pose(np.eye(4), "cloud pose"),
        point_stride=dt.itemsize,
        fields=fields,
        data=rec.tobytes(),
    )


def scene_lines(
    segments: ArrayLike,
    stamp_ns: int,
    frame_id: str,
    entity_id: str = "template_edges",
    rgba: tuple[float, float, float, float] = (0.0, 1.0, 1.0, 1.0),
    thickness_px: float = 2.0,
) -> SceneUpdate:
    """Line segments ``(M, 2, 3)`` [m] (a Marker LINE_LIST's point pairs) -> one ``SceneUpdate`` entity.

    Drawn as a Foxglove ``LinePrimitive`` of type LINE_LIST, ``thickness_px`` wide on screen.
    """
    S = np.asarray(segments, dtype=np.float64)
    if S.size == 0:
        S = S.reshape(0, 2, 3)
    if S.ndim != 3 or S.shape[1:] != (2, 3):
        raise ConversionError(f"scene line segments must be (M, 2, 3), got {S.shape}")
    pts = [Point3(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in S.reshape(-1, 3)]
    line = LinePrimitive(
        type=LinePrimitiveLineType.LineList,
        pose=_pose(np.eye(4), "line pose"),
        thickness=float(thickness_px),
        scale_invariant=True,
        points=pts,
        color=Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
    )
    entity = SceneEntity(timestamp=timestamp(stamp_ns), frame_id=frame_id, id=entity_id, lines=[line])
    return SceneUpdate(entities=[entity])
