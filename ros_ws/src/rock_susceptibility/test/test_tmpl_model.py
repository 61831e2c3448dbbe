"""EdgeTemplate file format: round trip, NaN contour normals, version and shape errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rock_geometry.errors import FormatVersionError
from rock_geometry.template import (
    EdgeTemplate,
    TemplateError,
    camera_dict,
    edge_lengths,
    from_segments,
    load_template,
    save_template,
    template_line_list,
    visible_edges,
)


def _template(seed: int = 0, m: int = 7) -> EdgeTemplate:
    rng = np.random.default_rng(seed)
    seg = rng.normal(size=(m, 2, 3))
    nrm = rng.normal(size=(m, 2, 3))
    nrm /= np.linalg.norm(nrm, axis=2, keepdims=True)
    nrm[::2, 1] = np.nan  # contour edges: one side has no face
    T = np.eye(4)
    T[:3, 3] = [1.0, -2.0, 1.6]
    return EdgeTemplate(
        kind="PRO_SP",
        segments=seg,
        face_normals=nrm,
        plane_ids=np.arange(m) % 3,
        T_slope_camera_init=T,
        camera=camera_dict([[800, 0, 320], [0, 800, 240], [0, 0, 1]], 640, 480, [0.1, -0.01, 0, 0, 0]),
        origin=[500000.0, 4400000.0, 300.0],
        params={"kind": "pro_sp", "laplace_mm": 12.0, "nan_value": float("nan")},
        patches={"vertices": rng.normal(size=(4, 3)), "faces": [[0, 1, 2], [0, 2, 3]]},
    )


def test_round_trip_preserves_everything(tmp_path):
    t = _template()
    path = save_template(t, tmp_path / "template.json")
    doc = json.loads(path.read_text())  # strict JSON: NaN written as null
    assert doc["format_version"] == 1
    assert doc["face_normals"][0][1] == [None, None, None]
    u = load_template(tmp_path)  # a directory resolves to template.json
    assert u.kind == "PRO_SP"
    np.testing.assert_array_equal(u.segments, t.segments)
    np.testing.assert_array_equal(np.isnan(u.face_normals), np.isnan(t.face_normals))
    np.testing.assert_allclose(u.face_normals[~np.isnan(t.face_normals)], t.face_normals[~np.isnan(t.face_normals)])
    np.testing.assert_array_equal(u.plane_ids, t.plane_ids)
    np.testing.assert_array_equal(u.T_slope_camera_init, t.T_slope_camera_init)
    np.testing.assert_array_equal(u.origin, t.origin)
    assert u.camera == t.camera
    assert u.params["laplace_mm"] == 12.0 and u.params["nan_value"] is None
    np.testing.assert_array_equal(u.patches["faces"], t.patches["faces"])
    # determinism: the same template writes the same bytes
    p2 = save_template(u, tmp_path / "again.json")
    assert p2.read_text() == path.read_text()


def test_line_list_and_lengths():
    t = _template(m=3)
    ll = template_line_list(t)
    assert ll.shape == (6, 3)
    np.testing.assert_array_equal(ll[2], t.segments[1, 0])
    np.testing.assert_array_equal(ll[3], t.segments[1, 1])
    ref = [np.linalg.norm(s[1] - s[0]) for s in t.segments]
    np.testing.assert_allclose(edge_lengths(t), ref)


def test_visible_edges_back_face():
    seg = np.array([[[0, 0, 0], [1, 0, 0]], [[0, 1, 0], [1, 1, 0]], [[0, 2, 0], [1, 2, 0]]], float)
    nrm = np.full((3, 2, 3), np.nan)
    nrm[0, 0] = [0, 0, 1]  # faces +z
    nrm[1, 0] = [0, 0, -1]  # faces -z
    nrm[1, 1] = [0, 0, -1]
    t = from_segments(seg, nrm)  # segment 2: no normals -> always visible
    np.testing.assert_array_equal(visible_edges(t, [0.5, 1, 5]), [True, False, True])
    np.testing.assert_array_equal(visible_edges(t, [0.5, 1, -5]), [False, True, True])


def test_from_segments_defaults():
    t = from_segments(np.zeros((2, 2, 3)) + [[0, 0, 0], [1, 0, 0]], np.array([[0, 0, 1.0], [0, 1.0, 0]]))
    assert t.kind == "CAO" and t.plane_ids.tolist() == [-1, -1]
    assert np.isnan(t.face_normals[:, 1]).all() and not np.isnan(t.face_normals[:, 0]).any()
    empty = from_segments(np.zeros((0, 2, 3)))
    assert len(empty) == 0 and empty.total_length == 0.0


@pytest.mark.parametrize("version", [None, 2, "1"])
def test_bad_version_named(tmp_path, version):
    path = save_template(_template(), tmp_path / "t.json")
    doc = json.loads(path.read_text())
    if version is None:
        del doc["format_version"]
    else:
        doc["format_version"] = version
    path.write_text(json.dumps(doc))
    with pytest.raises(FormatVersionError, match="version") as info:
        load_template(path)
    assert "t.json" in str(info.value)


def test_bad_content(tmp_path):
    with pytest.raises(TemplateError, match="shape"):
        EdgeTemplate("ALL", np.zeros((3, 3)), np.zeros((1, 2, 3)), np.zeros(1))
    with pytest.raises(TemplateError, match="kind"):
        from_segments(np.zeros((1, 2, 3)), kind="BOGUS")
    bad_T = np.eye(4)
    bad_T[0, 0] = 2.0
    with pytest.raises(TemplateError, match="rigid"):
        from_segments(np.zeros((1, 2, 3)), T_slope_camera_init=bad_T)
    path = save_template(_template(), tmp_path / "t.json")
    doc = json.loads(path.read_text())
    del doc["segments"]
    path.write_text(json.dumps(doc))
    with pytest.raises(TemplateError, match="segments"):
        load_template(path)
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(TemplateError, match=r"junk.json"):
        load_template(tmp_path / "junk.json")
    with pytest.raises(TemplateError, match="not found"):
        load_template(tmp_path / "missing.json")
