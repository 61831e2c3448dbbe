"""``rockar template import-cao M.cao --init-pose POSE --camera CAM.yaml --out T``: a ViSP model as a template.

POSE is ViSP's ``cMo`` (the model's pose in the camera frame): a ``.pos`` file of
6 numbers (tx ty tz [m], theta-u [rad]) or a 3x4 / 4x4 matrix file.  The model
frame becomes the slope frame, so ``T_slope_camera_init = inverse(cMo)``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rock_geometry.errors import RockARError
from rock_geometry.template import camera_dict, save_template
from rock_susceptibility.template.cao import import_cao, load_pose_file


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("cao", help="ViSP .cao model (V1)")
    parser.add_argument("--init-pose", required=True, help="cMo: .pos (6 numbers) or a 3x4 / 4x4 matrix file")
    parser.add_argument("--camera", required=True, help="camera YAML (camera_calibration_parsers layout)")
    parser.add_argument("--out", required=True, help="template.json to write (or a directory)")


def run(args: argparse.Namespace) -> int:
    try:
        # lazy: rock_geometry.camera loads ROS message packages, which need rosenv applied first
        from rock_msgs_py import rosenv

        rosenv.apply()
        from rock_geometry.camera import PinholeCamera

        cam = PinholeCamera.from_yaml(args.camera)
        camera = camera_dict(cam.K, cam.width, cam.height, cam.D, cam.distortion_model)
        cMo = load_pose_file(args.init_pose)
        t = import_cao(args.cao, cMo=cMo, camera=camera)
        out = Path(args.out)
        path = save_template(t, out if out.suffix == ".json" else out / "template.json")
    except (RockARError, OSError) as exc:
        print(f"rockar template import-cao: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {path}: {len(t)} segments from {args.cao}")
    return 0
