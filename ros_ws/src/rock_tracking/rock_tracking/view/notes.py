"""Field notes: markers with a short text or a preset tag on the rock (issue 22, field view item 6).

A :class:`NoteStore` is one JSON file (default ``<prepared site>/notes.json``, so a later session of the same
site shows the notes again), rewritten atomically on every change::

    {
      "format_version": 1,
      "kind": "rockar_field_notes",
      "frame": "slope",
      "origin": [x, y, z],        # georeferenced offset of the slope frame [m], float64 (survey = point + origin)
      "crs": "EPSG:32633" | null, # the survey's coordinate reference system, when known
      "notes": [{"id": "N1", "point": [x, y, z], "survey_point": [X, Y, Z], "text": "...", "tag": "open joint" | null,
                 "created": "2026-12-23T14:05:00Z"}, ...]
    }

``point`` is in the slope frame [m]; ``survey_point`` = ``point + origin`` in float64 (the survey's own
coordinates, e.g. UTM), written for readers that do not add the origin themselves.  The origin comes from
the prepared site (``discontinuities/joint_sets.json``, whose coordinates are the cloud's minus that
origin, :mod:`rock_susceptibility.cloud_io`); the CRS from the site's ``georef.json``
(``{"format_version": 1, "crs": "EPSG:..."}`` next to the prepared stages), else from the surveyed cloud
itself when it is a LAS / LAZ file with a CRS record (laspy ``parse_crs``; PLY / XYZ clouds carry none),
or is given (``rockar notes export --crs``).

Export: :meth:`NoteStore.to_geojson` (WGS84 longitude / latitude through pyproj; needs the CRS) and
:meth:`NoteStore.write_csv` (the slope frame, plus the survey coordinates).  Pure: no rclpy; the
MarkerArray conversion is :func:`rock_msgs_py.view_msgs.notes_to_marker_array`.
"""

from __future__ import annotations

import csv
import json
import math
import os
import tempfile
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rock_geometry.errors import ConfigError, FormatVersionError, RockARError

__all__ = [
    "FORMAT_VERSION",
    "MAX_NOTES",
    "MAX_TEXT",
    "NOTES_FILE",
    "PRESET_TAGS",
    "Note",
    "NoteError",
    "NoteStore",
    "site_georef",
]

FORMAT_VERSION = 1
SUPPORTED_VERSIONS = (1,)
KIND = "rockar_field_notes"
NOTES_FILE = "notes.json"
GEOREF_FILE = "georef.json"
#: longest note text [characters]; more notes than MAX_NOTES in one file are refused (bounded memory, file size)
MAX_TEXT = 200
MAX_NOTES = 2000
#: the preset tags the field view offers (a note has a text, a tag, or both)
PRESET_TAGS = (
    "open joint",
    "loose block",
    "water seepage",
    "rockfall scar",
    "vegetation",
    "fresh break",
    "check again",
)


class NoteError(RockARError, ValueError):
    """A note or a notes file is malformed (the message names the file / field and the fix)."""


@dataclass(frozen=True)
class Note:
    """One marker: ``point`` (3,) in the slope frame [m], a short ``text`` and/or a preset ``tag``."""

    id: str
    point: NDArray[np.float64]
    text: str
    tag: str | None
    created: str

    def survey_point(self, origin: ArrayLike) -> NDArray[np.float64]:
        """The point in the survey's coordinates (slope + origin, float64) [m]."""
        return np.asarray(self.point, np.float64) + np.asarray(origin, np.float64)

    def title(self) -> str:
        """What a marker label shows: ``"open joint: 2 cm aperture"``."""
        return ": ".join(s for s in (self.tag or "", self.text) if s)


def _clean_text(text: object, where: str) -> str:
    if not isinstance(text, str):
        raise NoteError(f"{where}: text must be a string, got {type(text).__name__}")
    t = " ".join("".join(c if c.isprintable() else " " for c in text).split())
    if len(t) > MAX_TEXT:
        raise NoteError(f"{where}: text is {len(t)} characters; keep a note to {MAX_TEXT}")
    return t


def _check_point(point: object, where: str) -> NDArray[np.float64]:
    try:
        p = np.asarray(point, dtype=np.float64).reshape(3)
    except (TypeError, ValueError) as exc:
        raise NoteError(f"{where}: point must be [x, y, z] in metres, got {point!r}") from exc
    if not np.all(np.isfinite(p)):
        raise NoteError(f"{where}: point has NaN / inf: {p.tolist()}")
    return p


def site_georef(site_dir: str | Path) -> tuple[NDArray[np.float64], str | None]:
    """(origin (3,) float64 [m], CRS or None) of a prepared site (see the module docstring).

    ``site_dir``: ``rockar prepare all --out`` directory. A site without ``discontinuities/joint_sets.json``
    has the zero origin.
    """
    d = Path(site_dir)
    origin = np.zeros(3)
    cloud = ""
    js = d / "discontinuities" / "joint_sets.json"
    if js.is_file():
        # Imported on use: the discontinuity outputs take about 1.2 s to import (measured).
        from rock_susceptibility.discontinuities.sets_file import load_joint_sets

        doc = load_joint_sets(js)
        origin = np.asarray(doc["origin"], np.float64)
        cloud = str(doc.get("input_path") or "")
    crs: str | None = None
    g = d / GEOREF_FILE
    if g.is_file():
        try:
            doc = json.loads(g.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ConfigError(f"{g}: cannot read ({exc}); write {{'format_version': 1, 'crs': 'EPSG:...'}}") from exc
        if not isinstance(doc, dict) or doc.get("format_version") not in SUPPORTED_VERSIONS:
            raise FormatVersionError(f"{g}: format_version must be one of {SUPPORTED_VERSIONS}")
        crs = doc.get("crs") or None
        if crs is not None and not isinstance(crs, str):
            raise ConfigError(f"{g}: crs must be a string like 'EPSG:32633', got {crs!r}")
    elif cloud:
        crs = las_crs(cloud)
    return origin, crs


def las_crs(path: str | Path) -> str | None:
    """The CRS of a LAS / LAZ cloud (``"EPSG:32633"``, or PROJ's text when it has no EPSG code); None for
    another format, a missing file or a file without a CRS record."""
    p = Path(path)
    if p.suffix.lower() not in (".las", ".laz") or not p.is_file():
        return None
    import laspy  # imported on use: about 0.6 s (measured), needed only for a LAS site's CRS

    try:
        with laspy.open(str(p)) as f:
            crs = f.header.parse_crs()
    except Exception:  # an unreadable CRS record means "unknown", as for a cloud without one
        return None
    if crs is None:
        return None
    epsg = crs.to_epsg()
    return f"EPSG:{epsg}" if epsg else str(crs.to_string())


def _utc_now() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


class NoteStore:
    """The notes of one site, kept in ``path`` (see the module docstring for the format).

    Args:
        path: the notes file; read when it exists.
        origin: (3,) georeferenced offset of the slope frame [m]; must agree (1 mm) with the file's.
        crs: the survey's CRS ("EPSG:32633"), or None when unknown; a file's own CRS is kept when None.
    """

    def __init__(self, path: str | Path, origin: ArrayLike | None = None, crs: str | None = None) -> None:
        self.path = Path(path)
        self.notes: list[Note] = []
        self.origin = np.zeros(3) if origin is None else np.asarray(origin, np.float64).reshape(3)
        self.crs = crs
        if self.path.is_file():
            self._read(origin, crs)

    @classmethod
    def for_site(cls, site_dir: str | Path, path: str | Path | None = None) -> NoteStore:
        """The store of a prepared site: ``site_dir/notes.json`` (or ``path``), origin and CRS of the site."""
        origin, crs = site_georef(site_dir)
        return cls(Path(path) if path else Path(site_dir) / NOTES_FILE, origin, crs)

    # --- file ------------------------------------------------------------------------------
    def _read(self, origin: ArrayLike | None, crs: str | None) -> None:
        p = self.path
        try:
            doc = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise NoteError(f"{p}: cannot read the notes file ({exc}); move it away to start a new one") from exc
        if not isinstance(doc, dict) or "format_version" not in doc:
            raise FormatVersionError(f"{p}: no format_version; not a RockAR notes file")
        if doc["format_version"] not in SUPPORTED_VERSIONS:
            raise FormatVersionError(
                f"{p}: format_version {doc['format_version']!r} is not supported (supported: {SUPPORTED_VERSIONS})"
            )
        if doc.get("kind") != KIND:
            raise NoteError(f"{p}: kind {doc.get('kind')!r}, expected {KIND!r}")
        file_origin = _check_point(doc.get("origin"), f"{p}: origin")
        if origin is not None and np.max(np.abs(file_origin - self.origin)) > 1e-3:
            raise NoteError(
                f"{p}: the notes' origin {file_origin.tolist()} differs from the site's {self.origin.tolist()}: "
                "notes of another site? give another notes file"
            )
        self.origin = file_origin
        file_crs = doc.get("crs")
        if crs is not None and file_crs not in (None, crs):
            raise NoteError(f"{p}: the notes are in CRS {file_crs!r}, the site says {crs!r}")
        self.crs = crs or file_crs
        raw = doc.get("notes")
        if not isinstance(raw, list):
            raise NoteError(f"{p}: 'notes' must be a list")
        if len(raw) > MAX_NOTES:
            raise NoteError(f"{p}: {len(raw)} notes, more than the {MAX_NOTES} a file may hold")
        for i, n in enumerate(raw):
            where = f"{p}: notes[{i}]"
            if not isinstance(n, dict) or not isinstance(n.get("id"), str):
                raise NoteError(f"{where}: expected an object with an 'id' string")
            tag = n.get("tag")
            if tag is not None and not isinstance(tag, str):
                raise NoteError(f"{where}: tag must be a string or null")
            self.notes.append(
                Note(
                    n["id"],
                    _check_point(n.get("point"), where),
                    _clean_text(n.get("text", ""), where),
                    tag,
                    str(n.get("created", "")),
                )
            )

    def to_dict(self) -> dict[str, Any]:
        """The file's content (see the module docstring)."""
        return {
            "format_version": FORMAT_VERSION,
            "kind": KIND,
            "frame": "slope",
            "origin": [float(v) for v in self.origin],
            "crs": self.crs,
            "notes": [
                {
                    "id": n.id,
                    "point": [float(v) for v in n.point],
                    "survey_point": [float(v) for v in n.survey_point(self.origin)],
                    "text": n.text,
                    "tag": n.tag,
                    "created": n.created,
                }
                for n in self.notes
            ],
        }

    def save(self) -> Path:
        """Write the file atomically (a temporary file in the same directory, then a rename)."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".notes-", suffix=".json", dir=self.path.parent)
        try:
            with os.fdopen(fd, "w") as f:
                json.dump(self.to_dict(), f, indent=1)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return self.path

    # --- editing -----------------------------------------------------------------------------
    def add(self, point: ArrayLike, text: str = "", tag: str | None = None, created: str | None = None) -> Note:
        """A new note at ``point`` (slope frame [m]) with a ``text`` and/or a preset ``tag``; saved at once."""
        where = f"note for {self.path}"
        p = _check_point(point, where)
        t = _clean_text(text, where)
        if tag is not None and tag not in PRESET_TAGS:
            raise NoteError(f"{where}: tag {tag!r} is not a preset; use one of {', '.join(PRESET_TAGS)} (or a text)")
        if not t and tag is None:
            raise NoteError(f"{where}: a note needs a text or a tag")
        if len(self.notes) >= MAX_NOTES:
            raise NoteError(f"{self.path}: already {MAX_NOTES} notes; export and start a new notes file")
        number = 1 + max((int(n.id[1:]) for n in self.notes if n.id[:1] == "N" and n.id[1:].isdigit()), default=0)
        note = Note(f"N{number}", p, t, tag, created or _utc_now())
        self.notes.append(note)
        self.save()
        return note

    def remove(self, note_id: str) -> bool:
        """Delete a note by id (saved at once); False when there is none of that id."""
        keep = [n for n in self.notes if n.id != note_id]
        if len(keep) == len(self.notes):
            return False
        self.notes = keep
        self.save()
        return True

    # --- export ------------------------------------------------------------------------------
    def to_geojson(self, crs: str | None = None) -> dict[str, Any]:
        """A GeoJSON FeatureCollection of the notes in WGS84 (longitude, latitude, height [m]).

        ``crs``: the survey's CRS, default the store's. Raises NoteError when neither is known.
        """
        # Imported on use: pyproj takes about 0.25 s (measured), needed only for the GeoJSON export.
        from pyproj import CRS, Transformer
        from pyproj.exceptions import CRSError

        source = crs or self.crs
        if not source:
            raise NoteError(
                f"{self.path}: the survey's CRS is unknown, so no WGS84 coordinates; give --crs EPSG:... or "
                f"write {GEOREF_FILE} in the site, or export CSV in the slope frame"
            )
        try:
            tf = Transformer.from_crs(CRS.from_user_input(source), CRS.from_epsg(4326), always_xy=True)
        except CRSError as exc:
            raise NoteError(f"CRS {source!r} is not known to PROJ ({exc}); give e.g. EPSG:32633") from exc
        features = []
        for n in self.notes:
            s = n.survey_point(self.origin)
            lon, lat, h = tf.transform(s[0], s[1], s[2])
            if not (math.isfinite(lon) and math.isfinite(lat)):
                raise NoteError(f"note {n.id}: survey point {s.tolist()} is outside CRS {source!r}")
            features.append(
                {
                    "type": "Feature",
                    "id": n.id,
                    "geometry": {"type": "Point", "coordinates": [lon, lat, h]},
                    "properties": {
                        "id": n.id,
                        "text": n.text,
                        "tag": n.tag,
                        "created": n.created,
                        "slope_point": [float(v) for v in n.point],
                        "survey_point": [float(v) for v in s],
                        "survey_crs": source,
                    },
                }
            )
        return {"type": "FeatureCollection", "features": features}

    def write_csv(self, path: str | Path) -> Path:
        """CSV of the notes: id, x_m, y_m, z_m (slope frame), survey_x/y/z (slope + origin), tag, text, created."""
        out = Path(path)
        with open(out, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["id", "x_m", "y_m", "z_m", "survey_x", "survey_y", "survey_z", "tag", "text", "created"])
            for n in self.notes:
                s = n.survey_point(self.origin)
                xyz = [repr(float(v)) for v in (*n.point, *s)]
                w.writerow([n.id, *xyz, n.tag or "", n.text, n.created])
        return out
