# Defaults of the camera_imu_ingest node (rock_tracking/nodes/ingest.py).
# Dots in parameter names are nesting levels here.  Units in brackets.
camera_imu_ingest:
  ros__parameters:
    camera:
      source: v4l2                 # v4l2 | video | folder | synthetic | none
      device: /dev/video0          # V4L2 device path or index
      width: 640                   # requested width [px]
      height: 480                  # requested height [px]
      fps: 30.0                    # [Hz]; video / folder: pacing rate (0 = the file's rate)
      fourcc: MJPG                 # USB 2 cameras need MJPG for 640x480@30; '' keeps the driver's format
      exposure: -1.0               # manual exposure in driver units (V4L2 exposure_time_absolute, 100 us); < 0 = auto
      reconnect_interval_s: 1.0    # re-open period while the camera is unplugged [s]
      path: ""                     # video file (source video) or image folder (source folder)
      loop: false                  # restart video / folder / synthetic input at its end
      calibration_yaml: ""         # camera_calibration_parsers YAML; '' = config/camera_640x480.yaml (synthetic: the site camera)
      frame_id: camera_optical
    imu:
      source: iio                  # iio | synthetic | none
      iio_root: /sys/bus/iio/devices
      accel_device: ""             # IIO device name (cat iio:deviceN/name) or iio:deviceN; '' = first with in_accel_x_raw
      gyro_device: ""              # '' = first with in_anglvel_x_raw
      rate_hz: 200.0               # polling rate [Hz]
      frame_id: imu
    synthetic:
      site_dir: ""                 # from `rockar sim site --out DIR` (e.g. bags/site)
      scenario: front              # front | look_away | low_light
      seconds: 0.0                 # [s]; 0 = the scenario's default
      seed: 0
      lux: 0.0                     # [lux]; 0 = the scenario's (6650, low_light 150)
      rate: 1.0                    # playback speed; lower it if rendering cannot keep up (frames are skipped, not delayed)
      loop: false
    camera_info_url: ""            # usb_cam's calibration URL (file:///path.yaml, package://pkg/path.yaml); '' = camera.calibration_yaml; camera/set_camera_info writes it
    publish_ground_truth: true     # synthetic sources: rock/ground_truth/camera_pose
    publish_mono: true             # camera/image_mono (mono8 luma, same stamp) while it has a subscriber: the tracker
                                   # and the VIO need grey frames only (graph_tablet.yaml remaps them to it)
