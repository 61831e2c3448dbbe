"""The tracker's accuracy over more seeds and every light level (issue 28 §1, a study, not a timed bench).

``python -m rockar_tools.bench_tracker_study --seeds 0-5 --cache DIR [--set key=value ...] [--json PATH]``

Per (site seed, illuminance) sequence: the bench's DFN site and Pro-SP template
(:func:`.bench_tracker._site_scenario`), the bench's 40-frame hand-held path for that seed
(``trajectory`` from ``default_rng(1000 + seed)``; in sun, seeds 0–2 are the bench's own sequences),
tracked from the template's initial pose.  Reported: the median translation error (% of the
camera–target distance), the median rotation error, the reprojection p95 and, from the full-resolution
search run at the **ground-truth** pose of every 4th frame, the share of matched sites that took a
line pair's midpoint (``paired``), the share whose sub-pixel parabola sat at its ±0.5 px clamp
(``clamped``) and the median |offset| from the projected template edge.  The rendered frames (grey)
are cached in ``--cache`` so that variants compare on identical images.  ``--set`` overrides
:class:`~rock_tracking.tracker.TrackerConfig` fields.
"""

from __future__ import annotations

import argparse
import json
import pickle
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rock_geometry.pose import invert
from rock_tracking.tracker import EdgeTracker, TrackerConfig
from rock_tracking.tracker.moving_edges import SiteState
from rockar_tools.eval_tracker import Frame, evaluate_frames

F64 = NDArray[np.float64]
LUX = (141.0, 790.0, 850.0, 6650.0)
FRAMES = 40


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out.extend(range(int(a), int(b or a) + 1))
    return out


def load_sequence(cache: Path, seed: int, lux: float) -> tuple[Any, Any, NDArray[np.uint8], F64]:
    """(template, camera, grey frames (N, H, W), ground-truth T_slope_camera (N, 4, 4)); rendered once."""
    import cv2

    from rockar_tools.bench_tracker import _site_scenario, trajectory

    cache.mkdir(parents=True, exist_ok=True)
    tp, fp = cache / f"tpl{seed}.pkl", cache / f"s{seed}_{int(lux)}.npz"
    if tp.exists() and fp.exists():
        with tp.open("rb") as f:
            d = pickle.load(f)  # our own scratch cache
        z = np.load(fp)
        return d["tpl"], d["cam"], z["gray"], z["T"]
    templates, cam, render, _ = _site_scenario(seed)
    tpl = templates["PRO_SP"]
    with tp.open("wb") as f:
        pickle.dump({"tpl": tpl, "cam": cam}, f)
    T0 = np.asarray(tpl.T_slope_camera_init)
    out = None
    for lx in LUX:
        rng = np.random.default_rng(1000 + seed)
        path = trajectory(T0, FRAMES, rng)
        gray = np.stack([cv2.cvtColor(np.ascontiguousarray(render(T, lx, rng)), cv2.COLOR_RGB2GRAY) for T in path])
        np.savez(cache / f"s{seed}_{int(lx)}.npz", gray=gray, T=np.stack(path))
        if lx == lux:
            out = (gray, np.stack(path))
    assert out is not None
    return tpl, cam, np.asarray(out[0], dtype=np.uint8), out[1]


def search_at_truth(tpl: Any, cam: Any, gray: NDArray[np.uint8], T_gt: F64, cfg: TrackerConfig) -> dict[str, float]:
    """The full-resolution search (tracking range) at the ground-truth pose: paired / clamped shares, |offset|."""
    trk = EdgeTracker(tpl, cam, cfg)
    levels = trk._frame_levels(gray, 1)
    m = trk._measure(levels, invert(T_gt), [(0, cfg.search_range_px)], tracking=True)
    buf = trk._buf
    n = len(m.site_states)
    st, fl, off = buf.state[:n], buf.flags[:n], buf.offset[:n]
    ok = (st == SiteState.OK) | (st == SiteState.OUTLIER)
    edge = buf.edge[:n][ok]
    per_edge = [float(np.median(off[ok][edge == e])) for e in np.unique(edge) if np.count_nonzero(edge == e) >= 3]
    return {
        "edge_bias": float(np.median(np.abs(per_edge))) if per_edge else float("nan"),
        "sites": float(ok.sum()),
        "paired": float(np.count_nonzero(fl[ok] & 1)),
        "clamped": float(np.count_nonzero(fl[ok] & 2)),
        "abs_offset": float(np.median(np.abs(off[ok]))) if ok.any() else float("nan"),
    }


def study(seeds: list[int], cache: Path, cfg: TrackerConfig, every: int = 4) -> list[dict[str, Any]]:
    rows = []
    for seed in seeds:
        for lux in LUX:
            tpl, cam, gray, T = load_sequence(cache, seed, lux)
            frames = [Frame(int(i * 33_333_333), gray[i], T[i]) for i in range(len(gray))]
            m = evaluate_frames(tpl, cam, frames, cfg, fps=30.0)
            diag = [search_at_truth(tpl, cam, gray[i], T[i], cfg) for i in range(0, len(gray), every)]
            sites = sum(d["sites"] for d in diag)
            rows.append(
                {
                    "seed": seed,
                    "lux": lux,
                    "t_pct": float(m["t_err_median_pct"]),
                    "r_deg": float(m["r_err_median_deg"]),
                    "reproj_p95_px": float(m["reproj_p95_px"]),
                    "tracked": int(m["frames_tracked"]),
                    "t_pct_series": [float(v) for v in m["t_pct"]],
                    "r_deg_series": [float(v) for v in m["r_err"]],
                    "cpu_ms_median": float(np.median(m["cpu_ms"])) if len(m["cpu_ms"]) else float("nan"),
                    "paired": sum(d["paired"] for d in diag) / max(sites, 1.0),
                    "clamped": sum(d["clamped"] for d in diag) / max(sites, 1.0),
                    "abs_offset_px": float(np.nanmedian([d["abs_offset"] for d in diag])),
                    "edge_bias_px": float(np.nanmedian([d["edge_bias"] for d in diag])),
                }
            )
            r = rows[-1]
            print(
                f"seed {seed} {lux:>6.0f} lux: t {r['t_pct']:.3f} %  r {r['r_deg']:.3f} deg  reproj p95 "
                f"{r['reproj_p95_px']:.2f} px  tracked {r['tracked']}  paired {r['paired']:.2f}  clamped "
                f"{r['clamped']:.2f}  |off| {r['abs_offset_px']:.2f} px  edge bias {r['edge_bias_px']:.2f} px",
                flush=True,
            )
    return rows


def summary(rows: list[dict[str, Any]]) -> dict[str, float]:
    """Pooled medians over every tracked frame of every sequence, and the medians of the per-sequence figures."""
    t = np.concatenate([np.asarray(r["t_pct_series"], float) for r in rows])
    rr = np.concatenate([np.asarray(r["r_deg_series"], float) for r in rows])
    return {
        "t_pct_pooled": float(np.nanmedian(t)),
        "r_deg_pooled": float(np.nanmedian(rr)),
        "t_pct_median_of_sequences": float(np.median([r["t_pct"] for r in rows])),
        "r_deg_median_of_sequences": float(np.median([r["r_deg"] for r in rows])),
        "reproj_p95_median": float(np.median([r["reproj_p95_px"] for r in rows])),
        "paired_median": float(np.median([r["paired"] for r in rows])),
        "clamped_median": float(np.median([r["clamped"] for r in rows])),
    }


def _value(text: str) -> Any:
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    return text


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="0-5")
    p.add_argument("--cache", type=Path, required=True, help="directory of the rendered frames (made if missing)")
    p.add_argument("--set", action="append", default=[], help="a TrackerConfig field: key=value")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    kw = {k: _value(v) for k, _, v in (s.partition("=") for s in args.set)}
    cfg = TrackerConfig(**kw)
    rows = study(_seeds(args.seeds), args.cache, cfg)
    summ = summary(rows)
    print(json.dumps(summ, indent=1))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"config": kw, "summary": summ, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
