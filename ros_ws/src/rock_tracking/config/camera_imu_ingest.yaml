# GENERATED from the parameter schema in rock_tracking.nodes.ingest -- do not edit by hand.
# Regenerate: python -m rock_msgs_py.params --write   (tables: docs/PARAMETERS.md)
# Camera + IMU ingest: a V4L2 / video / folder / synthetic camera and an IIO / synthetic IMU.
camera_imu_ingest:
  ros__parameters:
    # --- sources ---
    camera.source: v4l2  # camera source (read-only); v4l2 | video | folder | synthetic | none
    camera.device: /dev/video0  # V4L2 device path or index (read-only)
    camera.width: 640  # requested image width [px] (read-only); [16, 8192]
    camera.height: 480  # requested image height [px] (read-only); [16, 8192]
    camera.fps: 30.0  # frame rate (video/folder: pacing; 0 = file rate) [Hz] (read-only); [0.0, 240.0]
    camera.fourcc: MJPG  # V4L2 pixel format ('MJPG', 'YUYV'; '' = driver default) (read-only)
    camera.exposure: -1.0  # manual exposure in driver units (V4L2: 100 us); < 0 = auto (read-only)
    camera.reconnect_interval_s: 1.0  # re-open period while the camera is unplugged [s] (read-only); [0.05, 60.0]
    camera.path: ''  # video file or image folder (read-only)
    camera.loop: false  # restart a video / folder / synthetic session at its end (read-only)
    imu.source: iio  # IMU source (read-only); iio | synthetic | none
    imu.iio_root: /sys/bus/iio/devices  # IIO sysfs devices directory (read-only)
    imu.accel_device: ''  # IIO accelerometer device name or iio:deviceN ('' = auto) (read-only)
    imu.gyro_device: ''  # IIO gyroscope device name or iio:deviceN ('' = auto) (read-only)
    imu.rate_hz: 200.0  # IIO polling rate [Hz] (read-only); [1.0, 2000.0]
    synthetic.site_dir: ''  # site directory from `rockar sim site` (read-only)
    synthetic.scenario: front  # scenario preset (front, look_away, low_light) (read-only)
    synthetic.seconds: 0.0  # session duration (0 = scenario default) [s] (read-only); [0.0, 3600.0]
    synthetic.seed: 0  # trajectory / noise seed (read-only); [0, 2147483647]
    synthetic.lux: 0.0  # illuminance (0 = scenario default) [lux] (read-only); [0.0, 200000.0]
    synthetic.rate: 1.0  # playback speed factor (< 1 if rendering cannot keep up) (read-only); [0.01, 10.0]
    synthetic.loop: false  # restart the synthetic session at its end (read-only)
    # --- calibration ---
    camera.calibration_yaml: ''  # camera_calibration_parsers YAML ('' = packaged 640x480 / site camera) (read-only)
    camera_info_url: ''  # calibration URL like usb_cam's (file:///path.yaml, package://pkg/path.yaml; '' = camera.calibration_yaml); set_camera_info writes it (read-only)
    # --- node ---
    camera.frame_id: camera_optical  # image frame id (read-only)
    imu.frame_id: imu  # IMU frame id (read-only)
    publish_ground_truth: true  # publish rock/ground_truth/camera_pose (synthetic)
    publish_mono: true  # also publish camera/image_mono (mono8 luma of each frame) while it has a subscriber (read-only)
