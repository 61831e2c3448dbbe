"""Field notes (:mod:`rock_tracking.view.notes`, ``rockar notes export``): storage, georeference, export."""

from __future__ import annotations

import argparse
import csv
import json

import numpy as np
import pytest

from rock_geometry.errors import FormatVersionError
from rock_tracking.view.notes import MAX_TEXT, NoteError, NoteStore, site_georef
from rockar_tools import cli_notes

# a UTM 33N survey: easting 500 000 m is the zone's central meridian (15° E); northing 4 982 950.40 m is
# 45° N there (k0 = 0.9996 on the WGS84 ellipsoid).  The slope frame's origin keeps millimetres in float64.
ORIGIN = np.array([499990.123456789, 4982940.987654321, 512.25])
CRS = "EPSG:32633"


def make_site(tmp_path, crs: str | None = CRS, cloud: str = ""):
    d = tmp_path / "site"
    (d / "discontinuities").mkdir(parents=True)
    (d / "discontinuities" / "joint_sets.json").write_text(
        json.dumps(
            {"format_version": 1, "origin": ORIGIN.tolist(), "joint_sets": [], "planes": [], "input_path": cloud}
        )
    )
    if crs:
        (d / "georef.json").write_text(json.dumps({"format_version": 1, "crs": crs}))
    return d


def export(src, out, *extra) -> int:
    p = argparse.ArgumentParser()
    cli_notes.add_arguments(p)
    return cli_notes.run(p.parse_args([str(src), "--out", str(out), *extra]))


def test_notes_survive_a_restart_with_the_origin_in_float64(tmp_path):
    site = make_site(tmp_path)
    store = NoteStore.for_site(site)
    a = store.add([9.877, 9.4123, 1.5], "open joint, 2 cm aperture")
    b = store.add([1.0, 2.0, 3.0], tag="loose block")
    assert (a.id, b.id) == ("N1", "N2")
    again = NoteStore.for_site(site)  # a new process would do the same
    assert [n.id for n in again.notes] == ["N1", "N2"]
    assert again.notes[0].text == "open joint, 2 cm aperture" and again.notes[1].tag == "loose block"
    assert again.origin.tolist() == ORIGIN.tolist()  # bit for bit
    assert np.array_equal(again.notes[0].point, a.point)
    doc = json.loads((site / "notes.json").read_text())
    assert doc["format_version"] == 1 and doc["crs"] == CRS
    assert doc["notes"][0]["survey_point"] == (a.point + ORIGIN).tolist()
    assert again.remove("N1") and not again.remove("N1")
    assert [n.id for n in NoteStore.for_site(site).notes] == ["N2"]
    assert NoteStore.for_site(site).add([0, 0, 0], "x").id == "N3"  # ids are never reused


def test_geojson_is_wgs84(tmp_path):
    site = make_site(tmp_path)
    store = NoteStore.for_site(site)
    # at the survey point (500 000, 4 982 950.40): 15° E, 45° N
    store.add(np.array([500000.0, 4982950.40, 600.0]) - ORIGIN, "at the central meridian")
    out = tmp_path / "notes.geojson"
    assert export(site, out) == 0
    fc = json.loads(out.read_text())
    assert fc["type"] == "FeatureCollection"
    lon, lat, h = fc["features"][0]["geometry"]["coordinates"]
    assert lon == pytest.approx(15.0, abs=1e-9)
    assert lat == pytest.approx(45.0, abs=1e-6)  # 0.1 m
    assert h == pytest.approx(600.0)
    props = fc["features"][0]["properties"]
    assert props["survey_crs"] == CRS and props["text"] == "at the central meridian"


def test_csv_in_the_slope_frame_when_the_crs_is_unknown(tmp_path, capsys):
    site = make_site(tmp_path, crs=None)
    store = NoteStore.for_site(site)
    store.add([1.25, -3.5, 2.0], 'wet, "dripping"', tag="water seepage")
    out = tmp_path / "notes_out"
    assert export(site, out) == 0  # no suffix, no CRS: CSV
    rows = list(csv.DictReader(out.open()))
    assert rows[0]["id"] == "N1" and float(rows[0]["x_m"]) == 1.25 and float(rows[0]["y_m"]) == -3.5
    assert float(rows[0]["survey_x"]) == 1.25 + ORIGIN[0]
    assert rows[0]["text"] == 'wet, "dripping"' and rows[0]["tag"] == "water seepage"
    # GeoJSON asked for without a CRS: a clear error; with --crs it works from the notes file alone
    assert export(site / "notes.json", tmp_path / "n.geojson") == 1
    assert "CRS is unknown" in capsys.readouterr().err
    assert export(site / "notes.json", tmp_path / "n.geojson", "--crs", CRS) == 0


def test_bad_notes_and_files_are_refused_with_the_reason(tmp_path):
    site = make_site(tmp_path)
    store = NoteStore.for_site(site)
    with pytest.raises(NoteError, match="not a preset"):
        store.add([0, 0, 0], tag="gold")
    with pytest.raises(NoteError, match=f"keep a note to {MAX_TEXT}"):
        store.add([0, 0, 0], "x" * (MAX_TEXT + 1))
    with pytest.raises(NoteError, match="NaN"):
        store.add([0, np.nan, 0], "x")
    with pytest.raises(NoteError, match="text or a tag"):
        store.add([0, 0, 0], "  \n ")
    assert store.add([0, 0, 0], "a\x00b\nc").text == "a b c"  # control characters become spaces
    f = site / "notes.json"
    doc = json.loads(f.read_text())
    f.write_text(json.dumps({**doc, "format_version": 7}))
    with pytest.raises(FormatVersionError, match="format_version 7"):
        NoteStore(f)
    f.write_text(json.dumps({**doc, "origin": [0.0, 0.0, 0.0]}))
    with pytest.raises(NoteError, match="another site"):
        NoteStore.for_site(site)
    f.write_text("{not json")
    with pytest.raises(NoteError, match="cannot read"):
        NoteStore(f)
    assert site_georef(tmp_path / "nowhere")[1] is None
    (site / "georef.json").write_text(json.dumps({"format_version": 1, "crs": "EPSG:99999999"}))
    f.unlink()
    s = NoteStore.for_site(site)
    s.add([0, 0, 0], "x")
    with pytest.raises(NoteError, match="not known to PROJ"):
        s.to_geojson()


def test_the_crs_of_a_las_survey_is_found_without_georef(tmp_path):
    import laspy
    import pyproj

    las_path = tmp_path / "survey.las"
    h = laspy.LasHeader(point_format=3, version="1.4")
    h.offsets, h.scales = [499000.0, 4982000.0, 0.0], [0.001] * 3
    h.add_crs(pyproj.CRS(CRS))
    las = laspy.LasData(h)
    las.x, las.y, las.z = np.array([499990.0]), np.array([4982941.0]), np.array([512.0])
    las.write(str(las_path))
    site = make_site(tmp_path, crs=None, cloud=str(las_path))
    assert site_georef(site) == (pytest.approx(ORIGIN), CRS)
    (site / "georef.json").write_text(json.dumps({"format_version": 1, "crs": "EPSG:32632"}))
    assert site_georef(site)[1] == "EPSG:32632"  # the site's own statement wins
    ply = make_site(tmp_path / "p", crs=None, cloud=str(tmp_path / "cloud.ply"))
    assert site_georef(ply)[1] is None
