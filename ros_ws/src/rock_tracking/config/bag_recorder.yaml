# Defaults of the bag_recorder node (rock_tracking/nodes/recorder.py); `rockar record` flags override them.
bag_recorder:
  ros__parameters:
    output: ""                      # bag directory to create; "" = rockar_<date>-<time> in the working directory
    topics: [""]                    # topics to record ([""] = none; use all: true for everything)
    all: false                      # record every topic discovered, minus exclude_regex
    exclude_regex: "^/(rosout|parameter_events)$"
    discovery_period_s: 0.5         # look for new topics this often [s]
    split_size_mb: 0.0              # new .mcap file at this size [MB]; 0 = never
    split_duration_s: 0.0           # new .mcap file after this long [s]; 0 = never
    compression: "none"             # MCAP chunk compression: none | zstd
    chunk_interval_s: 1.0           # close a chunk at least this often: the most a crash can lose [s]
    max_queue_mb: 1024.0            # memory bound of the write queue [MB]; beyond it messages are dropped (counted)
    max_duration_s: 0.0             # stop by itself after [s]; 0 = run until SIGINT / SIGTERM
    max_messages: 0                 # stop by itself after this many messages; 0 = no limit
    tf_fallback_source: tf_publisher # without a built tf2_msgs: /tf from rock/camera_pose, /tf_static from this node's parameters ("" = never; docs/tf.md)
    record_at_start: true           # write a bag from start-up; false = wait for the rock/recorder/record service (SetBool)
