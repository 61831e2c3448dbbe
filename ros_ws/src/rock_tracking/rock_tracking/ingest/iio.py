"""IMU from the Linux Industrial I/O (IIO) sysfs interface — pure Python, no rclpy.

Tablets expose their accelerometer and gyroscope as IIO devices under
``/sys/bus/iio/devices/iio:deviceN`` (one combined device, or one each).  A
channel value in SI units is ``(raw + offset) · scale`` (Linux
``Documentation/ABI/testing/sysfs-bus-iio``):

- ``in_accel_{x,y,z}_raw`` × ``in_accel_scale`` (or per-axis ``in_accel_x_scale``)
  → m/s²; ``in_accel_offset`` optional.  IIO accelerometers report the
  specific force (+9.81 on the axis pointing up at rest), as REP 145 wants.
- ``in_anglvel_{x,y,z}_raw`` × ``in_anglvel_scale`` → rad/s.
- ``in_accel_mount_matrix`` / ``in_anglvel_mount_matrix`` / ``mount_matrix``
  (``"a, b, c; d, e, f; g, h, i"``) rotate the chip axes into the device frame;
  applied when present (``value_device = M · value_chip``).

:class:`IioImuSource` polls these files (``os.pread`` on kept-open
descriptors, so each sample is a few system calls); the caller decides the
rate (``rate_hz``).  The sysfs root is a parameter, so tests point it at a
fake tree in a temporary directory.  A device that disappears (driver
reload, USB IMU unplugged) makes ``read()`` return ``None``; the source
rediscovers the devices on the next call after ``retry_interval_s``.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from rock_geometry.errors import ConfigError, RockARError

__all__ = [
    "DEFAULT_IIO_ROOT",
    "IioChannelSet",
    "IioError",
    "IioImuSource",
    "ImuSample",
    "find_iio_device",
    "parse_mount_matrix",
]

DEFAULT_IIO_ROOT = "/sys/bus/iio/devices"
AXES = ("x", "y", "z")


class IioError(RockARError):
    """An IIO device or channel is missing or unreadable."""


@dataclass
class ImuSample:
    """One IMU reading: stamp [ns] (None: stamp on receipt), gyro (3,) [rad/s], accel (3,) [m/s²], IMU frame."""

    stamp_ns: int | None
    gyro: NDArray[np.float64]
    accel: NDArray[np.float64]


def parse_mount_matrix(text: str, source: str = "mount_matrix") -> NDArray[np.float64]:
    """Parse an IIO mount matrix ``"a, b, c; d, e, f; g, h, i"`` into a (3,3) array."""
    try:
        rows = [[float(v) for v in row.split(",")] for row in text.strip().split(";")]
        M = np.array(rows, dtype=np.float64)
    except ValueError as exc:
        raise IioError(f"{source}: cannot parse mount matrix {text.strip()!r}: {exc}") from exc
    if M.shape != (3, 3) or not np.all(np.isfinite(M)):
        raise IioError(f"{source}: mount matrix must be 3x3 'a, b, c; d, e, f; g, h, i', got {text.strip()!r}")
    return M


def _read_float(path: Path) -> float:
    return float(path.read_text().strip())


def find_iio_device(root: Path, kind: str, name: str | None = None) -> Path:
    """The device directory under ``root`` with channel ``in_<kind>_x_raw`` (and ``name`` if given).

    kind: ``"accel"`` or ``"anglvel"``.  Raises :class:`IioError` listing what exists.
    """
    if not root.is_dir():
        raise IioError(f"IIO root {root} does not exist; set imu.iio_root (default {DEFAULT_IIO_ROOT})")
    found: list[str] = []
    for dev in sorted(root.iterdir()):
        if not dev.is_dir():
            continue
        nm_file = dev / "name"
        nm = nm_file.read_text().strip() if nm_file.is_file() else ""
        found.append(f"{dev.name}({nm})")
        if (dev / f"in_{kind}_x_raw").is_file() and (name in (None, "", nm, dev.name)):
            return dev
    want = f"'{name}' " if name else ""
    raise IioError(
        f"no IIO {want}device with in_{kind}_x_raw under {root} (found: {', '.join(found) or 'nothing'}); "
        f"check the sensor driver, or set imu.iio_root / imu.{kind}_device"
    )


class IioChannelSet:
    """The three axes of one IIO channel type on one device, read as SI values (3,)."""

    def __init__(self, device: Path, kind: str) -> None:
        self.device = device
        self.kind = kind
        self.scale = np.empty(3)
        self.offset = np.zeros(3)
        for i, ax in enumerate(AXES):
            raw = device / f"in_{kind}_{ax}_raw"
            if not raw.is_file():
                raise IioError(f"{raw} is missing; the IIO {kind} device needs x, y and z channels")
            scale = next(
                (p for p in (device / f"in_{kind}_{ax}_scale", device / f"in_{kind}_scale") if p.is_file()), None
            )
            if scale is None:
                raise IioError(f"{device}: neither in_{kind}_{ax}_scale nor in_{kind}_scale exists")
            self.scale[i] = _read_float(scale)
            off = next(
                (p for p in (device / f"in_{kind}_{ax}_offset", device / f"in_{kind}_offset") if p.is_file()), None
            )
            if off is not None:
                self.offset[i] = _read_float(off)
        mm = next((p for p in (device / f"in_{kind}_mount_matrix", device / "mount_matrix") if p.is_file()), None)
        self.mount = parse_mount_matrix(mm.read_text(), str(mm)) if mm is not None else np.eye(3)
        self._fds = [os.open(device / f"in_{kind}_{ax}_raw", os.O_RDONLY) for ax in AXES]

    def read(self) -> NDArray[np.float64]:
        """Current value in SI units, device frame (m/s² or rad/s).  Raises OSError / ValueError if unreadable."""
        raw = np.array([float(os.pread(fd, 64, 0).decode().strip()) for fd in self._fds])
        return self.mount @ ((raw + self.offset) * self.scale)

    def close(self) -> None:
        for fd in self._fds:
            with contextlib.suppress(OSError):
                os.close(fd)
        self._fds = []


class IioImuSource:
    """Accelerometer + gyroscope from IIO sysfs, polled by the caller at ``rate_hz``.

    root: the sysfs devices directory (``/sys/bus/iio/devices``; a temp dir in
    tests); accel_device / gyro_device: a device ``name`` or ``iio:deviceN``
    (empty: the first device with the channel); rate_hz: intended polling rate
    [Hz]; retry_interval_s: rediscovery period after a failure [s].
    Construction raises :class:`IioError` if the devices cannot be found.
    """

    def __init__(
        self,
        root: str | Path = DEFAULT_IIO_ROOT,
        *,
        accel_device: str = "",
        gyro_device: str = "",
        rate_hz: float = 200.0,
        retry_interval_s: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not rate_hz > 0:
            raise ConfigError(f"imu.rate_hz must be > 0, got {rate_hz}")
        self.root = Path(root)
        self.accel_device = accel_device
        self.gyro_device = gyro_device
        self.rate_hz = float(rate_hz)
        self.retry_interval_s = retry_interval_s
        self.clock = clock
        self.name = "iio"
        self.failures = 0
        self.reopens = 0
        self.last_error = ""
        self._accel: IioChannelSet | None = None
        self._gyro: IioChannelSet | None = None
        self._next_try = float("-inf")
        self._open()

    def _open(self) -> None:
        acc_dev = find_iio_device(self.root, "accel", self.accel_device or None)
        gyr_dev = find_iio_device(self.root, "anglvel", self.gyro_device or None)
        self._accel = IioChannelSet(acc_dev, "accel")
        self._gyro = IioChannelSet(gyr_dev, "anglvel")
        self.name = f"iio:{acc_dev.name}+{gyr_dev.name}" if acc_dev != gyr_dev else f"iio:{acc_dev.name}"

    @property
    def connected(self) -> bool:
        return self._accel is not None and self._gyro is not None

    def read(self) -> ImuSample | None:
        """One sample now (``stamp_ns=None``), or None if the device is (still) unreadable."""
        if not self.connected:
            now = self.clock()
            if now < self._next_try:
                return None
            self._next_try = now + self.retry_interval_s
            try:
                self._open()
                self.reopens += 1
            except (IioError, OSError, ValueError) as exc:
                self.last_error = str(exc)
                self._close_channels()
                return None
        assert self._accel is not None and self._gyro is not None
        try:
            acc = self._accel.read()
            gyr = self._gyro.read()
        except (OSError, ValueError) as exc:
            self.failures += 1
            self.last_error = f"{self.name}: read failed: {exc}"
            self._close_channels()
            self._next_try = self.clock() + self.retry_interval_s
            return None
        return ImuSample(None, gyr, acc)

    def _close_channels(self) -> None:
        for ch in (self._accel, self._gyro):
            if ch is not None:
                ch.close()
        self._accel = self._gyro = None

    def close(self) -> None:
        self._close_channels()
