"""``rockar calibrate camera-imu BAG``: the camera–IMU rotation, time offset, lever arm and IMU biases from a
30–60 s recording of the tablet waved in front of the board or the rock (see :mod:`.camera_imu`).

The camera poses come from the bag: the edge tracker's ``rock/edge/pose`` (recorded with the graph running), or
``rock/ground_truth/camera_pose`` (synthetic sessions).  Writes a calibration file for the ``vio_fallback``
node's ``calibration_file`` parameter; quantities the motion did not observe keep the prior (``--prior``
file, or the nominal ``--mounting``) and a warning says so.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from rock_geometry.errors import ConfigError, RockARError
from rock_msgs_py import contract as C
from rock_msgs_py.pose_msgs import pose_cov_stamped_to_matrix, pose_stamped_to_matrix
from rock_tracking.bag import BagReader, decode, open_bag, stamp_ns
from rock_tracking.calib.camera_imu import estimate_camera_imu
from rock_tracking.vio.calibration import DEFAULT_MOUNTING, NOMINAL_MOUNTINGS, load_calibration, nominal_T_camera_imu

POSE_TOPICS = {"edge": C.TOPIC_EDGE_POSE, "gt": C.TOPIC_GT_POSE}


def read_imu(bag: BagReader, where: str) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """IMU stamps [s], gyro and accel (N,3) from ``imu/data_raw``; ConfigError when the bag has none."""
    t, g, a = [], [], []
    for m in bag.messages([C.TOPIC_IMU]):
        msg = decode(m)
        t.append(stamp_ns(msg.header) * 1e-9)
        w, f = msg.angular_velocity, msg.linear_acceleration
        g.append((w.x, w.y, w.z))
        a.append((f.x, f.y, f.z))
    if not t:
        raise ConfigError(
            f"{where}: no {C.TOPIC_IMU} messages (topics: {sorted(bag.topics)}); record the IMU "
            "with the camera (rockar record, graph_tablet.yaml)"
        )
    return np.asarray(t), np.asarray(g, dtype=np.float64), np.asarray(a, dtype=np.float64)


def read_poses(bag: BagReader, which: str, where: str) -> tuple[str, NDArray[np.float64], NDArray[np.float64]]:
    """(topic, stamps [s], T_world_camera (N,4,4)); ``which``: edge, gt or auto (edge, else gt)."""
    names = {t.lstrip("/") for t in bag.topics}
    order = ["edge", "gt"] if which == "auto" else [which]
    for key in order:
        topic = POSE_TOPICS[key]
        if topic not in names:
            continue
        stamps, Ts = [], []
        for m in bag.messages([topic]):
            msg = decode(m)
            T = pose_cov_stamped_to_matrix(msg)[0] if key == "edge" else pose_stamped_to_matrix(msg)
            stamps.append(stamp_ns(msg.header) * 1e-9)
            Ts.append(T)
        if stamps:
            return topic, np.asarray(stamps), np.asarray(Ts, dtype=np.float64)
    wanted = " or ".join(POSE_TOPICS[k] for k in order)
    raise ConfigError(
        f"{where}: no camera poses ({wanted}); record the graph with the edge tracker running "
        "(rock/edge/pose) while the board or the rock is tracked"
    )


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", type=Path, help="rosbag2 directory or .mcap with imu/data_raw and camera poses")
    p.add_argument("--out", required=True, type=Path, help="calibration file to write (vio_fallback calibration_file)")
    p.add_argument(
        "--poses",
        choices=("auto", "edge", "gt"),
        default="auto",
        help="edge = rock/edge/pose, gt = rock/ground_truth/camera_pose (synthetic sessions)",
    )
    p.add_argument(
        "--prior",
        type=Path,
        default=None,
        help="an earlier calibration file: the prior of what the "
        "motion does not observe, and its noise densities are kept",
    )
    p.add_argument(
        "--mounting",
        choices=sorted(NOMINAL_MOUNTINGS),
        default=DEFAULT_MOUNTING,
        help="nominal mounting used as the prior without --prior",
    )
    p.add_argument("--max-offset-ms", type=float, default=100.0, help="time offset search range +- [ms]")


def run(args: argparse.Namespace) -> int:
    try:
        if not args.bag.exists():
            raise ConfigError(f"{args.bag}: no such bag")
        bag = open_bag(args.bag)
        ti, g, a = read_imu(bag, str(args.bag))
        topic, ts, Ts = read_poses(bag, args.poses, str(args.bag))
        prior = load_calibration(args.prior) if args.prior else None
        T0 = (
            prior.T_camera_imu
            if prior is not None and prior.T_camera_imu is not None
            else nominal_T_camera_imu(args.mounting)
        )
        d0 = prior.camera_time_offset_s if prior is not None and prior.camera_time_offset_s is not None else 0.0
        print(f"{args.bag}: {len(ti)} IMU samples, {len(ts)} poses from {topic}", file=sys.stderr)
        res = estimate_camera_imu(
            ts, Ts, ti, g, a, prior_T_camera_imu=T0, prior_time_offset_s=d0, max_offset_s=args.max_offset_ms * 1e-3
        )
        print(res.report())
        cal = res.calibration(source=f"rockar calibrate camera-imu {args.bag.name} ({topic})")
        if prior is not None:  # keep the noise densities of the earlier file
            for key in ("gyro_noise_density", "accel_noise_density", "gyro_bias_random_walk", "accel_bias_random_walk"):
                setattr(cal, key, getattr(prior, key))
            if prior.estimated.get("noise"):
                cal.estimated["noise"] = True
        args.out.parent.mkdir(parents=True, exist_ok=True)
        cal.save(args.out)
    except RockARError as exc:
        print(f"rockar calibrate camera-imu: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}; use it with vio_fallback's calibration_file (docs/CALIBRATION.md)")
    return 0
