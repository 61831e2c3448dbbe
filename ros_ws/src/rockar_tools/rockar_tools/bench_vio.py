"""``rockar bench vio --json PATH``: VIO fallback time per frame at 640x480 and its look-away figures (issue 8).

Builds the synthetic site (``rock_sim``) and its Pro-SP template (template
pipeline on the ground-truth facets), renders look-away sessions (``rock_sim``; long
enough for >= 10 s out of view) for several seeds and runs the real edge tracker with the VIO
fallback handing back its predicted pose (``--edge oracle`` replaces the tracker by ground
truth + noise).  Drift / re-lock figures are medians over the seeds at ``--scale`` of 640x480
(default 1: the tracker's pose at 320x240 is coarser, and the VIO inherits it); the per-frame time is
measured separately on 640x480 frames (tracking, loss and the first seconds out of view), single-threaded
OpenCV.

``--geometry mesh`` (default) gives the VIO the site model it would have in the field: the
site mesh plus the flat ground at its foot (the renderer's ground, z = 0), so KLT features are
ray cast into absolute landmarks (:mod:`rock_tracking.vio.geometry`); ``none`` is the
triangulation-only VIO.

Keys (exactly the issue's): ``vio_ms_median``, ``vio_ms_p95``, ``drift_10s_pct``,
``drift_10s_deg``, ``relock_s``, ``relock_jump_m``; ``loss_error_m`` / ``loss_error_deg``: the error the VIO
starts from at the loss (inherited from the edge tracker's last poses; ``drift_10s_*`` include it), medians;
``drift_10s_pct_per_seed``, ``edge``, ``geometry``, ``scale`` and ``seeds`` of the drift runs;
``vio_cpu_ms_mean``: the mean CPU time per frame of the timed run (its share of a core at 30 Hz is
``vio_cpu_ms_mean / 33.3``); ``edge_frontend_hz``: the EDGE-mode front-end rate of the runs (the node's
``edge_frontend_max_hz``, :class:`~rock_tracking.vio.pipeline.FrontEndRate`; ``vio_ms_*`` and
``vio_cpu_ms_mean`` count the frames that skip it); plus, on the EDGE
frames of the 640x480 run
(wall time, ms): ``edge_pose_ms_median`` until the arbitrated pose is known (it is published then,
the KLT front end follows), ``edge_frame_ms_median`` for the whole frame, and
``edge_pose_earlier_ms_median`` / ``_p95``: how much earlier the pose is out than after the whole frame.

Where the drift comes from (issue 24): at each loss (after the rollback, before the first visual update) the
VIO's hand-over state is compared with the simulator's truth, medians over the seeds:
``handover_velocity_err_m_s`` (IMU body velocity), ``handover_accel_bias_err_m_s2``,
``handover_gyro_bias_err_rad_s``, ``handover_position_err_m`` / ``handover_rotation_err_deg`` (IMU body pose;
:class:`HandoverTruth`).  ``--true-handover bg,ba,v,pose`` swaps those true values in (any subset): the
drift that remains is the filter's own out-of-view drift (``true_handover`` names the parts swapped).
"""

from __future__ import annotations

import argparse
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from rock_geometry.camera import PinholeCamera
from rock_geometry.template import EdgeTemplate
from rock_sim.dfn import default_dfn_spec, generate_dfn_site
from rock_sim.imu import sim_calibration
from rock_sim.session import SessionConfig, SyntheticSession
from rock_sim.site import Site
from rock_susceptibility.template.pipeline import build
from rock_susceptibility.template.planes import planes_from_site
from rock_susceptibility.template.render import SiteRenderer
from rock_tracking.tracker import EdgeTracker
from rock_tracking.vio.config import VioConfig
from rock_tracking.vio.estimator import VisualInertialOdometry
from rock_tracking.vio.geometry import SiteGeometry
from rock_tracking.vio.metrics import summarise
from rock_tracking.vio.pipeline import EDGE_FRONTEND_MAX_HZ
from rock_tracking.vio.replay import (
    EdgeSource,
    FrameRecord,
    OracleEdgeSource,
    ReplayFrame,
    TrackerEdgeSource,
    render_session,
    replay,
)
from rockar_tools import benchutil

AIMS = {
    "vio_ms_median": "<= 15 ms (one core)",
    "drift_10s_pct": "<= 2 % of distance travelled",
    "drift_10s_deg": "<= 1 deg",
    "relock_s": "<= 1 s",
    "relock_jump_m": "<= 0.05 m (median)",
}


#: the hand-over states ``--true-handover`` can swap in
HANDOVER_PARTS = ("bg", "ba", "v", "pose")


class HandoverTruth:
    """The VIO fallback's ``loss_hook`` for a synthetic session: at each loss, the errors of the VIO's hand-over
    state against the simulator's truth (IMU body velocity [m/s], accelerometer bias [m/s²], gyro bias [rad/s],
    body position [m], rotation [deg]) are recorded in :attr:`errors`, and the ``parts`` named
    (:data:`HANDOVER_PARTS`) are replaced by their true values."""

    def __init__(self, sess: SyntheticSession, parts: tuple[str, ...] = ()) -> None:
        bad = sorted(set(parts) - set(HANDOVER_PARTS))
        if bad:
            raise ValueError(f"--true-handover: unknown parts {bad}; use a subset of {list(HANDOVER_PARTS)}")
        self.sess = sess
        self.parts = tuple(parts)
        self.errors: list[dict[str, float]] = []

    def __call__(self, vio: VisualInertialOdometry, stamp_ns: int) -> None:
        sess, f = self.sess, vio.filter
        if vio.time_ns is None:
            return
        imu = sess.imu()
        t = (vio.time_ns - sess.config.start_time_ns) * 1e-9  # true time of the filter state [s]
        bg = np.array([np.interp(t, imu.t, imu.gyro_bias[:, j]) for j in range(3)])
        ba = np.array([np.interp(t, imu.t, imu.accel_bias[:, j]) for j in range(3)])
        T_ci = np.asarray(sess.config.imu.T_camera_imu, dtype=np.float64)
        k = sess.traj.kinematics([t])
        R_sc = k["R"][0]
        T_si = k["T_slope_camera"][0] @ T_ci
        # IMU origin (t_ci in the camera frame) moving with the camera: v_c + R_sc (ω × t_ci)
        v = k["velocity"][0] + R_sc @ np.cross(k["omega"][0], T_ci[:3, 3])
        rot = Rotation.from_matrix(f.R @ T_si[:3, :3].T).magnitude()
        self.errors.append(
            {
                "handover_velocity_err_m_s": float(np.linalg.norm(f.v - v)),
                "handover_accel_bias_err_m_s2": float(np.linalg.norm(f.ba - ba)),
                "handover_gyro_bias_err_rad_s": float(np.linalg.norm(f.bg - bg)),
                "handover_position_err_m": float(np.linalg.norm(f.p - T_si[:3, 3])),
                "handover_rotation_err_deg": float(np.rad2deg(rot)),
            }
        )
        if "bg" in self.parts:
            f.bg = bg
        if "ba" in self.parts:
            f.ba = ba
        if "v" in self.parts:
            f.v = v
        if "pose" in self.parts:
            f.R, f.p = T_si[:3, :3].copy(), T_si[:3, 3].copy()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    benchutil.add_json_argument(parser)
    parser.add_argument("--seeds", default="0,1,2,3,4", help="session seeds, comma-separated")
    parser.add_argument("--seconds", type=float, default=24.0, help="look-away session length [s] (24: ~10 s away)")
    parser.add_argument("--scale", type=float, default=1.0, help="image scale of the drift runs (1 = 640x480)")
    parser.add_argument("--timing-seconds", type=float, default=6.0, help="640x480 frames timed [s of session]")
    parser.add_argument("--edge", choices=("tracker", "oracle"), default="tracker", help="edge side of the runs")
    parser.add_argument("--site-seed", type=int, default=7, help="seed of the synthetic site")
    parser.add_argument(
        "--edge-frontend-hz",
        type=float,
        default=EDGE_FRONTEND_MAX_HZ,
        help="while the edge tracker holds the lock, run the VIO front end on at most this many frames per second,"
        " as the vio_fallback node does (its edge_frontend_max_hz; 0 = every frame)",
    )
    parser.add_argument(
        "--true-handover",
        default="",
        help="swap the simulator's true hand-over states in at each loss (diagnosis): a subset of"
        f" {','.join(HANDOVER_PARTS)} (comma-separated; default none, the errors are measured either way)",
    )
    parser.add_argument(
        "--window-size",
        type=int,
        default=None,
        help="the VIO's out-of-view sliding window (its window_size: clones, 0 = off; default the parameter's)",
    )
    parser.add_argument(
        "--geometry",
        choices=("mesh", "none"),
        default="mesh",
        help="site model for ray-cast landmarks: the site mesh + its ground, or none",
    )


def _site(seed: int) -> tuple[Site, SiteRenderer, EdgeTemplate]:
    site = generate_dfn_site(default_dfn_spec(seed, width_m=15.0, height_m=12.0, point_spacing_m=0.05, texel_m=0.015))
    w, h = site.camera_size
    cfg = {
        "camera": {"width": int(w), "height": int(h), "K": np.asarray(site.camera_K).tolist()},
        "tir": {
            "corners": np.asarray(site.tir_corners).tolist(),
            "observer_distance_m": float(site.spec.camera_distance_m),
        },
        "vgsi": {"positions": 7},
        "report": {"enabled": False},
    }
    tpl = build(
        site.vertices,
        site.faces,
        planes_from_site(site),
        cfg,
        "pro_sp",
        texture=site.texture,
        uv=site.uv,
        progress=False,
    ).template
    return site, SiteRenderer.from_site(site), tpl


def _session(
    site: Site, ren: SiteRenderer, seed: int, seconds: float, scale: float, T_init: ArrayLike
) -> SyntheticSession:
    """A look-away session starting at ``T_init`` (the template's predefined pose) at ``scale`` x 640x480."""
    from rock_sim.session import SyntheticSession

    D = np.asarray(getattr(site, "camera_D", np.zeros(5)), dtype=np.float64)
    w, h = (int(v) for v in site.camera_size)
    cam = PinholeCamera(w, h, np.asarray(site.camera_K, dtype=np.float64), D)
    if scale != 1.0:
        cam = cam.scaled(scale)

    def render(K: ArrayLike, width: int, height: int, T_slope_camera: ArrayLike, **kw: Any) -> NDArray[np.uint8]:
        rgb: NDArray[np.uint8] = ren.render(K, width, height, T_slope_camera, **kw).rgb
        return rgb

    cfg = SessionConfig(scenario="look_away", seconds=seconds, seed=seed)
    return SyntheticSession(
        render, cam, np.asarray(T_init, dtype=np.float64), cfg, tir_corners=np.asarray(site.tir_corners)
    )


def _run(
    sess: SyntheticSession,
    frames: list[ReplayFrame],
    tpl: EdgeTemplate,
    edge_kind: str,
    seed: int,
    geometry: SiteGeometry | None = None,
    edge_frontend_hz: float = 0.0,
    handover: HandoverTruth | None = None,
    window_size: int | None = None,
) -> list[FrameRecord]:
    imu = sess.imu()
    # the simulated tablet's calibration, given explicitly (it is no production default)
    cfg = VioConfig(camera_rate_hz=sess.config.camera_rate_hz, none_after_s=15.0).with_calibration(
        sim_calibration(sess.config.imu, sess.config.camera_time_offset_s)
    )
    if window_size is not None:
        cfg.window_size = int(window_size)
        cfg.validate("bench vio --window-size")
    edge: EdgeSource = (
        TrackerEdgeSource(EdgeTracker(tpl, sess.camera)) if edge_kind == "tracker" else OracleEdgeSource(seed=seed)
    )
    return replay(
        sess.camera,
        frames,
        sess.imu_stamps_ns(),
        imu.gyro,
        imu.accel,
        edge,
        cfg,
        geometry=geometry,
        edge_frontend_max_hz=edge_frontend_hz,
        loss_hook=handover,
    )


def run(args: argparse.Namespace) -> int:
    from rock_tracking.vio.blas import pin_blas_threads

    pin_blas_threads()  # as the VIO node does
    cv2.setNumThreads(1)
    seeds = [int(s) for s in str(args.seeds).split(",") if s.strip()]
    site, ren, tpl = _site(args.site_seed)
    T_init = np.asarray(tpl.T_slope_camera_init, dtype=np.float64)
    geometry = None
    if args.geometry == "mesh":
        geometry = SiteGeometry(site.vertices, site.faces, ground_z=float(ren.ground_z))
    parts = tuple(p.strip() for p in str(args.true_handover).split(",") if p.strip())
    per_seed = []
    handover_errs: list[dict[str, float]] = []
    for seed in seeds:
        sess = _session(site, ren, seed, args.seconds, args.scale, T_init)
        frames = render_session(sess, progress=True, desc=f"render seed {seed}")
        truth = HandoverTruth(sess, parts)
        s = summarise(
            _run(sess, frames, tpl, args.edge, seed, geometry, args.edge_frontend_hz, truth, args.window_size)
        )
        handover_errs += truth.errors[:1]  # the look-away's loss (later losses are re-lock flickers)
        s.pop("segments", None)
        print(f"seed {seed}: " + ", ".join(f"{k}={v:.4g}" for k, v in s.items() if isinstance(v, float)))
        per_seed.append(s)
    sess = _session(site, ren, seeds[0], args.seconds, 1.0, T_init)
    frames = render_session(sess, until_s=args.timing_seconds, progress=True, desc="render 640x480")
    recs = _run(sess, frames, tpl, args.edge, seeds[0], geometry, args.edge_frontend_hz, window_size=args.window_size)
    ms = np.array([r.cpu_ms for r in recs[1:]])
    edge = [r for r in recs[1:] if r.source == "EDGE"]
    pose_ms = np.array([r.pose_ms for r in edge])
    frame_ms = np.array([r.ms for r in edge])

    def med(key: str) -> float | None:
        v = [p[key] for p in per_seed if p.get(key) is not None]
        return float(np.median(v)) if v else None

    results = {
        "vio_ms_median": float(np.median(ms)),
        "vio_ms_p95": float(np.percentile(ms, 95)),
        "vio_cpu_ms_mean": float(np.mean(ms)),
        "drift_10s_pct": med("drift_10s_pct"),
        "drift_10s_deg": med("drift_10s_deg"),
        "relock_s": med("relock_s"),
        "relock_jump_m": med("jump_m"),
        "edge_pose_ms_median": float(np.median(pose_ms)) if len(edge) else None,
        "edge_frame_ms_median": float(np.median(frame_ms)) if len(edge) else None,
        "edge_pose_earlier_ms_median": float(np.median(frame_ms - pose_ms)) if len(edge) else None,
        "edge_pose_earlier_ms_p95": float(np.percentile(frame_ms - pose_ms, 95)) if len(edge) else None,
        "loss_error_m": med("loss_m"),
        "loss_error_deg": med("loss_deg"),
        "drift_10s_pct_per_seed": [p.get("drift_10s_pct") for p in per_seed],
        "edge": args.edge,
        "geometry": args.geometry,
        "scale": float(args.scale),
        "seeds": seeds,
        "edge_frontend_hz": float(args.edge_frontend_hz),
        "true_handover": list(parts),
    }
    for key in handover_errs[0] if handover_errs else ():
        results[key] = float(np.median([e[key] for e in handover_errs]))
    extra = {"edge": args.edge, "geometry": args.geometry, "seeds": seeds, "scale": args.scale, "per_seed": per_seed}
    print("details:", {k: v for k, v in extra.items() if k != "per_seed"})
    benchutil.report(results, args.json, "rockar bench vio", AIMS)
    return 0
