"""``rockar bench view``: the replay graph plus the field view, with headless Chromium as the client.

The graph of ``rockar bench system`` (:func:`rockar_tools.demo.build_graph`, the player looping a
committed 30 Hz 640x480 session) plus the ``field_view`` node (:func:`rockar_tools.demo.view_node`); a
headless Debian chromium (Playwright, system executable) opens the view and, after a warm-up, the page's
own measurements are read for ``--seconds``:

- ``view_fps``: frames decoded in the page per second;
- ``view_latency_p95_ms``: from the camera frame's publication by the player (the DDS source timestamp of
  its ``camera/camera_info``, same stamp as the image, carried in each frame's header) to the frame
  decoded in the page (``performance.timeOrigin + performance.now()``), both on this machine's clock;
- ``view_cpu_pct``: the ``field_view`` process's CPU, % of one core (psutil, once a second, as in
  ``rockar bench system``) over the measured window, like the other figures (``view_cpu_pct_with_startup``: from
  the view's URL on, so with the one-off loads of the site model and the page's start; ``view_cpu_pct_per_thread``:
  the node's threads apart, from ``/proc``);
- ``query_ms_p95``: taps on the view at random image points (seeded) → the answer on screen (the page's
  send → reply-handled time).

Details: ``view_only_latency_p95_ms`` (the renderer's publication of the overlay → decoded in the page: the
view's own share of the latency); every stage of a frame's way, each ``_ms_p50`` / ``_ms_p95`` (:data:`STAGES`:
``tracker`` camera → pose published, ``renderer`` pose → overlay published, ``view_dds`` → the node's callback,
``view_server`` → handed to the socket, ``view_socket`` → the page's WebSocket message, ``page_decode`` →
decoded, ``page_show`` → the next animation frame; ``upstream`` camera → overlay published); ``tail_over_100ms``:
for the frames over 100 ms, which stage is the largest part of each (``dominant_stage``) and each stage's median;
where frames are lost (``camera_frames`` the node saw, ``overlays_received``, ``page_skipped``,
``frames_displayed``); the query's handler time and pool wait; ``page_decoder`` (``--decoder``),
``page_frame_path`` (``--frame-path``); the CPU of every node and of chromium's processes (``chromium_cpu_pct``,
by process type, over the measured window).  ``--frames PATH`` writes the page's per-frame log.  The machine is
shared: ``machine_probe`` (as in ``rockar bench system``) and ``load_avg_1min`` (before / after the measurement)
say how loaded it was.

Aims: ``view_fps`` ≥ 29, ``view_latency_p95_ms`` ≤ 60, ``view_cpu_pct`` ≤ 10, ``query_ms_p95`` ≤ 100.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import psutil
from playwright.sync_api import sync_playwright

from rockar_tools import benchutil
from rockar_tools.bench_system import _camera_of, looped_graph, reported_machine_probe, wait_view_url
from rockar_tools.cli_prepare_all import load_prepare_config, run_chain
from rockar_tools.cli_view import CHROMIUM_FLAGS, CHROMIUM_PRIORITY_FLAGS
from rockar_tools.demo import BAGS, REPO, build_graph, view_node

AIMS = {"view_fps": "≥ 29", "view_latency_p95_ms": "≤ 60", "view_cpu_pct": "≤ 10", "query_ms_p95": "≤ 100"}
CHROMIUM = "/usr/bin/chromium"
#: the tablet's flags (`rockar view`: nothing reaches the network, the renderer never deprioritised) + headless, no
#: GPU on this machine; Playwright adds its own defaults (which include the priority flags too)
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", *CHROMIUM_FLAGS, *CHROMIUM_PRIORITY_FLAGS]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    benchutil.add_json_argument(parser)
    parser.add_argument("--bag", default=str(BAGS / "front"), help="session replayed in a loop (default bags/front)")
    parser.add_argument("--seconds", type=float, default=30.0, help="measured time [s] (after the warm-up)")
    parser.add_argument("--warmup", type=float, default=8.0, help="time after the first frame before measuring [s]")
    parser.add_argument("--taps", type=int, default=30, help="tap queries sent during the run")
    parser.add_argument("--prepared", default=None, help="prepared site directory (default: runs/demo/prepared)")
    parser.add_argument("--domain", type=int, default=79)
    parser.add_argument("--frames", default=None, help="also write the page's per-frame log (JSON rows) here")
    parser.add_argument(
        "--decoder",
        choices=("ImageDecoder", "createImageBitmap"),
        default="ImageDecoder",
        help="the page's JPEG decoder (ImageDecoder falls back to createImageBitmap where the browser lacks it)",
    )
    parser.add_argument(
        "--frame-path",
        choices=("worker", "main"),
        default="worker",
        help="where the page receives, decodes and draws the frames: its frame worker (OffscreenCanvas, a socket of its"
        " own) or the page's main thread (the fallback for browsers without OffscreenCanvas)",
    )


def thread_cpu(pid: int) -> dict[str, float]:
    """CPU time [s] of each thread of ``pid`` summed by the thread's name (``/proc/PID/task/*/stat``; empty where
    there is no /proc): the server's loop thread, the executor, DDS's threads apart."""
    out: dict[str, float] = {}
    tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            stat = (task / "stat").read_text()
        except OSError:
            continue
        name, rest = stat[stat.index("(") + 1 : stat.rindex(")")], stat[stat.rindex(")") + 2 :].split()
        out[name] = out.get(name, 0.0) + (int(rest[11]) + int(rest[12])) / tick  # utime + stime
    return out


def chromium_cpu(profile: Path) -> dict[str, float]:
    """CPU time [s] of the chromium started on ``profile`` and its child processes, summed by process type (its
    ``--type=``: renderer, gpu-process, utility, zygote; ``browser`` for the main process); empty if not found."""
    out: dict[str, float] = {}
    for proc in psutil.process_iter(["cmdline"]):
        cmd = proc.info.get("cmdline") or []
        if not any(a == f"--user-data-dir={profile}" for a in cmd) or any(a.startswith("--type=") for a in cmd):
            continue
        with contextlib.suppress(psutil.Error):
            for p in [proc, *proc.children(recursive=True)]:
                with contextlib.suppress(psutil.Error):
                    kind = next((a[7:] for a in p.cmdline() if a.startswith("--type=")), "browser")
                    t = p.cpu_times()
                    out[kind] = out.get(kind, 0.0) + t.user + t.system
    return out


def measure_page(
    url: str,
    seconds: float,
    warmup: float,
    taps: int,
    frames_path: str | None = None,
    mark: Callable[[str], None] = lambda what: None,
) -> dict[str, Any]:
    """Open ``url`` in headless chromium; the page's frame, latency and query figures over ``seconds``;
    ``mark("start")`` / ``mark("end")`` are called when the measured window opens / closes (the CPU figures)."""
    profile = Path(tempfile.mkdtemp(prefix="rockar_bench_view_chromium_"))
    rng = np.random.default_rng(0)
    try:
        with sync_playwright() as pw:
            ctx = pw.chromium.launch_persistent_context(
                str(profile),
                executable_path=CHROMIUM,
                headless=True,
                args=CHROMIUM_ARGS,
                viewport={"width": 1280, "height": 800},
            )
            page = ctx.new_page()
            page.goto(url)
            page.wait_for_function("() => window.rockarView && window.rockarView.frames > 0", timeout=180000)
            time.sleep(warmup)
            mark("start")
            c0, w0 = chromium_cpu(profile), time.monotonic()
            t0 = page.evaluate("() => performance.timeOrigin + performance.now()")
            q0 = page.evaluate("() => window.rockarView.queries.length")
            end = time.monotonic() + seconds
            period = seconds / max(taps, 1)
            next_tap = time.monotonic() + 0.5 * period
            while time.monotonic() < end:
                if taps and time.monotonic() >= next_tap:
                    box = page.evaluate(
                        "() => { const r = document.getElementById('view').getBoundingClientRect();"
                        " const b = window.rockarView.box; return {x: r.left + b.x, y: r.top + b.y, w: b.w, h: b.h}; }"
                    )
                    u, v = rng.uniform(0.2, 0.8, 2)
                    page.mouse.click(box["x"] + u * box["w"], box["y"] + v * box["h"])
                    next_tap += period
                time.sleep(0.05)
            t1 = page.evaluate("() => performance.timeOrigin + performance.now()")
            mark("end")
            c1, w1 = chromium_cpu(profile), time.monotonic()
            log = page.evaluate("() => window.rockarView.log")
            queries = page.evaluate(f"() => window.rockarView.queries.slice({q0})")
            answered = page.evaluate("() => window.rockarView.replies.filter((r) => r.what === 'query').length")
            decoder = page.evaluate("() => window.rockarView.decoder || null")
            frame_path = page.evaluate("() => window.rockarView.framePath || null")
            ctx.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)
    rows = [r for r in log if t0 <= r[1] <= t1]
    if frames_path:
        Path(frames_path).write_text(json.dumps({"columns": FRAME_COLUMNS, "rows": rows, "queries": queries}))
    stages = frame_stages(rows)
    lat = np.array([r[1] - r[2] for r in rows if r[2] is not None], np.float64)
    # the view's own share: the renderer's publication of the overlay -> decoded in the page
    own = np.array([r[1] - r[3] for r in rows if r[3] is not None], np.float64)
    q_ms = np.array([q["ms"] for q in queries if q.get("ms") is not None], np.float64)
    q_server = np.array([q["server_ms"] for q in queries if q.get("server_ms") is not None], np.float64)
    q_wait = np.array([q["wait_ms"] for q in queries if q.get("wait_ms") is not None], np.float64)
    seqs = [r[4] for r in rows if r[4] is not None]
    cams = [r[11] for r in rows if len(r) > 11 and r[11] is not None]
    return {
        "view_fps": len(rows) / ((t1 - t0) / 1e3),
        "view_latency_p50_ms": benchutil.percentile(lat, 50),
        "view_latency_p95_ms": benchutil.percentile(lat, 95),
        "query_ms_p50": benchutil.percentile(q_ms, 50),
        "query_ms_p95": benchutil.percentile(q_ms, 95),
        "view_only_latency_p50_ms": benchutil.percentile(own, 50),
        "view_only_latency_p95_ms": benchutil.percentile(own, 95),
        # each stage of the way (:data:`STAGES`); latency / upstream: camera -> decoded / -> overlay published
        **{f"{name}_ms_p{q}": _pct(v, q) for name, v in stages.items() for q in (50, 95)},
        "tail_over_100ms": tail_analysis(stages, 100.0),
        "query_handler_ms_p50": benchutil.percentile(q_server, 50),
        "query_handler_ms_p95": benchutil.percentile(q_server, 95),
        "query_pool_wait_ms_p95": benchutil.percentile(q_wait, 95),
        # the round trip's way: page sent -> node read it -> answered -> the page's message -> answer shown
        **{f"query_{name}_ms_p{q}": _pct(v, q) for name, v in query_way(queries).items() for q in (50, 95)},
        "query_ms_all": [round(float(x), 1) for x in q_ms],
        "query_handler_ms_all": [round(float(x), 1) for x in q_server],
        "page_decoder": decoder,
        # chromium's CPU over the measured window, % of one core per process type as its command line says (the
        # page's renderer, the display compositor in the gpu process, the browser process with the network thread;
        # in the bench's runs the renderer and gpu processes read as `zygote`, the process they are forked from)
        "chromium_cpu_pct": {k: round(100 * (v - c0.get(k, 0.0)) / (w1 - w0), 2) for k, v in sorted(c1.items())},
        "chromium_cpu_pct_total": round(100 * (sum(c1.values()) - sum(c0.values())) / (w1 - w0), 2),
        "page_frame_path": frame_path,
        # where frames are lost: camera frames the node saw, overlays it received, frames the page showed
        "camera_frames": int(cams[-1] - cams[0] + 1) if len(cams) > 1 else None,
        "overlays_received": int(seqs[-1] - seqs[0] + 1) if len(seqs) > 1 else None,
        "page_skipped": int(rows[-1][12] - rows[0][12]) if rows and len(rows[0]) > 12 else None,
        "frames_displayed": len(rows),
        "frames_with_camera_time": int(lat.size),
        "queries_answered": int(q_ms.size),
        "queries_with_a_hit": int(sum(1 for q in queries if q.get("result"))),
        "query_replies": int(answered),
    }


FRAME_COLUMNS = ("stamp_ns", "decoded", "cam_pub", "ovl_pub", "seq", "decode_ms", "rx", "recv", "tx") + (
    "pose_pub",
    "shown",
    "cam_n",
    "page_skipped",
)
#: the stages of a frame's way from the camera to the page, as (name, start column, end column) of the page's log
#: rows: [stamp, decoded, cam_pub, ovl_pub, seq, decode, rx, recv, tx, pose_pub, shown, cam_n, skipped]
STAGES = (
    ("tracker", 2, 9),  # camera published -> its pose published (edge tracker / VIO)
    ("renderer", 9, 3),  # pose published -> overlay published (stamp matching, draw, JPEG)
    ("view_dds", 3, 6),  # overlay published -> the view node's callback (DDS + its executor)
    ("view_server", 6, 8),  # -> handed to the socket by the server's loop thread
    ("view_socket", 8, 7),  # -> the page's WebSocket message (the socket, chromium's network + main threads)
    ("page_decode", 7, 1),  # -> decoded (waiting for an earlier decode included)
    ("page_show", 1, 10),  # -> the next animation frame (the compositor's frame that shows it; not in the latency)
)


def query_way(queries: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    """Each tap query's round trip split [ms]: ``to_node`` (the page's send -> the node read it: the page's main
    thread, chromium's network thread, the socket, the server's loop), ``node`` (-> answered: the pool and the
    handler), ``to_page`` (-> the page's WebSocket message), ``page`` (-> the answer drawn)."""
    way = np.array(
        [[np.nan if v is None else float(v) for v in q["way"]] for q in queries if len(q.get("way") or []) == 5]
    ).reshape(-1, 5)
    return {name: way[:, k + 1] - way[:, k] for k, name in enumerate(("to_node", "node", "to_page", "page"))}


def _pct(v: np.ndarray, q: float) -> float:
    return benchutil.percentile(v[np.isfinite(v)], q)


def frame_stages(rows: list[list[Any]]) -> dict[str, np.ndarray]:
    """Per-frame duration [ms] of each stage of :data:`STAGES` (NaN where a row lacks a time), plus ``latency``
    (camera published -> decoded) and ``upstream`` (camera published -> overlay published)."""
    arr = np.full((len(rows), 13), np.nan)
    for i, r in enumerate(rows):
        for j, v in enumerate(r[:13]):
            if j != 0 and isinstance(v, (int, float)):
                arr[i, j] = float(v)
    out = {name: arr[:, b] - arr[:, a] for name, a, b in STAGES}
    out["latency"] = arr[:, 1] - arr[:, 2]
    out["upstream"] = arr[:, 3] - arr[:, 2]
    return out


def tail_analysis(stages: dict[str, np.ndarray], over_ms: float) -> dict[str, Any]:
    """Which stage holds the frames whose latency is over ``over_ms``: how many of them each stage dominates
    (the largest share of the frame's latency), each stage's median over them, and the upstream share."""
    lat = stages["latency"]
    tail = np.isfinite(lat) & (lat > over_ms)
    names = [n for n, _, _ in STAGES if n != "page_show"]  # the latency ends at the decode
    if not tail.any():
        return {"frames": 0, "share_of_frames": 0.0}
    mat = np.stack([stages[n][tail] for n in names], axis=1)
    full = np.isfinite(mat).all(axis=1)
    dominant: dict[str, int] = dict.fromkeys(names, 0)
    for row in mat[full]:
        dominant[names[int(np.argmax(row))]] += 1
    up = stages["upstream"][tail]
    return {
        "frames": int(tail.sum()),
        "share_of_frames": float(tail.mean()),
        "latency_ms_p50": _pct(lat[tail], 50),
        "dominant_stage": dominant,
        "stage_ms_p50": {n: _pct(mat[:, k], 50) for k, n in enumerate(names)},
        # camera -> overlay published over camera -> decoded: above 0.5 the tail is the graph's, not the view's
        "upstream_share_p50": _pct(up / lat[tail], 50),
    }


def run(args: argparse.Namespace) -> int:
    if not Path(CHROMIUM).is_file():
        print(f"rockar bench view: needs {CHROMIUM} (sudo apt-get install chromium)")
        return 2
    prepared = Path(args.prepared) if args.prepared else REPO / "runs" / "demo" / "prepared"
    cfg, base = load_prepare_config(None)
    run_chain(cfg, base, prepared, log=lambda s: None)
    probe = reported_machine_probe()
    work = Path(tempfile.mkdtemp(prefix="rockar_bench_view_"))
    state = work / "view_state"
    bag = Path(args.bag).resolve()
    graph = build_graph(bag, prepared, work / "session_bag", args.domain, 1.0)
    graph["nodes"].append(view_node(prepared, state))
    with looped_graph(graph, work) as sampler:
        url = wait_view_url(state, sampler.launcher)
        print(f"field view at {url}; measuring {args.seconds:.0f} s after a {args.warmup:.0f} s warm-up", flush=True)
        sampler.cpu.clear()
        load0 = os.getloadavg()[0]
        view_pid = sampler.launcher.pids().get("field_view")
        marks: dict[str, tuple[dict[str, int], dict[str, float], float]] = {}

        def mark(what: str) -> None:  # the CPU samples taken so far and the view's threads' CPU time
            n = {name: len(v) for name, v in sampler.cpu.items()}
            marks[what] = (n, thread_cpu(view_pid) if view_pid else {}, time.monotonic())

        if args.decoder != "ImageDecoder":
            url += ("&" if "?" in url else "?") + "decoder=" + args.decoder
        if args.frame_path != "worker":
            url += ("&" if "?" in url else "?") + "frames=" + args.frame_path
        page = measure_page(url, args.seconds, args.warmup, args.taps, args.frames, mark)
        load1 = os.getloadavg()[0]
    # CPU over the measured window (the page's warm-up and the nodes' start-up loads excluded, like the latency);
    # with_startup: from the view's URL on (the page's launch, the site model's load, the warm-up included)
    (n0, th0, w0), (n1, th1, w1) = marks["start"], marks["end"]
    cpu = {name: float(np.mean(v[n0.get(name, 0) : n1.get(name, len(v))])) for name, v in sampler.cpu.items() if v}
    cpu_startup = {name: float(np.mean(v)) for name, v in sampler.cpu.items() if v}
    # % of one core per thread name of the view node over the measured window
    threads = {k: round(100 * (v - th0.get(k, 0.0)) / (w1 - w0), 2) for k, v in th1.items()}
    results: dict[str, Any] = {
        "view_fps": page["view_fps"],
        "view_latency_p95_ms": page["view_latency_p95_ms"],
        "view_cpu_pct": cpu.get("field_view", float("nan")),
        "query_ms_p95": page["query_ms_p95"],
        **{k: v for k, v in page.items() if k not in ("view_fps", "view_latency_p95_ms", "query_ms_p95")},
        "view_cpu_pct_with_startup": cpu_startup.get("field_view", float("nan")),
        "cpu_pct_per_node": cpu,
        "view_cpu_pct_per_thread": dict(sorted(threads.items(), key=lambda kv: -kv[1])),
        "seconds": args.seconds,
        "bag": str(bag),
        "camera": _camera_of(bag),
        "machine_probe": probe,
        # the 1-minute load average before / after the measurement (2 cores: above 2 every process waits for a core)
        "load_avg_1min": [round(load0, 2), round(load1, 2)],
    }
    benchutil.report(results, args.json, "rockar bench view", AIMS)
    shutil.rmtree(work, ignore_errors=True)
    return 0
