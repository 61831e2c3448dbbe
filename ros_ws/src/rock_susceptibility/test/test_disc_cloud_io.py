"""Tests of rock_susceptibility.cloud_io: readers, writer, origin handling, errors, subsampling."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rock_susceptibility.cloud_io import (
    CloudIOError,
    min_distance_subsample,
    read_cloud,
    read_mesh,
    voxel_subsample,
    write_ply,
)

UTM = np.array([244398.0, 6010935.0, 18.0])


def _cloud(n: int = 500, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    xyz = rng.uniform(0, 10, (n, 3))
    rgb = rng.integers(0, 256, (n, 3)).astype(np.uint8)
    nrm = rng.normal(size=(n, 3)).astype(np.float32)
    return xyz, rgb, nrm


def test_ply_binary_roundtrip_with_fields_and_origin(tmp_path: Path) -> None:
    xyz, rgb, nrm = _cloud()
    facet = np.arange(len(xyz)) % 7
    origin = UTM + [0.25, 0.5, 0.125]
    p = tmp_path / "c.ply"
    write_ply(p, xyz, rgb, nrm, fields={"facet_id": facet, "flag": facet > 3}, origin=origin, xyz_dtype="f8")
    c = read_cloud(p)
    np.testing.assert_array_equal(c.origin, origin)  # full float64 precision through the comment
    np.testing.assert_allclose(c.xyz, xyz, atol=0)
    np.testing.assert_array_equal(c.rgb, rgb)
    np.testing.assert_allclose(c.normals, nrm)
    np.testing.assert_array_equal(c.fields["facet_id"], facet)
    np.testing.assert_array_equal(c.fields["flag"], (facet > 3).astype(np.uint8))
    assert len(c.sha256) == 64 and c.path == str(p)


def test_ascii_ply_via_trimesh(tmp_path: Path) -> None:
    import trimesh

    xyz, rgb, _ = _cloud(50)
    pc = trimesh.PointCloud(xyz, colors=np.c_[rgb, np.full(50, 255, np.uint8)])
    p = tmp_path / "a.ply"
    p.write_bytes(pc.export(file_type="ply", encoding="ascii"))
    c = read_cloud(p)
    np.testing.assert_allclose(c.xyz, xyz, atol=1e-5)
    np.testing.assert_array_equal(c.rgb, rgb)
    assert "alpha" not in c.fields


def test_georeferenced_origin_keeps_millimetres(tmp_path: Path) -> None:
    # 1 mm steps at UTM magnitude: float32 would round them to 0.5 m.
    xyz = UTM + np.c_[np.arange(10) * 1e-3, np.zeros(10), np.zeros(10)]
    p = tmp_path / "g.xyz"
    np.savetxt(p, xyz, fmt="%.4f")
    c = read_cloud(p)
    np.testing.assert_array_equal(c.origin, np.floor(xyz.min(axis=0)))
    np.testing.assert_allclose(np.diff(c.xyz[:, 0].astype(np.float32)), 1e-3, atol=1e-6)
    assert read_cloud(p, origin="mean").origin[0] == pytest.approx(xyz[:, 0].mean())
    assert np.all(read_cloud(p, origin="none").origin == 0)


def test_local_cloud_keeps_zero_origin(tmp_path: Path) -> None:
    xyz, _, _ = _cloud(20)
    p = tmp_path / "l.txt"
    np.savetxt(p, xyz)
    c = read_cloud(p)
    assert np.all(c.origin == 0)
    np.testing.assert_allclose(c.xyz, xyz, atol=1e-12)


def test_text_columns_header_and_explicit(tmp_path: Path) -> None:
    xyz, rgb, nrm = _cloud(30)
    p = tmp_path / "h.csv"
    data = np.c_[xyz, rgb, nrm, np.arange(30)]
    np.savetxt(p, data, delimiter=",", header="x,y,z,red,green,blue,nx,ny,nz,facet_id", comments="")
    c = read_cloud(p)
    np.testing.assert_array_equal(c.rgb, rgb)
    np.testing.assert_allclose(c.normals, nrm, atol=1e-6)
    np.testing.assert_array_equal(c.fields["facet_id"], np.arange(30))
    q = tmp_path / "n.txt"
    np.savetxt(q, np.c_[np.arange(30), xyz])
    c2 = read_cloud(q, columns=["skip", "x", "y", "z"])
    np.testing.assert_allclose(c2.xyz, xyz, atol=1e-12)
    with pytest.raises(CloudIOError, match="columns"):
        read_cloud(q, columns=["x", "y", "z"])


def test_las_roundtrip_16bit_colour(tmp_path: Path) -> None:
    import laspy

    xyz, rgb, _ = _cloud(100)
    hdr = laspy.LasHeader(point_format=3, version="1.2")
    hdr.offsets = UTM
    hdr.scales = [0.001, 0.001, 0.001]
    las = laspy.LasData(hdr)
    las.x, las.y, las.z = (xyz + UTM).T
    las.red, las.green, las.blue = (rgb.astype(np.uint16) * 257).T
    for suffix in (".las", ".laz"):
        p = tmp_path / f"c{suffix}"
        las.write(p)
        c = read_cloud(p)
        np.testing.assert_allclose(c.xyz + c.origin, xyz + UTM, atol=6e-4)
        np.testing.assert_array_equal(c.rgb, rgb)


@pytest.mark.parametrize(
    "content, match",
    [
        (b"", "empty"),
        (b"1 2 3\n4 5 nan\n", "NaN"),
        (b"1 2 3\n4 5\n", "parse"),
        (b"1 2 3 4 5\n", "columns"),
        (b"# x y z\n", "empty"),
    ],
)
def test_text_errors_name_file(tmp_path: Path, content: bytes, match: str) -> None:
    p = tmp_path / "bad.xyz"
    p.write_bytes(content)
    with pytest.raises(CloudIOError, match=match) as exc:
        read_cloud(p)
    assert "bad.xyz" in str(exc.value)


def test_truncated_ply_and_las(tmp_path: Path) -> None:
    import laspy

    xyz, rgb, _ = _cloud(200)
    p = tmp_path / "t.ply"
    write_ply(p, xyz, rgb)
    p.write_bytes(p.read_bytes()[:-100])
    with pytest.raises(CloudIOError, match=r"t.ply"):
        read_cloud(p)
    hdr = laspy.LasHeader(point_format=3, version="1.2")
    las = laspy.LasData(hdr)
    las.x, las.y, las.z = xyz.T
    q = tmp_path / "t.las"
    las.write(q)
    q.write_bytes(q.read_bytes()[:-500])
    with pytest.raises(CloudIOError, match=r"t.las"):
        read_cloud(q)
    with pytest.raises(CloudIOError, match="no such file"):
        read_cloud(tmp_path / "missing.ply")
    with pytest.raises(CloudIOError, match="unknown cloud format"):
        (tmp_path / "x.foo").write_text("1 2 3")
        read_cloud(tmp_path / "x.foo")


def test_nan_in_ply(tmp_path: Path) -> None:
    xyz, _, _ = _cloud(10)
    xyz[3, 1] = np.inf
    p = tmp_path / "n.ply"
    write_ply(p, xyz)
    with pytest.raises(CloudIOError, match="NaN/inf"):
        read_cloud(p)


def _min_pair_distance(xyz: np.ndarray) -> float:
    from scipy.spatial import cKDTree

    d, _ = cKDTree(xyz).query(xyz, k=2)
    return float(d[:, 1].min())


def test_min_distance_subsample_against_bruteforce() -> None:
    rng = np.random.default_rng(3)
    xyz = rng.uniform(0, 1, (3000, 3))
    idx = min_distance_subsample(xyz, 0.08)
    kept = xyz[idx]
    assert _min_pair_distance(kept) >= 0.08
    # maximality: every dropped point has a kept point within the distance (greedy rule)
    from scipy.spatial import cKDTree

    d, _ = cKDTree(kept).query(xyz, k=1)
    assert np.all(d < 0.08 + 1e-12)
    np.testing.assert_array_equal(idx, min_distance_subsample(xyz, 0.08))  # deterministic


def test_voxel_subsample_one_per_voxel() -> None:
    rng = np.random.default_rng(4)
    xyz = rng.uniform(0, 1, (5000, 3))
    idx = voxel_subsample(xyz, 0.25)
    ijk = np.floor((xyz[idx] - xyz.min(0)) / 0.25).astype(int)
    assert len(np.unique(ijk, axis=0)) == len(idx) == 64


def test_read_cloud_subsample_option(tmp_path: Path) -> None:
    xyz, rgb, _ = _cloud(2000)
    p = tmp_path / "s.ply"
    write_ply(p, xyz, rgb, fields={"facet_id": np.arange(2000)})
    c = read_cloud(p, subsample=1.0)
    assert 0 < len(c) < 2000
    np.testing.assert_array_equal(c.rgb, rgb[c.fields["facet_id"]])
    v = read_cloud(p, subsample=("voxel", 2.0))
    assert len(v) <= 125


def test_read_mesh_obj_with_texture_and_ply(tmp_path: Path) -> None:
    import trimesh
    from PIL import Image

    verts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    img = Image.fromarray(np.full((8, 8, 3), (200, 10, 30), np.uint8))
    mesh = trimesh.Trimesh(verts, faces, visual=trimesh.visual.TextureVisuals(uv=uv, image=img), process=False)
    mesh.export(tmp_path / "m.obj")
    m = read_mesh(tmp_path / "m.obj")
    assert m.faces.shape == (2, 3) and m.texture is not None and m.texture[0, 0].tolist() == [200, 10, 30]
    assert m.uv is not None and m.uv.shape == (len(m.vertices), 2)
    mesh2 = trimesh.Trimesh(verts + UTM, faces, vertex_colors=np.tile([1, 2, 3, 255], (4, 1)), process=False)
    mesh2.export(tmp_path / "m.ply")
    m2 = read_mesh(tmp_path / "m.ply")
    np.testing.assert_array_equal(m2.origin, UTM)
    np.testing.assert_allclose(m2.vertices, verts, atol=0.02)  # trimesh writes float32 PLY vertices
    assert m2.vertex_colors is not None and m2.vertex_colors[0].tolist() == [1, 2, 3]
    with pytest.raises(CloudIOError, match="no triangle faces"):
        write_ply(tmp_path / "p.ply", verts)
        read_mesh(tmp_path / "p.ply")


def _trimesh_vertex_props(path: Path) -> dict[str, np.ndarray]:
    from trimesh.exchange import ply as tply

    with open(path, "rb") as f:
        data = tply.load_ply(f, skip_materials=True, fix_texture=False)["metadata"]["_ply_raw"]["vertex"]["data"]
    return {name: np.asarray(data[name]).reshape(-1) for name in data.dtype.names}


def test_binary_vertex_ply_read_with_numpy_as_trimesh_reads_it(tmp_path: Path) -> None:
    """write_ply's binary clouds are read without trimesh (the field view's layers and segmented cloud): the
    same properties, types and values as trimesh's parser gives, in the file's order, little- or big-endian;
    other layouts (ASCII, a face element with a list property before the vertices) are left to trimesh."""
    from rock_susceptibility.cloud_io import _binary_ply_vertices, _read_ply_vertex_props

    xyz, rgb, nrm = _cloud(300, seed=3)
    rng = np.random.default_rng(4)
    fields = {
        "set_id": rng.integers(-1, 5, 300).astype(np.int32),
        "dip": rng.uniform(0, 90, 300).astype(np.float32),
        "face": rng.integers(0, 2, 300).astype(np.uint8),
        "big": rng.normal(size=300),
    }
    p = tmp_path / "c.ply"
    write_ply(p, xyz, rgb, nrm, fields=fields, origin=UTM)
    fast = _binary_ply_vertices(str(p))
    ref = _trimesh_vertex_props(p)
    assert fast is not None and list(fast) == list(ref)
    for name, values in ref.items():
        assert fast[name].dtype == values.dtype, name
        np.testing.assert_array_equal(fast[name], values)
    cloud = read_cloud(p)
    np.testing.assert_allclose(cloud.xyz, xyz, atol=1e-5)
    np.testing.assert_array_equal(cloud.origin, UTM)
    np.testing.assert_array_equal(cloud.fields["set_id"], fields["set_id"])
    # big-endian (hand-written): native-order arrays as trimesh's; a face element before the vertices: trimesh
    big = tmp_path / "be.ply"
    rows = np.array([(1.0, 2.0, 3.0), (4.0, 5.0, 6.0)], dtype=[("x", ">f4"), ("y", ">f4"), ("z", ">f4")])
    head = "ply\nformat binary_big_endian 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n"
    big.write_bytes((head + "end_header\n").encode() + rows.tobytes())
    fast_big = _binary_ply_vertices(str(big))
    assert fast_big is not None and fast_big["z"].dtype == np.dtype("=f4")
    for name, values in _trimesh_vertex_props(big).items():
        np.testing.assert_array_equal(fast_big[name], values)
    np.testing.assert_array_equal(_read_ply_vertex_props(str(big))["z"], [3.0, 6.0])
    faces_first = tmp_path / "ff.ply"
    faces_first.write_text(
        "ply\nformat ascii 1.0\nelement face 0\nproperty list uchar int vertex_indices\nelement vertex 1\n"
        "property float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n"
    )
    assert _binary_ply_vertices(str(faces_first)) is None
    np.testing.assert_array_equal(_read_ply_vertex_props(str(faces_first))["y"], [2.0])
