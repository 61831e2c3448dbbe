# Defaults of the bag_player node (rock_tracking/nodes/player.py); `rockar play` flags override them.
bag_player:
  ros__parameters:
    bag: ""                         # bag directory (metadata.yaml + .mcap) or a bare .mcap file
    rate: 1.0                       # speed factor (2.0 = twice as fast)
    start_offset_s: 0.0             # start this far into the bag [s]
    loop: false                     # start again at the end
    topics: [""]                    # topics to play ([""] = all)
    remap: [""]                     # FROM:=TO renames of published topics
    reliable_streams: true          # publish best-effort recorded topics reliable keep-last (matches the same subscribers; recorders lose nothing)
    decode_compressed: true         # also publish .../compressed images decoded on the topic without /compressed
    decode_mono: false              # with decode_compressed, also publish them as mono8 on image_mono in the same namespace
                                    # (camera/image_mono) for nodes that use grey only (the demo graph: tracker and VIO)
    clock: false                    # publish /clock (bag time) for nodes with use_sim_time
    clock_rate_hz: 100.0            # /clock rate [Hz]
    wait_for_subscribers: 0         # wait for this many matched subscriptions (all played topics together)
    wait_timeout_s: 30.0            # start anyway after waiting this long [s]
    start_delay_s: 0.0              # after that wait, this long before the first message (best-effort subscribers finish matching) [s]
    realtime_priority: 0            # SCHED_FIFO priority of the timing thread (0 = normal; needs root / CAP_SYS_NICE)
    spin_window_ms: 1.5             # spin-wait before each message for precise intervals (CPU per message); 0 = sleep
    max_lateness_ms: 20.0           # later than this (process stalled): shift the rest of the schedule; 0 = catch up
    prefetch_nice: 10               # read-ahead / JPEG-decode thread this much nicer (0..19; 0 = normal): the graph gets the CPU first
    linger_s: 0.5                   # stay up after the last message [s] (lets late reliable deliveries finish)
