"""Bounded fuzzing of every message-decoding path a node runs on received data.

Whatever arrives on a topic (any encoding string, size, step, endianness,
field layout, NaN poses, garbage JPEG bytes), decoding either returns a
well-formed array or raises ConversionError: never another exception, never
an array whose shape disagrees with the header. Budgets are bounded
(``max_examples``) and seeded (``derandomize``) so the run is deterministic.
"""

from __future__ import annotations

import math

import numpy as np
from geometry_msgs.msg import PoseWithCovarianceStamped
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2, PointField

from rock_geometry.camera import PinholeCamera
from rock_geometry.errors import ConversionError, RockARError
from rock_msgs_py.image import array_to_cdr, cdr_to_image, compressed_to_array, image_to_array
from rock_msgs_py.pointcloud import msg_to_map_cloud, pointcloud2_to_structured
from rock_msgs_py.pose_msgs import pose_cov_stamped_to_matrix

FUZZ = settings(max_examples=150, derandomize=True, deadline=None, suppress_health_check=list(HealthCheck))

ENCODINGS = ["mono8", "rgb8", "bgr8", "rgba8", "bgra8", "mono16", "16UC1", "32FC1", "8UC3", "yuv422", "", "RGB8", "x"]


@FUZZ
@given(
    encoding=st.sampled_from(ENCODINGS),
    width=st.integers(0, 40),
    height=st.integers(0, 40),
    step_extra=st.integers(-8, 16),
    big=st.booleans(),
    size_delta=st.integers(-50, 50),
)
def test_image_decoding_never_crashes(encoding, width, height, step_extra, big, size_delta) -> None:
    channels = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "8UC3": 3}.get(encoding, 1)
    depth = {"mono16": 2, "16UC1": 2, "32FC1": 4}.get(encoding, 1)
    step = max(0, width * channels * depth + step_extra)
    n = max(0, step * height + size_delta)
    msg = Image(height=height, width=width, encoding=encoding, is_bigendian=int(big), step=step)
    msg.data = bytes(np.random.default_rng(n).integers(0, 256, n, dtype=np.uint8))
    try:
        arr = image_to_array(msg, topic="camera/image_raw")
    except ConversionError as exc:
        assert str(exc)  # a message that says what is wrong
        return
    assert arr.shape[:2] == (height, width)


@FUZZ
@given(
    width=st.integers(0, 12),
    height=st.integers(0, 12),
    frame_id=st.text(max_size=9),
    cut=st.integers(0, 400),
    flips=st.lists(st.tuples(st.integers(0, 80), st.integers(0, 255)), max_size=4),
    raw=st.binary(max_size=64),
)
def test_serialized_image_decoding_never_crashes(width, height, frame_id, cut, flips, raw) -> None:
    """Raw (CDR) image subscriptions: truncated, corrupted or random bytes give ConversionError or an array
    that fits its header."""
    good = array_to_cdr(np.zeros((height, width, 3), np.uint8), "rgb8", stamp=5, frame_id=frame_id)
    bad = bytearray(good[: len(good) - min(cut, len(good))] if cut % 3 else good)
    for pos, val in flips:
        if pos < len(bad):
            bad[pos] = val
    for data in (bytes(bad), raw, b"\x00\x01\x00\x00" + raw):
        try:
            arr = image_to_array(cdr_to_image(data, topic="camera/image_raw"), topic="camera/image_raw")
        except ConversionError as exc:
            assert str(exc)
            continue
        view = cdr_to_image(data)
        assert arr.shape[:2] == (view.height, view.width)


@FUZZ
@given(
    names=st.lists(st.sampled_from(["x", "y", "z", "rgb", "susceptibility", "set_id", "i"]), min_size=0, max_size=5),
    datatype=st.integers(0, 9),
    offsets=st.lists(st.integers(-4, 40), min_size=5, max_size=5),
    count=st.integers(0, 3),
    point_step=st.integers(0, 48),
    width=st.integers(0, 20),
    height=st.integers(0, 3),
    size_delta=st.integers(-20, 20),
    big=st.booleans(),
)
def test_pointcloud_decoding_never_crashes(names, datatype, offsets, count, point_step, width, height, size_delta, big):
    fields = [
        PointField(name=nm, offset=max(0, off), datatype=datatype, count=count) for nm, off in zip(names, offsets)
    ]
    n = max(0, point_step * width * height + size_delta)
    msg = PointCloud2(
        height=height,
        width=width,
        fields=fields,
        is_bigendian=big,
        point_step=point_step,
        row_step=point_step * width,
        is_dense=False,
    )
    msg.data = bytes(n)
    for decode in (pointcloud2_to_structured, msg_to_map_cloud):
        try:
            out = decode(msg, topic="rock/map/planar")
        except ConversionError as exc:
            assert str(exc)
            continue
        if isinstance(out, dict):
            assert out["xyz"].shape == (width * height, 3)
        else:
            assert out.size == width * height


@FUZZ
@given(st.binary(min_size=0, max_size=300), st.sampled_from(["jpeg", "png", "rgb8; jpeg compressed bgr8", "", "tiff"]))
def test_compressed_decoding_never_crashes(data: bytes, fmt: str) -> None:
    msg = CompressedImage(format=fmt)
    msg.data = data
    try:
        arr = compressed_to_array(msg, topic="camera/image_raw/compressed")
    except ConversionError:
        return
    assert arr.ndim in (2, 3)


@FUZZ
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=7, max_size=7))
def test_pose_decoding_rejects_non_finite_or_degenerate(values) -> None:
    msg = PoseWithCovarianceStamped()
    p = msg.pose.pose
    p.position.x, p.position.y, p.position.z = values[:3]
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = values[3:]
    finite = all(math.isfinite(v) for v in values)
    qn = math.sqrt(sum(v * v for v in values[3:])) if finite else 0.0
    # the contract: a unit quaternion, to within 1 % (then normalised); positions are not range-checked here
    sane = finite and abs(qn - 1.0) < 0.009 and all(abs(v) < 1e6 for v in values[:3])
    try:
        T, _cov = pose_cov_stamped_to_matrix(msg)
    except ConversionError as exc:
        assert not sane, f"a valid pose was rejected: {exc}"
        return
    assert finite  # NaN / inf never gets through
    assert abs(qn - 1.0) <= 0.011, f"a quaternion of norm {qn} was taken"
    assert np.isfinite(T).all()
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6)


@FUZZ
@given(
    width=st.integers(-5, 5000),
    height=st.integers(-5, 5000),
    k=st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=9, max_size=9),
    d=st.lists(st.floats(-2, 2, width=32), min_size=0, max_size=8),
    model=st.sampled_from(["plumb_bob", "equidistant", "", "rational_polynomial"]),
)
def test_camera_info_decoding_never_crashes(width, height, k, d, model) -> None:
    msg = CameraInfo(width=max(0, width), height=max(0, height), distortion_model=model)
    msg.k = [float(v) for v in k]
    msg.d = [float(v) for v in d]
    try:
        cam = PinholeCamera.from_camera_info(msg)
    except RockARError:
        return
    assert np.isfinite(cam.K).all() and cam.width > 0 and cam.height > 0
