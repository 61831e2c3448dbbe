# rockar prepare template: VGSI search and Pro-SP / CENTER / ALL template (paper §2.4).
# Every key is optional; missing keys take the defaults in rock_susceptibility/template/pipeline.py.
format_version: 1

# Design camera (the tablet): size [px] and K [px]; or camera_yaml: a camera_calibration_parsers YAML.
camera:
  width: 1280
  height: 720
  K: [[1050.0, 0.0, 639.5], [0.0, 1050.0, 359.5], [0.0, 0.0, 1.0]]
camera_yaml: null

# Tracking Initialization Rectangle: 4 slope-frame corners [m] (BL, BR, TR, TL), or null to derive it
# from the main slope plane, the observer's eye height and distance (paper hypotheses a and b).
tir:
  corners: null
  width_m: 12.0
  height_m: 4.0
  observer_height_m: 1.6
  observer_distance_m: 8.0
  center_xy: null        # [x, y] horizontal centre; null = the mesh's centre
  ground_z: null         # null = the lowest mesh point

# Dominant structural planes: point count on the evenly subsampled cloud (paper: 1500) and/or area [m^2].
dominant:
  min_points: 1500
  min_area_m2: null

# Mesh faces of a plane: centroid within dist_tol_m of the plane, normal within angle_tol_deg,
# and a cluster point within radius_m (the cluster's outline).
assign:
  dist_tol_m: 0.05
  angle_tol_deg: 12.0
  radius_m: 0.15
  grow_m: 0.4            # then grow each plane over smooth neighbour faces up to its creases (0 = off)
  grow_smooth_deg: 10.0  # max normal change between neighbours while growing [deg]
  max_hole_m2: 0.5       # then close holes up to this area inside a plane's faces (noisy SfM meshes; 0 = off)

# VGSI sweep along a horizontal path in front of the TIR (positions [m] from the midpoint, + = right).
vgsi:
  positions: 21          # ignored when step_m is set
  step_m: null
  path_length_m: null    # null = the TIR width
  render_scale: 0.5      # render at this fraction of the design resolution
  canny_low: 40
  canny_high: 110
  blur_px: 3
  support_px: 2.0        # edge support radius [px at design resolution]
  crease_deg: 20.0       # criterion 3: normal change that makes a boundary sharp [deg]
  laplace_mm: 12.0       # criterion 3: depth jump that makes a boundary sharp [mm]
  max_view_angle_deg: 75.0   # criterion 2: planes seen more obliquely are grazing
  min_plane_frac: 0.003  # a plane must cover this share of the image
  min_support: 0.5       # share of supported, sharp boundary for a prominent plane
  min_boundary_frac: 0.2   # ... and that boundary at least this share of (width + height) long
  obs_exponent: 0.5      # score = paper score x (obs_lambda_min_img / obs_lambda_iso)^obs_exponent: the weakest
                         # image-plane direction (sideways, up-down, roll) of the prominent outlines' pose
                         # information against evenly spread edges (0 = all parallel: the motion along them is
                         # unobservable); 0.5 scales like 1/sigma of that direction (not fitted); 0 = paper score
  sun_dir: null          # direction towards the sun (slope frame); null = renderer default
  init_pose: null        # a predefined initial pose (4x4 T_slope_camera): score only that view instead of the
                         # path (`rockar prepare template --init-pose FILE` sets it from a file)

# Pro-SP contour extraction.
prosp:
  min_edge_angle_deg: 20.0   # outside face must turn away from the plane by this much [deg]
  simplify_tol_m: 0.01       # Douglas-Peucker tolerance [m], at least ...
  simplify_step_frac: 0.3    # ... this share of the contour's median edge (a coarse mesh zigzags) ...
  simplify_max_m: 0.05       # ... and at most this [m]; each piece is then its least-squares line
  min_polyline_m: 0.15       # drop shorter contour pieces [m]
  majority_window: 5
  snap_to_crease: true       # move contour vertices onto the crease line (plane ∩ outside faces)
  snap_max_m: 0.03           # ... by at most this much [m]; corners are not moved
  snap_plane_max_m: 0.10     # onto the line of two structural planes where the outside faces are one [m]
  min_segment_support: 0.5   # keep segments with this share of Canny support in the chosen view (0 = all)

# ALL / CENTER baselines (paper §3.1): Laplace threshold [mm], normal threshold (crease angle) [deg].
baseline:
  laplace_mm: 12.0
  normal_threshold_deg: 30.0
  center_fraction: 0.5
  simplify_tol_m: 0.01
  # both tests read face normals denoised at the mesh's resolution (bilateral normal filter): a surveyed mesh's
  # triangles scatter by about 8 deg on a flat face, so the per-triangle test marks noise (issue 29 §3)
  normal_filter_edges: 3.0       # filter radius in median mesh edges (0 = the two adjacent triangles alone)
  normal_filter_sigma_deg: 15.0  # normals differing by more than about this are kept apart (creases stay sharp)
  normal_filter_iterations: 2

report:
  enabled: true
  images: true
