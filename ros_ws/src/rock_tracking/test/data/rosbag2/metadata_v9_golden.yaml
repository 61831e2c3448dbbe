# A rosbag2 metadata.yaml (version 9, Jazzy) for an MCAP bag of two topics, written by hand from rosbag2's
# schema: rosbag2_storage/include/rosbag2_storage/yaml.hpp (YAML::convert<BagMetadata>::encode: this key order)
# and rosbag2_storage/src/rosbag2_storage/qos.cpp (v9: offered_qos_profiles is a SEQUENCE of QoS mappings with
# policy names as strings; durations as {sec, nsec}; RMW_DURATION_INFINITE = 9223372036 s 854775807 ns).
# tests: test_bag_metadata.py builds the same bag's metadata with rock_tracking.bag.writer.build_metadata.
rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 2000000000
  starting_time:
    nanoseconds_since_epoch: 1700000000000000000
  message_count: 3
  topics_with_message_count:
    - topic_metadata:
        name: /rock/camera_pose
        type: geometry_msgs/msg/PoseWithCovarianceStamped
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
        type_description_hash: RIHS01_26432f9803e43727d3c8f668d1fdb3c630f548af631e2f4e31382371bfea3b6e
      message_count: 2
    - topic_metadata:
        name: /tf_static
        type: tf2_msgs/msg/TFMessage
        serialization_format: cdr
        offered_qos_profiles:
          - history: keep_last
            depth: 1
            reliability: reliable
            durability: transient_local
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
        type_description_hash: RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087
      message_count: 1
  compression_format: ""
  compression_mode: ""
  relative_file_paths:
    - golden_0.mcap
  files:
    - path: golden_0.mcap
      starting_time:
        nanoseconds_since_epoch: 1700000000000000000
      duration:
        nanoseconds: 2000000000
      message_count: 3
  custom_data: ~
  ros_distro: jazzy
