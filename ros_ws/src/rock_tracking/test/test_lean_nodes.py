"""The lean graph (issue 28 §2): Fast DDS shared-memory segments per node (a participant's whole segment is
resident, and it carries only what that node *publishes*: readers take samples from the writer's segment, so
each node asks for what its largest messages need and no more), and what the player / recorder import."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from rock_msgs_py import rosenv
from rock_msgs_py.node_base import FRAME_SHM_SEGMENT_BYTES, SMALL_SHM_SEGMENT_BYTES
from rock_tracking.nodes.overlay_renderer import OverlayRendererNode
from rock_tracking.nodes.player import BagPlayer
from rock_tracking.nodes.recorder import BagRecorder

RGB8_1280X720 = 1280 * 720 * 3
MONO_JPEG_640X480 = 640 * 480 + 60_000  # a mono8 frame and its JPEG (the player's two camera messages)


def test_frame_publishers_get_a_frame_segment_and_the_recorder_a_small_one() -> None:
    assert BagPlayer.SHM_SEGMENT_BYTES == OverlayRendererNode.SHM_SEGMENT_BYTES == FRAME_SHM_SEGMENT_BYTES
    assert BagRecorder.SHM_SEGMENT_BYTES == SMALL_SHM_SEGMENT_BYTES  # diagnostics, /rosout, service replies
    # half the shipped profile's, and still ~6 of the largest frames or ~1 s of 640x480 camera at 30 Hz in flight
    assert FRAME_SHM_SEGMENT_BYTES <= rosenv.SHIPPED_SEGMENT_BYTES // 2
    assert FRAME_SHM_SEGMENT_BYTES >= 6 * RGB8_1280X720
    assert FRAME_SHM_SEGMENT_BYTES >= 30 * MONO_JPEG_640X480
    text = rosenv.profile_with_segment(FRAME_SHM_SEGMENT_BYTES).read_text()
    assert f"<segment_size>{FRAME_SHM_SEGMENT_BYTES}</segment_size>" in text


def test_player_and_recorder_record_the_graph_types_without_the_rosbags_typestore(tmp_path: Path) -> None:
    """rosbags' typestore (~4.7 MB per process) is only the fallback for types without installed .msg / .json
    files: the player and the recorder, writing a bag of the graph's own types, never import it."""
    code = (
        "import sys\nfrom rock_msgs_py import rosenv\nrosenv.apply()\n"
        "import rock_tracking.nodes.player, rock_tracking.nodes.recorder\n"
        "from rock_tracking.bag.writer import BagWriter\n"
        f"w = BagWriter({str(tmp_path / 'bag')!r})\n"
        "for t in ['sensor_msgs/msg/CompressedImage', 'sensor_msgs/msg/Imu', 'tf2_msgs/msg/TFMessage',\n"
        "          'geometry_msgs/msg/PoseWithCovarianceStamped', 'sensor_msgs/msg/PointCloud2']:\n"
        "    w.add_topic('/' + t.split('/')[-1], t)\n"
        "w.close()\n"
        "print(sorted(m for m in sys.modules if m.startswith('rosbags')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_map_server_segment_holds_the_demo_map_in_flight_at_half_the_field_profile() -> None:
    """The map server's segment carries its latched layers (sent again to each late joiner): 16 MiB holds the
    demo map's four layers (551 k points, 20 B each as x, y, z, rgb, value) with the template beside them."""
    from rock_susceptibility.nodes.map_server import MapServerNode

    assert MapServerNode.SHM_SEGMENT_BYTES == FRAME_SHM_SEGMENT_BYTES <= rosenv.SHIPPED_SEGMENT_BYTES // 2
    assert FRAME_SHM_SEGMENT_BYTES >= 551_231 * 20 * 1.3


def test_tracker_converts_a_camera_info_only_when_more_than_its_stamp_changed() -> None:
    """The edge tracker takes camera_info raw (one per frame) and builds a camera only from bytes that differ
    from the last ones in more than the header's stamp."""
    import numpy as np
    from rclpy.serialization import serialize_message

    from rock_geometry.camera import PinholeCamera
    from rock_msgs_py.camera_msgs import camera_to_info
    from rock_tracking.nodes.edge_tracker import same_but_stamp

    cam = PinholeCamera(640, 480, np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]]))
    a = bytes(serialize_message(camera_to_info(cam, 1_000_000_000, "camera")))
    b = bytes(serialize_message(camera_to_info(cam, 2_000_000_123, "camera")))
    other = PinholeCamera(640, 480, np.array([[501.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]]))
    c = bytes(serialize_message(camera_to_info(other, 2_000_000_123, "camera")))
    assert a != b and same_but_stamp(b, a)
    assert not same_but_stamp(c, a) and not same_but_stamp(a, None) and not same_but_stamp(a[:-1], a)
