"""The edge template: 3-D model edges the edge tracker projects and aligns (paper §2.3–2.4).

File format (``template.json``, ``format_version`` 1; see docs/ARCHITECTURE.md)::

    {
      "format_version": 1,
      "kind": "PRO_SP" | "CENTER" | "ALL" | "CAO",
      "segments":      [[[x,y,z],[x,y,z]], ...],        # slope frame [m]
      "face_normals":  [[[nx,ny,nz],[nx,ny,nz]], ...],  # outward unit normals of the faces on each side
      "plane_ids":     [int, ...],                       # source structural plane (-1 none)
      "T_slope_camera_init": 4x4,                        # predefined initial pose (camera -> slope)
      "camera": {"width", "height", "K": 3x3, "D": [k1,k2,p1,p2,k3], "distortion_model": "plumb_bob"},
      "origin": [x,y,z],                                 # georeferenced offset of the slope frame [m]
      "params": {...},                                   # how it was built
      "patches": {"vertices": [[x,y,z]...], "faces": [[i,j,k]...]}   # optional template surface
    }

A side without a face (a contour edge of a patch) has a NaN normal.  JSON has
no NaN, so such a side is written as ``[null, null, null]``; the reader also
accepts Python's ``NaN`` literal.

Frames: ``T_slope_camera_init`` maps camera coordinates (x right, y down, z
forward, OpenCV) into the slope frame; ViSP's ``cMo`` is its inverse.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rock_geometry.errors import FormatVersionError, RockARError

__all__ = [
    "FORMAT_VERSION",
    "KINDS",
    "EdgeTemplate",
    "TemplateError",
    "camera_dict",
    "edge_lengths",
    "from_segments",
    "load_template",
    "save_template",
    "template_line_list",
    "visible_edges",
]

FORMAT_VERSION = 1
KINDS = ("PRO_SP", "CENTER", "ALL", "CAO")
TEMPLATE_FILENAME = "template.json"


class TemplateError(RockARError, ValueError):
    """A template cannot be built or read (bad geometry, nothing to track, malformed file)."""


def camera_dict(
    K: ArrayLike,
    width: int,
    height: int,
    D: ArrayLike | None = None,
    distortion_model: str = "plumb_bob",
) -> dict[str, Any]:
    """The ``camera`` entry of a template: intrinsics ``K`` (3x3) [px], size [px], distortion ``D``."""
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise TemplateError(f"camera K must be a finite 3x3 matrix, got shape {K.shape}")
    d = np.zeros(5) if D is None else np.asarray(D, dtype=np.float64).ravel()
    if int(width) <= 0 or int(height) <= 0:
        raise TemplateError(f"camera size must be positive, got {width}x{height}")
    return {
        "width": int(width),
        "height": int(height),
        "K": K.tolist(),
        "D": d.tolist(),
        "distortion_model": str(distortion_model),
    }


def _default_camera() -> dict[str, Any]:
    # A 1280x720 camera with a ~63 deg horizontal field of view (a tablet's rear camera).
    f = 1050.0
    return camera_dict([[f, 0.0, 639.5], [0.0, f, 359.5], [0.0, 0.0, 1.0]], 1280, 720)


@dataclass
class EdgeTemplate:
    """3-D edge segments with their adjacent-face normals, the initial pose and the design camera.

    Attributes
    ----------
    kind: ``"PRO_SP"``, ``"CENTER"``, ``"ALL"`` or ``"CAO"``.
    segments: (M, 2, 3) float64, segment end points in the slope frame [m].
    face_normals: (M, 2, 3) float64, outward unit normals of the faces on either side of each
        segment (slope frame); a row of NaN where that side has no face (contour edge).
    plane_ids: (M,) int64, source structural plane id (-1 none).
    T_slope_camera_init: (4, 4) float64, predefined initial pose (camera -> slope).
    camera: dict with ``width``, ``height`` [px], ``K`` 3x3, ``D`` (5,), ``distortion_model``.
    origin: (3,) float64, georeferenced offset of the slope frame [m].
    params: how the template was built (free-form, JSON-serialisable).
    patches: optional ``{"vertices": (V,3), "faces": (F,3)}`` template surface (for occlusion).
    """

    kind: str
    segments: NDArray[np.float64]
    face_normals: NDArray[np.float64]
    plane_ids: NDArray[np.int64]
    T_slope_camera_init: NDArray[np.float64] = field(default_factory=lambda: np.eye(4))
    camera: dict[str, Any] = field(default_factory=_default_camera)
    origin: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    params: dict[str, Any] = field(default_factory=dict)
    patches: dict[str, NDArray[Any]] | None = None

    def __post_init__(self) -> None:
        self.kind = str(self.kind).upper()
        if self.kind not in KINDS:
            raise TemplateError(f"template kind {self.kind!r} is unknown; use one of {', '.join(KINDS)}")
        seg = np.asarray(self.segments, dtype=np.float64)
        if seg.size == 0:
            seg = seg.reshape(0, 2, 3)
        if seg.ndim != 3 or seg.shape[1:] != (2, 3):
            raise TemplateError(f"template segments must have shape (M, 2, 3), got {seg.shape}")
        if not np.all(np.isfinite(seg)):
            raise TemplateError("template segments contain NaN / inf end points; drop those segments")
        m = seg.shape[0]
        nrm = np.asarray(self.face_normals, dtype=np.float64)
        if nrm.size == 0 and m == 0:
            nrm = nrm.reshape(0, 2, 3)
        if nrm.shape != (m, 2, 3):
            raise TemplateError(f"template face_normals must have shape ({m}, 2, 3) like segments, got {nrm.shape}")
        pid = np.asarray(self.plane_ids).astype(np.int64).ravel()
        if pid.shape != (m,):
            raise TemplateError(f"template plane_ids must have shape ({m},), got {pid.shape}")
        T = np.asarray(self.T_slope_camera_init, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise TemplateError(f"T_slope_camera_init must be a finite 4x4 matrix, got shape {T.shape}")
        R = T[:3, :3]
        if np.abs(R.T @ R - np.eye(3)).max() > 1e-4 or np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-9:
            raise TemplateError("T_slope_camera_init is not a rigid transform (rotation + translation)")
        cam = dict(self.camera)
        for key in ("width", "height", "K"):
            if key not in cam:
                raise TemplateError(f"template camera lacks {key!r}; give width, height, K, D, distortion_model")
        cam = camera_dict(cam["K"], cam["width"], cam["height"], cam.get("D"), cam.get("distortion_model", "plumb_bob"))
        origin = np.asarray(self.origin, dtype=np.float64).ravel()
        if origin.shape != (3,):
            raise TemplateError(f"template origin must have 3 values, got {origin.shape}")
        patches = None
        if self.patches is not None:
            pv = np.asarray(self.patches.get("vertices", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
            pf = np.asarray(self.patches.get("faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
            if pf.size and (pf.min() < 0 or pf.max() >= len(pv)):
                raise TemplateError(f"template patches faces index outside 0..{len(pv) - 1}")
            patches = {"vertices": pv, "faces": pf}
        self.segments, self.face_normals, self.plane_ids = seg, nrm, pid
        self.T_slope_camera_init, self.camera, self.origin, self.patches = T, cam, origin, patches

    # convenience --------------------------------------------------------------
    def __len__(self) -> int:
        return int(self.segments.shape[0])

    @property
    def K(self) -> NDArray[np.float64]:
        """Design intrinsics (3, 3) [px]."""
        return np.asarray(self.camera["K"], dtype=np.float64)

    @property
    def total_length(self) -> float:
        """Summed edge length [m]."""
        return float(edge_lengths(self).sum())

    def pinhole_camera(self) -> Any:
        """The design camera as ``rock_geometry.camera.PinholeCamera``."""
        from rock_geometry.camera import PinholeCamera

        c = self.camera
        return PinholeCamera(c["width"], c["height"], np.asarray(c["K"]), np.asarray(c["D"]), c["distortion_model"])


def edge_lengths(t: EdgeTemplate) -> NDArray[np.float64]:
    """Length of every segment (M,) [m]."""
    lengths: NDArray[np.float64] = np.linalg.norm(t.segments[:, 1] - t.segments[:, 0], axis=1)
    return lengths


def template_line_list(t: EdgeTemplate) -> NDArray[np.float64]:
    """Segment end points as a (2M, 3) float64 array for a ``visualization_msgs/Marker`` LINE_LIST (slope frame)."""
    return np.ascontiguousarray(t.segments.reshape(-1, 3), dtype=np.float64)


def visible_edges(t: EdgeTemplate, camera_center: ArrayLike, eps: float = 0.0) -> NDArray[np.bool_]:
    """Back-face test: (M,) True where at least one adjacent face faces ``camera_center`` (slope frame [m]).

    A side with a NaN normal does not count; a segment with no normal at all is always visible.
    """
    c = np.asarray(camera_center, dtype=np.float64).reshape(3)
    mid = t.segments.mean(axis=1)
    view = c - mid  # (M,3) from edge to camera
    dots = np.einsum("msk,mk->ms", t.face_normals, view)  # NaN where no face
    has = np.isfinite(t.face_normals).all(axis=2)
    faces_cam = np.where(has, dots > eps, False)
    return np.asarray(np.any(faces_cam, axis=1) | ~np.any(has, axis=1), dtype=bool)


def from_segments(
    segments: ArrayLike,
    normals: ArrayLike | None = None,
    *,
    kind: str = "CAO",
    plane_ids: ArrayLike | None = None,
    T_slope_camera_init: ArrayLike | None = None,
    camera: dict[str, Any] | None = None,
    origin: ArrayLike | None = None,
    params: dict[str, Any] | None = None,
    patches: dict[str, ArrayLike] | None = None,
) -> EdgeTemplate:
    """Build an :class:`EdgeTemplate` from (M, 2, 3) segments [m]; absent normals / ids become NaN / -1.

    ``normals`` may be (M, 2, 3) (both sides), (M, 3) (one side; the other NaN) or None.
    """
    seg = np.asarray(segments, dtype=np.float64).reshape(-1, 2, 3)
    m = seg.shape[0]
    if normals is None:
        nrm = np.full((m, 2, 3), np.nan)
    else:
        n = np.asarray(normals, dtype=np.float64)
        if n.shape == (m, 3):
            nrm = np.full((m, 2, 3), np.nan)
            nrm[:, 0] = n
        elif n.shape == (m, 2, 3):
            nrm = n.copy()
        else:
            raise TemplateError(f"normals must have shape ({m}, 3) or ({m}, 2, 3), got {n.shape}")
    pid = np.full(m, -1, dtype=np.int64) if plane_ids is None else np.asarray(plane_ids, dtype=np.int64)
    return EdgeTemplate(
        kind=kind,
        segments=seg,
        face_normals=nrm,
        plane_ids=pid,
        T_slope_camera_init=np.eye(4) if T_slope_camera_init is None else np.asarray(T_slope_camera_init),
        camera=_default_camera() if camera is None else camera,
        origin=np.zeros(3) if origin is None else np.asarray(origin),
        params=dict(params or {}),
        patches=None if patches is None else {k: np.asarray(v) for k, v in patches.items()},
    )


# --- file I/O -------------------------------------------------------------------
def _resolve(path: str | Path) -> Path:
    p = Path(path)
    return p / TEMPLATE_FILENAME if p.is_dir() else p


def _nan_to_none(a: NDArray[Any]) -> list[Any]:
    return [[[None if not math.isfinite(v) else float(v) for v in side] for side in seg] for seg in a.tolist()]


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, Path):
        return str(value)
    return value


def save_template(t: EdgeTemplate, path: str | Path) -> Path:
    """Write ``t`` as JSON (format_version 1) to ``path`` (a file, or a directory -> ``template.json``).

    Returns the file written.  NaN normals are written as ``null``.
    """
    p = _resolve(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    doc: dict[str, Any] = {
        "format_version": FORMAT_VERSION,
        "kind": t.kind,
        "segments": t.segments.tolist(),
        "face_normals": _nan_to_none(t.face_normals),
        "plane_ids": t.plane_ids.tolist(),
        "T_slope_camera_init": t.T_slope_camera_init.tolist(),
        "camera": _jsonable(t.camera),
        "origin": t.origin.tolist(),
        "params": _jsonable(t.params),
    }
    if t.patches is not None:
        doc["patches"] = {"vertices": t.patches["vertices"].tolist(), "faces": t.patches["faces"].tolist()}
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(json.dumps(doc, allow_nan=False, separators=(",", ":")) + "\n")
    tmp.replace(p)
    return p


def _array(doc: dict[str, Any], key: str, p: Path, dtype: Any) -> NDArray[Any]:
    if key not in doc:
        raise TemplateError(f"{p}: template lacks the field {key!r}; rebuild it with `rockar prepare template`")
    try:
        return np.asarray([np.nan if v is None else v for v in np.ravel(np.array(doc[key], dtype=object))], dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise TemplateError(f"{p}: template field {key!r} is not numeric ({exc})") from exc


def load_template(path: str | Path) -> EdgeTemplate:
    """Read a template written by :func:`save_template` (``path`` a file or a directory holding ``template.json``).

    Raises :class:`FormatVersionError` for a missing / unknown ``format_version`` and
    :class:`TemplateError` for malformed content, both naming the file.
    """
    p = _resolve(path)
    try:
        doc = json.loads(p.read_text())
    except FileNotFoundError as exc:
        raise TemplateError(f"{p}: template file not found; build one with `rockar prepare template`") from exc
    except json.JSONDecodeError as exc:
        raise TemplateError(f"{p}: not valid JSON ({exc})") from exc
    if not isinstance(doc, dict):
        raise TemplateError(f"{p}: expected a JSON object, got {type(doc).__name__}")
    version = doc.get("format_version")
    if version is None:
        raise FormatVersionError(f"{p}: template has no format_version; expected {FORMAT_VERSION}")
    if version != FORMAT_VERSION:
        raise FormatVersionError(
            f"{p}: template format_version {version!r} is not supported (this build reads {FORMAT_VERSION}); "
            "rebuild it with `rockar prepare template` or upgrade RockAR"
        )
    seg = _array(doc, "segments", p, np.float64).reshape(-1, 2, 3)
    nrm = _array(doc, "face_normals", p, np.float64).reshape(-1, 2, 3)
    pid = _array(doc, "plane_ids", p, np.float64)
    if pid.size and not np.all(np.isfinite(pid)):
        raise TemplateError(f"{p}: plane_ids contain null / NaN; use -1 for no plane")
    T = _array(doc, "T_slope_camera_init", p, np.float64)
    if T.size != 16:
        raise TemplateError(f"{p}: T_slope_camera_init must be 4x4, got {T.size} values")
    patches = None
    if doc.get("patches") is not None:
        pd = doc["patches"]
        patches = {
            "vertices": np.asarray(pd.get("vertices", []), dtype=np.float64).reshape(-1, 3),
            "faces": np.asarray(pd.get("faces", []), dtype=np.int64).reshape(-1, 3),
        }
    try:
        return EdgeTemplate(
            kind=doc.get("kind", ""),
            segments=seg,
            face_normals=nrm,
            plane_ids=pid.astype(np.int64),
            T_slope_camera_init=T.reshape(4, 4),
            camera=doc.get("camera") or {},
            origin=np.asarray(doc.get("origin", [0.0, 0.0, 0.0]), dtype=np.float64),
            params=doc.get("params") or {},
            patches=patches,
        )
    except TemplateError as exc:
        raise TemplateError(f"{p}: {exc}") from exc
