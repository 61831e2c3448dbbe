"""``rockar bench calibration --json PATH``: calibration accuracy on synthetic data with a known truth (issue 24).

- ``cam_fx_err_pct`` / ``cam_pp_err_px``: ``rockar calibrate camera``'s core on 30-view board videos rendered
  through a known plumb_bob camera (:mod:`.synthetic`, blur + noise), the worst over ``--cam-seeds``
  (fx and fy; cx and cy);
- ``imu_rot_err_deg`` / ``imu_dt_err_ms``: ``rockar calibrate camera-imu``'s core on 40 s recordings with the
  IMU turned 1 / 3 / 5 deg from the nominal mounting, offsets -30 / 0 / +40 ms and a 10 cm lever arm, the
  worst over ``--imu-seeds``; also the lever-arm error and the Allan noise-density error;
- ``vio_drift_10s_pct_uncalibrated_start``: the VIO fallback's 10 s look-away drift (as ``rockar bench vio``,
  :mod:`rock_tracking.vio.metrics`) started with no calibration (production defaults: the nominal mounting,
  zero time offset, nominal noise densities) on the simulator's tablet *with online refinement* of the
  camera–IMU rotation, time offset and lever arm (``online_calibration``), **after the refinement has converged
  in lock**: a lock-only warm-up on a look-around trajectory of the same tablet runs from the production defaults
  until :meth:`~rock_tracking.vio.estimator.VisualInertialOdometry.calibration_converged` (rotation / offset
  1-sigma at a calibration file's 0.5 deg / 2 ms and the lever arm's at ``calib_lever_arm_converged_sigma_m``, or
  ``calib_converged_max_lock_s`` of lock; ``--lever-arm-sigma-m``; at most ``--warmup-max-s``), then the
  look-away session starts from
  :meth:`~rock_tracking.vio.estimator.VisualInertialOdometry.refined_config` (the refined values with their
  posterior 1-sigmas as priors; pose, velocity and biases are learnt again).  Median over ``--seeds``, ``_max``
  the worst seed, ``vio_uncalibrated_lock_s`` the lock time the refinement needed, ``vio_warmup_calib_*`` the
  refined calibration's errors at the stop (medians; per seed in ``vio_warmup_per_seed``);
  ``..._first_lock``: the same from the production defaults with no warm-up (the session's ~3.4 s of lock,
  1.5 s of it a still hold: the rotation is not observable yet, see docs/CALIBRATION.md);
  on the same frames: ``vio_drift_10s_pct_calibrated`` (the sim calibration given, refinement off, as
  ``rockar bench vio``).
- **Warm-up edge source** (``--warmup-edge``, default ``both``): the keys above come from a warm-up on the *real
  edge tracker* running on rendered 640x480 frames (re-acquiring from the VIO's prediction, the front end at the
  node's EDGE-mode rate), as the field does; the same warm-up on the oracle's edge poses (no frames rendered: the
  set-up of the files before 24 Dec 21:00) gives the keys ending in ``_oracle_warmup``.  With the lever arm in the
  rule, the sessions from the same warm-ups stopped where the rotation and offset alone had converged give the keys
  ending in ``_rotation_offset_rule`` (``--no-compare-rules`` skips them).
- **Session edge source** (``--edge``, default ``both``): the keys above come from the *real edge tracker* on
  640x480 frames (``--tracker-scale``) with the node's EDGE-mode front-end rate, as ``rockar bench vio`` and the
  field run it; the same cases with the oracle edge (ground truth + white noise, 3 mm / 0.05 deg, half resolution,
  ``--scale``, every frame's front end: the set-up of the files before 24 Dec 17:00), from the oracle's warm-up,
  give the keys ending in ``_oracle``, and on ``--ablation-seeds`` also ``..._calibrated_online_oracle``,
  ``..._no_refinement_oracle`` (the nominal mounting as it is) and, on a tablet whose IMU is turned 5 deg with a
  +40 ms offset and a 10 cm lever arm, ``..._5deg_40ms_oracle`` (warm-up and refinement) and
  ``..._5deg_40ms_no_refinement_oracle``.
  Frames are rendered up to ``--render-s`` (the 10 s horizon after the loss at ~3.4 s).  ``--jobs`` runs the seeds
  in parallel processes (same figures).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import multiprocessing
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from rock_geometry.camera import PinholeCamera
from rock_msgs_py.contract import POSE_SOURCE_EDGE, TrackerState
from rock_sim.calib_scene import TRUE_K, BoardRenderer, board_poses, calibration_recording
from rock_sim.imu import ImuModel, ImuNoise, sim_calibration, synthesize_imu
from rock_sim.trajectory import Keyframe, make_trajectory, trajectory_from_keyframes
from rock_tracking.calib.camera import BoardDetector, BoardSpec, ViewCollector, calibrate_views
from rock_tracking.calib.camera_imu import estimate_camera_imu
from rock_tracking.calib.imu_noise import allan_noise
from rock_tracking.tracker import EdgeTracker
from rock_tracking.vio.calibration import nominal_T_camera_imu
from rock_tracking.vio.config import VioConfig
from rock_tracking.vio.estimator import VisualInertialOdometry
from rock_tracking.vio.geometry import SiteGeometry
from rock_tracking.vio.metrics import summarise
from rock_tracking.vio.pipeline import EDGE_FRONTEND_MAX_HZ, FrontEndRate, VioFallback
from rock_tracking.vio.replay import (
    EdgeSource,
    OracleEdgeSource,
    ReplayFrame,
    TrackerEdgeSource,
    render_session,
    replay,
)
from rockar_tools import benchutil
from rockar_tools.bench_vio import _session, _site

AIMS = {
    "cam_fx_err_pct": "<= 0.3 %",
    "cam_pp_err_px": "<= 1 px",
    "imu_rot_err_deg": "<= 0.3 deg",
    "imu_dt_err_ms": "<= 1 ms",
    "vio_drift_10s_pct_uncalibrated_start": "<= 2.5 % (online refinement from no calibration, real edge tracker,"
    " median of seeds 0-4)",
    "vio_drift_10s_pct_uncalibrated_start_max": "<= 2.5 % (every seed 0-4, real edge tracker)",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    benchutil.add_json_argument(parser)
    parser.add_argument("--cam-seeds", default="0,1,2", help="board video seeds")
    parser.add_argument("--imu-seeds", default="0,1,2", help="camera-IMU recording seeds (x 3 rotations / offsets)")
    parser.add_argument("--seeds", default="0,1,2,3,4", help="VIO look-away session seeds")
    parser.add_argument(
        "--ablation-seeds",
        default="0",
        help="of those, the seeds that also run the comparison cases (calibrated online, no refinement, 5 deg / 40 ms)",
    )
    parser.add_argument("--seconds", type=float, default=24.0, help="look-away session length [s] (24: ~10 s away)")
    parser.add_argument("--scale", type=float, default=0.5, help="image scale of the oracle-edge runs (1 = 640x480)")
    parser.add_argument(
        "--edge",
        choices=("both", "tracker", "oracle"),
        default="both",
        help="edge side of the VIO runs: the real edge tracker (as `rockar bench vio`; gives the keys), the oracle"
        " (ground truth + noise; with both, its keys end in _oracle and the ablation cases run on it)",
    )
    parser.add_argument(
        "--tracker-scale",
        type=float,
        default=1.0,
        help="image scale of the real-tracker runs (1 = 640x480, as the field)",
    )
    parser.add_argument("--site-seed", type=int, default=7, help="seed of the synthetic site")
    parser.add_argument("--no-vio", action="store_true", help="skip the (slow) VIO runs")
    parser.add_argument(
        "--window-size",
        type=int,
        default=None,
        help="the VIO's out-of-view sliding window (its window_size: clones, 0 = off; default the parameter's)",
    )
    parser.add_argument(
        "--warmup-max-s", type=float, default=60.0, help="longest lock-only warm-up of the uncalibrated runs [s]"
    )
    parser.add_argument(
        "--warmup-edge",
        choices=("both", "tracker", "oracle"),
        default="both",
        help="edge side of the warm-up of the real-tracker sessions: the real edge tracker on rendered 640x480 frames"
        " (as the field; gives the keys), the oracle's poses with no frames (with both, its keys end in"
        " _oracle_warmup); the oracle-edge sessions always start from the oracle's warm-up",
    )
    parser.add_argument(
        "--lever-arm-sigma-m",
        type=float,
        default=None,
        help="the warm-up's convergence rule: the VIO's calib_lever_arm_converged_sigma_m (0 = rotation and offset"
        " only; default the parameter's)",
    )
    parser.add_argument(
        "--no-compare-rules",
        dest="compare_rules",
        action="store_false",
        help="do not also run the real-tracker sessions from the warm-ups stopped at the rotation+offset rule"
        " (keys ending in _rotation_offset_rule)",
    )
    parser.add_argument(
        "--jobs", type=int, default=1, help="run the VIO seeds in this many processes (the figures do not change)"
    )
    parser.add_argument(
        "--uncalibrated-only",
        action="store_true",
        help="diagnosis: run only the sessions from the warm-ups (no calibrated or first-lock case)",
    )
    parser.add_argument(
        "--render-s", type=float, default=14.0, help="render the look-away frames up to this time [s] (0 = all)"
    )


def _camera(seeds: list[int]) -> dict[str, Any]:
    spec = BoardSpec()
    ren, det = BoardRenderer(spec), BoardDetector(spec)
    fx, pp, rms = [], [], []
    for seed in seeds:
        rng = np.random.default_rng([seed, 1])
        col = ViewCollector(640, 480)
        for R, t in board_poses(spec, 30, seed):
            col.add(det(ren.render(R, t, rng)))
        res = calibrate_views(col)
        cam = res.camera
        fx.append(100 * max(abs(cam.fx / TRUE_K[0, 0] - 1), abs(cam.fy / TRUE_K[1, 1] - 1)))
        pp.append(max(abs(cam.cx - TRUE_K[0, 2]), abs(cam.cy - TRUE_K[1, 2])))
        rms.append(res.rms_px)
        print(f"camera seed {seed}: fx/fy err {fx[-1]:.3f} %, pp err {pp[-1]:.3f} px, RMS {rms[-1]:.3f} px")
    return {"cam_fx_err_pct": max(fx), "cam_pp_err_px": max(pp), "cam_rms_px_median": float(np.median(rms))}


def _camera_imu(seeds: list[int]) -> dict[str, Any]:
    from rock_sim.imu import ImuModel, synthesize_imu

    N = nominal_T_camera_imu()
    rot, dt, lev, bg = [], [], [], []
    for seed in seeds:
        for j, (deg, off) in enumerate([(1.0, -0.030), (3.0, 0.0), (5.0, 0.040)]):
            axis = np.random.default_rng([seed, j, 9]).normal(size=3)
            T = N.copy()
            T[:3, :3] = Rotation.from_rotvec(np.deg2rad(deg) * axis / np.linalg.norm(axis)).as_matrix() @ N[:3, :3]
            T[:3, 3] = [-0.06, 0.065, 0.045]
            rec = calibration_recording(T, off, seconds=40.0, seed=100 * seed + j)
            r = estimate_camera_imu(
                rec.pose_stamps_s, rec.T_world_camera, rec.imu.t, rec.imu.gyro, rec.imu.accel, prior_T_camera_imu=N
            )
            rot.append(float(np.rad2deg(Rotation.from_matrix(r.T_camera_imu[:3, :3] @ T[:3, :3].T).magnitude())))
            dt.append(abs(r.time_offset_s - off) * 1e3)
            lev.append(float(np.linalg.norm(r.T_camera_imu[:3, 3] - T[:3, 3])) * 100)
            b = rec.imu.gyro_bias.mean(axis=0)
            bg.append(float(np.max(np.abs(r.gyro_bias - b))))
            print(
                f"camera-imu seed {seed} {deg:g} deg {off * 1e3:+.0f} ms: rot {rot[-1]:.3f} deg, dt {dt[-1]:.3f} "
                f"ms, lever {lev[-1]:.2f} cm, gyro bias {bg[-1]:.5f} rad/s"
            )
    nd = []
    for seed in seeds:
        traj = trajectory_from_keyframes(
            np.eye(4), [Keyframe(0.0), Keyframe(120.0)], sway_deg=0.0, sway_m=0.0, tremor_deg=0.0, tremor_m=0.0
        )
        d = synthesize_imu(traj, ImuModel(), seed=seed)
        a = allan_noise(d.t, d.gyro, d.accel)
        nz = ImuNoise()
        nd.append(
            100
            * max(
                abs(a.gyro.noise_density / nz.gyro_noise_density - 1),
                abs(a.accel.noise_density / nz.accel_noise_density - 1),
            )
        )
    return {
        "imu_rot_err_deg": max(rot),
        "imu_dt_err_ms": max(dt),
        "imu_lever_err_cm": max(lev),
        "imu_gyro_bias_err_rad_s": max(bg),
        "imu_noise_density_err_pct": max(nd),
    }


@dataclasses.dataclass
class WarmUp:
    """A warm-up's result: the refined configuration, the lock time [s], the refined calibration's errors
    (:func:`_calib_errors`) and the VIO at the stop; ``rotation_offset``: the same three at the first frame where
    the rotation and the time offset had converged (the rule before the lever arm was part of it; None if never)."""

    config: VioConfig
    lock_s: float
    errors: dict[str, float]
    vio: VisualInertialOdometry
    rotation_offset: tuple[VioConfig, float, dict[str, float]] | None


def _warm_up(
    camera: PinholeCamera,
    cfg: VioConfig,
    T_init: np.ndarray,
    model: ImuModel,
    offset_s: float,
    seed: int,
    max_s: float,
    tracker: Callable[[], EdgeTracker] | None = None,
    render: Any = None,
) -> WarmUp:
    """Lock-only run of the VIO from ``cfg`` (online refinement on) on a look-around trajectory from ``T_init``,
    the IMU of ``model`` with image stamps ``offset_s`` after the exposure.  The edge poses come from the oracle
    (:class:`OracleEdgeSource`'s noise, no frames rendered; ``tracker`` None) or from the real edge tracker
    (``tracker()`` builds it) on 640x480 frames rendered by ``render`` (the session renderer), re-acquiring from
    the VIO's prediction as in the field, the front end at the node's EDGE-mode rate.  Stops at the first frame
    where :meth:`~rock_tracking.vio.estimator.VisualInertialOdometry.calibration_converged`, or at ``max_s``.
    Returns a :class:`WarmUp`."""
    from rock_sim.session import SessionConfig, SyntheticSession
    from rock_tracking.tracker.tracker import to_gray

    tr = make_trajectory("front", T_init, seconds=max_s, seed=seed + 500)
    imu = synthesize_imu(tr, model, seed=seed + 500)
    edge: EdgeSource = OracleEdgeSource(seed=seed + 500) if tracker is None else TrackerEdgeSource(tracker())
    sess = None
    if tracker is not None:
        # the same trajectory (scenario, T_init, seconds, seed) rendered as a session
        sc = SessionConfig(scenario="front", seconds=max_s, seed=seed + 500, imu=model, camera_time_offset_s=offset_s)
        sess = SyntheticSession(render, camera, T_init, sc)
    fb = VioFallback(camera, cfg)
    rate = FrontEndRate(EDGE_FRONTEND_MAX_HZ if tracker is not None else 0.0)
    blank = np.zeros((camera.height, camera.width), np.uint8)
    stamps = np.round(imu.t * 1e9).astype(np.int64)
    k, lock_s = 0, 0.0
    early_stop: tuple[VioConfig, float, dict[str, float]] | None = None
    n = int(np.floor(tr.duration * cfg.camera_rate_hz)) - 1
    for i in range(n):
        t = i / cfg.camera_rate_hz
        stamp = int(round((t + offset_s) * 1e9))
        j = int(np.searchsorted(stamps, stamp, side="right"))
        fb.add_imu_many(stamps[k:j], imu.gyro[k:j], imu.accel[k:j])
        k = j
        pred = fb.predict(stamp)
        gray = blank if sess is None else to_gray(sess.render(i).image)
        was_edge = fb.arbiter.source == POSE_SOURCE_EDGE
        obs = edge(ReplayFrame(stamp, gray, tr.pose(t)[0], True), gray, None if pred is None else pred[0])
        early = fb.begin(stamp, obs)
        if early is not None and (sess is None or rate.skip(stamp, was_edge)):
            fb.skip_front_end()
        else:
            rate.ran(stamp)
            fb.finish(gray)
        if obs.state == TrackerState.TRACKING:
            lock_s += 1.0 / cfg.camera_rate_hz
        prog = fb.vio.calibration_progress()
        if early_stop is None and prog.get("rotation") and prog.get("time_offset"):
            early_stop = (fb.vio.refined_config(), lock_s, _calib_errors(fb.vio, model, offset_s))
        if fb.vio.calibration_converged():
            break
    return WarmUp(fb.vio.refined_config(), lock_s, _calib_errors(fb.vio, model, offset_s), fb.vio, early_stop)


def _calib_errors(vio: VisualInertialOdometry, model: ImuModel, offset_s: float) -> dict[str, float]:
    """The refined calibration's errors against the simulated tablet: rotation [deg], lever arm [cm], offset [ms],
    and the lever arm's 1-sigma [cm]."""
    f, T = vio.filter, np.asarray(model.T_camera_imu, dtype=np.float64)
    return {
        "rot_deg": float(np.rad2deg(Rotation.from_matrix(f.T_ci[:3, :3] @ T[:3, :3].T).magnitude())),
        "lever_cm": float(np.linalg.norm(f.T_ci[:3, 3] - T[:3, 3]) * 100),
        "dt_ms": float((f.time_offset - offset_s) * 1e3),
        "lever_sigma_cm": vio.calibration_state().get("calib_lever_arm_sigma_cm", float("nan")),
    }


def _edges(kind: str) -> list[str]:
    """The edge sources of the VIO runs, the key-giving one first (``both``: the real tracker, then the oracle)."""
    return ["tracker", "oracle"] if kind == "both" else [kind]


@dataclasses.dataclass
class SeedResult:
    """One seed's VIO figures: per edge source the drift of each case [%]; per warm-up the lock time [s], the
    refined calibration's errors and the rotation+offset rule's lock time."""

    runs: dict[str, dict[str, float]]
    lock: dict[str, float]
    errors: dict[str, dict[str, float]]
    lock_ro: dict[str, float]


_JOB: Callable[[int], SeedResult] | None = None  # the seed runner of the current _vio call (for the workers)


def _run_job(seed: int) -> SeedResult:
    assert _JOB is not None
    return _JOB(seed)


def _vio(args: argparse.Namespace, seeds: list[int], ablation: list[int]) -> dict[str, Any]:
    site, ren, tpl = _site(args.site_seed)
    T_init = np.asarray(tpl.T_slope_camera_init, dtype=np.float64)
    geometry = SiteGeometry(site.vertices, site.faces, ground_z=float(ren.ground_z))
    edges = _edges(args.edge)
    # per edge source: case -> per-seed drift
    runs: dict[str, dict[str, list[float]]] = {e: {} for e in edges}
    N = nominal_T_camera_imu()
    T5 = N.copy()
    T5[:3, :3] = Rotation.from_rotvec(np.deg2rad(5.0) * np.array([0.6, -0.48, 0.64])).as_matrix() @ N[:3, :3]
    T5[:3, 3] = [-0.06, 0.065, 0.045]
    # the warm-ups of the real-tracker sessions: the key-giving one first
    warmups = ["tracker", "oracle"] if args.warmup_edge == "both" else [args.warmup_edge]
    if "tracker" not in edges:
        warmups = ["oracle"]
    lock: dict[str, list[float]] = {w: [] for w in warmups}
    calib_err: dict[str, list[dict[str, float]]] = {w: [] for w in warmups}
    lock_ro: dict[str, list[float]] = {w: [] for w in warmups}  # the lock time of the rotation+offset rule

    def render_fn(K: Any, width: int, height: int, T_slope_camera: Any, **kw: Any) -> Any:
        return ren.render(K, width, height, T_slope_camera, **kw).rgb

    def one(seed: int) -> SeedResult:
        """The VIO cases of one seed (in a worker process with ``--jobs``)."""
        runs_s: dict[str, dict[str, float]] = {e: {} for e in edges}
        res = SeedResult(runs_s, {}, {}, {})
        warm: dict[str, VioConfig] = {}
        for kind in edges:
            scale = args.tracker_scale if kind == "tracker" else args.scale
            sess = _session(site, ren, seed, args.seconds, scale, T_init)
            until = args.render_s if args.render_s > 0 else None
            frames = render_session(sess, until_s=until, progress=args.jobs <= 1, desc=f"render seed {seed} x{scale:g}")
            base = VioConfig(camera_rate_hz=sess.config.camera_rate_hz, none_after_s=15.0, online_calibration=False)
            if args.window_size is not None:
                base.window_size = int(args.window_size)
            online = dataclasses.replace(base, online_calibration=True)
            if args.lever_arm_sigma_m is not None:
                online.calib_lever_arm_converged_sigma_m = float(args.lever_arm_sigma_m)
            sim_cal = sim_calibration(sess.config.imu, sess.config.camera_time_offset_s)
            imu = sess.imu()
            stamps = sess.imu_stamps_ns()
            for w in warmups if not warm else ():
                # the refinement from the production defaults, run in lock until it has converged (shared by both
                # edge sources; the oracle's renders no frames, the tracker's renders 640x480 frames on the tracker
                # sessions' camera, which run first)
                cam_w = sess.camera
                wu = _warm_up(
                    cam_w,
                    online,
                    T_init,
                    sess.config.imu,
                    sess.config.camera_time_offset_s,
                    seed,
                    args.warmup_max_s,
                    tracker=functools.partial(EdgeTracker, tpl, cam_w) if w == "tracker" else None,
                    render=render_fn,
                )
                warm[w] = wu.config
                res.lock[w] = wu.lock_s
                res.errors[w] = wu.errors
                if wu.rotation_offset is not None:
                    warm[f"{w}_ro"] = wu.rotation_offset[0]
                    res.lock_ro[w] = wu.rotation_offset[1]
                print(
                    f"vio seed {seed}: {w} warm-up: {wu.vio.calibration_status()}; {wu.lock_s:.1f} s of lock, off by "
                    + ", ".join(f"{k} {v:.3f}" for k, v in wu.errors.items())
                    + (
                        ""
                        if wu.rotation_offset is None
                        else f"; rotation+offset rule: {wu.rotation_offset[1]:.1f} s, off by "
                        + ", ".join(f"{k} {v:.3f}" for k, v in wu.rotation_offset[2].items())
                    )
                )
            cases = {
                "calibrated": (base.with_calibration(sim_cal), stamps, imu),
                "uncalibrated": (warm[warmups[0]] if kind == "tracker" else warm["oracle"], stamps, imu),
                "uncalibrated_first_lock": (online, stamps, imu),
            }
            if kind == edges[0]:
                for i, w in enumerate(warmups):
                    sfx = "_oracle_warmup" if i > 0 else ""
                    if i > 0:
                        cases[f"uncalibrated{sfx}"] = (warm[w], stamps, imu)
                    lever_rule = online.calib_lever_arm_converged_sigma_m > 0
                    if args.compare_rules and lever_rule and f"{w}_ro" in warm:
                        cases[f"uncalibrated_rotation_offset_rule{sfx}"] = (warm[f"{w}_ro"], stamps, imu)
            if seed in ablation and kind == edges[-1]:
                # the same frames with an IMU turned 5 deg, a 10 cm lever arm and a +40 ms offset (IMU stamps shifted)
                model5 = dataclasses.replace(ImuModel(), T_camera_imu=T5)
                imu5 = synthesize_imu(sess.traj, model5, t0=0.0, t1=sess.traj.duration, seed=seed)
                shift = int(round((0.040 - sess.config.camera_time_offset_s) * 1e9))
                wu5 = _warm_up(sess.camera, online, T_init, model5, 0.040, seed, args.warmup_max_s)
                warm5 = wu5.config
                print(f"vio seed {seed}: 5 deg / 40 ms tablet: refinement converged after {wu5.lock_s:.1f} s of lock")
                cases.update(
                    {
                        "calibrated_online": (online.with_calibration(sim_cal), stamps, imu),
                        "uncalibrated_no_refinement": (base, stamps, imu),
                        "uncalibrated_5deg_40ms": (warm5, stamps - shift, imu5),
                        "uncalibrated_5deg_40ms_no_refinement": (base, stamps - shift, imu5),
                    }
                )
            if args.uncalibrated_only:
                cases = {k: v for k, v in cases.items() if k.startswith("uncalibrated") and "first_lock" not in k}
            for name, (cfg, st, data) in cases.items():
                edge: EdgeSource = (
                    TrackerEdgeSource(EdgeTracker(tpl, sess.camera))
                    if kind == "tracker"
                    else OracleEdgeSource(seed=seed)
                )
                # the real tracker runs the front end at the node's rate while it holds the lock (as `rockar bench
                # vio`); the oracle runs keep every frame's front end (their committed figures were measured so)
                rate = EDGE_FRONTEND_MAX_HZ if kind == "tracker" else 0.0
                s = summarise(
                    replay(
                        sess.camera,
                        frames,
                        st,
                        data.gyro,
                        data.accel,
                        edge,
                        cfg,
                        geometry=geometry,
                        edge_frontend_max_hz=rate,
                    )
                )
                drift = s.get("drift_10s_pct")
                runs_s[kind][name] = float("nan") if drift is None else float(drift)
                print(f"vio seed {seed} {kind} edge {name}: drift_10s_pct {runs_s[kind][name]:.3f}", flush=True)
            del frames
        return res

    global _JOB
    _JOB = one
    if args.jobs > 1:
        # one process per seed (fork: the site, template and renderer are shared copy-on-write); the seeds are
        # independent, so the figures are those of the serial run
        with multiprocessing.get_context("fork").Pool(min(args.jobs, len(seeds))) as pool:
            results = pool.map(_run_job, seeds, chunksize=1)
    else:
        results = [one(seed) for seed in seeds]
    for r_s in results:
        for kind, cases_s in r_s.runs.items():
            for name, drift_s in cases_s.items():
                runs[kind].setdefault(name, []).append(drift_s)
        for w in warmups:
            lock[w].append(r_s.lock[w])
            calib_err[w].append(r_s.errors[w])
            if w in r_s.lock_ro:
                lock_ro[w].append(r_s.lock_ro[w])

    def med(v: list[float]) -> float | None:
        f = [x for x in v if np.isfinite(x)]
        return float(np.median(f)) if f else None

    def worst(v: list[float]) -> float | None:
        return float(max(v)) if v and all(np.isfinite(v)) else None  # a seed with no 10 s drift fails the bound

    out: dict[str, Any] = {}
    for kind in edges:
        # the first edge source gives the plain keys; the oracle's, when both run, end in _oracle
        sfx = "_oracle" if kind != edges[0] else ""
        r = runs[kind]
        out[f"vio_drift_10s_pct_uncalibrated_start{sfx}"] = med(r["uncalibrated"])
        out[f"vio_drift_10s_pct_uncalibrated_start_max{sfx}"] = worst(r["uncalibrated"])
        out[f"vio_drift_10s_pct_uncalibrated_start_first_lock_max{sfx}"] = worst(r.get("uncalibrated_first_lock", []))
        if "uncalibrated_oracle_warmup" in r:
            out[f"vio_drift_10s_pct_uncalibrated_start_max_oracle_warmup{sfx}"] = worst(r["uncalibrated_oracle_warmup"])
        for name, v in r.items():
            if name != "uncalibrated":
                key = name.replace("uncalibrated", "uncalibrated_start")
                out[f"vio_drift_10s_pct_{key}{sfx}"] = med(v)
        out[f"vio_per_seed{sfx}"] = r
    for i, w in enumerate(warmups):
        # the key-giving warm-up's figures have no suffix; the oracle's, when both run, end in _oracle_warmup
        sfx = "_oracle_warmup" if i > 0 else ""
        out[f"vio_uncalibrated_lock_s{sfx}"] = float(np.median(lock[w]))
        out[f"vio_uncalibrated_lock_s_max{sfx}"] = float(max(lock[w]))
        for key in ("rot_deg", "lever_cm", "dt_ms", "lever_sigma_cm"):
            v = [abs(e[key]) for e in calib_err[w]]
            out[f"vio_warmup_calib_{key}_median{sfx}"] = float(np.median(v))
        if lock_ro[w]:
            out[f"vio_uncalibrated_lock_s_rotation_offset_rule{sfx}"] = float(np.median(lock_ro[w]))
        out[f"vio_warmup_per_seed{sfx}"] = {
            "lock_s": lock[w],
            "errors": calib_err[w],
            "lock_s_rotation_offset_rule": lock_ro[w],
        }
    out["vio_warmup_edge"] = warmups
    out["vio_seeds"] = seeds
    out["vio_ablation_seeds"] = [s for s in seeds if s in ablation]
    return out


def run(args: argparse.Namespace) -> int:
    from rock_tracking.vio.blas import pin_blas_threads

    pin_blas_threads()  # as the VIO node does
    cv2.setNumThreads(1)

    def seeds(text: str) -> list[int]:
        return [int(s) for s in str(text).split(",") if s.strip()]

    results: dict[str, Any] = {}
    if seeds(args.cam_seeds):  # empty: skipped (VIO diagnosis runs)
        results.update(_camera(seeds(args.cam_seeds)))
    if seeds(args.imu_seeds):
        results.update(_camera_imu(seeds(args.imu_seeds)))
    if not args.no_vio:
        results.update(_vio(args, seeds(args.seeds), seeds(args.ablation_seeds)))
        results["vio_edge"] = _edges(args.edge)
        results["vio_scale"] = {e: args.tracker_scale if e == "tracker" else args.scale for e in _edges(args.edge)}
    benchutil.report(results, args.json, "rockar bench calibration", AIMS)
    return 0
