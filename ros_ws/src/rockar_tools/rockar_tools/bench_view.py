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
  ``rockar bench system``);
- ``query_ms_p95``: taps on the view at random image points (seeded) → the answer on screen (the page's
  send → reply-handled time).

Details: ``view_only_latency_p95_ms`` (the renderer's publication of the overlay → decoded in the page: the
view's own share of the latency), split into ``view_dds_ms`` (→ the node's callback: DDS + the executor),
``view_server_ms`` (→ handed to the socket by the server's loop thread), ``view_socket_ms`` (→ the page's
WebSocket message: the socket and the browser's network and main threads) and ``page_decode_ms`` (→ the frame
decoded, waiting for an earlier decode included), each ``_p50`` / ``_p95``; ``page_decoder`` (``--decoder``);
the CPU of every node.  The machine is shared: ``machine_probe`` (as in ``rockar bench system``) and
``load_avg_1min`` (before / after the measurement) say how loaded it was.

Aims: ``view_fps`` ≥ 29, ``view_latency_p95_ms`` ≤ 60, ``view_cpu_pct`` ≤ 10, ``query_ms_p95`` ≤ 100.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from playwright.sync_api import sync_playwright

from rock_tracking.launcher import Launcher
from rockar_tools import benchutil
from rockar_tools.bench_system import _camera_of, looped_graph, reported_machine_probe
from rockar_tools.cli_prepare_all import load_prepare_config, run_chain
from rockar_tools.demo import BAGS, REPO, build_graph, view_node

AIMS = {"view_fps": "≥ 29", "view_latency_p95_ms": "≤ 60", "view_cpu_pct": "≤ 10", "query_ms_p95": "≤ 100"}
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    benchutil.add_json_argument(parser)
    parser.add_argument("--bag", default=str(BAGS / "front"), help="session replayed in a loop (default bags/front)")
    parser.add_argument("--seconds", type=float, default=30.0, help="measured time [s] (after the warm-up)")
    parser.add_argument("--warmup", type=float, default=8.0, help="time after the first frame before measuring [s]")
    parser.add_argument("--taps", type=int, default=30, help="tap queries sent during the run")
    parser.add_argument("--prepared", default=None, help="prepared site directory (default: runs/demo/prepared)")
    parser.add_argument("--domain", type=int, default=79)
    parser.add_argument(
        "--decoder",
        choices=("ImageDecoder", "createImageBitmap"),
        default="ImageDecoder",
        help="the page's JPEG decoder (ImageDecoder falls back to createImageBitmap where the browser lacks it)",
    )


def _wait_url(state: Path, launcher: Launcher, timeout: float = 120.0) -> str:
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


def measure_page(url: str, seconds: float, warmup: float, taps: int) -> dict[str, Any]:
    """Open ``url`` in headless chromium; the page's frame, latency and query figures over ``seconds``."""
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
            log = page.evaluate("() => window.rockarView.log")
            queries = page.evaluate(f"() => window.rockarView.queries.slice({q0})")
            answered = page.evaluate("() => window.rockarView.replies.filter((r) => r.what === 'query').length")
            decoder = page.evaluate("() => window.rockarView.decoder || null")
            ctx.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)
    rows = [r for r in log if t0 <= r[1] <= t1]
    lat = np.array([r[1] - r[2] for r in rows if r[2] is not None], np.float64)
    # the view's own share: the renderer's publication of the overlay -> decoded in the page
    own = np.array([r[1] - r[3] for r in rows if r[3] is not None], np.float64)
    decode = np.array([r[5] for r in rows if len(r) > 5 and r[5] is not None], np.float64)
    # the view's share split at the node's callback (rx), the server's send (tx) and the page's WebSocket message
    # (recv): ovl_pub -> rx is DDS + the executor, rx -> tx the hand-off to the server's loop thread, tx -> recv
    # the socket + the browser's network and main threads; recv -> decoded is page_decode
    split = [r for r in rows if len(r) > 8 and None not in (r[3], r[6], r[8])]
    node_in = np.array([r[6] - r[3] for r in split], np.float64)
    server = np.array([r[8] - r[6] for r in split], np.float64)
    socket = np.array([r[7] - r[8] for r in split], np.float64)
    q_ms = np.array([q["ms"] for q in queries if q.get("ms") is not None], np.float64)
    return {
        "view_fps": len(rows) / ((t1 - t0) / 1e3),
        "view_latency_p50_ms": benchutil.percentile(lat, 50),
        "view_latency_p95_ms": benchutil.percentile(lat, 95),
        "query_ms_p50": benchutil.percentile(q_ms, 50),
        "query_ms_p95": benchutil.percentile(q_ms, 95),
        "view_only_latency_p50_ms": benchutil.percentile(own, 50),
        "view_only_latency_p95_ms": benchutil.percentile(own, 95),
        # in the page: the WebSocket message received -> the frame decoded and drawn (chromium's own share)
        "page_decode_ms_p50": benchutil.percentile(decode, 50),
        "page_decode_ms_p95": benchutil.percentile(decode, 95),
        "view_dds_ms_p50": benchutil.percentile(node_in, 50),
        "view_dds_ms_p95": benchutil.percentile(node_in, 95),
        "view_server_ms_p50": benchutil.percentile(server, 50),
        "view_server_ms_p95": benchutil.percentile(server, 95),
        "view_socket_ms_p50": benchutil.percentile(socket, 50),
        "view_socket_ms_p95": benchutil.percentile(socket, 95),
        "page_decoder": decoder,
        "frames_displayed": len(rows),
        "frames_with_camera_time": int(lat.size),
        "queries_answered": int(q_ms.size),
        "queries_with_a_hit": int(sum(1 for q in queries if q.get("result"))),
        "query_replies": int(answered),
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
        url = _wait_url(state, sampler.launcher)
        print(f"field view at {url}; measuring {args.seconds:.0f} s after a {args.warmup:.0f} s warm-up", flush=True)
        sampler.cpu.clear()
        load0 = os.getloadavg()[0]
        if args.decoder != "ImageDecoder":
            url += ("&" if "?" in url else "?") + "decoder=" + args.decoder
        page = measure_page(url, args.seconds, args.warmup, args.taps)
        load1 = os.getloadavg()[0]
    cpu = {name: float(np.mean(v)) for name, v in sampler.cpu.items() if v}
    results: dict[str, Any] = {
        "view_fps": page["view_fps"],
        "view_latency_p95_ms": page["view_latency_p95_ms"],
        "view_cpu_pct": cpu.get("field_view", float("nan")),
        "query_ms_p95": page["query_ms_p95"],
        **{k: v for k, v in page.items() if k not in ("view_fps", "view_latency_p95_ms", "query_ms_p95")},
        "cpu_pct_per_node": cpu,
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
