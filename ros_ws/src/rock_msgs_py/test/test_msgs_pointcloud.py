"""Tests of rock_msgs_py.pointcloud against a slow struct-based reference unpacker."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import PointCloud2, PointField

from rock_geometry.errors import ConversionError
from rock_msgs_py.pointcloud import (
    map_cloud_to_msg,
    msg_to_map_cloud,
    pack_rgb,
    pointcloud2_to_structured,
    structured_to_pointcloud2,
    unpack_rgb,
)

_STRUCT = {1: "b", 2: "B", 3: "h", 4: "H", 5: "i", 6: "I", 7: "f", 8: "d"}

try:  # the reference implementation, if a ROS install provides it
    from sensor_msgs_py import point_cloud2 as _smpy  # type: ignore[import-not-found]
except ImportError:
    _smpy = None


def slow_unpack(msg: PointCloud2) -> list[dict[str, tuple]]:
    """Reference: every point, every field, with struct (obviously correct, slow). Row-major order."""
    raw = bytes(msg.data)
    order = ">" if msg.is_bigendian else "<"
    pts = []
    for r in range(msg.height):
        for c in range(msg.width):
            base = r * msg.row_step + c * msg.point_step
            p = {}
            for f in msg.fields:
                fmt = order + _STRUCT[f.datatype] * f.count
                p[f.name] = struct.unpack_from(fmt, raw, base + f.offset)
            pts.append(p)
    return pts


def slow_pack(
    points: list[dict[str, tuple]],
    fields: list[PointField],
    point_step: int,
    width: int,
    height: int,
    big: bool,
    pad: int,
) -> PointCloud2:
    """Reference packer: writes each field with struct; `pad` extra bytes per row; padding bytes 0xEE."""
    order = ">" if big else "<"
    row_step = width * point_step + pad
    buf = bytearray(b"\xee" * (row_step * height))
    for i, p in enumerate(points):
        r, c = divmod(i, width)
        base = r * row_step + c * point_step
        for f in fields:
            struct.pack_into(order + _STRUCT[f.datatype] * f.count, buf, base + f.offset, *p[f.name])
    msg = PointCloud2()
    msg.height, msg.width = height, width
    msg.fields = fields
    msg.is_bigendian = big
    msg.point_step, msg.row_step = point_step, row_step
    msg.data = bytes(buf)
    return msg


ALL_FIELDS = [
    PointField(name="x", offset=0, datatype=PointField.FLOAT32, count=1),
    PointField(name="y", offset=4, datatype=PointField.FLOAT32, count=1),
    PointField(name="z", offset=8, datatype=PointField.FLOAT32, count=1),
    # 4 bytes of padding at 12 (PCL style)
    PointField(name="intensity", offset=16, datatype=PointField.FLOAT64, count=1),
    PointField(name="ring", offset=24, datatype=PointField.UINT16, count=1),
    PointField(name="i16", offset=26, datatype=PointField.INT16, count=1),
    PointField(name="u8", offset=28, datatype=PointField.UINT8, count=1),
    PointField(name="i8", offset=29, datatype=PointField.INT8, count=1),
    PointField(name="normal", offset=30, datatype=PointField.FLOAT32, count=3),  # unaligned, count 3
    PointField(name="label", offset=42, datatype=PointField.UINT32, count=1),
    PointField(name="id", offset=46, datatype=PointField.INT32, count=2),
]
POINT_STEP = 60  # 6 trailing padding bytes


def _random_points(rng: np.random.Generator, n: int) -> list[dict[str, tuple]]:
    pts = []
    for i in range(n):
        xyz = tuple(float(np.float32(v)) for v in rng.normal(size=3))
        if i % 7 == 3:
            xyz = (float("nan"),) * 3  # invalid points survive
        pts.append(
            {
                "x": (xyz[0],),
                "y": (xyz[1],),
                "z": (xyz[2],),
                "intensity": (float(rng.normal()),),
                "ring": (int(rng.integers(0, 65536)),),
                "i16": (int(rng.integers(-32768, 32768)),),
                "u8": (int(rng.integers(0, 256)),),
                "i8": (int(rng.integers(-128, 128)),),
                "normal": tuple(float(np.float32(v)) for v in rng.normal(size=3)),
                "label": (int(rng.integers(0, 2**32)),),
                "id": tuple(int(v) for v in rng.integers(-(2**31), 2**31, size=2)),
            }
        )
    return pts


def _assert_matches(arr: np.ndarray, ref: list[dict[str, tuple]]) -> None:
    flat = arr.reshape(-1)
    assert flat.shape[0] == len(ref)
    for name in arr.dtype.names:
        got = flat[name].reshape(len(ref), -1).astype(np.float64)
        want = np.array([p[name] for p in ref], dtype=np.float64)
        np.testing.assert_array_equal(got, want, err_msg=name)


@pytest.mark.parametrize("big", [False, True])
@pytest.mark.parametrize("height,width,pad", [(1, 23, 0), (3, 5, 0), (4, 6, 7)])
def test_parse_against_reference(big: bool, height: int, width: int, pad: int) -> None:
    rng = np.random.default_rng(30 + height + pad)
    pts = _random_points(rng, height * width)
    msg = slow_pack(pts, ALL_FIELDS, POINT_STEP, width, height, big, pad)
    arr = pointcloud2_to_structured(msg)
    assert arr.shape == ((height, width) if height > 1 else (width,))
    assert arr.dtype.itemsize == POINT_STEP
    assert arr["normal"].shape == arr.shape + (3,)
    assert arr["id"].shape == arr.shape + (2,)
    assert all(arr.dtype.fields[n][0].base.isnative for n in arr.dtype.names)
    _assert_matches(arr, pts)
    # and back: structured -> message -> reference unpacker
    back = structured_to_pointcloud2(arr, frame_id="slope", stamp=5)
    assert back.point_step == POINT_STEP and back.row_step == POINT_STEP * width
    assert (back.height, back.width) == (height, width)
    assert [(f.name, f.offset, f.datatype, f.count) for f in back.fields] == [
        (f.name, f.offset, f.datatype, f.count) for f in ALL_FIELDS
    ]
    ref_back = slow_unpack(back)
    np.testing.assert_array_equal(np.array([p["label"] for p in ref_back]), np.array([p["label"] for p in pts]))
    _assert_matches(pointcloud2_to_structured(back), pts)


def test_round_trip_from_numpy_dtype_with_padding() -> None:
    rng = np.random.default_rng(31)
    dt = np.dtype(
        {
            "names": ["x", "y", "z", "rgb", "normal", "flag"],
            "formats": [np.float32, np.float32, np.float32, np.float32, (np.float64, (3,)), np.uint8],
            "offsets": [0, 4, 8, 16, 24, 48],
            "itemsize": 64,
        }
    )
    a = np.zeros((3, 4), dtype=dt)
    for n in dt.names:
        a[n] = rng.normal(size=a[n].shape).astype(a[n].dtype) if n != "flag" else rng.integers(0, 255, a.shape)
    a["x"][0, 0] = np.nan
    msg = structured_to_pointcloud2(a, "slope")
    b = pointcloud2_to_structured(msg)
    assert b.dtype == dt and b.shape == (3, 4)
    for n in dt.names:
        np.testing.assert_array_equal(b[n], a[n])
    # zero copy with native order and no row padding
    assert np.shares_memory(b, np.frombuffer(msg.data, np.uint8))
    assert not np.shares_memory(pointcloud2_to_structured(msg, copy=True), np.frombuffer(msg.data, np.uint8))


def test_big_endian_numpy_input_is_written_native() -> None:
    dt = np.dtype([("x", ">f4"), ("y", ">f4"), ("z", ">f4"), ("i", ">u2")])
    a = np.array([(1.5, -2.0, 3.25, 513), (np.nan, 0.0, 1.0, 7)], dtype=dt)
    msg = structured_to_pointcloud2(a)
    assert not msg.is_bigendian
    ref = slow_unpack(msg)
    assert ref[0]["i"] == (513,) and ref[0]["x"] == (1.5,)
    np.testing.assert_array_equal(pointcloud2_to_structured(msg)["i"], [513, 7])


@pytest.mark.skipif(_smpy is None, reason="sensor_msgs_py is not installed")
def test_against_sensor_msgs_py() -> None:  # pragma: no cover - only with a ROS install
    rng = np.random.default_rng(32)
    pts = _random_points(rng, 12)
    msg = slow_pack(pts, ALL_FIELDS[:3], 16, 12, 1, False, 0)
    ref = _smpy.read_points_numpy(msg, field_names=["x", "y", "z"])
    np.testing.assert_array_equal(msg_to_map_cloud(msg)["xyz"], ref)


def test_map_cloud_round_trip_and_rgb_packing() -> None:
    rng = np.random.default_rng(33)
    n = 1000
    xyz = rng.normal(size=(n, 3)) * 50
    xyz[5] = np.nan
    rgb = rng.integers(0, 256, size=(n, 3), dtype=np.uint8)
    sus = rng.uniform(0, 1, n)
    set_id = rng.integers(-1, 5, n).astype(np.float32)
    msg = map_cloud_to_msg(xyz, rgb, frame_id="slope", stamp=3, susceptibility=sus, set_id=set_id)
    assert [f.name for f in msg.fields] == ["x", "y", "z", "rgb", "susceptibility", "set_id"]
    assert all(f.datatype == PointField.FLOAT32 for f in msg.fields)
    assert msg.point_step == 24 and msg.header.frame_id == "slope" and msg.height == 1
    # PCL packing: the rgb float's bits are 0x00RRGGBB
    ref = slow_unpack(msg)
    for i in (0, 1, 999):
        bits = struct.unpack("<I", struct.pack("<f", ref[i]["rgb"][0]))[0]
        r, g, b = (int(v) for v in rgb[i])
        assert bits == (r << 16) | (g << 8) | b
    out = msg_to_map_cloud(msg)
    assert set(out) == {"xyz", "rgb", "susceptibility", "set_id"}
    assert out["xyz"].dtype == np.float32 and out["xyz"].shape == (n, 3)
    np.testing.assert_array_equal(out["xyz"], xyz.astype(np.float32))
    assert np.all(np.isnan(out["xyz"][5]))
    np.testing.assert_array_equal(out["rgb"], rgb)
    np.testing.assert_array_equal(out["susceptibility"], sus.astype(np.float32))
    np.testing.assert_array_equal(out["set_id"], set_id)
    no_rgb = msg_to_map_cloud(map_cloud_to_msg(xyz, susceptibility=sus))
    assert set(no_rgb) == {"xyz", "susceptibility"}


def test_msg_to_map_cloud_general_layouts() -> None:
    # float64 xyz, organised, rgb as uint32 'rgba' field, padding
    rng = np.random.default_rng(34)
    dt = np.dtype({"names": ["z", "y", "x", "rgba"], "formats": ["<f8", "<f8", "<f8", "<u4"], "itemsize": 40})
    a = np.zeros((2, 3), dt)
    for k in "xyz":
        a[k] = rng.normal(size=(2, 3))
    cols = rng.integers(0, 256, (6, 3), dtype=np.uint8)
    a["rgba"] = pack_rgb(cols).view(np.uint32).reshape(2, 3) | np.uint32(0xFF000000)
    out = msg_to_map_cloud(structured_to_pointcloud2(a))
    np.testing.assert_allclose(out["xyz"], np.stack([a["x"], a["y"], a["z"]], -1).reshape(-1, 3).astype(np.float32))
    np.testing.assert_array_equal(out["rgb"], cols)


def test_pack_unpack_rgb() -> None:
    c = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [1, 2, 3]], np.uint8)
    np.testing.assert_array_equal(pack_rgb(c).view(np.uint32), [0xFF0000, 0x00FF00, 0x0000FF, 0x010203])
    np.testing.assert_array_equal(unpack_rgb(pack_rgb(c)), c)
    with pytest.raises(ConversionError, match="uint8"):
        pack_rgb(np.full((2, 3), 0.5))


def test_errors() -> None:
    a = np.zeros(4, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    msg = structured_to_pointcloud2(a)
    msg.row_step = 40
    with pytest.raises(ConversionError, match=r"row_step 40 B < width \* point_step = 4 \* 12 = 48"):
        pointcloud2_to_structured(msg, topic="rock/map/planar")
    msg = structured_to_pointcloud2(a)
    msg.width = 5
    msg.row_step = 60
    with pytest.raises(ConversionError, match=r"48 B but row_step \* height = 60 \* 1 = 60"):
        pointcloud2_to_structured(msg)
    msg = structured_to_pointcloud2(a)
    msg.fields = [PointField(name="x", offset=10, datatype=PointField.FLOAT32, count=1)]
    with pytest.raises(ConversionError, match="beyond point_step 12"):
        pointcloud2_to_structured(msg)
    msg.fields = [PointField(name="x", offset=0, datatype=9, count=1)]
    with pytest.raises(ConversionError, match="unknown datatype 9"):
        pointcloud2_to_structured(msg)
    msg.fields = [PointField(name="x", offset=0, datatype=7, count=1), PointField(name="x", offset=4, datatype=7)]
    with pytest.raises(ConversionError, match="twice"):
        pointcloud2_to_structured(msg)
    with pytest.raises(ConversionError, match="structured dtype"):
        structured_to_pointcloud2(np.zeros(3))
    with pytest.raises(ConversionError, match="cannot hold"):
        structured_to_pointcloud2(np.zeros(3, dtype=[("x", "<f4"), ("b", "?")]))
    with pytest.raises(ConversionError, match=r"\(N, 3\)"):
        map_cloud_to_msg(np.zeros((3, 2)))
    with pytest.raises(ConversionError, match="susceptibility"):
        map_cloud_to_msg(np.zeros((3, 3)), susceptibility=np.zeros(4))
    empty = map_cloud_to_msg(np.zeros((0, 3)), susceptibility=np.zeros(0))
    assert msg_to_map_cloud(empty)["xyz"].shape == (0, 3)


def test_cdr_serialisation_round_trip() -> None:
    from rclpy.serialization import deserialize_message, serialize_message

    rng = np.random.default_rng(35)
    xyz = rng.normal(size=(50, 3))
    rgb = rng.integers(0, 256, (50, 3), dtype=np.uint8)
    msg = map_cloud_to_msg(xyz, rgb, stamp=9, susceptibility=rng.random(50))
    back = deserialize_message(serialize_message(msg), PointCloud2)
    a, b = msg_to_map_cloud(msg), msg_to_map_cloud(back)
    assert set(a) == set(b)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])


_SIZES = {1: 1, 2: 1, 3: 2, 4: 2, 5: 4, 6: 4, 7: 4, 8: 8}


@st.composite
def _layouts(draw: st.DrawFn) -> tuple[list[PointField], int, int, int, bool, int]:
    """Random field sets: any datatype, count 1..3, gaps of padding, organised or not, either byte order."""
    nfields = draw(st.integers(1, 5))
    fields, off = [], 0
    for i in range(nfields):
        dt = draw(st.integers(1, 8))
        count = draw(st.integers(1, 3))
        off += draw(st.integers(0, 3))  # padding before the field (unaligned offsets allowed)
        fields.append(PointField(name=f"f{i}", offset=off, datatype=dt, count=count))
        off += _SIZES[dt] * count
    point_step = off + draw(st.integers(0, 5))
    height = draw(st.integers(1, 3))
    width = draw(st.integers(0, 4))
    return fields, point_step, height, width, draw(st.booleans()), draw(st.integers(0, 3))


@settings(max_examples=60, deadline=None, derandomize=True)
@given(_layouts(), st.integers(0, 2**32 - 1))
def test_random_layouts_against_reference(layout: tuple, seed: int) -> None:
    fields, point_step, height, width, big, pad = layout
    rng = np.random.default_rng(seed)
    pts = []
    for _ in range(height * width):
        p = {}
        for f in fields:
            if f.datatype in (7, 8):
                vals = rng.normal(size=f.count).astype(np.float32 if f.datatype == 7 else np.float64)
                p[f.name] = tuple(float(v) for v in vals)
            else:
                lo, hi = {
                    1: (-128, 127),
                    2: (0, 255),
                    3: (-(2**15), 2**15 - 1),
                    4: (0, 2**16 - 1),
                    5: (-(2**31), 2**31 - 1),
                    6: (0, 2**32 - 1),
                }[f.datatype]
                p[f.name] = tuple(int(v) for v in rng.integers(lo, hi, size=f.count, endpoint=True))
        pts.append(p)
    msg = slow_pack(pts, fields, point_step, width, height, big, pad)
    arr = pointcloud2_to_structured(msg)
    assert arr.shape == ((height, width) if height > 1 else (width,))
    if pts:
        _assert_matches(arr, pts)
        again = pointcloud2_to_structured(structured_to_pointcloud2(arr))
        _assert_matches(again, pts)
