"""``rockar demo``: the whole field session on the committed sample data, with a report.

1. **prepare** — ``rockar prepare all`` on the committed synthetic site
   (``bags/site``): discontinuities, susceptibility maps, tracking template.
   Cached: a second run with unchanged inputs takes seconds.
2. **session** — the full graph, each node its own process, launched with
   :mod:`rock_tracking.launcher`: ``bag_player`` replays a committed session
   (camera JPEGs republished decoded, IMU, camera_info, ground truth),
   ``edge_tracker``, ``vio_fallback``, ``susceptibility_map_server``,
   ``overlay_renderer``, ``topic_monitor`` and ``bag_recorder``, which records
   everything the graph publishes to a new bag. The player is *required*: when
   the replay ends the graph stops.
3. **report** — :mod:`rockar_tools.session_report` on the new bag: pose source
   and inlier-ratio timeline, pose error against ground truth, end-to-end
   latency, plus the stereonet and susceptibility figures of step 1 and the
   AR overlay video (MP4) made from the recorded overlay frames.

Outputs go to ``--out`` (default ``runs/demo``): ``prepared/``, ``graph.yaml``,
``session_bag/``, ``launch.log``, ``report/report.html`` (and ``.md``).
"""

from __future__ import annotations

import argparse
import importlib.metadata as md
import io
import json
import math
import shutil
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import yaml

from rock_msgs_py import contract as C
from rock_msgs_py.image import compressed_to_array
from rock_tracking.bag import decode, open_bag
from rock_tracking.launcher import Graph, GraphError, Launcher, load_graph
from rock_tracking.video import VideoWriter
from rockar_tools.cli_prepare_all import load_prepare_config, run_chain
from rockar_tools.session_report import analyse_session, write_report

REPO = Path(__file__).resolve().parents[4]
BAGS = REPO / "bags"
#: the mesh of the committed synthetic site (bags/site), which the sample sessions were rendered from
SITE_MESH = BAGS / "site" / "site.obj"

#: topics the recorder keeps (the camera only compressed, to keep the session bag small)
RECORD_TOPICS = [
    C.TOPIC_IMAGE_COMPRESSED,
    C.TOPIC_CAMERA_INFO,
    C.TOPIC_IMU,
    C.TOPIC_GT_POSE,
    C.TOPIC_EDGE_POSE,
    C.TOPIC_EDGE_STATUS,
    C.TOPIC_PREDICTED_POSE,
    C.TOPIC_CAMERA_POSE,
    C.TOPIC_CAMERA_POSE_STATUS,
    C.TOPIC_VIO_ODOM,
    C.TOPIC_TF,
    C.TOPIC_TF_STATIC,
    C.TOPIC_OVERLAY_COMPRESSED,
    C.TOPIC_MAP_PLANAR,
    C.TOPIC_TEMPLATE_EDGES,
    C.TOPIC_DIAGNOSTICS,
]


#: CPU niceness of the nodes off the camera -> pose -> overlay path (recorder, map server, monitor): on a busy
#: 2-core tablet the scheduler then gives the tracker, the VIO and the renderer the cores first.  The recorder
#: can wait: a bag's log times are the middleware's reception times, taken before its callback runs
NICE_OFF_PATH = 5


def _figure(value: Any, scale: float, unit: str) -> str:
    """``value * scale`` with one decimal and its unit, or "-" when the report has no such figure."""
    try:
        v = float(value) * scale
    except (TypeError, ValueError):
        return "-"
    return f"{v:.1f} {unit}" if math.isfinite(v) else "-"


def has_executable(package: str, name: str) -> bool:
    try:
        eps = md.distribution(package).entry_points
    except md.PackageNotFoundError:
        return False
    for ep in eps:
        if ep.group == "console_scripts" and ep.name == name:
            module = ep.value.partition(":")[0]
            try:
                __import__(module)
            except ModuleNotFoundError:
                return False
            return True
    return False


#: the edge tracker and the VIO use grey frames only: in the replay graph they take the player's mono8
#: ``camera/image_mono`` (``decode_mono``), not the rgb8 frames (at 1280x720 receiving a frame costs a
#: subscriber 7.3 ms of CPU in rgb8, 3.4-4.0 ms in mono8)
MONO_REMAP = {C.TOPIC_IMAGE: C.TOPIC_IMAGE_MONO}


def build_graph(
    bag: Path,
    prepared: Path,
    session_bag: Path,
    domain: int,
    rate: float,
    record_raw_camera: bool = False,
    site_mesh: Path | None = SITE_MESH,
) -> dict[str, Any]:
    """The demo graph as a graph-file mapping (see :mod:`rock_tracking.launcher`).

    ``site_mesh``: the survey mesh the VIO ray casts its landmarks onto (default: the committed
    synthetic site the sample bags were rendered from; None = triangulated landmarks only)."""
    template = prepared / "template" / "template.json"
    nodes = _core_nodes(prepared, template, session_bag, record_raw_camera)
    vio = has_executable("rock_tracking", "vio_fallback")
    if vio:
        nodes.insert(3, _vio_node(site_mesh))
    if has_executable("rock_tracking", "tf_publisher"):
        nodes.append(_tf_node(template, vio))
    nodes.append(_player_node(bag, rate, vio, record_raw_camera))
    return {
        "graph": "rockar_demo",
        "ros_domain_id": domain,
        "discovery_range": "LOCALHOST",
        "restart": {"policy": "on-failure", "max_restarts": 3, "backoff_s": 0.5},
        "stop_timeout_s": 15,
        "nodes": nodes,
    }


def _core_nodes(prepared: Path, template: Path, session_bag: Path, record_raw_camera: bool) -> list[dict[str, Any]]:
    """Recorder, map server, edge tracker, overlay renderer and topic monitor."""
    return [
        {
            "name": "bag_recorder",
            "package": "rock_tracking",
            "executable": "bag_recorder",
            "parameters": {
                "output": str(session_bag),
                "topics": RECORD_TOPICS + ([C.TOPIC_IMAGE, C.TOPIC_OVERLAY] if record_raw_camera else []),
            },
            "restart": {"policy": "never"},
            "nice": NICE_OFF_PATH,
        },
        {
            "name": "map_server",
            "package": "rock_susceptibility",
            "executable": "susceptibility_map_server",
            "parameters": {"directory": str(prepared / "susceptibility"), "template": str(template)},
            "nice": NICE_OFF_PATH,
        },
        {
            "name": "edge_tracker",
            "package": "rock_tracking",
            "executable": "edge_tracker",
            "params_file": "pkg://rock_tracking/config/edge_tracker.yaml",
            "parameters": {"template_path": str(template)},
            "remap": MONO_REMAP,
        },
        {
            "name": "overlay_renderer",
            "package": "rock_tracking",
            "executable": "overlay_renderer",
            "params_file": "pkg://rock_tracking/config/overlay_renderer.yaml",
            # the bag's JPEG frames, decoded in the renderer: cheaper than receiving rgb8 (1280x720: ~4.7 ms
            # against ~7 ms), and the player then publishes no rgb8 frames at all
            "parameters": {"image_transport": "compressed", "guide.template": str(template)},  # guide ghost
        },
        {
            "name": "topic_monitor",
            "package": "rock_tracking",
            "executable": "topic_monitor",
            # camera_info has the frame rate and stamps of the camera without its 1 MB frames; the compressed
            # overlay is what the recorder takes anyway (a raw subscriber would make the renderer serialise
            # every raw overlay frame)
            "parameters": {"topics": [C.TOPIC_CAMERA_INFO, C.TOPIC_CAMERA_POSE, C.TOPIC_OVERLAY_COMPRESSED]},
            "nice": NICE_OFF_PATH,
        },
    ]


def _vio_node(site_mesh: Path | None) -> dict[str, Any]:
    """The VIO fallback, ray casting onto ``site_mesh`` when given."""
    vio_node: dict[str, Any] = {
        "name": "vio_fallback",
        "package": "rock_tracking",
        "executable": "vio_fallback",
        "params_file": "pkg://rock_tracking/config/vio_fallback.yaml",
        "remap": MONO_REMAP,
        # the sample data is the simulator's tablet: its calibration is given explicitly
        "parameters": {"calibration_file": "pkg://rock_tracking/config/calibration_sim.yaml"},
    }
    if site_mesh is not None:
        # absolute landmarks ray cast onto the site model; the synthetic site's mesh ends at the foot of
        # the cliff and its renderer draws flat ground at z = 0 there, which a look-away view mostly sees
        vio_node["parameters"].update({"site_mesh_path": str(site_mesh), "site_ground": True, "site_ground_z": 0.0})
    return vio_node


def _tf_node(template: Path, vio: bool) -> dict[str, Any]:
    """/tf and /tf_static (docs/tf.md): the camera pose and the static frames, from the VIO's calibration."""
    return {
        "name": "tf_publisher",
        "package": "rock_tracking",
        "executable": "tf_publisher",
        "params_file": "pkg://rock_tracking/config/tf_publisher.yaml",
        "parameters": {"template_path": str(template), "calibration_node": "vio_fallback" if vio else ""},
        "nice": NICE_OFF_PATH,
    }


def _player_node(bag: Path, rate: float, vio: bool, record_raw_camera: bool) -> dict[str, Any]:
    """The bag player, started once every consumer has subscribed."""
    # The player starts once every consumer has subscribed (the tracker and the overlay subscribe only after
    # warming up their kernels), and ends the session when the bag ends. Subscriptions it waits for:
    # camera/image_mono (tracker, vio), .../compressed (recorder, overlay), camera_info (tracker,
    # overlay, vio, recorder, monitor), imu (vio, recorder), ground truth (recorder).
    expected = 9 + (3 if vio else 0)
    return {
        "name": "bag_player",
        "package": "rock_tracking",
        "executable": "bag_player",
        "parameters": {
            "bag": str(bag),
            "rate": rate,
            "wait_for_subscribers": expected,
            # grey frames for the tracker and the VIO (MONO_REMAP): they receive a third of the bytes;
            # rgb8 frames only for a recorder of the raw camera (the renderer decodes the JPEGs itself)
            "decode_mono": True,
            "decode_compressed": record_raw_camera,
            "wait_timeout_s": 120.0,
            # the best-effort image subscribers (tracker, VIO, overlay) finish matching a little after the
            # player counted them: without this the overlay missed the first one or two frames
            "start_delay_s": 0.5,
            "linger_s": 3.0,
            # in a full graph on two cores the CPU a spin-wait burns per message (~300 messages/s) costs
            # more latency elsewhere than the sub-millisecond interval precision gains
            "spin_window_ms": 0.2,
        },
        "required": True,
        "restart": {"policy": "never"},
    }


def view_node(prepared: Path, state_dir: Path, port: int = 0) -> dict[str, Any]:
    """The ``field_view`` node of a replay graph (the tablet's AR screen; ``rockar view --state-dir`` opens it).

    ``port`` 0 = any free port (its URL is in ``state_dir/view.json``); notes go to ``state_dir/notes.json``
    so a demo never writes into the prepared site."""
    return {
        "name": "field_view",
        "package": "rock_tracking",
        "executable": "field_view",
        "params_file": "pkg://rock_tracking/config/field_view.yaml",
        "parameters": {
            "prepared_dir": str(prepared),
            "state_dir": str(state_dir),
            "notes_path": str(state_dir / "notes.json"),
            "port": int(port),
        },
        "nice": NICE_OFF_PATH,
    }


def view_screenshot(state_dir: Path, out: Path, stop: threading.Event, after_s: float = 3.0) -> str:
    """Open the running view in headless chromium and save a PNG of it once frames flow (+ ``after_s``).

    Returns what happened in words (the report says it); never raises."""
    try:  # optional, and about 0.26 s to import (measured): only the --view screenshot needs it
        from playwright.sync_api import sync_playwright
    except ImportError:
        return "no screenshot of the field view: playwright is not installed"
    if not Path("/usr/bin/chromium").is_file():
        return "no screenshot of the field view: no /usr/bin/chromium (sudo apt-get install chromium)"
    deadline = time.monotonic() + 120.0
    url = None
    while url is None and time.monotonic() < deadline and not stop.is_set():
        try:
            url = json.loads((state_dir / "view.json").read_text())["url"]
        except (OSError, ValueError, KeyError):
            time.sleep(0.2)
    if url is None:
        return "no screenshot of the field view: it did not start"

    profile = tempfile.mkdtemp(prefix="rockar_demo_chromium_")
    try:
        with sync_playwright() as pw:
            ctx = pw.chromium.launch_persistent_context(
                profile,
                executable_path="/usr/bin/chromium",
                headless=True,
                args=["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--no-first-run"],
                viewport={"width": 1280, "height": 800},
            )
            page = ctx.new_page()
            page.goto(url)
            page.wait_for_function("() => window.rockarView && window.rockarView.frames > 0", timeout=120000)
            # a moment with the tracker locked (EDGE) when there is one, else after_s
            t_end = time.monotonic() + 20.0
            time.sleep(after_s)
            while time.monotonic() < t_end and page.text_content("#source") != "EDGE" and not stop.is_set():
                time.sleep(0.2)
            # one tap query at the middle of the image: the answer card, and the renderer anchors it on the rock
            n0 = page.evaluate("() => window.rockarView.queries.length")
            box = page.evaluate(
                "() => { const r = document.getElementById('view').getBoundingClientRect();"
                " const b = window.rockarView.box; return {x: r.left + b.x, y: r.top + b.y, w: b.w, h: b.h}; }"
            )
            page.mouse.click(box["x"] + 0.5 * box["w"], box["y"] + 0.6 * box["h"])
            try:
                page.wait_for_function(f"() => window.rockarView.queries.length > {n0}", timeout=10000)
                time.sleep(1.0)  # the anchored answer on the next frames
            except Exception:
                pass
            page.screenshot(path=str(out))
            frames = page.evaluate("() => window.rockarView.frames")
            ctx.close()
    except Exception as exc:  # a screenshot is a nice-to-have: the demo's report goes on without it
        return f"no screenshot of the field view: {exc}"
    finally:
        shutil.rmtree(profile, ignore_errors=True)
    return f"field view screenshot after {frames} frames in headless chromium: {out.name}"


def video_from_bag(bag: Path, out: Path, topic: str = C.TOPIC_OVERLAY_COMPRESSED, fps: float = 30.0) -> int:
    """Write the recorded overlay frames of ``bag`` to an H.264 MP4 (:mod:`rock_tracking.video`); returns
    the number of frames."""
    writer = None
    n = 0
    for m in open_bag(bag).messages([topic]):
        rgb = compressed_to_array(decode(m), encoding="rgb8")
        if writer is None:
            h, w = rgb.shape[:2]
            writer = VideoWriter(out, fps, (w, h))
        writer.write(rgb)
        n += 1
    if writer is not None:
        writer.close()
    return n


class _Tee(io.TextIOBase):
    """Launcher output to a log file, with a one-line live progress on the terminal."""

    def __init__(self, path: Path, verbose: bool) -> None:
        self.file = path.open("w")
        self.verbose = verbose
        self.lines = 0

    def write(self, s: str) -> int:
        self.file.write(s)
        self.lines += s.count("\n")
        if self.verbose:
            sys.stdout.write(s)
        return len(s)

    def flush(self) -> None:
        self.file.flush()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default=str(REPO / "runs" / "demo"), help="output directory (default runs/demo)")
    parser.add_argument("--bag", default=str(BAGS / "look_away"), help="session bag to replay (default bags/look_away)")
    parser.add_argument("--rate", type=float, default=1.0, help="replay speed factor")
    parser.add_argument("--domain", type=int, default=77, help="ROS_DOMAIN_ID of the demo graph")
    parser.add_argument("--force", action="store_true", help="re-run the offline preparation")
    parser.add_argument("--verbose", action="store_true", help="stream every node's log to the terminal")
    parser.add_argument(
        "--view",
        action="store_true",
        help="also run the field view (the tablet's AR screen; open it with `rockar view --state-dir OUT/view`); "
        "the report gets a screenshot of it",
    )
    parser.add_argument("--view-port", type=int, default=8470, help="TCP port of the field view (with --view)")


def _prepare(out: Path, force: bool) -> Path | None:
    """Step 1: the prepared site under ``out`` (None, with the reason printed, without a template)."""
    cfg, base = load_prepare_config(None)
    prepared = out / "prepared"
    status = run_chain(cfg, base, prepared, force=force)
    for stage, st in status.items():
        print(f"      {stage:16s} {st}")
    if not (prepared / "template" / "template.json").is_file():
        print("rockar demo: the template stage produced no template.json; see the messages above", file=sys.stderr)
        return None
    return prepared


def _graph_file(args: argparse.Namespace, out: Path, bag: Path, prepared: Path, session_bag: Path) -> Path:
    """The session graph (plus the field view with ``--view``) written to ``out/graph.yaml``."""
    graph_file = out / "graph.yaml"
    graph_dict = build_graph(bag, prepared, session_bag, args.domain, args.rate)
    if args.view:
        view_state = out / "view"
        (view_state / "view.json").unlink(missing_ok=True)
        graph_dict["nodes"].insert(-1, view_node(prepared, view_state, args.view_port))
        where = f"http://127.0.0.1:{args.view_port}/" if args.view_port else "its URL"
        print(f"      field view: `rockar view --state-dir {view_state}` ({where})")
    graph_file.write_text(yaml.safe_dump(graph_dict))
    return graph_file


def _run_graph(
    args: argparse.Namespace, out: Path, graph: Graph, shot_file: Path, t_start: float
) -> tuple[int, list[str]]:
    """Step 2: run the graph to its end (the player ends it), with the view's screenshot taken meanwhile.

    Returns the launcher's exit code and the screenshot's note (empty without ``--view``).
    """
    log = _Tee(out / "launch.log", args.verbose)
    launcher = Launcher(graph, out=log)  # type: ignore[arg-type]
    previous = {s: signal.signal(s, launcher.request_stop) for s in (signal.SIGINT, signal.SIGTERM)}
    result: dict[str, int] = {}
    th = threading.Thread(target=lambda: result.__setitem__("code", launcher.run()), daemon=True)
    th.start()
    shot_note: list[str] = []
    ended = threading.Event()
    shooter = None
    if args.view:
        shooter = threading.Thread(
            target=lambda: shot_note.append(view_screenshot(out / "view", shot_file, ended)), daemon=True
        )
        shooter.start()
    while th.is_alive():
        th.join(timeout=2.0)
        if not args.verbose:
            print(f"\r      running: {time.monotonic() - t_start:5.0f} s, {log.lines} log lines", end="", flush=True)
    print()
    ended.set()
    if shooter is not None:
        shooter.join(timeout=30)
    for s, h in previous.items():
        signal.signal(s, h)
    log.flush()
    return result.get("code", 1), shot_note


def _extra_figures(prepared: Path, shot_file: Path) -> dict[str, Path]:
    """The preparation's figures and the field view's screenshot, for the report."""
    extra: dict[str, Path] = {}
    for name, rel in [
        ("stereonet (joint sets)", "discontinuities/stereonet.png"),
        ("segmented cloud", "discontinuities/segmented_3d.png"),
    ]:
        if (prepared / rel).is_file():
            extra[name] = prepared / rel
    for png in sorted((prepared / "susceptibility").glob("*.png")):
        extra[f"susceptibility: {png.stem}"] = png
    if shot_file.is_file():
        extra["field view (the tablet's screen, headless chromium)"] = shot_file
    return extra


def run(args: argparse.Namespace) -> int:
    """Prepare the site, replay the session through the graph, analyse it and write the report."""
    out = Path(args.out).resolve()
    bag = Path(args.bag).resolve()
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.monotonic()

    def step(i: int, text: str) -> None:
        print(f"[{i}/4] {text}  ({time.monotonic() - t_start:.0f} s)", flush=True)

    if not bag.exists():
        print(f"rockar demo: session bag {bag} not found (see bags/README.md to generate it)", file=sys.stderr)
        return 2

    step(1, "prepare the site: discontinuities → susceptibility → template")
    prepared = _prepare(out, args.force)
    if prepared is None:
        return 1

    step(2, f"field session: replay {bag.name} through the graph (each node its own process)")
    session_bag = out / "session_bag"
    if session_bag.exists():
        shutil.rmtree(session_bag)
    graph_file = _graph_file(args, out, bag, prepared, session_bag)
    try:
        graph = load_graph(graph_file)
    except GraphError as exc:
        print(f"rockar demo: {exc}", file=sys.stderr)
        return 2
    shot_file = out / "report" / "field_view.png"
    shot_file.parent.mkdir(parents=True, exist_ok=True)
    shot_file.unlink(missing_ok=True)
    code, shot_note = _run_graph(args, out, graph, shot_file, t_start)
    if code != 0:
        print(f"rockar demo: the graph ended with code {code}; see {out / 'launch.log'}", file=sys.stderr)
        return 1

    step(3, "analyse the recorded session")
    analysis = analyse_session(session_bag)
    video = out / "report" / "overlay.mp4"
    video.parent.mkdir(parents=True, exist_ok=True)
    frames = video_from_bag(session_bag, video)

    step(4, "write the report")
    report = write_report(
        analysis,
        out / "report",
        extra_figures=_extra_figures(prepared, shot_file),
        video=video if frames else None,
        notes=[f"{frames} overlay frames in the video", f"graph: {graph_file}", f"node logs: {out / 'launch.log'}"]
        + shot_note,
    )
    summ = analysis.summary()
    lat = summ["e2e_latency_ms"]
    print(
        f"      camera frames {summ['camera_frames']}, overlay frames {summ['overlay_frames']}, "
        f"pose error median {_figure(summ['pose_error_trans_m']['median'], 100.0, 'cm')}, "
        f"latency p95 {_figure(lat['p95'], 1.0, 'ms')}"
    )
    print(f"done in {time.monotonic() - t_start:.0f} s: {report.with_suffix('.html')}")
    return 0
