"""``rockar calibrate board``: print the calibration board as a PDF at its true size (see :mod:`.camera`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rock_geometry.errors import RockARError
from rock_tracking.calib.camera import write_board_pdf
from rockar_tools.cli_calib_camera import add_board_arguments, board_from_args


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, type=Path, help="PDF to write")
    p.add_argument("--paper", default="A4", choices=("A4", "A3", "letter"), help="paper size (landscape)")
    add_board_arguments(p)


def run(args: argparse.Namespace) -> int:
    try:
        spec = board_from_args(args)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        write_board_pdf(spec, args.out, args.paper)
    except RockARError as exc:
        print(f"rockar calibrate board: {exc}", file=sys.stderr)
        return 2
    print(
        f"wrote {args.out}: {spec.describe()}; print at 100 % (actual size) and check one square with a ruler; "
        "calibrate with the same --board/--squares/--square-mm/--marker-mm/--dictionary"
    )
    return 0
