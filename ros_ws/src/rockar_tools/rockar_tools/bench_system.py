"""``rockar bench system``: the full graph on replay — latency, dropped frames, CPU and memory.

The demo graph (:func:`rockar_tools.demo.build_graph`: player, edge tracker,
VIO fallback, map server, overlay renderer, tf publisher, topic monitor, recorder
— each its own process) plus, by default (``--view``), the tablet's field view
node with a stand-in page taking its frames (:class:`ViewClient`), replays a
committed session in a loop for ``--seconds``. Measured:

- end-to-end latency per frame: the bag's log time of the overlay minus its
  log time of the camera frame with the same stamp (p50, p95, max) — log
  times are the recorder's DDS reception times, taken by the middleware
  before the recorder's callback runs — and per stage (camera → edge pose,
  camera → camera pose);
- frames dropped: camera frames recorded that never produced an overlay (in
  the middle of the run: the first second after the first overlay and the
  last second are left out, when nodes start and stop); per node, the
  diagnostics counters (``frames_per_node``: frames in / out, dropped by a
  busy tracker, overlays shown without a pose);
- CPU per process (% of one core, averaged over the run) and peak RSS, sampled
  with psutil once a second.

Keys: ``e2e_p50_ms``, ``e2e_p95_ms``, ``frames_dropped``, ``cpu_total_pct``, ``rss_total_mb``,
``frames_low_detail`` (overlays whose map raster the renderer's dynamic resolution halved,
:mod:`rock_tracking.overlay.detail`), ``startup_s`` (from the launch of the graph to the first overlay
the recorder received: imports, numba kernels loaded from numba's on-disk cache, which
``scripts/bootstrap.sh`` fills, map layers indexed) (+ per-stage and per-node details, and
``cpu_total_pct_steady``: ``cpu_total_pct`` without the start-up, :func:`steady_cpu`;
``e2e_p95_ms_per_10s``: the p95 in consecutive 10 s windows, which shows whether the tail is spread
over the run or comes in slow spells of the machine; ``machine_probe``: how steady the machine itself
was just before the run, :func:`machine_probe`; ``rss_mb_by_kind_per_node``: each process's resident
memory split into Fast DDS shared memory, mapped libraries and its own anonymous memory, :func:`rss_by_kind`).

Aims on this 2-core machine (issue 28), at 30 Hz 640x480 and at 15 Hz 1280x720 (``--size 1280x720
--fps 15`` renders such a session of the committed site first): ``e2e_p95_ms`` ≤ 33 at 30 Hz (one
frame period; ≤ 66 at 15 Hz), ``cpu_total_pct`` ≤ 90, ``rss_total_mb`` ≤ 1000, ``frames_dropped`` = 0,
``frames_low_detail`` = 0, ``startup_s`` ≤ 10.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import shutil
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from rock_msgs_py import contract as C
from rockar_tools import benchutil

AIMS = {
    "e2e_p95_ms": "≤ 33 at 30 Hz (≤ 66 at 15 Hz)",
    "cpu_total_pct": "≤ 90",
    "rss_total_mb": "≤ 1000",
    "frames_dropped": "= 0",
    "frames_low_detail": "= 0",
    "startup_s": "≤ 10",
}


def _stage_latency_series(bag: Path, topic: str) -> tuple[np.ndarray, np.ndarray]:
    """Per message of ``topic``: the receive time of the camera frame with the same stamp [s since the
    first such frame] and the latency, ``topic``'s receive time minus that frame's [ms]."""
    from rock_msgs_py.pose_msgs import stamp_to_ns
    from rock_tracking.bag import decode, open_bag

    reader = open_bag(bag)
    cams: dict[int, int] = {}  # stamp -> receive time of the latest camera frame with that stamp
    rows: list[tuple[int, float]] = []
    cam_topic = "/" + C.TOPIC_IMAGE_COMPRESSED
    for m in reader.messages([cam_topic, "/" + topic]):  # in receive order
        stamp = stamp_to_ns(decode(m).header.stamp)
        if m.topic == cam_topic:
            cams[stamp] = m.log_time_ns
        elif stamp in cams:
            rows.append((cams[stamp], (m.log_time_ns - cams[stamp]) * 1e-6))
    if not rows:
        return np.zeros(0), np.zeros(0)
    t = np.array([r[0] for r in rows], dtype=np.float64)
    return (t - t.min()) * 1e-9, np.array([r[1] for r in rows])


def _stage_latency(bag: Path, topic: str) -> np.ndarray:
    """Receive time of ``topic`` minus receive time of the camera frame with the same stamp [ms]."""
    return _stage_latency_series(bag, topic)[1]


def window_p95(t_s: np.ndarray, lat_ms: np.ndarray, window_s: float = 10.0, min_frames: int = 20) -> list[float]:
    """p95 of ``lat_ms`` in consecutive windows of ``window_s`` of ``t_s`` [s] (windows with fewer than
    ``min_frames`` frames are left out): shows whether a run's tail is spread evenly or comes in spells."""
    out: list[float] = []
    if len(t_s) == 0:
        return out
    for lo in np.arange(0.0, float(t_s.max()) + 1e-9, window_s):
        sel = (t_s >= lo) & (t_s < lo + window_s)
        if int(sel.sum()) >= min_frames:
            out.append(round(float(np.percentile(lat_ms[sel], 95)), 1))
    return out


def _dropped_frames(bag: Path, margin_s: float = 1.0, match_s: float = 2.0) -> int:
    """Camera frames without an overlay of the same stamp within ``match_s`` after them.

    Only frames received between ``margin_s`` after the first overlay and ``margin_s`` before the
    last camera frame count: before, the renderer is still starting; after, the graph is stopping.
    A looped bag repeats stamps, so each overlay answers at most one camera frame."""
    from rock_msgs_py.pose_msgs import stamp_to_ns
    from rock_tracking.bag import decode, open_bag

    cam_topic, ovl_topic = "/" + C.TOPIC_IMAGE_COMPRESSED, "/" + C.TOPIC_OVERLAY_COMPRESSED
    cams: list[tuple[int, int]] = []
    overlays: dict[int, list[int]] = {}
    for m in open_bag(bag).messages([cam_topic, ovl_topic]):
        stamp = stamp_to_ns(decode(m).header.stamp)
        if m.topic == cam_topic:
            cams.append((stamp, m.log_time_ns))
        else:
            overlays.setdefault(stamp, []).append(m.log_time_ns)
    if not cams or not overlays:
        return len(cams)
    lo = min(min(v) for v in overlays.values()) + int(margin_s * 1e9)
    hi = max(t for _, t in cams) - int(margin_s * 1e9)
    dropped = 0
    for stamp, t in cams:
        if not lo <= t <= hi:
            continue
        times = overlays.get(stamp, [])
        hit = next((i for i, to in enumerate(times) if t <= to <= t + int(match_s * 1e9)), None)
        if hit is None:
            dropped += 1
        else:
            times.pop(hit)
    return dropped


def _node_counters(
    bag: Path,
    keys: tuple[str, ...] = ("frames_in", "frames_out", "frames_dropped", "frames_skipped", "frames_low_detail"),
) -> dict[str, dict[str, int]]:
    """The last diagnostics counters ``keys`` of every node recorded in ``bag``."""
    from rock_tracking.bag import decode, open_bag

    last: dict[str, dict[str, int]] = {}
    for m in open_bag(bag).messages(["/" + C.TOPIC_DIAGNOSTICS]):
        for status in decode(m).status:
            values = {kv.key: kv.value for kv in status.values if kv.key in keys}
            if values:
                last[status.name.lstrip("/")] = {k: int(v) for k, v in values.items() if v.lstrip("-").isdigit()}
    return last


def overlay_stages(bag: Path, node: str = "overlay_renderer") -> dict[str, float]:
    """The renderer's last reported ``cpu_ms_<stage>`` diagnostics in ``bag`` (mean CPU time per full-detail
    frame of each stage [ms], :mod:`rock_tracking.overlay.stages`), its ``detail_down_<reason>`` counts and
    ``first_overlay_s`` (from its process's exec to its first overlay [s])."""
    from rock_tracking.bag import decode, open_bag

    last: dict[str, float] = {}
    for m in open_bag(bag).messages(["/" + C.TOPIC_DIAGNOSTICS]):
        for status in decode(m).status:
            if status.name.lstrip("/") != node:
                continue
            for kv in status.values:
                if kv.key.startswith(("cpu_ms_", "detail_down_", "first_overlay_s")):
                    with contextlib.suppress(ValueError):
                        last[kv.key] = float(kv.value)
    return last


def _first_log_time_ns(bag: Path, topic: str) -> int | None:
    """The recorder's receive time [ns, system clock] of the first message of ``topic`` in ``bag``."""
    from rock_tracking.bag import open_bag

    return min((m.log_time_ns for m in open_bag(bag).messages(["/" + topic])), default=None)


#: :func:`steady_cpu` counts the CPU samples from this long after the first overlay [s]
STEADY_AFTER_S = 2.0


def steady_cpu(sampler: _Sampler, first_overlay_ns: int | None, after_s: float = STEADY_AFTER_S) -> dict[str, float]:
    """Per node, the mean of the CPU samples [% of a core] taken ``after_s`` or more after the first overlay
    (``first_overlay_ns``, system time [ns]): the running graph without its start-up; empty without an overlay."""
    if first_overlay_ns is None:
        return {}
    t_min = first_overlay_ns + int(after_s * 1e9)
    out: dict[str, float] = {}
    for name, values in sampler.cpu.items():
        kept = [v for v, t in zip(values, sampler.cpu_t_ns.get(name, []), strict=False) if t >= t_min]
        if kept:
            out[name] = float(np.mean(kept))
    return out


def _camera_of(bag: Path) -> str:
    """``"640x480@30Hz"`` from the bag's camera_info (size) and its message count over its duration (rate)."""
    from rock_tracking.bag import decode, open_bag

    reader = open_bag(bag)
    topic = "/" + C.TOPIC_CAMERA_INFO
    info = next((decode(m) for m in reader.messages([topic])), None)
    if info is None:
        return "unknown"
    n = reader.topic_info[topic].count
    rate = (n - 1) / (reader.duration_ns / 1e9) if n > 1 and reader.duration_ns > 0 else float("nan")
    return f"{info.width}x{info.height}@{rate:.0f}Hz"


def rss_by_kind(pid: int) -> dict[str, float]:
    """Resident memory of process ``pid`` by what maps it [MB], from ``/proc/PID/smaps``: ``shm`` (Fast DDS
    shared-memory segments and other ``/dev/shm`` files: shared with the graph's other processes),
    ``libs`` (shared libraries and other mapped files: shared with every process mapping them) and ``anon``
    (the heap, thread stacks and other anonymous memory: the process's own)."""
    out = {"shm": 0.0, "libs": 0.0, "anon": 0.0}
    kind = "anon"
    with open(f"/proc/{pid}/smaps") as f:
        for line in f:
            head, _, rest = line.partition(" ")
            if head == "Rss:":
                out[kind] += int(rest.split()[0]) / 1024
            elif "-" in head and not head.endswith(":"):  # a mapping: "start-end perms offset dev inode path"
                parts = rest.split(None, 4)
                path = parts[4].strip() if len(parts) > 4 else ""
                kind = "shm" if path.startswith("/dev/shm/") else "libs" if path.startswith("/") else "anon"
    return {k: round(v, 1) for k, v in out.items()}


class _Sampler:
    """CPU % and RSS of the graph's node processes, once a second; their PSS every ``pss_every`` seconds.

    RSS counts every page a process maps, so the pages of a shared library (llvmlite, Open3D, OpenCV) or of
    shared memory count once per process that maps them; PSS (proportional set size) divides each shared
    page among the processes that map it, so its sum is what the graph really takes from the machine.
    Reading it costs a walk of the process's memory map (``/proc/PID/smaps_rollup``), hence the slower rate.
    """

    pss_every = 5

    def __init__(self, launcher: Any) -> None:
        self.launcher = launcher
        self.cpu: dict[str, list[float]] = {}
        self.cpu_t_ns: dict[str, list[int]] = {}  # system time of each CPU sample [ns]
        self.rss: dict[str, float] = {}
        self.pss: dict[str, float] = {}
        self.kinds: dict[str, dict[str, float]] = {}  # each process's rss_by_kind with the largest total sampled
        self.stop = threading.Event()
        self.procs: dict[int, Any] = {}
        self.launched_ns = 0  # system time the launcher was started [ns] (looped_graph)

    def run(self) -> None:
        import psutil

        tick = 0
        while not self.stop.wait(1.0):
            tick += 1
            for name, pid in self.launcher.pids().items():
                try:
                    proc = self.procs.get(pid)
                    if proc is None:
                        proc = self.procs[pid] = psutil.Process(pid)
                        proc.cpu_percent(None)
                        continue
                    self.cpu.setdefault(name, []).append(proc.cpu_percent(None))
                    self.cpu_t_ns.setdefault(name, []).append(time.time_ns())
                    self.rss[name] = max(self.rss.get(name, 0.0), proc.memory_info().rss / 2**20)
                    if tick % self.pss_every == 0:
                        self.pss[name] = max(self.pss.get(name, 0.0), proc.memory_full_info().pss / 2**20)
                        kinds = rss_by_kind(pid)
                        if sum(kinds.values()) >= sum(self.kinds.get(name, {}).values()):
                            self.kinds[name] = kinds
                except (psutil.Error, OSError):
                    continue


@contextlib.contextmanager
def looped_graph(graph: dict[str, Any], work: Path) -> Iterator[_Sampler]:
    """Run ``graph`` (from :func:`rockar_tools.demo.build_graph`) with its bag player looping, logs in
    ``work/launch.log``; yields the CPU / RSS sampler of its nodes and stops everything on exit."""
    from rock_tracking.launcher import Launcher, load_graph

    for node in graph["nodes"]:
        if node["name"] == "bag_player":
            node["parameters"]["loop"] = True
            node["required"] = False
    graph_file = work / "graph.yaml"
    graph_file.write_text(yaml.safe_dump(graph))
    with (work / "launch.log").open("w") as log:
        launcher = Launcher(load_graph(graph_file), out=log)
        sampler = _Sampler(launcher)
        runner = threading.Thread(target=launcher.run, daemon=True)
        sampler.launched_ns = time.time_ns()
        runner.start()
        threading.Thread(target=sampler.run, daemon=True).start()
        try:
            yield sampler
        finally:
            sampler.stop.set()
            launcher.request_stop()
            runner.join(timeout=60)


def _render_session(size: tuple[int, int], fps: float, seconds: float, out: Path) -> Path:
    """A ``front`` session of the committed site at another camera size / rate (JPEG frames, like bags/)."""
    from rock_sim.session import SessionConfig, SyntheticSession, write_session_bag
    from rockar_tools.demo import BAGS

    cfg = SessionConfig(scenario="front", seconds=seconds, seed=1, camera_rate_hz=fps)
    session = SyntheticSession.from_site_dir(BAGS / "site", cfg, size=size)
    print(f"rendering a {seconds:.0f} s session at {size[0]}x{size[1]} @ {fps:g} Hz ({session.n_frames} frames)")
    write_session_bag(session, out, compressed=True, jpeg_quality=70, progress=True)
    return out


def machine_probe(seconds: float = 4.0, unit_ms: float = 2.0) -> dict[str, float]:
    """How steady this machine is right now, before the graph runs: a fixed unit of CPU work (about
    ``unit_ms``) repeated for ``seconds`` on one thread of an otherwise idle graph.  Its median, p99
    and slowest wall times [ms] and the share of units taking more than twice the median: on a shared
    VM a run's latency tail follows the machine's stalls, which this puts next to the results."""
    a = np.random.default_rng(0).random(4096)
    n = 1
    while True:  # size the unit: the fastest of three tries, so a stall meanwhile does not size it too small
        best = math.inf
        for _ in range(3):
            t0 = time.perf_counter()
            for _ in range(n):
                np.sin(a).sum()
            best = min(best, (time.perf_counter() - t0) * 1e3)
        if best >= unit_ms or n > 1 << 20:
            break
        n *= 2
    times = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        t0 = time.perf_counter()
        for _ in range(n):
            np.sin(a).sum()
        times.append((time.perf_counter() - t0) * 1e3)
    t = np.array(times)
    med = float(np.median(t))
    return {
        "unit_ms_median": med,
        "unit_ms_p99": float(np.percentile(t, 99)),
        "unit_ms_max": float(t.max()),
        "stalled_share": float(np.mean(t > 2.0 * med)),
    }


def wait_view_url(state: Path, launcher: Any, timeout: float = 120.0) -> str:
    """The URL of the graph's ``field_view`` node, from ``state/view.json`` once the running node wrote it."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        pid = launcher.pids().get("field_view")
        try:
            info = json.loads((state / "view.json").read_text())
            if pid is not None and info.get("pid") == pid:
                return str(info["url"])
        except (OSError, ValueError):
            pass
        time.sleep(0.2)
    raise RuntimeError(f"the field view did not start within {timeout:.0f} s (see the launch log)")


class ViewClient:
    """A stand-in for the tablet's browser: one frames socket on the field view, each frame acknowledged.

    The field view sends a frame only to a connected page and only once the previous ones were acknowledged
    (its ``max_inflight``), so without a client its node would not do the work it does in the field. This
    client takes the frames and acknowledges each as the page does, decoding nothing (the browser's own CPU is
    not the graph's: ``rockar bench view`` measures Chromium). It runs in the bench process, whose CPU is not
    counted. ``frames`` counts what it received, ``error`` says why it stopped early.
    """

    ACK = '{"type":"ack"}'  # the page's own acknowledgement (rock_tracking.view.server)

    def __init__(self, state: Path, launcher: Any) -> None:
        self.state, self.launcher = state, launcher
        self.frames = 0
        self.error = ""
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> None:
        self.thread.start()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=10)

    def _run(self) -> None:
        import asyncio

        try:
            url = wait_view_url(self.state, self.launcher)
            asyncio.run(self._session(url.rstrip("/") + "/ws?channel=frames"))
        except Exception as exc:  # the bench reports it (view_client_error) and goes on
            self.error = f"{type(exc).__name__}: {exc}"

    async def _session(self, url: str) -> None:
        import aiohttp

        async with aiohttp.ClientSession() as s, s.ws_connect(url, compress=0) as ws:
            while not self.stop.is_set():
                try:
                    msg = await ws.receive(timeout=0.5)
                except TimeoutError:
                    continue
                if msg.type == aiohttp.WSMsgType.BINARY:
                    self.frames += 1
                    await ws.send_str(self.ACK)
                elif msg.type in (aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED, aiohttp.WSMsgType.ERROR):
                    self.error = f"the field view closed the socket ({msg.type.name})"
                    return


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from rock_sim.cli import parse_size
    from rockar_tools.demo import BAGS

    benchutil.add_json_argument(parser)
    parser.add_argument("--bag", default=str(BAGS / "front"), help="session replayed in a loop (default bags/front)")
    parser.add_argument("--seconds", type=float, default=60.0, help="run time [s]")
    parser.add_argument("--prepared", default=None, help="prepared site directory (default: runs/demo/prepared)")
    parser.add_argument("--domain", type=int, default=78)
    parser.add_argument(
        "--size",
        type=parse_size,
        default=None,
        metavar="WxH",
        help="render a session of this camera size from bags/site first (e.g. 1280x720) instead of --bag",
    )
    parser.add_argument("--fps", type=float, default=30.0, help="camera rate of the rendered session (with --size)")
    parser.add_argument(
        "--render-seconds", type=float, default=12.0, help="length of the rendered session, replayed in a loop [s]"
    )
    parser.add_argument(
        "--keep",
        action="store_true",
        help="keep the work directory (session bag, rendered input bag, graph and launch log; ~130 MB) for "
        "inspection; by default it is removed at the end",
    )
    parser.add_argument(
        "--view",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="run the field view node too, with a stand-in page taking its frames (ViewClient); the tablet graph "
        "has it, so its CPU and memory count in the totals (issue 28). --no-view: the graph of runs 1-46",
    )


def reported_machine_probe() -> dict[str, float]:
    """:func:`machine_probe`, printed in one line (how steady the machine was just before a bench run)."""
    probe = machine_probe()
    print(
        f"machine probe: {probe['unit_ms_median']:.2f} ms units, p99 {probe['unit_ms_p99']:.2f} ms, "
        f"{100 * probe['stalled_share']:.1f} % stalled (> 2x the median)",
        flush=True,
    )
    return probe


def run(args: argparse.Namespace) -> int:
    from rockar_tools.cli_prepare_all import load_prepare_config, run_chain
    from rockar_tools.demo import REPO, build_graph, view_node
    from rockar_tools.session_report import analyse_session

    prepared = Path(args.prepared) if args.prepared else REPO / "runs" / "demo" / "prepared"
    cfg, base = load_prepare_config(None)
    run_chain(cfg, base, prepared, log=lambda s: None)
    probe = reported_machine_probe()
    work = Path(tempfile.mkdtemp(prefix="rockar_bench_system_"))
    session_bag = work / "session_bag"
    bag = Path(args.bag).resolve()
    if args.size is not None:
        bag = _render_session(args.size, args.fps, args.render_seconds, work / "input_bag")
    graph = build_graph(bag, prepared, session_bag, args.domain, 1.0)
    if args.view:
        graph["nodes"].append(view_node(prepared, work / "view_state"))
    with looped_graph(graph, work) as sampler:
        client = ViewClient(work / "view_state", sampler.launcher) if args.view else None
        if client is not None:
            client.start()
        print(f"running the full graph for {args.seconds:.0f} s on {bag} (logs: {work / 'launch.log'})", flush=True)
        time.sleep(args.seconds)
        if client is not None:
            client.close()

    an = analyse_session(session_bag)
    lat = an.latency_ms
    edge_lat = _stage_latency(session_bag, C.TOPIC_EDGE_POSE)
    pose_lat = _stage_latency(session_bag, C.TOPIC_CAMERA_POSE)
    dropped = _dropped_frames(session_bag)
    cpu = {name: float(np.mean(v)) for name, v in sampler.cpu.items() if v}
    per_node = _node_counters(session_bag)
    stages = overlay_stages(session_bag)
    first_overlay = _first_log_time_ns(session_bag, C.TOPIC_OVERLAY_COMPRESSED)
    cpu_steady = steady_cpu(sampler, first_overlay)
    startup = (first_overlay - sampler.launched_ns) * 1e-9 if first_overlay is not None else float("nan")
    results: dict[str, Any] = {
        "e2e_p50_ms": benchutil.percentile(lat, 50),
        "e2e_p95_ms": benchutil.percentile(lat, 95),
        "e2e_max_ms": float(np.max(lat)) if lat.size else float("nan"),
        "frames_dropped": int(dropped),
        "cpu_total_pct": float(sum(cpu.values())),
        "rss_total_mb": float(sum(sampler.rss.values())),
        # overlays whose map the renderer drew on the half-width raster (its dynamic resolution, over budget)
        "frames_low_detail": int(per_node.get("overlay_renderer", {}).get("frames_low_detail", 0)),
        "startup_s": float(startup),
        "camera_frames": an.camera_frames,
        "overlay_frames": an.overlay_frames,
        # the same latency in 10 s windows: on a shared machine a run's tail comes in slow spells
        "e2e_p95_ms_per_10s": window_p95(*_stage_latency_series(session_bag, C.TOPIC_OVERLAY_COMPRESSED)),
        "edge_pose_p95_ms": benchutil.percentile(edge_lat, 95),
        "camera_pose_p95_ms": benchutil.percentile(pose_lat, 95),
        # per node, whole run: frames_in / frames_out, frames_dropped (a tracker's worker busy: the newest
        # frame replaced the waiting one), frames_skipped (the overlay shown without a pose for that frame),
        # frames_low_detail (overlays whose map was splatted at half resolution: the renderer over its budget)
        "frames_per_node": per_node,
        # the renderer's mean CPU time per full-detail frame by stage [ms] (its diagnostics cpu_ms_<stage>:
        # decode, render and its parts render_<stage>, view, encode, publish, frame = all of them) and why its
        # dynamic resolution went down (detail_down_cpu: over its CPU budget, detail_down_wall: behind)
        "overlay_cpu_ms_per_stage": stages,
        # the renderer process's own start-up: from its exec to its first overlay [s] (imports, warm-up, layers)
        "overlay_first_frame_s": stages.pop("first_overlay_s", float("nan")),
        "cpu_pct_per_node": cpu,
        # the same without the start-up: only the samples from STEADY_AFTER_S after the first overlay on (the
        # graph's imports, numba kernels and map layers, which cpu_total_pct averages in over the run: 1.8-2.6
        # points of it in runs 28-32)
        "cpu_total_pct_steady": float(sum(cpu_steady.values())),
        "cpu_pct_per_node_steady": cpu_steady,
        "rss_mb_per_node": sampler.rss,
        # peak proportional set size: shared library and shared-memory pages divided among the processes
        "pss_total_mb": float(sum(sampler.pss.values())),
        "pss_mb_per_node": sampler.pss,
        # where each process's resident memory is (shm: Fast DDS segments, libs: mapped libraries, anon: its own
        # heap and stacks): the largest of the samples taken with its PSS
        "rss_mb_by_kind_per_node": sampler.kinds,
        "seconds": args.seconds,
        "bag": str(bag),
        "camera": _camera_of(bag),
        # the machine's own steadiness just before the run (machine_probe)
        "machine_probe": probe,
        # the field view node in the graph (--view) and the frames its stand-in page received
        "field_view": bool(args.view),
    }
    if client is not None:
        results["view_frames_received"] = client.frames
        if client.error:
            results["view_client_error"] = client.error
    benchutil.report(results, args.json, "rockar bench system", AIMS)
    if args.keep:
        print(f"work directory kept: {work}", flush=True)
    else:
        shutil.rmtree(work, ignore_errors=True)
    return 0
