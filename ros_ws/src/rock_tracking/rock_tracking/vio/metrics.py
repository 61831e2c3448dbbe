"""Look-away metrics of a VIO fallback run (``rockar eval vio`` / ``rockar bench vio``).

An *out-of-view segment* is a maximal run of frames whose source is not EDGE after the edge
tracker has locked once; it starts at the loss and ends at the re-lock (or the end of the run).
Per segment:

- drift of the VIO pose (continued from the last edge pose, as the arbiter sees it) against
  the ground truth at ``h`` = 5 s and 10 s after the loss: translation [m] and as % of the
  distance travelled since the loss (ground-truth path length), rotation [deg];
- the error the VIO starts from (``loss_m`` [m], ``loss_deg`` [deg]): that of its pose on the first frame
  after the loss, inherited from the edge tracker's last poses; the drift at ``h`` includes it, so a
  drift close to it was inherited rather than grown out of view;
- re-lock time: from the target being back in view (the first frame of the final in-view run
  before the re-lock) to the first EDGE frame [s];
- the correction jump at the re-lock [m], [deg];
- whether every covariance stayed finite and bounded.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rock_geometry.pose import so3_log
from rock_tracking.vio.replay import FrameRecord

__all__ = ["segment_metrics", "summarise"]

HORIZONS_S = (5.0, 10.0)


def _err(T_est: np.ndarray, T_gt: np.ndarray) -> tuple[float, float]:
    dt = float(np.linalg.norm(T_est[:3, 3] - T_gt[:3, 3]))
    dr = float(np.rad2deg(np.linalg.norm(so3_log(T_gt[:3, :3].T @ T_est[:3, :3]))))
    return dt, dr


def segment_metrics(records: list[FrameRecord], max_sigma_m: float = 1e3) -> list[dict[str, Any]]:
    """One dict per out-of-view segment (see the module docstring)."""
    src = [r.source for r in records]
    first_edge = next((i for i, s in enumerate(src) if s == "EDGE"), None)
    if first_edge is None:
        return []
    segs: list[tuple[int, int]] = []
    i = first_edge
    n = len(records)
    while i < n:
        if src[i] != "EDGE":
            j = i
            while j < n and src[j] != "EDGE":
                j += 1
            segs.append((i, j))  # frames i..j-1 not EDGE; j = re-lock frame (or n)
            i = j
        else:
            i += 1
    out = []
    for a, b in segs:
        t0 = records[a].stamp_ns
        seg: dict[str, Any] = {
            "t_loss_s": (t0 - records[0].stamp_ns) * 1e-9,
            "duration_s": ((records[b].stamp_ns if b < n else records[-1].stamp_ns) - t0) * 1e-9,
        }
        gts = [records[k].T_gt for k in range(a - 1, b)]
        if all(g is not None for g in gts):
            P = np.array([g[:3, 3] for g in gts])  # type: ignore[index]
            path = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
            for h in HORIZONS_S:
                k = next((k for k in range(a, b) if (records[k].stamp_ns - t0) * 1e-9 >= h), None)
                key = f"{int(h)}s"
                if k is None:
                    seg[f"drift_{key}_m"] = seg[f"drift_{key}_pct"] = seg[f"drift_{key}_deg"] = None
                    continue
                et, er = _err(records[k].T_vio, records[k].T_gt)  # type: ignore[arg-type]
                dist = float(path[k - a + 1])
                seg[f"drift_{key}_m"] = et
                seg[f"drift_{key}_deg"] = er
                seg[f"drift_{key}_pct"] = 100.0 * et / dist if dist > 1e-6 else None
                seg[f"distance_{key}_m"] = dist
            et, er = _err(records[b - 1].T_vio, records[b - 1].T_gt)  # type: ignore[arg-type]
            seg["drift_end_m"], seg["drift_end_deg"] = et, er
            seg["loss_m"], seg["loss_deg"] = _err(records[a].T_vio, records[a].T_gt)  # type: ignore[arg-type]
        relocked = b < n
        seg["relocked"] = relocked
        if relocked:
            seg["jump_m"] = records[b].jump_m
            seg["jump_deg"] = records[b].jump_deg
            iv = [records[k].in_view for k in range(a, b + 1)]
            if iv[-1] is not None and any(v for v in iv):
                k = b
                while k - 1 >= a and records[k - 1].in_view:
                    k -= 1
                seg["relock_s"] = (records[b].stamp_ns - records[k].stamp_ns) * 1e-9
            else:
                seg["relock_s"] = None
        covs = [r.cov_vio for r in records[a:b]] + [r.cov_out for r in records[a:b]]
        fin = all(np.all(np.isfinite(c)) for c in covs)
        seg["covariance_finite"] = bool(fin)
        seg["max_sigma_m"] = float(max(np.sqrt(np.max(np.diag(c)[:3])) for c in covs)) if covs and fin else None
        seg["covariance_bounded"] = bool(fin and seg["max_sigma_m"] is not None and seg["max_sigma_m"] < max_sigma_m)
        seg["sources"] = {s: int(sum(1 for r in records[a:b] if r.source == s)) for s in ("VIO", "NONE")}
        out.append(seg)
    return out


def _med(vals: list[Any]) -> float | None:
    v = [float(x) for x in vals if x is not None and np.isfinite(x)]
    return float(np.median(v)) if v else None


def summarise(records: list[FrameRecord]) -> dict[str, Any]:
    """Run-level figures: medians over the segments, frame counts, time per frame, NaN checks."""
    segs = segment_metrics(records)
    ms = np.array([r.ms for r in records])
    cpu = np.array([r.cpu_ms for r in records])
    nan_pose = sum(1 for r in records if not np.all(np.isfinite(r.T_out)))
    out: dict[str, Any] = {
        "frames": len(records),
        "sources": {s: int(sum(1 for r in records if r.source == s)) for s in ("EDGE", "VIO", "NONE")},
        "segments": segs,
        "vio_ms_median": float(np.median(ms)) if len(ms) else None,
        "vio_ms_p95": float(np.percentile(ms, 95)) if len(ms) else None,
        "vio_cpu_ms_median": float(np.median(cpu)) if len(cpu) else None,
        # EDGE frames: core time until the pose is known (published), and how much earlier than the whole frame
        "edge_pose_ms_median": _med([r.pose_ms for r in records if r.source == "EDGE"]),
        "edge_pose_earlier_ms_median": _med([r.ms - r.pose_ms for r in records if r.source == "EDGE"]),
        "nan_poses": int(nan_pose),
        "covariance_ok": bool(all(s["covariance_finite"] and s["covariance_bounded"] for s in segs)),
    }
    for key in (
        "drift_5s_m",
        "drift_5s_pct",
        "drift_5s_deg",
        "drift_10s_m",
        "drift_10s_pct",
        "drift_10s_deg",
        "loss_m",
        "loss_deg",
        "relock_s",
        "jump_m",
        "jump_deg",
    ):
        out[key] = _med([s.get(key) for s in segs])
    return out
