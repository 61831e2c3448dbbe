"""Serialized (CDR) ``sensor_msgs/Imu`` messages -> numpy arrays, many at once, without rclpy's conversion.

A node that takes the IMU at 200 Hz from a raw subscription (``raw=True``: the callback gets the message's
bytes) spends a few microseconds per message instead of rclpy building an ``Imu`` with its three
covariance arrays (~40 µs on the 2-core tablet VM, measured in ``docs/bench/vio_profile.md``).  The bytes
are queued and parsed per camera frame with :func:`imu_from_cdr`: the layout of ``sensor_msgs/Imu`` in
CDR (XCDR1, what rmw_fastrtps writes) is fixed once the ``header.frame_id`` length is known, so a batch of
messages with the same ``frame_id`` is one 2-D byte array whose stamp and vector fields are numpy views.

Layout (offsets relative to the payload, after the 4-byte encapsulation header; doubles 8-aligned)::

    int32 sec, uint32 nanosec, uint32 len(frame_id) + 1, frame_id + NUL, pad to 8,
    float64 orientation[4], orientation_covariance[9], angular_velocity[3], angular_velocity_covariance[9],
    linear_acceleration[3], linear_acceleration_covariance[9]

Big-endian messages (``0x00 0x00`` encapsulation) go through ``rclpy.serialization`` one by one.
Malformed messages are left out and described in :attr:`ImuSamples.errors` (topic, index, what is wrong).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

__all__ = ["IMU_DOUBLES", "ImuSamples", "imu_from_cdr"]

#: float64 fields of sensor_msgs/Imu after the header: orientation 4 + 9, angular velocity 3 + 9, accel 3 + 9
IMU_DOUBLES = 37
_GYRO = slice(13, 16)
_ACCEL = slice(25, 28)
_LE = (0, 1)  # encapsulation header bytes 0-1 of little-endian CDR


@dataclass
class ImuSamples:
    """IMU samples in message order: ``stamps_ns`` (N,) int64 header stamps [ns], ``gyro`` (N, 3) [rad/s],
    ``accel`` (N, 3) [m/s²] (the message's frame); ``errors``: one sentence per message left out."""

    stamps_ns: NDArray[np.int64]
    gyro: NDArray[np.float64]
    accel: NDArray[np.float64]
    errors: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.stamps_ns)


def _doubles_offset(name_len: int) -> int:
    """Byte offset (from the message start) of the first float64 for a frame_id field of ``name_len`` bytes."""
    pos = 12 + name_len
    return 4 + pos + (-pos % 8)


def _one_slow(buf: bytes) -> tuple[int, NDArray[np.float64]]:
    """A big-endian message through rclpy: (stamp [ns], the 37 doubles)."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Imu

    m = deserialize_message(buf, Imu)
    w, a = m.angular_velocity, m.linear_acceleration
    vals = np.zeros(IMU_DOUBLES)
    vals[_GYRO] = (w.x, w.y, w.z)
    vals[_ACCEL] = (a.x, a.y, a.z)
    return int(m.header.stamp.sec) * 1_000_000_000 + int(m.header.stamp.nanosec), vals


def imu_from_cdr(bufs: Sequence[bytes], topic: str = "imu/data_raw") -> ImuSamples:
    """Serialized ``sensor_msgs/Imu`` messages -> :class:`ImuSamples` (see the module docstring)."""
    n = len(bufs)
    stamps = np.zeros(n, np.int64)
    vals = np.zeros((n, IMU_DOUBLES))
    good = np.zeros(n, bool)
    errors: list[str] = []
    groups: dict[tuple[int, int], list[int]] = {}  # (length, frame_id length) -> message indices
    for i, b in enumerate(bufs):
        size = len(b)
        if size < 16:
            errors.append(f"{topic}: message {i}: {size} B is too short for a sensor_msgs/Imu; left out")
            continue
        if (b[0], b[1]) != _LE:
            if (b[0], b[1]) == (0, 0):
                try:
                    stamps[i], vals[i] = _one_slow(b)
                    good[i] = True
                except Exception as exc:  # rclpy raises plain exceptions for bad bytes
                    errors.append(f"{topic}: message {i}: not a big-endian sensor_msgs/Imu ({exc}); left out")
                continue
            errors.append(f"{topic}: message {i}: no CDR encapsulation header ({b[:2].hex()}); left out")
            continue
        name_len = int.from_bytes(b[12:16], "little")
        if name_len == 0 or _doubles_offset(name_len) + 8 * IMU_DOUBLES > size:
            need = _doubles_offset(name_len) + 8 * IMU_DOUBLES
            errors.append(f"{topic}: message {i}: frame_id length {name_len} needs {need} B, has {size} B; left out")
            continue
        groups.setdefault((size, name_len), []).append(i)
    for (size, name_len), idx in groups.items():
        rows = np.frombuffer(b"".join(bufs[i] for i in idx), np.uint8).reshape(len(idx), size)
        off = _doubles_offset(name_len)
        sec = rows[:, 4:8].copy().view("<i4").ravel().astype(np.int64)
        nsec = rows[:, 8:12].copy().view("<u4").ravel().astype(np.int64)
        stamps[idx] = sec * 1_000_000_000 + nsec
        vals[idx] = rows[:, off : off + 8 * IMU_DOUBLES].copy().view("<f8")
        good[idx] = True
    return ImuSamples(stamps[good], vals[good][:, _GYRO].copy(), vals[good][:, _ACCEL].copy(), errors)
