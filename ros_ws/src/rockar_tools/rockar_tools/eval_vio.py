"""``rockar eval vio BAG [--json PATH]``: the VIO fallback on look-away bags against ground truth (issue 8).

Replays a bag (``camera/image_raw`` or ``.../compressed``, ``camera/camera_info``, ``imu/data_raw``,
``rock/ground_truth/camera_pose``; the generator's ``session.json`` next to it gives the IMU
noise model, extrinsic, camera time offset and the target-in-view timeline) through
:class:`~rock_tracking.vio.VioFallback` and reports, per IMU-noise factor (×1, ×2, ×4 by
default: extra seeded noise is added so the total is that factor × the recorded model):
drift during the out-of-view part at 5 s and 10 s (translation % of distance travelled,
rotation [deg]), time from the target back in view to the edge re-lock, the correction jump,
NaN / covariance checks.  See :mod:`rock_tracking.vio.metrics` for the definitions.

The edge side is the real edge tracker when ``--template`` is given (it re-acquires from the
VIO's predicted pose: the hand-back); without a template an *oracle* edge tracker reports the
ground truth + noise while the target is in view, re-locking 5 frames after it is back: its
re-lock time is then a model, marked ``"edge": "oracle"`` in the output.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from rock_geometry.camera import PinholeCamera
from rock_geometry.errors import ConfigError
from rock_msgs_py import contract as C
from rock_msgs_py.pose_msgs import pose_stamped_to_matrix
from rock_tracking.bag import decode, open_bag, read_camera_frames, stamp_ns
from rock_tracking.tracker import EdgeTracker, load_tracker_model
from rock_tracking.vio.calibration import CameraImuCalibration
from rock_tracking.vio.config import VioConfig
from rock_tracking.vio.metrics import summarise
from rock_tracking.vio.replay import (
    FrameRecord,
    OracleEdgeSource,
    ReplayFrame,
    TrackerEdgeSource,
    add_imu_noise,
    replay,
)

__all__ = ["BagSession", "add_arguments", "evaluate", "load_bag_session", "run"]

F64 = NDArray[np.float64]


class BagSession:
    """Everything a run needs from a bag: camera, frames, IMU arrays, metadata."""

    def __init__(
        self,
        camera: PinholeCamera,
        frames: list[ReplayFrame],
        imu_stamps_ns: NDArray[np.int64],
        gyro: F64,
        accel: F64,
        meta: dict[str, Any],
    ) -> None:
        self.camera = camera
        self.frames = frames
        self.imu_stamps_ns = imu_stamps_ns
        self.gyro = gyro
        self.accel = accel
        self.meta = meta


def _in_view(meta: dict[str, Any], stamp_ns: int) -> bool | None:
    tl = meta.get("timeline") or {}
    if "target_in_view" not in tl or "start_time_ns" not in meta:
        return None
    t = (stamp_ns - int(meta["start_time_ns"])) * 1e-9 - float(meta.get("camera_time_offset_s", 0.0))
    return any(a - 1e-6 <= t < b - 1e-6 for a, b in tl["target_in_view"])


def load_bag_session(path: str | Path, max_frames: int | None = None, progress: bool = True) -> BagSession:
    """Read frames (with ground truth), IMU and ``session.json`` (if present) from a bag directory."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(
            f"{path}: no such bag; generate one with `rockar sim session --scenario look_away --out {path}`"
        )
    meta: dict[str, Any] = {}
    sj = path / "session.json" if path.is_dir() else path.parent / "session.json"
    if sj.exists():
        meta = json.loads(sj.read_text())
        if meta.get("format_version") != 1:
            from rock_geometry.errors import FormatVersionError

            raise FormatVersionError(f"{sj}: format_version {meta.get('format_version')!r} unknown (expected 1)")
    bag = open_bag(path)
    gt: dict[int, F64] = {}
    imu_t: list[int] = []
    gyro: list[list[float]] = []
    accel: list[list[float]] = []

    for m in bag.messages([C.TOPIC_IMU, C.TOPIC_GT_POSE]):
        msg = decode(m)
        if m.topic.lstrip("/") == C.TOPIC_IMU:
            imu_t.append(stamp_ns(msg.header))
            w, a = msg.angular_velocity, msg.linear_acceleration
            gyro.append([w.x, w.y, w.z])
            accel.append([a.x, a.y, a.z])
        else:
            gt[stamp_ns(msg.header)] = pose_stamped_to_matrix(msg)
    if not imu_t:
        raise ConfigError(f"{path}: no {C.TOPIC_IMU} messages; the VIO needs the IMU (record it with the camera)")
    order = np.argsort(np.asarray(imu_t), kind="stable")
    frames: list[ReplayFrame] = []
    camera = None
    for stamp, img, info in tqdm(read_camera_frames(bag), desc="read frames", unit="frame", disable=not progress):
        if camera is None:
            if info is None:
                raise ConfigError(f"{path}: no {C.TOPIC_CAMERA_INFO} before the first frame; record camera_info too")
            camera = PinholeCamera.from_camera_info(info)
        frames.append(ReplayFrame(int(stamp), img, gt.get(int(stamp)), _in_view(meta, int(stamp))))
        if max_frames is not None and len(frames) >= max_frames:
            break
    if camera is None:
        raise ConfigError(f"{path}: no camera frames")
    return BagSession(
        camera, frames, np.asarray(imu_t, np.int64)[order], np.asarray(gyro)[order], np.asarray(accel)[order], meta
    )


def config_for(meta: dict[str, Any], base: VioConfig | None = None) -> VioConfig:
    """The VIO configuration with the session's extrinsic, time offset and IMU noise (when recorded)."""
    cfg = dataclasses.replace(base or VioConfig())
    imu = meta.get("imu") or {}
    if "T_camera_imu" in imu and "camera_time_offset_s" in meta:
        # a simulated session records its tablet's calibration: the VIO gets it explicitly
        noise = imu.get("noise") or {}
        keys = ("gyro_noise_density", "accel_noise_density", "gyro_bias_random_walk", "accel_bias_random_walk")
        densities = {k: float(noise[k]) if float(noise.get(k) or 0.0) > 0.0 else None for k in keys}
        cal = CameraImuCalibration(
            T_camera_imu=np.asarray(imu["T_camera_imu"], dtype=np.float64),
            camera_time_offset_s=float(meta["camera_time_offset_s"]),
            gyro_noise_density=densities["gyro_noise_density"],
            accel_noise_density=densities["accel_noise_density"],
            gyro_bias_random_walk=densities["gyro_bias_random_walk"],
            accel_bias_random_walk=densities["accel_bias_random_walk"],
            source="session.json",
        )
        cfg = cfg.with_calibration(cal)
    if "gravity_m_s2" in imu:
        cfg.gravity = float(imu["gravity_m_s2"])
    cam = meta.get("camera") or {}
    if "rate_hz" in cam:
        cfg.camera_rate_hz = float(cam["rate_hz"])
    cfg.validate("session.json")
    return cfg


def evaluate(
    session: BagSession,
    *,
    template: Any = None,
    noise_factors: tuple[float, ...] = (1.0, 2.0, 4.0),
    config: VioConfig | None = None,
    seed: int = 0,
    progress: bool = True,
) -> dict[str, Any]:
    """Run the fallback once per IMU noise factor; the summary of each (see :mod:`rock_tracking.vio.metrics`)."""
    cfg = config_for(session.meta, config)
    noise = (session.meta.get("imu") or {}).get("noise")
    results: dict[str, Any] = {"edge": "tracker" if template is not None else "oracle", "runs": {}}
    for fac in noise_factors:
        run_cfg = dataclasses.replace(cfg)
        g, a = session.gyro, session.accel
        if fac > 1.0:
            if noise is None:
                raise ConfigError("IMU noise factors > 1 need the recorded noise model (session.json 'imu.noise')")
            g, a = add_imu_noise(session.imu_stamps_ns, g, a, noise, fac, seed)
            run_cfg.gyro_noise_density *= fac
            run_cfg.gyro_bias_random_walk *= fac
            run_cfg.gyro_bias_init_sigma *= fac
            run_cfg.accel_noise_density *= fac
            run_cfg.accel_bias_random_walk *= fac
            run_cfg.accel_bias_init_sigma *= fac
        if template is not None:
            edge: Any = TrackerEdgeSource(EdgeTracker(template, session.camera))
        else:
            edge = OracleEdgeSource(seed=seed)
        bar = tqdm(total=len(session.frames), desc=f"vio imu noise x{fac:g}", unit="frame", disable=not progress)

        def tick(_rec: FrameRecord, bar: Any = bar) -> None:
            bar.update(1)

        recs = replay(session.camera, session.frames, session.imu_stamps_ns, g, a, edge, run_cfg, on_frame=tick)
        bar.close()
        summary = summarise(recs)
        if template is not None:
            em = [r.edge_ms for r in recs if np.isfinite(r.edge_ms)]
            summary["edge_ms_median"] = float(np.median(em)) if em else None
        results["runs"][f"x{fac:g}"] = summary
    return results


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="rosbag2 directory with camera, IMU and ground truth (rockar sim session)")
    parser.add_argument("--json", default=None, help="write the results to this JSON file")
    parser.add_argument("--template", default=None, help="template.json: run the real edge tracker (else an oracle)")
    parser.add_argument("--noise", default="1,2,4", help="IMU noise factors, comma-separated (default 1,2,4)")
    parser.add_argument("--max-frames", type=int, default=None, help="only the first N frames")
    parser.add_argument("--seed", type=int, default=0, help="seed of the added IMU noise and the oracle")


def run(args: argparse.Namespace) -> int:
    try:
        factors = tuple(float(v) for v in str(args.noise).split(",") if v.strip())
    except ValueError as exc:
        raise ConfigError(f"--noise must be comma-separated numbers like 1,2,4, got {args.noise!r}") from exc
    if not factors or any(f < 1.0 for f in factors):
        raise ConfigError(f"--noise factors must be >= 1, got {args.noise!r}")
    tpl = None
    if args.template:
        tpl = load_tracker_model(args.template)
    sess = load_bag_session(args.bag, args.max_frames)
    res = evaluate(sess, template=tpl, noise_factors=factors, seed=args.seed)
    res["bag"] = str(args.bag)
    for name, s in res["runs"].items():
        print(f"IMU noise {name}: frames {s['frames']} sources {s['sources']} segments {len(s['segments'])}")
        for k in (
            "drift_5s_pct",
            "drift_5s_deg",
            "drift_10s_pct",
            "drift_10s_deg",
            "relock_s",
            "jump_m",
            "vio_ms_median",
            "nan_poses",
            "covariance_ok",
        ):
            v = s[k]
            print(f"  {k:16s} {v if v is None or isinstance(v, (bool, int)) else f'{v:.4g}'}")
    if res["edge"] == "oracle":
        print("  (edge: oracle — ground truth while in view; relock_s is the oracle's 5-frame model)")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(res, indent=2, default=float) + "\n")
        print(f"wrote {args.json}")
    return 0
