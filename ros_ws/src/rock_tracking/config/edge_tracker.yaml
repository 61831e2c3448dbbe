# GENERATED from the parameter schema in rock_tracking.nodes.edge_tracker -- do not edit by hand.
# Regenerate: python -m rock_msgs_py.params --write   (tables: docs/PARAMETERS.md)
# Model-based edge tracker: the camera pose from the template's edges (paper section 2.3).
edge_tracker:
  ros__parameters:
    # --- node ---
    template_path: ''  # template.json (or its directory) to track (read-only)
    debug_image: true  # publish rock/edge/debug_image
    debug_rate_hz: 5.0  # max rate of the debug image [Hz]; [0.1, 60.0]
    queue_frames: 0  # frames kept while the worker is busy: 0 = only the newest (live); N = track every frame in order (replay) (read-only); [0, 1000]
    reliable_input: false  # subscribe to the camera reliable (depth max(queue_frames, 10)): with queue_frames, a replay tracks every frame even when the machine is busy; needs a reliable publisher (rockar play's default, camera_imu_ingest), a best-effort camera driver would not match (read-only)
    prediction_max_age_s: 0.5  # ignore predicted poses older than this vs the image stamp [s]; [0.0, 10.0]
    # --- tracker ---
    sample_step_px: 7.0  # spacing of moving-edge sites along projected edges, at each pyramid level [px]; [2.0, 100.0]
    search_range_px: 6  # moving-edge search half-length along the edge normal while tracking [px]; [1, 50]
    init_search_range_px: 10  # search half-length while waiting for init / re-acquiring [px]; [1, 50]
    pyramid_levels: 2  # image pyramid levels while tracking (1 = full resolution only); [1, 6]
    init_pyramid_levels: 4  # image pyramid levels while waiting for init / re-acquiring; [1, 6]
    min_level_width_px: 120  # coarser pyramid levels than this width are not used [px]; [16, 10000]
    contrast_threshold: 4.0  # minimum |gradient . normal| of an edge (VisionLib Laplace threshold) for an image of contrast_reference_std [grey levels/px]; [0.0, 255.0]
    contrast_reference_std: 25.0  # image grey-level std at which contrast_threshold applies; the threshold scales with the frame's std (an automatic gain; 0 = absolute threshold) [grey levels]; [0.0, 128.0]
    contrast_floor: 1.0  # lowest effective contrast threshold after scaling [grey levels/px]; [0.0, 255.0]
    normal_threshold_deg: 20.0  # max angle between image gradient and projected edge normal [deg]; [1.0, 90.0]
    peak_nearest_ratio: 0.5  # take the candidate nearest the predicted edge among those >= this fraction of the strongest (1 = strongest only, ViSP's rule; below 1 a cast shadow or a stronger neighbour edge pulls less); [0.05, 1.0]
    experimental.acquisition_nearest_ratio: 0.0  # peak_nearest_ratio of the acquisition stages (waiting for init, lost) on the coarser pyramid levels (0 = peak_nearest_ratio; 1 = the strongest candidate, independent of the anchor pose the search starts from: it fixed the tracker bench's failing init trial but lost 3 of 15 CENTER inits on the chain); [0.0, 1.0]
    acquisition_hypotheses: 3  # hypotheses per site on the acquisition's coarser pyramid levels (waiting for init, lost): the chosen candidate and the next strongest local maxima of |g.n| (>= peak_nearest_ratio of the strongest); at every IRLS iteration each site takes the one nearest the model line at the current pose (1 = off); [1, 4]
    acquisition_hypothesis_iterations: 30  # IRLS iterations of a stage with several hypotheses per site (the re-association converges in more iterations than a fit with fixed points); [1, 100]
    line_pair_px: 6.0  # max distance of an opposite-polarity gradient peak that makes a thin line: the site goes to the pair's midpoint (full resolution; halved per pyramid level; 0 = off) [px]; [0.0, 10.0]
    line_pair_ratio: 0.5  # the paired peak must be at least this fraction of the strongest; [0.0, 1.0]
    line_pair_contrast: log  # how line_pair_ratio compares a line's two peaks: log (|g.n| over the mean grey level either side of the peak, the log-intensity gradient: a dark trace between a lit and a shaded face has two flanks of similar log-contrast but unequal grey-level steps) or grey (grey levels / px); log | grey
    peak_climb: true  # move the chosen search sample uphill to its gradient peak before the sub-pixel parabola (off: the parabola of a sample on a peak's flank sits at its +-0.5 px clamp, half a pixel from the prediction)
    experimental.acquisition_plain_search: false  # the acquisition stages (waiting for init, lost) search without the climb and with grey-level line pairs (the rule init_inlier_ratio was set with)
    line_pair_polarity: dark  # which thin lines pair: dark (joint traces; a bright ridge between two edges is left alone) or any; dark | any
    experimental.blur_sigma_px: 0.0  # Gaussian smoothing of the full-resolution image before differentiation (0 = off) [px]; [0.0, 5.0]
    experimental.refine_passes: 0  # extra full-resolution search + fit passes from the refined pose; [0, 5]
    experimental.refine_range_px: 3  # search half-length of the refine passes [px]; [1, 50]
    max_iterations: 10  # Gauss-Newton iterations per pyramid level; [1, 100]
    sigma_min_px: 0.5  # floor of the Tukey scale sigma = 1.4826 MAD [px]; [0.01, 10.0]
    inlier_max_px: 2.0  # a matched site with a larger residual after the fit is an OUTLIER [px]; [0.1, 20.0]
    outlier_weight: 0.5  # a matched site with a smaller Tukey weight after the fit is an OUTLIER; [0.0, 1.0]
    min_sites: 20  # fewer visible sites than this = no usable measurement (inlier ratio 0); [6, 100000]
    max_sites_per_edge: 200  # cap on sites sampled on one edge; [1, 10000]
    init_inlier_ratio: 0.6  # inlier ratio needed on init_frames consecutive frames to start TRACKING; [0.0, 1.0]
    init_frames: 3  # consecutive good frames (N) needed to initialise; [1, 1000]
    tracking_inlier_ratio: 0.5  # below this for lost_frames consecutive frames the tracker is LOST; [0.0, 1.0]
    lost_frames: 3  # consecutive low-quality frames before LOST; [1, 1000]
    max_jump_m: 0.5  # largest plausible camera translation between consecutive tracked frames [m]; [0.0, 100.0]
    max_jump_deg: 10.0  # largest plausible camera rotation between consecutive tracked frames [deg]; [0.0, 180.0]
    init_max_deviation_m: 1.0  # while initialising, an estimate further than this from its anchor pose is reset [m]; [0.0, 100.0]
    init_max_deviation_deg: 15.0  # the same for rotation [deg]; [0.0, 180.0]
    reset_after_frames: 30  # frames without initialising before the estimate is reset to the anchor pose; [1, 100000]
    use_occlusion: true  # depth-test sites against the template patches (when the template has them)
    experimental.motion_model: none  # pose prior while tracking: 'none' (last pose) or 'constant_velocity'; none | constant_velocity
