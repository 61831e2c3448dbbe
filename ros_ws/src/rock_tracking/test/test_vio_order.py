"""EDGE-mode early publishing: :meth:`VioFallback.begin` gives the arbitrated pose before the KLT front end
runs, :meth:`VioFallback.finish` does the front end afterwards, and the results are those of the
front-end-first order (same poses, odometry, covariances, flags) on a seeded look-away replay with the
site mesh (ray-cast landmarks), including dark frames while the edge tracker is locked."""

from __future__ import annotations

import numpy as np
import pytest
from vio_support import small_look_away

from rock_sim.imu import sim_calibration
from rock_tracking.vio import VioConfig, VioFallback
from rock_tracking.vio.arbiter import EdgeObservation
from rock_tracking.vio.pipeline import FrontEndRate
from rock_tracking.vio.replay import OracleEdgeSource, ReplayFrame, replay

#: the simulated tablet's camera-IMU calibration, given explicitly (no production default)
SIM_CALIBRATION = sim_calibration()

DARK_FRAMES = range(40, 44)  # the target is in view (EDGE): the front end flags DARK after the pose is out


@pytest.fixture(scope="module")
def session():
    sess, frames, geometry = small_look_away(5)
    for i in DARK_FRAMES:
        f = frames[i]
        frames[i] = ReplayFrame(f.stamp_ns, (f.image // 12).astype(f.image.dtype), f.T_gt, f.in_view)
    return sess, frames, geometry


def _cfg() -> VioConfig:
    return VioConfig(
        process_scale=1.0, klt_window_px=15, feature_min_distance_px=8.0, none_after_s=15.0
    ).with_calibration(SIM_CALIBRATION)


def _replay(sess, frames, geometry, **kw):
    """``replay`` of the session with the oracle edge source (seed 5); ``kw``: replay's options."""
    imu = sess.imu()
    return replay(
        sess.camera,
        frames,
        sess.imu_stamps_ns(),
        imu.gyro,
        imu.accel,
        OracleEdgeSource(seed=5),
        _cfg(),
        geometry=geometry,
        **kw,
    )


def test_edge_first_order_gives_the_front_end_first_results(session) -> None:
    sess, frames, geometry = session
    ref = _replay(sess, frames, geometry, front_end_first=True)
    new = _replay(sess, frames, geometry, front_end_first=False)
    srcs = [r.source for r in ref]
    assert srcs.count("EDGE") > 100 and srcs.count("VIO") > 100 and any(r.relock for r in ref)
    assert all("DARK" in ref[i].flags and ref[i].source == "EDGE" for i in DARK_FRAMES)
    assert sum(1 for r in ref if r.pnp_inliers > 0) > 100  # the VIO path used the cast landmarks
    for a, b in zip(ref, new, strict=True):
        assert (a.source, a.relock, a.flags, a.edge_state) == (b.source, b.relock, b.flags, b.edge_state)
        assert (a.landmarks_in_view, a.pnp_inliers) == (b.landmarks_in_view, b.pnp_inliers)
        np.testing.assert_allclose(b.T_out, a.T_out, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.T_vio, a.T_vio, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.cov_out, a.cov_out, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(b.cov_vio, a.cov_vio, rtol=1e-9, atol=1e-15)
        assert (a.odom is None) == (b.odom is None)
        if a.odom is not None:
            np.testing.assert_allclose(b.odom, a.odom, rtol=0, atol=1e-9)
        if np.isfinite(a.jump_m):
            assert b.jump_m == pytest.approx(a.jump_m, abs=1e-9)
    # the odometry never jumps, also across the re-lock
    odo = np.array([r.odom[:3, 3] for r in new if r.odom is not None])
    assert np.max(np.linalg.norm(np.diff(odo, axis=0), axis=1)) < 0.05


def test_begin_publishes_edge_pose_before_the_front_end(session) -> None:
    """EDGE: begin() returns the final pose and odometry with the KLT not yet run; VIO: begin() returns None."""
    sess, frames, geometry = session
    imu = sess.imu()
    stamps, k = sess.imu_stamps_ns(), 0
    fb = VioFallback(sess.camera, _cfg(), geometry)
    oracle = OracleEdgeSource(seed=5)
    seen = {"EDGE": 0, "VIO": 0}
    for fr in frames[:200]:
        while k < len(stamps) and stamps[k] <= fr.stamp_ns:
            fb.add_imu(int(stamps[k]), imu.gyro[k], imu.accel[k])
            k += 1
        pred = fb.predict(fr.stamp_ns)
        obs = oracle(fr, fr.image, None if pred is None else pred[0])
        n_klt = fb.vio.frames
        early = fb.begin(fr.stamp_ns, obs)
        assert fb.vio.frames == n_klt  # begin() never runs the front end
        locked = obs.state == "TRACKING"
        assert (early is not None) == locked  # the oracle's poses always pass the consistency gate
        T_early = None if early is None else early.pose.T_slope_camera.copy()
        odom_early = None if early is None or early.odom is None else early.odom.copy()
        if early is not None:
            assert early.pose.source == "EDGE" and not early.frontend_done
            assert early.pose_ms <= early.ms + 1e-12
        out = fb.finish(fr.image)
        assert fb.vio.frames == n_klt + 1 and out.frontend_done
        seen[out.pose.source] = seen.get(out.pose.source, 0) + 1
        if early is not None:
            assert out is early and np.array_equal(out.pose.T_slope_camera, T_early)
            assert odom_early is not None and out.odom is not None and np.array_equal(out.odom, odom_early)
            assert out.stats.features > 0
    assert seen["EDGE"] > 50 and seen["VIO"] > 20
    with pytest.raises(RuntimeError, match="begin"):
        fb.finish(frames[0].image)


def test_inconsistent_edge_pose_waits_for_the_visual_update(session) -> None:
    """An edge pose the gate rejects is not an early EDGE pose: begin() returns None, the VIO decides."""
    sess, frames, geometry = session
    imu = sess.imu()
    stamps, k = sess.imu_stamps_ns(), 0
    fb = VioFallback(sess.camera, _cfg(), geometry)
    oracle = OracleEdgeSource(seed=5)
    out = None
    for i, fr in enumerate(frames[:40]):
        while k < len(stamps) and stamps[k] <= fr.stamp_ns:
            fb.add_imu(int(stamps[k]), imu.gyro[k], imu.accel[k])
            k += 1
        pred = fb.predict(fr.stamp_ns)
        obs = oracle(fr, fr.image, None if pred is None else pred[0])
        if i == 39:
            assert obs.state == "TRACKING" and obs.T_slope_camera is not None
            T = obs.T_slope_camera.copy()
            T[:3, 3] += [0.5, 0.0, 0.0]  # 0.5 m off: the tracker locked onto the wrong edges
            obs = EdgeObservation("TRACKING", T, obs.covariance)
            assert fb.begin(fr.stamp_ns, obs) is None
            out = fb.finish(fr.image)
        else:
            out = fb.process(fr.image, fr.stamp_ns, obs)
    assert out is not None and "EDGE_INCONSISTENT" in out.pose.flags and out.pose.source == "VIO"


def test_pose_only_frames_when_the_node_falls_behind(session) -> None:
    """Every third frame gets no front end (the node was busy): in EDGE mode it still gets its arbitrated
    pose (that of a full pass up to the same point), in VIO mode none; the VIO keeps running across the gaps
    and still hands back and re-locks."""
    sess, frames, geometry = session
    imu = sess.imu()
    stamps, k = sess.imu_stamps_ns(), 0
    fb = VioFallback(sess.camera, _cfg(), geometry)
    oracle = OracleEdgeSource(seed=5)
    got = {"pose_only": 0, "dropped": 0}
    srcs = []
    for i, fr in enumerate(frames):
        while k < len(stamps) and stamps[k] <= fr.stamp_ns:
            fb.add_imu(int(stamps[k]), imu.gyro[k], imu.accel[k])
            k += 1
        pred = fb.predict(fr.stamp_ns)
        obs = oracle(fr, fr.image, None if pred is None else pred[0])
        if i % 3 == 2 and i > 10:
            n_klt = fb.vio.frames
            out = fb.pose_only(fr.stamp_ns, obs)
            assert fb.vio.frames == n_klt  # no front end
            if out is None:
                assert obs.state != "TRACKING" or fb.arbiter.source != "EDGE" or not fb.vio.initialised
                got["dropped"] += 1
                continue
            got["pose_only"] += 1
            assert out.frontend_done and out.pose.source == "EDGE"
            assert np.all(np.isfinite(out.pose.T_slope_camera))
            assert np.linalg.norm(out.pose.T_slope_camera[:3, 3] - fr.T_gt[:3, 3]) < 0.1
            srcs.append("EDGE")
            continue
        out = fb.process(fr.image, fr.stamp_ns, obs)
        srcs.append(out.pose.source)
        if out.pose.source == "VIO":
            assert np.linalg.norm(out.pose.T_slope_camera[:3, 3] - fr.T_gt[:3, 3]) < 0.5
    assert got["pose_only"] > 30 and got["dropped"] > 30
    first_vio = srcs.index("VIO")
    assert "EDGE" in srcs[:first_vio] and "EDGE" in srcs[first_vio:]  # EDGE -> VIO -> EDGE across the gaps


def _run_edge_front_end_every(session, every: int) -> tuple[list[str], list[float]]:
    """The node's EDGE-mode rate limit on the core: while EDGE holds, the front end runs on one locked frame
    in ``every`` (:meth:`VioFallback.skip_front_end` on the others; never on the first after a VIO one).
    Returns the sources and the VIO-mode position errors [m]."""
    sess, frames, geometry = session
    imu = sess.imu()
    stamps, k = sess.imu_stamps_ns(), 0
    fb = VioFallback(sess.camera, _cfg(), geometry)
    oracle = OracleEdgeSource(seed=5)
    srcs, errs, since = [], [], 0
    for fr in frames:
        while k < len(stamps) and stamps[k] <= fr.stamp_ns:
            fb.add_imu(int(stamps[k]), imu.gyro[k], imu.accel[k])
            k += 1
        pred = fb.predict(fr.stamp_ns)
        obs = oracle(fr, fr.image, None if pred is None else pred[0])
        was_edge = fb.arbiter.source == "EDGE"
        early = fb.begin(fr.stamp_ns, obs)
        if early is not None and was_edge and since < every - 1:
            n_klt = fb.vio.frames
            fb.skip_front_end()
            assert fb.vio.frames == n_klt and early.frontend_done
            since += 1
            out = early
        else:
            out = fb.finish(fr.image)
            since = 0
        srcs.append(out.pose.source)
        if out.pose.source == "VIO":
            errs.append(float(np.linalg.norm(out.pose.T_slope_camera[:3, 3] - fr.T_gt[:3, 3])))
    return srcs, errs


def test_edge_mode_front_end_at_half_rate_keeps_the_fallback(session) -> None:
    """vio_fallback's ``edge_frontend_max_hz``: with the front end on every other locked frame the VIO still
    takes over at the loss, stays as close to the truth as with every frame, and hands back (EDGE -> VIO ->
    EDGE); skip_front_end() is refused when begin() gave no EDGE pose."""
    full_src, full_err = _run_edge_front_end_every(session, 1)
    half_src, half_err = _run_edge_front_end_every(session, 2)
    for srcs in (full_src, half_src):
        first_vio = srcs.index("VIO")
        assert "EDGE" in srcs[:first_vio] and "EDGE" in srcs[first_vio:]
    assert len(half_err) > 50
    assert np.median(half_err) <= 1.5 * np.median(full_err) + 0.02, (np.median(half_err), np.median(full_err))
    assert max(half_err) < 0.5
    sess, _, geometry = session
    with pytest.raises(RuntimeError, match="begin"):
        VioFallback(sess.camera, _cfg(), geometry).skip_front_end()


def test_front_end_rate_rule_and_replay_follow_the_node(session) -> None:
    """FrontEndRate (the node's edge_frontend_max_hz): at 15 Hz on 30 Hz frames the locked frames alternate,
    the first frame after a VIO one always runs; replay(edge_frontend_max_hz=15) gives the poses of the
    every-other-locked-frame loop above."""
    rate = FrontEndRate(15.0)
    period = 33_333_333
    assert not rate.skip(0, True)  # nothing ran yet
    rate.ran(0)
    assert rate.skip(period, True) and not rate.skip(period, False) and not rate.skip(2 * period, True)
    rate.reset()
    assert not rate.skip(period, True)
    assert not FrontEndRate(0.0).skip(period, True)
    sess, frames, geometry = session
    recs = _replay(sess, frames, geometry, edge_frontend_max_hz=15.0)
    half_src, half_err = _run_edge_front_end_every(session, 2)
    assert [r.source for r in recs] == half_src
    errs = [float(np.linalg.norm(r.T_out[:3, 3] - r.T_gt[:3, 3])) for r in recs if r.source == "VIO"]
    np.testing.assert_allclose(errs, half_err, rtol=0, atol=1e-12)
