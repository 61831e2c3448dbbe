"""``rockar notes export SITE_OR_NOTES --out F [--crs EPSG:...] [--format geojson|csv]``: field notes out.

``SITE_OR_NOTES`` is a prepared site directory (its ``notes.json``, origin and ``georef.json`` CRS) or a notes
file (:mod:`rock_tracking.view.notes`).  The format follows ``--out``'s suffix (``.geojson`` / ``.json`` ->
GeoJSON, ``.csv`` -> CSV) or ``--format``; without either: GeoJSON in WGS84 when the CRS is known, CSV in the
slope frame otherwise.  GeoJSON without a CRS is an error that says how to give one.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from rock_geometry.errors import RockARError
from rock_tracking.view.notes import NOTES_FILE, NoteStore


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", metavar="SITE_OR_NOTES", help="prepared site directory or notes.json")
    parser.add_argument("--out", required=True, metavar="F", help="output file (.geojson or .csv)")
    parser.add_argument("--crs", help="the survey's CRS, e.g. EPSG:32633 (overrides the site's georef.json)")
    parser.add_argument("--format", choices=("geojson", "csv"), help="default: from --out, else by the CRS")


def choose_format(out: Path, fmt: str | None, crs: str | None) -> str:
    """geojson or csv (see the module docstring)."""
    if fmt:
        return fmt
    suffix = out.suffix.lower()
    if suffix in (".geojson", ".json"):
        return "geojson"
    if suffix == ".csv":
        return "csv"
    return "geojson" if crs else "csv"


def run(args: argparse.Namespace) -> int:
    src = Path(args.source).expanduser()
    try:
        if src.is_dir():
            if not (src / NOTES_FILE).is_file():
                print(
                    f"rockar notes export: no {NOTES_FILE} in {src}: no notes were taken at this site", file=sys.stderr
                )
                return 1
            store = NoteStore.for_site(src)
        elif src.is_file():
            store = NoteStore(src)
        else:
            print(f"rockar notes export: {src}: no such site directory or notes file", file=sys.stderr)
            return 1
        crs = args.crs or store.crs
        out = Path(args.out).expanduser()
        fmt = choose_format(out, args.format, crs)
        if fmt == "geojson":
            out.write_text(json.dumps(store.to_geojson(crs), indent=1))
            print(f"wrote {len(store.notes)} notes to {out} (GeoJSON, WGS84, from {crs})")
        else:
            store.write_csv(out)
            print(f"wrote {len(store.notes)} notes to {out} (CSV, slope frame, origin {store.origin.tolist()})")
    except (RockARError, OSError) as exc:
        print(f"rockar notes export: {exc}", file=sys.stderr)
        return 1
    return 0
