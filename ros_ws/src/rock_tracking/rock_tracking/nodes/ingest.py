"""``camera_imu_ingest``: camera + IMU into the graph (issue 3 §2).

Publishes (relative names, remappable; rock_msgs_py.contract):

- ``camera/image_raw`` (sensor_msgs/Image, rgb8, frame ``camera_optical``, sensor QoS)
- ``camera/image_mono`` (mono8, the same frame's luma, same stamp; ``publish_mono``, and only while
  someone subscribes): the edge tracker and the VIO use grey frames only, and receiving a frame in
  mono8 costs a subscriber about half the CPU of rgb8 (the tablet graph remaps them to it)
- ``camera/camera_info`` (same stamp, from the calibration YAML or ``camera_info_url``)

Service ``camera/set_camera_info`` (sensor_msgs/srv/SetCameraInfo, as usb_cam / camera_info_manager
offer it): saves the calibration to ``camera_info_url`` (``file://`` / ``package://``; else
``camera.calibration_yaml``) and publishes it from the next frame on.
- ``imu/data_raw`` (sensor_msgs/Imu, frame ``imu``, no orientation, QoS_IMU)
- ``rock/ground_truth/camera_pose`` (geometry_msgs/PoseStamped, ``slope``, ``T_slope_camera``;
  synthetic runs only, stamped like its image)

Sources (``camera.source``, ``imu.source``) are the pure classes of
:mod:`rock_tracking.ingest`; each runs in its own thread (a V4L2 read blocks
until the driver delivers a frame).  Live frames are stamped with the node
clock at capture, made strictly increasing by
:class:`~rock_tracking.ingest.camera.MonotonicStamper`; synthetic ones carry
the session stamps moved onto the node clock.  Parameters: :data:`SCHEMA`
(``config/camera_imu_ingest.yaml`` and ``docs/PARAMETERS.md`` are generated from it).
"""

from __future__ import annotations

import dataclasses
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import CameraInfo, Image, Imu
from sensor_msgs.srv import SetCameraInfo

from rock_geometry.camera import PinholeCamera
from rock_geometry.errors import ConfigError, ConversionError
from rock_geometry.threads import set_native_name
from rock_msgs_py import contract as C
from rock_msgs_py.camera_msgs import camera_to_info
from rock_msgs_py.image import array_to_cdr
from rock_msgs_py.node_base import RockNode, run_node, to_qos
from rock_msgs_py.paramspec import GROUP_CALIBRATION, NodeSchema, param
from rock_msgs_py.pose_msgs import matrix_to_pose_stamped, ns_to_stamp
from rock_tracking.ingest.camera import CameraFrame, MonotonicStamper
from rock_tracking.ingest.camera_info_url import resolve_camera_info_url, save_calibration
from rock_tracking.ingest.config import CAMERA_SOURCES, IMU_SOURCES, IngestConfig, build_sources
from rock_tracking.ingest.iio import ImuSample


@dataclass(frozen=True)
class IngestParams:
    """Every ``camera_imu_ingest`` parameter (read at start-up); the fields are those of :class:`IngestConfig`."""

    camera_source: str = param("v4l2", "camera source", choices=CAMERA_SOURCES, read_only=True, name="camera.source")
    camera_device: str = param("/dev/video0", "V4L2 device path or index", read_only=True, name="camera.device")
    camera_width: int = param(
        640, "requested image width", unit="px", range=(16, 8192), read_only=True, name="camera.width"
    )
    camera_height: int = param(
        480, "requested image height", unit="px", range=(16, 8192), read_only=True, name="camera.height"
    )
    camera_fps: float = param(
        30.0,
        "frame rate (video/folder: pacing; 0 = file rate)",
        unit="Hz",
        range=(0.0, 240.0),
        read_only=True,
        name="camera.fps",
    )
    camera_fourcc: str = param(
        "MJPG", "V4L2 pixel format ('MJPG', 'YUYV'; '' = driver default)", read_only=True, name="camera.fourcc"
    )
    camera_exposure: float = param(
        -1.0, "manual exposure in driver units (V4L2: 100 us); < 0 = auto", read_only=True, name="camera.exposure"
    )
    camera_reconnect_interval_s: float = param(
        1.0,
        "re-open period while the camera is unplugged",
        unit="s",
        range=(0.05, 60.0),
        read_only=True,
        name="camera.reconnect_interval_s",
    )
    camera_path: str = param("", "video file or image folder", read_only=True, name="camera.path")
    camera_loop: bool = param(
        False, "restart a video / folder / synthetic session at its end", read_only=True, name="camera.loop"
    )
    camera_calibration_yaml: str = param(
        "",
        "camera_calibration_parsers YAML ('' = packaged 640x480 / site camera)",
        read_only=True,
        name="camera.calibration_yaml",
        group=GROUP_CALIBRATION,
    )
    camera_info_url: str = param(
        "",
        "calibration URL like usb_cam's (file:///path.yaml, package://pkg/path.yaml; '' = camera.calibration_yaml);"
        " set_camera_info writes it",
        read_only=True,
        group=GROUP_CALIBRATION,
    )
    imu_source: str = param("iio", "IMU source", choices=IMU_SOURCES, read_only=True, name="imu.source")
    imu_iio_root: str = param(
        "/sys/bus/iio/devices", "IIO sysfs devices directory", read_only=True, name="imu.iio_root"
    )
    imu_accel_device: str = param(
        "", "IIO accelerometer device name or iio:deviceN ('' = auto)", read_only=True, name="imu.accel_device"
    )
    imu_gyro_device: str = param(
        "", "IIO gyroscope device name or iio:deviceN ('' = auto)", read_only=True, name="imu.gyro_device"
    )
    imu_rate_hz: float = param(
        200.0, "IIO polling rate", unit="Hz", range=(1.0, 2000.0), read_only=True, name="imu.rate_hz"
    )
    synthetic_site_dir: str = param(
        "", "site directory from `rockar sim site`", read_only=True, name="synthetic.site_dir"
    )
    synthetic_scenario: str = param(
        "front", "scenario preset (front, look_away, low_light)", read_only=True, name="synthetic.scenario"
    )
    synthetic_seconds: float = param(
        0.0,
        "session duration (0 = scenario default)",
        unit="s",
        range=(0.0, 3600.0),
        read_only=True,
        name="synthetic.seconds",
    )
    synthetic_seed: int = param(
        0, "trajectory / noise seed", range=(0, 2147483647), read_only=True, name="synthetic.seed"
    )
    synthetic_lux: float = param(
        0.0,
        "illuminance (0 = scenario default)",
        unit="lux",
        range=(0.0, 200000.0),
        read_only=True,
        name="synthetic.lux",
    )
    synthetic_rate: float = param(
        1.0,
        "playback speed factor (< 1 if rendering cannot keep up)",
        range=(0.01, 10.0),
        read_only=True,
        name="synthetic.rate",
    )
    synthetic_loop: bool = param(
        False, "restart the synthetic session at its end", read_only=True, name="synthetic.loop"
    )


@dataclass(frozen=True)
class IngestNodeParams:
    """The node's frames and switches (not part of :class:`IngestConfig`)."""

    camera_frame_id: str = param(C.FRAME_CAMERA, "image frame id", read_only=True, name="camera.frame_id")
    imu_frame_id: str = param(C.FRAME_IMU, "IMU frame id", read_only=True, name="imu.frame_id")
    publish_ground_truth: bool = param(True, "publish rock/ground_truth/camera_pose (synthetic)")
    publish_mono: bool = param(
        True, "also publish camera/image_mono (mono8 luma of each frame) while it has a subscriber", read_only=True
    )


SCHEMA = NodeSchema(
    node="camera_imu_ingest",
    package="rock_tracking",
    summary="Camera + IMU ingest: a V4L2 / video / folder / synthetic camera and an IIO / synthetic IMU.",
    sections=(("sources", IngestParams), ("node", IngestNodeParams)),
    module=__name__,
)


class CameraImuIngest(RockNode):
    """Reads the configured camera and IMU sources in threads and publishes them."""

    def __init__(self) -> None:
        super().__init__("camera_imu_ingest")
        values = self.declare_schema(SCHEMA)
        node = SCHEMA.build(IngestNodeParams, values)
        self.camera_frame = node.camera_frame_id
        self.imu_frame = node.imu_frame_id
        self.publish_gt = node.publish_ground_truth
        self.publish_mono = node.publish_mono
        cfg = IngestConfig(**dataclasses.asdict(SCHEMA.build(IngestParams, values)))
        src = build_sources(cfg, self.get_clock().now().nanoseconds)
        self.sources = src
        self.camera = src.camera
        self.imu = src.imu
        self.calib = src.calibration
        self.info_template: CameraInfo | None = (
            camera_to_info(self.calib, None, self.camera_frame) if self.calib else None
        )
        # reliable keep-last (QOS_STREAM): the trackers' best-effort subscriptions match it, and the recorder
        # gets every frame repaired instead of losing one when it falls behind for a moment
        self.pub_image = self.create_publisher(Image, C.TOPIC_IMAGE, to_qos(C.QOS_STREAM))
        self.pub_mono = self.create_publisher(Image, C.TOPIC_IMAGE_MONO, to_qos(C.QOS_STREAM))
        self.pub_info = self.create_publisher(CameraInfo, C.TOPIC_CAMERA_INFO, to_qos(C.QOS_STREAM))
        self.pub_imu = self.create_publisher(Imu, C.TOPIC_IMU, to_qos(C.QOS_IMU_STREAM))
        self.pub_gt = self.create_publisher(PoseStamped, C.TOPIC_GT_POSE, to_qos(C.QOS_RELIABLE))
        # camera_info_manager's service, in the camera's namespace as camera_calibration expects it
        self.camera_info_url = str(values["camera_info_url"] or "")
        self.create_service(SetCameraInfo, C.SERVICE_SET_CAMERA_INFO, self.on_set_camera_info)
        self.cam_stamper = MonotonicStamper()
        self.imu_stamper = MonotonicStamper()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.set_status("camera.source", f"{cfg.camera_source} ({getattr(self.camera, 'name', '-')})")
        self.set_status("imu.source", f"{cfg.imu_source} ({getattr(self.imu, 'name', '-')})")
        self.set_status("calibration", src.calibration_source or "-")
        if self.camera is not None:
            self._threads.append(self._worker(self._camera_loop, "camera"))
        if self.imu is not None:
            self._threads.append(self._worker(self._imu_loop, "imu"))
        for th in self._threads:
            th.start()
        self.create_timer(1.0, self._update_status)
        self.get_logger().info(
            f"camera {cfg.camera_source} ({getattr(self.camera, 'name', '-')}), "
            f"calibration {src.calibration_source or '-'}; "
            f"imu {cfg.imu_source} ({getattr(self.imu, 'name', '-')})"
        )

    def _worker(self, loop: Any, name: str) -> threading.Thread:
        def run() -> None:
            set_native_name()
            try:
                loop()
            except Exception as exc:
                if not self.shutting_down():
                    self.problem(
                        f"{name}_thread_failed", f"{name} thread stopped: {exc!r}", level=DiagnosticStatus.ERROR
                    )
                    self.set_status(f"{name}.state", f"failed: {exc}")

        return threading.Thread(target=run, name=name, daemon=True)

    # ---------------------------------------------------------------- camera
    def _camera_loop(self) -> None:
        cam = self.camera
        paced = not hasattr(cam, "connected") and not hasattr(cam, "next_due_s")
        period = 1.0 / cam.fps if getattr(cam, "fps", 0) else 1.0 / 30.0
        next_t = time.monotonic()
        while not self._stop.is_set():
            if hasattr(cam, "next_due_s"):  # synthetic: wait until its next frame is due
                wait = cam.next_due_s()
                if wait > 0 and self._stop.wait(min(wait, 0.1)):
                    break
            elif paced:  # file / folder: pace at fps
                wait = next_t - time.monotonic()
                if wait > 0 and self._stop.wait(wait):
                    break
                next_t = max(next_t + period, time.monotonic() - period)
            try:
                frame = cam.read()
            except Exception as exc:  # a broken file must not kill the node
                self.problem("camera_errors", f"camera {cam.name}: {exc}")
                frame = None
            if frame is None:
                if cam.finished:
                    self.set_status("camera.state", "finished")
                    self.get_logger().info(f"camera {cam.name}: end of input")
                    return
                if hasattr(cam, "connected") and not cam.connected:
                    self.set_status("camera.state", "disconnected")
                    self.problem("camera_disconnected", f"camera {cam.name} unavailable, retrying: {cam.last_error}")
                    self._stop.wait(0.05)
                continue
            self._publish_frame(frame)

    def _clock_ns(self) -> int | None:
        """ROS time now [ns], or None while ``use_sim_time`` is set and no ``/clock`` came yet
        (ROS time reads 0 then; stamps of 0 would sort before the whole session)."""
        now = self.get_clock().now().nanoseconds
        if now == 0:
            self.problem("waiting_for_clock", "use_sim_time is set but no /clock message yet: dropping samples")
            return None
        return now

    def _publish_frame(self, frame: CameraFrame) -> None:
        if frame.stamp_ns is not None:
            stamp = self.cam_stamper.stamp(frame.stamp_ns)
        else:
            now = self._clock_ns()
            if now is None:
                return
            stamp = self.cam_stamper.stamp(now)
        h, w = frame.image.shape[:2]
        # serialized here in one copy (rclpy's message conversion would copy the pixels twice more)
        self.pub_image.publish(array_to_cdr(frame.image, "rgb8", stamp=stamp, frame_id=self.camera_frame))
        if self.publish_mono and self.pub_mono.get_subscription_count() > 0:
            grey = cv2.cvtColor(frame.image, cv2.COLOR_RGB2GRAY)  # BT.601 luma, as a JPEG's Y channel
            self.pub_mono.publish(array_to_cdr(grey, "mono8", stamp=stamp, frame_id=self.camera_frame))
        self.count("frames_out")
        self.set_status("camera.state", "streaming")
        if self.info_template is not None and self.calib is not None:
            if (w, h) == (self.calib.width, self.calib.height):
                self.info_template.header.stamp = ns_to_stamp(stamp)
                self.pub_info.publish(self.info_template)
            else:
                self.problem(
                    "calibration_size_mismatch",
                    f"frame {w}x{h} from {self.camera.name} does not match calibration "
                    f"{self.sources.calibration_source} ({self.calib.width}x{self.calib.height}); "
                    "camera_info not published - set camera.calibration_yaml",
                )
        if frame.T_slope_camera is not None and self.publish_gt:
            self.pub_gt.publish(matrix_to_pose_stamped(frame.T_slope_camera, stamp, C.FRAME_SLOPE))
            self.count("ground_truth_out")

    def on_set_camera_info(self, request: Any, response: Any) -> Any:
        """``set_camera_info`` (sensor_msgs/srv/SetCameraInfo): check the calibration, write it to
        ``camera_info_url`` (else ``camera.calibration_yaml``) as camera_calibration_parsers YAML and publish
        it from the next frame on, like camera_info_manager."""
        target = self.camera_info_url or str(self.get_parameter("camera.calibration_yaml").value or "")
        try:
            if not target:
                raise ConfigError("no camera_info_url (or camera.calibration_yaml) to save the calibration to")
            cam = PinholeCamera.from_camera_info(request.camera_info)
            current = self.calib
            size = (current.width, current.height) if current is not None else None
            if size is None and getattr(self.camera, "width", None):
                size = (int(self.camera.width), int(self.camera.height))
            if size is not None and (cam.width, cam.height) != size:
                raise ConfigError(
                    f"calibration is {cam.width}x{cam.height} but the camera delivers {size[0]}x{size[1]}"
                )
            cam.camera_name = getattr(current, "camera_name", None) or "camera"
            path = resolve_camera_info_url(target) if "://" in target else Path(target).expanduser()
            save_calibration(cam, path)
        except (ConfigError, ConversionError, OSError, ValueError) as exc:
            self.problem("set_camera_info_rejected", f"set_camera_info: {exc}")
            response.success, response.status_message = False, str(exc)
            return response
        info = camera_to_info(cam, None, self.camera_frame)
        self.calib, self.info_template = cam, info
        self.set_status("calibration", f"{target} (set_camera_info)")
        self.get_logger().info(f"set_camera_info: calibration saved to {path}")
        response.success, response.status_message = True, f"saved to {path}"
        return response

    # ---------------------------------------------------------------- IMU
    def _imu_msg(self, s: ImuSample, stamp: int) -> Imu:
        msg = Imu()
        msg.header.stamp = ns_to_stamp(stamp)
        msg.header.frame_id = self.imu_frame
        msg.orientation_covariance[0] = -1.0  # no orientation (REP 145)
        msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = (float(v) for v in s.gyro)
        msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z = (float(v) for v in s.accel)
        return msg

    def _imu_loop(self) -> None:
        imu = self.imu
        if hasattr(imu, "read_due"):  # synthetic: publish what is due, 100 wakeups / s
            while not self._stop.wait(0.01):
                for s in imu.read_due():
                    self.pub_imu.publish(self._imu_msg(s, self.imu_stamper.stamp(s.stamp_ns)))
                    self.count("imu_out")
                if imu.finished:
                    return
            return
        period = 1.0 / imu.rate_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            wait = next_t - time.monotonic()
            if wait > 0 and self._stop.wait(wait):
                break
            next_t += period
            if next_t < time.monotonic() - 10 * period:  # fell far behind (machine suspended): resync
                self.count("imu_overruns")
                next_t = time.monotonic() + period
            s = imu.read()
            if s is None:
                self.problem("imu_unavailable", f"IMU {imu.name}: {imu.last_error}; retrying")
                continue
            now = self._clock_ns()
            if now is None:
                continue
            self.pub_imu.publish(self._imu_msg(s, self.imu_stamper.stamp(now)))
            self.count("imu_out")

    # ---------------------------------------------------------------- housekeeping
    def _update_status(self) -> None:
        cam = self.camera
        if cam is not None:
            for key in ("connects", "disconnects", "skipped"):
                if hasattr(cam, key):
                    self.set_status(f"camera.{key}", getattr(cam, key))
        self.set_status("stamp_corrections", self.cam_stamper.corrections + self.imu_stamper.corrections)

    def destroy_node(self) -> None:
        self._stop.set()
        for th in self._threads:
            th.join(timeout=2.0)
        for s in (self.camera, self.imu):
            if s is not None:
                s.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run_node(CameraImuIngest, args)


if __name__ == "__main__":
    raise SystemExit(main())
