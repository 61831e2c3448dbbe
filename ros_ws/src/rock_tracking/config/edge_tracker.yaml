# Defaults of the edge_tracker node (rock_tracking/nodes/edge_tracker.py), units in brackets.
# Every core parameter mirrors rock_tracking.tracker.TrackerConfig (same name, same default);
# ranges are enforced at start-up and on `ros2 param set`.  References: ViSP vpMe defaults
# (sample step 10 px, Tukey M-estimator, Gauss-Newton), VisionLib / the paper (init inlier
# ratio 0.6 above the tracking one), DESIGN.md section 4.
edge_tracker:
  ros__parameters:
    # --- node ---
    template_path: ""              # template.json (or its directory) from `rockar prepare template`; read-only
    debug_image: true              # publish rock/edge/debug_image (sites coloured by state, guide view)
    debug_rate_hz: 5.0             # max debug image rate [Hz]
    queue_frames: 0                # frames kept while busy: 0 = only the newest (live); N = track every frame (replay)
    reliable_input: false          # camera subscription reliable (with queue_frames: a replay tracks every frame); needs a reliable publisher
    prediction_max_age_s: 0.5      # ignore rock/vio/predicted_pose older than this vs the image stamp [s]
    # --- moving edges (paper eq. 1: sites x_i searched along the normal of L(q)) ---
    sample_step_px: 10.0           # site spacing along projected edges [px at each pyramid level; coarse levels >= 3 px]
    search_range_px: 6             # search half-length along the edge normal while TRACKING [px]
    init_search_range_px: 10       # search half-length while WAITING_FOR_INIT / LOST [px]
    pyramid_levels: 2              # pyramid levels while tracking (1 = full resolution only)
    init_pyramid_levels: 4         # pyramid levels while initialising / re-acquiring
    min_level_width_px: 120        # never use a pyramid level narrower than this [px]
    contrast_threshold: 4.0        # min |gradient . normal| of an edge [grey levels / px] ("Laplace threshold")
    contrast_reference_std: 25.0   # the threshold scales with frame std / this (automatic gain; 0 = absolute)
    contrast_floor: 1.0            # lowest effective contrast threshold [grey levels / px]
    normal_threshold_deg: 20.0     # max angle between gradient and projected edge normal [deg] ("Normal threshold")
    peak_nearest_ratio: 1.0        # 1 = strongest candidate (ViSP); < 1: nearest among those >= ratio x strongest
    line_pair_px: 6.0              # opposite-polarity peaks <= this apart form a thin line (joint trace): use the midpoint [px, full res; halved per pyramid level]
    line_pair_ratio: 0.5           # the weaker peak of a line pair must be >= this fraction of the stronger
    line_pair_polarity: dark       # dark: only dark lines (joint traces) pair; any: bright ridges too
    blur_sigma_px: 0.0             # Gaussian pre-smoothing of the full-resolution image [px] (0 = off)
    max_sites_per_edge: 200        # cap on sites sampled along one edge
    # --- robust pose (paper eq. 1-2: Gauss-Newton on se(3), Tukey IRLS, C = 4.6851 sigma, sigma = 1.4826 MAD) ---
    refine_passes: 0               # extra full-resolution search + fit passes from the refined pose
    refine_range_px: 3             # search half-length of those passes [px]
    max_iterations: 10             # Gauss-Newton iterations per pyramid level
    sigma_min_px: 0.5              # floor of the Tukey scale [px]
    inlier_max_px: 2.0             # a matched site with a larger residual after the fit is an OUTLIER [px]
    outlier_weight: 0.5            # a matched site with a smaller Tukey weight after the fit is an OUTLIER
    min_sites: 20                  # fewer visible sites = no usable measurement (inlier ratio 0)
    use_occlusion: true            # depth-test sites against the template patches (when the template has them)
    motion_model: none             # none | constant_velocity : pose prior while TRACKING
    # --- states (paper 3.1: inlier ratio = matched share of the projected model edge sites) ---
    init_inlier_ratio: 0.6         # WAITING_FOR_INIT/LOST -> TRACKING when >= this for init_frames frames
    init_frames: 3                 # N consecutive good frames to initialise
    tracking_inlier_ratio: 0.5     # TRACKING -> LOST when below this for lost_frames frames
    lost_frames: 3                 # consecutive low frames before LOST
    max_jump_m: 0.5                # implausible camera translation between tracked frames [m] -> LOST
    max_jump_deg: 10.0             # implausible camera rotation between tracked frames [deg] -> LOST
    init_max_deviation_m: 1.0      # an initialising estimate further than this from its anchor is reset [m]
    init_max_deviation_deg: 15.0   # the same for rotation [deg]
    reset_after_frames: 30         # frames without initialising before falling back to the predefined pose
