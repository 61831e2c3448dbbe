"""Issue 10 §4: bad configuration and files are refused before the graph starts.

Every node process given a broken start-up input (missing / wrong-version template, a calibration
for another resolution, a corrupt or truncated bag, a missing prepared directory, an out-of-range
parameter) must exit non-zero quickly — no hang — with a message that names the file (or the
parameter) and says how to fix it.  All cases start concurrently (one process each) and are then
checked one by one.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from rock_msgs_py import rosenv
from tests.support.domains import domain_id_for
from tests.support.fault_kit import node_cmd, small_camera, write_block_template

EXIT_TIMEOUT_S = 60.0  # generous for a loaded 2-core machine; a hang fails here


def _write_bag(directory: Path) -> Path:
    from sensor_msgs.msg import Image

    from rock_msgs_py.contract import QOS_SENSOR
    from rock_tracking.bag import BagWriter
    from tests.support.fault_kit import raw_cdr

    with BagWriter(directory) as w:
        w.add_topic("/camera/image_raw", "sensor_msgs/msg/Image", QOS_SENSOR)
        for i in range(20):
            msg = Image(height=4, width=4, encoding="mono8", step=4, data=bytes(16))
            w.write("/camera/image_raw", raw_cdr(msg), 1_000_000_000 + i * 10_000_000)
    return directory


def _cases(tmp: Path) -> dict[str, tuple[list[str], list[str]]]:
    """name -> (command, strings that must appear in the output: the file and the fix)."""
    from rock_geometry.camera import PinholeCamera

    cam = small_camera()
    tracker = "rock_tracking.nodes.edge_tracker"
    ingest = "rock_tracking.nodes.ingest"
    player = "rock_tracking.nodes.player"
    cases: dict[str, tuple[list[str], list[str]]] = {}

    missing_tpl = tmp / "no_such_dir" / "template.json"
    cases["tracker_missing_template"] = (
        node_cmd(tracker, {"template_path": str(missing_tpl)}),
        [str(missing_tpl), "rockar prepare template"],
    )
    _, tpl = write_block_template(tmp / "v99" / "template.json", cam)
    doc = json.loads(tpl.read_text())
    doc["format_version"] = 99
    tpl.write_text(json.dumps(doc))
    cases["tracker_template_wrong_version"] = (
        node_cmd(tracker, {"template_path": str(tpl)}),
        [str(tpl), "format_version", "rockar prepare template"],
    )
    junk_tpl = tmp / "junk" / "template.json"
    junk_tpl.parent.mkdir()
    junk_tpl.write_text("{not json")
    cases["tracker_template_not_json"] = (node_cmd(tracker, {"template_path": str(junk_tpl)}), [str(junk_tpl)])

    # a folder of 160x120 images with a calibration for 320x240
    folder = tmp / "frames"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"{i:03d}.png"), np.full((cam.height, cam.width, 3), 40 * i, np.uint8))
    calib = tmp / "calib_320x240.yaml"
    PinholeCamera(320, 240, cam.K * np.array([[2.0], [2.0], [1.0]])).to_yaml(calib)
    cases["ingest_calibration_other_resolution"] = (
        node_cmd(
            ingest,
            {
                "camera.source": "folder",
                "camera.path": str(folder),
                "camera.calibration_yaml": str(calib),
                "imu.source": "none",
            },
        ),
        [str(calib), "320x240", "160x120", "camera.calibration_yaml"],
    )
    missing_calib = tmp / "missing_calib.yaml"
    cases["ingest_calibration_missing"] = (
        node_cmd(
            ingest,
            {
                "camera.source": "folder",
                "camera.path": str(folder),
                "camera.calibration_yaml": str(missing_calib),
                "imu.source": "none",
            },
        ),
        [str(missing_calib)],
    )
    cases["ingest_iio_root_missing"] = (
        node_cmd(ingest, {"camera.source": "none", "imu.source": "iio", "imu.iio_root": str(tmp / "no_iio")}),
        [str(tmp / "no_iio"), "imu.iio_root"],
    )

    # bags: truncated (recording cut short), garbage inside, not a bag at all, missing
    truncated = _write_bag(tmp / "bag_truncated")
    (mcap,) = truncated.glob("*.mcap")
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) * 2 // 3])
    cases["player_truncated_bag"] = (node_cmd(player, {"bag": str(truncated)}), [str(mcap), "rockar bag repair"])
    garbage = _write_bag(tmp / "bag_garbage")
    (gmcap,) = garbage.glob("*.mcap")
    g = bytearray(gmcap.read_bytes())
    rng = np.random.default_rng(0)
    g[8:-8] = rng.integers(0, 256, len(g) - 16, dtype=np.uint8).tobytes()
    gmcap.write_bytes(bytes(g))
    cases["player_garbage_bag"] = (node_cmd(player, {"bag": str(garbage)}), [str(gmcap)])
    notbag = tmp / "notbag.mcap"
    notbag.write_bytes(b"hello, this is not an MCAP file at all")
    cases["player_not_a_bag"] = (node_cmd(player, {"bag": str(notbag)}), [str(notbag), "MCAP"])
    cases["player_missing_bag"] = (node_cmd(player, {"bag": str(tmp / "nobag")}), [str(tmp / "nobag")])

    missing_dir = tmp / "no_prepared"
    cases["map_server_missing_directory"] = (
        node_cmd("rock_susceptibility.nodes.map_server", {"directory": str(missing_dir)}),
        [str(missing_dir), "rockar prepare susceptibility"],
    )
    cases["overlay_alpha_out_of_range"] = (
        node_cmd("rock_tracking.nodes.overlay_renderer", {"alpha": 5.0}),
        ["alpha", "5.0"],
    )
    cases["recorder_no_topics"] = (node_cmd("rock_tracking.nodes.recorder", {"output": str(tmp / "rec")}), ["topics"])
    return cases


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[int | None, str, list[str]]]:
    tmp = tmp_path_factory.mktemp("badcfg")
    env = rosenv.ros_environment()
    env["ROS_DOMAIN_ID"] = str(domain_id_for(str(tmp)))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    cases = _cases(tmp)
    assert sorted(cases) == sorted(CASE_NAMES)  # every case built is checked below
    procs: dict[str, Any] = {
        name: subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        for name, (cmd, _) in cases.items()
    }
    out: dict[str, tuple[int | None, str, list[str]]] = {}
    for name, proc in procs.items():
        try:
            text, _ = proc.communicate(timeout=EXIT_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            text, _ = proc.communicate()
            out[name] = (None, text, cases[name][1])  # None = it hung
            continue
        out[name] = (proc.returncode, text, cases[name][1])
    return out


CASE_NAMES = [
    "tracker_missing_template",
    "tracker_template_wrong_version",
    "tracker_template_not_json",
    "ingest_calibration_other_resolution",
    "ingest_calibration_missing",
    "ingest_iio_root_missing",
    "player_truncated_bag",
    "player_garbage_bag",
    "player_not_a_bag",
    "player_missing_bag",
    "map_server_missing_directory",
    "overlay_alpha_out_of_range",
    "recorder_no_topics",
]
XFAIL: dict[str, str] = {}


@pytest.mark.parametrize(
    "case",
    [pytest.param(c, marks=pytest.mark.xfail(strict=True, reason=XFAIL[c])) if c in XFAIL else c for c in CASE_NAMES],
)
def test_bad_start_up_input_exits_nonzero_naming_file_and_fix(results: dict, case: str) -> None:
    code, text, needles = results[case]
    assert code is not None, f"{case}: the node hung instead of exiting; output:\n{text}"
    assert code != 0, f"{case}: exited 0 despite the bad input; output:\n{text}"
    assert "Traceback" not in text, f"{case}: a traceback instead of a clear message:\n{text}"
    missing = [s for s in needles if s not in text]
    assert not missing, f"{case}: the message lacks {missing}:\n{text}"
