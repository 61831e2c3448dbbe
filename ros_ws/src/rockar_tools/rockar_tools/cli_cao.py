"""``rockar template export-cao T --out M.cao``: a RockAR template as a ViSP .cao model."""

from __future__ import annotations

import argparse
import sys

import numpy as np
from scipy.spatial.transform import Rotation

from rock_geometry.errors import RockARError
from rock_geometry.template import load_template
from rock_susceptibility.template.cao import write_cao


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("template", help="template.json (or its directory)")
    parser.add_argument("--out", required=True, help="the .cao file to write")
    parser.add_argument("--pose-out", default=None, help="also write ViSP's initial pose cMo as a .pos file")


def run(args: argparse.Namespace) -> int:
    try:
        t = load_template(args.template)
        path = write_cao(t, args.out)
    except RockARError as exc:
        print(f"rockar template export-cao: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {path} ({len(t)} segments)")
    if args.pose_out:
        cMo = np.linalg.inv(t.T_slope_camera_init)
        tu = Rotation.from_matrix(cMo[:3, :3]).as_rotvec()
        with open(args.pose_out, "w") as fh:
            fh.write(" ".join(f"{x:.9g}" for x in np.concatenate([cMo[:3, 3], tu])) + "\n")
        print(f"wrote {args.pose_out} (cMo: tx ty tz tux tuy tuz)")
    return 0
