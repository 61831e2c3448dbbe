"""Test-only entry point: ``camera_imu_ingest`` with a fake V4L2 camera that can be unplugged.

``python -m tests.support.fake_camera_ingest --ros-args -p camera.source:=v4l2 ...`` runs the real
node (:mod:`rock_tracking.nodes.ingest`) but every :class:`~rock_tracking.ingest.camera.V4l2CameraSource`
it builds gets ``capture_factory`` = :class:`FakeCapture`: the camera is "plugged in" while the file
named by ``$ROCKAR_FAKE_CAMERA_PLUG`` exists (delete it = unplug, create it again = replug).
Frames are BGR ``camera.width`` x ``camera.height`` images whose grey level is the frame counter.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Any

import numpy as np


class FakeCapture:
    """The subset of ``cv2.VideoCapture`` the V4L2 source uses; fails while the plug file is absent."""

    def __init__(self, device: Any, api: int, plug: Path) -> None:
        self.plug = plug
        self.props: dict[int, float] = {}
        self.n = 0
        self.opened = plug.exists()

    def isOpened(self) -> bool:
        return self.opened

    def set(self, prop: int, value: float) -> bool:
        self.props[prop] = value
        return True

    def get(self, prop: int) -> float:
        return self.props.get(prop, 0.0)

    def read(self) -> tuple[bool, Any]:
        if not self.opened or not self.plug.exists():
            return False, None
        import cv2

        w = int(self.props.get(cv2.CAP_PROP_FRAME_WIDTH, 160))
        h = int(self.props.get(cv2.CAP_PROP_FRAME_HEIGHT, 120))
        self.n += 1
        return True, np.full((h, w, 3), self.n % 256, np.uint8)

    def release(self) -> None:
        self.opened = False


def main() -> int:
    import rock_tracking.ingest.config as config
    from rock_tracking.ingest.camera import V4l2CameraSource
    from rock_tracking.nodes.ingest import main as ingest_main

    plug = Path(os.environ["ROCKAR_FAKE_CAMERA_PLUG"])
    factory = functools.partial(FakeCapture, plug=plug)
    config.V4l2CameraSource = functools.partial(V4l2CameraSource, capture_factory=lambda d, a: factory(d, a))
    return ingest_main(None)  # rclpy reads sys.argv


if __name__ == "__main__":
    raise SystemExit(main())
