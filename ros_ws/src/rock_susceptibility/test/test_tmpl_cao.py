"""ViSP .cao export / import: round trip, winding, V1 features (includes, faces from lines), poses, CLI."""

from __future__ import annotations

import argparse
import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rock_geometry.errors import FormatVersionError
from rock_geometry.template import TemplateError, from_segments, load_template, save_template
from rock_susceptibility.template.cao import (
    _newell,
    import_cao,
    load_pose_file,
    read_cao,
    thetau_to_matrix,
    write_cao,
)

CUBE = """V1
# a unit cube, faces counter-clockwise seen from outside
8
0 0 0
1 0 0
1 1 0
0 1 0
0 0 1
1 0 1
1 1 1
0 1 1
# 3D lines
0
# faces from lines
0
# faces from points
6
4 0 3 2 1 name=bottom
4 4 5 6 7
4 0 1 5 4
4 1 2 6 5
4 2 3 7 6
4 3 0 4 7
# cylinders
1
0 6 0.1
# circles
1
0.2 0 1 3
"""


def _seg_set(segs: np.ndarray) -> set:
    return {tuple(sorted((tuple(np.round(a, 6)), tuple(np.round(b, 6))))) for a, b in segs}


def _plane_template():
    """Two plane patches: a closed square contour (plane 3) and an open polyline (plane 5) plus a line."""
    sq = np.array([[0, 0, 0], [1, 0, 0], [1, 0, 1], [0, 0, 1]], float)
    segs = [[sq[i], sq[(i + 1) % 4]] for i in range(4)]
    normals = [[[0, -1, 0], [np.nan] * 3]] * 4
    pids = [3] * 4
    segs += [[[2, 0, 0], [3, 0.5, 0]], [[3, 0.5, 0], [3, 0.5, 1]]]
    normals += [[[0, -1, 0], [np.nan] * 3]] * 2
    pids += [5, 5]
    segs += [[[0, 0, 2], [3, 0, 2]]]
    normals += [[[np.nan] * 3, [np.nan] * 3]]
    pids += [-1]
    return from_segments(np.array(segs), np.array(normals), kind="PRO_SP", plane_ids=pids)


def test_cube_import_edges_normals_and_ignored_primitives(tmp_path):
    (tmp_path / "cube.cao").write_text(CUBE)
    with pytest.warns(UserWarning, match="cylinder"):
        t = import_cao(tmp_path / "cube.cao")
    assert t.kind == "CAO" and len(t) == 12
    # every cube edge is shared by two faces: both normals present, outward, perpendicular
    assert np.isfinite(t.face_normals).all()
    mid = t.segments.mean(axis=1) - 0.5
    for m in range(12):
        for s in range(2):
            n = t.face_normals[m, s]
            assert n @ mid[m] > 0  # outward
        assert abs(t.face_normals[m, 0] @ t.face_normals[m, 1]) < 1e-9
    assert len(t.patches["faces"]) == 12  # 6 quads as 12 triangles
    assert t.params["ignored"] == {"cylinders": 1, "circles": 1}


def test_round_trip_preserves_geometry_and_winding(tmp_path):
    t = _plane_template()
    path = write_cao(t, tmp_path / "m.cao")
    text = path.read_text().splitlines()
    assert text[0] == "V1"
    model = read_cao(path)
    assert len(model.faces) == 1 and len(model.lines) == 3  # the closed square is a face, the rest lines
    loop, name = model.faces[0]
    assert name == "plane_3"
    n = _newell(model.xyz[loop])
    np.testing.assert_allclose(n, [0, -1, 0], atol=1e-12)  # counter-clockwise seen from outside (-y)
    u = import_cao(path)
    assert _seg_set(u.segments) == _seg_set(t.segments)
    by_seg = dict(
        zip((tuple(sorted((tuple(np.round(s[0], 6)), tuple(np.round(s[1], 6))))) for s in u.segments), u.plane_ids)
    )
    for s, pid in zip(t.segments, t.plane_ids):
        assert by_seg[tuple(sorted((tuple(np.round(s[0], 6)), tuple(np.round(s[1], 6)))))] == pid
    # a second export of the import writes the same geometry
    again = import_cao(write_cao(u, tmp_path / "m2.cao"))
    assert _seg_set(again.segments) == _seg_set(t.segments)


def test_winding_follows_outward_normal(tmp_path):
    t = _plane_template()
    flipped = from_segments(t.segments, -t.face_normals, kind="PRO_SP", plane_ids=t.plane_ids)
    model = read_cao(write_cao(flipped, tmp_path / "f.cao"))
    loop, _ = model.faces[0]
    np.testing.assert_allclose(_newell(model.xyz[loop]), [0, 1, 0], atol=1e-12)


def test_include_with_placement_and_faces_from_lines(tmp_path):
    sub = tmp_path / "parts"
    sub.mkdir()
    (sub / "cube.cao").write_text(CUBE)
    (sub / "tri.cao").write_text(
        "V1\n3\n0 0 0\n1 0 0\n0 1 0\n3\n0 1\n2 1\n2 0 name=hyp\n# faces from lines\n1\n3 0 1 2\n0\n"
    )
    (tmp_path / "top.cao").write_text(
        "V1\n"
        'load("parts/cube.cao", t=[2; 0; 0], tu=[0; 0; 90deg])\n'
        'load("parts/tri.cao", t=[0; 0; 5], tu=[0; 0; 0])\n'
        "2\n0 0 0\n0 0 3\n1\n0 1 name=plane_7\n0\n0\n"
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t = import_cao(tmp_path / "top.cao")
    T = thetau_to_matrix([2, 0, 0], [0, 0, np.pi / 2])
    cube = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
    placed = cube @ T[:3, :3].T + T[:3, 3]
    pts = {tuple(np.round(p, 6)) for p in t.segments.reshape(-1, 3)}
    assert {tuple(np.round(p, 6)) for p in placed} <= pts
    assert (2.0, 0.0, 0.0) in pts and (1.0, 1.0, 1.0) in pts  # x' = 2 - y, y' = x
    assert len(t) == 12 + 3 + 1
    tri = [i for i, s in enumerate(t.segments) if np.allclose(s[:, 2], 5)]
    assert len(tri) == 3 and np.isfinite(t.face_normals[tri, 0]).all()  # face from lines gives normals
    assert 7 in t.plane_ids.tolist()


def test_cyclic_include_warns(tmp_path):
    (tmp_path / "a.cao").write_text('V1\nload("b.cao")\n2\n0 0 0\n1 0 0\n1\n0 1\n0\n0\n')
    (tmp_path / "b.cao").write_text('V1\nload("a.cao")\n2\n0 0 1\n1 0 1\n1\n0 1\n0\n0\n')
    with pytest.warns(UserWarning, match="cyclic"):
        t = import_cao(tmp_path / "a.cao")
    assert len(t) == 2


def test_bad_cao_files(tmp_path):
    (tmp_path / "v9.cao").write_text("V9\n0\n")
    with pytest.raises(FormatVersionError, match="version"):
        read_cao(tmp_path / "v9.cao")
    (tmp_path / "nov.cao").write_text("3\n0 0 0\n")
    with pytest.raises(TemplateError, match="V1"):
        read_cao(tmp_path / "nov.cao")
    (tmp_path / "idx.cao").write_text("V1\n2\n0 0 0\n1 0 0\n1\n0 5\n0\n0\n")
    with pytest.raises(TemplateError, match="point 5"):
        read_cao(tmp_path / "idx.cao")
    (tmp_path / "short.cao").write_text("V1\n3\n0 0 0\n")
    with pytest.raises(TemplateError, match="ends early"):
        read_cao(tmp_path / "short.cao")


def test_pose_files(tmp_path):
    tu = np.array([0.1, -0.2, 0.3])
    tt = np.array([0.5, -1.0, 6.0])
    (tmp_path / "c.pos").write_text(" ".join(map(str, np.concatenate([tt, tu]))) + "\n")
    T = load_pose_file(tmp_path / "c.pos")
    np.testing.assert_allclose(T[:3, :3], Rotation.from_rotvec(tu).as_matrix())
    np.testing.assert_allclose(T[:3, 3], tt)
    (tmp_path / "m34.txt").write_text("\n".join(" ".join(map(str, r)) for r in T[:3]))
    np.testing.assert_allclose(load_pose_file(tmp_path / "m34.txt"), T)
    (tmp_path / "m44.txt").write_text("\n".join(" ".join(map(str, r)) for r in T))
    np.testing.assert_allclose(load_pose_file(tmp_path / "m44.txt"), T)
    (tmp_path / "bad.txt").write_text("1 2 3 4 5")
    with pytest.raises(TemplateError, match="6"):
        load_pose_file(tmp_path / "bad.txt")
    S = T.copy()
    S[0, 0] = 3
    (tmp_path / "shear.txt").write_text("\n".join(" ".join(map(str, r)) for r in S))
    with pytest.raises(TemplateError, match="rigid"):
        load_pose_file(tmp_path / "shear.txt")


def test_cli_export_import(tmp_path):
    from rock_msgs_py import rosenv

    rosenv.apply()
    from rock_geometry.camera import PinholeCamera
    from rockar_tools import cli_cao, cli_cao_import

    T = np.eye(4)
    T[:3, 3] = [0.5, -6.0, 1.6]
    T[:3, :3] = Rotation.from_euler("x", -90, degrees=True).as_matrix()
    t = from_segments(
        _plane_template().segments,
        _plane_template().face_normals,
        kind="PRO_SP",
        plane_ids=_plane_template().plane_ids,
        T_slope_camera_init=T,
    )
    save_template(t, tmp_path / "template.json")
    p = argparse.ArgumentParser()
    cli_cao.add_arguments(p)
    assert (
        cli_cao.run(
            p.parse_args([str(tmp_path), "--out", str(tmp_path / "m.cao"), "--pose-out", str(tmp_path / "cMo.pos")])
        )
        == 0
    )
    cam = PinholeCamera(640, 480, np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]]), np.zeros(5))
    cam.to_yaml(tmp_path / "cam.yaml")
    p = argparse.ArgumentParser()
    cli_cao_import.add_arguments(p)
    args = p.parse_args(
        [
            str(tmp_path / "m.cao"),
            "--init-pose",
            str(tmp_path / "cMo.pos"),
            "--camera",
            str(tmp_path / "cam.yaml"),
            "--out",
            str(tmp_path / "imported"),
        ]
    )
    assert cli_cao_import.run(args) == 0
    u = load_template(tmp_path / "imported")
    assert u.kind == "CAO" and _seg_set(u.segments) == _seg_set(t.segments)
    np.testing.assert_allclose(u.T_slope_camera_init, T, atol=1e-8)  # inverse(cMo) recovers the pose
    assert u.camera["width"] == 640 and u.camera["K"][0][0] == 500.0
    args.init_pose = str(tmp_path / "missing.pos")
    assert cli_cao_import.run(args) == 1
