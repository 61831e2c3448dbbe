# Defaults of the overlay_renderer node (rock_tracking/nodes/overlay_renderer.py), the AR view of
# paper §2.6.  Units in brackets.  Everything except the read-only stamp-buffer settings can be
# changed while running, e.g.
#   ros2 param set /overlay_renderer layers "['joint_sets', 'template_edges']"
#   ros2 param set /overlay_renderer threshold 0.3
# Invalid values are rejected with the reason (e.g. min_point_px > max_point_px).
# `rockar overlay-video BAG --config THIS_FILE` reads the drawing settings from here too.
overlay_renderer:
  ros__parameters:
    # --- what is drawn -------------------------------------------------------------
    layers: [planar]          # in drawing order; any of joint_sets, planar, wedge, toppling, template_edges
    alpha: 0.6                # map opacity over the camera image, 0..1
    threshold: 0.05           # susceptibility below this is not drawn (still hides what is behind it) [index]
    value_min: 0.0            # colour map range of the susceptibility index [index]
    value_max: 1.0
    colormap: turbo           # any matplotlib colour map: turbo, viridis, inferno, RdYlGn_r, ...
    legend: true              # colour bar with the index range, layer names, J1..Jn swatches
    status_line: true         # pose source EDGE / VIO / NONE, inlier ratio, time since lock
    # --- splats ----------------------------------------------------------------------
    point_size_m: 0.0         # splat diameter on the rock [m]; 0 = auto_size_factor x the local point spacing
    auto_size_factor: 1.6     # splat diameter / point spacing (spacing = distance to the 4th neighbour)
    min_point_px: 1.0         # clamp of the splat diameter on the image [px]
    max_point_px: 24.0
    lod_px: 1.5               # where points are denser than this on the image, draw a uniform share [px]; 0 = all
    map_max_width_px: 640     # splat the map on a raster at most this wide, upsampled to the image [px]; the
                              # splat sizes above are raster pixels; 0 = the camera's size (4x the work at 1280x720)
    adaptive_detail: true     # dynamic resolution: while overlays cost more than render_budget of the camera period
                              # (a busy CPU), the raster is half as wide (a quarter of the splatting); full again
                              # once they cost less than 0.45 x the budget at half (held >= 30 frames, twice as
                              # long after each try at full size that did not fit, up to 900)
    render_budget: 0.5        # share of the camera frame period one overlay may cost (decode, draw, encode, publish;
                              # CPU time; also halved when the wall time exceeds a period) (read-only)
    # --- occlusion -------------------------------------------------------------------
    occlusion: all            # all = every received layer hides what is behind it (a depth pass over all of them
                              # each frame: with several multi-million-point layers prefer `drawn`); drawn = only
                              # the drawn layers; none = each drawn layer hides only its own far points
    occlusion_rel: 0.02       # a point is hidden when Z > Z_occluder * (1 + occlusion_rel) + occlusion_abs_m
    occlusion_abs_m: 0.05     # [m]
    near_m: 0.1               # depth range drawn [m]
    far_m: 1000.0
    # --- template edges --------------------------------------------------------------
    edge_width_px: 2          # line width [px]
    edge_step_m: 0.1          # edges are tested for occlusion in pieces of this length [m]
    # --- trust -------------------------------------------------------------------------
    max_position_std_m: 0.0   # hide the map when the pose's position std (covariance) exceeds this [m]; 0 = off
    # --- field view (issue 22): drawn on each frame with that frame's own pose -------------
    guide.enabled: true       # guide ghost: the template's edges at its initial pose, while the pose source is not EDGE
    guide.hint: true          # while the source is VIO, the way back in words: "move 2.0 m left, turn 10° right"
    guide.template: ""        # template.json (or its directory) of the ghost and the initial pose; "" = no ghost
                              # (read-only)
    view.max_queries: 3       # tapped points of rock/view/query kept anchored on the rock, with their labels
    snapshot.directory: snapshots  # rock/overlay/snapshot writes overlay_<stamp>.png + .json here (relative: the cwd)
    # --- output -------------------------------------------------------------------------
    jpeg_quality: 80          # rock/overlay/image/compressed, 1..100
    publish_compressed: true
    # --- stamp matching (read-only: set at start-up) -------------------------------------
    max_wait_s: 0.5           # longest a frame waits for its pose; then it is published plain with a banner [s]
    reorder_wait_s: 0.03      # once a newer frame is matched, an older one waits this long for its pose [s]
                              # (it holds back every newer frame meanwhile: keep it about one frame period)
    max_frames: 30            # frames buffered while waiting for poses
    image_transport: raw      # camera frames from camera/image_raw (raw) or camera/image_raw/compressed (compressed:
                              # decoded here; the replay graph's choice, its bag holds JPEG frames)
    layer_wait_s: 5.0         # at start-up, wait this long for the enabled layers and their merged occluder
                              # before taking camera frames [s]
