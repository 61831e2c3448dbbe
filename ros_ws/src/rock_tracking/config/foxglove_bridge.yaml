# Defaults of the foxglove_bridge node (rock_tracking/nodes/foxglove_bridge.py): the live graph in the
# Foxglove app ("Open connection" -> "Foxglove WebSocket" -> ws://127.0.0.1:8765).  Units in brackets.
# Access: the server binds 127.0.0.1 only.  The graph's one remote switch (ROCKAR_REMOTE=1, or
# ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET / ROS_STATIC_PEERS) opens remote_bind:port instead, through a relay
# that answers HTTP 401 unless the client presents the token: ws://TABLET:8765/?token=TOKEN (docs/foxglove.md).
foxglove_bridge:
  ros__parameters:
    port: 8765                 # TCP port the Foxglove app connects to (read-only)
    remote_bind: 0.0.0.0       # the token relay's address when the remote switch is on (read-only)
    token_file: ~/.config/rockar/foxglove_token   # remote token; created (mode 0600, random) when missing;
                               # $ROCKAR_FOXGLOVE_TOKEN wins (read-only)
    origin_file: ""            # template.json / susceptibility.json (or its directory): its 'origin' places the
                               # slope frame in the survey's coordinates (/tf_static survey -> slope); '' = none
    camera_max_hz: 10.0        # camera frames JPEG-encoded for Foxglove at most this often, only while a client
                               # subscribes [Hz]; the overlay JPEGs pass through as they come
    jpeg_quality: 75           # JPEG quality of the camera frames, 1..100
