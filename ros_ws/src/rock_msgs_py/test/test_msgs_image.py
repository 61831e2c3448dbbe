"""Tests of rock_msgs_py.image: round trips for every encoding, step padding, big-endian, errors, compressed."""

from __future__ import annotations

import array
import struct

import cv2
import numpy as np
import pytest
from sensor_msgs.msg import Image

from rock_geometry.errors import ConversionError
from rock_msgs_py.image import (
    array_to_compressed,
    array_to_image,
    compressed_encoding,
    compressed_to_array,
    encoding_info,
    image_to_array,
)

ENC = [
    ("mono8", np.uint8, 1),
    ("rgb8", np.uint8, 3),
    ("bgr8", np.uint8, 3),
    ("rgba8", np.uint8, 4),
    ("bgra8", np.uint8, 4),
    ("mono16", np.uint16, 1),
    ("16UC1", np.uint16, 1),
    ("32FC1", np.float32, 1),
    ("8UC3", np.uint8, 3),
    ("64FC1", np.float64, 1),
    ("16SC1", np.int16, 1),
]


def _img(rng: np.random.Generator, h: int, w: int, dtype: type, ch: int) -> np.ndarray:
    shape = (h, w) if ch == 1 else (h, w, ch)
    if np.issubdtype(dtype, np.floating):
        a = rng.normal(size=shape).astype(dtype)
        a.flat[0] = np.nan  # NaN depth pixels survive
        return a
    info = np.iinfo(dtype)
    return rng.integers(info.min, info.max, size=shape, endpoint=True, dtype=dtype)


def _slow_decode(msg: Image) -> np.ndarray:
    """Reference: pixel by pixel with struct (obviously correct, slow)."""
    dtype, ch = encoding_info(msg.encoding)
    code = {"u1": "B", "i1": "b", "u2": "H", "i2": "h", "i4": "i", "f4": "f", "f8": "d"}[dtype.str[1:]]
    fmt = (">" if msg.is_bigendian else "<") + code
    size = dtype.itemsize
    raw = bytes(msg.data)
    out = np.zeros((msg.height, msg.width, ch), dtype=dtype)
    for r in range(msg.height):
        for c in range(msg.width):
            for k in range(ch):
                off = r * msg.step + (c * ch + k) * size
                out[r, c, k] = struct.unpack_from(fmt, raw, off)[0]
    return out if ch > 1 else out[:, :, 0]


@pytest.mark.parametrize("encoding,dtype,ch", ENC)
def test_round_trip_every_encoding(encoding: str, dtype: type, ch: int) -> None:
    rng = np.random.default_rng(20)
    a = _img(rng, 7, 11, dtype, ch)  # height != width
    msg = array_to_image(a, encoding, stamp=42, frame_id="camera_optical")
    assert (msg.height, msg.width, msg.encoding) == (7, 11, encoding)
    assert msg.step == 11 * ch * np.dtype(dtype).itemsize
    assert isinstance(msg.data, array.array) and msg.data.typecode == "B"
    assert msg.header.frame_id == "camera_optical" and msg.header.stamp.nanosec == 42
    back = image_to_array(msg)
    assert back.dtype == np.dtype(dtype) and back.shape == a.shape
    np.testing.assert_array_equal(back, a)
    np.testing.assert_array_equal(_slow_decode(msg), a)


def _padded_msg(a: np.ndarray, encoding: str, pad: int, big: bool) -> Image:
    """Build a message by hand with `pad` bytes after every row and the given byte order."""
    h, w = a.shape[:2]
    order = ">" if big else "<"
    rows = [a[r].astype(a.dtype.newbyteorder(order)).tobytes() + b"\xab" * pad for r in range(h)]
    msg = Image()
    msg.height, msg.width, msg.encoding = h, w, encoding
    msg.is_bigendian = int(big)
    msg.step = len(rows[0])
    msg.data = b"".join(rows)
    return msg


@pytest.mark.parametrize("encoding,dtype,ch", ENC)
@pytest.mark.parametrize("big", [False, True])
def test_padded_step_and_byte_order(encoding: str, dtype: type, ch: int, big: bool) -> None:
    rng = np.random.default_rng(21)
    a = _img(rng, 5, 9, dtype, ch)
    msg = _padded_msg(a, encoding, pad=3, big=big)  # odd padding: rows are unaligned for 16/32-bit
    out = image_to_array(msg)
    assert out.dtype.isnative
    np.testing.assert_array_equal(out, a)
    np.testing.assert_array_equal(_slow_decode(msg), a)
    np.testing.assert_array_equal(image_to_array(msg, copy=True), a)


def test_view_and_copy_semantics() -> None:
    a = np.arange(12, dtype=np.uint8).reshape(3, 4)
    msg = array_to_image(a, "mono8")
    a[0, 0] = 99  # the message owns its own copy
    assert msg.data[0] == 0
    view = image_to_array(msg)
    assert np.shares_memory(view, np.frombuffer(msg.data, np.uint8))
    assert not np.shares_memory(image_to_array(msg, copy=True), np.frombuffer(msg.data, np.uint8))


def test_data_types_accepted() -> None:
    a = np.arange(6, dtype=np.uint8).reshape(2, 3)
    for data in (bytes(a.tobytes()), bytearray(a.tobytes()), list(a.tobytes()), a.reshape(-1)):
        msg = Image(height=2, width=3, step=3, encoding="mono8")
        msg._data = data  # what other deserialisers (mcap, rosbags) hand over
        np.testing.assert_array_equal(image_to_array(msg), a)


def test_non_contiguous_and_non_native_input() -> None:
    rng = np.random.default_rng(22)
    a = _img(rng, 6, 8, np.uint16, 1)
    np.testing.assert_array_equal(image_to_array(array_to_image(a[:, ::2], "mono16")), a[:, ::2])
    big = a.astype(">u2")
    np.testing.assert_array_equal(image_to_array(array_to_image(big, "mono16")), a)
    rgb = _img(rng, 4, 5, np.uint8, 3)
    bgr_view = rgb[:, :, ::-1]
    np.testing.assert_array_equal(image_to_array(array_to_image(bgr_view, "bgr8")), bgr_view)


def test_errors() -> None:
    a = np.zeros((4, 5, 3), np.uint8)
    msg = array_to_image(a, "rgb8")
    msg.encoding = "yuv422_yuy2"
    with pytest.raises(ConversionError, match="unsupported image encoding 'yuv422_yuy2'"):
        image_to_array(msg)
    msg = array_to_image(a, "rgb8")
    msg.step = 14
    with pytest.raises(ConversionError, match=r"step 14 B < .* 15 B"):
        image_to_array(msg, topic="camera/image_raw")
    msg = array_to_image(a, "rgb8")
    msg.height = 5
    with pytest.raises(ConversionError, match=r"60 B but step \* height = 15 \* 5 = 75"):
        image_to_array(msg)
    with pytest.raises(ConversionError, match="does not fit encoding 'rgb8'"):
        array_to_image(np.zeros((4, 5), np.uint8), "rgb8")
    with pytest.raises(ConversionError, match="dtype float32"):
        array_to_image(np.zeros((4, 5), np.float32), "mono16")


def test_empty_image() -> None:
    msg = array_to_image(np.zeros((0, 0, 3), np.uint8), "rgb8")
    assert image_to_array(msg).shape == (0, 0, 3)


def test_compressed_png_lossless_round_trips() -> None:
    rng = np.random.default_rng(23)
    for enc, dtype, ch in [
        ("rgb8", np.uint8, 3),
        ("bgr8", np.uint8, 3),
        ("mono8", np.uint8, 1),
        ("mono16", np.uint16, 1),
        ("rgba8", np.uint8, 4),
        ("bgra8", np.uint8, 4),
    ]:
        a = _img(rng, 12, 17, dtype, ch)
        msg = array_to_compressed(a, fmt="png", encoding=enc, stamp=7, frame_id="cam")
        assert msg.format.startswith(f"{enc}; png compressed")
        assert compressed_encoding(msg) == enc
        np.testing.assert_array_equal(compressed_to_array(msg), a)
    # explicit target encoding: rgb source decoded as bgr
    a = _img(rng, 12, 17, np.uint8, 3)
    msg = array_to_compressed(a, fmt="png", encoding="rgb8")
    np.testing.assert_array_equal(compressed_to_array(msg, "bgr8"), a[:, :, ::-1])


def test_compressed_jpeg_is_close_and_keeps_channel_order() -> None:
    # smooth image: JPEG error small; red square must stay red
    yy, xx = np.mgrid[0:64, 0:80]
    a = np.zeros((64, 80, 3), np.uint8)
    a[..., 0] = 200
    a[..., 1] = (xx * 2).astype(np.uint8)
    a[..., 2] = (yy * 2).astype(np.uint8)
    msg = array_to_compressed(a, fmt="jpeg", quality=95, encoding="rgb8")
    assert msg.format == "rgb8; jpeg compressed bgr8"
    back = compressed_to_array(msg)
    assert back.shape == a.shape
    assert np.mean(np.abs(back.astype(int) - a.astype(int))) < 3.0
    # a bare "jpeg" format from another driver decodes to rgb8 by default
    msg.format = "jpeg"
    np.testing.assert_array_equal(compressed_to_array(msg), back)


def test_compressed_errors() -> None:
    a = np.zeros((4, 4), np.uint16)
    with pytest.raises(ConversionError, match="JPEG needs 8-bit"):
        array_to_compressed(a, encoding="mono16")
    with pytest.raises(ConversionError, match="'webp'"):
        array_to_compressed(np.zeros((4, 4), np.uint8), fmt="webp", encoding="mono8")
    msg = array_to_compressed(np.zeros((4, 4), np.uint8), fmt="png", encoding="mono8")
    msg.data = b"\x00garbage"
    with pytest.raises(ConversionError, match="cannot decode"):
        compressed_to_array(msg)


def test_cdr_serialisation_round_trip() -> None:
    """The message built with check_fields=True serialises like any other (what DDS and bags see)."""
    from rclpy.serialization import deserialize_message, serialize_message

    rng = np.random.default_rng(24)
    for enc, dtype, ch in [("rgb8", np.uint8, 3), ("mono16", np.uint16, 1), ("32FC1", np.float32, 1)]:
        a = _img(rng, 6, 10, dtype, ch)
        msg = array_to_image(a, enc, stamp=1_500_000_000, frame_id="camera_optical")
        back = deserialize_message(serialize_message(msg), Image)
        assert back.header.stamp.sec == 1 and back.header.stamp.nanosec == 500_000_000
        np.testing.assert_array_equal(image_to_array(back), a)
    comp = array_to_compressed(_img(rng, 6, 10, np.uint8, 3), fmt="png", encoding="rgb8")
    from sensor_msgs.msg import CompressedImage

    back_c = deserialize_message(serialize_message(comp), CompressedImage)
    np.testing.assert_array_equal(compressed_to_array(back_c), compressed_to_array(comp))


# --- serialized images (raw subscriptions / publishing bytes) -----------------------------------
@pytest.mark.parametrize(
    ("shape", "encoding", "dtype", "frame_id"),
    [
        ((3, 5, 3), "rgb8", np.uint8, "camera_optical"),
        ((4, 7), "mono8", np.uint8, ""),
        ((2, 3), "mono16", np.uint16, "c"),
        ((2, 2, 4), "bgra8", np.uint8, "ab"),
        ((3, 1), "32FC1", np.float32, "abc"),
        ((0, 0, 3), "rgb8", np.uint8, "x" * 17),
        ((720, 1280, 3), "rgb8", np.uint8, "camera_optical"),
    ],
)
def test_cdr_images_match_rclpy_serialization_both_ways(shape, encoding, dtype, frame_id) -> None:
    from rclpy.serialization import deserialize_message, serialize_message

    from rock_msgs_py.image import array_to_cdr, cdr_to_image

    rng = np.random.default_rng(len(frame_id))
    a = (rng.random(shape) * 200).astype(dtype)
    stamp = 1_700_000_123_456_789_012
    ours = array_to_cdr(a, encoding, stamp=stamp, frame_id=frame_id)
    ref = serialize_message(array_to_image(a, encoding, stamp=stamp, frame_id=frame_id))
    # equal up to the alignment padding, which rclpy leaves uninitialised
    back = deserialize_message(ours, Image)
    assert (back.height, back.width, back.encoding, back.step, back.header.frame_id) == (
        shape[0],
        shape[1],
        encoding,
        (shape[1] * a.itemsize * (shape[2] if len(shape) == 3 else 1)),
        frame_id,
    )
    assert (back.header.stamp.sec, back.header.stamp.nanosec) == divmod(stamp, 10**9)
    np.testing.assert_array_equal(image_to_array(back), a)
    assert len(ours) == len(ref)
    view = cdr_to_image(ref)
    assert (view.height, view.width, view.encoding, view.step, view.is_bigendian) == (
        back.height,
        back.width,
        back.encoding,
        back.step,
        back.is_bigendian,
    )
    assert view.header.frame_id == frame_id
    assert (view.header.stamp.sec, view.header.stamp.nanosec) == divmod(stamp, 10**9)
    np.testing.assert_array_equal(image_to_array(view), a)
    if a.size:
        assert np.shares_memory(image_to_array(view), np.frombuffer(ref, np.uint8))  # zero copy


def test_cdr_image_errors_name_the_topic_and_the_problem() -> None:
    from rock_msgs_py.image import array_to_cdr, cdr_to_image

    good = array_to_cdr(np.zeros((4, 4, 3), np.uint8), "rgb8", frame_id="cam")
    with pytest.raises(ConversionError, match=r"/cam/image: serialized image truncated at data"):
        cdr_to_image(good[:-1], topic="/cam/image")
    with pytest.raises(ConversionError, match="without a CDR header"):
        cdr_to_image(b"\x07\x07", topic="/cam/image")
    lying = bytearray(good)
    lying[20:24] = (5).to_bytes(4, "little")  # height 5 for 4 rows of data
    with pytest.raises(ConversionError, match="truncated or its header is wrong"):
        image_to_array(cdr_to_image(bytes(lying)), topic="/cam/image")


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "mono8"])
def test_jpeg_fast_path_matches_opencv(encoding: str) -> None:
    """simplejpeg encodes and decodes the 8-bit JPEGs: OpenCV reads the same pixels, channel order kept."""
    rng = np.random.default_rng(3)
    a = cv2.GaussianBlur(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8), (0, 0), 2.0)
    a[10:20, 10:20] = (250, 10, 10)  # red in rgb8 / blue in bgr8
    x = a if encoding != "mono8" else np.ascontiguousarray(a[:, :, 0])
    msg = array_to_compressed(x, "jpeg", 95, encoding=encoding)
    assert msg.format == f"{encoding}; jpeg compressed {'mono8' if encoding == 'mono8' else 'bgr8'}"
    ours = compressed_to_array(msg)
    cv = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_UNCHANGED)
    if encoding == "rgb8":
        cv = cv2.cvtColor(cv, cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(ours, cv)
    assert np.abs(ours.astype(int) - x.astype(int)).mean() < 3.0
