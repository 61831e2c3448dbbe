rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 6012000000
  starting_time:
    nanoseconds_since_epoch: 1780300800000000000
  message_count: 1744
  topics_with_message_count:
  - topic_metadata:
      name: /camera/image_raw/compressed
      type: sensor_msgs/msg/CompressedImage
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 5
        reliability: best_effort
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a
    message_count: 181
  - topic_metadata:
      name: /camera/camera_info
      type: sensor_msgs/msg/CameraInfo
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 5
        reliability: best_effort
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275
    message_count: 181
  - topic_metadata:
      name: /imu/data_raw
      type: sensor_msgs/msg/Imu
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 50
        reliability: best_effort
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b
    message_count: 1201
  - topic_metadata:
      name: /rock/ground_truth/camera_pose
      type: geometry_msgs/msg/PoseStamped
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8
    message_count: 181
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
  - front_0.mcap
  files:
  - path: front_0.mcap
    starting_time:
      nanoseconds_since_epoch: 1780300800000000000
    duration:
      nanoseconds: 6012000000
    message_count: 1744
  custom_data:
    rockar.session: '{"T_model_true": [[0.9989984876745522, 0.00021622360420643074,
      0.0017247815254446046, 0.026507718508876375], [-0.00021645816529322238, 0.9989999673366899,
      0.00013567297054124542, 0.02982915674138416], [-0.0017247521039873898, -0.00013604648191546312,
      0.9989985018615065, 0.002749957736422253], [0.0, 0.0, 0.0, 1.0]], "T_slope_camera_init":
      [[1.0, 0.0, -1.2246467991473532e-16, 7.347880794884119e-16], [1.2246467991473532e-16,
      -0.0, 1.0, -5.356921938165305], [-0.0, -1.0, -0.0, 1.7], [0.0, 0.0, 0.0, 1.0]],
      "camera": {"D": [-0.05, 0.01, 0.0, 0.0, 0.0], "K": [[525.0, 0.0, 319.5], [0.0,
      525.0, 239.5], [0.0, 0.0, 1.0]], "frames": 181, "height": 480, "rate_hz": 30.0,
      "width": 640}, "camera_time_offset_s": 0.012, "exposure_s": 0.004, "field_camera":
      {"ae_target": 0.45, "ae_tau_s": 0.4, "blur_samples": 3, "dist": [-0.05, 0.01,
      0.0, 0.0, 0.0], "exposure_s": 0.0, "jpeg_quality": null, "read_noise": 1.5,
      "readout_s": 0.02, "rs_bands": 12, "shot_gain": 0.3, "vignetting": 0.2}, "format_version":
      1, "generator": "rockar sim session", "ground_truth_frame": "model", "illuminance_lux":
      6650.0, "imu": {"T_camera_imu": [[0.999984388422625, 0.004370901982208807, 0.00348111000839207,
      -0.045], [0.004355671175013709, -0.9999809614910061, 0.004370901982208807, 0.02],
      [0.003500148517385944, -0.004355671175013709, -0.999984388422625, 0.004], [0.0,
      0.0, 0.0, 1.0]], "gravity_m_s2": 9.81, "noise": {"accel_bias_init": 0.03, "accel_bias_random_walk":
      0.0003, "accel_noise_density": 0.002, "gyro_bias_init": 0.003, "gyro_bias_random_walk":
      2e-05, "gyro_noise_density": 0.00017}, "rate_hz": 200.0}, "scenario": "front",
      "seconds": 6.0, "seed": 1, "site_dir": "bags/site", "start_time_ns": 1780300800000000000,
      "sun": {"direction": [0.724507, -0.157372, 0.671062], "latitude_deg": 46.0,
      "longitude_deg": 8.0, "utc": "2026-06-01T08:00:00+00:00"}, "timeline": {"duration_s":
      6.0, "end_offset_from_init": {"deg": 0.095, "m": 0.0042}, "init_hold_max_deviation":
      {"deg": 0.194, "m": 0.0061}, "peak_angular_rate_deg_s": 7.7, "peak_speed_m_s":
      0.369, "phases": [{"label": "init", "t0": 0.0, "t1": 1.5}, {"label": "track",
      "t0": 1.5, "t1": 6.0}], "target_in_view": [[0.0, 6.033]], "target_out_of_view":
      [], "target_partly_in_view": [], "target_visible_fraction_min_in_track": 0.889},
      "timeshift_cam_imu_s": -0.012}'
  ros_distro: jazzy
