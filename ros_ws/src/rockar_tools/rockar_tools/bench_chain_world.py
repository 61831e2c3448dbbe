"""The chain bench's world: the truth and survey of one DFN seed (:class:`Scenario`), its recordings, the
frame maps between the model and the truth, the overlay's registration error, and the templates it compares.

Split from :mod:`rockar_tools.bench_chain` (the bench's runs, modes and summary), which imports these.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from rock_geometry.camera import PinholeCamera
from rock_geometry.errors import RockARError
from rock_tracking.tracker import load_tracker_model
from rockar_tools.bench_chain_sets import (
    ChainBenchError,
    analysed_points_per_facet,
    score_sets,
    similarity_parts,
)
from rockar_tools.bench_tracker import trajectory
from rockar_tools.eval_tracker import Frame

F64 = NDArray[np.float64]

FPS = 30.0
LENS = (-0.05, 0.01, 0.0, 0.0, 0.0)  # plumb_bob k1 k2 p1 p2 k3: tablet_field_camera's (checked in field_config)
#: discontinuity settings of the fallback run when the default chain finds no joint set (the set-acceptance
#: rules of DiscontinuityConfig switched off, each "0 = off" in config/discontinuities.yaml)
FALLBACK_DISC = {
    "set_min_effective_planes": 0.0,
    "set_min_parallel_planes": 0,
    "set_min_parallel_share": 0.0,
    "set_min_parallel_point_share": 0.0,
}


# --------------------------------------------------------------------------- frames and similarity


def pose_to_model(T_model_true: F64, T_true_camera: F64) -> F64:
    """A true camera pose in the model frame: ``[R Rc, s R c + t]`` (:func:`rock_sim.session.model_frame_pose`)."""
    from rock_sim.session import model_frame_pose

    return model_frame_pose(T_model_true, T_true_camera)


def pose_to_true(T_model_true: F64, T_model_camera: F64) -> F64:
    """The inverse of :func:`pose_to_model`."""
    s, R, t = similarity_parts(T_model_true)
    out = np.eye(4)
    out[:3, :3] = R.T @ T_model_camera[:3, :3]
    out[:3, 3] = R.T @ (T_model_camera[:3, 3] - t) / s
    return out


def points_to_model(T_model_true: F64, p: F64) -> F64:
    """Points (N, 3) of the true frame in the model frame."""
    s, R, t = similarity_parts(T_model_true)
    out: F64 = s * np.asarray(p, np.float64) @ R.T + t
    return out


# --------------------------------------------------------------------------- overlay registration error


def overlay_reg_errors(
    camera: PinholeCamera,
    K_ideal: F64,
    map_xyz: F64,
    true_xyz: F64,
    depth: NDArray[np.float32],
    T_true_camera: F64,
    T_model_est: F64,
    tol_m: float,
) -> F64:
    """Pixel distances between where the overlay draws map points and where their true rock points are.

    ``map_xyz`` (N, 3) model frame, ``true_xyz`` (N, 3) their true rock points (true frame); ``depth`` the
    truth's z-depth (ideal lens, ``K_ideal``); ``T_true_camera`` the true pose (4, 4), or (B, 4, 4) one per
    horizontal band of a rolling-shutter frame (band b covers rows [b H / B, (b + 1) H / B)): a point's true
    pixel is its projection at the pose of the band it falls in; ``T_model_est`` the tracked pose (model
    frame).  A point counts when its true point is in front of the camera and within ``tol_m`` of the depth
    the truth shows at its (ideal) pixel, i.e. not occluded.  Both projections use ``camera`` (plumb_bob).
    """
    bands = np.asarray(T_true_camera, np.float64).reshape(-1, 4, 4)
    T_ct = np.linalg.inv(bands[len(bands) // 2])
    pc = true_xyz @ T_ct[:3, :3].T + T_ct[:3, 3]
    z = pc[:, 2]
    H, W = depth.shape
    with np.errstate(invalid="ignore", divide="ignore"):
        u = K_ideal[0, 0] * pc[:, 0] / z + K_ideal[0, 2]
        v = K_ideal[1, 1] * pc[:, 1] / z + K_ideal[1, 2]
    ok = (z > 0.1) & np.isfinite(u) & np.isfinite(v)
    ui = np.clip(np.round(u).astype(np.int64, copy=False), 0, W - 1)
    vi = np.clip(np.round(v).astype(np.int64, copy=False), 0, H - 1)
    ok &= (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
    ok &= np.abs(depth[vi, ui].astype(np.float64) - z) <= tol_m
    if not ok.any():
        return np.zeros(0)
    uv_true = camera.project_world(true_xyz[ok], T_ct)
    if len(bands) > 1:  # rolling shutter: re-project each point at the pose of its band's row time
        b = np.clip((np.nan_to_num(uv_true[:, 1], nan=0.0) * len(bands) / H).astype(np.int64), 0, len(bands) - 1)
        for k in np.unique(b):
            sel = b == k
            uv_true[sel] = camera.project_world(true_xyz[ok][sel], np.linalg.inv(bands[k]))
    uv_draw = camera.project_world(map_xyz[ok], np.linalg.inv(T_model_est))
    inside = camera.in_image(uv_true)
    d = np.linalg.norm(uv_draw[inside] - uv_true[inside], axis=1)
    return np.asarray(d[np.isfinite(d)], np.float64)


# --------------------------------------------------------------------------- joint sets


# --------------------------------------------------------------------------- the seed's scenario


class Scenario:
    """One seed: truth site, survey, prepared products, the renderer and the camera (640x480)."""

    def __init__(
        self,
        seed: int,
        work: Path,
        log: Callable[[str], None],
        survey_overrides: dict[str, Any] | None = None,
        reuse_survey: bool = False,
    ) -> None:
        from dataclasses import asdict

        from rock_sim.dfn import default_dfn_spec, generate_dfn_site
        from rock_sim.site_io import save_site
        from rock_sim.survey import SurveyErrorModel, load_survey_meta, save_survey, simulate_survey
        from rock_susceptibility.template.render import SiteRenderer

        self.seed = seed
        self.dir = work / f"seed{seed}"
        self.times: dict[str, float] = {}
        t0 = time.perf_counter()
        self.site = generate_dfn_site(default_dfn_spec(seed))
        save_site(self.site, self.dir / "site")
        self.times["truth_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        em = replace(SurveyErrorModel(seed=seed), **(survey_overrides or {}))
        meta: dict[str, Any] | None = None
        if reuse_survey and (self.dir / "survey" / "survey.json").is_file():
            # the --vgsi-only mode on a kept --work directory: the same seed's survey (same error model) is
            # reused; the map points (overlay error) are not needed there
            old = load_survey_meta(self.dir / "survey")
            if json.loads(json.dumps(old.get("error_model"))) == json.loads(json.dumps(asdict(em))):
                meta = old
                self.survey_xyz = self.survey_truth = np.zeros((0, 3))
        if meta is None:
            sv = simulate_survey(self.site, em)
            save_survey(sv, self.dir / "survey", self.dir / "site")
            meta = dict(sv["meta"])
            self.survey_xyz = np.asarray(sv["cloud_xyz"], np.float64)
            self.survey_truth = np.asarray(sv["truth_xyz"], np.float64)
        self.times["survey_s"] = time.perf_counter() - t0
        self.T_model_true = np.asarray(meta["georef"]["T"], np.float64)
        self.survey_meta = meta
        files = meta.get("files") or {}
        self.mesh_path = (self.dir / "survey" / str(files.get("mesh", "mesh.ply"))).resolve()  # .obj when textured
        w, h = (int(x) for x in self.site.camera_size)
        if (w, h) != (640, 480):
            raise ChainBenchError(f"seed {seed}: the DFN site's camera is {w}x{h}; the bench runs at 640x480")
        self.K = np.asarray(self.site.camera_K, np.float64)
        # the tablet's calibration (as `rockar sim dfn` writes it, with the field camera's lens)
        self.camera(LENS).to_yaml(self.dir / "site" / "camera.yaml")
        self.renderer = SiteRenderer.from_site(self.site)
        self.log = log

    def prepare(self) -> dict[str, Any]:
        """``rockar prepare all`` on the survey; per-stage times from the chain's stage messages."""
        from rockar_tools.cli_prepare_all import DEFAULT_CONFIG, load_prepare_config, run_chain

        cfg, base = load_prepare_config(DEFAULT_CONFIG)
        cfg = dict(cfg)
        t_cfg = dict(cfg.get("template") or {})
        args = [str(a) for a in t_cfg.get("args", [])]
        kept: list[str] = []
        i = 0
        while i < len(args):  # drop the committed site's camera / init pose: this seed's camera, VGSI's pose
            if args[i] in ("--camera", "--init-pose"):
                i += 2
                continue
            kept.append(args[i])
            i += 1
        t_cfg["args"] = [*kept, "--camera", str((self.dir / "site" / "camera.yaml").resolve()), "--no-progress"]
        cfg["template"] = t_cfg
        self.kind = str(t_cfg.get("kind") or "pro_sp").upper()
        self.template_config = t_cfg.get("config")
        self.config_base = base
        out = self.dir / "prepared"
        marks: list[tuple[str, float]] = [("start", time.perf_counter())]

        def log(msg: str) -> None:
            marks.append((msg.split(":", 1)[0], time.perf_counter()))
            self.log(f"  seed {self.seed} {msg}")

        survey = (self.dir / "survey").resolve()
        js = out / "discontinuities" / "joint_sets.json"
        self.fallback: str | None = None
        self.sets_auto: dict[str, Any] | None = None
        try:
            with contextlib.redirect_stdout(sys.stderr):
                status = run_chain(cfg, base, out, cloud=survey / "cloud.ply", mesh=self.mesh_path, log=log)
        except RockARError as exc:
            if "no joint sets" not in str(exc) or not js.is_file():
                raise ChainBenchError(f"seed {self.seed}: rockar prepare all on {survey} failed: {exc}") from exc
            # the default chain found no joint set: score that, then measure the rest of the chain with the
            # set-acceptance rules off (documented knobs, "0 = off"), and say so in the JSON
            self.sets_auto = self.score_joint_sets(js, cfg.get("discontinuities"))
            self.fallback = str(exc).split(" - ")[0]
            self.log(f"  seed {self.seed}: the default chain found no joint set; re-running with {FALLBACK_DISC}")
            cfg["discontinuities"] = {**(cfg.get("discontinuities") or {}), **FALLBACK_DISC}
            marks[:] = [("start", time.perf_counter())]
            try:
                with contextlib.redirect_stdout(sys.stderr):
                    status = run_chain(cfg, base, out, cloud=survey / "cloud.ply", mesh=self.mesh_path, log=log)
            except RockARError as exc2:
                raise ChainBenchError(
                    f"seed {self.seed}: rockar prepare all on {survey} failed, also with {FALLBACK_DISC}: {exc2}"
                ) from exc2
        for (_, a), (name, b) in itertools.pairwise(marks):
            self.times[f"prepare_{name}_s"] = b - a
        if status.get("template") not in ("ran", "cached"):
            raise ChainBenchError(f"seed {self.seed}: the template stage did not run ({status.get('template')})")
        self.prepared = out
        self.disc_config = cfg.get("discontinuities")
        self.template = load_tracker_model(out / "template" / "template.json")
        return status

    def load_prepared(self) -> None:
        """The products of an earlier ``prepare`` in this seed's kept work directory, without running it again
        (``--templates-only``); :class:`ChainBenchError` naming the file when there are none."""
        from rockar_tools.cli_prepare_all import DEFAULT_CONFIG, load_prepare_config

        cfg, base = load_prepare_config(DEFAULT_CONFIG)
        t_cfg = dict(cfg.get("template") or {})
        self.kind = str(t_cfg.get("kind") or "pro_sp").upper()
        self.template_config = t_cfg.get("config")
        self.config_base = base
        self.prepared = self.dir / "prepared"
        self.disc_config = cfg.get("discontinuities")
        self.fallback = None
        self.sets_auto = None
        tj = self.prepared / "template" / "template.json"
        if not tj.is_file() or not (self.prepared / "discontinuities" / "joint_sets.json").is_file():
            raise ChainBenchError(
                f"seed {self.seed}: no prepared products under {self.prepared}; run the full bench with --work first"
            )
        self.template = load_tracker_model(tj)

    def score_joint_sets(self, joint_sets_json: Path, disc: dict[str, Any] | None) -> dict[str, Any]:
        """:func:`score_sets` of a ``joint_sets.json`` of this seed (``disc``: the discontinuity config used)."""
        from rock_susceptibility.discontinuities.pipeline import DiscontinuityConfig

        counts = analysed_points_per_facet(self.dir / "survey", len(self.site.facets), disc)
        min_pts = DiscontinuityConfig.from_dict(disc, "prepare config: discontinuities").spacing_min_points
        return score_sets(joint_sets_json, self.site, self.T_model_true, counts, min_pts)

    def camera(self, dist: Sequence[float] | None) -> PinholeCamera:
        D = np.zeros(5) if dist is None else np.asarray(dist, np.float64)
        return PinholeCamera(640, 480, self.K, D, camera_name="rockar_bench_chain")

    def map_points(self, max_points: int, rng: np.random.Generator) -> tuple[F64, F64]:
        """Prepared map points (model frame) and their true rock points (true frame), at most ``max_points``.

        The susceptibility map's points are the survey cloud's; each is matched to its survey point (exact,
        float32 round trip) and so to ``survey_truth``'s true surface point.
        """
        from rock_susceptibility.cloud_io import read_cloud

        cands = sorted((self.prepared / "susceptibility").glob("*.ply"))
        src = cands[0] if cands else self.dir / "survey" / "cloud.ply"
        cloud = read_cloud(src)
        xyz = np.asarray(cloud.xyz, np.float64) + np.asarray(cloud.origin, np.float64)
        d, idx = cKDTree(self.survey_xyz).query(xyz, k=1)
        ok = d < 1e-3
        if ok.sum() < 100:
            raise ChainBenchError(f"seed {self.seed}: only {int(ok.sum())} points of {src} match the survey cloud")
        sel = np.flatnonzero(ok)
        if len(sel) > max_points:
            sel = rng.choice(sel, max_points, replace=False)
        return xyz[sel], self.survey_truth[idx[sel]]


# --------------------------------------------------------------------------- recordings


def field_config(lux: float) -> Any:
    """The simulator's tablet (:func:`rock_sim.camera_effects.tablet_field_camera`, as the committed bags),
    with motion blur over the light level's exposure time (3 samples) and JPEG 65 (the bags' writer)."""
    from rock_sim.camera_effects import tablet_field_camera
    from rock_sim.session import exposure_time_s

    return replace(tablet_field_camera(), exposure_s=exposure_time_s(lux), blur_samples=3, jpeg_quality=65)


def record(
    sc: Scenario, T_model_start: F64, n: int, lux: float, seed: int, still: bool = False
) -> tuple[list[Frame], list[NDArray[np.float32]], list[F64]]:
    """Frames rendered from the truth along a hand-held path from ``T_model_start`` (model frame).

    Returns the frames (ground truth: the true pose at mid-exposure of the middle row, in the model frame),
    the truth's depth per frame and per frame the true poses (truth frame) of its rolling-shutter bands
    (B, 4, 4) at their mid-row, mid-exposure times.
    """
    from rock_sim.camera_effects import AutoExposure, interpolate_pose, render_field_frame

    T0 = pose_to_true(sc.T_model_true, T_model_start)
    rng = np.random.default_rng([seed, 29, int(lux)])
    sub = 4
    path = trajectory(T0, sub * max(n, 2), rng, amp_m=0.0 if still else 0.15, amp_deg=0.0 if still else 2.0)
    dt = 1.0 / (FPS * sub)

    def pose_at(t: float) -> F64:
        x = min(max(t / dt, 0.0), len(path) - 1.0)
        i = min(int(x), len(path) - 2)
        return interpolate_pose(path[i], path[i + 1], x - i)

    cfg = field_config(lux)
    if tuple(cfg.dist or ()) != LENS:
        raise ChainBenchError(f"the field camera's lens {cfg.dist} is not the calibration the bench writes {LENS}")
    ae = AutoExposure(cfg.ae_target, cfg.ae_tau_s) if cfg.ae_tau_s > 0 else None
    frames, depths, poses = [], [], []
    for i in range(n):
        t = i / FPS
        fr = render_field_frame(
            sc.renderer, sc.K, 640, 480, pose_at, t, cfg, illuminance_lux=lux, rng=rng, auto_exposure=ae
        )
        t_mid = t + 0.5 * cfg.readout_s + 0.5 * cfg.exposure_s
        T_true = pose_at(t_mid)
        frames.append(Frame(int(round(t * 1e9)), fr.rgb, pose_to_model(sc.T_model_true, T_true)))
        depths.append(fr.depth)
        nb = cfg.rs_bands if cfg.readout_s > 0 else 1
        poses.append(np.stack([pose_at(t + cfg.readout_s * (b + 0.5) / nb + 0.5 * cfg.exposure_s) for b in range(nb)]))
    return frames, depths, poses


# --------------------------------------------------------------------------- templates of the same view


def truth_template(sc: Scenario, T_init_model: F64, kind: str = "pro_sp") -> Any:
    """Control: the template of ``kind`` (default Pro-SP) built from the TRUE mesh and its exact planes at the same
    view, mapped into the model frame (as ``rockar bench tracker`` builds it): what tracking gives without the
    survey gap."""
    from rock_geometry.template import EdgeTemplate
    from rock_susceptibility.template.pipeline import build
    from rock_susceptibility.template.planes import planes_from_site

    site = sc.site
    T_true = pose_to_true(sc.T_model_true, T_init_model)
    cfg = {
        "camera": {"width": 640, "height": 480, "K": sc.K.tolist(), "D": list(LENS)},
        "tir": {
            "corners": np.asarray(site.tir_corners).tolist(),
            "observer_distance_m": float(site.spec.camera_distance_m),
        },
        "vgsi": {"init_pose": T_true.tolist()},
        "report": {"enabled": False},
    }
    t = build(
        site.vertices,
        site.faces,
        planes_from_site(site),
        cfg,
        kind,
        texture=site.texture,
        uv=site.uv,
        progress=False,
    ).template
    _, R, _ = similarity_parts(sc.T_model_true)
    patches = None
    if t.patches is not None:
        patches = {**t.patches, "vertices": points_to_model(sc.T_model_true, np.asarray(t.patches["vertices"]))}
    return EdgeTemplate(
        kind=t.kind,
        segments=points_to_model(sc.T_model_true, t.segments.reshape(-1, 3)).reshape(-1, 2, 3),
        face_normals=(t.face_normals.reshape(-1, 3) @ R.T).reshape(-1, 2, 3),
        plane_ids=t.plane_ids,
        T_slope_camera_init=np.asarray(T_init_model, np.float64),
        camera=t.camera,
        origin=t.origin,
        params=t.params,
        patches=patches,
    )


def build_kind(sc: Scenario, kind: str, T_init_model: F64) -> Any:
    """A template of ``kind`` from the prepared survey products, at the view ``T_init_model``."""
    from rock_susceptibility.template.pipeline import build_template_full, load_config
    from rockar_tools.cli_template import default_config_path

    tconf = sc.template_config
    path = (sc.config_base / tconf) if tconf else default_config_path()
    cfg = load_config(str(path))
    cfg["camera_yaml"] = str((sc.dir / "site" / "camera.yaml").resolve())
    cfg["vgsi"]["init_pose"] = np.asarray(T_init_model, np.float64).tolist()
    cfg["report"] = {"enabled": False}
    d = sc.prepared / "discontinuities"
    return build_template_full(
        str(sc.mesh_path),
        str(d / "joint_sets.json"),
        str(d / "segmented_cloud.ply") if (d / "segmented_cloud.ply").is_file() else None,
        cfg,
        None,
        kind.lower(),
        progress=False,
    )


def vgsi_views(sc: Scenario) -> Any:
    """The VGSI sweep of the prepared template (same config as the chain's template stage)."""
    from rock_susceptibility.template.pipeline import build_template_full, load_config
    from rockar_tools.cli_template import default_config_path

    tconf = sc.template_config
    cfg = load_config(str((sc.config_base / tconf) if tconf else default_config_path()))
    cfg["camera_yaml"] = str((sc.dir / "site" / "camera.yaml").resolve())
    cfg["report"] = {"enabled": False}
    d = sc.prepared / "discontinuities"
    seg = d / "segmented_cloud.ply"
    return build_template_full(
        str(sc.mesh_path),
        str(d / "joint_sets.json"),
        str(seg) if seg.is_file() else None,
        cfg,
        None,
        sc.kind.lower(),
        progress=False,
    ).vgsi
