"""Each node process imports only the heavy libraries it uses (issue 28 §2: the weight of the graph).

numba (+ llvmlite, ~125 MB of RSS), Open3D (~230 MB), OpenCV (~35 MB) and scipy.spatial (~40 MB) are loaded
once per process that imports them; the nodes below never call them, so importing their module, and for
the map server reading its layers, must not load them (docs/PERFORMANCE.md, "Weight of the graph"). No node
loads Open3D: the graph ray casts with rock_geometry.raycast (Embree through embreex, ~9 MB).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

HEAVY = (
    "numba",
    "llvmlite",
    "open3d",
    "cv2",
    "scipy",
    "matplotlib",
    "trimesh",
    "PIL",
    "embreex",
    "plotly",
    "dash",
    "tqdm",
)

#: node module -> the heavy libraries it may import (it uses them)
NODES = {
    "rock_tracking.nodes.topic_monitor": (),
    "rock_tracking.nodes.tf_publisher": (),
    "rock_tracking.nodes.player": (),
    "rock_tracking.nodes.recorder": (),
    "rock_susceptibility.nodes.map_server": (),
    "rock_tracking.nodes.overlay_renderer": ("cv2",),  # no numba: its kernels are C (issue 28 §2)
    # the two ray casters: Embree (rock_geometry.raycast), never Open3D
    "rock_tracking.nodes.edge_tracker": ("cv2", "embreex"),  # no numba: its kernels are C (issue 28 §2)
    "rock_tracking.nodes.vio_fallback": ("cv2", "embreex"),  # no numba: its kernels are numpy (issue 28 §2)
    # the field view: aiohttp, numpy and rclpy; its tap query's site load and ray casts add Embree only
    "rock_tracking.nodes.field_view": (),
}


def _loaded(code: str) -> list[str]:
    """The HEAVY top-level packages loaded after running ``code`` in a fresh interpreter."""
    probe = f"{code}\nimport json, sys\nprint(json.dumps(sorted({{m.split('.')[0] for m in sys.modules}})))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, check=True)
    return [m for m in json.loads(out.stdout.strip().splitlines()[-1]) if m in HEAVY]


@pytest.mark.parametrize("module", sorted(NODES))
def test_node_module_imports_only_what_it_uses(module: str) -> None:
    extra = set(_loaded(f"import {module}")) - set(NODES[module])
    assert not extra, f"importing {module} loads {sorted(extra)}: import them lazily where they are used"


def test_the_vio_core_runs_without_numba() -> None:
    """The VIO's frames (KLT, landmarks, PnP, the filter's propagation and updates, the camera maths of its
    tracks) run on numpy and OpenCV: numba and LLVM (~150 MB of RSS in that process) are never loaded."""
    code = (
        "import cv2, numpy as np\n"
        "from rock_geometry.camera import PinholeCamera\n"
        "from rock_tracking.vio import EdgeObservation, VioConfig, VioFallback\n"
        "K = np.array([[130.0, 0.0, 79.5], [0.0, 130.0, 59.5], [0.0, 0.0, 1.0]])\n"
        "cam = PinholeCamera(160, 120, K, np.array([-0.05, 0.01, 0.0, 0.0, 0.0]))\n"
        "core = VioFallback(cam, VioConfig(), None)\n"
        "rng = np.random.default_rng(0)\n"
        "tex = cv2.GaussianBlur((rng.random((120, 200)) * 255).astype(np.uint8), (5, 5), 1.5)\n"
        "for k in range(8):\n"
        "    stamp = 1_000_000_000 + k * 33_333_333\n"
        "    for j in range(6, 0, -1):\n"
        "        core.add_imu(stamp - j * 5_000_000, np.array([0.0, 0.01, 0.0]), np.array([0.0, 0.0, 9.81]))\n"
        "    edge = EdgeObservation('TRACKING', np.eye(4), np.eye(6) * 1e-6) if k < 4 else EdgeObservation('LOST')\n"
        "    out = core.process(np.ascontiguousarray(tex[:, k : k + 160]), stamp, edge)\n"
        "assert out is not None\n"
    )
    loaded = _loaded(code)
    assert "cv2" in loaded
    assert not {"numba", "llvmlite", "scipy"} & set(loaded), loaded


def test_the_edge_tracker_core_runs_without_numba(tmp_path: Path) -> None:
    """The edge tracker's frames (site sampling with the occlusion cache, the moving-edge search, the robust fit,
    acquisition and tracking) run on its C kernels (rock_tracking/tracker/_kernels.c), numpy and OpenCV: numba,
    LLVM and scipy (numba's LAPACK) are never loaded.  The frames are rendered here (the renderer loads numba)."""
    import numpy as np

    from rock_geometry.camera import PinholeCamera
    from rock_sim.tracker_scene import BlockRenderer, block_scene

    cam = PinholeCamera(320, 240, np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]]), [-0.1, 0.02, 0, 0, 0])
    sc = block_scene(0)
    rng = np.random.default_rng(0)
    render = BlockRenderer(sc)
    frames = np.stack([np.atleast_3d(render.render(cam, sc.T_slope_camera_init, rng=rng))[:, :, 0] for _ in range(6)])
    np.save(tmp_path / "frames.npy", frames)
    code = (
        "import numpy as np\n"
        "from rock_geometry.camera import PinholeCamera\n"
        "from rock_sim.tracker_scene import block_scene, edge_contrast\n"
        "from rock_tracking.tracker import EdgeTracker\n"
        "K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])\n"
        "cam = PinholeCamera(320, 240, K, [-0.1, 0.02, 0, 0, 0])\n"
        "sc = block_scene(0)\n"
        "trk = EdgeTracker(sc.template(cam, kind='PRO_SP', edges=edge_contrast(sc) >= 15.0), cam)\n"
        f"frames = np.load({str(tmp_path / 'frames.npy')!r})\n"
        "states = [trk.process(f, i * 33_333_333).state.name for i, f in enumerate(frames)]\n"
        "assert states[-1] == 'TRACKING', states\n"
    )
    loaded = _loaded(code)
    assert "cv2" in loaded
    assert not {"numba", "llvmlite", "scipy"} & set(loaded), loaded


def test_the_vio_node_greys_colour_frames_as_the_tracker_does() -> None:
    """The VIO node converts 8-bit colour frames itself (so its core never imports the tracker package for
    it): the same grey as the tracker's to_gray, mono8 and other frames passed on as they are."""
    import numpy as np

    from rock_tracking.nodes.vio_fallback import grey_for_core
    from rock_tracking.tracker.tracker import to_gray

    rng = np.random.default_rng(0)
    for shape in ((48, 64, 3), (48, 64, 4)):
        img = rng.integers(0, 256, shape, dtype=np.uint8)
        np.testing.assert_array_equal(grey_for_core(img), to_gray(img))
        np.testing.assert_array_equal(grey_for_core(img[:, :, 2::-1]), to_gray(img[:, :, 2::-1]))  # bgr8 flipped
    mono = rng.integers(0, 256, (48, 64), dtype=np.uint8)
    assert grey_for_core(mono) is mono
    wide = rng.integers(0, 2**16, (48, 64, 3), dtype=np.uint16)
    assert grey_for_core(wide) is wide  # rgb16: the core's own conversion


def test_the_renderer_core_runs_without_numba() -> None:
    """The overlay's frames (culling, splatting with an occluder, the blends at full and half detail, the probe
    points of the splat reuse, template edges, a camera with distortion) run on the C kernels of
    rock_tracking/overlay/_splat.c: numba, LLVM and scipy (which numba loaded) are never imported."""
    code = (
        "import numpy as np\n"
        "from rock_geometry.camera import PinholeCamera\n"
        "from rock_tracking.overlay import OverlayConfig, OverlayRenderer, PoseStatus\n"
        "K = np.array([[300.0, 0.0, 159.5], [0.0, 300.0, 119.5], [0.0, 0.0, 1.0]])\n"
        "cam = PinholeCamera(320, 240, K, np.array([-0.1, 0.02, 0.001, -0.001, 0.0]))\n"
        "r = OverlayRenderer(cam, OverlayConfig(layers=['planar', 'joint_sets', 'template_edges']))\n"
        "rng = np.random.default_rng(0)\n"
        "for name in ('planar', 'joint_sets'):\n"
        "    xyz = rng.uniform([-3.0, -3.0, 5.0], [3.0, 3.0, 5.5], (40000, 3))\n"
        "    r.set_layer(name, xyz, values=rng.integers(0, 3, 40000) if name == 'joint_sets' else rng.random(40000))\n"
        "r.set_layer('template_edges', rng.uniform([-3.0, -3.0, 5.0], [3.0, 3.0, 5.5], (3000, 2, 3)))\n"
        "image = np.zeros((240, 320, 3), np.uint8)\n"
        "for k in range(3):\n"
        "    T = np.eye(4)\n"
        "    T[0, 3] = 0.05 * k\n"
        "    out = r.render(image, T, PoseStatus(source='EDGE'))\n"
        "    assert r.info.drawn and min(r.info.pixels_drawn.values()) > 0 and r.info.edges_drawn > 0, r.info\n"
        "r.set_detail(0.5)\n"
        "out = r.render(image, np.eye(4), PoseStatus(source='EDGE'))\n"
        "assert r.info.raster_px == (160, 120) and min(r.info.pixels_drawn.values()) > 0, r.info\n"
        "r.set_detail(0.7)\n"
        "out = r.render(image, np.eye(4), PoseStatus(source='EDGE'))\n"
        "assert min(r.info.pixels_drawn.values()) > 0, r.info\n"
    )
    loaded = _loaded(code)
    assert "cv2" in loaded
    assert not {"numba", "llvmlite", "scipy"} & set(loaded), loaded


def test_map_server_reads_its_layers_without_numba(tmp_path: Path) -> None:
    """The map server's layer reading (PLY through trimesh) loads no numba: only subsampling needs it."""
    code = (
        "import numpy as np\n"
        "from rock_susceptibility.cloud_io import read_cloud, write_ply\n"
        f"p = {str(tmp_path / 'c.ply')!r}\n"
        "write_ply(p, np.random.default_rng(0).random((50, 3)))\n"
        "assert len(read_cloud(p).xyz) == 50"
    )
    assert "numba" not in _loaded(code)


def test_small_nodes_ask_for_a_small_shared_memory_segment() -> None:
    """Nodes that publish only small messages run with a copy of the field profile with a 1 MiB segment (Fast
    DDS keeps the whole segment resident), which still counts as RockAR's own profile (field confinement)."""
    from rock_msgs_py import rosenv
    from rock_msgs_py.node_base import SMALL_SHM_SEGMENT_BYTES
    from rock_tracking.nodes.tf_publisher import TfPublisher
    from rock_tracking.nodes.topic_monitor import TopicMonitor

    assert TopicMonitor.SHM_SEGMENT_BYTES == TfPublisher.SHM_SEGMENT_BYTES == SMALL_SHM_SEGMENT_BYTES
    path = rosenv.profile_with_segment(SMALL_SHM_SEGMENT_BYTES)
    text = path.read_text()
    assert f"<segment_size>{SMALL_SHM_SEGMENT_BYTES}</segment_size>" in text
    assert (
        text.replace(str(SMALL_SHM_SEGMENT_BYTES), str(rosenv.SHIPPED_SEGMENT_BYTES)) == rosenv.PROFILE_FILE.read_text()
    )
    assert rosenv.profile_with_segment(rosenv.SHIPPED_SEGMENT_BYTES) == rosenv.PROFILE_FILE
    mode = rosenv.network_mode({rosenv.PROFILE: str(path)})
    assert not mode.remote and not mode.own_profile
    env = rosenv.ros_environment({rosenv.PROFILE: str(path)})
    assert env[rosenv.PROFILE] == str(rosenv.PROFILE_FILE) and env[rosenv.RANGE] == "SYSTEM_DEFAULT"
    with pytest.raises(ValueError, match="at least"):
        rosenv.profile_with_segment(1000)


def test_the_field_view_s_largest_message_fits_its_small_segment() -> None:
    """The field view runs with a 4 MiB segment: its largest message, the latched notes array at the notes
    file's limit (MAX_NOTES notes of MAX_TEXT characters), stays well inside it."""
    from rclpy.serialization import serialize_message

    from rock_msgs_py.node_base import MEDIUM_SHM_SEGMENT_BYTES
    from rock_msgs_py.view_msgs import notes_to_marker_array
    from rock_tracking.nodes.field_view import FieldViewNode
    from rock_tracking.view.notes import MAX_NOTES, MAX_TEXT

    assert FieldViewNode.SHM_SEGMENT_BYTES == MEDIUM_SHM_SEGMENT_BYTES
    notes = [(f"N{i:04d}", (1000.0 + i, 2000.0, 300.0), "x" * MAX_TEXT) for i in range(MAX_NOTES)]
    size = len(serialize_message(notes_to_marker_array(notes, 0)))
    assert size < MEDIUM_SHM_SEGMENT_BYTES / 2, f"{size} bytes"


def test_a_node_process_gets_its_segment_and_a_remote_request_keeps_the_remote_profile() -> None:
    code = (
        "import os\nfrom rock_msgs_py import rosenv\n"
        "rosenv.apply(shm_segment_bytes=4 * 2**20)\nprint(os.environ[rosenv.PROFILE])"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("ROCKAR_REMOTE", "FASTRTPS_DEFAULT_PROFILES_FILE")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True, env=env)
    assert out.stdout.strip().endswith("fastdds_profile_shm4194304.xml")
    env["ROCKAR_REMOTE"] = "1"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True, env=env)
    assert out.stdout.strip().endswith("fastdds_profile_remote.xml")


def test_ray_casting_at_run_time_loads_neither_open3d_nor_trimesh(tmp_path: Path) -> None:
    """The VIO reads its site mesh (OBJ) and ray casts, the tracker builds its occlusion test and casts: Embree
    only. Open3D cost ~190 MB and ~0.4 s of CPU per process, trimesh (it loads scipy.spatial) ~60 MB and 0.5 s."""
    mesh = tmp_path / "site.obj"
    mesh.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 3/1\n")
    code = (
        "import numpy as np\n"
        "from rock_tracking.vio.geometry import SiteGeometry\n"
        "from rock_tracking.tracker.projection import OcclusionTester\n"
        f"g = SiteGeometry.from_file({str(mesh)!r}, None)\n"
        "t, _ = g.cast(np.array([0.2, 0.2, 1.0]), np.array([[0.0, 0.0, -1.0]]))\n"
        "assert abs(t[0] - 1.0) < 1e-6, t\n"
        "occ = OcclusionTester(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float), np.array([[0, 1, 2]]))\n"
        "assert occ.occluded(np.array([[0.2, 0.2, -1.0]]), np.array([0.2, 0.2, 1.0]))[0]\n"
    )
    loaded = _loaded(code)
    assert "embreex" in loaded
    assert not {"open3d", "trimesh", "plotly", "dash"} & set(loaded), loaded


def test_recorder_and_player_take_their_topics_without_the_message_modules() -> None:
    """Raw endpoints need only the C type support (rock_msgs_py.raw_types): making the recorder's and the
    player's endpoint types of the graph's topics imports no ``pkg.msg`` module, and the recorder's /tf
    fallback (geometry_msgs' classes, numpy's pose maths) is not imported where tf2_msgs is installed (rclpy and
    node_base bring rcl_interfaces, rosgraph_msgs and diagnostic_msgs)."""
    code = (
        "from rock_msgs_py import rosenv\nrosenv.apply()\n"
        "import rock_tracking.nodes.player, rock_tracking.nodes.recorder as r\n"
        "from rock_tracking.bag.reader import raw_endpoint_type\n"
        "for t in ['sensor_msgs/msg/CompressedImage', 'sensor_msgs/msg/CameraInfo', 'sensor_msgs/msg/Imu',\n"
        "          'geometry_msgs/msg/PoseWithCovarianceStamped', 'nav_msgs/msg/Odometry',\n"
        "          'diagnostic_msgs/msg/DiagnosticArray', 'visualization_msgs/msg/Marker']:\n"
        "    raw_endpoint_type(t)\n"
        "r.tf2_msgs_missing()\n"
        "import sys\n"
        "ok = ('diagnostic', 'rcl', 'rosgraph')\n"
        "bad = sorted(m for m in sys.modules if m.endswith('_msgs.msg') and not m.startswith(ok))\n"
        "assert not bad and 'numpy' not in sys.modules, (bad, 'numpy' in sys.modules)\n"
        "assert 'rock_tracking.nodes.tf_fallback' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
