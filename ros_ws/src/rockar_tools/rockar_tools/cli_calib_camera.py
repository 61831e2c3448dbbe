"""``rockar calibrate camera``: plumb_bob intrinsics from a V4L2 camera, a video file or an image folder showing
a ChArUco board (or a checkerboard); writes camera_calibration_parsers YAML (see :mod:`.camera`)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import TextIO

from rock_geometry.errors import ConfigError, RockARError
from rock_tracking.calib.camera import (
    BoardDetector,
    BoardSpec,
    CalibrationRefused,
    ViewCollector,
    calibrate_views,
    output_camera,
)
from rock_tracking.ingest.camera import CameraSource, ImageFolderSource, V4l2CameraSource, VideoFileSource


def add_board_arguments(p: argparse.ArgumentParser) -> None:
    """The board options (shared with ``rockar calibrate board``)."""
    d = BoardSpec()
    p.add_argument("--board", choices=("charuco", "checkerboard"), default=d.kind, help="board kind")
    p.add_argument("--squares", default=f"{d.squares_x}x{d.squares_y}", help="squares along width x height")
    p.add_argument("--square-mm", type=float, default=d.square_m * 1e3, help="square side as printed [mm]")
    p.add_argument("--marker-mm", type=float, default=d.marker_m * 1e3, help="ChArUco marker side [mm]")
    p.add_argument("--dictionary", default=d.dictionary, help="ArUco dictionary (DICT_ without the prefix)")


def board_from_args(args: argparse.Namespace) -> BoardSpec:
    try:
        sx, sy = (int(v) for v in str(args.squares).lower().split("x"))
    except ValueError:
        raise ConfigError(f"--squares must be like 10x7, got {args.squares!r}") from None
    return BoardSpec(args.board, sx, sy, args.square_mm * 1e-3, args.marker_mm * 1e-3, args.dictionary)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("source", help="an image folder, a video file, or a V4L2 camera (/dev/video0 or an index)")
    p.add_argument("--out", required=True, type=Path, help="camera_calibration_parsers YAML to write")
    p.add_argument("--output-size", default="", help="write the calibration for WxH (same aspect ratio: scaled)")
    p.add_argument("--camera-name", default="tablet_camera", help="camera_name in the YAML")
    add_board_arguments(p)
    p.add_argument("--min-views", type=int, default=15, help="views needed [-]")
    p.add_argument("--max-views", type=int, default=40, help="views kept at most [-]")
    p.add_argument("--max-rms-px", type=float, default=1.0, help="refuse above this reprojection RMS [px]")
    p.add_argument("--every", type=int, default=1, help="use every N-th frame of a video or camera [-]")
    p.add_argument("--max-frames", type=int, default=0, help="stop after this many frames (0 = all / Ctrl-C)")
    p.add_argument("--width", type=int, default=640, help="V4L2 capture width [px]")
    p.add_argument("--height", type=int, default=480, help="V4L2 capture height [px]")
    p.add_argument("--k3", action="store_true", help="also estimate k3 (wide-angle lenses)")


def open_source(source: str, width: int, height: int) -> CameraSource:
    """Image folder, video file or V4L2 device (rock_tracking.ingest.camera sources)."""
    path = Path(source)
    if path.is_dir():
        return ImageFolderSource(path)
    if source.isdigit() or source.startswith("/dev/video"):
        return V4l2CameraSource(device=int(source) if source.isdigit() else source, width=width, height=height)
    if path.is_file():
        return VideoFileSource(path)
    raise ConfigError(f"{source}: no such image folder, video file or /dev/video device")


def collect(
    src: CameraSource,
    spec: BoardSpec,
    *,
    min_views: int,
    max_views: int,
    every: int = 1,
    max_frames: int = 0,
    live: bool = False,
    out: TextIO | None = None,
) -> ViewCollector:
    """Detect the board on the frames of ``src``, keeping views and printing the coverage summary."""
    out = sys.stderr if out is None else out
    det = BoardDetector(spec)
    col: ViewCollector | None = None
    n, last_print, idle_since = 0, 0.0, time.monotonic()
    tty = bool(getattr(out, "isatty", lambda: False)())
    try:
        while max_frames <= 0 or n < max_frames:
            frame = src.read()
            if frame is None:
                if not live or src.finished:
                    break
                if time.monotonic() - idle_since > 10.0:
                    raise ConfigError(
                        f"{getattr(src, 'name', 'camera')}: no frames for 10 s "
                        f"({getattr(src, 'last_error', '') or 'device unavailable'})"
                    )
                time.sleep(0.02)
                continue
            idle_since = time.monotonic()
            n += 1
            if (n - 1) % max(1, every):
                continue
            h, w = frame.image.shape[:2]
            if col is None:
                col = ViewCollector(w, h, min_views=min_views, max_views=max_views)
            elif (w, h) != (col.width, col.height):
                raise ConfigError(
                    f"{frame.source}: image {w}x{h} differs from the first ({col.width}x{col.height}); "
                    "calibrate one resolution at a time"
                )
            col.add(det(frame.image))
            now = time.monotonic()
            if now - last_print > (0.5 if tty else 5.0):
                print(("\r" if tty else "") + col.summary(), end="" if tty else "\n", file=out, flush=True)
                last_print = now
            if live and not col.missing() and len(col.views) >= max_views:
                break
    except KeyboardInterrupt:
        print("\n(stopped)", file=out)
    finally:
        src.close()
    if col is None:
        raise ConfigError("the source gave no frames")
    print(("\r" if tty else "") + col.summary(), file=out)
    return col


def run(args: argparse.Namespace) -> int:
    try:
        spec = board_from_args(args)
        src = open_source(str(args.source), args.width, args.height)
        live = not Path(str(args.source)).exists() or str(args.source).startswith("/dev/")
        print(f"board: {spec.describe()}", file=sys.stderr)
        col = collect(
            src,
            spec,
            min_views=args.min_views,
            max_views=args.max_views,
            every=args.every,
            max_frames=args.max_frames,
            live=live,
        )
        res = calibrate_views(col, max_rms_px=args.max_rms_px, fix_k3=not args.k3, camera_name=args.camera_name)
        print(res.report())
        cam, note = res.camera, f"calibration at {res.camera.width}x{res.camera.height} (the resolution used)"
        if args.output_size:
            try:
                ow, oh = (int(v) for v in str(args.output_size).lower().split("x"))
            except ValueError:
                raise ConfigError(f"--output-size must be like 1280x960, got {args.output_size!r}") from None
            cam, note = output_camera(res.camera, ow, oh)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        cam.to_yaml(args.out)
        print(f"{note}: wrote {args.out}")
    except CalibrationRefused as exc:
        print(f"rockar calibrate camera: REFUSED: {exc}", file=sys.stderr)
        return 3
    except RockARError as exc:
        print(f"rockar calibrate camera: {exc}", file=sys.stderr)
        return 2
    return 0
