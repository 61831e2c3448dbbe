"""Pinhole camera with OpenCV ``plumb_bob`` distortion and calibration YAML (CameraInfo: rock_msgs_py.camera_msgs).

Frames and units
----------------
Points are in the ``camera_optical`` frame (z forward, x right, y down) [m].  Pixel
coordinates ``(u, v)`` follow OpenCV / ROS: u to the right, v down, the *centre* of the
top-left pixel is (0, 0).  ``K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` [px].

Distortion ``plumb_bob`` (OpenCV's 5-coefficient model, D = (k1, k2, p1, p2, k3)), on the
normalised coordinates ``x = X/Z, y = Y/Z``, ``r^2 = x^2 + y^2``::

    radial = 1 + k1 r^2 + k2 r^4 + k3 r^6
    xd = x radial + 2 p1 x y + p2 (r^2 + 2 x^2)
    yd = y radial + p1 (r^2 + 2 y^2) + 2 p2 x y
    u = fx xd + s yd + cx,   v = fy yd + cy

Points behind the camera
------------------------
:meth:`PinholeCamera.project` returns **NaN** for the rows of points with ``Z <= min_depth``
(default 1e-6 m) — they have no image.  Use ``np.isfinite(uv[:, 0])`` as the validity
mask, and :meth:`PinholeCamera.in_image` to also test the image bounds.
:meth:`PinholeCamera.project_with_jacobian` does the same for ``uv`` and ``J``.

YAML
----
:meth:`PinholeCamera.from_yaml` / :meth:`PinholeCamera.to_yaml` use the
``camera_calibration_parsers`` layout (``image_width``, ``image_height``, ``camera_name``,
``camera_matrix{rows, cols, data}``, ``distortion_model``, ``distortion_coefficients``,
``rectification_matrix``, ``projection_matrix``), i.e. the files written by the ROS
``camera_calibration`` tool and read by ``camera_info_manager``.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray

from rock_geometry.errors import ConfigError, ConversionError
from rock_geometry.limits import check_image_size

__all__ = ["SUPPORTED_MODELS", "CameraInfoLike", "PinholeCamera"]

SUPPORTED_MODELS = ("plumb_bob",)
F64 = NDArray[np.float64]


class _RoiLike(Protocol):
    x_offset: int
    y_offset: int
    width: int
    height: int


class CameraInfoLike(Protocol):
    """The fields of ``sensor_msgs/CameraInfo`` that :meth:`PinholeCamera.from_camera_info` reads."""

    width: int
    height: int
    distortion_model: str
    d: Any
    k: Any
    r: Any
    p: Any
    binning_x: int
    binning_y: int
    roi: _RoiLike


def _as_points_f(points: ArrayLike, dim: int, name: str) -> NDArray[np.floating[Any]]:
    """Like :func:`_as_points` but keeps float32 input as is (the kernels take both)."""
    P = np.asarray(points)
    if P.dtype not in (np.float32, np.float64):
        P = P.astype(np.float64)
    if P.ndim == 1 and P.shape[0] == dim:
        P = P[None, :]
    if P.ndim != 2 or P.shape[1] != dim:
        raise ConversionError(f"{name} must have shape (N, {dim}), got {np.shape(points)}")
    return P


#: from this many points on the compiled kernels (:mod:`rock_geometry._camera_kernels`) run, imported then; fewer
#: run the numpy twins below (the same values, bit for bit) unless the process has loaded numba anyway: a process
#: that only ever projects a few hundred points (the VIO's tracks) then never loads numba and LLVM
COMPILED_MIN_POINTS = 2048


def _kernels() -> Any:
    from rock_geometry import _camera_kernels  # numba only where it is used

    return _camera_kernels


_NUMPY_ONLY = False


def numpy_only() -> None:
    """From now on this process projects and undistorts on the numpy twins whatever the point count (the same
    values): for a process that must never load numba and LLVM (~150 MB resident, issue 28 §2) although it may
    project a few thousand points at once (the edge tracker node's template sketch)."""
    global _NUMPY_ONLY
    _NUMPY_ONLY = True


def _compiled(n: int) -> Any | None:
    """The compiled kernels' module for ``n`` points, or None for the numpy twins."""
    if _NUMPY_ONLY:
        return None
    return _kernels() if n >= COMPILED_MIN_POINTS or "numba" in sys.modules else None


def _distort(x: F64, y: F64, D: F64) -> tuple[F64, F64, F64, F64, F64, F64]:
    """plumb_bob of normalised (x, y): (xd, yd, x², y², x y, r²), as the kernels compute them."""
    k1, k2, p1, p2, k3 = D.tolist()
    x2, y2, xy = x * x, y * y, x * y
    r2 = x2 + y2
    rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * rad + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x2)
    yd = y * rad + p1 * (r2 + 2.0 * y2) + 2.0 * p2 * xy
    return xd, yd, x2, y2, xy, r2


def _distort_derivatives(x: F64, y: F64, x2: F64, y2: F64, xy: F64, r2: F64, D: F64) -> tuple[F64, F64, F64]:
    """(d xd / dx, d xd / dy = d yd / dx, d yd / dy) of plumb_bob."""
    k1, k2, p1, p2, k3 = D.tolist()
    rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    dr = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d rad / d r2
    a00 = rad + 2.0 * x2 * dr + 2.0 * p1 * y + 6.0 * p2 * x
    a01 = 2.0 * xy * dr + 2.0 * p1 * x + 2.0 * p2 * y
    a11 = rad + 2.0 * y2 * dr + 6.0 * p1 * y + 2.0 * p2 * x
    return a00, a01, a11


def _project_np(P: NDArray[np.floating[Any]], R: F64, t: F64, K: F64, D: F64, min_depth: float, out: F64) -> None:
    """numpy twin of ``project_kernel``: out[i] = pixel of R @ P[i] + t (NaN if its Z <= min_depth)."""
    px, py, pz = (P[:, j].astype(np.float64) for j in range(3))
    X = R[0, 0] * px + R[0, 1] * py + R[0, 2] * pz + t[0]
    Y = R[1, 0] * px + R[1, 1] * py + R[1, 2] * pz + t[1]
    Z = R[2, 0] * px + R[2, 1] * py + R[2, 2] * pz + t[2]
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        xd, yd = _distort(X / Z, Y / Z, D)[:2]
        out[:, 0] = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
        out[:, 1] = K[1, 1] * yd + K[1, 2]
    out[~(min_depth < Z)] = np.nan


def _project_jac_np(P: NDArray[np.floating[Any]], K: F64, D: F64, min_depth: float, uv: F64, J: F64) -> None:
    """numpy twin of ``project_jac_kernel``: uv[i] = pixel of P[i], J[i] = d(u, v) / d(X, Y, Z)."""
    X, Y, Z = (P[:, j].astype(np.float64) for j in range(3))
    fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        iz = 1.0 / Z
        x = X * iz
        y = Y * iz
        xd, yd, x2, y2, xy, r2 = _distort(x, y, D)
        uv[:, 0] = fx * xd + s * yd + cx
        uv[:, 1] = fy * yd + cy
        a00, a01, a11 = _distort_derivatives(x, y, x2, y2, xy, r2, D)
        # d(u, v)/d(x, y) = [[fx, s], [0, fy]] @ [[a00, a01], [a01, a11]]; d(x, y)/d(X, Y, Z) = [[iz, 0, -x iz], …]
        b00 = fx * a00 + s * a01
        b01 = fx * a01 + s * a11
        b10 = fy * a01
        b11 = fy * a11
        J[:, 0, 0] = b00 * iz
        J[:, 0, 1] = b01 * iz
        J[:, 0, 2] = -(b00 * x + b01 * y) * iz
        J[:, 1, 0] = b10 * iz
        J[:, 1, 1] = b11 * iz
        J[:, 1, 2] = -(b10 * x + b11 * y) * iz
    bad = ~(min_depth < Z)
    uv[bad] = np.nan
    J[bad] = np.nan


def _undistort_np(Q: F64, D: F64, iterations: int, tol: float, out: F64) -> None:
    """numpy twin of ``undistort_kernel``: per point Gauss-Newton on distort(x, y) = Q[i] from (x, y) = Q[i], each
    point stopping where the kernel's loop does (its own update under ``tol``, or a singular step); NaN where it
    does not converge."""
    qx, qy = Q[:, 0].copy(), Q[:, 1].copy()
    x, y = qx.copy(), qy.copy()
    live = np.arange(len(Q))  # the points still iterating
    xa, ya, qxa, qya = x, y, qx, qy
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for _ in range(iterations):
            if not live.size:
                break
            xd, yd, x2, y2, xy, r2 = _distort(xa, ya, D)
            rx = xd - qxa
            ry = yd - qya
            a00, a01, a11 = _distort_derivatives(xa, ya, x2, y2, xy, r2, D)
            det = a00 * a11 - a01 * a01
            singular = (det == 0.0) | ~np.isfinite(det)
            dx = (a11 * rx - a01 * ry) / det
            dy = (-a01 * rx + a00 * ry) / det
            xa = np.where(singular, xa, xa - dx)
            ya = np.where(singular, ya, ya - dy)
            done = singular | ((np.abs(dx) <= tol) & (np.abs(dy) <= tol))
            if done.any():
                x[live[done]] = xa[done]
                y[live[done]] = ya[done]
                go = ~done
                live, xa, ya, qxa, qya = live[go], xa[go], ya[go], qxa[go], qya[go]
        x[live] = xa
        y[live] = ya
        # final residual check: a point outside the invertible field does not converge
        xd, yd = _distort(x, y, D)[:2]
        ok = (np.abs(xd - qx) < 1e-9) & (np.abs(yd - qy) < 1e-9)
    out[:, 0] = np.where(ok, x, np.nan)
    out[:, 1] = np.where(ok, y, np.nan)


def _as_points(points: ArrayLike, dim: int, name: str) -> F64:
    P = np.asarray(points, dtype=np.float64)
    if P.ndim == 1 and P.shape[0] == dim:
        P = P[None, :]
    if P.ndim != 2 or P.shape[1] != dim:
        raise ConversionError(f"{name} must have shape (N, {dim}), got {np.shape(points)}")
    return P


@dataclass(eq=False)
class PinholeCamera:
    """A calibrated pinhole camera (image size [px], K [px], plumb_bob D).

    ``R`` (3x3 rectification) and ``P`` (3x4 projection) are kept only to round-trip
    CameraInfo / YAML; the model itself projects raw (distorted) pixels with K and D.
    """

    width: int
    height: int
    K: F64
    D: F64 = field(default_factory=lambda: np.zeros(5))
    distortion_model: str = "plumb_bob"
    camera_name: str = "camera"
    R: F64 | None = None
    P: F64 | None = None
    min_depth: float = 1e-6

    def __post_init__(self) -> None:
        try:
            self.width, self.height = int(self.width), int(self.height)
        except (TypeError, ValueError) as exc:
            raise ConversionError(f"camera size must be integers, got {self.width!r} x {self.height!r}") from exc
        if self.width <= 0 or self.height <= 0:
            raise ConversionError(f"camera size must be positive, got {self.width} x {self.height}")
        K = np.asarray(self.K, dtype=np.float64)
        if K.size != 9:
            raise ConversionError(f"camera matrix K must be 3x3, got shape {K.shape}")
        K = K.reshape(3, 3).copy()
        if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0 or K[1, 0] or K[2, 0] or K[2, 1] or K[2, 2] != 1:
            raise ConversionError(
                f"camera matrix K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, got\n{K}"
            )
        self.K = K
        model = self.distortion_model or "plumb_bob"
        if model not in SUPPORTED_MODELS:
            raise ConversionError(
                f"distortion model {model!r} is not supported (supported: {', '.join(SUPPORTED_MODELS)}); "
                "recalibrate with the plumb_bob model"
            )
        self.distortion_model = model
        D = np.asarray(self.D, dtype=np.float64).reshape(-1)
        if D.size > 5 and np.any(D[5:] != 0):
            raise ConversionError(f"plumb_bob takes at most 5 coefficients (k1, k2, p1, p2, k3), got {D.tolist()}")
        if not np.all(np.isfinite(D)):
            raise ConversionError(f"distortion coefficients contain NaN / inf: {D.tolist()}")
        self.D = np.concatenate([D[:5], np.zeros(5 - min(D.size, 5))])
        if self.R is not None:
            R = np.asarray(self.R, dtype=np.float64)
            if R.size != 9:
                raise ConversionError(f"rectification matrix R must be 3x3, got shape {R.shape}")
            self.R = R.reshape(3, 3).copy()
        if self.P is not None:
            Pm = np.asarray(self.P, dtype=np.float64)
            if Pm.size != 12:
                raise ConversionError(f"projection matrix P must be 3x4, got shape {Pm.shape}")
            self.P = Pm.reshape(3, 4).copy()

    def __eq__(self, other: object) -> bool:
        """Same size, model, K, D, R and P (exact)."""
        if not isinstance(other, PinholeCamera):
            return NotImplemented
        return (
            (self.width, self.height, self.distortion_model) == (other.width, other.height, other.distortion_model)
            and np.array_equal(self.K, other.K)
            and np.array_equal(self.D, other.D)
            and np.array_equal(self.rectification, other.rectification)
            and np.array_equal(self.projection, other.projection)
        )

    __hash__ = None  # type: ignore[assignment]  # mutable

    # --- intrinsics ------------------------------------------------------------
    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) [px]."""
        return self.width, self.height

    @property
    def rectification(self) -> F64:
        return np.eye(3) if self.R is None else self.R

    @property
    def projection(self) -> F64:
        """P (3x4); defaults to [K | 0] for an unrectified monocular camera."""
        if self.P is not None:
            return self.P
        return np.hstack([self.K, np.zeros((3, 1))])

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.D != 0))

    # --- distortion in normalised coordinates ------------------------------------
    def distort_normalized(self, xy: ArrayLike) -> F64:
        """Undistorted normalised coordinates ``(N, 2)`` (x/z, y/z) -> distorted normalised ``(N, 2)``."""
        P = _as_points(xy, 2, "normalised points")
        k1, k2, p1, p2, k3 = self.D
        x, y = P[:, 0], P[:, 1]
        x2, y2, xy_ = x * x, y * y, x * y
        r2 = x2 + y2
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * xy_ + p2 * (r2 + 2.0 * x2)
        yd = y * radial + p1 * (r2 + 2.0 * y2) + 2.0 * p2 * xy_
        return np.stack([xd, yd], axis=-1)

    def _to_pixels(self, xyd: F64) -> F64:
        K = self.K
        u = K[0, 0] * xyd[:, 0] + K[0, 1] * xyd[:, 1] + K[0, 2]
        v = K[1, 1] * xyd[:, 1] + K[1, 2]
        return np.stack([u, v], axis=-1)

    def _from_pixels(self, px: F64) -> F64:
        K = self.K
        yd = (px[:, 1] - K[1, 2]) / K[1, 1]
        xd = (px[:, 0] - K[0, 2] - K[0, 1] * yd) / K[0, 0]
        return np.stack([xd, yd], axis=-1)

    def undistort_normalized(self, xyd: ArrayLike, iterations: int = 20, tol: float = 1e-12) -> F64:
        """Distorted normalised ``(N, 2)`` -> undistorted normalised ``(N, 2)`` (inverse of distort_normalized).

        Gauss-Newton on ``distort(x) = xd`` started at ``x = xd``, ``iterations`` at most,
        stopping when every update is below ``tol``.  Converges to the same point as
        ``cv2.undistortPoints`` run to convergence (OpenCV's default is 5 fixed-point
        steps, which is less accurate for strong distortion).  Points where the model does
        not invert (outside the calibrated field) come back as NaN.
        """
        Q = _as_points(xyd, 2, "distorted normalised points")
        if not self.has_distortion:
            return Q.copy()
        out = np.empty_like(Q)
        k = _compiled(len(Q))
        undistort = _undistort_np if k is None else k.undistort_kernel
        undistort(np.ascontiguousarray(Q), self.D, int(iterations), float(tol), out)
        return out

    # --- projection ------------------------------------------------------------------
    def project(self, points_cam: ArrayLike) -> F64:
        """Points ``(N, 3)`` in camera_optical [m] -> distorted pixels (N, 2) [px]; NaN where Z <= min_depth.

        float32 or float64 input; float64 output.  Compiled (numba, :data:`COMPILED_MIN_POINTS`): ~15 ms per
        1 M points.
        """
        P = _as_points_f(points_cam, 3, "points_cam")
        out = np.empty((P.shape[0], 2))
        k = _compiled(len(P))
        project = _project_np if k is None else k.project_kernel
        project(P, np.eye(3), np.zeros(3), self.K, self.D, float(self.min_depth), out)
        return out

    def project_world(self, points_world: ArrayLike, T_camera_world: ArrayLike) -> F64:
        """Points ``(N, 3)`` in the world (e.g. slope) frame -> pixels ``(N, 2)`` (NaN behind the camera).

        ``T_camera_world`` (4x4) maps world coordinates into the camera frame, i.e. it is
        ``invert(T_world_camera)``.  The transform is fused into the projection (no (N, 3)
        temporary).
        """
        P = _as_points_f(points_world, 3, "points_world")
        T = np.asarray(T_camera_world, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ConversionError(f"T_camera_world must be a finite 4x4 transform, got shape {T.shape}:\n{T}")
        out = np.empty((P.shape[0], 2))
        k = _compiled(len(P))
        project = _project_np if k is None else k.project_kernel
        project(P, np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]), self.K, self.D, self.min_depth, out)
        return out

    def project_with_jacobian(self, points_cam: ArrayLike) -> tuple[F64, F64]:
        """Pixels ``uv (N, 2)`` and ``J (N, 2, 3)`` = d(u, v) / d(X, Y, Z) of the camera-frame point.

        Includes the distortion.  Rows with Z <= min_depth are NaN in both.  For the
        derivative w.r.t. a pose increment chain this with d(point)/d(xi).
        """
        P = _as_points_f(points_cam, 3, "points_cam")
        uv = np.empty((P.shape[0], 2))
        J = np.empty((P.shape[0], 2, 3))
        k = _compiled(len(P))
        project = _project_jac_np if k is None else k.project_jac_kernel
        project(P, self.K, self.D, float(self.min_depth), uv, J)
        return uv, J

    def unproject(self, px: ArrayLike, depth: ArrayLike) -> F64:
        """Distorted pixels ``(N, 2)`` + z-depth [m] (scalar or (N,)) -> camera-frame points ``(N, 3)``.

        ``depth`` is the Z coordinate (as in depth images), not the range along the ray.
        """
        xy = self.undistort_points(px)
        d = np.broadcast_to(np.asarray(depth, dtype=np.float64), (xy.shape[0],))
        return np.stack([xy[:, 0] * d, xy[:, 1] * d, d], axis=-1)

    def undistort_points(self, px: ArrayLike, to_pixels: bool = False) -> F64:
        """Distorted pixels ``(N, 2)`` -> undistorted **normalised** coordinates (x/z, y/z) ``(N, 2)``.

        With ``to_pixels=True`` the result is in pixels of the ideal (distortion-free)
        camera with the same K, like ``cv2.undistortPoints(px, K, D, P=K)``.
        """
        Q = _as_points(px, 2, "pixels")
        xy = self.undistort_normalized(self._from_pixels(Q))
        return self._to_pixels(xy) if to_pixels else xy

    def in_image(self, uv: ArrayLike, margin: float = 0.0) -> NDArray[np.bool_]:
        """Mask of pixels inside the image, ``margin`` [px] away from the border; False for NaN rows."""
        U = _as_points(uv, 2, "uv")
        with np.errstate(invalid="ignore"):
            return (
                (U[:, 0] >= -0.5 + margin)
                & (U[:, 0] <= self.width - 0.5 - margin)
                & (U[:, 1] >= -0.5 + margin)
                & (U[:, 1] <= self.height - 0.5 - margin)
            )

    # --- pyramids ---------------------------------------------------------------------
    def scaled(self, factor: float) -> PinholeCamera:
        """The same camera for an image resized by ``factor`` (area / bilinear resize, binning, rendering).

        Pixel centres are kept consistent for a resize that maps the image *area* (``cv2.resize``,
        sensor binning, rendering at the new size): ``c' = (c + 0.5) * factor - 0.5``; focal
        lengths and skew scale by ``factor``; size is ``floor(size * factor + 0.5)`` (what pyrDown
        gives for odd sizes); D is unchanged (it acts on normalised coordinates).  A
        ``cv2.pyrDown`` level is *not* this: pyrDown centres output pixel ``i`` on input pixel
        ``2 i``, so its principal point is ``c * factor`` (0.25 px apart from the formula above at
        0.5); see ``rock_tracking.tracker.moving_edges.pyramid_camera``.
        """
        f = float(factor)
        if not np.isfinite(f) or f <= 0:
            raise ConversionError(f"scale factor must be positive and finite, got {factor!r}")
        S = np.diag([f, f, 1.0])
        K = S @ self.K
        K[0, 2] = (self.K[0, 2] + 0.5) * f - 0.5
        K[1, 2] = (self.K[1, 2] + 0.5) * f - 0.5
        P = None
        if self.P is not None:
            P = S @ self.P
            P[0, 2] = (self.P[0, 2] + 0.5) * f - 0.5
            P[1, 2] = (self.P[1, 2] + 0.5) * f - 0.5
        return PinholeCamera(
            width=max(1, int(np.floor(self.width * f + 0.5))),
            height=max(1, int(np.floor(self.height * f + 0.5))),
            K=K,
            D=self.D.copy(),
            distortion_model=self.distortion_model,
            camera_name=self.camera_name,
            R=None if self.R is None else self.R.copy(),
            P=P,
            min_depth=self.min_depth,
        )

    def check_image_size(self, width: int, height: int, source: str) -> None:
        """Raise :class:`ConfigError` if an image of ``width x height`` does not match this calibration.

        ``source`` names where the image came from (topic or file) for the message.
        """
        if (int(width), int(height)) != (self.width, self.height):
            raise ConfigError(
                f"{source}: image is {width}x{height} but the camera calibration '{self.camera_name}' is "
                f"{self.width}x{self.height}; use the calibration of this camera or scaled() it to the image size"
            )

    # --- CameraInfo ---------------------------------------------------------------------
    @classmethod
    def from_camera_info(cls, msg: CameraInfoLike) -> PinholeCamera:
        """``sensor_msgs/CameraInfo`` (or any object with its fields) -> camera.

        Binning / ROI other than full-frame raise ConversionError.
        """
        check_image_size(msg.width, msg.height, what="CameraInfo")  # a size no buffer may be made for
        bx, by = int(msg.binning_x), int(msg.binning_y)
        if bx > 1 or by > 1:
            raise ConversionError(f"CameraInfo binning {bx}x{by} is not supported; publish full-resolution info")
        roi = msg.roi
        if roi.width and (roi.width, roi.height, roi.x_offset, roi.y_offset) != (msg.width, msg.height, 0, 0):
            raise ConversionError(
                f"CameraInfo ROI {roi.width}x{roi.height}+{roi.x_offset}+{roi.y_offset} is not supported; "
                "publish full-frame info"
            )
        K = np.asarray(msg.k, dtype=np.float64)
        if not np.any(K):
            raise ConversionError("CameraInfo has an all-zero K: the camera is not calibrated")
        P = np.asarray(msg.p, dtype=np.float64)
        R = np.asarray(msg.r, dtype=np.float64)
        return cls(
            width=msg.width,
            height=msg.height,
            K=K,
            D=np.asarray(msg.d, dtype=np.float64),
            distortion_model=msg.distortion_model or "plumb_bob",
            R=R if np.any(R) else None,
            P=P if np.any(P) else None,
        )

    # --- YAML (camera_calibration_parsers) ------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The camera_calibration_parsers YAML structure as a dict."""

        def mat(a: F64, rows: int, cols: int) -> dict[str, Any]:
            return {"rows": rows, "cols": cols, "data": [float(v) for v in np.asarray(a).reshape(-1)]}

        return {
            "image_width": self.width,
            "image_height": self.height,
            "camera_name": self.camera_name,
            "camera_matrix": mat(self.K, 3, 3),
            "distortion_model": self.distortion_model,
            "distortion_coefficients": mat(self.D, 1, 5),
            "rectification_matrix": mat(self.rectification, 3, 3),
            "projection_matrix": mat(self.projection, 3, 4),
        }

    def to_yaml(self, path: str | Path) -> None:
        """Write the camera_calibration_parsers YAML file (same layout as ROS ``camera_calibration``)."""
        Path(path).write_text(yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=None))

    @classmethod
    def from_dict(cls, data: Any, source: str = "<dict>") -> PinholeCamera:
        """Camera from the camera_calibration_parsers structure; ConfigError names ``source`` and the key."""
        if not isinstance(data, dict):
            raise ConfigError(f"{source}: expected a camera calibration mapping, got {type(data).__name__}")

        def need(key: str) -> Any:
            if key not in data:
                raise ConfigError(f"{source}: camera calibration is missing '{key}'")
            return data[key]

        def mat(key: str, rows: int, cols: int | None, required: bool = True) -> F64 | None:
            if key not in data and not required:
                return None
            m = need(key)
            try:
                vals = np.asarray(m["data"], dtype=np.float64).reshape(-1)
                r, c = int(m.get("rows", rows)), int(m.get("cols", vals.size // max(rows, 1)))
            except (TypeError, KeyError, ValueError) as exc:
                raise ConfigError(f"{source}: '{key}' must be {{rows, cols, data: [...]}}, got {m!r}") from exc
            if r * c != vals.size or (r != rows) or (cols is not None and c != cols):
                want = f"{rows}x{cols}" if cols else f"{rows}xN"
                raise ConfigError(f"{source}: '{key}' must be {want} with rows*cols values, got {r}x{c}, {vals.size}")
            return vals.reshape(r, c)

        try:
            cam = cls(
                width=int(need("image_width")),
                height=int(need("image_height")),
                K=mat("camera_matrix", 3, 3),  # type: ignore[arg-type]
                D=mat("distortion_coefficients", 1, None).reshape(-1),  # type: ignore[union-attr]
                distortion_model=str(data.get("distortion_model", "plumb_bob")),
                camera_name=str(data.get("camera_name", "camera")),
                R=mat("rectification_matrix", 3, 3, required=False),
                P=mat("projection_matrix", 3, 4, required=False),
            )
        except ConversionError as exc:
            raise ConfigError(f"{source}: {exc}") from exc
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{source}: bad camera calibration value: {exc}") from exc
        return cam

    @classmethod
    def from_yaml(cls, path: str | Path) -> PinholeCamera:
        """Read a camera_calibration_parsers YAML file; ConfigError names the file and what is wrong."""
        p = Path(path)
        try:
            data = yaml.safe_load(p.read_text())
        except OSError as exc:
            raise ConfigError(f"{p}: cannot read camera calibration: {exc}") from exc
        except yaml.YAMLError as exc:
            raise ConfigError(f"{p}: camera calibration is not valid YAML: {exc}") from exc
        return cls.from_dict(data, source=str(p))


def warm_kernels() -> None:
    """Load (or compile) the compiled kernels and run them once on a tiny camera with distortion: the undistortion
    kernel only runs for a camera that has some, which a node's synthetic warm-up camera usually has not (the
    warm-up of a node that projects large point sets calls this, so its first real camera_info does not load
    or compile them).  This imports numba."""
    kernels = _kernels()
    K = np.array([[120.0, 0.0, 79.5], [0.0, 120.0, 59.5], [0.0, 0.0, 1.0]])
    D = np.array([1e-3, 0.0, 0.0, 0.0, 0.0])
    kernels.undistort_kernel(np.array([[-0.5, -0.3], [0.0, 0.0]]), D, 20, 1e-12, np.empty((2, 2)))
    kernels.project_kernel(np.array([[0.1, 0.0, 2.0]]), np.eye(3), np.zeros(3), K, D, 1e-6, np.empty((1, 2)))
