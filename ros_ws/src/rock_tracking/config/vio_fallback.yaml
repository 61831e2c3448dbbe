# GENERATED from the parameter schema in rock_tracking.nodes.vio_fallback -- do not edit by hand.
# Regenerate: python -m rock_msgs_py.params --write   (tables: docs/PARAMETERS.md)
# VIO fallback and pose arbiter: the camera pose when the edge tracker has none.
vio_fallback:
  ros__parameters:
    # --- node ---
    edge_wait_s: 0.08  # wait this long for the edge status of a frame [s]; [0.0, 1.0]
    frontend_nice: 5  # in EDGE mode the front end (KLT, ray casts) runs after the pose is out, in a thread this much nicer (0 = in the worker itself): the tracker and the renderer get the CPU first (read-only); [0, 19]
    edge_frontend_max_hz: 10.0  # while the edge tracker holds the lock (EDGE mode), run the front end (KLT, landmarks) on at most this many frames per second; the other frames get their pose only and the features track across them (0 = every frame) [Hz] (read-only); [0.0, 1000.0]
    opencv_threads: 1  # OpenCV worker threads in this process (its KLT is parallel over the features); 1: on a 2-core tablet a pool of 2 costs about 25 % more CPU for the same tracks (measured, docs/bench/vio_profile.md), and the front end runs after the pose is out; 0 = OpenCV's default (all cores) (read-only); [0, 64]
    site_mesh_path: ''  # site mesh (slope frame) for ray-cast landmarks; '' = none (read-only)
    site_ground: false  # add the flat ground z = site_ground_z to the mesh (synthetic sites, whose mesh ends at the foot of the cliff) (read-only)
    site_ground_z: 0.0  # height of the flat ground in the slope frame [m] (read-only); [-1000.0, 1000.0]
    # --- calibration ---
    calibration_file: ''  # camera-IMU calibration file (rockar calibrate camera-imu; pkg:// allowed): overrides T_camera_imu, camera_time_offset_s and the IMU noise densities; '' = none (nominal mounting T_camera_imu, offset camera_time_offset_s) (read-only)
    T_camera_imu: [1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0]  # IMU -> camera_optical extrinsic, row-major 4x4; default the nominal mounting rear_camera_imu_as_screen (calibration value: calibration_file overrides it) [m] (read-only)
    camera_time_offset_s: 0.0  # image stamp minus exposure time on the IMU clock (calibration value; 0 = unknown) [s]; [-0.5, 0.5]
    calibrated: false  # T_camera_imu / camera_time_offset_s come from a calibration (set by calibration_file); false = the nominal mounting, reported in diagnostics and warned at start-up (read-only)
    gyro_noise_density: 0.00018  # gyro white noise density; default consumer-MEMS datasheet class x1.5 (rockar calibrate imu-noise) [rad/s/sqrt(Hz)]; [0.0, 0.1]
    gyro_bias_random_walk: 2.0e-05  # gyro bias random walk [rad/s^2/sqrt(Hz)]; [0.0, 0.1]
    accel_noise_density: 0.0027  # accelerometer white noise density; default consumer-MEMS datasheet class x1.5 (rockar calibrate imu-noise) [m/s^2/sqrt(Hz)]; [0.0, 1.0]
    accel_bias_random_walk: 0.0003  # accelerometer bias random walk [m/s^3/sqrt(Hz)]; [0.0, 1.0]
    # --- VIO and arbiter ---
    online_calibration: false  # refine the camera-IMU rotation, time offset and lever arm in the filter from the edge poses (OpenVINS-style states); priors: the online_* sigmas without a calibration, 0.5 deg / 2 ms / 5 mm with one
    online_rotation_sigma_deg: 10.0  # online calibration without a calibration: prior 1-sigma of the nominal mounting's rotation [deg]; [0.01, 30.0]
    online_time_offset_sigma_s: 0.05  # online calibration without a calibration: prior 1-sigma of the time offset [s]; [0.0001, 0.2]
    online_lever_arm_sigma_m: 0.08  # online calibration without a calibration: prior 1-sigma of the lever arm (IMU origin in the camera frame; the nominal mounting has none) [m]; [0.001, 0.5]
    calib_lever_arm_converged_sigma_m: 0.035  # online calibration: calib_converged also needs the lever arm's 1-sigma at or below this (0 = the rotation and time offset only); past calib_converged_max_lock_s of lock the lever arm is reported not observed instead [m]; [0.0, 0.5]
    calib_converged_max_lock_s: 45.0  # online calibration: lock time after which calib_converged no longer waits for the lever arm (the rotation and time offset must still have converged); the status then says the lever arm was not observed [s]; [1.0, 3600.0]
    imu_gap_s: 0.05  # an IMU gap longer than this is a dropout: constant-rate prediction, inflated noise [s]; [0.005, 1.0]
    frame_gap_factor: 1.8  # a frame interval above this x the nominal one is a frame drop; [1.1, 10.0]
    camera_rate_hz: 30.0  # nominal camera rate [Hz]; [1.0, 240.0]
    gyro_bias_init_sigma: 0.003  # prior 1-sigma of the gyro bias [rad/s]; [1e-06, 1.0]
    use_accelerometer: true  # integrate the accelerometer (else a damped constant-velocity model)
    gravity: 9.81  # gravity magnitude [m/s^2]; [9.7, 9.9]
    accel_bias_init_sigma: 0.05  # prior 1-sigma of the accelerometer bias [m/s^2]; [1e-05, 5.0]
    max_features: 160  # KLT features kept; [10, 2000]
    min_features: 90  # re-detect features below this count; [5, 2000]
    feature_quality: 0.005  # goodFeaturesToTrack qualityLevel; [1e-05, 0.5]
    feature_min_distance_px: 14.0  # min distance between features (at full resolution) [px]; [1.0, 200.0]
    klt_window_px: 21  # KLT window size (at processing resolution) [px]; [5, 61]
    klt_levels: 3  # KLT pyramid levels; [0, 6]
    fb_max_px: 1.0  # forward-backward KLT consistency limit (at processing resolution) [px]; [0.05, 10.0]
    process_scale: 0.5  # front end runs on the image scaled by this, when process_width_px is 0; [0.2, 1.0]
    process_width_px: 320  # front end runs on the image scaled to this width (never enlarged; 0 = use process_scale) [px]; [0, 8192]
    klt_reference: true  # refine each KLT track against the frame it was detected in (no frame-to-frame drift)
    klt_reference_max_px: 3.0  # largest correction of that refinement; beyond it the chained position is kept (at full resolution) [px]; [0.1, 20.0]
    klt_reference_width_px: 640  # the refinement runs on the image scaled to at most this width (never enlarged; 0 = full size) [px]; [0, 8192]
    klt_locked_reference_every: 1  # while the edge tracker holds the lock (the landmarks come from its pose), run the reference refinement on one front-end run in this many (1 = every run; VIO / NONE frames always run it); [1, 100]
    klt_locked_backward_every: 2  # while the edge tracker holds the lock, run the backward (forward-backward outlier) KLT on one front-end run in this many (1 = every run; VIO / NONE frames always run it); 2: no worse on the look-away A/B, ~10 % less CPU per locked frame (docs/bench/vio_profile.md); [1, 100]
    dark_mean_threshold: 20.0  # mean grey below this flags a DARK frame [grey levels]; [0.0, 255.0]
    low_texture_features: 25  # fewer tracked features than this flags LOW_TEXTURE; [0, 2000]
    fast_motion_rad_s: 2.0  # gyro rate above this flags FAST_MOTION [rad/s]; [0.1, 50.0]
    min_parallax_deg: 1.5  # triangulate a track once its rays differ by this [deg]; [0.1, 30.0]
    max_landmarks: 400  # landmarks kept; [10, 20000]
    pnp_min_landmarks: 12  # PnP needs this many landmarks in view; [6, 1000]
    pnp_reprojection_px: 2.5  # PnP RANSAC inlier threshold (at full resolution) [px]; [0.2, 50.0]
    pnp_iterations: 60  # PnP RANSAC iterations; [10, 10000]
    pixel_sigma_px: 1.0  # feature position 1-sigma (at full resolution) [px]; [0.05, 20.0]
    cast_max_sigma_m: 0.1  # with a site mesh: ray cast new features from the VIO pose while its position 1-sigma is below this [m]; [0.0, 10.0]
    window_size: 10  # with a site mesh, out of view: camera clones in the sliding window that new landmarks are anchored to (0 = off: ray-cast landmarks are fixed points; the look-away sessions of the benches use at most five); [0, 20]
    window_keyframe_fraction: 0.6  # sliding window: a new clone (and new ray-cast landmarks) when fewer than this fraction of the tracked features have a landmark; [0.0, 1.0]
    window_pixel_sigma_px: 15.0  # sliding window: a feature's 1-sigma in its reprojection update (in the camera's pixels; far above pixel_sigma_px since a KLT track's error is much the same from frame to frame and the frames are not independent) [px]; [0.05, 50.0]
    window_refine_calibration: false  # sliding window: with online calibration, its updates also refine the camera-IMU extrinsic and time offset (else they only consider them)
    window_recast: true  # sliding window: a marginalised clone's landmarks are dropped (and cast again from a newer clone) instead of kept as fixed points
    window_keyframe_min_frames: 5  # sliding window: at least this many frames between clones; [1, 1000]
    velocity_random_walk: 0.02  # extra velocity process noise (unmodelled motion) [m/s^2/sqrt(Hz)]; [0.0, 100.0]
    velocity_damping_s: 1.0  # without the accelerometer, velocity decays with this time constant [s]; [0.01, 100.0]
    rotation_meas_floor_deg: 0.05  # floor of a PnP rotation measurement 1-sigma [deg]; [0.0, 10.0]
    position_meas_floor_m: 0.005  # floor of a PnP position measurement 1-sigma [m]; [0.0, 10.0]
    edge_position_sigma_m: 0.03  # floor of an edge pose's position 1-sigma [m]; [0.0001, 10.0]
    edge_rotation_sigma_deg: 0.3  # floor of an edge pose's rotation 1-sigma [deg]; [0.001, 30.0]
    edge_gate_chi2: 22.5  # edge poses farther than this (Mahalanobis², 6 dof) from the VIO are rejected; [1.0, 1000000.0]
    edge_reject_max_frames: 15  # after this many rejected edge frames in a row the edge pose is accepted; [0, 10000]
    relock_max_sigma_m: 0.025  # a re-lock needs the edge tracker's own position 1-sigma below this (else the pose is not used) [m]; [0.0001, 100.0]
    loss_rollback_frames: 2  # at a loss the VIO undoes the last this many edge-pose updates (the target leaving the view), 0 = off; [0, 30]
    relock_max_sigma_deg: 0.25  # a re-lock needs the edge tracker's own rotation 1-sigma below this (else the pose is not used) [deg]; [0.001, 180.0]
    offset_decay_s: 0.5  # after a loss the output glides from the last edge pose onto the VIO estimate [s]; [0.01, 100.0]
    none_after_s: 12.0  # source becomes NONE this long after the last edge lock [s]; [0.1, 3600.0]
    max_position_sigma_m: 0.5  # source becomes NONE above this VIO position 1-sigma [m]; [0.001, 100.0]
    max_rotation_sigma_deg: 5.0  # source becomes NONE above this VIO rotation 1-sigma [deg]; [0.01, 180.0]
    seed: 0  # RNG seed (PnP RANSAC); [0, 2147483647]
