"""Edge tracker end to end on short synthetic sequences (block scene, 320x240, seeded)."""

from __future__ import annotations

import numpy as np
import pytest

from rock_geometry.camera import PinholeCamera
from rock_geometry.errors import ConfigError, ConversionError
from rock_geometry.pose import invert, so3_exp, so3_log
from rock_sim.tracker_scene import BlockRenderer, block_scene, edge_contrast, look_at_wall
from rock_tracking.tracker import EdgeTracker, Measurement, SiteState, TrackerConfig, TrackerState, pose_delta

CAM = PinholeCamera(320, 240, np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]]), [-0.1, 0.02, 0, 0, 0])


def _setup(seed: int):
    sc = block_scene(seed)
    prominent = edge_contrast(sc) >= 15.0  # Pro-SP-like: only visually prominent edges
    return sc, BlockRenderer(sc), sc.template(CAM, kind="PRO_SP", edges=prominent)


def _perturbed(T: np.ndarray, rng: np.random.Generator, t_max: float, deg_max: float) -> np.ndarray:
    dt = rng.normal(size=3)
    dt *= rng.uniform(0.5, 1.0) * t_max / np.linalg.norm(dt)
    dw = rng.normal(size=3)
    dw *= np.deg2rad(rng.uniform(0.5, 1.0) * deg_max) / np.linalg.norm(dw)
    out = T.copy()
    out[:3, :3] = so3_exp(dw) @ T[:3, :3]
    out[:3, 3] += dt
    return out


@pytest.mark.parametrize("seed", [0, 1, 3])
def test_initialises_from_perturbed_pose_and_tracks_accurately(seed: int) -> None:
    sc, ren, tpl = _setup(seed)
    rng = np.random.default_rng(10 + seed)
    trk = EdgeTracker(tpl, CAM)
    assert trk.state == TrackerState.WAITING_FOR_INIT
    T0 = _perturbed(sc.T_slope_camera_init, rng, 0.3, 5.0)
    init_frame = None
    errs = []
    for i in range(32):
        T_true = T0.copy()
        T_true[:3, 3] += [0.01 * i, 0.0, 0.005 * i]  # slow sideways drift
        res = trk.process(ren.render(CAM, T_true, rng=rng), stamp_ns=i)
        if res.state == TrackerState.TRACKING:
            init_frame = i if init_frame is None else init_frame
            errs.append(pose_delta(res.T_slope_camera, T_true))
    assert init_frame is not None and init_frame < 30  # within 1 s at 30 fps
    assert len(errs) == 32 - init_frame  # never lost afterwards
    e = np.array(errs)
    dist = np.linalg.norm(sc.T_slope_camera_init[:3, 3] - [0, 0, 0])
    assert np.median(e[:, 0]) / dist < 0.005  # median translation error < 0.5 % of the distance
    assert np.median(e[:, 1]) < 0.3  # median rotation error < 0.3 deg


def test_lost_within_five_frames_when_looking_away_and_never_false_tracking() -> None:
    sc, ren, tpl = _setup(0)
    rng = np.random.default_rng(3)
    trk = EdgeTracker(tpl, CAM)
    for i in range(5):
        res = trk.process(ren.render(CAM, sc.T_slope_camera_init, rng=rng), i)
    assert res.state == TrackerState.TRACKING
    states = []
    for i in range(20):  # pan 6 deg per frame away from the rock, to 120 deg
        T = look_at_wall(0.0, 0.0, 6.0, yaw_deg=6.0 * (i + 1))
        states.append(trk.process(ren.render(CAM, T, rng=rng), 10 + i).state)
    first_lost = states.index(TrackerState.LOST)
    looking_away = 8  # from 48 deg of pan the target is outside the 56 deg field of view
    assert first_lost <= looking_away + 5
    assert all(s != TrackerState.TRACKING for s in states[first_lost:])


def test_reacquires_from_predicted_pose() -> None:
    _sc, ren, tpl = _setup(1)
    rng = np.random.default_rng(4)
    trk = EdgeTracker(tpl, CAM)
    T_far = look_at_wall(1.0, 0.5, 6.0)  # far from the predefined pose: would not init from it quickly
    pred = _perturbed(T_far, rng, 0.05, 1.0)
    got = None
    for i in range(10):
        res = trk.process(ren.render(CAM, T_far, rng=rng), i, predicted_T_slope_camera=pred)
        if res.state == TrackerState.TRACKING:
            got = res
            break
    assert got is not None
    assert pose_delta(got.T_slope_camera, T_far)[0] < 0.05


def test_result_fields_covariance_and_determinism() -> None:
    sc, ren, tpl = _setup(2)
    img = ren.render(CAM, sc.T_slope_camera_init, rng=np.random.default_rng(0))
    runs = []
    for _ in range(2):
        trk = EdgeTracker(tpl, CAM)
        runs.append([trk.process(img, k) for k in range(4)])
    a, b = runs[0][-1], runs[1][-1]
    np.testing.assert_array_equal(a.T_slope_camera, b.T_slope_camera)
    np.testing.assert_array_equal(a.site_states, b.site_states)
    assert a.state == TrackerState.TRACKING
    assert a.site_states.shape[0] == a.site_uv.shape[0]
    assert a.n_ok == np.count_nonzero(a.site_states == SiteState.OK)
    assert a.n_sites == np.count_nonzero(a.site_states <= SiteState.OUTLIER)
    assert abs(a.inlier_ratio - a.n_ok / a.n_sites) < 1e-12
    C = a.covariance
    np.testing.assert_allclose(C, C.T, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(C) > 0)
    # frontal view of a wall: sideways shift and pan (x <-> rot z), lift and tilt (z <-> rot x) are coupled
    d = np.sqrt(np.diag(C))
    rho = C / np.outer(d, d)
    assert abs(rho[0, 5]) > 0.9 and abs(rho[2, 3]) > 0.9
    assert abs(rho[1, 4]) < 0.5
    dbg = trk.draw_debug(img, a)
    assert dbg.shape == (240, 320, 3) and dbg.dtype == np.uint8


def test_covariance_bounds_the_scatter_over_noise() -> None:
    """Re-track one pose under 12 noise draws: the reported std per axis is not below the observed one."""
    sc, ren, tpl = _setup(2)
    trk = EdgeTracker(tpl, CAM)
    rows, covs = [], []
    for k in range(16):
        res = trk.process(ren.render(CAM, sc.T_slope_camera_init, rng=np.random.default_rng(100 + k)), k)
        if k >= 4:
            T = res.T_slope_camera
            rows.append(np.r_[T[:3, 3], so3_log(T[:3, :3] @ sc.T_slope_camera_init[:3, :3].T)])
            covs.append(res.covariance)
    emp = np.std(np.array(rows), axis=0)
    pred = np.sqrt(np.diag(np.mean(covs, axis=0)))
    assert np.all(emp <= 1.5 * pred), (emp, pred)
    assert np.all(pred < 0.05)  # but not absurdly loose (< 5 cm / 0.05 rad)


def test_bad_inputs_raise_named_errors() -> None:
    _sc, _ren, tpl = _setup(0)
    trk = EdgeTracker(tpl, CAM)
    with pytest.raises(ConfigError, match="640x480 but the camera model is 320x240"):
        trk.process(np.zeros((480, 640), np.uint8))
    with pytest.raises(ConversionError, match="shape"):
        trk.process(np.zeros((240, 320, 2), np.uint8))
    with pytest.raises(ConfigError, match="init_inlier_ratio"):
        TrackerConfig(init_inlier_ratio=0.4, tracking_inlier_ratio=0.5)
    with pytest.raises(ConfigError, match="unknown"):
        TrackerConfig.from_dict({"sample_stepp_px": 5})
    with pytest.raises(ConfigError, match="search_range_px"):
        TrackerConfig.from_dict({"search_range_px": 0})
    no_cam = dict(tpl, camera=None)
    with pytest.raises(ConfigError, match="no camera"):
        EdgeTracker(no_cam, None)


def test_waiting_state_guide_points_towards_initial_pose() -> None:
    sc, ren, tpl = _setup(0)
    trk = EdgeTracker(tpl, CAM)
    T = sc.T_slope_camera_init.copy()
    T[:3, 3] += [0.5, 0.0, 0.0]  # camera 0.5 m east (to its right) of the predefined pose
    res = trk.process(ren.render(CAM, T, rng=np.random.default_rng(1)), 0)
    res.T_slope_camera = T  # as if converged: the guide must say "move left"
    assert any("move left 0.5 m" in line for line in trk.guide_text(res))
    assert invert(trk.T_cs_init).shape == (4, 4)


class _Scripted:
    """Replaces EdgeTracker._measure: returns a scripted (pose offset, inlier ratio) per frame."""

    def __init__(self, trk: EdgeTracker, script: list[tuple[float, float]]):
        self.trk, self.script, self.starts = trk, list(script), []

    def __call__(self, levels, T_start, stages, extrapolate=True):
        dx, ratio = self.script.pop(0)
        self.starts.append(T_start.copy())
        T = T_start.copy()
        T[0, 3] += dx  # camera-frame x shift of T_camera_slope
        n = 100
        states = np.where(np.arange(n) < ratio * n, SiteState.OK, SiteState.NO_CONTRAST).astype(np.int8)
        return Measurement(T, np.eye(6) * 1e-6, ratio, n, int(ratio * n), 5, states, np.zeros((n, 2)), 0.3, True)


def test_state_machine_init_loss_jump_and_reanchoring() -> None:
    sc, _ren, tpl = _setup(0)
    trk = EdgeTracker(tpl, CAM, TrackerConfig(init_frames=3, lost_frames=3, max_jump_m=0.5))
    img = np.zeros((240, 320), np.uint8)
    script = [(0, 0.7), (0, 0.7), (0, 0.7), (0, 0.4), (0, 0.4), (0, 0.4), (0, 0.7), (0, 0.7), (0, 0.7), (1.0, 0.9)]
    fake = _Scripted(trk, script)
    trk._measure = fake  # type: ignore[method-assign]
    states = [trk.process(img, i).state for i in range(len(script))]
    W, T, L = TrackerState.WAITING_FOR_INIT, TrackerState.TRACKING, TrackerState.LOST
    assert states == [W, W, T, T, T, L, L, L, T, L]
    res_reason = trk.state
    assert res_reason == L
    # re-anchoring on a predicted pose: the next measurement starts from it
    pred = look_at_wall(1.0, 0.5, 6.0)
    fake.script = [(0, 0.2)]
    trk.process(img, 99, predicted_T_slope_camera=pred)
    np.testing.assert_allclose(invert(fake.starts[-1]), pred, atol=1e-12)
    # without predictions, reset_after_frames falls back to the predefined pose
    trk2 = EdgeTracker(tpl, CAM, TrackerConfig(reset_after_frames=2))
    f2 = _Scripted(trk2, [(0.3, 0.1), (0.3, 0.1), (0.0, 0.1)])
    trk2._measure = f2  # type: ignore[method-assign]
    for i in range(3):
        trk2.process(img, i)
    np.testing.assert_allclose(invert(f2.starts[2]), sc.T_slope_camera_init, atol=1e-12)
    assert not np.allclose(invert(f2.starts[1]), sc.T_slope_camera_init)  # it had moved before the reset


def test_line_pair_window_is_in_full_resolution_pixels(monkeypatch: pytest.MonkeyPatch) -> None:
    """The joint-trace pairing window halves with each pyramid level (a trace is half as wide there)."""
    import rock_tracking.tracker.tracker as tracker_mod

    seen: dict[int, set[float]] = {}
    real = tracker_mod.search_edges_nb

    def spy(src, *args):
        seen.setdefault(src.shape[1], set()).add(float(args[9]))  # line_pair_px
        return real(src, *args)

    monkeypatch.setattr(tracker_mod, "search_edges_nb", spy)
    sc, ren, tpl = _setup(0)
    trk = EdgeTracker(tpl, CAM, TrackerConfig(line_pair_px=6.0, init_pyramid_levels=3, min_level_width_px=40))
    trk.process(ren.render(CAM, sc.T_slope_camera_init, rng=np.random.default_rng(0)), stamp_ns=0)
    assert seen == {320: {6.0}, 160: {3.0}, 80: {1.5}}


def test_a_frame_without_visible_edges_builds_no_pyramid(monkeypatch: pytest.MonkeyPatch) -> None:
    """Turned away from the model, a tracking frame converts and pyramids nothing; facing it, it does, once."""
    import rock_tracking.tracker.tracker as tracker_mod

    calls: list[int] = []
    real = tracker_mod.gray_pyramid

    def spy(gray, levels, *args):
        calls.append(levels)
        return real(gray, levels, *args)

    monkeypatch.setattr(tracker_mod, "gray_pyramid", spy)
    sc, ren, tpl = _setup(0)
    trk = EdgeTracker(tpl, CAM)
    T0 = sc.T_slope_camera_init
    img = ren.render(CAM, T0, rng=np.random.default_rng(0))
    rgb = np.ascontiguousarray(np.stack([img] * 3, axis=2) if img.ndim == 2 else img[:, :, :3])
    T_away = T0.copy()
    T_away[:3, :3] = T0[:3, :3] @ so3_exp([0.0, np.pi, 0.0])
    trk.supervisor.track_from(T_away)
    res = trk.process(rgb, 0)
    assert res.n_sites == 0 and calls == []
    trk.supervisor.track_from(T0)
    res = trk.process(rgb, 1)
    assert res.n_sites > 20 and calls == [2]  # one pyramid for the frame's two tracking levels
    with pytest.raises(ConfigError, match="320x240"):  # a wrong size is still refused before any work
        trk.process(np.zeros((100, 120, 3), np.uint8), 2)


def test_an_edge_listed_per_face_is_searched_once_while_tracking_and_as_listed_while_acquiring() -> None:
    """A template listing every edge a second time, reversed (a Pro-SP template lists an edge shared by two of
    its faces once per face): while tracking, the tracker is the one of the template without the copies
    (the same sites and pose); while acquiring it samples the template's own list, each site twice."""
    _, ren, tpl = _setup(0)
    dup = {
        **tpl,
        "segments": np.concatenate([tpl["segments"], tpl["segments"][:, ::-1]]),
        "face_normals": np.concatenate([tpl["face_normals"], tpl["face_normals"][:, ::-1]]),
        "plane_ids": np.concatenate([tpl["plane_ids"], tpl["plane_ids"]]),
    }
    T0 = np.asarray(tpl["T_slope_camera_init"])
    img = ren.render(CAM, T0, rng=np.random.default_rng(0))
    once, twice = EdgeTracker(tpl, CAM), EdgeTracker(dup, CAM)
    assert twice.model.n_edges == once.model.n_edges and twice.model.listed is not None
    a, b = once.process(img, 0), twice.process(img, 0)  # WAITING_FOR_INIT: the acquisition stages
    assert a.n_sites > 20 and b.n_sites == 2 * a.n_sites
    for trk in (once, twice):
        trk.supervisor.track_from(T0)
    cache = twice._track_edges.occ_cache
    assert cache is not None
    rays = cache.rays
    a, b = once.process(img, 1), twice.process(img, 1)  # TRACKING: every edge once
    assert a.n_sites > 20 and b.n_sites == a.n_sites and b.n_ok == a.n_ok
    assert cache.rays == rays  # its occlusion cells came from the acquisition's casts: nothing recast
    np.testing.assert_allclose(b.T_slope_camera, a.T_slope_camera, atol=1e-12)
