# GENERATED from the parameter schema in rock_tracking.nodes.player -- do not edit by hand.
# Regenerate: python -m rock_msgs_py.params --write   (tables: docs/PARAMETERS.md)
# Bag player: replays a recorded bag into the graph (rockar play).
bag_player:
  ros__parameters:
    # --- parameters ---
    bag: ''  # bag directory (with metadata.yaml) or .mcap file to play (read-only)
    rate: 1.0  # playback speed factor (2.0 = twice as fast) (read-only); [0.01, 100.0]
    start_offset_s: 0.0  # start this far into the bag [s] (read-only); [0.0, 1000000000.0]
    loop: false  # start again at the end (read-only)
    topics: ['']  # topics to play (absolute or relative); [''] = all (read-only)
    remap: ['']  # topic remappings FROM:=TO applied to published names (read-only)
    reliable_streams: true  # publish topics recorded best effort as reliable keep-last (depth >= 30): every subscriber the recorded QoS matches still matches, and a recorder or viewer asking for reliable gets lost samples repaired (false = publish exactly the recorded QoS) (read-only)
    decode_compressed: true  # also publish .../compressed images decoded on the topic without /compressed (read-only)
    decode_mono: false  # also publish .../compressed images decoded to mono8 on image_mono in their namespace (camera/image_raw/compressed -> camera/image_mono) for nodes that use grey only (with decode_compressed false only these: the JPEG is decoded straight to grey) (read-only)
    clock: false  # publish /clock (bag time) for use_sim_time nodes (read-only)
    clock_rate_hz: 100.0  # /clock publish rate [Hz] (read-only); [1.0, 1000.0]
    wait_for_subscribers: 0  # wait until the played topics have this many matched subscriptions in total (read-only); [0, 10000]
    start_delay_s: 0.0  # after the wait for subscribers, wait this long before the first message: a best-effort subscriber can complete its side of the match some ms after the player counted it, and would miss the first messages (like ros2 bag play --delay) [s] (read-only); [0.0, 60.0]
    wait_timeout_s: 30.0  # give up waiting for subscribers after [s] (read-only); [0.0, 1000000.0]
    realtime_priority: 0  # SCHED_FIFO priority of the timing thread for precise replay on a loaded machine (0 = normal scheduling; needs root / CAP_SYS_NICE) (read-only); [0, 99]
    prefetch_nice: 10  # the thread that reads and JPEG-decodes ahead of the timing thread runs this much nicer (0..19; 0 = normal): the decoding has a queue of slack, the trackers and the renderer get the CPU first (ignored with realtime_priority, where the prefetch thread gets the timing thread's priority) (read-only); [0, 19]
    max_lateness_ms: 20.0  # when a message goes out later than this (the process was stalled), shift the rest of the schedule by the delay so later intervals stay as recorded instead of bursting to catch up (0 = always catch up) (read-only); [0.0, 1000000.0]
    spin_window_ms: 1.5  # spin-wait this long before each message instead of sleeping, for precise intervals; costs up to this much CPU per message (lower it in a busy graph; 0 = sleep only) [ms] (read-only); [0.0, 20.0]
    linger_s: 0.5  # stay up this long after the last message [s] (read-only); [0.0, 3600.0]
