"""`rockar prepare template` from files (mesh + joint_sets.json + segmented cloud), and config errors."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
import trimesh
from tmpl_fixtures import make_wall, wall_config

from rock_geometry.errors import ConfigError, FormatVersionError
from rock_geometry.template import load_template
from rock_susceptibility.cloud_io import write_ply
from rock_susceptibility.template.pipeline import load_config
from rock_susceptibility.template.planes import load_planes
from rockar_tools import cli_template


def _write_inputs(tmp_path, origin=(1000.0, 2000.0, 100.0)):  # PLY meshes store float32
    w = make_wall(0)
    origin = np.asarray(origin)
    mesh = trimesh.Trimesh(w.vertices + origin, w.faces, vertex_colors=w.vertex_colors, process=False)
    mesh.export(tmp_path / "wall.ply")
    planes = [
        {
            "id": f"P{i + 1}",
            "set_id": p.set_id,
            "centroid": p.centroid.tolist(),  # local: file coordinates minus origin
            "normal": p.normal.tolist(),
            "points": int(p.points),
            "area_m2": float(p.area_m2),
            "dominant": bool(p.area_m2 >= 0.5),
        }
        for i, p in enumerate(w.planes)
    ]
    (tmp_path / "joint_sets.json").write_text(
        json.dumps({"format_version": 1, "origin": origin.tolist(), "joint_sets": [], "planes": planes})
    )
    xyz = np.concatenate([p.cloud for p in w.planes])
    pid = np.concatenate([np.full(len(p.cloud), i) for i, p in enumerate(w.planes)]).astype(np.int32)
    write_ply(
        tmp_path / "segmented_cloud.ply",
        xyz,
        fields={"plane_id": pid, "set_id": np.zeros_like(pid)},
        origin=origin,
        xyz_dtype="f8",
    )
    cfg = wall_config(-8.0, report_enabled=True)
    cfg["dominant"] = {"min_points": None, "min_area_m2": None}  # use the file's dominant flags
    import yaml

    (tmp_path / "template.yaml").write_text(yaml.safe_dump(cfg))
    return w, origin


def test_prepare_template_from_files(tmp_path):
    w, origin = _write_inputs(tmp_path)
    planes = load_planes(tmp_path / "joint_sets.json", tmp_path / "segmented_cloud.ply", mesh_origin=origin)
    assert planes[0].id == 0 and planes[0].cloud is not None
    np.testing.assert_allclose(planes[0].centroid, w.planes[0].centroid, atol=1e-6)
    parser = argparse.ArgumentParser()
    cli_template.add_arguments(parser)
    args = parser.parse_args(
        [
            "--mesh",
            str(tmp_path / "wall.ply"),
            "--joint-sets",
            str(tmp_path / "joint_sets.json"),
            "--out",
            str(tmp_path / "out"),
            "--config",
            str(tmp_path / "template.yaml"),
            "--no-progress",
        ]
    )
    assert cli_template.run(args) == 0
    t = load_template(tmp_path / "out")
    assert t.kind == "PRO_SP" and len(t) > 20
    np.testing.assert_allclose(t.origin, origin)
    # local coordinates: the template sits on the wall, about 8 m left of the middle
    assert abs(np.median(t.segments[..., 0]) + 8.0) < 2.0
    assert (tmp_path / "out" / "report.md").exists()
    pngs = sorted(p.name for p in (tmp_path / "out" / "report").glob("*.png"))
    assert "template_overlay.png" in pngs and any(n.startswith("vgsi_") for n in pngs)
    # --camera overrides the design camera (the tablet's calibration)
    from rock_msgs_py import rosenv

    rosenv.apply()
    from rock_geometry.camera import PinholeCamera

    PinholeCamera(800, 450, np.array([[640.0, 0, 399.5], [0, 640.0, 224.5], [0, 0, 1]]), np.zeros(5)).to_yaml(
        tmp_path / "tablet.yaml"
    )
    args.camera = str(tmp_path / "tablet.yaml")
    args.out = str(tmp_path / "out2")
    assert cli_template.run(args) == 0
    t2 = load_template(tmp_path / "out2")
    assert t2.camera["width"] == 800 and t2.camera["K"][0][0] == 640.0
    args.camera = None
    # a bad config: exit code 2 and a message (no traceback)
    args.kind = "pro_sp"
    args.config = str(tmp_path / "bad.yaml")
    (tmp_path / "bad.yaml").write_text("format_version: 1\nbogus: 3\n")
    assert cli_template.run(args) == 2


def test_config_errors(tmp_path):
    (tmp_path / "v2.yaml").write_text("format_version: 2\n")
    with pytest.raises(FormatVersionError, match="version"):
        load_config(tmp_path / "v2.yaml")
    with pytest.raises(ConfigError, match="unknown"):
        load_config({"vgsi_typo": {}})
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.yaml")
    cfg = load_config(cli_template.default_config_path())
    assert cfg["dominant"]["min_points"] == 1500 and cfg["vgsi"]["positions"] == 21


def test_joint_sets_version_error(tmp_path):
    (tmp_path / "js.json").write_text(json.dumps({"planes": []}))
    with pytest.raises(FormatVersionError, match="version"):
        load_planes(tmp_path / "js.json")


def test_read_init_pose_accepts_ground_truth_template_and_matrix(tmp_path) -> None:
    import json

    import numpy as np
    import pytest

    from rock_geometry.errors import ConfigError
    from rockar_tools.cli_template import read_init_pose

    T = np.eye(4)
    T[:3, 3] = [1.0, -6.0, 1.7]
    (tmp_path / "gt.json").write_text(json.dumps({"init_pose": {"T_slope_camera": T.tolist()}}))
    (tmp_path / "t.json").write_text(json.dumps({"T_slope_camera_init": T.tolist()}))
    np.savetxt(tmp_path / "m.txt", T)
    for name in ("gt.json", "t.json", "m.txt"):
        np.testing.assert_allclose(read_init_pose(tmp_path / name), T)
    (tmp_path / "bad.json").write_text(json.dumps({"other": 1}))
    with pytest.raises(ConfigError, match="init_pose"):
        read_init_pose(tmp_path / "bad.json")
    np.savetxt(tmp_path / "3x3.txt", np.eye(3))
    with pytest.raises(ConfigError, match="4x4"):
        read_init_pose(tmp_path / "3x3.txt")
