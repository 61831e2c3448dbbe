# Defaults of the field_view node (rock_tracking/nodes/field_view.py): the tablet's live AR screen, a local
# web app (`rockar view` opens it).  Units in brackets.  Read-only values are set at start-up.
field_view:
  ros__parameters:
    port: 8470                          # TCP port of the page and its WebSocket (0 = any free port)
    remote_bind: "0.0.0.0"              # bound ONLY when the graph's remote switch is on (ROCKAR_REMOTE=1, ...);
                                        # then a random token is needed (file <state_dir>/view_token, 0600);
                                        # otherwise the view binds 127.0.0.1 whatever this says
    state_dir: ""                       # view.json (address) and view_token; "" = $XDG_RUNTIME_DIR/rockar,
                                        # else ~/.local/state/rockar
    prepared_dir: ""                    # `rockar prepare all` output of the site: tap queries, joint-set legend
    template_path: ""                   # init pose of the guide; "" = <prepared_dir>/template/template.json
    notes_path: ""                      # field notes file; "" = <prepared_dir>/notes.json (same site,
                                        # same notes in later sessions)
    overlay_node: overlay_renderer      # whose SetParameters service takes the layer, opacity and guide switch
    record_service: rock/recorder/record     # std_srvs/SetBool
    reinit_service: rock/tracker/reinit      # std_srvs/Trigger
    snapshot_service: rock/overlay/snapshot  # std_srvs/Trigger (PNG + JSON sidecar)
    service_timeout_s: 3.0              # longest wait for one of those services [s]
    camera_timeout_s: 3.0               # no camera_info / overlay frame this long: "camera disconnected" [s]
    max_clients: 8                      # pages connected at once
    max_message_bytes: 4096             # largest control message a page may send [B]
