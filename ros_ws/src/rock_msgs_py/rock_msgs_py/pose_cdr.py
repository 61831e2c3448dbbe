"""Poses, odometry and diagnostics straight to their serialized (CDR) bytes, for ``Publisher.publish(bytes)``.

A node that publishes a pose, an odometry and a status every camera frame spends most of that time in rclpy
building the messages (Python objects, their field checks, the covariance arrays) and converting them to C
(~0.1-0.2 ms each on the 2-core tablet VM, ``docs/bench/vio_profile.md``).  These functions write the same
bytes that ``rclpy.serialization.serialize_message`` gives for the message :mod:`rock_msgs_py.pose_msgs`
builds (little-endian XCDR1, what rmw_fastrtps writes; the tests compare them byte for byte), with the
same checks: a rigid, finite transform (:func:`rock_geometry.pose.check_rigid`), a finite symmetric 6x6
covariance; bad input raises :class:`~rock_geometry.errors.ConversionError`.

Offsets are aligned relative to the payload, which follows the 4-byte encapsulation header.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rock_geometry.errors import ConversionError
from rock_geometry.pose import RIGID_TOL, check_finite, check_rigid, matrix_to_quat

__all__ = [
    "StatusCdr",
    "diagnostic_array_cdr",
    "odometry_cdr",
    "pose_cdr_fields",
    "pose_cov_stamped_cdr",
    "pose_cov_stamped_from_cdr",
]

_CDR_LE = b"\x00\x01\x00\x00"
_U32 = struct.Struct("<I")
_POSE = struct.Struct("<7d")
_ZEROS_42 = bytes(8 * 42)  # an all-zero twist (6) and twist covariance (36)
_PAD = (b"", b"\x00", b"\x00\x00", b"\x00\x00\x00")


class _Writer:
    """Little-endian CDR into a bytearray (positions relative to the payload)."""

    def __init__(self) -> None:
        self.buf = bytearray(_CDR_LE)

    def align(self, n: int) -> None:
        self.buf += b"\x00" * (-(len(self.buf) - 4) % n)

    def u32(self, v: int) -> None:
        self.align(4)
        self.buf += _U32.pack(v)

    def string(self, s: str) -> None:
        self.strings((s,))

    def strings(self, items: Iterable[str]) -> None:
        """CDR strings one after the other (length with the NUL, the UTF-8 bytes, the NUL; each length
        4-aligned); inlined: a 20-key status is 40 of them per frame."""
        buf = self.buf
        pack = _U32.pack
        for s in items:
            raw = s.encode("utf-8")
            pad = -(len(buf) - 4) % 4
            if pad:
                buf += _PAD[pad]
            buf += pack(len(raw) + 1)
            buf += raw
            buf += b"\x00"

    def header(self, sec: int, nanosec: int, frame_id: str) -> None:
        self.buf += struct.pack("<iI", sec, nanosec)
        self.string(frame_id)

    def pose_cov(self, T: ArrayLike, cov: ArrayLike | None, what: str) -> None:
        M = np.asarray(T, dtype=np.float64)
        if not _rigid(M):
            check_rigid(M, f"{what} (T)")  # raises, naming what is wrong
        q = matrix_to_quat(M[:3, :3])
        self.align(8)
        self.buf += _POSE.pack(M[0, 3], M[1, 3], M[2, 3], q[0], q[1], q[2], q[3])
        self.buf += _cov6(cov, f"{what} covariance")


def _rigid(M: NDArray[np.float64]) -> bool:
    """What :func:`rock_geometry.pose.check_rigid` accepts (finite 4x4, R^T R = I within RIGID_TOL, det R > 0,
    bottom row 0 0 0 1), in plain floats (a few µs instead of ~35)."""
    if M.shape != (4, 4):
        return False
    (a, b, c, x), (d, e, f, y), (g, h, i, z), bottom = M.tolist()
    if not all(math.isfinite(v) for v in (a, b, c, d, e, f, g, h, i, x, y, z)):
        return False
    cols = ((a, d, g), (b, e, h), (c, f, i))
    for j in range(3):
        for k in range(j, 3):
            dot = cols[j][0] * cols[k][0] + cols[j][1] * cols[k][1] + cols[j][2] * cols[k][2]
            if abs(dot - (1.0 if j == k else 0.0)) > RIGID_TOL:
                return False
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    return bool(det >= 0 and max(abs(bottom[0]), abs(bottom[1]), abs(bottom[2]), abs(bottom[3] - 1.0)) <= RIGID_TOL)


def _cov6(cov: ArrayLike | None, name: str) -> bytes:
    """36 little-endian float64, row-major, with the checks of
    :func:`rock_msgs_py.pose_msgs.matrix_to_pose_cov_stamped` (6x6, finite, symmetric)."""
    if cov is None:
        return bytes(8 * 36)
    C = np.asarray(cov, dtype=np.float64)
    if C.size != 36:
        raise ConversionError(f"{name} must be 6x6 (or 36 values, row-major), got shape {C.shape}")
    C = C.reshape(6, 6)
    big = float(np.max(np.abs(C)))
    if not math.isfinite(big):
        check_finite(C, name)  # raises, naming the bad values
    if float(np.max(np.abs(C - C.T))) > 1e-9 * max(1.0, big):
        raise ConversionError(f"{name} is not symmetric:\n{np.array2string(C, precision=4)}")
    return np.ascontiguousarray(C, dtype="<f8").tobytes()


def _stamp(stamp_ns: int) -> tuple[int, int]:
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    if not -(2**31) <= sec < 2**31:
        raise ConversionError(f"stamp {stamp_ns} ns is outside the int32 seconds range of builtin_interfaces/Time")
    return sec, nsec


def pose_cov_stamped_cdr(T: ArrayLike, cov6x6: ArrayLike | None, stamp_ns: int, frame_id: str) -> bytes:
    """``geometry_msgs/PoseWithCovarianceStamped`` bytes (``T_frame_child``, covariance (x, y, z, rot x, rot y,
    rot z) [m², rad²] or None for zeros, stamp [ns]): what :func:`~rock_msgs_py.pose_msgs.matrix_to_pose_cov_stamped`
    serializes to."""
    w = _Writer()
    w.header(*_stamp(stamp_ns), frame_id)
    w.pose_cov(T, cov6x6, "pose")
    return bytes(w.buf)


def odometry_cdr(T: ArrayLike, stamp_ns: int, frame_id: str, child_frame_id: str, cov: ArrayLike | None) -> bytes:
    """``nav_msgs/Odometry`` bytes with a zero twist: what :func:`~rock_msgs_py.pose_msgs.matrix_to_odometry`
    serializes to without ``twist`` / ``twist_cov``."""
    w = _Writer()
    w.header(*_stamp(stamp_ns), frame_id)
    w.string(child_frame_id)
    w.pose_cov(T, cov, "odometry pose")
    w.buf += _ZEROS_42
    return bytes(w.buf)


@dataclass(frozen=True)
class StatusCdr:
    """One ``diagnostic_msgs/DiagnosticStatus``: ``level`` (OK 0, WARN 1, ERROR 2, STALE 3; or rosidl's one-byte
    constants), ``name``,
    ``message``, ``hardware_id`` and the key / value pairs (values as given: strings)."""

    level: int | bytes
    name: str
    message: str
    hardware_id: str
    values: Sequence[tuple[str, str]]


def diagnostic_array_cdr(stamp_ns: int, statuses: Iterable[StatusCdr], frame_id: str = "") -> bytes:
    """``diagnostic_msgs/DiagnosticArray`` bytes."""
    sts = list(statuses)
    w = _Writer()
    w.header(*_stamp(stamp_ns), frame_id)
    w.u32(len(sts))
    for st in sts:
        # rosidl's constants (DiagnosticStatus.WARN) are one-byte bytes: taken as their octet
        level = st.level[0] if isinstance(st.level, bytes) and len(st.level) == 1 else st.level
        if not 0 <= int(level) <= 255:
            raise ConversionError(f"diagnostic level {st.level!r} is not a byte (OK 0, WARN 1, ERROR 2, STALE 3)")
        w.buf.append(int(level))
        w.strings((st.name, st.message, st.hardware_id))
        w.u32(len(st.values))
        w.strings([x for kv in st.values for x in kv])
    return bytes(w.buf)


def pose_cdr_fields(
    data: bytes | memoryview,
) -> tuple[int, int, str, tuple[float, float, float], tuple[float, float, float, float]]:
    """(stamp sec, nanosec, frame_id, position xyz, orientation xyzw) of a serialized
    ``geometry_msgs/PoseWithCovarianceStamped`` (XCDR1, either byte order) without building the message.

    Raises ValueError for bytes too short or not CDR."""
    sec, nsec, frame, p, e, mv = _pose_cdr_head(data, 56)
    v = struct.unpack_from(e + "7d", mv, 4 + p)
    return int(sec), int(nsec), frame, (v[0], v[1], v[2]), (v[3], v[4], v[5], v[6])


def pose_cov_stamped_from_cdr(data: bytes | memoryview) -> tuple[int, str, NDArray[np.float64], NDArray[np.float64]]:
    """(stamp [ns], frame_id, T 4x4, covariance 6x6) of a serialized ``geometry_msgs/PoseWithCovarianceStamped``,
    with the checks of :func:`~rock_msgs_py.pose_msgs.pose_cov_stamped_to_matrix` (finite values, a unit
    quaternion within 1 %); :class:`~rock_geometry.errors.ConversionError` for bad values, ValueError for bytes
    too short or not CDR."""
    from rock_msgs_py.pose_msgs import pose_values_to_matrix

    sec, nsec, frame, p, e, mv = _pose_cdr_head(data, 8 * 43)
    order = np.dtype("<f8") if e == "<" else np.dtype(">f8")
    v = np.frombuffer(mv, dtype=order, count=43, offset=4 + p).astype(np.float64)
    T = pose_values_to_matrix(v[:3], v[3:7])
    C = v[7:].reshape(6, 6)
    check_finite(C, "pose covariance")
    return int(sec) * 1_000_000_000 + int(nsec), frame, T, C


def _pose_cdr_head(data: bytes | memoryview, need: int) -> tuple[int, int, str, int, str, memoryview]:
    """Header of a serialized PoseWithCovarianceStamped: (sec, nanosec, frame_id, payload offset of the pose's
    doubles, byte order, the bytes), checking that ``need`` bytes of doubles follow."""
    mv = memoryview(data).cast("B")
    n = len(mv)
    if n < 16 or mv[0] != 0 or mv[1] not in (0, 1):
        raise ValueError(f"{n} B without a CDR header; not a PoseWithCovarianceStamped")
    e = "<" if mv[1] == 1 else ">"
    sec, nsec, k = struct.unpack_from(e + "iII", mv, 4)
    p = 12 + k  # payload offset after the frame_id (its length counts the NUL)
    p += -p % 8  # the doubles are 8-aligned in the payload
    if k == 0 or 4 + p + need > n or mv[4 + 12 + k - 1] != 0:
        raise ValueError(f"{n} B: truncated or malformed PoseWithCovarianceStamped (frame_id of {k} B)")
    frame = bytes(mv[16 : 16 + k - 1]).decode("utf-8", errors="replace")
    return int(sec), int(nsec), frame, p, e, mv
