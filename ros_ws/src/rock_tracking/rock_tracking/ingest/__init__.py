"""Camera and IMU sources of the ``camera_imu_ingest`` node (pure Python, no rclpy).

- :mod:`.camera`: V4L2 (OpenCV, reconnecting), video file, image folder; :class:`MonotonicStamper`.
- :mod:`.iio`: Linux IIO sysfs accelerometer + gyroscope.
- :mod:`.synthetic`: the site renderer and synthetic IMU along a scenario, paced in real time.
"""

from rock_tracking.ingest.camera import (
    CameraFrame,
    CameraSource,
    CameraUnavailable,
    ImageFolderSource,
    MonotonicStamper,
    V4l2CameraSource,
    VideoFileSource,
)
from rock_tracking.ingest.iio import IioError, IioImuSource, ImuSample

__all__ = [
    "CameraFrame",
    "CameraSource",
    "CameraUnavailable",
    "IioError",
    "IioImuSource",
    "ImageFolderSource",
    "ImuSample",
    "MonotonicStamper",
    "V4l2CameraSource",
    "VideoFileSource",
]
