# GENERATED from the parameter schema in rock_tracking.nodes.topic_monitor -- do not edit by hand.
# Regenerate: python -m rock_msgs_py.params --write   (tables: docs/PARAMETERS.md)
# Topic monitor: message counts, rate and header-stamp latency of chosen topics.
topic_monitor:
  ros__parameters:
    # --- parameters ---
    topics: [camera/image_raw]  # topics to monitor (relative names are namespaced)
    window: 100  # messages kept per topic for rate/latency; [2, 10000]
