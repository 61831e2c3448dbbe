"""``sensor_msgs/PointCloud2`` <-> numpy structured arrays, and the RockAR map-cloud layout.

Generic conversion
------------------
:func:`pointcloud2_to_structured` maps every ``PointField`` to a field of a numpy
structured dtype at the same byte offset, with ``itemsize = point_step`` (so padding
bytes between and after fields are kept as they are).  ``count > 1`` becomes a
sub-array field (``arr['normal'].shape == (N, 3)``).  All eight PointField datatypes
(INT8 ... FLOAT64) are supported.  Shape: ``(height, width)`` for organised clouds
(``height > 1``), ``(width,)`` for unorganised ones.  NaN points are kept (no
filtering).  With native byte order and no row padding the result is a zero-copy view of
``msg.data``; a big-endian message is converted to a native-order copy.

:func:`structured_to_pointcloud2` is the inverse (1-D or 2-D structured array, host
byte order, dense rows, ``point_step = arr.dtype.itemsize``).

Map clouds (what ``susceptibility_map_server`` publishes)
--------------------------------------------------------
``x, y, z`` float32 [m, slope frame], then ``rgb`` float32 holding the PCL packing
``0x00RRGGBB`` as its bit pattern (what RViz and PCL read), then one float32 field per
extra layer (``susceptibility``, ``set_id``, ...), tightly packed.

Errors (:class:`ConversionError`): unknown datatype, a field beyond ``point_step``,
duplicate names, ``row_step < width * point_step``, ``len(data) != row_step * height``.
"""

from __future__ import annotations

import array
import sys
from types import MappingProxyType
from typing import Any, Literal

import numpy as np
from builtin_interfaces.msg import Time
from numpy.typing import ArrayLike, NDArray
from sensor_msgs.msg import PointCloud2, PointField

from rock_geometry.errors import ConversionError
from rock_msgs_py.image import byte_view
from rock_msgs_py.pose_msgs import as_stamp

__all__ = [
    "DATATYPES",
    "dtype_from_fields",
    "fields_from_dtype",
    "map_cloud_to_msg",
    "msg_to_map_cloud",
    "pack_rgb",
    "pointcloud2_to_structured",
    "structured_to_pointcloud2",
    "unpack_rgb",
]

_HOST_BIG = sys.byteorder == "big"

#: PointField datatype -> numpy scalar type (host order)
DATATYPES: dict[int, np.dtype[Any]] = {
    PointField.INT8: np.dtype(np.int8),
    PointField.UINT8: np.dtype(np.uint8),
    PointField.INT16: np.dtype(np.int16),
    PointField.UINT16: np.dtype(np.uint16),
    PointField.INT32: np.dtype(np.int32),
    PointField.UINT32: np.dtype(np.uint32),
    PointField.FLOAT32: np.dtype(np.float32),
    PointField.FLOAT64: np.dtype(np.float64),
}
_DT_TO_CODE = {(d.kind, d.itemsize): code for code, d in DATATYPES.items()}


def dtype_from_fields(fields: list[PointField], point_step: int, big_endian: bool = False, where: str = "") -> np.dtype:
    """Structured dtype of a PointCloud2 point (``itemsize = point_step``), in the given byte order."""
    names: list[str] = []
    formats: list[Any] = []
    offsets: list[int] = []
    order: Literal[">", "<"] = ">" if big_endian else "<"
    for f in fields:
        base = DATATYPES.get(int(f.datatype))
        if base is None:
            raise ConversionError(
                f"{where}PointField {f.name!r} has unknown datatype {f.datatype} (valid: 1..8, INT8..FLOAT64)"
            )
        if not f.name:
            raise ConversionError(f"{where}PointField at offset {f.offset} has an empty name")
        if f.name in names:
            raise ConversionError(f"{where}PointField name {f.name!r} appears twice")
        count = max(int(f.count), 1)  # some publishers write count 0 for scalars
        end = int(f.offset) + count * base.itemsize
        if end > point_step:
            raise ConversionError(
                f"{where}PointField {f.name!r} (offset {f.offset}, {count} x {base.itemsize} B) ends at byte {end}, "
                f"beyond point_step {point_step}"
            )
        bt = base.newbyteorder(order) if base.itemsize > 1 else base
        names.append(f.name)
        formats.append(bt if count == 1 else np.dtype((bt, (count,))))
        offsets.append(int(f.offset))
    try:
        return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": int(point_step)})
    except ValueError as exc:
        raise ConversionError(f"{where}PointCloud2 fields do not form a valid point layout: {exc}") from exc


def fields_from_dtype(dtype: np.dtype) -> list[PointField]:
    """PointFields of a structured dtype (sub-array fields -> ``count``)."""
    if dtype.names is None:
        raise ConversionError(f"point array must have a structured dtype, got {dtype}")
    out = []
    for name in dtype.names:
        fdt, offset = dtype.fields[name][:2]  # type: ignore[index]
        count = 1
        if fdt.subdtype is not None:
            fdt, shape = fdt.subdtype
            count = int(np.prod(shape))
        code = _DT_TO_CODE.get((fdt.kind, fdt.itemsize))
        if code is None or fdt.names is not None:
            raise ConversionError(
                f"field {name!r} has dtype {fdt}, which PointCloud2 cannot hold "
                "(use int8/16/32, uint8/16/32, float32 or float64)"
            )
        out.append(PointField(name=name, offset=int(offset), datatype=code, count=count))
    return out


def pointcloud2_to_structured(msg: PointCloud2, copy: bool = False, topic: str = "") -> NDArray[Any]:
    """``PointCloud2`` -> structured ndarray ``(height, width)`` if organised, else ``(width,)``.

    Zero-copy view of ``msg.data`` when possible (see the module docstring); ``copy=True``
    returns an independent array.  ``topic`` only goes into error messages.
    """
    where = f"{topic}: " if topic else ""
    h, w = int(msg.height), int(msg.width)
    ps, rs = int(msg.point_step), int(msg.row_step)
    big = bool(msg.is_bigendian)
    dt = dtype_from_fields(list(msg.fields), ps, big, where)
    if ps <= 0 and h * w > 0:
        raise ConversionError(f"{where}PointCloud2 point_step is {ps}; it must be > 0")
    if rs < w * ps:
        raise ConversionError(
            f"{where}PointCloud2 row_step {rs} B < width * point_step = {w} * {ps} = {w * ps} B; "
            "the publisher must set row_step = width * point_step"
        )
    buf = byte_view(msg.data, "PointCloud2")
    if buf.size != rs * h:
        raise ConversionError(
            f"{where}PointCloud2 data has {buf.size} B but row_step * height = {rs} * {h} = {rs * h} B; "
            "the message is truncated or its header is wrong"
        )
    if h * w == 0:
        out = np.zeros((h, w) if h > 1 else (w * h,), dtype=dt)  # height 0: no points, whatever the width
    else:
        out = np.ndarray((h, w), dtype=dt, buffer=buf, strides=(rs, ps))
        if h == 1:
            out = out[0]
    if big != _HOST_BIG:
        native = dt.newbyteorder("=")
        return out.astype(native)
    return out.copy() if copy else out


def structured_to_pointcloud2(
    arr: NDArray[Any], frame_id: str = "", stamp: Time | int | None = None, is_dense: bool = False
) -> PointCloud2:
    """Structured ndarray ``(N,)`` or ``(height, width)`` -> ``PointCloud2`` (host byte order).

    ``point_step`` is ``arr.dtype.itemsize`` (padding kept); fields keep their offsets.
    ``is_dense``: set True only if no point is invalid (NaN).  Copies the bytes once.
    """
    a = np.asarray(arr)
    fields = fields_from_dtype(a.dtype)
    if a.ndim == 1:
        h, w = 1, a.shape[0]
    elif a.ndim == 2:
        h, w = a.shape
    else:
        raise ConversionError(f"point array must be (N,) or (height, width), got shape {a.shape}")
    wrong_order = any(
        (fdt.base.byteorder == ">") != _HOST_BIG
        for fdt in (a.dtype.fields[n][0] for n in a.dtype.names)  # type: ignore[union-attr, index]
        if fdt.base.itemsize > 1 and fdt.base.byteorder not in ("=", "|")
    )
    if wrong_order:
        a = a.astype(a.dtype.newbyteorder("="))
    if not a.flags.c_contiguous:
        a = np.ascontiguousarray(a)
    data = array.array("B")
    if a.size:
        data.frombytes(a.reshape(-1).view(np.uint8).data)
    msg = PointCloud2(check_fields=True)
    msg.data = data  # with check_fields=True the setter stores an array.array as is (no second copy)
    msg.header.stamp = as_stamp(stamp)
    msg.header.frame_id = frame_id
    msg.height, msg.width = int(h), int(w)
    msg.fields = fields
    msg.is_bigendian = _HOST_BIG
    msg.point_step = int(a.dtype.itemsize)
    msg.row_step = int(a.dtype.itemsize) * int(w)
    msg.is_dense = bool(is_dense)
    return msg


# --- map clouds ---------------------------------------------------------------------------
def pack_rgb(rgb: ArrayLike) -> NDArray[np.float32]:
    """``(N, 3)`` uint8 R, G, B -> float32 whose bits are ``0x00RRGGBB`` (PCL / RViz ``rgb``)."""
    c = np.asarray(rgb)
    if c.ndim != 2 or c.shape[1] != 3:
        raise ConversionError(f"rgb must be (N, 3), got shape {c.shape}")
    if c.dtype != np.uint8:
        if np.issubdtype(c.dtype, np.floating) or c.min(initial=0) < 0 or c.max(initial=0) > 255:
            raise ConversionError(f"rgb must be uint8 0..255, got dtype {c.dtype}; convert with np.uint8(...)")
        c = c.astype(np.uint8)
    packed = (c[:, 0].astype(np.uint32) << 16) | (c[:, 1].astype(np.uint32) << 8) | c[:, 2].astype(np.uint32)
    return packed.view(np.float32)


def unpack_rgb(packed: ArrayLike) -> NDArray[np.uint8]:
    """Inverse of :func:`pack_rgb` (float32 or uint32 ``rgb`` / ``rgba`` field) -> ``(N, 3)`` uint8."""
    p = np.ascontiguousarray(np.asarray(packed).reshape(-1))
    if p.dtype.itemsize != 4:
        raise ConversionError(f"rgb field must be 4 bytes (float32 / uint32), got {p.dtype}")
    u = p.view(np.uint32)
    out = np.empty((u.size, 3), np.uint8)
    out[:, 0] = (u >> 16) & 0xFF
    out[:, 1] = (u >> 8) & 0xFF
    out[:, 2] = u & 0xFF
    return out


def map_cloud_to_msg(
    xyz: ArrayLike,
    rgb: ArrayLike | None = None,
    frame_id: str = "slope",
    stamp: Time | int | None = None,
    **float_fields: ArrayLike,
) -> PointCloud2:
    """Map layer -> ``PointCloud2`` with fields x, y, z, [rgb], then each of ``float_fields`` (float32).

    ``xyz``: (N, 3) [m] in ``frame_id``; ``rgb``: (N, 3) uint8 or None; ``float_fields``:
    name -> (N,) values, e.g. ``susceptibility=s, set_id=ids`` (kept in the given order).
    """
    P = np.asarray(xyz)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ConversionError(f"map cloud xyz must be (N, 3), got shape {P.shape}")
    n = P.shape[0]
    names = ["x", "y", "z"] + (["rgb"] if rgb is not None else []) + list(float_fields)
    bad = [k for k in float_fields if k in ("x", "y", "z", "rgb")]
    if bad:
        raise ConversionError(f"map cloud extra field names {bad} clash with x, y, z, rgb")
    dt = np.dtype({"names": names, "formats": [np.float32] * len(names)})
    out = np.empty(n, dtype=dt)
    xyz_view = out.view(np.float32).reshape(n, len(names))
    xyz_view[:, :3] = P
    if rgb is not None:
        packed = pack_rgb(rgb)
        if packed.shape[0] != n:
            raise ConversionError(f"map cloud rgb has {packed.shape[0]} rows, xyz has {n}")
        out["rgb"] = packed
    for name, values in float_fields.items():
        v = np.asarray(values)
        if v.shape != (n,):
            raise ConversionError(f"map cloud field {name!r} must have shape ({n},), got {v.shape}")
        out[name] = v
    return structured_to_pointcloud2(out, frame_id=frame_id, stamp=stamp)


def msg_to_map_cloud(msg: PointCloud2, topic: str = "") -> dict[str, NDArray[Any]]:
    """``PointCloud2`` -> ``{'xyz': (N, 3) float32, 'rgb': (N, 3) uint8 (if an rgb/rgba field exists), ...}``.

    Every other field comes back under its own name as a contiguous native array
    ``(N,)`` (or ``(N, count)``).  Organised clouds are flattened (N = height * width).
    """
    where = f"{topic}: " if topic else ""
    arr = pointcloud2_to_structured(msg, topic=topic).reshape(-1)
    names = arr.dtype.names or ()
    missing = [k for k in ("x", "y", "z") if k not in names]
    if missing:
        raise ConversionError(f"{where}PointCloud2 has no field(s) {missing}; fields are {list(names)}")
    n = arr.shape[0]
    fields: MappingProxyType[str, Any] = arr.dtype.fields or MappingProxyType({})
    offs = [int(fields[k][1]) for k in ("x", "y", "z")]
    kinds = [fields[k][0] for k in ("x", "y", "z")]
    out: dict[str, NDArray[Any]] = {}
    itemsize = arr.dtype.itemsize
    if n and all(k == np.dtype(np.float32) for k in kinds) and offs[1] == offs[0] + 4 and offs[2] == offs[0] + 8:
        # x, y, z are three consecutive float32: one strided copy of the (N, 3) block
        raw = np.ascontiguousarray(arr).view(np.uint8)
        xyz = np.ndarray((n, 3), np.float32, buffer=raw, offset=offs[0], strides=(itemsize, 4)).copy()
    else:
        xyz = np.empty((n, 3), np.float32)
        for i, k in enumerate(("x", "y", "z")):
            xyz[:, i] = arr[k]
    out["xyz"] = xyz
    for name in names:
        if name in ("x", "y", "z"):
            continue
        if name in ("rgb", "rgba") and "rgb" not in out and fields[name][0].itemsize == 4:
            out["rgb"] = unpack_rgb(arr[name])
            continue
        out[name] = np.ascontiguousarray(arr[name])
    return out
