"""Analyse a recorded field session and write its report (PNG figures + markdown + HTML).

Input: a bag recorded from the running graph (``rockar record`` / the demo),
holding the camera stream, ``rock/camera_pose`` + its status, the edge tracker
status, ground truth when the session is synthetic, and the overlay stream.

Figures of merit:

- pose source over time (EDGE / VIO / NONE) and the edge tracker's inlier ratio;
- pose error against ground truth (translation [m] and rotation [deg]) per frame,
  matched by stamp;
- end-to-end latency: for every overlay frame, the bag's log time of the overlay
  minus its log time of the camera frame with the same stamp (both the
  recorder's DDS reception times on one clock, so they compare);
- message counts per topic.

Pure module (no rclpy): it reads bags through :mod:`rock_tracking.bag`.
"""

from __future__ import annotations

import html
import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rock_msgs_py import contract as C
from rock_msgs_py.pose_msgs import pose_cov_stamped_to_matrix, pose_stamped_to_matrix, stamp_to_ns
from rock_tracking.bag import BagReader, decode, open_bag
from rock_tracking.video import webm_copy

SOURCES = (C.POSE_SOURCE_EDGE, C.POSE_SOURCE_VIO, C.POSE_SOURCE_NONE)


def _status_values(msg: Any) -> dict[str, str]:
    values: dict[str, str] = {}
    for status in msg.status:
        for kv in status.values:
            values[kv.key] = kv.value
    return values


def rotation_error_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle of ``R_a^T R_b`` [deg]."""
    c = (np.trace(R_a.T @ R_b) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


@dataclass
class SessionAnalysis:
    """Everything the report shows, as arrays (times in s from the first camera frame)."""

    bag: str
    counts: dict[str, int]
    duration_s: float
    t0_ns: int
    pose_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    pose_source: list[str] = field(default_factory=list)
    edge_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    edge_inlier: np.ndarray = field(default_factory=lambda: np.zeros(0))
    edge_state: list[str] = field(default_factory=list)
    err_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    err_trans_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    err_rot_deg: np.ndarray = field(default_factory=lambda: np.zeros(0))
    err_source: list[str] = field(default_factory=list)
    latency_ms: np.ndarray = field(default_factory=lambda: np.zeros(0))
    camera_frames: int = 0
    overlay_frames: int = 0

    def summary(self) -> dict[str, Any]:
        def stats(a: np.ndarray) -> dict[str, float | None]:
            if a.size == 0:
                return {"median": None, "p95": None, "max": None}
            return {
                "median": float(np.median(a)),
                "p95": float(np.percentile(a, 95)),
                "max": float(np.max(a)),
            }

        share = {s: (self.pose_source.count(s) / len(self.pose_source) if self.pose_source else 0.0) for s in SOURCES}
        by_source = {}
        for s in SOURCES:
            mask = np.array([x == s for x in self.err_source], dtype=bool)
            by_source[s] = {
                "frames": int(mask.sum()),
                "trans_m": stats(self.err_trans_m[mask]) if mask.size else stats(np.zeros(0)),
                "rot_deg": stats(self.err_rot_deg[mask]) if mask.size else stats(np.zeros(0)),
            }
        return {
            "bag": self.bag,
            "duration_s": self.duration_s,
            "camera_frames": self.camera_frames,
            "overlay_frames": self.overlay_frames,
            "poses": len(self.pose_source),
            "pose_source_share": share,
            "edge_inlier_ratio_mean": float(np.mean(self.edge_inlier)) if self.edge_inlier.size else None,
            "pose_error_trans_m": stats(self.err_trans_m),
            "pose_error_rot_deg": stats(self.err_rot_deg),
            "pose_error_by_source": by_source,
            "e2e_latency_ms": stats(self.latency_ms),
            "counts": self.counts,
        }


def _abs(topic: str) -> str:
    return "/" + topic.lstrip("/")


CAMERA_TOPICS = {_abs(C.TOPIC_IMAGE), _abs(C.TOPIC_IMAGE_COMPRESSED)}
OVERLAY_TOPICS = {_abs(C.TOPIC_OVERLAY), _abs(C.TOPIC_OVERLAY_COMPRESSED)}


@dataclass
class _SessionMessages:
    """The report's inputs read from a bag (times in ns: stamps, or the recorder's log times)."""

    #: image stamp -> recorder receive times of the camera frame (several when a bag is replayed in a loop)
    cam_log: dict[int, list[int]] = field(default_factory=dict)
    #: overlay topic -> (image stamp, log time) of each overlay frame
    overlay_log: dict[str, list[tuple[int, int]]] = field(default_factory=lambda: {t: [] for t in OVERLAY_TOPICS})
    poses: list[tuple[int, NDArray[np.float64]]] = field(default_factory=list)
    gt: dict[int, NDArray[np.float64]] = field(default_factory=dict)
    #: (log time, pose source) of each pose status
    status: list[tuple[int, str]] = field(default_factory=list)
    #: (log time, inlier ratio, state) of each edge tracker result
    edge: list[tuple[int, float, str]] = field(default_factory=list)


def _read_session(reader: BagReader) -> _SessionMessages:
    """One pass over the topics the report uses."""
    topics = reader.topics
    wanted = [
        *CAMERA_TOPICS,
        *OVERLAY_TOPICS,
        _abs(C.TOPIC_CAMERA_POSE),
        _abs(C.TOPIC_CAMERA_POSE_STATUS),
        _abs(C.TOPIC_EDGE_STATUS),
        _abs(C.TOPIC_GT_POSE),
    ]
    out = _SessionMessages()
    for m in reader.messages([t for t in wanted if t in topics]):
        if m.topic in CAMERA_TOPICS or m.topic in OVERLAY_TOPICS:
            msg = decode(m)
            stamp = stamp_to_ns(msg.header.stamp)
            if m.topic in CAMERA_TOPICS:
                out.cam_log.setdefault(stamp, []).append(m.log_time_ns)
            else:
                out.overlay_log[m.topic].append((stamp, m.log_time_ns))
        elif m.topic == _abs(C.TOPIC_CAMERA_POSE):
            msg = decode(m)
            try:
                T, _ = pose_cov_stamped_to_matrix(msg)
            except Exception:  # a NaN pose is a finding of the report, not a crash
                continue
            out.poses.append((stamp_to_ns(msg.header.stamp), T))
        elif m.topic == _abs(C.TOPIC_GT_POSE):
            msg = decode(m)
            out.gt[stamp_to_ns(msg.header.stamp)] = pose_stamped_to_matrix(msg)
        elif m.topic == _abs(C.TOPIC_CAMERA_POSE_STATUS):
            values = _status_values(decode(m))
            out.status.append((m.log_time_ns, values.get("source", C.POSE_SOURCE_NONE)))
        elif m.topic == _abs(C.TOPIC_EDGE_STATUS):
            values = _status_values(decode(m))
            try:
                ratio = float(values.get("inlier_ratio", "nan"))
            except ValueError:
                ratio = float("nan")
            if values.get("state") != C.EDGE_STATE_SKIPPED:  # a frame the busy tracker dropped: no result
                out.edge.append((m.log_time_ns, ratio, values.get("state", "")))
    return out


def _pose_sources(ms: _SessionMessages, t0: int, log0: int) -> list[str]:
    """Per pose, the source of the latest status received before it (on the recorder clock)."""
    status = sorted(ms.status)
    st_times = np.array([s[0] for s in status], dtype=np.int64)
    out: list[str] = []
    for stamp, _ in ms.poses:
        log_t = ms.cam_log[stamp][0] if stamp in ms.cam_log else log0 + (stamp - t0)
        i = int(np.searchsorted(st_times, log_t, side="right")) - 1 if st_times.size else -1
        out.append(status[i][1] if i >= 0 else (status[0][1] if status else C.POSE_SOURCE_NONE))
    return out


def _overlay_latency(ms: _SessionMessages) -> tuple[NDArray[np.float64], int]:
    """(latency [ms] per overlay frame with a camera frame, overlay frames) of the raw overlay topic, else
    the compressed one: overlay log time minus that of the latest camera frame with its stamp before it."""
    for topic in (_abs(C.TOPIC_OVERLAY), _abs(C.TOPIC_OVERLAY_COMPRESSED)):
        if ms.overlay_log.get(topic):
            lat = []
            for s, lt in ms.overlay_log[topic]:
                before = [c for c in ms.cam_log.get(s, []) if c <= lt]
                if before:
                    lat.append((lt - max(before)) * 1e-6)
            return np.array(lat), len(ms.overlay_log[topic])
    return np.zeros(0), 0


def analyse_session(bag_path: str | Path) -> SessionAnalysis:
    """Read a recorded session bag and compute the report's series."""
    reader = open_bag(bag_path)
    ms = _read_session(reader)
    cam_log, poses, gt = ms.cam_log, ms.poses, ms.gt
    t0 = min(cam_log) if cam_log else (poses[0][0] if poses else 0)
    log0 = min(min(v) for v in cam_log.values()) if cam_log else 0
    an = SessionAnalysis(
        bag=str(bag_path),
        counts={name: n for name, (_, n) in reader.topics.items()},
        duration_s=reader.duration_ns * 1e-9,
        t0_ns=t0,
        camera_frames=sum(len(v) for v in cam_log.values()),
    )
    src_for_pose = _pose_sources(ms, t0, log0)
    an.pose_t = np.array([(s - t0) * 1e-9 for s, _ in poses])
    an.pose_source = src_for_pose
    if ms.edge:
        an.edge_t = np.array([(t - log0) * 1e-9 for t, _, _ in ms.edge])
        an.edge_inlier = np.array([r for _, r, _ in ms.edge])
        an.edge_state = [s for _, _, s in ms.edge]
    errs = [
        (s, np.linalg.norm(T[:3, 3] - gt[s][:3, 3]), rotation_error_deg(T[:3, :3], gt[s][:3, :3]), src)
        for (s, T), src in zip(poses, src_for_pose, strict=True)
        if s in gt and src != C.POSE_SOURCE_NONE
    ]
    if errs:
        an.err_t = np.array([(s - t0) * 1e-9 for s, *_ in errs])
        an.err_trans_m = np.array([e[1] for e in errs])
        an.err_rot_deg = np.array([e[2] for e in errs])
        an.err_source = [e[3] for e in errs]
    latency, overlay_frames = _overlay_latency(ms)
    if overlay_frames:
        an.latency_ms, an.overlay_frames = latency, overlay_frames
    return an


def plot_session(an: SessionAnalysis, out_dir: Path) -> list[Path]:
    """The report's figures as PNGs in ``out_dir``; returns their paths."""
    # Imported here: matplotlib with pyplot takes about 1.4 s to import (measured), and only this function plots.
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    colours = {C.POSE_SOURCE_EDGE: "tab:green", C.POSE_SOURCE_VIO: "tab:orange", C.POSE_SOURCE_NONE: "tab:red"}

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    if an.pose_t.size:
        for s in SOURCES:
            m = np.array([x == s for x in an.pose_source])
            ax1.scatter(an.pose_t[m], np.full(m.sum(), SOURCES.index(s)), s=6, c=colours[s], label=s)
    ax1.set_yticks(range(len(SOURCES)), SOURCES)
    ax1.set_title("pose source")
    if an.edge_t.size:
        ax2.plot(an.edge_t, an.edge_inlier, lw=1, c="tab:blue")
    ax2.axhline(0.6, ls="--", c="grey", lw=0.8, label="init threshold 0.6")
    ax2.set_ylim(0, 1)
    ax2.set_ylabel("inlier ratio")
    ax2.set_xlabel("time [s]")
    ax2.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    paths.append(out_dir / "timeline.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    if an.err_t.size:
        for s in SOURCES:
            m = np.array([x == s for x in an.err_source])
            if m.any():
                ax1.scatter(an.err_t[m], an.err_trans_m[m] * 100, s=6, c=colours[s], label=s)
                ax2.scatter(an.err_t[m], an.err_rot_deg[m], s=6, c=colours[s], label=s)
        ax1.legend(fontsize=8)
    ax1.set_ylabel("translation error [cm]")
    ax2.set_ylabel("rotation error [deg]")
    ax2.set_xlabel("time [s]")
    ax1.set_title("camera pose error against ground truth")
    fig.tight_layout()
    paths.append(out_dir / "pose_error.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 3.5))
    if an.latency_ms.size:
        ax.hist(an.latency_ms, bins=40, color="tab:purple")
        ax.axvline(np.percentile(an.latency_ms, 95), c="k", ls="--", lw=0.8, label="p95")
        ax.legend()
    ax.set_xlabel("camera frame → overlay published [ms]")
    ax.set_ylabel("frames")
    ax.set_title("end-to-end latency")
    fig.tight_layout()
    paths.append(out_dir / "latency.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _bring_in(path: Path, out: Path, sub: str) -> Path:
    """``path`` inside ``out`` as it is, else a copy in ``out/sub`` (named after its parent folder and
    file, so ``a/x.png`` and ``b/x.png`` do not collide)."""
    path = Path(path)
    if path.resolve().is_relative_to(out.resolve()):
        return out / path.resolve().relative_to(out.resolve())
    dst = out / sub / (f"{path.parent.name}_{path.name}" if sub else path.name)
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy2(path, dst)
    return dst


def write_report(
    an: SessionAnalysis,
    out_dir: str | Path,
    extra_figures: dict[str, Path] | None = None,
    video: Path | None = None,
    notes: list[str] | None = None,
    webm: bool = True,
) -> Path:
    """Write ``report.md``, ``report.html`` and ``summary.json`` (plus the figures) into ``out_dir``.

    The folder is self-contained: figures and the video from elsewhere are copied into it and linked by
    relative paths, so a copied or zipped report keeps them.  ``video``: an H.264 MP4
    (:class:`rock_tracking.video.VideoWriter`); with ``webm`` a VP9 WebM copy is added as the ``<video>``'s
    second source, for browsers built without H.264.
    """
    out = Path(out_dir)
    figs = plot_session(an, out / "figures")
    extra_figures = {name: _bring_in(path, out, "figures") for name, path in (extra_figures or {}).items()}
    sources: list[tuple[Path, str]] = []
    if video is not None:
        video = _bring_in(video, out, "")
        sources.append((video, 'video/mp4; codecs="avc1.640028"'))
        if webm:
            sources.append((webm_copy(video), 'video/webm; codecs="vp9"'))
    summ = an.summary()
    (out / "summary.json").write_text(json.dumps(summ, indent=2) + "\n")
    rows = [
        ("session duration [s]", summ["duration_s"]),
        ("camera frames", summ["camera_frames"]),
        ("overlay frames", summ["overlay_frames"]),
        ("poses published", summ["poses"]),
        ("pose source share EDGE / VIO / NONE", " / ".join(f"{summ['pose_source_share'][s]:.2f}" for s in SOURCES)),
        ("edge inlier ratio, mean", summ["edge_inlier_ratio_mean"]),
        (
            "pose error translation median / p95 [m]",
            f"{_fmt(summ['pose_error_trans_m']['median'])} / {_fmt(summ['pose_error_trans_m']['p95'])}",
        ),
        (
            "pose error rotation median / p95 [deg]",
            f"{_fmt(summ['pose_error_rot_deg']['median'])} / {_fmt(summ['pose_error_rot_deg']['p95'])}",
        ),
        (
            "end-to-end latency p50 / p95 / max [ms]",
            f"{_fmt(summ['e2e_latency_ms']['median'])} / "
            f"{_fmt(summ['e2e_latency_ms']['p95'])} / {_fmt(summ['e2e_latency_ms']['max'])}",
        ),
    ]
    all_figs: dict[str, Path] = {p.stem.replace("_", " "): p for p in figs}
    all_figs.update(extra_figures or {})
    md = ["# RockAR field session report", "", f"Bag: `{an.bag}`", "", "| figure | value |", "|---|---|"]
    md += [f"| {k} | {_fmt(v)} |" for k, v in rows]
    if notes:
        md += ["", *[f"- {n}" for n in notes]]
    if video:
        md += ["", "Overlay video: " + ", ".join(f"[{p.name}]({p.relative_to(out).as_posix()})" for p, _ in sources)]
    md += ["", "## Messages per topic", "", "| topic | messages |", "|---|---|"]
    md += [f"| `{t}` | {n} |" for t, n in sorted(an.counts.items())]
    for name, path in all_figs.items():
        md += ["", f"## {name}", "", f"![{name}]({path.relative_to(out).as_posix()})"]
    (out / "report.md").write_text("\n".join(md) + "\n")

    h = [
        "<!doctype html><meta charset='utf-8'><title>RockAR session report</title>",
        "<style>body{font-family:sans-serif;max-width:1000px;margin:2em auto}td,th{padding:2px 8px}"
        "table{border-collapse:collapse}tr:nth-child(even){background:#f2f2f2}img{max-width:100%}</style>",
        "<h1>RockAR field session report</h1>",
        f"<p>Bag: <code>{html.escape(an.bag)}</code></p><table>",
    ]
    h += [f"<tr><td>{html.escape(k)}</td><td>{html.escape(_fmt(v))}</td></tr>" for k, v in rows]
    h.append("</table>")
    if notes:
        h.append("<ul>" + "".join(f"<li>{html.escape(n)}</li>" for n in notes) + "</ul>")
    if sources:
        tags = "".join(
            f"<source src='{html.escape(p.relative_to(out).as_posix())}' type='{html.escape(t)}'>" for p, t in sources
        )
        h.append(f"<h2>Overlay video</h2><video controls muted playsinline preload='auto' width='640'>{tags}</video>")
    for name, path in all_figs.items():
        h.append(f"<h2>{html.escape(name)}</h2><img src='{html.escape(path.relative_to(out).as_posix())}'>")
    (out / "report.html").write_text("\n".join(h) + "\n")
    return out / "report.md"
