"""``rockar calibrate camera-imu`` / ``imu-noise`` (issue 24 §2) on synthetic recordings with known calibrations
(the simulator's trajectory and IMU, in-process), and their failure cases."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from scipy.spatial.transform import Rotation

from rock_msgs_py import contract as C
from rock_msgs_py.pose_msgs import matrix_to_pose_cov_stamped, matrix_to_pose_stamped
from rock_sim.calib_scene import calibration_recording, excited_trajectory
from rock_sim.imu import ImuModel, ImuNoise, synthesize_imu
from rock_sim.trajectory import Keyframe, trajectory_from_keyframes
from rock_tracking.calib.camera_imu import estimate_camera_imu
from rock_tracking.calib.imu_noise import allan_noise, overlapping_adev
from rock_tracking.vio import VioConfig
from rock_tracking.vio.calibration import load_calibration, nominal_T_camera_imu
from rockar_tools.cli import main as rockar

NOMINAL = nominal_T_camera_imu("rear_camera_imu_as_screen")
LEVER = np.array([-0.06, 0.065, 0.045])  # 10 cm


def _true_T(deg: float, seed: int) -> np.ndarray:
    """The nominal mounting turned by ``deg`` about a seeded axis, with a 10 cm lever arm."""
    axis = np.random.default_rng([seed, 7]).normal(size=3)
    T = NOMINAL.copy()
    T[:3, :3] = Rotation.from_rotvec(np.deg2rad(deg) * axis / np.linalg.norm(axis)).as_matrix() @ NOMINAL[:3, :3]
    T[:3, 3] = LEVER
    return T


def _rot_err_deg(A: np.ndarray, B: np.ndarray) -> float:
    return float(np.rad2deg(Rotation.from_matrix(A[:3, :3] @ B[:3, :3].T).magnitude()))


@pytest.mark.parametrize(("deg", "offset_s", "seed"), [(1.0, -0.030, 0), (3.0, 0.0, 1), (5.0, 0.040, 2)])
def test_recovers_rotation_offset_lever_arm_and_gyro_bias(deg: float, offset_s: float, seed: int) -> None:
    T_true = _true_T(deg, seed)
    rec = calibration_recording(T_true, offset_s, seconds=40.0, seed=seed)
    res = estimate_camera_imu(
        rec.pose_stamps_s, rec.T_world_camera, rec.imu.t, rec.imu.gyro, rec.imu.accel, prior_T_camera_imu=NOMINAL
    )
    assert res.observed == {"rotation": True, "time_offset": True, "lever_arm": True}, res.warnings
    assert _rot_err_deg(res.T_camera_imu, T_true) <= 0.3
    assert abs(res.time_offset_s - offset_s) <= 0.001
    assert np.linalg.norm(res.T_camera_imu[:3, 3] - LEVER) <= 0.02
    bg = rec.imu.gyro_bias.mean(axis=0)
    assert np.all(np.abs(res.gyro_bias - bg) <= np.maximum(0.2 * np.abs(bg), 0.001))
    assert np.all(np.abs(res.accel_bias - rec.imu.accel_bias.mean(axis=0)) <= 0.05)


def test_unexcited_motion_keeps_the_prior_and_warns() -> None:
    """Slow, small motion: the lever arm (and a barely turning tablet's rotation) are not observable."""
    T_true = _true_T(3.0, 4)
    traj = excited_trajectory(40.0, 4, amplitude_deg=1.0, offset_m=0.02, hold_s=(2.0, 3.0))
    rec = calibration_recording(T_true, 0.01, seed=4, trajectory=traj, pose_noise_deg=0.05, pose_noise_m=0.002)
    res = estimate_camera_imu(
        rec.pose_stamps_s,
        rec.T_world_camera,
        rec.imu.t,
        rec.imu.gyro,
        rec.imu.accel,
        prior_T_camera_imu=NOMINAL,
        prior_time_offset_s=0.0,
    )
    assert not res.observed["lever_arm"]
    assert np.array_equal(res.T_camera_imu[:3, 3], NOMINAL[:3, 3])
    assert any("lever arm not observed" in w for w in res.warnings)
    if not res.observed["rotation"]:
        assert np.array_equal(res.T_camera_imu[:3, :3], NOMINAL[:3, :3])
    cal = res.calibration()
    assert cal.estimated["lever_arm"] is False and cal.extra["warnings"]


def _write_bag(path: Path, rec, imu: bool = True, edge: bool = True) -> None:
    from rock_tracking.bag import BagWriter

    base = 1_700_000_000_000_000_000
    with BagWriter(path) as w:
        if imu:
            from sensor_msgs.msg import Imu

            w.add_topic(C.TOPIC_IMU, "sensor_msgs/msg/Imu", C.QOS_IMU)
            for t, g, a in zip(rec.imu.t, rec.imu.gyro, rec.imu.accel):
                s = base + int(round(t * 1e9))
                m = Imu()
                m.header.stamp.sec, m.header.stamp.nanosec = divmod(s, 1_000_000_000)
                m.header.frame_id = "imu"
                m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = (float(v) for v in g)
                m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = (float(v) for v in a)
                w.write(C.TOPIC_IMU, serialize_message(m), s)
        if edge:
            w.add_topic(C.TOPIC_EDGE_POSE, "geometry_msgs/msg/PoseWithCovarianceStamped", C.QOS_RELIABLE)
        else:
            w.add_topic(C.TOPIC_GT_POSE, "geometry_msgs/msg/PoseStamped", C.QOS_RELIABLE)
        for k, (t, T) in enumerate(zip(rec.pose_stamps_s, rec.T_world_camera)):
            if edge and 300 <= k < 330:
                continue  # a tracking gap
            s = base + int(round(t * 1e9))
            msg = (
                matrix_to_pose_cov_stamped(T, np.eye(6) * 1e-6, s, "slope")
                if edge
                else matrix_to_pose_stamped(T, s, "slope")
            )
            w.write(C.TOPIC_EDGE_POSE if edge else C.TOPIC_GT_POSE, serialize_message(msg), s)


def test_cli_writes_a_calibration_the_vio_takes_and_refuses_a_bag_without_imu(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    T_true = _true_T(2.0, 5)
    rec = calibration_recording(T_true, 0.025, seconds=30.0, seed=5)
    _write_bag(tmp_path / "bag", rec)
    out = tmp_path / "tablet_calibration.yaml"
    assert rockar(["calibrate", "camera-imu", str(tmp_path / "bag"), "--out", str(out)]) == 0
    text = capsys.readouterr()
    assert "rock/edge/pose" in text.err and "excitation" in text.out
    cal = load_calibration(out)
    assert cal.T_camera_imu is not None and _rot_err_deg(cal.T_camera_imu, T_true) <= 0.3
    assert cal.camera_time_offset_s == pytest.approx(0.025, abs=0.001)
    assert cal.estimated == {"rotation": True, "time_offset": True, "lever_arm": True}
    cfg = VioConfig().with_calibration(cal)
    assert cfg.calibrated and cfg.camera_time_offset_s == cal.camera_time_offset_s
    # no IMU in the bag: a clear error naming the bag and the topic
    _write_bag(tmp_path / "no_imu", rec, imu=False, edge=False)
    assert rockar(["calibrate", "camera-imu", str(tmp_path / "no_imu"), "--out", str(tmp_path / "x.yaml")]) == 2
    err = capsys.readouterr().err
    assert "no_imu" in err and "no imu/data_raw messages" in err and not (tmp_path / "x.yaml").exists()


def _static(seconds: float, seed: int):
    traj = trajectory_from_keyframes(
        np.eye(4), [Keyframe(0.0), Keyframe(seconds)], sway_deg=0.0, sway_m=0.0, tremor_deg=0.0, tremor_m=0.0
    )
    return synthesize_imu(traj, ImuModel(), seed=seed)


def test_overlapping_adev_matches_the_definition_term_by_term() -> None:
    """The vectorised estimator against a plain loop over the IEEE 1554 sum (an oracle)."""
    rng = np.random.default_rng(3)
    y, rate = rng.normal(0.0, 0.02, 400), 100.0
    taus, devs = overlapping_adev(y, rate, np.array([0.01, 0.03, 0.05, 0.05, 1.0]))
    assert list(np.round(taus * rate)) == [1, 3, 5, 100]  # whole samples, duplicates dropped
    x = [0.0]
    for v in y:
        x.append(x[-1] + v / rate)
    for tau, dev in zip(taus, devs, strict=True):
        m, n = round(tau * rate), len(x)
        acc = sum((x[i + 2 * m] - 2 * x[i + m] + x[i]) ** 2 for i in range(n - 2 * m))
        assert dev == pytest.approx((acc / (2 * tau**2 * (n - 2 * m))) ** 0.5, rel=1e-9)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_allan_noise_densities_within_25_percent(seed: int) -> None:
    d = _static(120.0, seed)
    res = allan_noise(d.t, d.gyro, d.accel)
    nz = ImuNoise()
    assert res.gyro.noise_density == pytest.approx(nz.gyro_noise_density, rel=0.25)
    assert res.accel.noise_density == pytest.approx(nz.accel_noise_density, rel=0.25)
    assert any("random walk not observed" in w for w in res.warnings)  # 2 min cannot show it


def test_imu_noise_cli_updates_the_calibration_file_and_plots(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = _static(70.0, 3)

    class Rec:
        imu = d
        pose_stamps_s = np.zeros(0)
        T_world_camera = np.zeros((0, 4, 4))

    _write_bag(tmp_path / "static", Rec, edge=False)
    out = tmp_path / "cal.yaml"
    load_calibration("pkg://rock_tracking/config/calibration_sim.yaml").save(out)
    assert rockar(["calibrate", "imu-noise", str(tmp_path / "static"), "--out", str(out)]) == 0
    cal = load_calibration(out)
    assert cal.gyro_noise_density == pytest.approx(ImuNoise().gyro_noise_density, rel=0.25)
    assert cal.camera_time_offset_s == 0.012  # the other keys are kept
    assert (tmp_path / "cal_allan.png").read_bytes()[:4] == b"\x89PNG"
    # a moving tablet is refused
    moving = calibration_recording(NOMINAL, 0.0, seconds=70.0, seed=1)
    with pytest.raises(Exception, match="the tablet moved"):
        allan_noise(moving.imu.t, moving.imu.gyro, moving.imu.accel)
