"""Outputs geoscientists open: LAS 1.4 / LAZ, CSV of sets and planes, PLY in survey coordinates.

The analysis works in the local ``slope`` frame (survey coordinates minus ``origin``, float64).  These
writers put the points back in the survey's own coordinates (``xyz + origin`` in float64), so the files line
up with the rest of the survey in CloudCompare, a GIS or Dips:

- :func:`write_las` — LAS 1.4 (point format 7 with RGB, 6 without), ``.laz`` compressed with lazrs.  The
  scales and offsets of the input LAS/LAZ are kept when the points fit them (else 1 mm and a rounded
  offset), and its VLRs / EVLRs — the CRS (WKT or GeoTIFF keys) and whatever else the survey carried —
  are copied, so the output has the input's CRS.  Per-point attributes become LAS extra bytes
  dimensions (``set_id``, ``plane_id``, ``dip``, ``dip_direction``, ``susceptibility_planar`` ...).
- :func:`write_survey_ply` — binary PLY with ``double`` x y z in survey coordinates (CloudCompare then
  proposes its global shift and keeps the georeference) plus the same scalar fields.
- :func:`write_sets_csv`, :func:`write_planes_csv` — one row per joint set / structural plane, units in
  the header (``Dip [deg]``, ``Dip Direction [deg]`` as Dips imports them; plane centres in survey
  coordinates), comma-separated, ``.`` decimals, so Excel and Dips open them as they are.
"""

from __future__ import annotations

import csv
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rock_susceptibility.cloud_io import CloudIOError, write_ply

#: LAS int32 coordinate range: the scaled, offset coordinates must fit it
_INT32 = 2**31 - 1
#: the scale used when the input gives none (or its scale cannot hold the points) [m]
DEFAULT_SCALE_M = 0.001
#: user_id / record_id of the ExtraBytes VLR, which laspy rebuilds from the point format
_EXTRA_BYTES = ("LASF_Spec", 4)
_WKT = ("LASF_Projection", 2112)
#: user_id of COPC's info VLR and hierarchy EVLR, which describe the input's octree, not the output's
_COPC_USER_ID = "copc"


def _carried(vlr: Any) -> bool:
    """Whether a source (E)VLR is copied into an output: not COPC's own index records.

    The output is written in point order, not COPC's octree order, so a copied COPC info VLR or hierarchy
    EVLR would make readers take a plain LAZ for a COPC file with a wrong index.
    """
    return str(getattr(vlr, "user_id", "")).rstrip("\0") != _COPC_USER_ID


def survey_xyz(xyz_local: ArrayLike, origin: ArrayLike) -> NDArray[np.float64]:
    """Local slope-frame points (N, 3) [m] -> survey coordinates ``xyz + origin`` (float64)."""
    xyz = np.asarray(xyz_local, dtype=np.float64)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise CloudIOError(f"points must be (N, 3), got {xyz.shape}")
    o = np.asarray(origin, dtype=np.float64).reshape(-1)
    if o.shape != (3,) or not np.all(np.isfinite(o)):
        raise CloudIOError(f"origin must be 3 finite numbers [m], got {origin!r}")
    return xyz + o


def _source_header(path: str | Path | None) -> Any:
    if path is None or Path(path).suffix.lower() not in (".las", ".laz"):
        return None
    # lazy (measured): laspy takes 0.2 s to import; every reader of joint_sets.json imports this module
    import laspy

    try:
        with laspy.open(str(path)) as reader:
            return reader.header
    except Exception as exc:  # laspy raises its own and OSError types
        raise CloudIOError(f"{path}: cannot read the LAS header to carry its CRS over: {exc}") from exc


def _fits(P: NDArray[np.float64], scales: NDArray[np.float64], offsets: NDArray[np.float64]) -> bool:
    q = np.round((P - offsets) / scales)
    return bool(len(P) == 0 or (np.abs(q).max() < _INT32))


def write_las(
    path: str | Path,
    xyz_local: ArrayLike,
    origin: ArrayLike,
    *,
    rgb: ArrayLike | None = None,
    fields: Mapping[str, ArrayLike] | None = None,
    source: str | Path | None = None,
    descriptions: Mapping[str, str] | None = None,
) -> Path:
    """Write a LAS 1.4 / LAZ (by the suffix) cloud in survey coordinates; returns ``path``.

    Args:
        path: ``.las`` or ``.laz``.
        xyz_local: (N, 3) slope-frame points [m]; written as ``xyz + origin``.
        origin: (3,) georeferenced offset [m] of the slope frame (float64).
        rgb: (N, 3) uint8 colours (stored as 16-bit LAS colours, ``c * 257``), optional.
        fields: per-point scalars {name: (N,)} -> extra bytes dimensions with their dtype (bool -> uint8,
            int64 -> int32, float64 -> float64); names as LAS allows (<= 32 characters).
        source: the survey's own LAS/LAZ, whose scales, offsets, VLRs and EVLRs (CRS) are carried over.
        descriptions: extra-dimension descriptions {name: text (<= 32 characters)}, e.g. units.
    """
    # lazy (measured): laspy takes 0.2 s to import; every reader of joint_sets.json imports this module
    import laspy
    from laspy.vlrs.vlrlist import VLRList

    out = Path(path)
    if out.suffix.lower() not in (".las", ".laz"):
        raise CloudIOError(f"{out}: a LAS output needs the suffix .las or .laz")
    P = survey_xyz(xyz_local, origin)
    n = len(P)
    fmt = 7 if rgb is not None else 6
    header = laspy.LasHeader(version="1.4", point_format=fmt)
    src = _source_header(source)
    scales = np.full(3, DEFAULT_SCALE_M)
    offsets = np.floor(np.asarray(origin, dtype=np.float64) / 1000.0) * 1000.0
    if src is not None and _fits(P, np.asarray(src.scales), np.asarray(src.offsets)):
        scales, offsets = np.asarray(src.scales, dtype=np.float64), np.asarray(src.offsets, dtype=np.float64)
    elif not _fits(P, scales, offsets):
        offsets = np.floor(P.min(axis=0)) if n else offsets
    header.scales, header.offsets = scales, offsets
    if src is not None:
        for vlr in src.vlrs:
            if (vlr.user_id, vlr.record_id) != _EXTRA_BYTES and type(vlr).__name__ != "LasZipVlr" and _carried(vlr):
                header.vlrs.append(vlr)
        evlrs = [e for e in getattr(src, "evlrs", None) or [] if _carried(e)]
        if evlrs:
            header.evlrs = VLRList(evlrs)
        header.global_encoding.wkt = any((v.user_id, v.record_id) == _WKT for v in header.vlrs) or bool(
            src.global_encoding.wkt
        )
        header.system_identifier = src.system_identifier
    header.generating_software = "RockAR rock_susceptibility"
    cols: dict[str, NDArray[Any]] = {}
    for name, values in (fields or {}).items():
        a = np.asarray(values).reshape(-1)
        if a.shape[0] != n:
            raise CloudIOError(f"{out}: field {name!r} has {a.shape[0]} values for {n} points")
        if a.dtype == bool:
            a = a.astype(np.uint8)
        elif a.dtype.kind in "iu" and a.dtype.itemsize == 8:
            a = a.astype(np.int32 if a.dtype.kind == "i" else np.uint32)
        elif a.dtype.kind not in "iuf":
            raise CloudIOError(f"{out}: field {name!r} has unsupported dtype {a.dtype}")
        if len(name) > 32:
            raise CloudIOError(f"{out}: field name {name!r} is longer than LAS's 32 characters")
        desc = (descriptions or {}).get(name, "")[:32]
        header.add_extra_dim(laspy.ExtraBytesParams(name=name, type=a.dtype, description=desc))
        cols[name] = a
    las = laspy.LasData(header)
    las.x, las.y, las.z = P[:, 0], P[:, 1], P[:, 2]
    if rgb is not None:
        c = np.asarray(rgb)
        if c.shape != (n, 3) or c.dtype != np.uint8:
            raise CloudIOError(f"{out}: rgb must be ({n}, 3) uint8, got {c.shape} {c.dtype}")
        c16 = c.astype(np.uint16) * 257
        las.red, las.green, las.blue = c16[:, 0], c16[:, 1], c16[:, 2]
    for name, a in cols.items():
        las[name] = a
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix.lower() == ".laz":
        las.write(str(out), laz_backend=laspy.LazBackend.Lazrs)
    else:
        las.write(str(out))
    return out


def write_survey_ply(
    path: str | Path,
    xyz_local: ArrayLike,
    origin: ArrayLike,
    *,
    rgb: ArrayLike | None = None,
    fields: Mapping[str, ArrayLike] | None = None,
) -> Path:
    """Binary PLY with ``double`` x y z in survey coordinates (``xyz + origin``) and scalar fields."""
    P = survey_xyz(xyz_local, origin)
    o = np.asarray(origin, dtype=np.float64)
    note = "survey coordinates (slope frame + origin " + " ".join(repr(float(v)) for v in o) + ")"
    cols = {k: np.asarray(v) for k, v in (fields or {}).items()}
    write_ply(path, P, rgb=None if rgb is None else np.asarray(rgb), fields=cols, xyz_dtype="f8", comments=[note])
    return Path(path)


def _num(v: Any, nd: int) -> str:
    if v is None:
        return ""
    f = float(v)
    return "" if not np.isfinite(f) else f"{f:.{nd}f}"


def write_sets_csv(path: str | Path, joint_sets: list[Mapping[str, Any]]) -> Path:
    """One row per joint set (``joint_sets.json``'s ``joint_sets``), units in the header."""
    header = [
        "Set",
        "Dip [deg]",
        "Dip Direction [deg]",
        "Fisher K [-]",
        "Share [-]",
        "Points",
        "Planes",
        "Spacing [m]",
        "Persistence [m]",
        "Dominant Planes",
    ]
    rows = [
        [
            s["id"],
            _num(s.get("dip_deg"), 2),
            _num(s.get("dip_direction_deg"), 2),
            _num(s.get("fisher_k"), 1),
            _num(s.get("share"), 4),
            s.get("points", ""),
            s.get("planes", ""),
            _num(s.get("spacing_m"), 3),
            _num(s.get("persistence_m"), 3),
            s.get("dominant_planes", ""),
        ]
        for s in joint_sets
    ]
    return _write_csv(path, header, rows)


def write_planes_csv(path: str | Path, planes: list[Mapping[str, Any]], origin: ArrayLike) -> Path:
    """One row per structural plane (``joint_sets.json``'s ``planes``); centres in survey coordinates [m]."""
    o = np.asarray(origin, dtype=np.float64).reshape(3)
    header = [
        "Plane",
        "Set",
        "Dip [deg]",
        "Dip Direction [deg]",
        "X [m]",
        "Y [m]",
        "Z [m]",
        "Area [m2]",
        "Points",
        "Extent Dip [m]",
        "Extent Strike [m]",
        "RMS [m]",
        "Dominant",
    ]
    rows = []
    for p in planes:
        c = np.asarray(p["centroid"], dtype=np.float64) + o
        rows.append(
            [
                p["id"],
                p["set_id"],
                _num(p.get("dip_deg"), 2),
                _num(p.get("dip_direction_deg"), 2),
                _num(c[0], 3),
                _num(c[1], 3),
                _num(c[2], 3),
                _num(p.get("area_m2"), 4),
                p.get("points", ""),
                _num(p.get("extent_dip_m"), 3),
                _num(p.get("extent_strike_m"), 3),
                _num(p.get("rms_m"), 4),
                "yes" if p.get("dominant") else "no",
            ]
        )
    return _write_csv(path, header, rows)


def _write_csv(path: str | Path, header: list[str], rows: list[list[Any]]) -> Path:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\r\n")  # RFC 4180 line ends: Excel's own
        w.writerow(header)
        w.writerows(rows)
    return out
