"""Camera sources for ``camera_imu_ingest`` (issue 3 §2) — pure Python, no rclpy.

Every source yields :class:`CameraFrame` objects (RGB ``uint8`` (H, W, 3)
arrays) through ``read()``:

- :class:`V4l2CameraSource` — a USB / built-in camera through OpenCV's V4L2
  backend (device path ``/dev/videoN`` or index; width, height, fps, fourcc such
  as ``MJPG``, manual exposure where the driver has it).  It survives the camera
  being unplugged: a failed grab releases the capture and ``read()`` retries to
  open it every ``reconnect_interval_s`` until the device comes back.
- :class:`VideoFileSource` — any file OpenCV / FFmpeg decodes, paced at the file's
  frame rate by the caller.
- :class:`ImageFolderSource` — sorted PNG / JPEG / … files of a folder.
- :class:`SyntheticCameraSource` (in :mod:`rock_tracking.ingest.synthetic`) —
  the site renderer along a scenario trajectory, with ground truth.

``read()`` returns a frame, or ``None`` when no frame is available right now
(camera disconnected, retry later); ``finished`` is True once a finite source
(file, folder) is exhausted.  Sources never sleep for pacing: the node paces
finite sources at ``fps`` (:attr:`CameraSource.fps`).

Stamps: live sources return ``stamp_ns=None`` (the node stamps with its clock
at capture); :class:`MonotonicStamper` makes any stamp sequence strictly
increasing.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np
from numpy.typing import NDArray

from rock_geometry.errors import ConfigError, RockARError

__all__ = [
    "IMAGE_SUFFIXES",
    "CameraFrame",
    "CameraSource",
    "CameraUnavailable",
    "ImageFolderSource",
    "MonotonicStamper",
    "V4l2CameraSource",
    "VideoFileSource",
    "fourcc_code",
]

#: Suffixes :class:`ImageFolderSource` reads (case-insensitive).
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm")


class CameraUnavailable(RockARError):
    """A camera or file cannot be opened (wrong path, busy device, unknown codec)."""


@dataclass
class CameraFrame:
    """One camera image.

    image: (H, W, 3) uint8 RGB; stamp_ns: capture time [ns] on the clock the
    source uses, or None to let the node stamp it; index: frame counter of the
    source; T_slope_camera: ground-truth camera pose (4x4) for synthetic frames.
    """

    image: NDArray[np.uint8]
    stamp_ns: int | None = None
    index: int = 0
    T_slope_camera: NDArray[np.float64] | None = None
    source: str = ""


class CameraSource(Protocol):
    """What the ingest node needs from a camera source."""

    name: str
    fps: float
    width: int
    height: int

    def read(self) -> CameraFrame | None: ...

    @property
    def finished(self) -> bool: ...

    def close(self) -> None: ...


def fourcc_code(fourcc: str) -> int:
    """OpenCV FOURCC integer of a 4-character code such as ``"MJPG"`` or ``"YUYV"``."""
    if not isinstance(fourcc, str) or len(fourcc) != 4:
        raise ConfigError(f"camera fourcc must be 4 characters such as 'MJPG' or 'YUYV', got {fourcc!r}")
    return int(cv2.VideoWriter.fourcc(*fourcc))


def _to_rgb(img: NDArray[Any], source: str) -> NDArray[np.uint8]:
    """OpenCV BGR / gray / BGRA / 16-bit → RGB uint8."""
    if img is None or not isinstance(img, np.ndarray) or img.size == 0:
        raise CameraUnavailable(f"{source}: empty frame")
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise CameraUnavailable(f"{source}: unsupported pixel type {img.dtype}; expected 8- or 16-bit images")
    codes = {1: cv2.COLOR_GRAY2RGB, 3: cv2.COLOR_BGR2RGB, 4: cv2.COLOR_BGRA2RGB}
    ch = 1 if img.ndim == 2 else img.shape[2] if img.ndim == 3 else 0
    if ch in codes:
        return np.asarray(cv2.cvtColor(img, codes[ch]), dtype=np.uint8)
    raise CameraUnavailable(f"{source}: unsupported image shape {img.shape}")


class MonotonicStamper:
    """Turn clock readings into strictly increasing stamps [ns].

    ``stamp(now_ns)`` returns ``now_ns`` unless that is not later than the
    previous stamp (clock stepped back, two reads in the same tick), in which
    case it returns previous + 1 ns and counts the correction.
    """

    def __init__(self) -> None:
        self.last_ns: int | None = None
        self.corrections = 0

    def stamp(self, now_ns: int) -> int:
        now_ns = int(now_ns)
        if self.last_ns is not None and now_ns <= self.last_ns:
            self.corrections += 1
            now_ns = self.last_ns + 1
        self.last_ns = now_ns
        return now_ns


# --------------------------------------------------------------------------- V4L2
CaptureFactory = Callable[..., Any]


def _default_capture(device: int | str, api: int) -> Any:
    return cv2.VideoCapture(device, api)


@dataclass
class V4l2CameraSource:
    """A V4L2 camera through OpenCV, with automatic reconnection.

    device: ``/dev/videoN`` path or integer index; width / height [px]; fps [Hz];
    fourcc: pixel format ('MJPG' for USB 2 cameras at 640x480@30, 'YUYV', or '' to
    keep the driver's); exposure: manual exposure in the driver's units
    (V4L2 ``exposure_time_absolute``, 100 µs steps) or None for auto exposure;
    reconnect_interval_s: time between re-open attempts while unplugged [s].
    capture_factory(device, api) builds the capture object (tests inject fakes
    with ``isOpened() / read() / set() / get() / release()``); clock() returns
    seconds (``time.monotonic``).
    """

    device: int | str = "/dev/video0"
    width: int = 640
    height: int = 480
    fps: float = 30.0
    fourcc: str = "MJPG"
    exposure: float | None = None
    reconnect_interval_s: float = 1.0
    capture_factory: CaptureFactory = _default_capture
    clock: Callable[[], float] = time.monotonic
    name: str = "v4l2"
    connects: int = field(default=0, init=False)
    disconnects: int = field(default=0, init=False)
    failed_opens: int = field(default=0, init=False)
    last_error: str = field(default="", init=False)
    settings_applied: dict[str, float] = field(default_factory=dict, init=False)
    _cap: Any = field(default=None, init=False, repr=False)
    _next_try: float = field(default=float("-inf"), init=False, repr=False)
    _index: int = field(default=0, init=False, repr=False)

    def __post_init__(self) -> None:
        if isinstance(self.device, str) and self.device.strip().isdigit():
            self.device = int(self.device.strip())
        if self.width <= 0 or self.height <= 0:
            raise ConfigError(f"camera width/height must be > 0, got {self.width}x{self.height}")
        if not self.fps > 0:
            raise ConfigError(f"camera fps must be > 0, got {self.fps}")
        if self.fourcc:
            fourcc_code(self.fourcc)
        self.name = f"v4l2:{self.device}"

    @property
    def connected(self) -> bool:
        return self._cap is not None

    @property
    def finished(self) -> bool:
        return False  # a live camera never ends; unplugged means "retry"

    def open(self) -> bool:
        """Try to open and configure the device now; True on success."""
        api = cv2.CAP_V4L2 if isinstance(self.device, int) or str(self.device).startswith("/dev/") else cv2.CAP_ANY
        try:
            cap = self.capture_factory(self.device, api)
        except Exception as exc:  # OpenCV raises cv2.error for some backends
            cap = None
            self.last_error = f"{self.name}: {exc}"
        if cap is None or not cap.isOpened():
            if cap is not None:
                cap.release()
            self.failed_opens += 1
            self.last_error = (
                self.last_error or f"{self.name}: cannot open the device (unplugged, busy or no permission)"
            )
            return False
        # FOURCC first: it decides which sizes / rates the driver offers
        props: list[tuple[str, int, float]] = []
        if self.fourcc:
            props.append(("fourcc", cv2.CAP_PROP_FOURCC, float(fourcc_code(self.fourcc))))
        props += [
            ("width", cv2.CAP_PROP_FRAME_WIDTH, float(self.width)),
            ("height", cv2.CAP_PROP_FRAME_HEIGHT, float(self.height)),
            ("fps", cv2.CAP_PROP_FPS, float(self.fps)),
        ]
        if self.exposure is not None:
            # V4L2 backend: CAP_PROP_AUTO_EXPOSURE 1 = manual, 3 = aperture priority (auto)
            props += [
                ("auto_exposure", cv2.CAP_PROP_AUTO_EXPOSURE, 1.0),
                ("exposure", cv2.CAP_PROP_EXPOSURE, float(self.exposure)),
            ]
        self.settings_applied = {}
        for key, prop, value in props:
            if cap.set(prop, value):
                self.settings_applied[key] = float(cap.get(prop))
        self._cap = cap
        self.connects += 1
        self.last_error = ""
        return True

    def read(self) -> CameraFrame | None:
        """Grab the next frame; None while the device is unavailable (re-opened at most once per interval)."""
        if self._cap is None:
            now = self.clock()
            if now < self._next_try:
                return None
            self._next_try = now + self.reconnect_interval_s
            if not self.open():
                return None
        ok, img = self._cap.read()
        if not ok or img is None:
            self._drop(f"{self.name}: frame grab failed (camera unplugged?)")
            return None
        try:
            rgb = _to_rgb(img, self.name)
        except CameraUnavailable as exc:
            self._drop(str(exc))
            return None
        self._index += 1
        return CameraFrame(rgb, None, self._index - 1, None, self.name)

    def _drop(self, why: str) -> None:
        self.disconnects += 1
        self.last_error = why
        try:
            self._cap.release()
        finally:
            self._cap = None
            self._next_try = self.clock() + self.reconnect_interval_s

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


# --------------------------------------------------------------------------- files
class VideoFileSource:
    """Frames of a video file (any container / codec OpenCV's FFmpeg reads).

    path: the file; loop: restart at the end; fps: pacing rate [Hz] (default: the
    file's rate, 30 if the file does not say).
    """

    def __init__(self, path: str | Path, *, loop: bool = False, fps: float | None = None) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise ConfigError(f"video file {self.path} does not exist; set camera.path to a readable video file")
        self.loop = loop
        self._cap = cv2.VideoCapture(str(self.path))
        if not self._cap.isOpened():
            raise CameraUnavailable(f"{self.path}: OpenCV cannot open this video (unknown container or codec)")
        file_fps = float(self._cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self.fps = float(fps) if fps else (file_fps if 0 < file_fps < 1000 else 30.0)
        self.width = int(self._cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        self.height = int(self._cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        self.frame_count = int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT))
        self.name = f"video:{self.path.name}"
        self._index = 0
        self._finished = False

    @property
    def finished(self) -> bool:
        return self._finished

    def read(self) -> CameraFrame | None:
        if self._finished:
            return None
        ok, img = self._cap.read()
        if not ok and self.loop and self._index > 0:
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, img = self._cap.read()
        if not ok:
            self._finished = True
            return None
        self._index += 1
        return CameraFrame(_to_rgb(img, str(self.path)), None, self._index - 1, None, self.name)

    def close(self) -> None:
        self._cap.release()


class ImageFolderSource:
    """Images of a folder in name order (PNG, JPEG, …), read with OpenCV.

    fps: pacing rate [Hz]; loop: start again after the last image.  Files that
    cannot be decoded are skipped and counted in ``skipped``.
    """

    def __init__(self, folder: str | Path, *, fps: float = 30.0, loop: bool = False) -> None:
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise ConfigError(f"image folder {self.folder} does not exist; set camera.path to a folder of images")
        self.files = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.files:
            raise ConfigError(f"image folder {self.folder} holds no images with suffix {'/'.join(IMAGE_SUFFIXES)}")
        if not fps > 0:
            raise ConfigError(f"image folder fps must be > 0, got {fps}")
        self.fps = float(fps)
        self.loop = loop
        self.name = f"folder:{self.folder.name}"
        self.skipped = 0
        self._pos = 0
        self._index = 0
        first = self._load(self.files[0])
        if first is None:
            raise CameraUnavailable(f"{self.files[0]}: cannot decode the first image of the folder")
        self.height, self.width = first.shape[:2]

    @staticmethod
    def _load(path: Path) -> NDArray[np.uint8] | None:
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            return None
        try:
            return _to_rgb(img, str(path))
        except CameraUnavailable:
            return None

    @property
    def finished(self) -> bool:
        return self._pos >= len(self.files) and not self.loop

    def read(self) -> CameraFrame | None:
        while True:
            if self._pos >= len(self.files):
                if not self.loop:
                    return None
                self._pos = 0
            path = self.files[self._pos]
            self._pos += 1
            rgb = self._load(path)
            if rgb is None:
                self.skipped += 1
                if self.skipped > len(self.files) and self.loop:
                    return None
                continue
            self._index += 1
            return CameraFrame(rgb, None, self._index - 1, None, f"{self.name}/{path.name}")

    def close(self) -> None:
        self._pos = len(self.files)
        self.loop = False
