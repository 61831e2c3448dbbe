"""Issue 24 A: no simulator value is a VIO production default; calibration files are read, checked, applied."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from rock_geometry.errors import ConfigError
from rock_msgs_py.paramspec import specs_of
from rock_sim.imu import DEFAULT_CAMERA_TIME_OFFSET_S, DEFAULT_T_CAMERA_IMU, ImuNoise, sim_calibration
from rock_tracking.vio import VioConfig
from rock_tracking.vio.calibration import (
    NOMINAL_MOUNTINGS,
    CameraImuCalibration,
    describe_mounting,
    load_calibration,
    nominal_T_camera_imu,
)

CONFIG = Path(__file__).resolve().parents[1] / "config"


def test_production_defaults_are_the_named_nominal_mounting_not_the_simulator() -> None:
    cfg = VioConfig()
    T = cfg.T_camera_imu_matrix
    assert not np.allclose(T, DEFAULT_T_CAMERA_IMU)
    assert np.array_equal(T, nominal_T_camera_imu("rear_camera_imu_as_screen"))
    assert cfg.camera_time_offset_s == 0.0 != DEFAULT_CAMERA_TIME_OFFSET_S
    assert not cfg.calibrated
    assert cfg.calibration_label == "uncalibrated: nominal mounting rear_camera_imu_as_screen"
    sim = ImuNoise()
    assert cfg.gyro_noise_density != sim.gyro_noise_density and cfg.accel_noise_density != sim.accel_noise_density
    # every preset is a proper rotation without a lever arm
    for name, M in NOMINAL_MOUNTINGS.items():
        assert np.allclose(M[:3, :3] @ M[:3, :3].T, np.eye(3)) and np.isclose(np.linalg.det(M[:3, :3]), 1.0), name
        assert describe_mounting(M) == name
    assert describe_mounting(DEFAULT_T_CAMERA_IMU) == "custom"
    with pytest.raises(ConfigError, match="unknown nominal mounting 'upside'"):
        nominal_T_camera_imu("upside")


def test_node_yaml_mirrors_the_production_defaults() -> None:
    params = yaml.safe_load((CONFIG / "vio_fallback.yaml").read_text())["vio_fallback"]["ros__parameters"]
    cfg = VioConfig()
    for name in (s.name for s in specs_of(VioConfig)):
        value = params[name]
        value = float(value) if isinstance(value, str) else value  # PyYAML reads 2e-05 as a string, ROS does not
        assert value == pytest.approx(getattr(cfg, name)), name
    assert params["calibration_file"] == ""


def test_sim_calibration_file_is_the_simulator_and_applies(tmp_path: Path) -> None:
    cal = load_calibration("pkg://rock_tracking/config/calibration_sim.yaml")
    ref = sim_calibration()
    assert cal.T_camera_imu is not None and np.allclose(cal.T_camera_imu, DEFAULT_T_CAMERA_IMU, atol=1e-12)
    assert cal.camera_time_offset_s == DEFAULT_CAMERA_TIME_OFFSET_S
    assert cal.to_dict() == ref.to_dict()
    cfg = VioConfig(none_after_s=3.0).with_calibration(cal)
    assert cfg.calibrated and cfg.calibration_label == "calibrated" and cfg.none_after_s == 3.0
    assert np.allclose(cfg.T_camera_imu_matrix, DEFAULT_T_CAMERA_IMU)
    assert cfg.gyro_noise_density == ImuNoise().gyro_noise_density
    # round trip; a partial file keeps the other values
    path = tmp_path / "c.yaml"
    CameraImuCalibration(camera_time_offset_s=-0.02, estimated={"time_offset": True}).save(path)
    part = VioConfig().with_calibration(load_calibration(path))
    assert part.camera_time_offset_s == -0.02 and np.array_equal(part.T_camera_imu, VioConfig().T_camera_imu)


@pytest.mark.parametrize(
    ("content", "match"),
    [
        ("rockar_calibration: 1\nT_camera_imu: [1, 2, 3]\n", "16 finite numbers"),
        ("rockar_calibration: 1\nT_camera_imu: [2,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1]\n", "not orthonormal"),
        ("rockar_calibration: 1\ncamera_time_offset_s: 3\n", r"outside \[-0.5, 0.5\]"),
        ("rockar_calibration: 1\ngyro_noise_density: -1\n", "gyro_noise_density"),
        ("rockar_calibration: 1\nlever: 3\n", "unknown keys \\['lever'\\]"),
        ("T_camera_imu: []\n", "rockar_calibration: None"),
        ("- 1\n", "YAML mapping"),
    ],
)
def test_bad_calibration_files_name_the_file_and_the_key(tmp_path: Path, content: str, match: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(content)
    with pytest.raises(ConfigError, match=match) as info:
        load_calibration(path)
    assert str(path) in str(info.value)


def test_missing_calibration_file_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist; write it with rockar calibrate camera-imu"):
        load_calibration(tmp_path / "none.yaml")
