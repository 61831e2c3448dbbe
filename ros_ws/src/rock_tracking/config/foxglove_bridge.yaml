# GENERATED from the parameter schema in rock_tracking.nodes.foxglove_bridge -- do not edit by hand.
# Regenerate: python -m rock_msgs_py.params --write   (tables: docs/PARAMETERS.md)
# Foxglove bridge: the live graph in the Foxglove app (docs/foxglove.md).
foxglove_bridge:
  ros__parameters:
    # --- parameters ---
    port: 8765  # TCP port the Foxglove app connects to (read-only); [0, 65535]
    remote_bind: 0.0.0.0  # address the token relay listens on when the graph's remote switch is on (ROCKAR_REMOTE=1); unused otherwise: the server then binds 127.0.0.1 only (read-only)
    token_file: ~/.config/rockar/foxglove_token  # remote token file (created with a random token when missing, mode 0600); $ROCKAR_FOXGLOVE_TOKEN wins (read-only)
    camera_max_hz: 10.0  # camera frames JPEG-encoded for Foxglove at most this often [Hz]; [0.1, 120.0]
    jpeg_quality: 75  # JPEG quality of the camera frames; [1, 100]
    origin_file: ''  # template.json / susceptibility.json (or their directory) whose 'origin' places the slope frame in the survey's coordinates (/tf_static survey -> slope); '' = no survey frame (read-only)
