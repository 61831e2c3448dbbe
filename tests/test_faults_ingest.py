"""Issue 10 §4: camera unplug / replug and IMU dropout at the ``camera_imu_ingest`` node level.

The node runs as its own process with a fake V4L2 camera (``tests.support.fake_camera_ingest``:
the camera is plugged while a file exists) and a fake IIO sysfs tree in a temporary directory
(``imu.iio_root``).  Unplugging the camera must not stop the IMU stream (and vice versa), the node
must report each dropout in ``diagnostics`` and resume by itself, with strictly increasing stamps.
"""

from __future__ import annotations

import itertools
import sys
from pathlib import Path

import pytest

from conftest import wait_until
from tests.support.fault_kit import diag_count, diag_values, fake_iio_tree, small_camera

pytestmark = pytest.mark.graph

NODE = "camera_imu_ingest"


def test_camera_unplug_replug_and_imu_dropout(tmp_path: Path, ros_env: dict, ros_probe, spawn) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import Image, Imu

    from rock_msgs_py import contract as C
    from rock_msgs_py.pose_msgs import stamp_to_ns

    cam = small_camera()
    calib = tmp_path / "calib.yaml"
    cam.to_yaml(calib)
    plug = tmp_path / "camera_plugged"
    plug.touch()
    iio_root = tmp_path / "iio"
    dev = fake_iio_tree(iio_root)
    env = {**ros_env, "ROCKAR_FAKE_CAMERA_PLUG": str(plug)}
    params = {
        "camera.source": "v4l2",
        "camera.device": "/dev/video42",
        "camera.width": cam.width,
        "camera.height": cam.height,
        "camera.fps": 20.0,
        "camera.reconnect_interval_s": 0.1,
        "camera.calibration_yaml": str(calib),
        "imu.source": "iio",
        "imu.iio_root": str(iio_root),
        "imu.rate_hz": 50.0,
    }
    cmd = [sys.executable, "-m", "tests.support.fake_camera_ingest", "--ros-args"]
    for k, v in params.items():
        cmd += ["-p", f"{k}:={v}"]
    proc = spawn(cmd, env=env)
    images = ros_probe.subscribe(C.TOPIC_IMAGE, Image)
    imus = ros_probe.subscribe(C.TOPIC_IMU, Imu)
    diags = ros_probe.subscribe("/diagnostics", DiagnosticArray, qos=50)

    def alive() -> None:
        assert proc.poll() is None, f"ingest died (exit {proc.returncode}):\n{proc.stdout.read()}"

    def grows(box: list, by: int, timeout: float = 20.0) -> None:
        n0 = len(box)

        def more() -> bool:
            alive()
            return len(box) >= n0 + by

        wait_until(more, timeout=timeout)

    grows(images, 5, timeout=40)
    grows(imus, 10)
    assert (images[-1].width, images[-1].height, images[-1].encoding) == (cam.width, cam.height, "rgb8")

    # --- camera unplugged: reported, IMU unaffected
    plug.unlink()
    wait_until(lambda: alive() or diag_count(diags, NODE, "camera_disconnected") >= 1, timeout=15)
    wait_until(lambda: diag_values(diags, NODE).get("camera.state") == "disconnected", timeout=10)
    n_img = len(images)
    grows(imus, 20)
    assert len(images) <= n_img + 1  # at most a frame in flight
    # --- replugged: frames again, a second connect counted
    plug.touch()
    grows(images, 5)
    wait_until(lambda: int(diag_values(diags, NODE).get("camera.connects", "0")) >= 2, timeout=10)
    wait_until(lambda: diag_values(diags, NODE).get("camera.state") == "streaming", timeout=10)

    # --- IMU dropout: the driver goes away (reads fail, the device disappears); camera unaffected
    raws = {p: p.read_text() for p in dev.glob("in_*_raw")}
    for p in raws:
        p.write_text("")  # open descriptors now read nothing
    gone = iio_root / "gone"
    dev.rename(gone)
    wait_until(lambda: alive() or diag_count(diags, NODE, "imu_unavailable") >= 1, timeout=15)
    n_imu = len(imus)
    grows(images, 5)
    assert len(imus) <= n_imu + 2
    # --- the IMU comes back
    gone.rename(dev)
    for p, text in raws.items():
        p.write_text(text)
    grows(imus, 10)
    alive()

    for box in (images, imus):
        stamps = [stamp_to_ns(m.header.stamp) for m in list(box)]
        assert all(b > a for a, b in itertools.pairwise(stamps)), "stamps must stay strictly increasing"
    assert abs(imus[-1].linear_acceleration.z - 9.81) < 1e-6


def test_clock_jump_backwards_keeps_stamps_increasing(tmp_path: Path, ros_env: dict, ros_probe, spawn) -> None:
    """The node clock (``use_sim_time``, driven by ``/clock`` from the test) steps back 100 s mid-stream:
    image and IMU stamps stay strictly increasing (corrected by 1 ns steps), nothing stops."""
    import threading
    import time

    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Image, Imu

    from rock_msgs_py import contract as C
    from rock_msgs_py.pose_msgs import ns_to_stamp, stamp_to_ns

    cam = small_camera()
    calib = tmp_path / "calib.yaml"
    cam.to_yaml(calib)
    plug = tmp_path / "camera_plugged"
    plug.touch()
    fake_iio_tree(tmp_path / "iio")
    params = {
        "use_sim_time": "true",
        "camera.source": "v4l2",
        "camera.device": "/dev/video42",
        "camera.width": cam.width,
        "camera.height": cam.height,
        "camera.fps": 20.0,
        "camera.calibration_yaml": str(calib),
        "imu.source": "iio",
        "imu.iio_root": str(tmp_path / "iio"),
        "imu.rate_hz": 50.0,
    }
    cmd = [sys.executable, "-m", "tests.support.fake_camera_ingest", "--ros-args"]
    for k, v in params.items():
        cmd += ["-p", f"{k}:={v}"]
    clock_pub = ros_probe.node.create_publisher(Clock, "/clock", 10)
    offset = {"ns": 1_000_000 * 10**9 - time.monotonic_ns()}  # sim time = 1e6 s + wall time elapsed
    stop = threading.Event()

    def tick() -> None:
        while not stop.wait(0.005):
            clock_pub.publish(Clock(clock=ns_to_stamp(time.monotonic_ns() + offset["ns"])))

    ticker = threading.Thread(target=tick, daemon=True)
    ticker.start()
    try:
        proc = spawn(cmd, env={**ros_env, "ROCKAR_FAKE_CAMERA_PLUG": str(plug)})
        images = ros_probe.subscribe(C.TOPIC_IMAGE, Image)
        imus = ros_probe.subscribe(C.TOPIC_IMU, Imu)

        def more(box: list, n: int) -> bool:
            assert proc.poll() is None, proc.stdout.read()
            return len(box) >= n

        wait_until(lambda: more(images, 5) and more(imus, 10), timeout=40)
        n_img, n_imu = len(images), len(imus)
        offset["ns"] -= 100 * 10**9  # the clock steps back 100 s
        wait_until(lambda: more(images, n_img + 10) and more(imus, n_imu + 20), timeout=20)
    finally:
        stop.set()
        ticker.join(timeout=2)
    for box in (images, imus):
        stamps = [stamp_to_ns(m.header.stamp) for m in list(box)]
        steps = [b - a for a, b in itertools.pairwise(stamps)]
        assert min(steps) > 0, "stamps must stay strictly increasing across the clock jump"
        assert 1 in steps, "after the jump the stamper should have corrected stamps (+1 ns)"
        assert stamps[0] > 1_000_000 * 10**9, "nothing stamped before /clock arrived (ROS time 0)"
        assert stamps[-1] > 1_000_000 * 10**9  # sim time, not wall time
