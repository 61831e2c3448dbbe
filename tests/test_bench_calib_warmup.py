"""``rockar bench calibration``'s lock-only warm-up (issue 24): the rule it stops on and what it records."""

from __future__ import annotations

import numpy as np

from rock_geometry.camera import PinholeCamera
from rock_sim.imu import DEFAULT_CAMERA_TIME_OFFSET_S, ImuModel
from rock_tracking.vio.config import VioConfig
from rockar_tools.bench_calib import _warm_up

CAM = PinholeCamera(160, 120, np.array([[130.0, 0, 79.5], [0, 130.0, 59.5], [0, 0, 1]]), np.zeros(5))


def _T0() -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], float)
    T[:3, 3] = [0, -6, 1.7]
    return T


def test_oracle_warm_up_stops_on_the_rule_and_keeps_the_rotation_offset_stop() -> None:
    """From the production defaults on the sim tablet: with a lever-arm bound no motion reaches in 40 s the warm-up
    runs to its end (not converged), and records where the rotation and offset alone had converged, earlier, with
    its errors; a bound already met stops it at that same frame."""
    cfg = VioConfig(online_calibration=True, calib_lever_arm_converged_sigma_m=0.001, calib_converged_max_lock_s=1000.0)
    model, off = ImuModel(), DEFAULT_CAMERA_TIME_OFFSET_S
    wu = _warm_up(CAM, cfg, _T0(), model, off, 1, 40.0)
    assert not wu.vio.calibration_converged() and wu.lock_s > 35.0
    assert wu.rotation_offset is not None
    ro_cfg, ro_lock, ro_err = wu.rotation_offset
    assert 5.0 < ro_lock < wu.lock_s
    assert set(ro_err) == {"rot_deg", "lever_cm", "dt_ms", "lever_sigma_cm"} and ro_err["rot_deg"] < 0.5
    assert wu.errors["lever_sigma_cm"] < ro_err["lever_sigma_cm"]  # the lever arm is learnt on, slowly
    loose = VioConfig(online_calibration=True, calib_lever_arm_converged_sigma_m=0.5)
    wu2 = _warm_up(CAM, loose, _T0(), model, off, 1, 40.0)
    assert wu2.vio.calibration_converged() and wu2.lock_s == ro_lock
    assert wu2.config.T_camera_imu == ro_cfg.T_camera_imu
