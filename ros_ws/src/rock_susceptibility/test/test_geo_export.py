"""Outputs geoscientists open (issue 26 part 4): LAS 1.4 / LAZ, CSV of sets and planes, survey-coordinate PLY.

Round trips go through laspy (an independent reader): the coordinates equal the input survey coordinates
to 1 mm, the extra dimensions keep their values, the input's CRS VLR is carried over.  The real LAZ of
``shared/data/real/qcompass-example`` (a CloudCompare sample, LAS 1.2, UTM) is the smoke input when present.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import laspy
import numpy as np
import pytest

from rock_susceptibility.cloud_io import CloudIOError, read_cloud, write_ply
from rock_susceptibility.geo_export import write_las, write_planes_csv, write_sets_csv, write_survey_ply
from rock_susceptibility.kinematics import JointSet
from rockar_tools.cli_susceptibility import DEFAULTS, plane_ids_from_segmented, prepare_susceptibility

ORIGIN = np.array([244398.125, 6010935.75, 18.5])  # UTM-like: float32 would keep ~0.5 m here
WKT = b'PROJCS["WGS 84 / UTM zone 56S",GEOGCS["WGS 84"],UNIT["metre",1]]\x00'


def _real_laz() -> Path | None:
    for parent in Path(__file__).resolve().parents:
        p = parent / "shared" / "data" / "real" / "qcompass-example" / "example_data.laz"
        if p.is_file():
            return p
    return None


def _source_las(path: Path, P: np.ndarray) -> Path:
    """A LAS 1.2 survey file with a WKT CRS VLR and a custom VLR (what write_las must carry over)."""
    h = laspy.LasHeader(version="1.2", point_format=3)
    h.scales = [0.0001, 0.0001, 0.0001]
    h.offsets = np.floor(P.min(axis=0))
    h.vlrs.append(laspy.VLR(user_id="LASF_Projection", record_id=2112, description="OGC WKT", record_data=WKT))
    h.vlrs.append(laspy.VLR(user_id="SurveyCo", record_id=7, description="flight", record_data=b"run 12"))
    las = laspy.LasData(h)
    las.x, las.y, las.z = P[:, 0], P[:, 1], P[:, 2]
    las.write(str(path))
    return path


def test_las_round_trip_survey_coordinates_crs_and_fields(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    P = ORIGIN + rng.uniform(-50, 50, (2000, 3))
    src = _source_las(tmp_path / "survey.las", P)
    cloud = read_cloud(src)  # origin "auto": local float64 coordinates
    rgb = rng.integers(0, 256, (2000, 3), dtype=np.uint8)
    fields = {
        "set_id": rng.integers(-1, 4, 2000).astype(np.int32),
        "plane_id": rng.integers(-1, 50, 2000).astype(np.int32),
        "dip": rng.uniform(0, 90, 2000).astype(np.float32),
        "dip_direction": rng.uniform(0, 360, 2000).astype(np.float32),
        "susceptibility_planar": rng.uniform(0, 1, 2000).astype(np.float32),
        "susceptibility_wedge": rng.uniform(0, 1, 2000).astype(np.float32),
        "susceptibility_toppling": rng.uniform(0, 1, 2000).astype(np.float32),
    }
    for suffix in (".laz", ".las"):
        out = write_las(tmp_path / f"out{suffix}", cloud.xyz, cloud.origin, rgb=rgb, fields=fields, source=src)
        las = laspy.read(str(out))
        assert (str(las.header.version), las.header.point_format.id) == ("1.4", 7)
        got = np.stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)], axis=1)
        assert np.max(np.abs(got - P)) < 1e-3  # the survey's own coordinates, to 1 mm
        np.testing.assert_allclose(las.header.scales, [0.0001] * 3)  # the input's precision kept
        for name, values in fields.items():
            np.testing.assert_array_equal(np.asarray(las[name]), values)
        np.testing.assert_array_equal(np.asarray(las.red), rgb[:, 0].astype(np.uint16) * 257)
        vlrs = {(v.user_id, v.record_id): v for v in las.header.vlrs}
        assert "UTM zone 56S" in vlrs[("LASF_Projection", 2112)].string and las.header.global_encoding.wkt
        assert vlrs[("SurveyCo", 7)].record_data == b"run 12"
    # no source: 1 mm scale, still the survey coordinates
    las = laspy.read(str(write_las(tmp_path / "plain.laz", cloud.xyz, cloud.origin)))
    assert las.header.point_format.id == 6 and np.max(np.abs(np.asarray(las.x) - P[:, 0])) < 1e-3
    with pytest.raises(CloudIOError, match="3 values for 2000"):
        write_las(tmp_path / "bad.laz", cloud.xyz, cloud.origin, fields={"dip": np.zeros(3)})
    with pytest.raises(CloudIOError, match="suffix"):
        write_las(tmp_path / "bad.ply", cloud.xyz, cloud.origin)


def test_las_evlrs_carried_and_copc_index_records_dropped(tmp_path: Path) -> None:
    """A LAS 1.4 survey's EVLRs reach the output; COPC's info VLR / hierarchy EVLR do not (wrong octree)."""
    from laspy.vlrs.vlrlist import VLRList

    rng = np.random.default_rng(11)
    P = ORIGIN + rng.uniform(-5, 5, (300, 3))
    h = laspy.LasHeader(version="1.4", point_format=6)
    h.vlrs.append(laspy.VLR(user_id="copc", record_id=1, description="copc info", record_data=bytes(160)))
    las = laspy.LasData(h)
    las.x, las.y, las.z = P[:, 0], P[:, 1], P[:, 2]
    las.evlrs = VLRList(
        [
            laspy.VLR(user_id="SurveyCo", record_id=9, description="waveform", record_data=b"w" * 64),
            laspy.VLR(user_id="copc", record_id=1000, description="copc hierarchy", record_data=bytes(32)),
        ]
    )
    src = tmp_path / "survey14.las"
    las.write(str(src))
    cloud = read_cloud(src)
    out = laspy.read(str(write_las(tmp_path / "out.laz", cloud.xyz, cloud.origin, source=src)))
    assert [(e.user_id, e.record_id, e.record_data) for e in out.header.evlrs] == [("SurveyCo", 9, b"w" * 64)]
    assert all(v.user_id != "copc" for v in out.header.vlrs)


def test_real_laz_round_trip() -> None:
    real = _real_laz()
    if real is None:
        pytest.skip("shared/data/real/qcompass-example/example_data.laz is not beside the repository")
    import tempfile

    src = laspy.read(str(real))
    cloud = read_cloud(real)
    with tempfile.TemporaryDirectory() as d:
        out = write_las(
            Path(d) / "real.laz",
            cloud.xyz,
            cloud.origin,
            rgb=cloud.rgb,
            source=real,
            fields={"set_id": np.zeros(len(cloud), np.int16)},
        )
        las = laspy.read(str(out))
    for axis in "xyz":
        assert np.max(np.abs(np.asarray(las[axis]) - np.asarray(src[axis]))) < 1e-3
    assert len(las.points) == len(src.points) == 268035


def test_survey_ply_is_double_and_lines_up(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    local = rng.uniform(-10, 10, (500, 3))
    path = write_survey_ply(tmp_path / "s.ply", local, ORIGIN, fields={"set_id": np.arange(500, dtype=np.int32)})
    head = path.read_bytes()[:400].decode("ascii", "replace")
    assert "property double x" in head and "comment origin" not in head  # nothing to re-apply: lines up as is
    back = read_cloud(path, origin="none")
    np.testing.assert_array_equal(back.xyz, local + ORIGIN)  # float64 all the way
    np.testing.assert_array_equal(back.fields["set_id"], np.arange(500))


def test_csv_of_sets_and_planes(tmp_path: Path) -> None:
    sets = [
        {
            "id": "J1",
            "dip_deg": 62.5,
            "dip_direction_deg": 118.25,
            "fisher_k": 41.0,
            "share": 0.4,
            "points": 900,
            "planes": 12,
            "spacing_m": 0.85,
            "persistence_m": 3.2,
            "dominant_planes": 3,
        },
        {
            "id": "J2",
            "dip_deg": 80.0,
            "dip_direction_deg": 5.0,
            "fisher_k": None,
            "share": 0.2,
            "points": 400,
            "planes": 4,
            "spacing_m": float("nan"),
            "persistence_m": None,
            "dominant_planes": 0,
        },
    ]
    planes = [
        {
            "id": "P1",
            "set_id": "J1",
            "dip_deg": 61.0,
            "dip_direction_deg": 120.0,
            "centroid": [1.5, -2.0, 3.25],
            "points": 80,
            "area_m2": 1.25,
            "extent_dip_m": 1.1,
            "extent_strike_m": 1.4,
            "rms_m": 0.004,
            "dominant": True,
        }
    ]
    with open(write_sets_csv(tmp_path / "sets.csv", sets), newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    assert rows[0]["Dip [deg]"] == "62.50" and rows[0]["Dip Direction [deg]"] == "118.25"
    assert rows[0]["Spacing [m]"] == "0.850" and rows[1]["Spacing [m]"] == "" and rows[1]["Fisher K [-]"] == ""
    with open(write_planes_csv(tmp_path / "planes.csv", planes, ORIGIN), newline="", encoding="utf-8") as f:
        (p,) = list(csv.DictReader(f))
    assert (p["Plane"], p["Set"], p["Dominant"]) == ("P1", "J1", "yes")
    assert [float(p[k]) for k in ("X [m]", "Y [m]", "Z [m]")] == pytest.approx(ORIGIN + [1.5, -2.0, 3.25], abs=1e-3)
    assert "Area [m2]" in p


def test_susceptibility_stage_writes_the_export(tmp_path: Path) -> None:
    """prepare_susceptibility: every point in susceptibility.laz with its set, plane and per-mechanism index."""
    rng = np.random.default_rng(0)
    n = np.array([np.sin(np.radians(70)), 0.0, np.cos(np.radians(70))])
    a, b = np.array([0.0, 1.0, 0.0]), np.cross(n, [0.0, 1.0, 0.0])
    uv = rng.uniform(-3, 3, (1500, 2))
    xyz = uv[:, :1] * a + uv[:, 1:] * b
    normals = np.tile(n, (1500, 1))
    seg = tmp_path / "segmented_cloud.ply"
    write_ply(seg, xyz[::3], fields={"plane_id": np.arange(500, dtype=np.int32)}, origin=ORIGIN)
    plane_id = plane_ids_from_segmented(xyz, ORIGIN, seg, max_dist_m=1e-6)
    assert plane_id is not None and np.array_equal(plane_id[::3], np.arange(500)) and (plane_id[1::3] == -1).all()
    cfg = json.loads(json.dumps(DEFAULTS))
    cfg["figures"] = False
    sets = [JointSet("J1", 40, 90, 0.5, 5.0), JointSet("J2", 60, 270), JointSet("J3", 50, 150, 1.0, 2.0)]
    out = tmp_path / "susc"
    summary = prepare_susceptibility(
        xyz, sets, out, cfg, normals=normals, origin=ORIGIN, progress=False, plane_id=plane_id
    )
    assert summary["files"]["export_laz"] == "susceptibility.laz"
    las = laspy.read(str(out / "susceptibility.laz"))
    got = np.stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)], axis=1)
    assert np.max(np.abs(got - (xyz + ORIGIN))) < 1e-3
    np.testing.assert_array_equal(np.asarray(las["plane_id"]), plane_id)
    assert {
        "set_id",
        "dip",
        "dip_direction",
        "overhang",
        "susceptibility_planar",
        "susceptibility_wedge",
        "susceptibility_toppling",
    } <= set(las.point_format.extra_dimension_names)
    np.testing.assert_allclose(np.asarray(las["dip"]), 70.0, atol=1e-3)  # the slope's own dip
    # the tablet layer planar.ply holds the feasible points with their index: the export has the same index
    # there and 0 everywhere else
    from scipy.spatial import cKDTree

    planar = read_cloud(out / "planar.ply")
    dist, idx = cKDTree(xyz).query(planar.xyz)
    assert len(planar) > 0 and dist.max() < 1e-5
    sus = np.asarray(las["susceptibility_planar"])
    np.testing.assert_array_equal(sus[idx], planar.fields["susceptibility"])
    rest = np.ones(len(xyz), bool)
    rest[idx] = False
    assert (sus[rest] == 0).all()
