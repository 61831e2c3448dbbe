"""Point-cloud and mesh input/output with georeferenced-origin handling.

Readers
-------
- :func:`read_cloud` — PLY (ASCII / binary, via ``trimesh.exchange.ply``), LAS / LAZ (``laspy`` with the
  ``lazrs`` backend) and XYZ / TXT / CSV / PTS (``numpy.loadtxt``) clouds → :class:`PointCloudData`.
- :func:`read_mesh` — OBJ (+MTL + texture) and PLY meshes (``trimesh``) → :class:`MeshData`.

Writer
------
- :func:`write_ply` — binary little-endian PLY with optional colour, normals and extra scalar fields; the
  origin is stored in a ``comment origin X Y Z`` header line so a round trip keeps the georeference.

Coordinates
-----------
Georeferenced clouds (UTM: 244398 m E / 6010935 m N for the shared LAZ) lose about 0.5 m of resolution in
float32.  Coordinates are therefore read in float64 and an ``origin`` (3,) float64 is subtracted **before**
any downstream float32 cast.  ``xyz`` is the local (slope-frame) coordinate in metres, float64; the file
coordinate is ``xyz + origin``.

Origin policy (``origin=`` argument of :func:`read_cloud` / :func:`read_mesh`):

- ``"auto"`` (default): the ``comment origin`` of a PLY written by :func:`write_ply` if present (the file
  then already holds local coordinates); else ``floor(min)`` per axis when any coordinate magnitude exceeds
  :data:`GEOREF_THRESHOLD_M` (georeferenced data); else zeros (already local, e.g. synthetic sites, so the
  slope frame is unchanged).
- ``"min"``: ``floor(min)`` per axis, ``"mean"``: the float64 mean, ``"none"``: zeros, or an explicit (3,)
  array.

Subsampling
-----------
:func:`voxel_subsample` (one point per voxel, the one nearest the voxel's centroid) and
:func:`min_distance_subsample` (greedy, CloudCompare-"spatial"-like: no two kept points closer than the
distance) return indices; ``read_cloud(subsample=...)`` applies either.
"""

from __future__ import annotations

import hashlib
import math
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rock_geometry.errors import RockARError

GEOREF_THRESHOLD_M = 1.0e4
"""Coordinates beyond this magnitude [m] are treated as georeferenced by ``origin="auto"``."""

_TEXT_SUFFIXES = {".xyz", ".txt", ".csv", ".pts", ".asc"}
_RGB_NAMES = (("red", "green", "blue"), ("r", "g", "b"), ("diffuse_red", "diffuse_green", "diffuse_blue"))
_NORMAL_NAMES = (("nx", "ny", "nz"), ("normal_x", "normal_y", "normal_z"))
_XYZ_NAMES = ("x", "y", "z")


class CloudIOError(RockARError, ValueError):
    """A point-cloud or mesh file cannot be read or written (message names the file and the problem)."""


@dataclass
class PointCloudData:
    """A point cloud in local coordinates.

    Attributes:
        xyz: (N, 3) float64 local coordinates [m] (file coordinate minus ``origin``).
        origin: (3,) float64 offset [m] subtracted from the file coordinates.
        rgb: (N, 3) uint8 colours or None (16-bit LAS colours are scaled to 8 bit).
        normals: (N, 3) float32 normals from the file or None.
        fields: extra per-point scalar fields (e.g. ``facet_id``, ``intensity``), each (N,).
        path: the file read ("" for in-memory clouds).
        sha256: hex SHA-256 of the file bytes ("" for in-memory clouds).
    """

    xyz: NDArray[np.float64]
    origin: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    rgb: NDArray[np.uint8] | None = None
    normals: NDArray[np.float32] | None = None
    fields: dict[str, NDArray[Any]] = field(default_factory=dict)
    path: str = ""
    sha256: str = ""

    def __len__(self) -> int:
        return int(self.xyz.shape[0])

    def select(self, index: NDArray[Any]) -> PointCloudData:
        """A new cloud with the points ``index`` (integer indices or boolean mask); same origin / path / hash."""
        return PointCloudData(
            xyz=self.xyz[index],
            origin=self.origin.copy(),
            rgb=None if self.rgb is None else self.rgb[index],
            normals=None if self.normals is None else self.normals[index],
            fields={k: v[index] for k, v in self.fields.items()},
            path=self.path,
            sha256=self.sha256,
        )


@dataclass
class MeshData:
    """A triangle mesh in local coordinates.

    Attributes:
        vertices: (V, 3) float64 local coordinates [m] (file coordinate minus ``origin``).
        faces: (F, 3) int64 vertex indices.
        uv: (V, 2) float64 texture coordinates or None.
        texture: (H, W, 3) uint8 texture image or None.
        vertex_colors: (V, 3) uint8 or None.
        origin: (3,) float64 offset [m].
        path: the file read.
    """

    vertices: NDArray[np.float64]
    faces: NDArray[np.int64]
    uv: NDArray[np.float64] | None = None
    texture: NDArray[np.uint8] | None = None
    vertex_colors: NDArray[np.uint8] | None = None
    origin: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    path: str = ""


# ----------------------------------------------------------------------------------------------------------
# helpers


def file_sha256(path: str | Path, chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a file's bytes (streamed)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while True:
            block = f.read(chunk)
            if not block:
                break
            h.update(block)
    return h.hexdigest()


_Parsed = tuple[NDArray[np.float64], NDArray[np.uint8] | None, NDArray[np.float32] | None, dict[str, NDArray[Any]]]
"""xyz (N, 3) in file coordinates, colours, normals and the other per-point fields of a cloud file."""


def _resolve_origin(
    xyz_file: NDArray[np.float64], origin: Any, path: str, stored: NDArray[np.float64] | None
) -> NDArray[np.float64]:
    """Origin (3,) float64 for ``xyz_file`` according to the policy described in the module docstring."""
    if isinstance(origin, str):
        policy = origin.lower()
        if policy == "auto":
            if stored is not None:
                return np.zeros(3)  # file already local; caller adds the stored origin
            if xyz_file.size and float(np.max(np.abs(xyz_file))) > GEOREF_THRESHOLD_M:
                return np.asarray(np.floor(xyz_file.min(axis=0)), dtype=np.float64)
            return np.zeros(3)
        if policy == "min":
            return np.asarray(np.floor(xyz_file.min(axis=0)), dtype=np.float64)
        if policy == "mean":
            return np.asarray(xyz_file.mean(axis=0), dtype=np.float64)
        if policy == "none":
            return np.zeros(3)
        raise CloudIOError(f"{path}: unknown origin policy {origin!r}; use 'auto', 'min', 'mean', 'none' or (3,) array")
    arr = np.asarray(origin, dtype=np.float64).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise CloudIOError(f"{path}: origin must be 3 finite numbers, got {origin!r}")
    return arr


def _check_xyz(xyz: NDArray[np.float64], path: str) -> None:
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise CloudIOError(f"{path}: coordinates must be (N, 3), got shape {xyz.shape}")
    if xyz.shape[0] == 0:
        raise CloudIOError(f"{path}: the cloud is empty (0 points); check the file or the columns/subsample options")
    bad = ~np.isfinite(xyz).all(axis=1)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise CloudIOError(
            f"{path}: {int(bad.sum())} point(s) have NaN/inf coordinates (first at index {first}: {xyz[first]}); "
            "remove them before analysis (e.g. CloudCompare 'Remove NaN')"
        )


def _to_uint8_rgb(rgb: NDArray[Any], path: str) -> NDArray[np.uint8]:
    rgb = np.asarray(rgb)
    if rgb.dtype == np.uint8:
        return np.ascontiguousarray(rgb)
    if np.issubdtype(rgb.dtype, np.floating):
        finite = np.isfinite(rgb)
        if not finite.all():
            raise CloudIOError(f"{path}: colour values contain NaN/inf")
        mx = float(rgb.max()) if rgb.size else 0.0
        scale = 255.0 if mx <= 1.0 else (255.0 / 65535.0 if mx > 255.0 else 1.0)
        return np.asarray(np.clip(np.rint(rgb * scale), 0, 255), dtype=np.uint8)
    mx = int(rgb.max()) if rgb.size else 0
    if mx > 255:  # 16-bit colours (LAS)
        return (rgb.astype(np.uint32) >> 8).astype(np.uint8)
    return rgb.astype(np.uint8)


# ----------------------------------------------------------------------------------------------------------
# PLY


_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}
_NP_TO_PLY = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int", "u4": "uint"}
_NP_TO_PLY.update({"f4": "float", "f8": "double"})


def _ply_header_comments(path: str) -> list[str]:
    """The ``comment`` lines of a PLY header (raises if the header is not PLY)."""
    comments: list[str] = []
    with open(path, "rb") as f:
        first = f.readline()
        if not first.strip().startswith(b"ply"):
            raise CloudIOError(f"{path}: not a PLY file (first line {first[:20]!r}); expected 'ply'")
        for _ in range(10000):
            line = f.readline()
            if not line:
                raise CloudIOError(f"{path}: PLY header has no 'end_header' (truncated file?)")
            s = line.decode("ascii", errors="replace").strip()
            if s == "end_header":
                return comments
            if s.startswith(("comment", "obj_info")):
                comments.append(s.split(None, 1)[1] if " " in s else "")
    raise CloudIOError(f"{path}: PLY header too long (no 'end_header' in 10000 lines)")


def _stored_origin(comments: list[str]) -> NDArray[np.float64] | None:
    for c in comments:
        m = re.match(r"origin\s+(\S+)\s+(\S+)\s+(\S+)", c)
        if m:
            try:
                o = np.array([float(m.group(i)) for i in (1, 2, 3)], dtype=np.float64)
            except ValueError:
                continue
            if np.all(np.isfinite(o)):
                return o
    return None


def _binary_ply_vertices(path: str) -> dict[str, NDArray[Any]] | None:
    """The vertex properties of a binary PLY whose first element is ``vertex`` with scalar properties only
    (what :func:`write_ply` writes), read with numpy alone; None for any other layout (ASCII, list properties,
    another element first), which :func:`_read_ply_vertex_props` leaves to trimesh.  The arrays have the file's
    types, as trimesh gives them; a file too short for its vertex count raises :class:`CloudIOError`."""
    with open(path, "rb") as f:
        if f.readline().strip() != b"ply":
            return None
        fmt = ""
        names: list[str] = []
        types: list[str] = []
        n = -1
        in_vertex = False
        for _ in range(10000):
            words = f.readline().decode("ascii", errors="replace").split()
            if not words or words[0] in ("comment", "obj_info"):
                continue
            if words[0] == "end_header":
                break
            if words[0] == "format" and len(words) >= 2:
                fmt = words[1]
            elif words[0] == "element":
                if n < 0 and len(words) == 3 and words[1] == "vertex" and words[2].isdigit():
                    n, in_vertex = int(words[2]), True
                elif n < 0:
                    return None  # another element before the vertices
                else:
                    in_vertex = False
            elif words[0] == "property" and in_vertex:
                if len(words) != 3 or words[1] not in _PLY_TYPES:
                    return None  # a list property (or a malformed line): trimesh's parser
                names.append(words[2])
                types.append(_PLY_TYPES[words[1]])
        else:
            return None
        order = {"binary_little_endian": "<", "binary_big_endian": ">"}.get(fmt)
        if order is None or n < 0 or not names or len(set(names)) != len(names):
            return None
        dtype = np.dtype([(name, order + t) for name, t in zip(names, types, strict=True)])
        raw = f.read(n * dtype.itemsize)
    if len(raw) < n * dtype.itemsize:
        raise CloudIOError(
            f"{path}: PLY holds {len(raw) // max(dtype.itemsize, 1)} of its {n} vertices; is the file truncated?"
        )
    rows = np.frombuffer(raw, dtype=dtype, count=n)
    return {name: rows[name].astype(rows[name].dtype.newbyteorder("="), copy=True) for name in names}


def _read_ply_vertex_props(path: str) -> dict[str, NDArray[np.float64]]:
    """All vertex properties of a PLY (ASCII or binary) as {name: (N,) array}: numpy for the binary vertex
    clouds :func:`write_ply` writes (:func:`_binary_ply_vertices`), ``trimesh.exchange.ply`` for the rest."""
    fast = _binary_ply_vertices(path)
    if fast is not None:
        return fast
    # lazy (measured): trimesh takes 0.9 s to import and ~31 MB resident with PIL; only other layouts need it
    from trimesh.exchange import ply as tply

    try:
        with open(path, "rb") as f:
            kwargs = tply.load_ply(f, skip_materials=True, fix_texture=False)
    except CloudIOError:
        raise
    except Exception as exc:  # trimesh raises ValueError / IndexError / struct errors on bad files
        raise CloudIOError(f"{path}: cannot parse PLY ({type(exc).__name__}: {exc}); is the file truncated?") from exc
    raw = kwargs.get("metadata", {}).get("_ply_raw", {})
    vertex = raw.get("vertex")
    if vertex is None:
        raise CloudIOError(f"{path}: PLY has no 'vertex' element")
    data = vertex["data"]
    if isinstance(data, np.ndarray) and data.dtype.names:
        props = {name: np.asarray(data[name]) for name in data.dtype.names}
    else:
        props = {name: np.asarray(arr) for name, arr in dict(data).items()}
    n = int(vertex.get("length", 0))
    props = {k: v.reshape(len(v), -1)[:, 0] if v.ndim > 1 and v.shape[1] == 1 else v for k, v in props.items()}
    for k, v in props.items():
        if len(v) != n:
            raise CloudIOError(f"{path}: PLY property {k!r} has {len(v)} values for {n} vertices (truncated?)")
    return props


def _cloud_from_props(props: dict[str, NDArray[Any]], path: str) -> _Parsed:
    lower = {k.lower(): k for k in props}
    if not all(n in lower for n in _XYZ_NAMES):
        raise CloudIOError(f"{path}: vertex properties {sorted(props)} lack x, y, z")
    xyz = np.stack([props[lower[n]].astype(np.float64, copy=False) for n in _XYZ_NAMES], axis=1)
    used = {lower[n] for n in _XYZ_NAMES}
    rgb = None
    for names in _RGB_NAMES:
        if all(n in lower for n in names):
            rgb = _to_uint8_rgb(np.stack([props[lower[n]] for n in names], axis=1), path)
            used |= {lower[n] for n in names}
            break
    for extra in ("alpha", "diffuse_alpha", "a"):
        if extra in lower and rgb is not None:
            used.add(lower[extra])
    normals = None
    for names in _NORMAL_NAMES:
        if all(n in lower for n in names):
            normals = np.stack([props[lower[n]] for n in names], axis=1).astype(np.float32)
            used |= {lower[n] for n in names}
            break
    fields = {k: np.ascontiguousarray(v) for k, v in props.items() if k not in used and v.ndim == 1}
    return xyz, rgb, normals, fields


# ----------------------------------------------------------------------------------------------------------
# LAS / LAZ

_LAS_STANDARD = {
    "X",
    "Y",
    "Z",
    "red",
    "green",
    "blue",
    "return_number",
    "number_of_returns",
    "scan_direction_flag",
    "edge_of_flight_line",
    "synthetic",
    "key_point",
    "withheld",
    "overlap",
    "scanner_channel",
}


def _read_las(path: str) -> _Parsed:
    # lazy (measured): laspy takes 0.2 s to import; only LAS/LAZ files need it
    import laspy

    try:
        las = laspy.read(path)
    except Exception as exc:
        raise CloudIOError(f"{path}: cannot read LAS/LAZ ({type(exc).__name__}: {exc}); truncated or corrupt?") from exc
    if las.header.point_count == 0 or len(las.points) == 0:
        raise CloudIOError(f"{path}: the cloud is empty (0 points)")
    xyz = np.stack([np.asarray(las.x, dtype=np.float64), np.asarray(las.y), np.asarray(las.z)], axis=1)
    dims = set(las.point_format.dimension_names)
    rgb = None
    if {"red", "green", "blue"} <= dims:
        rgb = _to_uint8_rgb(np.stack([np.asarray(las.red), np.asarray(las.green), np.asarray(las.blue)], axis=1), path)
    normals = None
    extra = list(las.point_format.extra_dimension_names)
    low = {e.lower(): e for e in extra}
    for names in _NORMAL_NAMES:
        if all(n in low for n in names):
            normals = np.stack([np.asarray(las[low[n]]) for n in names], axis=1).astype(np.float32)
            break
    fields: dict[str, NDArray[Any]] = {}
    for name in ("intensity", "classification", "gps_time", "point_source_id", "user_data"):
        if name in dims:
            fields[name] = np.asarray(las[name])
    for e in extra:
        if normals is not None and e.lower() in {n for names in _NORMAL_NAMES for n in names}:
            continue
        arr = np.asarray(las[e])
        if arr.ndim == 1:
            fields[e] = arr
    return xyz, rgb, normals, fields


# ----------------------------------------------------------------------------------------------------------
# XYZ / TXT


def _read_text(path: str, columns: Any) -> _Parsed:
    with open(path, encoding="utf-8", errors="replace") as f:
        head = [f.readline() for _ in range(50)]
    header_names: list[str] | None = None
    skip = 0
    delim: str | None = None
    for line in head:
        s = line.strip()
        if not s:
            skip += 1
            continue
        if s.startswith(("#", "//")):
            toks = re.split(r"[,;\s]+", s.lstrip("#/").strip())
            if toks and all(re.match(r"^[A-Za-z_]\w*$", t) for t in toks if t):
                header_names = [t for t in toks if t]
            skip += 1
            continue
        if "," in s:
            delim = ","
        elif ";" in s:
            delim = ";"
        toks = [t for t in re.split(r"[,;\s]+", s) if t]
        try:
            [float(t) for t in toks]
        except ValueError:
            header_names = toks
            skip += 1
            continue
        break
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data" → our own error below
            data = np.loadtxt(path, dtype=np.float64, delimiter=delim, skiprows=skip, comments=("#", "//"), ndmin=2)
    except ValueError as exc:
        raise CloudIOError(
            f"{path}: cannot parse text cloud ({exc}); every row needs the same numeric columns"
        ) from exc
    if data.size == 0:
        texty = [ln.strip() for ln in head if ln.strip() and not ln.strip().startswith(("#", "//"))]
        if texty:
            raise CloudIOError(
                f"{path}: not a point cloud: no numeric rows ({len(texty)} line(s) of text, the first "
                f"{texty[0][:40]!r}); a text cloud holds rows of numbers: x y z [r g b] [nx ny nz]"
            )
        raise CloudIOError(f"{path}: the cloud is empty (0 points)")
    ncol = data.shape[1]
    if columns is None:
        if header_names is not None and len(header_names) == ncol:
            names = [n.lower() for n in header_names]
        elif ncol == 3:
            names = ["x", "y", "z"]
        elif ncol == 4:
            names = ["x", "y", "z", "intensity"]
        elif ncol == 6:
            tail = data[:, 3:6]
            is_rgb = bool(np.all(tail >= 0) and np.all(tail == np.round(tail)) and tail.max() > 1.0)
            names = ["x", "y", "z", "red", "green", "blue"] if is_rgb else ["x", "y", "z", "nx", "ny", "nz"]
        elif ncol == 7:
            names = ["x", "y", "z", "red", "green", "blue", "intensity"]
        elif ncol == 9:
            names = ["x", "y", "z", "red", "green", "blue", "nx", "ny", "nz"]
        else:
            raise CloudIOError(
                f"{path}: {ncol} columns and no header; pass columns=['x','y','z',...] naming each column"
            )
    else:
        names = [str(c).lower() for c in columns]
        if len(names) != ncol:
            raise CloudIOError(
                f"{path}: columns={list(columns)} names {len(names)} columns but the file has {ncol}; "
                "give one name per column (use e.g. 'skip' for unused ones)"
            )
    props = {n: data[:, i] for i, n in enumerate(names) if n not in ("skip", "_", "")}
    if not all(n in props for n in _XYZ_NAMES):
        raise CloudIOError(f"{path}: columns {names} do not include x, y and z")
    return _cloud_from_props(props, path)


# ----------------------------------------------------------------------------------------------------------
# public readers / writers


def read_cloud(
    path: str | Path,
    *,
    columns: list[str] | None = None,
    subsample: float | tuple[str, float] | None = None,
    origin: Any = "auto",
) -> PointCloudData:
    """Read a point cloud file into local float64 coordinates.

    Args:
        path: ``.ply`` (ASCII / binary), ``.las`` / ``.laz``, or ``.xyz`` / ``.txt`` / ``.csv`` / ``.pts``.
        columns: text clouds only — one name per column (``x y z red green blue nx ny nz`` or any scalar
            field name; ``skip`` ignores a column).  Default: a header line if present, else inferred from
            the column count (3: xyz, 6: xyz+rgb or xyz+normals, 9: xyz+rgb+normals).
        subsample: None, a minimum distance [m] (greedy :func:`min_distance_subsample`), or
            ``("voxel", size_m)`` / ``("min_distance", d_m)``.
        origin: origin policy (see module docstring): ``"auto"``, ``"min"``, ``"mean"``, ``"none"`` or (3,).

    Returns:
        :class:`PointCloudData` with ``xyz`` = file coordinates − ``origin`` (float64).

    Raises:
        CloudIOError: missing / empty / truncated file, NaN or inf coordinates, wrong columns, unknown format.
    """
    p = Path(path)
    spath = str(p)
    if p.is_dir():
        raise CloudIOError(f"{spath}: is a directory, not a cloud file; give the .ply / .las / .laz / .xyz file in it")
    if not p.is_file():
        raise CloudIOError(f"{spath}: no such file; check the path")
    if p.stat().st_size == 0:
        raise CloudIOError(f"{spath}: the file is empty (0 bytes)")
    suffix = p.suffix.lower()
    stored = None
    if suffix == ".ply":
        comments = _ply_header_comments(spath)
        stored = _stored_origin(comments)
        xyz, rgb, normals, fields = _cloud_from_props(_read_ply_vertex_props(spath), spath)
    elif suffix in (".las", ".laz"):
        xyz, rgb, normals, fields = _read_las(spath)
    elif suffix in _TEXT_SUFFIXES:
        xyz, rgb, normals, fields = _read_text(spath, columns)
    else:
        raise CloudIOError(f"{spath}: unknown cloud format {suffix!r}; use .ply, .las, .laz, .xyz, .txt, .csv, .pts")
    _check_xyz(xyz, spath)
    o = _resolve_origin(xyz, origin, spath, stored)
    if np.any(o != 0):
        xyz = xyz - o
    if stored is not None and isinstance(origin, str) and origin.lower() == "auto":
        o = stored
    cloud = PointCloudData(
        xyz=np.ascontiguousarray(xyz, dtype=np.float64),
        origin=np.asarray(o, dtype=np.float64),
        rgb=rgb,
        normals=normals,
        fields=fields,
        path=spath,
        sha256=file_sha256(spath),
    )
    if subsample is not None:
        if isinstance(subsample, (tuple, list)):
            method, size = str(subsample[0]), float(subsample[1])
        else:
            method, size = "min_distance", float(subsample)
        idx = subsample_indices(cloud.xyz, size, method=method)
        cloud = cloud.select(idx)
    return cloud


def require_surface(cloud: PointCloudData, min_points: int = 4, sample: int = 100_000) -> None:
    """Raise :class:`CloudIOError` (naming the file) when ``cloud`` cannot describe a surface.

    Degenerate: fewer than ``min_points`` points, every point at one position, or all points on one line
    (their RMS distance from the best-fit line below 1e-6 of their extent; principal axes of up to
    ``sample`` points drawn with a fixed seed)."""
    name = cloud.path or "the cloud"
    n = len(cloud)
    if n < min_points:
        raise CloudIOError(f"{name}: only {n} point(s); a slope needs at least {min_points} points not on one line")
    xyz = cloud.xyz
    if n > sample:
        xyz = xyz[np.random.default_rng(0).choice(n, sample, replace=False)]
    centred = xyz - xyz.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False) / math.sqrt(len(centred))
    if s[0] == 0.0:
        raise CloudIOError(
            f"{name}: all {n} points are at one position {np.round(xyz[0] + cloud.origin, 3).tolist()}; "
            "a degenerate cloud, not a slope: check the export (columns, units, subsampling)"
        )
    if math.hypot(s[1], s[2]) <= 1e-6 * s[0]:
        raise CloudIOError(
            f"{name}: all {n} points lie on one line (spread {s[0]:.3g} m along it, {math.hypot(s[1], s[2]):.2g} m "
            "across); a degenerate cloud, not a slope: check the export (columns, units)"
        )


def write_ply(
    path: str | Path,
    xyz: NDArray[np.float64],
    rgb: NDArray[np.uint8] | None = None,
    normals: NDArray[np.floating[Any]] | None = None,
    fields: dict[str, NDArray[Any]] | None = None,
    origin: NDArray[np.float64] | None = None,
    *,
    xyz_dtype: str = "f4",
    comments: list[str] | None = None,
) -> None:
    """Write a binary little-endian PLY point cloud.

    Args:
        path: output file.
        xyz: (N, 3) local coordinates [m]; written as float32 (``xyz_dtype="f4"``) or float64 (``"f8"``).
        rgb: (N, 3) uint8 colours (``red green blue``), optional.
        normals: (N, 3) normals (``nx ny nz`` float32), optional.
        fields: extra scalar fields {name: (N,)} written with their own dtype (bool → uchar, int64 → int32,
            float64 → double), optional.
        origin: (3,) float64 georeferenced offset, stored as ``comment origin X Y Z`` (full precision).
        comments: extra header comment lines.
    """
    xyz = np.asarray(xyz)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise CloudIOError(f"{path}: xyz must be (N, 3), got {xyz.shape}")
    n = xyz.shape[0]
    cols: list[tuple[str, NDArray[Any]]] = [(c, xyz[:, i].astype(xyz_dtype)) for i, c in enumerate(_XYZ_NAMES)]
    if rgb is not None:
        rgb = np.asarray(rgb)
        if rgb.shape != (n, 3):
            raise CloudIOError(f"{path}: rgb must be ({n}, 3), got {rgb.shape}")
        rgb8 = _to_uint8_rgb(rgb, str(path))
        cols += [(c, rgb8[:, i]) for i, c in enumerate(("red", "green", "blue"))]
    if normals is not None:
        normals = np.asarray(normals)
        if normals.shape != (n, 3):
            raise CloudIOError(f"{path}: normals must be ({n}, 3), got {normals.shape}")
        cols += [(c, normals[:, i].astype("f4")) for i, c in enumerate(("nx", "ny", "nz"))]
    for name, arr in (fields or {}).items():
        a = np.asarray(arr).reshape(-1)
        if a.shape[0] != n:
            raise CloudIOError(f"{path}: field {name!r} has {a.shape[0]} values for {n} points")
        if a.dtype == bool:
            a = a.astype(np.uint8)
        elif a.dtype.kind in "iu" and a.dtype.itemsize == 8:
            a = a.astype(np.int32 if a.dtype.kind == "i" else np.uint32)
        elif a.dtype.kind not in "iuf":
            raise CloudIOError(f"{path}: field {name!r} has unsupported dtype {a.dtype}")
        if not re.match(r"^[A-Za-z_]\w*$", name):
            raise CloudIOError(f"{path}: field name {name!r} is not a valid PLY property name")
        cols.append((name, a))
    dtype = np.dtype([(name, a.dtype.newbyteorder("<")) for name, a in cols])
    rec = np.empty(n, dtype=dtype)
    for name, a in cols:
        rec[name] = a
    lines = ["ply", "format binary_little_endian 1.0", "comment written by rock_susceptibility.cloud_io"]
    if origin is not None:
        o = np.asarray(origin, dtype=np.float64).reshape(3)
        lines.append("comment origin " + " ".join(repr(float(v)) for v in o))
    lines += [f"comment {c}" for c in (comments or [])]
    lines.append(f"element vertex {n}")
    for name, a in cols:
        lines.append(f"property {_NP_TO_PLY[a.dtype.str[1:]]} {name}")
    lines.append("end_header")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        f.write(("\n".join(lines) + "\n").encode("ascii"))
        f.write(rec.tobytes())


def read_mesh(path: str | Path, *, origin: Any = "auto") -> MeshData:
    """Read an OBJ (+MTL + texture) or PLY triangle mesh with ``trimesh``.

    Args:
        path: ``.obj`` or ``.ply`` (also ``.off``, ``.stl``, ``.glb`` — anything trimesh loads as one mesh).
        origin: origin policy as for :func:`read_cloud`.

    Returns:
        :class:`MeshData`; ``texture`` (H, W, 3) uint8 when the material has an image, ``uv`` per vertex.
    """
    # lazy (measured): trimesh takes 0.9 s to import; only mesh files need it
    import trimesh

    p = Path(path)
    spath = str(p)
    if p.is_dir():
        raise CloudIOError(f"{spath}: is a directory, not a cloud file; give the .ply / .las / .laz / .xyz file in it")
    if not p.is_file():
        raise CloudIOError(f"{spath}: no such file; check the path")
    if p.stat().st_size == 0:
        raise CloudIOError(f"{spath}: the file is empty (0 bytes)")
    stored = _stored_origin(_ply_header_comments(spath)) if p.suffix.lower() == ".ply" else None
    try:
        mesh = trimesh.load(spath, force="mesh", process=False)
    except Exception as exc:
        raise CloudIOError(f"{spath}: cannot read mesh ({type(exc).__name__}: {exc})") from exc
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise CloudIOError(f"{spath}: no triangle faces found; is this a point cloud? use read_cloud")
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    _check_xyz(verts, spath)
    o = _resolve_origin(verts, origin, spath, stored)
    verts = verts - o
    if stored is not None and isinstance(origin, str) and origin.lower() == "auto":
        o = stored
    uv = texture = vcol = None
    visual: Any = mesh.visual
    if getattr(visual, "kind", None) == "texture":
        if getattr(visual, "uv", None) is not None and len(visual.uv) == len(verts):
            uv = np.asarray(visual.uv, dtype=np.float64)
        material = getattr(visual, "material", None)
        img = getattr(material, "image", None) if material is not None else None
        if img is None and material is not None:
            img = getattr(material, "baseColorTexture", None)
        if img is not None:
            texture = np.asarray(img.convert("RGB"), dtype=np.uint8)
    elif getattr(visual, "kind", None) == "vertex":
        vc = np.asarray(visual.vertex_colors)
        if vc.shape[0] == len(verts):
            vcol = vc[:, :3].astype(np.uint8)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    return MeshData(verts, faces, uv, texture, vcol, np.asarray(o, dtype=np.float64), spath)


# ----------------------------------------------------------------------------------------------------------
# subsampling


def voxel_subsample(xyz: NDArray[np.float64], voxel_m: float) -> NDArray[np.int64]:
    """Indices (sorted) of one point per occupied voxel of size ``voxel_m`` [m], the one nearest the voxel centroid."""
    if not voxel_m > 0:
        raise CloudIOError(f"voxel size must be > 0 m, got {voxel_m}")
    xyz = np.asarray(xyz, dtype=np.float64)
    if len(xyz) == 0:
        return np.zeros(0, dtype=np.int64)
    ijk = np.floor((xyz - xyz.min(axis=0)) / voxel_m).astype(np.int64)
    _, inv, counts = np.unique(ijk, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    nv = counts.shape[0]
    cent = np.zeros((nv, 3))
    np.add.at(cent, inv, xyz)
    cent /= counts[:, None]
    d2 = np.sum((xyz - cent[inv]) ** 2, axis=1)
    order = np.lexsort((d2, inv))
    first = np.ones(len(order), dtype=bool)
    first[1:] = inv[order[1:]] != inv[order[:-1]]
    return np.sort(order[first]).astype(np.int64)


def min_distance_subsample(xyz: NDArray[np.float64], min_distance_m: float) -> NDArray[np.int64]:
    """Indices (sorted) of a greedy subset where no two kept points are closer than ``min_distance_m`` [m].

    Points are visited in cell order (a grid of cell size = the distance), each kept unless a kept point lies
    within the distance — the same rule as CloudCompare's "spatial" subsampling, so point counts measure area.
    """
    if not min_distance_m > 0:
        raise CloudIOError(f"minimum distance must be > 0 m, got {min_distance_m}")
    xyz = np.ascontiguousarray(xyz, dtype=np.float64)
    if len(xyz) == 0:
        return np.zeros(0, dtype=np.int64)
    cell = np.floor((xyz - xyz.min(axis=0)) / min_distance_m).astype(np.int64) + 1
    if cell.max() >= 2097150:
        raise CloudIOError(f"minimum distance {min_distance_m} m is too small for the cloud extent")
    keys = (cell[:, 0] * 2097152 + cell[:, 1]) * 2097152 + cell[:, 2]
    order = np.argsort(keys, kind="stable")
    sk = keys[order]
    ukeys, starts = np.unique(sk, return_index=True)
    starts = np.append(starts, len(sk)).astype(np.int64)
    # lazy (measured): numba adds ~90 MB of RSS and ~0.5 s to the map server, which only reads clouds
    from rock_susceptibility._subsample_kernel import greedy_min_dist

    keep = greedy_min_dist(xyz, cell, order.astype(np.int64), ukeys, starts, float(min_distance_m))
    return np.flatnonzero(keep).astype(np.int64)


def subsample_indices(xyz: NDArray[np.float64], size_m: float, method: str = "min_distance") -> NDArray[np.int64]:
    """Dispatch to :func:`voxel_subsample` (``method="voxel"``) or :func:`min_distance_subsample`."""
    if method == "voxel":
        return voxel_subsample(xyz, size_m)
    if method in ("min_distance", "spatial"):
        return min_distance_subsample(xyz, size_m)
    raise CloudIOError(f"unknown subsample method {method!r}; use 'voxel' or 'min_distance'")


__all__ = [
    "GEOREF_THRESHOLD_M",
    "CloudIOError",
    "MeshData",
    "PointCloudData",
    "file_sha256",
    "min_distance_subsample",
    "read_cloud",
    "read_mesh",
    "subsample_indices",
    "voxel_subsample",
    "write_ply",
]
