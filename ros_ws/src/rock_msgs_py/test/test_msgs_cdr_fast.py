"""rock_msgs_py.imu_cdr and rock_msgs_py.pose_cdr against rclpy's own (de)serialization."""

from __future__ import annotations

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Imu

from rock_geometry.errors import ConversionError
from rock_geometry.pose import so3_exp
from rock_msgs_py.imu_cdr import imu_from_cdr
from rock_msgs_py.pose_cdr import StatusCdr, diagnostic_array_cdr, odometry_cdr, pose_cov_stamped_cdr
from rock_msgs_py.pose_msgs import matrix_to_odometry, matrix_to_pose_cov_stamped


def _imu(rng: np.random.Generator, k: int, frame_id: str) -> Imu:
    m = Imu()
    m.header.frame_id = frame_id
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(1_700_000_000_000_000_000 + k * 5_000_000, 10**9)
    m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = (float(v) for v in rng.normal(size=3))
    m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = (float(v) for v in rng.normal(size=3))
    m.orientation_covariance = [float(v) for v in rng.normal(size=9)]
    m.angular_velocity_covariance = [float(v) for v in rng.normal(size=9)]
    m.linear_acceleration_covariance = [float(v) for v in rng.normal(size=9)]
    return m


def test_imu_batch_equals_rclpy_in_message_order() -> None:
    rng = np.random.default_rng(3)
    names = ["imu", "", "imu_link", "a_much_longer_imu_frame"]  # every padding of the doubles
    msgs = [_imu(rng, k, names[k % 4] if k % 7 else "imu") for k in range(60)]
    got = imu_from_cdr([bytes(serialize_message(m)) for m in msgs])
    assert got.errors == [] and len(got) == 60
    for i, m in enumerate(msgs):
        assert got.stamps_ns[i] == m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
        w, a = m.angular_velocity, m.linear_acceleration
        assert tuple(got.gyro[i]) == (w.x, w.y, w.z)
        assert tuple(got.accel[i]) == (a.x, a.y, a.z)


def test_imu_batch_leaves_out_malformed_messages_and_says_why() -> None:
    good = bytes(serialize_message(_imu(np.random.default_rng(0), 1, "imu")))
    got = imu_from_cdr([good[:10], good, good[: len(good) // 2], b"\x07\x07" + good[2:], b""], "imu/data_raw")
    assert len(got) == 1 and got.stamps_ns[0] == 1_700_000_000_005_000_000
    assert len(got.errors) == 4
    assert all(e.startswith("imu/data_raw: message ") for e in got.errors)
    assert "message 2: frame_id length 4 needs 316 B, has 158 B" in got.errors[1]
    assert "no CDR encapsulation header" in got.errors[2]
    empty = imu_from_cdr([])
    assert len(empty) == 0 and empty.gyro.shape == (0, 3)


def _pose(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    T = np.eye(4)
    T[:3, :3] = so3_exp(rng.normal(size=3) * 2.0)
    T[:3, 3] = rng.normal(size=3) * 10.0
    A = rng.normal(size=(6, 6))
    return T, A @ A.T


def test_pose_odometry_and_status_bytes_decode_to_the_pose_msgs_messages() -> None:
    rng = np.random.default_rng(5)
    for i in range(30):
        T, cov = _pose(rng)
        stamp = int(rng.integers(0, 2**60))
        fid = "slope"[: i % 6]
        raw = pose_cov_stamped_cdr(T, cov, stamp, fid)
        ref = matrix_to_pose_cov_stamped(T, cov, stamp, fid)
        assert deserialize_message(raw, PoseWithCovarianceStamped) == ref
        assert len(raw) == len(serialize_message(ref))
        raw = odometry_cdr(T, stamp, fid, "camera_optical"[: 1 + i % 14], cov if i % 3 else None)
        odo = matrix_to_odometry(T, stamp, fid, "camera_optical"[: 1 + i % 14], cov if i % 3 else None)
        assert deserialize_message(raw, Odometry) == odo
        values = [(f"key{j}" * (j % 3), "vålue" * (j % 4)) for j in range(i % 9)]
        st = DiagnosticStatus(level=bytes([i % 4]), name="/vio_fallback/pose", message="m" * (i % 5), hardware_id="c")
        st.values = [KeyValue(key=k, value=v) for k, v in values]
        arr = DiagnosticArray(status=[st] * (1 + i % 2))
        arr.header.stamp.sec, arr.header.stamp.nanosec = divmod(stamp, 10**9)
        raw = diagnostic_array_cdr(stamp, [StatusCdr(i % 4, st.name, st.message, st.hardware_id, values)] * (1 + i % 2))
        assert deserialize_message(raw, DiagnosticArray) == arr


def test_bad_poses_raise_like_pose_msgs() -> None:
    T, cov = _pose(np.random.default_rng(1))
    bent = T.copy()
    bent[0, 0] += 1e-3
    nan = T.copy()
    nan[1, 3] = np.nan
    mirrored = T @ np.diag([1.0, 1.0, -1.0, 1.0])
    for bad in (bent, nan, mirrored, np.eye(3)):
        with pytest.raises(ConversionError) as ours:
            pose_cov_stamped_cdr(bad, cov, 0, "slope")
        with pytest.raises(ConversionError) as theirs:
            matrix_to_pose_cov_stamped(bad, cov, 0, "slope")
        assert str(ours.value).replace("pose (T)", "matrix_to_pose(T)") == str(theirs.value)
    skew = cov.copy()
    skew[0, 1] += 1.0
    for bad_cov, what in ((skew, "not symmetric"), (np.full((6, 6), np.inf), "inf"), (np.eye(5), "6x6")):
        with pytest.raises(ConversionError, match=what):
            pose_cov_stamped_cdr(T, bad_cov, 0, "slope")
    with pytest.raises(ConversionError, match="int32 seconds"):
        pose_cov_stamped_cdr(T, cov, 2**62 * 4, "slope")


def test_pose_read_from_cdr_equals_pose_msgs_and_checks_like_it() -> None:
    from rock_msgs_py.pose_cdr import pose_cov_stamped_from_cdr
    from rock_msgs_py.pose_msgs import pose_cov_stamped_to_matrix

    rng = np.random.default_rng(11)
    for k, frame in enumerate(["slope", "", "s", "a_longer_frame_name"]):  # every padding of the doubles
        T = np.eye(4)
        T[:3, :3] = so3_exp(rng.normal(size=3))
        T[:3, 3] = rng.normal(size=3) * 10
        A = rng.normal(size=(6, 6))
        msg = matrix_to_pose_cov_stamped(T, A @ A.T, 1_700_000_000_123_456_789 + k, frame)
        stamp_ns, got_frame, T2, C2 = pose_cov_stamped_from_cdr(bytes(serialize_message(msg)))
        T1, C1 = pose_cov_stamped_to_matrix(msg)
        assert stamp_ns == 1_700_000_000_123_456_789 + k and got_frame == frame
        np.testing.assert_array_equal(T2, T1)
        np.testing.assert_array_equal(C2, C1)
    bad = matrix_to_pose_cov_stamped(np.eye(4), None, 0, "slope")
    bad.pose.pose.orientation.w = 2.0  # not a unit quaternion: pose_msgs refuses it, so must the CDR reader
    with pytest.raises(ConversionError, match="norm"):
        pose_cov_stamped_to_matrix(bad)
    with pytest.raises(ConversionError, match="norm"):
        pose_cov_stamped_from_cdr(bytes(serialize_message(bad)))
    nan_cov = matrix_to_pose_cov_stamped(np.eye(4), None, 0, "slope")
    nan_cov.pose.covariance[7] = float("nan")
    with pytest.raises(ConversionError):
        pose_cov_stamped_from_cdr(bytes(serialize_message(nan_cov)))
    with pytest.raises(ValueError):
        pose_cov_stamped_from_cdr(bytes(serialize_message(bad))[:100])  # truncated in the covariance


def test_status_levels_may_be_rosidl_byte_constants() -> None:
    st = [StatusCdr(DiagnosticStatus.WARN, "n", "m", "h", [("k", "v")]), StatusCdr(2, "n2", "", "", [])]
    msg = deserialize_message(diagnostic_array_cdr(5, st), DiagnosticArray)
    assert [s.level for s in msg.status] == [DiagnosticStatus.WARN, DiagnosticStatus.ERROR]
    with pytest.raises(ConversionError):
        diagnostic_array_cdr(5, [StatusCdr(256, "n", "", "", [])])
