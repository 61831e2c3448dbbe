# Defaults of `rockar prepare susceptibility` (mirrors cli_susceptibility.DEFAULTS; a test keeps them equal).
# Paper §2.5: tolerance t = 20°, no friction angle; the index is the project's formulation (docs/susceptibility.md).
format_version: 1
normals:
  k: 30                    # neighbours of the local-plane PCA (discontinuity stage default)
  eta_max: 0.2
  mode: segment            # segment: facet-scale normals (kinematics.segment_normals); local: per-point k-NN (paper)
  use_file_normals: false  # true: take the cloud's own outward normals instead of estimating them
kinematics:
  tolerance_deg: 20.0      # dip-direction tolerance t [deg] (lateral limit)
  planar_tolerance_deg: null
  wedge_tolerance_deg: null
  toppling_tolerance_deg: null
  friction_deg: null       # null = the paper (no friction test); e.g. 30 adds β > φ and Goodman–Bray toppling
  min_sliding_plunge_deg: 5.0  # without friction_deg: planar needs set dip, wedge needs axis plunge >= this [deg] (issue 29)
susceptibility:
  spacing_ref_m: 1.0       # F_S = s_ref / (s_ref + spacing)
  persistence_ref_m: 3.0   # F_P = persistence / (persistence + p_ref)
  combine: prob_or         # prob_or: 1 − Π(1 − s_k); max
  weights: {spacing: 1.0, persistence: 1.0, incidence: 1.0, slope_angle: 1.0, wedge_angle: 1.0}
sets: null                 # list of set ids to analyse (null = all)
set_cone_deg: 30.0         # joint-set cloud: nearest set pole within this cone
area_k: 8                  # point area π r_k² / k from the k-th neighbour distance
chunk: 131072              # points per vectorised chunk (bounds memory)
figures: true
