#!/usr/bin/env python3
"""Print the timeline of each sample bag (from its session.json) as Markdown, for bags/README.md.

Usage: .venv/bin/python bags/describe.py [BAG ...]   (default: front look_away low_light)
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def fmt(iv: list[list[float]]) -> str:
    return ", ".join(f"{a:.2f}–{b:.2f} s" for a, b in iv) or "—"


def describe(bag: Path) -> str:
    m = json.loads((bag / "session.json").read_text())
    if m.get("format_version") != 1:
        raise SystemExit(f"{bag}/session.json: unsupported format_version {m.get('format_version')!r}")
    tl = m["timeline"]
    size = sum(p.stat().st_size for p in bag.rglob("*") if p.is_file())
    lines = [
        f"### `{bag.name}/` — scenario `{m['scenario']}`, seed {m['seed']}",
        "",
        f"- {m['seconds']:.2f} s, {m['camera']['frames']} frames at {m['camera']['rate_hz']:g} Hz, "
        f"IMU {m['imu']['rate_hz']:g} Hz; {m['illuminance_lux']:g} lux (exposure {1000 * m['exposure_s']:.1f} ms); "
        f"{size / 1e6:.1f} MB",
        "- init hold (initialisation possible): "
        + fmt([[p["t0"], p["t1"]] for p in tl["phases"] if p["label"] == "init"])
        + f", max deviation from the predefined pose {tl['init_hold_max_deviation']['deg']:.2f}° / "
        f"{1000 * tl['init_hold_max_deviation']['m']:.1f} mm",
        "- phases: " + "; ".join(f"{p['label']} {p['t0']:.2f}–{p['t1']:.2f} s" for p in tl["phases"]),
        f"- target (the init view's patch of cliff) ≥ 50 % in view: {fmt(tl['target_in_view'])}",
        f"- target partly (1–50 %) in view: {fmt(tl['target_partly_in_view'])}",
        f"- target out of view: {fmt(tl['target_out_of_view'])}",
        f"- smallest visible share of the target while tracking: {tl['target_visible_fraction_min_in_track']}",
        f"- peak angular rate {tl['peak_angular_rate_deg_s']:.0f} °/s, peak speed {tl['peak_speed_m_s']:.2f} m/s; "
        f"last frame {tl['end_offset_from_init']['deg']:.1f}° / {100 * tl['end_offset_from_init']['m']:.0f} cm "
        "from the predefined pose",
        "",
    ]
    return "\n".join(lines)


def main() -> int:
    names = sys.argv[1:] or ["front", "look_away", "low_light"]
    print("\n".join(describe(HERE / n if not Path(n).is_dir() else Path(n)) for n in names))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
