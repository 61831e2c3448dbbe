"""Tracker supervisor (init / tracking / lost) on scripted measurements: no image, no camera."""

from __future__ import annotations

import numpy as np

from rock_geometry.pose import invert, se3_exp
from rock_msgs_py.contract import TrackerState
from rock_tracking.tracker import Measurement, TrackerConfig, TrackerSupervisor

W, T, L = TrackerState.WAITING_FOR_INIT, TrackerState.TRACKING, TrackerState.LOST
T_INIT = se3_exp([0.1, -0.2, 5.0, 0.01, 0.02, 0.0])  # T_camera_slope of the predefined pose


def _m(T_cs: np.ndarray, ratio: float, fit_ok: bool = True) -> Measurement:
    n = 100
    states = (np.arange(n) >= ratio * n).astype(np.int8)
    return Measurement(T_cs, np.eye(6), ratio, n, int(ratio * n), 4, states, np.zeros((n, 2)), 0.3, fit_ok)


def _run(sup: TrackerSupervisor, script: list[tuple[float, float, bool]]) -> list[TrackerState]:
    """Each step moves the planned start by dx [m] (camera x) and reports the given ratio and fit flag."""
    out = []
    for dx, ratio, ok in script:
        plan = sup.plan()
        T_meas = se3_exp([dx, 0, 0, 0, 0, 0]) @ plan.T_start
        out.append(sup.update(plan, _m(T_meas, ratio, ok)).state)
    return out


def test_init_needs_consecutive_good_frames_and_a_good_fit() -> None:
    sup = TrackerSupervisor(TrackerConfig(init_frames=3), T_INIT)
    assert sup.state == W
    ok = (0.0, 0.8, True)
    assert _run(sup, [ok, ok, (0.0, 0.55, True), ok, ok, (0.0, 0.9, False), ok, ok, ok]) == [W] * 8 + [T]


def test_lost_after_lost_frames_low_ratio_and_at_once_on_a_jump() -> None:
    cfg = TrackerConfig(init_frames=1, lost_frames=3, max_jump_m=0.5)
    sup = TrackerSupervisor(cfg, T_INIT)
    low = (0.0, 0.3, True)
    assert _run(sup, [(0.0, 0.8, True), low, low, (0.0, 0.7, True), low, low, low]) == [T, T, T, T, T, T, L]
    sup2 = TrackerSupervisor(cfg, T_INIT)
    _run(sup2, [(0.0, 0.8, True)])
    plan = sup2.plan()
    v = sup2.update(plan, _m(se3_exp([0.8, 0, 0, 0, 0, 0]) @ plan.T_start, 0.95))
    assert v.state == L and "pose jump" in v.reason
    np.testing.assert_array_equal(v.T_camera_slope, plan.T_start)  # the implausible estimate is not reported


def test_tracking_follows_the_measurement_and_constant_velocity_extrapolates() -> None:
    sup = TrackerSupervisor(TrackerConfig(init_frames=1, motion_model="constant_velocity"), T_INIT)
    step = se3_exp([0.01, 0, 0, 0, 0.001, 0])
    plan = sup.plan()
    sup.update(plan, _m(T_INIT, 0.9))
    T1 = step @ T_INIT
    sup.update(sup.plan(), _m(T1, 0.9))
    np.testing.assert_allclose(sup.plan().T_start, T1 @ invert(T_INIT) @ T1, atol=1e-12)
    assert sup.plan().tracking


def test_constant_velocity_accepts_the_trackers_slightly_non_orthonormal_poses() -> None:
    """The tracker's poses inherit a rotation that is orthonormal to ~1e-5 only (e.g. a template's rounded
    predefined pose): the motion model must not reject them (it raised ConversionError from invert)."""
    sup = TrackerSupervisor(TrackerConfig(init_frames=1, motion_model="constant_velocity"), T_INIT)
    skew = T_INIT.copy()
    skew[:3, :3] *= 1.0 + 2e-5  # |R^T R - I| = 4e-5, beyond invert()'s 1e-5 check
    sup.update(sup.plan(), _m(skew, 0.9))
    T1 = se3_exp([0.01, 0, 0, 0, 0.001, 0]) @ skew
    sup.update(sup.plan(), _m(T1, 0.9))
    rigid_inv = np.eye(4)
    rigid_inv[:3, :3] = skew[:3, :3].T
    rigid_inv[:3, 3] = -skew[:3, :3].T @ skew[:3, 3]
    np.testing.assert_allclose(sup.plan().T_start, T1 @ rigid_inv @ T1, atol=1e-12)


def test_prediction_reanchors_alternating_with_the_predefined_pose() -> None:
    sup = TrackerSupervisor(TrackerConfig(), T_INIT)
    pred = se3_exp([1.0, 0.5, 6.0, 0, 0.1, 0])
    p1 = sup.plan(pred)
    assert not p1.tracking
    np.testing.assert_allclose(p1.T_start, pred)
    sup.update(p1, _m(p1.T_start, 0.1))
    p2 = sup.plan(pred)  # second attempt: the predefined pose
    np.testing.assert_allclose(p2.T_start, T_INIT)


def test_estimate_drifting_from_the_anchor_is_reset_and_gives_up_after_reset_after_frames() -> None:
    sup = TrackerSupervisor(TrackerConfig(init_max_deviation_m=0.2, reset_after_frames=3), T_INIT)
    p = sup.plan()
    sup.update(p, _m(se3_exp([0.5, 0, 0, 0, 0, 0]) @ p.T_start, 0.7))  # too far from the anchor
    np.testing.assert_allclose(sup.plan().T_start, T_INIT)
    p = sup.plan()
    sup.update(p, _m(se3_exp([0.1, 0, 0, 0, 0, 0]) @ p.T_start, 0.3))  # near: followed
    assert not np.allclose(sup.plan().T_start, T_INIT)
    p = sup.plan()
    sup.update(p, _m(se3_exp([0.05, 0, 0, 0, 0, 0]) @ p.T_start, 0.3))  # third frame: back to the anchor
    np.testing.assert_allclose(sup.plan().T_start, T_INIT)


def test_states_are_the_wire_strings() -> None:
    assert [str(s) for s in TrackerState] == ["WAITING_FOR_INIT", "TRACKING", "LOST"]
    assert TrackerState("TRACKING") is T and T == "TRACKING"
