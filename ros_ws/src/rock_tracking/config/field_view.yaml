# GENERATED from the parameter schema in rock_tracking.nodes.field_view -- do not edit by hand.
# Regenerate: python -m rock_msgs_py.params --write   (tables: docs/PARAMETERS.md)
# Field view: the tablet's AR screen, a local web page (docs/FIELD_VIEW.md).
field_view:
  ros__parameters:
    # --- parameters ---
    port: 8470  # TCP port of the view (0 = any free port) (read-only); [0, 65535]
    remote_bind: 0.0.0.0  # interface address the view binds when the graph's remote switch is on (ROCKAR_REMOTE=1 …); otherwise it binds 127.0.0.1 whatever this says (read-only)
    state_dir: ''  # directory of view.json and the token file ('' = $XDG_RUNTIME_DIR/rockar) (read-only)
    prepared_dir: ''  # `rockar prepare all` output of this site, for tap queries and notes
    notes_path: ''  # field notes file ('' = <prepared_dir>/notes.json) (read-only)
    template_path: ''  # template.json with the init pose of the guide ('' = <prepared_dir>/template/)
    overlay_node: overlay_renderer  # node name of the overlay renderer (read-only)
    service_timeout_s: 3.0  # longest wait for a ROS service [s]; [0.1, 60.0]
    max_clients: 8  # pages connected at once (read-only); [1, 64]
    max_message_bytes: 4096  # largest control message from a page [B] (read-only); [256, 65536]
    camera_timeout_s: 3.0  # no camera frame for this long = 'camera disconnected' [s]
    record_service: rock/recorder/record  # std_srvs/SetBool of the recorder
    reinit_service: rock/tracker/reinit  # std_srvs/Trigger of the edge tracker
    snapshot_service: rock/overlay/snapshot  # std_srvs/Trigger of the renderer
