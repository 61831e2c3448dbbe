"""``rockar calibrate imu-noise BAG``: IMU noise densities (Allan deviation) from a static recording, with a
plot; writes / updates the calibration file's noise keys (see :mod:`.imu_noise`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from rock_geometry.errors import ConfigError, RockARError
from rock_tracking.bag import open_bag
from rock_tracking.calib.imu_noise import allan_noise, plot_allan
from rock_tracking.vio.calibration import CameraImuCalibration, load_calibration
from rockar_tools.cli_calib_camera_imu import read_imu


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", type=Path, help="rosbag2 directory or .mcap with imu/data_raw, the tablet lying still")
    p.add_argument(
        "--out",
        required=True,
        type=Path,
        help="calibration file: created, or its noise keys updated (the other keys are kept)",
    )
    p.add_argument("--plot", type=Path, default=None, help="Allan deviation plot PNG (default: next to --out)")


def run(args: argparse.Namespace) -> int:
    try:
        if not args.bag.exists():
            raise ConfigError(f"{args.bag}: no such bag")
        t, g, a = read_imu(open_bag(args.bag), str(args.bag))
        res = allan_noise(t, g, a)
        print(res.report())
        cal = load_calibration(args.out) if args.out.exists() else CameraImuCalibration(source="rockar calibrate")
        values = {
            "gyro_noise_density": res.gyro.noise_density,
            "accel_noise_density": res.accel.noise_density,
            "gyro_bias_random_walk": res.gyro.random_walk,
            "accel_bias_random_walk": res.accel.random_walk,
        }
        for key, v in values.items():
            if np.isfinite(v) and v > 0:
                setattr(cal, key, float(v))
        cal.estimated["noise"] = True
        cal.extra["allan"] = {"bag": args.bag.name, "seconds": round(res.seconds, 1), "warnings": res.warnings}
        cal.validate(str(args.out))
        args.out.parent.mkdir(parents=True, exist_ok=True)
        cal.save(args.out)
        plot = args.plot or args.out.with_name(args.out.stem + "_allan.png")
        plot_allan(res, plot)
    except RockARError as exc:
        print(f"rockar calibrate imu-noise: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.out} (noise densities) and {plot}")
    return 0
