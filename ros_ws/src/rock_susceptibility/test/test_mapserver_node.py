"""susceptibility_map_server: latched layers reach a late subscriber in another process; start-up errors.

The node runs as its own process (``python -m rock_susceptibility.nodes.map_server``) on a unique
ROS_DOMAIN_ID with localhost discovery; the test process subscribes after the node has published
and waits for the messages (no fixed sleeps), then stops the node with SIGINT (SIGKILL only if it
hangs) and checks that no Fast DDS shared-memory file it created is left in /dev/shm.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from rock_msgs_py import rosenv
from rock_susceptibility.kin_outputs import load_layers
from rock_susceptibility.kinematics import JointSet
from rockar_tools.cli_susceptibility import DEFAULTS, prepare_susceptibility

pytestmark = pytest.mark.graph

SETS = [JointSet("J1", 40, 90, 0.5, 5.0), JointSet("J2", 60, 270), JointSet("J3", 50, 150, 1.0, 2.0)]


def make_cliff(seed: int = 0):
    """Two 6 m × 6 m patches facing east: a 70° slope and a 110° overhang, with exact outward normals."""
    rng = np.random.default_rng(seed)
    pts, nrm = [], []
    for cy, slope in ((0.0, 70.0), (10.0, 110.0)):
        s = np.radians(slope)
        n = np.array([np.sin(s), 0.0, np.cos(s)])
        a = np.array([0.0, 1.0, 0.0])
        b = np.cross(n, a)
        uv = rng.uniform(-3, 3, (1500, 2))
        pts.append(np.array([0.0, cy, 0.0]) + uv[:, :1] * a + uv[:, 1:] * b)
        nrm.append(np.tile(n, (1500, 1)))
    return np.vstack(pts), np.vstack(nrm)


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    d = tmp_path_factory.mktemp("prepared") / "susceptibility"
    xyz, n = make_cliff()
    cfg = json.loads(json.dumps(DEFAULTS))
    cfg["figures"] = False
    prepare_susceptibility(xyz, SETS, d, cfg, normals=n, origin=np.array([1000.0, 2000.0, 50.0]), progress=False)
    return d


def shm_in_use() -> set[str]:
    """Names of /dev/shm files some live process has open or mapped."""
    used: set[str] = set()
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open(f"/proc/{pid}/maps") as f:
                for line in f:
                    if "/dev/shm/" in line:
                        used.add(line.rsplit("/dev/shm/", 1)[1].split()[0])
            for fd in os.listdir(f"/proc/{pid}/fd"):
                target = os.readlink(f"/proc/{pid}/fd/{fd}")
                if target.startswith("/dev/shm/"):
                    used.add(target[len("/dev/shm/") :])
        except OSError:
            continue
    return used


@pytest.fixture
def ros_domain(monkeypatch):
    """Unique ROS_DOMAIN_ID in 100–230, localhost discovery, the RockAR ROS environment; /dev/shm check."""
    rosenv.apply()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(100 + (os.getpid() * 7 + int(time.time())) % 131))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    before = set(os.listdir("/dev/shm"))
    yield dict(os.environ)
    leftovers = set()
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        new = {f for f in set(os.listdir("/dev/shm")) - before if "fastrtps" in f or "fastdds" in f}
        # the mutex a participant of ours opens on another graph's port segment (one that existed before) is
        # that graph's, not a leftover of this test
        new = {f for f in new if not (f.startswith("sem.") and f[4:].removesuffix("_mutex") in before)}
        leftovers = new - shm_in_use()
        if not leftovers:
            break
        time.sleep(0.1)
    assert not leftovers, f"Fast DDS shared-memory files left behind: {sorted(leftovers)}"


def start_node(env: dict, *params: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "rock_susceptibility.nodes.map_server", "--ros-args"]
    for p in params:
        cmd += ["-p", p]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def stop(proc: subprocess.Popen) -> tuple[str, str]:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            return proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
    return proc.communicate()


def test_layers_reach_a_late_subscriber_in_another_process(prepared, ros_domain, tmp_path):
    from rock_geometry.template import from_segments, save_template

    segs = np.array([[[0, 0, 0], [1, 0, 0]], [[0, 1, 2], [0, 1, 3]]], dtype=float)
    save_template(from_segments(segs, kind="ALL"), prepared / "template.json")
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import PointCloud2
    from visualization_msgs.msg import Marker

    from rock_msgs_py import contract
    from rock_msgs_py.pointcloud import msg_to_map_cloud

    voxel = 0.5
    expected, _ = load_layers(prepared, voxel_m=voxel)
    proc = start_node(ros_domain, f"directory:={prepared}", f"voxel_size_m:={voxel}")
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("mapserver_test_probe", context=ctx)
    executor = rclpy.executors.SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    got: dict[str, object] = {}
    try:
        topics = dict(contract.MAP_LAYERS)
        # late subscriber: wait until the node's publishers are discovered (they have published by then)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not all(node.count_publishers(t) for t in topics.values()):
            assert proc.poll() is None, stop(proc)
            executor.spin_once(timeout_sec=0.1)
        assert all(node.count_publishers(t) for t in topics.values()), "map server publishers never appeared"
        qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        subs = [
            node.create_subscription(PointCloud2, t, lambda m, k=k: got.__setitem__(k, m), qos)
            for k, t in topics.items()
        ]
        subs.append(
            node.create_subscription(Marker, contract.TOPIC_TEMPLATE_EDGES, lambda m: got.__setitem__("edges", m), qos)
        )
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(got) < len(topics) + 1:
            executor.spin_once(timeout_sec=0.1)
        assert set(got) == set(topics) | {"edges"}, f"received only {sorted(got)}"
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        _out, err = stop(proc)
    assert proc.returncode == 0, err
    for layer, arrays in expected.items():
        msg = got[layer]
        assert msg.header.frame_id == "slope"
        dec = msg_to_map_cloud(msg)
        field = "set_id" if layer == "joint_sets" else "susceptibility"
        assert len(arrays["xyz"]) > 10, layer
        np.testing.assert_array_equal(dec["xyz"], arrays["xyz"])
        np.testing.assert_array_equal(dec["rgb"], arrays["rgb"])
        np.testing.assert_array_equal(dec[field], arrays[field])
    full, _ = load_layers(prepared)
    assert len(expected["planar"]["xyz"]) < len(full["planar"]["xyz"])  # the voxel grid thinned the layer
    # the node left its layers in the cache (DIR/.cache): the next start reads them from there, the same arrays
    from rock_susceptibility.kin_outputs import LAYER_FIELD
    from rock_susceptibility.layer_cache import load_layers_cached

    cached, how = load_layers_cached(prepared, list(LAYER_FIELD), voxel)
    assert how == "cache" and list((prepared / ".cache").glob("layers_*.npz"))
    np.testing.assert_array_equal(cached["planar"]["xyz"], expected["planar"]["xyz"])
    edges = got["edges"]
    assert edges.type == Marker.LINE_LIST and len(edges.points) == 4
    assert [edges.points[3].x, edges.points[3].y, edges.points[3].z] == [0.0, 1.0, 3.0]


def test_missing_or_wrong_version_directory_fails_at_start_up(prepared, ros_domain, tmp_path):
    proc = start_node(ros_domain, f"directory:={tmp_path / 'nothing'}")
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2
    assert "nothing" in err and "rockar prepare susceptibility" in err
    bad = tmp_path / "old"
    bad.mkdir()
    doc = json.loads((prepared / "susceptibility.json").read_text())
    doc["format_version"] = 99
    (bad / "susceptibility.json").write_text(json.dumps(doc))
    proc = start_node(ros_domain, f"directory:={bad}")
    _out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2 and "format_version" in err and str(bad) in err


def test_load_layers_keeps_the_prepared_arrays(prepared):
    from rock_susceptibility.cloud_io import read_cloud

    layers, summary = load_layers(prepared)
    assert summary["origin"] == [1000.0, 2000.0, 50.0]
    c = read_cloud(prepared / "planar.ply")
    np.testing.assert_allclose(layers["planar"]["xyz"], c.xyz, atol=1e-6)
    np.testing.assert_array_equal(layers["planar"]["susceptibility"], c.fields["susceptibility"])
    np.testing.assert_allclose(c.origin, [1000.0, 2000.0, 50.0])
    assert set(np.unique(layers["joint_sets"]["set_id"])) <= {0.0, 1.0, 2.0}
