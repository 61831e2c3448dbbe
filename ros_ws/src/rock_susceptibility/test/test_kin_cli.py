"""`rockar prepare susceptibility` / `prepare all`: joint-set lists, the prepared directory, caching."""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml

import rock_susceptibility
from rock_geometry.errors import ConfigError, FormatVersionError
from rock_susceptibility.cloud_io import read_cloud, write_ply
from rock_susceptibility.kin_outputs import (
    JointSetDefaultsWarning,
    assign_sets,
    load_joint_set_list,
    read_summary,
)
from rock_susceptibility.kinematics import DEFAULT_PERSISTENCE_M, DEFAULT_SPACING_M, JointSet, set_geometry
from rockar_tools import cli_prepare_all, cli_susceptibility

PKG = Path(rock_susceptibility.__file__).resolve().parent.parent


def cliff(seed: int = 0, n: int = 1500):
    """East-facing 70° slope (y < 5) and 110° overhang (y > 5) patches; exact outward normals."""
    rng = np.random.default_rng(seed)
    pts, nrm = [], []
    for cy, slope in ((0.0, 70.0), (10.0, 110.0)):
        s = np.radians(slope)
        nn = np.array([np.sin(s), 0.0, np.cos(s)])
        a, b = np.array([0.0, 1.0, 0.0]), np.cross(nn, [0.0, 1.0, 0.0])
        uv = rng.uniform(-3, 3, (n, 2))
        pts.append(np.array([0.0, cy, 0.0]) + uv[:, :1] * a + uv[:, 1:] * b)
        nrm.append(np.tile(nn, (n, 1)))
    return np.vstack(pts), np.vstack(nrm)


def test_config_yaml_mirrors_the_code_defaults():
    data = yaml.safe_load((PKG / "config" / "susceptibility.yaml").read_text())
    assert data.pop("format_version") == 1
    assert data == cli_susceptibility.DEFAULTS
    ms = yaml.safe_load((PKG / "config" / "susceptibility_map_server.yaml").read_text())
    assert set(ms["susceptibility_map_server"]["ros__parameters"]) == {
        "directory",
        "voxel_size_m",
        "layers",
        "template",
        "frame_id",
        "edge_width_m",
        "layer_cache",
    }
    site = yaml.safe_load((PKG / "config" / "prepare_site.yaml").read_text())
    assert site["format_version"] == 1 and site["cloud"].endswith("bags/survey/cloud.ply")


def test_hand_written_yaml_with_defaults_warns(tmp_path):
    p = tmp_path / "field.yaml"
    p.write_text(
        "joint_sets:\n"
        "  - {id: K1, dip_deg: 42, dip_direction_deg: 135, spacing_m: 0.6, persistence_m: 4}\n"
        "  - {dip_deg: 78, dip_direction_deg: 310}\n"
    )
    with pytest.warns(JointSetDefaultsWarning, match="J2"):
        sets, info = load_joint_set_list(p)
    assert sets[0] == JointSet("K1", 42, 135, 0.6, 4.0)
    assert sets[1] == JointSet("J2", 78, 310, DEFAULT_SPACING_M, DEFAULT_PERSISTENCE_M)
    assert info["defaulted"] == {"J2": ["spacing_m", "persistence_m"]}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sets, _ = load_joint_set_list(p, select=["K1"])  # the defaulted set is not selected: no warning
    assert [s.id for s in sets] == ["K1"]


def test_discontinuity_stage_file_and_bad_versions(tmp_path):
    doc = {
        "format_version": 1,
        "origin": [0.0, 0.0, 0.0],
        "joint_sets": [
            {
                "id": "J1",
                "dip_deg": 50.0,
                "dip_direction_deg": 90.0,
                "fisher_k": 40,
                "share": 0.5,
                "spacing_m": 0.8,
                "persistence_m": None,
            },
        ],
        "planes": [],
        "params": {},
        "input_sha256": "x",
    }
    p = tmp_path / "joint_sets.json"
    p.write_text(json.dumps(doc))
    with pytest.warns(JointSetDefaultsWarning, match="persistence_m"):
        sets, _ = load_joint_set_list(p)
    assert sets[0].spacing_m == 0.8 and sets[0].persistence_m == DEFAULT_PERSISTENCE_M
    doc["format_version"] = 2
    p.write_text(json.dumps(doc))
    with pytest.raises(FormatVersionError, match="format_version"):
        load_joint_set_list(p)
    del doc["format_version"]
    p.write_text(json.dumps(doc))
    with pytest.raises(FormatVersionError, match="format_version"):
        load_joint_set_list(p)
    (tmp_path / "bad.yaml").write_text("sets: []\n")
    with pytest.raises(ConfigError, match="joint_sets"):
        load_joint_set_list(tmp_path / "bad.yaml")
    with pytest.raises(ConfigError, match="not in the file"):
        load_joint_set_list(_write(tmp_path), select=["J9"])


def _write(tmp_path):
    q = tmp_path / "ok.yaml"
    q.write_text("joint_sets:\n  - {dip_deg: 10, dip_direction_deg: 0, spacing_m: 1, persistence_m: 1}\n")
    return q


def test_set_assignment_cone():
    g = set_geometry([JointSet("A", 0, 0), JointSet("B", 90, 90)])
    n = np.array([[0, 0, 1.0], [0, 0, -1.0], [1, 0, 0.1], [-1, 0, 0], [1, 1, 1.0]])
    assert assign_sets(n, g, 30).tolist() == [0, 0, 1, 1, -1]


def test_prepare_susceptibility_end_to_end(tmp_path):
    xyz, n = cliff()
    cloud = tmp_path / "cloud.ply"
    write_ply(cloud, xyz, normals=n, origin=np.array([500000.0, 4000000.0, 100.0]))
    sets = tmp_path / "sets.yaml"
    sets.write_text(
        "joint_sets:\n"
        "  - {id: J1, dip_deg: 40, dip_direction_deg: 90, spacing_m: 0.5, persistence_m: 5}\n"
        "  - {id: J2, dip_deg: 60, dip_direction_deg: 270, spacing_m: 1, persistence_m: 3}\n"
        "  - {id: J3, dip_deg: 50, dip_direction_deg: 200, spacing_m: 1, persistence_m: 2}\n"
    )
    out = tmp_path / "out"
    parser = argparse.ArgumentParser()
    cli_susceptibility.add_arguments(parser)
    args = parser.parse_args([str(cloud), "--joint-sets", str(sets), "--out", str(out), "--use-file-normals"])
    assert cli_susceptibility.run(args) == 0
    summary = read_summary(out)
    assert summary["format_version"] == 1 and summary["origin"] == [500000.0, 4000000.0, 100.0]
    for f in ("orientation.ply", "planar.ply", "wedge.ply", "toppling.ply", "joint_sets.ply"):
        assert (out / f).is_file()
    for f in summary["figures"].values():
        assert (out / f).stat().st_size > 5000
    orient = read_cloud(out / "orientation.ply")
    overhang = orient.fields["overhang"].astype(bool)
    np.testing.assert_array_equal(overhang, xyz[:, 1] > 5)
    # fig. 12 colours: green normal, red overhang
    assert np.all(orient.rgb[overhang] == [220, 40, 40]) and np.all(orient.rgb[~overhang] == [40, 170, 60])
    np.testing.assert_allclose(orient.fields["dip_deg"], 70, atol=1e-3)
    np.testing.assert_allclose(orient.fields["dip_direction_deg"][overhang], 270, atol=1e-3)
    st = summary["stats"]["mechanisms"]
    # J1 dips east out of both faces: planar on the whole cliff; J2 dips west into both: toppling everywhere
    assert st["planar"]["per_set"]["J1"]["point_share"] == 1.0
    assert st["planar"]["per_set"]["J2"]["point_share"] == 0.0
    assert st["toppling"]["per_set"]["J2"]["point_share"] == 1.0
    assert abs(st["planar"]["feasible_area_share"] - 1.0) < 1e-12
    planar = read_cloud(out / "planar.ply")
    assert len(planar) == len(xyz)
    assert np.all((planar.fields["susceptibility"] > 0) & (planar.fields["susceptibility"] <= 1))
    # the overhang gets the higher planar index (the down-dip line leaves it more steeply)
    oh_p = planar.xyz[:, 1] > 5
    assert planar.fields["susceptibility"][oh_p].min() > planar.fields["susceptibility"][~oh_p].max()
    js = read_cloud(out / "joint_sets.ply")
    assert set(np.unique(js.fields["set_id"])) <= {0, 1, 2}
    # bad input: clear error, non-zero exit
    args = parser.parse_args([str(tmp_path / "none.ply"), "--joint-sets", str(sets), "--out", str(out)])
    assert cli_susceptibility.run(args) == 2


def test_wrong_version_summary_is_rejected(tmp_path):
    with pytest.raises(FileNotFoundError, match="rockar prepare susceptibility"):
        read_summary(tmp_path)
    (tmp_path / "susceptibility.json").write_text(json.dumps({"format_version": 0}))
    with pytest.raises(FormatVersionError, match="format_version 0"):
        read_summary(tmp_path)


def test_config_overrides_and_unknown_keys(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("kinematics: {tolerance_deg: 15, friction_deg: 30}\nsusceptibility: {weights: {spacing: 2}}\n")
    cfg = cli_susceptibility.load_config(p)
    assert cfg["kinematics"]["tolerance_deg"] == 15 and cfg["kinematics"]["friction_deg"] == 30
    assert cfg["susceptibility"]["weights"]["spacing"] == 2 and cfg["susceptibility"]["weights"]["incidence"] == 1
    p.write_text("kinematic: {}\n")
    with pytest.raises(ConfigError, match="unknown key"):
        cli_susceptibility.load_config(p)


def test_prepare_all_chains_and_caches(tmp_path, capsys):
    from disc_synth import patch_cloud

    pc = patch_cloud([(60.0, 90.0, 0.8), (30.0, 250.0, 1.0), (85.0, 180.0, 1.2)], planes_per_set=3, step_m=0.1)
    cloud = tmp_path / "cloud.ply"
    write_ply(cloud, pc.xyz)
    cfg_path = tmp_path / "prep.yaml"
    cfg_path.write_text(
        "format_version: 1\ncloud: cloud.ply\n"
        # three planes per set: below the default set support (min effective planes 4, parallel planes 5): off
        "discontinuities: {dominant_min_points: 50, set_min_effective_planes: 0, set_min_parallel_planes: 0}\n"
        "susceptibility: {figures: false}\n"
    )
    cfg, base = cli_prepare_all.load_prepare_config(cfg_path)
    out = tmp_path / "prepared"
    s1 = cli_prepare_all.run_chain(cfg, base, out, log=lambda _m: None)
    assert s1["discontinuities"] == "ran" and s1["susceptibility"] == "ran"
    assert s1["template"].startswith("skipped")
    assert read_summary(out / "susceptibility")["joint_sets"]
    s2 = cli_prepare_all.run_chain(cfg, base, out, log=lambda _m: None)
    assert s2["discontinuities"] == "cached" and s2["susceptibility"] == "cached"
    # a changed susceptibility parameter re-runs only that stage
    cfg["susceptibility"]["kinematics"] = {"tolerance_deg": 25.0}
    s3 = cli_prepare_all.run_chain(cfg, base, out, log=lambda _m: None)
    assert s3["discontinuities"] == "cached" and s3["susceptibility"] == "ran"
    assert read_summary(out / "susceptibility")["params"]["kinematics"]["tolerance_deg"] == 25.0
    # updated code of a stage is not served from the cache
    real = cli_prepare_all.code_digest
    cli_prepare_all.code_digest = lambda stage: real(stage) + ("x" if stage == "susceptibility" else "")
    try:
        s4 = cli_prepare_all.run_chain(cfg, base, out, log=lambda _m: None)
    finally:
        cli_prepare_all.code_digest = real
    assert s4["discontinuities"] == "cached" and s4["susceptibility"] == "ran"
    assert len(cli_prepare_all.code_digest("discontinuities")) == 64
    assert cli_prepare_all.code_digest("discontinuities") != cli_prepare_all.code_digest("template")
    bad = tmp_path / "bad.yaml"
    bad.write_text("format_version: 3\n")
    with pytest.raises(FormatVersionError):
        cli_prepare_all.load_prepare_config(bad)
