"""``sensor_msgs/Image`` and ``sensor_msgs/CompressedImage`` <-> numpy, without cv_bridge.

Shape convention: arrays are ``(height, width)`` for one channel and
``(height, width, channels)`` otherwise (row-major, like OpenCV).  Channel order is the
encoding's: ``rgb8`` arrays are R, G, B; ``bgr8`` arrays are B, G, R.

Encodings: ``mono8``, ``rgb8``, ``bgr8``, ``rgba8``, ``bgra8``, ``mono16``, ``rgb16``,
``bgr16``, ``rgba16``, ``bgra16`` and OpenCV-style ``<8U|8S|16U|16S|32S|32F|64F>C<n>``
(``16UC1``, ``32FC1``, ``8UC3``, ...).

Layout: ``step`` (bytes per row) may be larger than ``width * bytes_per_pixel``
(row padding); :func:`image_to_array` honours it with a strided view.
``is_bigendian`` is honoured: multi-byte data in the other byte order than the host is
byte-swapped into a native array (a copy); :func:`array_to_image` writes host order.

Speed: :func:`image_to_array` returns a zero-copy **view** of ``msg.data`` when the
byte order is native (pass ``copy=True`` for an independent array); the view is read-only
when ``msg.data`` is ``bytes`` (as some bag readers deliver it).  :func:`array_to_image`
copies the pixels exactly once: it fills an ``array.array('B')`` straight from the numpy
buffer and hands it to a message built with ``check_fields=True``, the path on which
the generated setter stores an ``array.array`` as it is (with the default
``check_fields=False`` the setter copies it again via ``array.array('B', value)``, and
the constructor keyword ``data=`` always does).  Such messages keep field checking on:
assigning a plain ``bytes`` to their ``data`` later is validated element by element
(slow); assign an ``array.array('B')`` instead.

Errors: unknown encoding, ``step`` < ``width * bpp``, ``len(data) != step * height``,
a dtype / channel count that does not fit the encoding -> :class:`ConversionError`.

Bounds: an image (raw, or a compressed one's header) wider or higher than :data:`MAX_IMAGE_SIDE` or
with more than :data:`MAX_IMAGE_PIXELS` pixels is rejected before anything of its size is allocated
(:func:`check_image_size`): a header can claim any size, a decoder would allocate what it claims.
"""

from __future__ import annotations

import array
import re
import struct
import sys
from dataclasses import dataclass
from typing import Any

import numpy as np
import simplejpeg
from builtin_interfaces.msg import Time
from numpy.typing import NDArray
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import Header

from rock_geometry.errors import ConversionError
from rock_geometry.limits import check_image_size
from rock_msgs_py.pose_msgs import as_stamp

__all__ = [
    "ENCODINGS",
    "ImageView",
    "array_to_cdr",
    "array_to_compressed",
    "array_to_image",
    "cdr_to_image",
    "compressed_encoding",
    "compressed_to_array",
    "encoding_info",
    "image_to_array",
]

_HOST_BIG = sys.byteorder == "big"

#: named encodings -> (numpy dtype, channels)
ENCODINGS: dict[str, tuple[np.dtype[Any], int]] = {
    "mono8": (np.dtype(np.uint8), 1),
    "rgb8": (np.dtype(np.uint8), 3),
    "bgr8": (np.dtype(np.uint8), 3),
    "rgba8": (np.dtype(np.uint8), 4),
    "bgra8": (np.dtype(np.uint8), 4),
    "mono16": (np.dtype(np.uint16), 1),
    "rgb16": (np.dtype(np.uint16), 3),
    "bgr16": (np.dtype(np.uint16), 3),
    "rgba16": (np.dtype(np.uint16), 4),
    "bgra16": (np.dtype(np.uint16), 4),
}
_CV_TYPES = {
    "8U": np.uint8,
    "8S": np.int8,
    "16U": np.uint16,
    "16S": np.int16,
    "32S": np.int32,
    "32F": np.float32,
    "64F": np.float64,
}
_CV_RE = re.compile(r"^(8U|8S|16U|16S|32S|32F|64F)C([1-9]\d*)$")


def encoding_info(encoding: str) -> tuple[np.dtype[Any], int]:
    """(dtype, channels) of an image encoding; ConversionError for an unsupported one."""
    info = ENCODINGS.get(encoding)
    if info is not None:
        return info
    m = _CV_RE.match(encoding)
    if m:
        return np.dtype(_CV_TYPES[m.group(1)]), int(m.group(2))
    raise ConversionError(
        f"unsupported image encoding {encoding!r}; supported: {', '.join(ENCODINGS)} and "
        "OpenCV types like 16UC1 / 32FC1 (convert Bayer / YUV images with image_proc first)"
    )


def byte_view(data: Any, what: str = "image") -> NDArray[np.uint8]:
    """A flat uint8 view of message data (array.array, bytes, bytearray, memoryview, ndarray or list).

    ``what`` names the message kind in the error (``image``, ``PointCloud2``).
    """
    if isinstance(data, np.ndarray):
        return np.ascontiguousarray(data).reshape(-1).view(np.uint8)
    if isinstance(data, (list, tuple)):
        return np.asarray(data, dtype=np.uint8)
    try:
        return np.frombuffer(data, dtype=np.uint8)
    except TypeError as exc:
        raise ConversionError(f"{what} data of type {type(data).__name__} is not a byte buffer") from exc


def image_to_array(msg: Image, copy: bool = False, topic: str = "") -> NDArray[Any]:
    """``sensor_msgs/Image`` -> ndarray ``(height, width)`` or ``(height, width, channels)``.

    Zero-copy view of ``msg.data`` (native byte order) unless ``copy`` or a byte swap is
    needed; with row padding the view is strided (not C-contiguous; ``copy=True`` packs it).
    ``topic`` only goes into error messages.
    """
    where = f"{topic}: " if topic else ""
    dtype, ch = encoding_info(msg.encoding)
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    check_image_size(w, h, where)
    row = w * ch * dtype.itemsize
    if step < row:
        raise ConversionError(
            f"{where}image step {step} B < width * bytes per pixel = {w} * {ch * dtype.itemsize} = {row} B "
            f"({msg.encoding}); the publisher must set step >= {row}"
        )
    buf = byte_view(msg.data)
    if buf.size != step * h:
        raise ConversionError(
            f"{where}image data has {buf.size} B but step * height = {step} * {h} = {step * h} B "
            f"({w}x{h} {msg.encoding}); the message is truncated or its header is wrong"
        )
    big = bool(msg.is_bigendian)
    dt = dtype.newbyteorder(">" if big else "<") if dtype.itemsize > 1 else dtype
    shape: tuple[int, ...] = (h, w) if ch == 1 else (h, w, ch)
    if h == 0 or w == 0:
        return np.zeros(shape, dtype=dtype)
    if step == row and (dtype.itemsize == 1 or buf.ctypes.data % dtype.itemsize == 0):
        out = buf.view(dt).reshape(shape)
    else:
        strides = (step, ch * dtype.itemsize, dtype.itemsize)[: len(shape)]
        out = np.ndarray(shape, dtype=dt, buffer=buf, strides=strides)
    if dtype.itemsize > 1 and big != _HOST_BIG:
        return out.astype(dtype)  # byte swap into a native (contiguous) copy
    return out.copy() if copy else out


def _check_array(arr: NDArray[Any], encoding: str) -> tuple[np.dtype[Any], int]:
    dtype, ch = encoding_info(encoding)
    if arr.dtype.kind != dtype.kind or arr.dtype.itemsize != dtype.itemsize:
        raise ConversionError(f"array dtype {arr.dtype} does not fit encoding {encoding!r} (needs {dtype})")
    ok = (arr.ndim == 2 and ch == 1) or (arr.ndim == 3 and arr.shape[2] == ch)
    if not ok:
        raise ConversionError(
            f"array shape {arr.shape} does not fit encoding {encoding!r}: expected (height, width"
            f"{'' if ch == 1 else f', {ch}'})"
        )
    return dtype, ch


def array_to_image(arr: NDArray[Any], encoding: str, stamp: Time | int | None = None, frame_id: str = "") -> Image:
    """ndarray ``(height, width[, channels])`` -> ``sensor_msgs/Image`` (dense rows, host byte order).

    ``stamp``: ``builtin_interfaces/Time``, int nanoseconds or None.
    """
    a = np.asarray(arr)
    dtype, ch = _check_array(a, encoding)
    if a.dtype.byteorder not in ("=", "|") and a.dtype.itemsize > 1 and (a.dtype.byteorder == ">") != _HOST_BIG:
        a = a.astype(dtype)
    if not a.flags.c_contiguous:
        a = np.ascontiguousarray(a)
    h, w = int(a.shape[0]), int(a.shape[1])
    data = array.array("B")
    data.frombytes(a.reshape(-1).view(np.uint8).data if a.size else b"")
    msg = Image(check_fields=True)
    msg.data = data  # with check_fields=True the setter stores an array.array as is (one copy in total)
    msg.header.stamp = as_stamp(stamp)
    msg.header.frame_id = frame_id
    msg.height = h
    msg.width = w
    msg.encoding = encoding
    msg.is_bigendian = int(_HOST_BIG and dtype.itemsize > 1)
    msg.step = w * ch * dtype.itemsize
    return msg


# --- serialized (CDR) images: subscriptions with raw=True, publishers given bytes --------------
# rclpy converts a message's uint8[] into a Python array on every take and copies it again on every
# publish (1-2 ms per 1280x720 frame each way).  A raw subscription gets the serialized bytes; the
# layout of sensor_msgs/Image in CDR (XCDR1, what rmw_fastrtps writes) is fixed, so the pixels are a
# slice of those bytes and no copy is needed.  Offsets are aligned relative to the payload, which
# follows a 4-byte encapsulation header (0x00 0x01 = little endian, 0x00 0x00 = big endian).
_CDR_LE = b"\x00\x01\x00\x00"


@dataclass
class ImageView:
    """The fields of a ``sensor_msgs/Image`` read from its CDR bytes; ``data`` is a zero-copy memoryview.

    Duck-types the message for :func:`image_to_array` and for code reading ``header.stamp`` /
    ``header.frame_id``, ``height``, ``width``, ``encoding``, ``is_bigendian``, ``step``."""

    header: Header
    height: int
    width: int
    encoding: str
    is_bigendian: int
    step: int
    data: memoryview


def cdr_to_image(buf: bytes | bytearray | memoryview, topic: str = "") -> ImageView:
    """Serialized ``sensor_msgs/Image`` -> :class:`ImageView`; :class:`ConversionError` for truncated or
    malformed bytes (names ``topic``)."""
    where = f"{topic}: " if topic else ""
    mv = memoryview(buf).cast("B")
    n = len(mv)
    if n < 4 or mv[0] != 0 or mv[1] not in (0, 1):
        raise ConversionError(f"{where}serialized image: {n} B without a CDR header; is this a sensor_msgs/Image?")
    end = "<" if mv[1] == 1 else ">"
    u32 = struct.Struct(end + "I")
    pos = 0  # relative to the payload (after the 4-byte header)

    def need(k: int, what: str) -> None:
        if 4 + pos + k > n:
            raise ConversionError(f"{where}serialized image truncated at {what}: needs {4 + pos + k} B, has {n} B")

    def uint() -> int:
        nonlocal pos
        pos += -pos % 4
        need(4, "a length or size field")
        v = u32.unpack_from(mv, 4 + pos)[0]
        pos += 4
        return int(v)

    def string(what: str) -> str:
        nonlocal pos
        k = uint()
        need(k, what)
        raw = bytes(mv[4 + pos : 4 + pos + k])
        pos += k
        if k == 0 or raw[-1] != 0:
            raise ConversionError(f"{where}serialized image: {what} is not a NUL-terminated string")
        try:
            return raw[:-1].decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ConversionError(f"{where}serialized image: {what} is not UTF-8 ({exc})") from None

    need(4, "header.stamp")
    sec = struct.unpack_from(end + "i", mv, 4)[0]
    pos = 4
    nanosec = uint()
    frame_id = string("header.frame_id")
    height, width = uint(), uint()
    encoding = string("encoding")
    need(1, "is_bigendian")
    big = int(mv[4 + pos])
    pos += 1
    step = uint()
    size = uint()
    need(size, "data")
    data = mv[4 + pos : 4 + pos + size]
    header = Header(frame_id=frame_id)
    header.stamp.sec, header.stamp.nanosec = int(sec), nanosec
    return ImageView(header, height, width, encoding, big, step, data)


def array_to_cdr(arr: NDArray[Any], encoding: str, stamp: Time | int | None = None, frame_id: str = "") -> bytes:
    """ndarray -> the serialized ``sensor_msgs/Image`` (little-endian CDR) that :func:`array_to_image` +
    ``rclpy.serialization.serialize_message`` give, for ``Publisher.publish(bytes)``: one copy of the pixels."""
    a = np.asarray(arr)
    dtype, ch = _check_array(a, encoding)
    if a.dtype.byteorder not in ("=", "|") and a.dtype.itemsize > 1 and (a.dtype.byteorder == ">") != _HOST_BIG:
        a = a.astype(dtype)
    if _HOST_BIG and dtype.itemsize > 1:
        a = a.astype(dtype.newbyteorder("<"))  # little-endian CDR carries little-endian pixels here
    if not a.flags.c_contiguous:
        a = np.ascontiguousarray(a)
    st = as_stamp(stamp)
    h, w = int(a.shape[0]), int(a.shape[1])
    fid = frame_id.encode("utf-8") + b"\x00"
    enc = encoding.encode("ascii") + b"\x00"
    head = bytearray(struct.pack("<iII", int(st.sec), int(st.nanosec), len(fid)))
    head += fid
    head += b"\x00" * (-len(head) % 4)
    head += struct.pack("<III", h, w, len(enc))
    head += enc
    head += b"\x00"  # is_bigendian: the pixels are little endian
    head += b"\x00" * (-len(head) % 4)
    head += struct.pack("<II", w * ch * dtype.itemsize, a.nbytes)
    return b"".join((_CDR_LE, head, a.reshape(-1).view(np.uint8).data if a.size else b""))


# --- CompressedImage (image_transport "compressed" conventions) -------------------------
_FMT = {"jpeg": (".jpg", "jpeg"), "jpg": (".jpg", "jpeg"), "png": (".png", "png")}
#: encodings simplejpeg takes directly: encoding -> (its colorspace, the format string's coded encoding)
_SIMPLEJPEG_IN = {"rgb8": ("RGB", "bgr8"), "bgr8": ("BGR", "bgr8"), "mono8": ("GRAY", "mono8")}


def _to_bgr(a: NDArray[Any], encoding: str) -> tuple[NDArray[Any], str]:
    """Array in ``encoding`` -> what cv2.imencode wants, and its encoding name."""
    import cv2  # lazy: see compressed_to_array

    _, ch = encoding_info(encoding)
    if ch == 1:
        return a, encoding
    base = encoding.rstrip("0123456789")
    depth = "16" if a.dtype.itemsize == 2 else "8"
    if base in ("rgb", "rgba"):
        code = cv2.COLOR_RGB2BGR if ch == 3 else cv2.COLOR_RGBA2BGRA
        return cv2.cvtColor(a, code), ("bgr" if ch == 3 else "bgra") + depth
    if base in ("bgr", "bgra"):
        return a, encoding
    return a, "bgr8" if ch == 3 else "bgra8"  # 8UC3 / 8UC4: assume BGR like OpenCV


def array_to_compressed(
    arr: NDArray[Any],
    fmt: str = "jpeg",
    quality: int = 90,
    encoding: str = "rgb8",
    stamp: Time | int | None = None,
    frame_id: str = "",
) -> CompressedImage:
    """ndarray in ``encoding`` -> ``sensor_msgs/CompressedImage`` (JPEG or PNG via OpenCV).

    ``format`` is written the image_transport way: ``"rgb8; jpeg compressed bgr8"``.
    JPEG takes 8-bit 1- or 3-channel images (alpha is dropped); PNG also 16-bit and alpha.
    ``quality``: JPEG quality 1-100; for PNG it is ignored (compression level 3).
    """
    a = np.asarray(arr)
    _check_array(a, encoding)
    key = fmt.lower()
    if key not in _FMT:
        raise ConversionError(f"compressed format {fmt!r} is not supported; use 'jpeg' or 'png'")
    ext, name = _FMT[key]
    if not 1 <= int(quality) <= 100:
        raise ConversionError(f"JPEG quality must be in 1..100, got {quality}")
    if name == "jpeg" and a.dtype == np.uint8 and encoding in _SIMPLEJPEG_IN:
        # libjpeg-turbo through simplejpeg: straight from RGB / BGR / grey, about half cv2's time (no
        # colour conversion first); the format string stays image_transport's
        colorspace, coded = _SIMPLEJPEG_IN[encoding]
        src = np.ascontiguousarray(a if a.ndim == 3 else a[:, :, None])
        data = array.array("B")
        data.frombytes(simplejpeg.encode_jpeg(src, quality=int(quality), colorspace=colorspace, colorsubsampling="420"))
        return _compressed_msg(data, stamp, frame_id, f"{encoding}; jpeg compressed {coded}")
    import cv2  # lazy: see compressed_to_array

    bgr, coded = _to_bgr(a, encoding)
    if name == "jpeg":
        if bgr.dtype != np.uint8:
            raise ConversionError(f"JPEG needs 8-bit images, got {a.dtype} ({encoding}); use fmt='png'")
        if bgr.ndim == 3 and bgr.shape[2] == 4:
            bgr = cv2.cvtColor(bgr, cv2.COLOR_BGRA2BGR)
            coded = "bgr8"
        params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)]
    else:
        params = [cv2.IMWRITE_PNG_COMPRESSION, 3]
    ok, buf = cv2.imencode(ext, bgr, params)
    if not ok:
        raise ConversionError(f"cv2.imencode({ext}) failed for a {a.shape} {a.dtype} image")
    data = array.array("B")
    data.frombytes(buf.data)
    return _compressed_msg(data, stamp, frame_id, f"{encoding}; {name} compressed {coded}")


def _compressed_msg(data: array.array[int], stamp: Time | int | None, frame_id: str, fmt: str) -> CompressedImage:
    msg = CompressedImage(check_fields=True)
    msg.data = data  # with check_fields=True the setter stores an array.array as is
    msg.header.stamp = as_stamp(stamp)
    msg.header.frame_id = frame_id
    msg.format = fmt
    return msg


def _decode_jpeg_fast(raw: NDArray[np.uint8], target: str, where: str) -> NDArray[Any] | None:
    """A baseline 8-bit JPEG decoded straight into ``target`` (rgb8 / bgr8 / mono8, or "" = rgb8 for colour,
    mono8 for grey) with simplejpeg; None when another path must decode it (not a JPEG, other targets)."""
    if raw.size < 4 or raw[0] != 0xFF or raw[1] != 0xD8:
        return None
    data = raw.tobytes()
    try:
        height, width, space, _ = simplejpeg.decode_jpeg_header(data)
    except ValueError:
        return None  # let OpenCV try (and name the problem)
    check_image_size(width, height, where, "JPEG CompressedImage")
    grey = space == "Gray"
    target = target or ("mono8" if grey else "rgb8")
    if target not in _SIMPLEJPEG_IN:
        return None
    colorspace = _SIMPLEJPEG_IN[target][0]
    try:
        img = simplejpeg.decode_jpeg(data, colorspace=colorspace)
    except Exception as exc:
        raise ConversionError(f"{where}cannot decode the JPEG CompressedImage of {raw.size} B: {exc}") from None
    out: NDArray[Any] = img[:, :, 0] if colorspace == "GRAY" else img
    return out


def compressed_encoding(msg: CompressedImage) -> str:
    """The original encoding named in ``format`` (image_transport: ``"rgb8; jpeg compressed bgr8"``).

    ``""`` when ``format`` does not name one (e.g. a bare ``"jpeg"``); then
    :func:`compressed_to_array` returns ``rgb8`` / ``rgba8`` for colour and ``mono8`` /
    ``mono16`` for grey images.
    """
    head = str(msg.format).split(";")[0].strip()
    if head and head not in ("jpeg", "jpg", "png") and (head in ENCODINGS or _CV_RE.match(head)):
        return head
    return ""


def compressed_to_array(msg: CompressedImage, encoding: str | None = None, topic: str = "") -> NDArray[Any]:
    """``sensor_msgs/CompressedImage`` -> ndarray ``(height, width[, channels])``.

    Returned in ``encoding`` if given, else in :func:`compressed_encoding` (the original
    encoding named in ``format``), else ``rgb8`` / ``rgba8`` for colour and ``mono8`` /
    ``mono16`` for grey images.
    """
    where = f"{topic}: " if topic else ""
    raw = byte_view(msg.data)
    if raw.size == 0:
        raise ConversionError(f"{where}CompressedImage has no data (format {msg.format!r})")
    fast = _decode_jpeg_fast(raw, encoding or compressed_encoding(msg), where)
    if fast is not None:
        return fast
    if raw.size >= 24 and raw[:8].tobytes() == b"\x89PNG\r\n\x1a\n":  # IHDR: width, height (big-endian)
        pw, ph = struct.unpack(">II", raw[16:24].tobytes())
        check_image_size(pw, ph, where, "PNG CompressedImage")
    # lazy (measured): cv2 adds ~35 MB of RSS and ~0.1 s to every process importing this module, and the map
    # server, bag player and recorder only need its other functions
    import cv2

    img = cv2.imdecode(raw, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ConversionError(f"{where}cannot decode CompressedImage of {raw.size} B, format {msg.format!r}")
    ch = 1 if img.ndim == 2 else img.shape[2]
    target = encoding or compressed_encoding(msg)
    if not target:
        depth = "16" if img.dtype == np.uint16 else "8"
        target = {1: "mono" + depth, 3: "rgb" + depth, 4: "rgba" + depth}[ch]
    tdtype, tch = encoding_info(target)
    base = target.rstrip("0123456789")
    if tch == 1 and ch > 1:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if ch == 3 else cv2.COLOR_BGRA2GRAY)
    elif tch == 3:
        if ch == 1:
            img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        elif ch == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
        if base == "rgb":
            img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    elif tch == 4:
        if ch == 1:
            img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGRA)
        elif ch == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2BGRA)
        if base == "rgba":
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGBA)
    elif tch != ch:
        raise ConversionError(f"{where}cannot convert a {ch}-channel compressed image to {target!r}")
    if img.dtype != tdtype:
        raise ConversionError(f"{where}compressed image is {img.dtype}, which does not fit encoding {target!r}")
    return img
