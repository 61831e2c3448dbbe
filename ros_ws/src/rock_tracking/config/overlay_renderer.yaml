# GENERATED from the parameter schema in rock_tracking.nodes.overlay_renderer -- do not edit by hand.
# Regenerate: python -m rock_msgs_py.params --write   (tables: docs/PARAMETERS.md)
# Overlay renderer: the susceptibility map drawn over each camera frame at its pose (paper section 2.6).
overlay_renderer:
  ros__parameters:
    # --- node ---
    jpeg_quality: 80  # JPEG quality of the compressed overlay; [1, 100]
    adaptive_detail: true  # dynamic resolution: while a frame costs the node more than render_budget of the camera period (a busy CPU), splat the map on a raster half as wide, so the overlay keeps up instead of falling behind
    render_budget: 0.5  # share of the camera frame period one overlay may cost (decode, draw, encode, publish; CPU time) before adaptive_detail halves the map raster (also halved when the renderer falls behind the camera: frames taking more than a period of wall time with a backlog of frames that lasts) (read-only); [0.05, 1.0]
    publish_compressed: true  # also publish the JPEG overlay
    max_wait_s: 0.5  # longest a frame waits for its pose before it is shown plain [s] (read-only); [0.0, 10.0]
    reorder_wait_s: 0.03  # wait for an older frame's pose once a newer frame is matched (poses come in stamp order from one publisher: a gap means the pose pipeline skipped that frame; this only absorbs reordering) [s] (read-only); [0.0, 10.0]
    max_frames: 30  # frames buffered while waiting for poses (read-only); [1, 1000]
    max_frame_age_s: 0.25  # a camera frame that waited longer than this in the node's subscription queue (from its receipt by the middleware to its callback: the renderer fell behind the camera) is not drawn but counted under frames_stale, so the overlay stays live instead of working through a backlog of old frames; 0 = draw every frame however late [s] (read-only); [0.0, 10.0]
    image_transport: raw  # camera frames from camera/image_raw (raw, sensor_msgs/Image) or camera/image_raw/compressed (compressed, sensor_msgs/CompressedImage, decoded by the node) (read-only); raw | compressed
    layer_wait_s: 0.0  # at start-up, wait up to this long for the enabled map layers to be indexed before taking camera frames; 0 = take them after the warm-up (the layers are indexed in a worker thread, never in the frames' way: the first frames of a (re)start are shown plain, with a note, until the map is in) [s] (read-only); [0.0, 600.0]
    # --- field view ---
    guide.enabled: true  # draw the guide ghost (template edges at the initial pose) while the pose source is not EDGE
    guide.hint: true  # while the pose source is VIO, say the way to the initial pose ('move 2.0 m left')
    guide.template: ''  # template.json (or its directory) whose edges and T_slope_camera_init make the guide ghost; '' = none (read-only)
    view.max_queries: 3  # tapped points (rock/view/query) kept anchored on the rock; [0, 50]
    snapshot.directory: snapshots  # where rock/overlay/snapshot writes PNG + JSON (relative: the cwd)
    # --- drawing (runtime-changeable) ---
    layers: [planar]  # layers drawn, in order (any of joint_sets, planar, wedge, toppling, template_edges)
    alpha: 0.6  # map opacity over the image, 0 (invisible) .. 1 (opaque); [0.0, 1.0]
    point_size_m: 0.0  # splat diameter on the rock; 0 = auto_size_factor x the layer's point spacing [m]; [0.0, 100.0]
    auto_size_factor: 1.6  # splat diameter / median point spacing when point_size_m is 0; [0.1, 20.0]
    min_point_px: 1.0  # smallest splat diameter [px]; [0.5, 256.0]
    max_point_px: 24.0  # largest splat diameter [px]; [0.5, 256.0]
    lod_px: 1.5  # draw a uniform share of a layer's points, with wider splats, where they are denser than this on the image; 0 = every point [px]; [0.0, 64.0]
    reuse_px: 0.25  # re-use the last frame's map raster (only the blend is redone) while the map moved at most this on it since it was splatted (a camera held still); 0 = splat every frame [px]; [0.0, 4.0]
    threshold: 0.05  # susceptibility below this is not drawn (still occludes) [index]
    value_min: 0.0  # susceptibility at the bottom of the colour map [index]
    value_max: 1.0  # susceptibility at the top of the colour map [index]
    colormap: turbo  # matplotlib colour map of the susceptibility layers (turbo, viridis, inferno, RdYlGn_r, ...)
    occlusion: all  # what hides map points: all loaded layers, the drawn ones, or none; all | drawn | none
    occlusion_rel: 0.02  # relative depth slack of the occlusion test; [0.0, 1.0]
    occlusion_abs_m: 0.05  # absolute depth slack of the occlusion test [m]; [0.0, 100.0]
    edge_width_px: 2  # template edge line width [px]; [1, 32]
    edge_step_m: 0.1  # template edges are tested for occlusion in pieces of this length [m]; [0.001, 100.0]
    legend: true  # draw the legend (colour bar, layer names, J1..Jn)
    status_line: true  # draw the pose status line
    max_position_std_m: 0.0  # hide the map when the pose position std (from the covariance) exceeds this; 0 = off [m]; [0.0, 1000.0]
    near_m: 0.1  # nearest depth drawn [m]; [0.001, 1000.0]
    far_m: 1000.0  # farthest depth drawn [m]; [0.01, 100000.0]
    map_max_width_px: 640  # map layers are splatted on a raster at most this wide (the camera scaled down, same field of view) and upsampled to the image (nearest neighbour); 0 = the camera's own size [px]; [0, 16384]
