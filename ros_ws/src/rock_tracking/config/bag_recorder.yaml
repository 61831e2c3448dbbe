# GENERATED from the parameter schema in rock_tracking.nodes.recorder -- do not edit by hand.
# Regenerate: python -m rock_msgs_py.params --write   (tables: docs/PARAMETERS.md)
# Bag recorder: records topics into MCAP bags (rosbag2 layout).
bag_recorder:
  ros__parameters:
    # --- parameters ---
    output: ''  # bag directory to create (empty: rockar_<date>_<time>) (read-only)
    topics: ['']  # topics to record (relative names resolve in the node namespace); [''] = none (read-only)
    all: false  # record every topic discovered (minus exclude_regex)
    exclude_regex: ^/(rosout|parameter_events)$  # topics (absolute names) matching this regex are not recorded with all:=true
    discovery_period_s: 0.5  # how often to look for new topics [s] (read-only); [0.05, 60.0]
    split_size_mb: 0.0  # start a new .mcap file at this size (0 = never) [MB] (read-only); [0.0, 1000000.0]
    split_duration_s: 0.0  # start a new .mcap file after (0 = never) [s] (read-only); [0.0, 10000000.0]
    compression: none  # MCAP chunk compression (read-only); none | zstd
    chunk_interval_s: 1.0  # close an MCAP chunk after this long: what a crash can lose [s] (read-only); [0.01, 3600.0]
    take_period_s: 0.02  # the thread taking the messages sleeps this long after each batch (messages wait in their subscription's history meanwhile; the bag's times are the middleware's reception times either way); 0 = wake for each [s] (read-only); [0.0, 0.5]
    max_queue_mb: 1024.0  # memory bound of the write queue [MB] (read-only); [1.0, 65536.0]
    max_duration_s: 0.0  # stop after this long (0 = until signalled) [s]; [0.0, 1000000000.0]
    max_messages: 0  # stop after this many messages (0 = no limit); [0, 4611686018427387904]
    record_at_start: true  # write a bag from start-up; false = wait for a call of the rock/recorder/record service (read-only)
    tf_fallback_source: tf_publisher  # without a built tf2_msgs: synthesise /tf from rock/camera_pose and /tf_static from this tf_publisher node's parameters into the bag ('' = never; docs/tf.md) (read-only)
