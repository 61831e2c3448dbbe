"""Videos every browser plays: H.264 / yuv420p MP4 with ``+faststart``, and a VP9 WebM copy.

The encoder is the ``ffmpeg`` binary that ``imageio-ffmpeg`` ships (libx264, libvpx-vp9), so nothing
depends on how OpenCV was built (its ``mp4v`` — MPEG-4 Part 2 — plays in no mainstream browser).

- :class:`VideoWriter`: RGB frames -> H.264 High, yuv420p (odd sizes padded by one black row/column, which
  4:2:0 needs), the ``moov`` atom at the front (``-movflags +faststart``) so playback starts before the
  whole file has loaded.
- :func:`webm_copy`: the same video as VP9 WebM (for browsers built without H.264).
- :func:`video_codec`: the codec and pixel format of a file's first video stream, from ``ffmpeg -i``.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path
from typing import Any

import imageio_ffmpeg
import numpy as np

from rock_geometry.errors import RockARError

H264_PARAMS = ["-profile:v", "high", "-preset", "veryfast", "-crf", "23", "-movflags", "+faststart"]


class VideoError(RockARError):
    """A video cannot be written or read."""


def ffmpeg_exe() -> str:
    """Path of imageio-ffmpeg's ffmpeg binary."""
    return str(imageio_ffmpeg.get_ffmpeg_exe())


class VideoWriter:
    """Write RGB frames ``(H, W, 3) uint8`` to an H.264 yuv420p MP4 at ``fps`` [Hz].

    Args:
        path: output ``.mp4``.
        fps: frame rate [Hz].
        size: ``(width, height)`` of every frame [px].
    """

    def __init__(self, path: str | Path, fps: float, size: tuple[int, int]) -> None:
        if not fps > 0:
            raise VideoError(f"{path}: frame rate must be > 0 Hz, got {fps}")
        w, h = int(size[0]), int(size[1])
        if w < 2 or h < 2:
            raise VideoError(f"{path}: frames of {w}x{h} px are too small for H.264")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.size = (w, h)
        self._padded = (w + w % 2, h + h % 2)  # 4:2:0 subsampling needs even sizes
        self._gen: Any = imageio_ffmpeg.write_frames(
            str(self.path),
            self._padded,
            pix_fmt_in="rgb24",
            pix_fmt_out="yuv420p",
            fps=float(fps),
            codec="libx264",
            quality=None,
            macro_block_size=1,
            ffmpeg_log_level="error",
            output_params=H264_PARAMS,
        )
        self._gen.send(None)
        self.frames = 0

    def write(self, rgb: np.ndarray) -> None:
        """Append one frame (its size must be the writer's)."""
        a = np.asarray(rgb)
        w, h = self.size
        if a.shape != (h, w, 3) or a.dtype != np.uint8:
            raise VideoError(
                f"{self.path}: frame {self.frames} is {a.shape} {a.dtype}, the video is ({h}, {w}, 3) uint8"
            )
        if self._padded != self.size:
            out = np.zeros((self._padded[1], self._padded[0], 3), np.uint8)
            out[:h, :w] = a
            a = out
        self._gen.send(np.ascontiguousarray(a))
        self.frames += 1

    def close(self) -> None:
        """Finish the file (ffmpeg writes the index and moves it to the front)."""
        self._gen.close()

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def webm_copy(mp4: str | Path, webm: str | Path | None = None, timeout_s: float = 600.0) -> Path:
    """Transcode ``mp4`` to VP9 WebM (``webm`` default: same name, ``.webm``); returns its path."""
    src = Path(mp4)
    dst = Path(webm) if webm is not None else src.with_suffix(".webm")
    cmd = [
        ffmpeg_exe(),
        "-y",
        "-v",
        "error",
        "-i",
        str(src),
        "-c:v",
        "libvpx-vp9",
        "-b:v",
        "0",
        "-crf",
        "36",
        "-deadline",
        "realtime",
        "-cpu-used",
        "8",
        "-row-mt",
        "1",
        "-pix_fmt",
        "yuv420p",
        "-an",
        str(dst),
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    if res.returncode != 0:
        raise VideoError(f"{src}: VP9 WebM copy failed: {res.stderr.strip()[-500:]}")
    return dst


_STREAM_RE = re.compile(r"Stream #\d+:\d+.*?: Video: (\w+)[^,]*, (\w+)")


def video_codec(path: str | Path) -> tuple[str, str]:
    """``(codec, pixel format)`` of the first video stream of ``path``, e.g. ``("h264", "yuv420p")``."""
    res = subprocess.run([ffmpeg_exe(), "-hide_banner", "-i", str(path)], capture_output=True, text=True, timeout=60)
    m = _STREAM_RE.search(res.stderr)
    if m is None:
        raise VideoError(f"{path}: no video stream: {res.stderr.strip()[-300:]}")
    return m.group(1), m.group(2)


def moov_before_mdat(path: str | Path) -> bool:
    """True when the MP4's ``moov`` box comes before ``mdat`` (``+faststart``: playable while loading)."""
    data = Path(path).read_bytes()
    pos = 0
    while pos + 8 <= len(data):
        size = int.from_bytes(data[pos : pos + 4], "big")
        kind = data[pos + 4 : pos + 8]
        if kind == b"moov":
            return True
        if kind == b"mdat":
            return False
        if size == 1:
            size = int.from_bytes(data[pos + 8 : pos + 16], "big")
        if size < 8:
            break
        pos += size
    raise VideoError(f"{path}: no moov or mdat box: not an MP4")
