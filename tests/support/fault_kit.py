"""Shared helpers of the fault and interoperability tests (tests/test_faults_*.py, tests/test_interop.py).

- :func:`node_cmd`: the command line of a node's ``main()`` with ``-p name:=value`` parameters.
- :func:`diag_values` / :func:`diag_count`: the latest ``diagnostics`` key/values of one node.
- :func:`small_camera`, :func:`write_block_template`, :func:`block_frames`: a 160x120 camera and a
  tracker scene (``rock_sim.tracker_scene``) whose template the edge tracker can load.
- :func:`prepare_map_dir`: a tiny prepared susceptibility directory (two planar patches, seeded).
- :func:`fake_iio_tree`: a fake IIO sysfs tree (accelerometer + gyroscope at rest) for ``imu.iio_root``.
- :func:`build_graph`: the whole test graph as a ``rockar launch`` file (ingest, tracker, VIO, overlay,
  map server, recorder, monitor, player).
- :class:`LaunchRun`: ``rockar launch`` as a subprocess, its output collected, node PIDs parsed.
- :func:`raw_cdr`: the CDR bytes of a message (for ``publisher.publish(bytes)``).
- :func:`rss_mb`: the resident memory of a process [MB] (``/proc/PID/status`` VmRSS).
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from rockar_tools.bench_fuzz import block_frames, rss_mb, small_camera, write_block_template  # noqa: F401 - re-exported

ROCKAR = [sys.executable, "-m", "rockar_tools.cli"]


def node_cmd(module: str, params: dict[str, Any] | None = None, extra: Sequence[str] = ()) -> list[str]:
    """``python -c 'from MODULE import main; ...' --ros-args -p k:=v ...`` (lists as YAML flow sequences)."""
    cmd = [sys.executable, "-c", f"import sys; from {module} import main; sys.exit(main())", *extra, "--ros-args"]
    for k, v in (params or {}).items():
        if isinstance(v, bool):
            text = "true" if v else "false"
        elif isinstance(v, (list, tuple)):
            text = "[" + ", ".join(json.dumps(x) for x in v) + "]"
        else:
            text = str(v)
        cmd += ["-p", f"{k}:={text}"]
    return cmd


def diag_values(msgs: list[Any], node: str) -> dict[str, str]:
    """Key/values of the newest ``DiagnosticStatus`` whose name ends with ``node`` (``{}`` if none yet)."""
    for arr in reversed(list(msgs)):
        for st in arr.status:
            if st.name.endswith(node):
                out = {kv.key: kv.value for kv in st.values}
                out["_level"] = str(int.from_bytes(st.level, "little") if isinstance(st.level, bytes) else st.level)
                out["_message"] = st.message
                return out
    return {}


def diag_count(msgs: list[Any], node: str, key: str) -> int:
    """Counter ``key`` of ``node`` in its newest diagnostics (0 when absent)."""
    v = diag_values(msgs, node).get(key, "0")
    try:
        return int(v)
    except ValueError:
        return 0


def raw_cdr(msg: Any) -> bytes:
    from rclpy.serialization import serialize_message

    return bytes(serialize_message(msg))


# --- cameras, templates, scenes ----------------------------------------------------------------
def make_cliff(seed: int = 0, n: int = 800) -> tuple[np.ndarray, np.ndarray]:
    """Two 6 m x 6 m patches facing east (a 70° slope and a 110° overhang) with exact normals [m]."""
    rng = np.random.default_rng(seed)
    pts, nrm = [], []
    for cy, slope in ((0.0, 70.0), (10.0, 110.0)):
        s = np.radians(slope)
        nv = np.array([np.sin(s), 0.0, np.cos(s)])
        a = np.array([0.0, 1.0, 0.0])
        b = np.cross(nv, a)
        uv = rng.uniform(-3, 3, (n, 2))
        pts.append(np.array([0.0, cy, 0.0]) + uv[:, :1] * a + uv[:, 1:] * b)
        nrm.append(np.tile(nv, (n, 1)))
    return np.vstack(pts), np.vstack(nrm)


def prepare_map_dir(directory: Path, seed: int = 0) -> Path:
    """A prepared susceptibility directory (``rockar prepare susceptibility`` layout) of :func:`make_cliff`."""
    from rock_susceptibility.kinematics import JointSet
    from rockar_tools.cli_susceptibility import DEFAULTS, prepare_susceptibility

    sets = [JointSet("J1", 40, 90, 0.5, 5.0), JointSet("J2", 60, 270), JointSet("J3", 50, 150, 1.0, 2.0)]
    xyz, nrm = make_cliff(seed)
    cfg = json.loads(json.dumps(DEFAULTS))
    cfg["figures"] = False
    prepare_susceptibility(xyz, sets, directory, cfg, normals=nrm, origin=np.zeros(3), progress=False)
    return directory


# --- the test graph -------------------------------------------------------------------------------
def fake_iio_tree(root: Path) -> Path:
    """``root/iio:device0``: a combined accelerometer + gyroscope at rest (+9.81 m/s² on z)."""
    dev = root / "iio:device0"
    dev.mkdir(parents=True)
    (dev / "name").write_text("fake-imu\n")
    for kind, raw, scale in (("accel", (0, 0, 1000), 0.00981), ("anglvel", (1, -2, 3), 0.001)):
        for ax, v in zip("xyz", raw, strict=True):
            (dev / f"in_{kind}_{ax}_raw").write_text(f"{v}\n")
        (dev / f"in_{kind}_scale").write_text(f"{scale}\n")
    return dev


def _replay_bag(directory: Path) -> Path:
    """A 1 s bag of std_msgs/String on /replay/chatter (reliable)."""
    from std_msgs.msg import String

    from rock_msgs_py.contract import QOS_RELIABLE
    from rock_tracking.bag import BagWriter

    with BagWriter(directory) as w:
        w.add_topic("/replay/chatter", "std_msgs/msg/String", QOS_RELIABLE)
        for i in range(20):
            w.write("/replay/chatter", raw_cdr(String(data=f"msg {i}")), 1_000_000_000 + i * 50_000_000)
    return directory


def build_graph(
    tmp: Path, domain: int, exclude: Sequence[str] = (), params: dict[str, dict[str, Any]] | None = None
) -> Path:
    """The fault-test graph (tests/test_faults_kill.py) as ``tmp/graph.yaml``.

    ``exclude``: node names left out; ``params``: node name -> parameter overrides.
    """
    cam = small_camera()
    scene, tpl = write_block_template(tmp / "template" / "template.json", cam)
    folder = tmp / "frames"
    folder.mkdir()
    for i, img in enumerate(block_frames(scene, cam, 3)):
        cv2.imwrite(str(folder / f"{i:03d}.png"), img)
    calib = tmp / "calib.yaml"
    cam.to_yaml(calib)
    fake_iio_tree(tmp / "iio")
    prepared = prepare_map_dir(tmp / "prepared")

    def node(name: str, pkg: str, exe: str, **params: Any) -> dict[str, Any]:
        return {"name": name, "package": pkg, "executable": exe, "parameters": params}

    rt = "rock_tracking"
    graph = {
        "graph": "kill_test",
        "ros_domain_id": domain,
        "restart": {"policy": "always", "backoff_s": 0.2, "max_restarts": 3, "window_s": 120},
        "stop_timeout_s": 10,
        "nodes": [
            node(
                "camera_imu_ingest",
                rt,
                "camera_imu_ingest",
                **{
                    "camera.source": "folder",
                    "camera.path": str(folder),
                    "camera.loop": True,
                    "camera.fps": 10.0,
                    "camera.calibration_yaml": str(calib),
                    "imu.source": "iio",
                    "imu.iio_root": str(tmp / "iio"),
                    "imu.rate_hz": 100.0,
                },
            ),
            node("edge_tracker", rt, "edge_tracker", template_path=str(tpl), debug_image=False),
            node("vio_fallback", rt, "vio_fallback"),
            node("overlay_renderer", rt, "overlay_renderer", publish_compressed=False),
            node(
                "susceptibility_map_server",
                "rock_susceptibility",
                "susceptibility_map_server",
                directory=str(prepared),
                layers=["planar"],
            ),
            node(
                "bag_recorder",
                rt,
                "bag_recorder",
                chunk_interval_s=0.3,
                topics=["camera/image_raw", "rock/edge/status", "rock/map/planar"],
            ),
            node("topic_monitor", rt, "topic_monitor", topics=["camera/image_raw"]),
            node("bag_player", rt, "bag_player", bag=str(_replay_bag(tmp / "replay_bag")), loop=True),
        ],
    }
    graph["nodes"] = [n for n in graph["nodes"] if n["name"] not in exclude]
    for n in graph["nodes"]:
        n["parameters"].update((params or {}).get(n["name"], {}))
    path = tmp / "graph.yaml"
    path.write_text(yaml.safe_dump(graph))
    return path


# --- the launcher --------------------------------------------------------------------------------
class LaunchRun:
    """``rockar launch GRAPH`` as a subprocess with its output collected line by line."""

    def __init__(self, graph: Path, env: dict[str, str], cwd: Path | None = None) -> None:
        self.proc = subprocess.Popen(
            [*ROCKAR, "launch", str(graph)],
            env=env,
            cwd=cwd,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.lines: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line)

    def pids(self, name: str) -> list[int]:
        """Every PID the launcher reported for node ``name``, in start order."""
        pat = re.compile(rf"\[launch\] started {re.escape(name)} \(pid (\d+)\)")
        return [int(m.group(1)) for ln in list(self.lines) if (m := pat.search(ln))]

    def text(self) -> str:
        return "".join(self.lines)
