"""Fast DDS shared-memory segments per node (issue 28 §2, the lean graph): a participant's whole segment is
resident, and it carries only what that node *publishes* (readers take samples from the writer's segment), so
each node asks for what its largest messages need and no more."""

from __future__ import annotations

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
