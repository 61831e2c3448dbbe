"""Camera intrinsics from views of a ChArUco board or a checkerboard (issue 24 §1), no rclpy.

- :class:`BoardSpec`: the printed board; :func:`board_image` renders it, :func:`write_board_pdf` prints it
  at its true size.
- :func:`detect_board`: the board's corners in one image (OpenCV ``aruco.CharucoDetector`` or
  ``findChessboardCornersSB``).
- :class:`ViewCollector`: keeps the views that add something (new image positions or tilts) and tracks
  the coverage: which cells of a 4 x 3 image grid hold corners and which tilts (frontal, left / right,
  up / down) were seen; :meth:`ViewCollector.summary` is the terminal progress line.
- :func:`calibrate_views`: plumb_bob intrinsics with ``cv2.calibrateCameraExtended``; a view whose RMS
  reprojection error exceeds 3 x the median is rejected and the rest re-solved; refused
  (:class:`CalibrationRefused`) on too few views, too little coverage or an RMS over ``max_rms_px``.
- :func:`output_camera`: the result at another resolution, scaled when the aspect ratio is the same,
  refused otherwise (the sensor crop is unknown).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from rock_geometry.camera import PinholeCamera
from rock_geometry.errors import ConfigError

__all__ = [
    "BoardDetector",
    "BoardSpec",
    "CalibrationRefused",
    "CameraCalibration",
    "Detection",
    "ViewCollector",
    "board_image",
    "calibrate_views",
    "detect_board",
    "output_camera",
    "write_board_pdf",
]

F64 = NDArray[np.float64]
GRID = (4, 3)  # image coverage cells (columns, rows)
TILT_BINS = ("frontal", "left", "right", "up", "down")
TILT_MIN_DEG = 20.0  # a view tilted more than this about an image axis fills that tilt bin
FRONTAL_MAX_DEG = 15.0


class CalibrationRefused(ConfigError):
    """The views do not support a calibration (the message says why and what to do)."""


@dataclass(frozen=True)
class BoardSpec:
    """A calibration board.

    kind: ``charuco`` or ``checkerboard``; squares_x / squares_y: squares along the width / height;
    square_m: square side [m]; marker_m: ArUco marker side [m] (ChArUco); dictionary: the ArUco dictionary
    name (``cv2.aruco.DICT_*`` without the prefix).
    """

    kind: str = "charuco"
    squares_x: int = 10
    squares_y: int = 7
    square_m: float = 0.025
    marker_m: float = 0.018
    dictionary: str = "5X5_100"

    def __post_init__(self) -> None:
        if self.kind not in ("charuco", "checkerboard"):
            raise ConfigError(f"board kind must be 'charuco' or 'checkerboard', got {self.kind!r}")
        if not (3 <= self.squares_x <= 40 and 3 <= self.squares_y <= 40):
            raise ConfigError(f"board squares must be 3..40 each, got {self.squares_x} x {self.squares_y}")
        if not 0.002 <= self.square_m <= 0.5:
            raise ConfigError(f"board square_m must be 0.002..0.5 m, got {self.square_m}")
        if self.kind == "charuco" and not 0.2 * self.square_m <= self.marker_m < self.square_m:
            raise ConfigError(f"board marker_m {self.marker_m} must be 0.2..1 x square_m {self.square_m}")
        if self.kind == "charuco" and not hasattr(cv2.aruco, f"DICT_{self.dictionary}"):
            raise ConfigError(f"unknown ArUco dictionary {self.dictionary!r} (e.g. 5X5_100, 4X4_50, 6X6_250)")

    @property
    def size_m(self) -> tuple[float, float]:
        """Board width, height [m]."""
        return self.squares_x * self.square_m, self.squares_y * self.square_m

    def charuco(self) -> Any:
        """The OpenCV ``CharucoBoard``."""
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, f"DICT_{self.dictionary}"))
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_m, self.marker_m, d)

    def corner_points(self) -> F64:
        """All inner corners in the board frame (N, 3) [m] (ChArUco: its ids' order)."""
        if self.kind == "charuco":
            return np.asarray(self.charuco().getChessboardCorners(), dtype=np.float64).reshape(-1, 3)
        nx, ny = self.squares_x - 1, self.squares_y - 1
        g = np.stack(np.meshgrid(np.arange(1, nx + 1), np.arange(1, ny + 1)), -1).reshape(-1, 2)
        return np.column_stack([g * self.square_m, np.zeros(len(g))]).astype(np.float64)

    def describe(self) -> str:
        w, h = self.size_m
        extra = f", markers {self.marker_m * 1e3:.1f} mm, DICT_{self.dictionary}" if self.kind == "charuco" else ""
        return (
            f"{self.kind} {self.squares_x} x {self.squares_y} squares of {self.square_m * 1e3:.1f} mm"
            f"{extra} ({w * 1e3:.0f} x {h * 1e3:.0f} mm)"
        )


def board_image(spec: BoardSpec, px_per_square: int = 100, margin_px: int = 0) -> NDArray[np.uint8]:
    """The board as a grey image, ``px_per_square`` pixels per square (+ a white margin)."""
    w, h = spec.squares_x * px_per_square, spec.squares_y * px_per_square
    if spec.kind == "charuco":
        img = spec.charuco().generateImage((w, h), marginSize=0, borderBits=1)
    else:
        yy, xx = np.mgrid[0:h, 0:w]
        img = np.where(((xx // px_per_square) + (yy // px_per_square)) % 2 == 0, 0, 255).astype(np.uint8)
    if margin_px:
        img = cv2.copyMakeBorder(img, margin_px, margin_px, margin_px, margin_px, cv2.BORDER_CONSTANT, value=255)
    return np.ascontiguousarray(img, dtype=np.uint8)


def write_board_pdf(spec: BoardSpec, path: str | Path, paper: str = "A4") -> Path:
    """Print the board at its true size on one page (A4 / A3 / letter, landscape); returns the path.

    Print at 100 % ("actual size") and measure a square: the calibration takes ``square_m`` as printed.
    """
    # Imported here: matplotlib with pyplot takes about 1.4 s to import (measured), and only this function plots.
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    sizes_mm = {"A4": (297.0, 210.0), "A3": (420.0, 297.0), "letter": (279.4, 215.9)}
    if paper not in sizes_mm:
        raise ConfigError(f"paper must be one of {sorted(sizes_mm)}, got {paper!r}")
    pw, ph = sizes_mm[paper]
    bw, bh = (v * 1e3 for v in spec.size_m)
    if bw > pw - 20 or bh > ph - 25:
        raise ConfigError(
            f"board {bw:.0f} x {bh:.0f} mm does not fit on {paper} ({pw:.0f} x {ph:.0f} mm) with "
            "margins; use smaller squares, fewer squares or --paper A3"
        )
    img = board_image(spec, px_per_square=120)
    fig = plt.figure(figsize=(pw / 25.4, ph / 25.4))
    x0, y0 = (pw - bw) / 2, (ph - bh) / 2 + 4
    ax = fig.add_axes((x0 / pw, y0 / ph, bw / pw, bh / ph))
    ax.imshow(img, cmap="gray", vmin=0, vmax=255, interpolation="nearest", aspect="auto")
    ax.set_axis_off()
    fig.text(
        0.5,
        6 / ph,
        f"RockAR calibration board: {spec.describe()}. Print at 100 % and check one square.",
        ha="center",
        fontsize=8,
    )
    out = Path(path)
    fig.savefig(out, format="pdf")
    plt.close(fig)
    return out


@dataclass
class Detection:
    """The board in one image: ``image_points`` (N, 2) [px], ``object_points`` (N, 3) [m], ``ids`` (N,)."""

    image_points: F64
    object_points: F64
    ids: NDArray[np.int64]


def _gray(image: NDArray[Any]) -> NDArray[np.uint8]:
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY if img.shape[2] == 3 else cv2.COLOR_RGBA2GRAY)
    if img.dtype != np.uint8:
        raise ConfigError(f"calibration images must be 8-bit, got {img.dtype}")
    return np.ascontiguousarray(img)


class BoardDetector:
    """Detects one :class:`BoardSpec` in images (keeps the OpenCV detector between frames)."""

    def __init__(self, spec: BoardSpec, min_corners: int = 8) -> None:
        self.spec = spec
        self.min_corners = int(min_corners)
        self._points = spec.corner_points()
        self._det = cv2.aruco.CharucoDetector(spec.charuco()) if spec.kind == "charuco" else None

    def __call__(self, image: NDArray[Any]) -> Detection | None:
        """The detection, or None when the board is not seen (or too few corners are)."""
        gray = _gray(image)
        if self._det is not None:
            corners, ids, _, _ = self._det.detectBoard(gray)
            if ids is None or len(ids) < self.min_corners:
                return None
            ids = np.asarray(ids, dtype=np.int64).reshape(-1)
            uv = np.asarray(corners, dtype=np.float64).reshape(-1, 2)
            return Detection(uv, self._points[ids], ids)
        pattern = (self.spec.squares_x - 1, self.spec.squares_y - 1)
        ok, corners = cv2.findChessboardCornersSB(gray, pattern, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
        if not ok:
            return None
        uv = np.asarray(corners, dtype=np.float64).reshape(-1, 2)
        return Detection(uv, self._points.copy(), np.arange(len(uv), dtype=np.int64))


def detect_board(image: NDArray[Any], spec: BoardSpec) -> Detection | None:
    """One-shot :class:`BoardDetector` (keep a detector for a stream)."""
    return BoardDetector(spec)(image)


def _tilt_deg(det: Detection, width: int, height: int) -> tuple[float, float]:
    """Rough board tilt about the image x (up / down) and y (left / right) axes [deg], from the homography
    with a guessed focal length (the image width): good enough to bin the views."""
    H, _ = cv2.findHomography(det.object_points[:, :2], det.image_points, 0)
    if H is None:
        return 0.0, 0.0
    f = float(width)
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
    M = np.linalg.solve(K, H)
    r1, r2 = M[:, 0], M[:, 1]
    s = 2.0 / (np.linalg.norm(r1) + np.linalg.norm(r2))
    r1, r2 = r1 * s, r2 * s
    n = np.cross(r1, r2)
    n = n / np.linalg.norm(n)
    if n[2] > 0:
        n = -n  # board normal towards the camera
    about_y = float(np.rad2deg(np.arctan2(n[0], -n[2])))
    about_x = float(np.rad2deg(np.arctan2(n[1], -n[2])))
    return about_x, about_y


@dataclass
class ViewCollector:
    """Keeps informative views and tracks coverage (see the module docstring).

    A detection is kept when its corners moved by more than ``min_move_frac`` of the image diagonal
    (median, over the corners it shares) from every kept view, or when it fills a new cell or tilt bin;
    at most ``max_views`` are kept.  ``min_views`` / ``min_cells`` / ``min_tilts``: what a calibration needs.
    """

    width: int
    height: int
    min_views: int = 15
    max_views: int = 40
    min_cells: int = 10
    min_tilts: int = 3
    min_move_frac: float = 0.05
    views: list[Detection] = field(default_factory=list)
    frames: int = 0
    detected: int = 0
    cells: NDArray[np.int64] = field(default_factory=lambda: np.zeros((GRID[1], GRID[0]), dtype=np.int64))
    tilts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(TILT_BINS, 0))

    def _cells_of(self, det: Detection) -> NDArray[np.bool_]:
        gx = np.clip((det.image_points[:, 0] / self.width * GRID[0]).astype(int), 0, GRID[0] - 1)
        gy = np.clip((det.image_points[:, 1] / self.height * GRID[1]).astype(int), 0, GRID[1] - 1)
        m = np.zeros((GRID[1], GRID[0]), dtype=bool)
        m[gy, gx] = True
        return m

    def _tilts_of(self, det: Detection) -> list[str]:
        ax, ay = _tilt_deg(det, self.width, self.height)
        out = []
        if max(abs(ax), abs(ay)) < FRONTAL_MAX_DEG:
            out.append("frontal")
        if ay <= -TILT_MIN_DEG:
            out.append("left")
        if ay >= TILT_MIN_DEG:
            out.append("right")
        if ax <= -TILT_MIN_DEG:
            out.append("up")
        if ax >= TILT_MIN_DEG:
            out.append("down")
        return out

    def add(self, det: Detection | None) -> bool:
        """Count a frame's detection (None = board not seen); True when the view was kept."""
        self.frames += 1
        if det is None:
            return False
        self.detected += 1
        if len(self.views) >= self.max_views:
            return False
        cells = self._cells_of(det)
        tilts = self._tilts_of(det)
        new_cover = bool(np.any(cells & (self.cells == 0))) or any(self.tilts[t] == 0 for t in tilts)
        diag = float(np.hypot(self.width, self.height))
        for v in self.views:
            common, i1, i2 = np.intersect1d(det.ids, v.ids, return_indices=True)
            if len(common) >= 0.5 * len(det.ids):
                move = float(np.median(np.linalg.norm(det.image_points[i1] - v.image_points[i2], axis=1)))
                if move < self.min_move_frac * diag and not new_cover:
                    return False
        self.views.append(det)
        self.cells += cells
        for t in tilts:
            self.tilts[t] += 1
        return True

    @property
    def cells_covered(self) -> int:
        return int(np.count_nonzero(self.cells))

    @property
    def tilts_covered(self) -> int:
        return sum(1 for v in self.tilts.values() if v > 0)

    def missing(self) -> list[str]:
        """What is still needed (empty = ready to calibrate)."""
        out = []
        if len(self.views) < self.min_views:
            out.append(f"{self.min_views - len(self.views)} more views")
        if self.cells_covered < self.min_cells:
            empty = [
                f"{['left', 'centre', 'right', 'far-right'][c] if GRID[0] == 4 else c}-"
                f"{['top', 'middle', 'bottom'][r] if GRID[1] == 3 else r}"
                for r in range(GRID[1])
                for c in range(GRID[0])
                if self.cells[r, c] == 0
            ]
            out.append(f"corners in {self.min_cells - self.cells_covered} more image cells (empty: {', '.join(empty)})")
        if self.tilts_covered < self.min_tilts:
            todo = [t for t, n in self.tilts.items() if n == 0]
            out.append(f"{self.min_tilts - self.tilts_covered} more tilts (not seen: {', '.join(todo)})")
        return out

    def summary(self) -> str:
        """One progress line: views, coverage grid, tilts, what is missing."""
        grid = "/".join("".join("#" if self.cells[r, c] else "." for c in range(GRID[0])) for r in range(GRID[1]))
        tilts = " ".join(f"{t}{'+' if n else '-'}" for t, n in self.tilts.items())
        miss = self.missing()
        return (
            f"frames {self.frames} board {self.detected} views {len(self.views)}/{self.min_views} "
            f"cells [{grid}] {self.cells_covered}/{self.min_cells} tilts {tilts}"
            f" | {'ready' if not miss else 'need ' + '; '.join(miss)}"
        )


@dataclass
class CameraCalibration:
    """Result: the camera at the calibration resolution, the RMS [px], per-view RMS [px] of the views used,
    the indexes of the rejected views (in the collector's order) and their RMS [px]."""

    camera: PinholeCamera
    rms_px: float
    view_rms_px: list[float]
    rejected: list[int]
    rejected_rms_px: list[float]
    n_views: int

    def report(self) -> str:
        c = self.camera
        lines = [
            f"plumb_bob {c.width}x{c.height}: fx {c.fx:.2f} fy {c.fy:.2f} cx {c.cx:.2f} cy {c.cy:.2f} px, "
            f"D {np.array2string(c.D, precision=4)}",
            f"RMS {self.rms_px:.3f} px over {self.n_views} views (per view: "
            f"{', '.join(f'{e:.2f}' for e in self.view_rms_px)})",
        ]
        if self.rejected:
            worst = ", ".join(f"#{i} {e:.2f} px" for i, e in zip(self.rejected, self.rejected_rms_px))
            lines.append(f"rejected {len(self.rejected)} views over 3x the median: {worst}")
        return "\n".join(lines)


def _solve(views: list[Detection], size: tuple[int, int], flags: int) -> tuple[float, F64, F64, F64]:
    obj = [v.object_points.astype(np.float32).reshape(-1, 1, 3) for v in views]
    img = [v.image_points.astype(np.float32).reshape(-1, 1, 2) for v in views]
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-9)
    K0, D0 = np.eye(3), np.zeros(5)
    rms, K, D, _, _, _, _, per_view = cv2.calibrateCameraExtended(obj, img, size, K0, D0, flags=flags, criteria=crit)
    return (
        float(rms),
        np.asarray(K, np.float64),
        np.asarray(D, np.float64).reshape(-1),
        np.asarray(per_view, np.float64).ravel(),
    )


def calibrate_views(
    collector: ViewCollector, *, max_rms_px: float = 1.0, fix_k3: bool = True, camera_name: str = "camera"
) -> CameraCalibration:
    """plumb_bob calibration of the collected views (see the module docstring); CalibrationRefused says why."""
    n_seen = collector.detected
    if n_seen == 0:
        raise CalibrationRefused(
            f"the board was never seen in {collector.frames} frames: check that the board "
            "settings (kind, squares, dictionary) match the printed board, the focus and the "
            "light"
        )
    miss = collector.missing()
    if miss:
        raise CalibrationRefused(
            f"not enough views to calibrate ({len(collector.views)} kept of {n_seen} frames "
            f"with the board): need {'; '.join(miss)}. Move the board over the whole image "
            "and tilt it by 20-40 deg left, right, up and down"
        )
    size = (collector.width, collector.height)
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    views = list(collector.views)
    idx = list(range(len(views)))
    rms, K, D, per = _solve(views, size, flags)
    med = float(np.median(per))
    bad = [i for i, e in zip(idx, per) if e > 3.0 * med]
    bad_rms = [float(e) for e in per if e > 3.0 * med]
    if bad:
        keep = [i for i in idx if i not in bad]
        if len(keep) < collector.min_views:
            raise CalibrationRefused(
                f"{len(bad)} of {len(views)} views have a reprojection error over 3x the median "
                f"({med:.2f} px); {len(keep)} remain, {collector.min_views} needed: record "
                "sharper views (less motion blur, board flat)"
            )
        idx = keep
        rms, K, D, per = _solve([views[i] for i in idx], size, flags)
    if not np.isfinite(rms) or rms > max_rms_px:
        raise CalibrationRefused(
            f"reprojection RMS {rms:.3f} px > {max_rms_px} px: the board is not flat, the "
            "square size is wrong, or the views are blurred; re-record"
        )
    D5 = np.zeros(5)
    D5[: min(5, D.size)] = D[:5]
    cam = PinholeCamera(size[0], size[1], K, D5, camera_name=camera_name)
    return CameraCalibration(cam, rms, [float(e) for e in per], bad, bad_rms, len(idx))


def output_camera(cam: PinholeCamera, width: int, height: int) -> tuple[PinholeCamera, str]:
    """The calibration at ``width x height``: the same, scaled (same aspect ratio, the message says so), or
    a :class:`CalibrationRefused` for another aspect ratio."""
    if (width, height) == (cam.width, cam.height):
        return cam, f"calibration at {width}x{height} (the resolution used)"
    if abs(width / height - cam.width / cam.height) > 0.005 * cam.width / cam.height:
        raise CalibrationRefused(
            f"output {width}x{height} has another aspect ratio than the calibration "
            f"{cam.width}x{cam.height}: the sensor crop is unknown; calibrate at "
            f"{width}x{height}"
        )
    f = width / cam.width
    out = cam.scaled(f)
    if (out.width, out.height) != (width, height):
        raise CalibrationRefused(
            f"scaling {cam.width}x{cam.height} by {f:.4f} gives {out.width}x{out.height}, "
            f"not {width}x{height}; calibrate at {width}x{height}"
        )
    return out, f"calibrated at {cam.width}x{cam.height}, SCALED by {f:.4f} to {width}x{height} (same aspect ratio)"
