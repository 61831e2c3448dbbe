# Defaults of `rockar prepare discontinuities` (rock_susceptibility.discontinuities.DiscontinuityConfig).
# DSE method (Riquelme et al. 2014; paper §2.2); numbers from ../shared/DESIGN.md §4 unless noted.
# Every key is optional; unknown keys are an error. Lengths in metres, angles in degrees.
discontinuities:
  # --- input ---
  subsample_m: 0.02            # even-spacing subsample before analysis [m] (paper §2.4: subsampled to one minimal point distance so point
                               # counts measure area, and k = 30 neighbours span a fixed scale); null = off
  subsample_method: min_distance  # min_distance (greedy, CloudCompare "spatial") | voxel
  subsample_only_denser: true  # subsample only clouds whose median point spacing is below subsample_m
  # --- (i) local planes ---
  k: 30                        # neighbours of the k-NN PCA per point (DSE 30)
  eta_max: 0.2                 # coplanarity tolerance, eta = l3/(l1+l2+l3) <= eta_max (DSE 0.2)
  outward_hint: null           # [x, y, z] pointing out of the rock (e.g. towards the survey viewpoint); null = smallest principal axis with z >= 0
  coarse_radius_m: null        # radius of the large-scale surface that signs the normals outward [m]; null = max(1 m, 8 % of the bbox diagonal)
  # --- (ii) stereonet and sets ---
  kde_kappa: 400.0             # axial Fisher kernel concentration on the sphere (bandwidth ~ 1/sqrt(kappa) rad = 2.9 deg); wraps across the primitive circle
  kde_grid_points: 12000       # nodes of the lower-hemisphere evaluation grid (~1.2 deg; DSE uses a 64x64 planar grid)
  min_separation_deg: 15.0     # joint sets at least this far apart. DSE uses 30; real and synthetic sets 20-30 deg apart (a sub-vertical set
                               # and an into-slope set) would merge at 30, and the spherical KDE resolves 15 deg at this bandwidth.
                               # Automatic mode keeps it after the mixture fit too: two set axes the fit left closer are one set
                               # (the two halves of a sub-vertical set across the primitive circle), axis = both halves' mean
  max_sets: 10                 # at most this many sets (DSE 10)
  min_share: 0.005             # automatic mode: drop sets holding less than this fraction of the (flattest half of the) coplanar points
  cone_deg: 30.0               # a point joins the nearest set within this angle, else none (DSE 30)
  refine_cone_deg: 10.0        # cone of the mean-shift refinement of each density mode
  orientation_eta_quantile: 0.5  # set detection and mean orientations use the flattest half of the coplanar points (lowest eta)
  mixture_kappa: 200.0         # set means: EM of an axial von Mises-Fisher mixture (fixed kappa) + uniform background, started at the modes
  slope_face: true             # report the pole cluster of the main slope face (mode within slope_face_max_deg of the cloud's
                               # outward principal axis) apart from the joint sets (DSE users often list it as J1)
  slope_face_max_deg: 8.0
  slope_exclusion_deg: 5.0     # modes this close to the slope face are part of it
  slope_face_set_test: true    # automatic mode: the slope-face mode is a candidate set like any other; with structural support (the
                               # set validation below) it is a joint set flagged forms_slope_face (the face is made of its planes,
                               # the paper's J1), without it is the slope face apart (a rough face that is no set); false = always apart
  slope_face_single_plane_share: 0.8  # ... also a set (forms_slope_face, spacing unknown) when the face is one flat plane: its largest
                               # plane holds this share of its plane points, with an own-plane rms <= 1.5 x the median of the sets' planes
  n_sets: null                 # semi-automatic: keep exactly the n strongest peaks
  seeds: null                  # semi-automatic: [[dip, dip_direction], ...] approximate set orientations, refined by mean shift
  # --- (iii) structural planes ---
  dbscan_eps_m: null           # DBSCAN radius [m]; null = mean + dbscan_eps_n_std * std of the dbscan_eps_k-th neighbour distance (DSE)
  dbscan_eps_k: 4
  dbscan_eps_n_std: 2.0
  dbscan_min_pts: 4            # DSE minPts
  dbscan_normal_scale: 3.0     # scale of the along-normal coordinate in DBSCAN (1 = plain 3-D like DSE; 3 splits parallel steps of one set)
  min_cluster_points: 10       # clusters smaller than this are noise
  merge_k: 2.0                 # merge co-planar clusters when |Di - Dj| / (si + sj) <= merge_k (DSE 2)
  merge_gap_m: null            # also require the clusters to come within this in-plane distance [m] ...
  merge_gap_eps: 6.0           # ... or within this multiple of the DBSCAN eps (used when merge_gap_m is null); both null = DSE
                               # (co-planar anywhere: on rough clouds distant facets merge into one "plane")
  chain_split_k: 2.5           # cut DBSCAN clusters that chain planes of one set where they meet: a cluster whose RANSAC plane (threshold
                               # = this x the set's plane noise, the median own-plane rms of its clusters) holds < 90 % of it is split into
                               # the inliers' and the rest's connected parts (3 levels); 0/null = off (issue 29: three J1 planes 5-14 deg
                               # apart were one 49 k-point "plane" on a fracture-network site)
  chain_split_parts: true      # ... and a cluster whose RANSAC plane holds >= 90 % still loses the connected parts of >= spacing_min_points
                               # points off that plane (a small plane chained to a large one; issue 29q: a 1.4 k-point plane inside a
                               # 21.8 k-point one, 0.3 m from it, on the chain's seed 9)
  plane_merge_rms_ratio: 1.5   # co-planar clusters merge only when their union fits one plane with an rms <= this x their pooled own-plane rms
                               # (set validation still judges the set-axis merge); 0/null = DSE. experimental.merge_rms_ratio, when set,
                               # overrides it. Both on: orientation errors > 2 deg on the fracture-network sites 4 of 45 sets -> 0
  plane_merge_each: true       # ... and each of the two clusters' rms about the union's plane must pass the same bound (the union's rms is
                               # the larger cluster's: a small plane 10 cm off a large one passes on the union alone)
  # --- dominant planes and statistics ---
  dominant_min_points: 1500    # dominant structural plane: at least this many points (paper §2.4 / DESIGN §4)
  dominant_min_area_m2: null   # ... or at least this area [m^2]; null = points only
  spacing_min_points: 100      # planes used for spacing statistics need this many points
  spacing_mode: scanline       # spacing_m reports: scanline (mean gap between the distinct planes, each extended with its own normal to a
                               # line along the set axis, ISRM) | full (median gap of the centroid offsets, planes fully persistent) |
                               # nonpersistent (overlapping planes only)
  spacing_coplanar_m: 0.05     # full / nonpersistent: offset gaps below this are one plane split by DBSCAN; scanline: the base of the [m]
                               # co-planarity tolerance below (every gap between distinct surfaces counts)
  spacing_coplanar_deg: 2.0    # scanline: two planes are one surface when each centroid is within spacing_coplanar_m + L tan(this) of the
                               # other's plane (L = distance between the centroids) [deg]
  spacing_window_k: 3.0        # scanline: planes more than this x the set's own angular spread (point-weighted rms angle of its planes
                               # to the axis) off the axis are left out: tilted far past their set's scatter (edge fragments,
                               # misassigned patches), they land anywhere on the line; 0 = only set_parallel_window_deg
  spacing_window_min_deg: 10.0 # ... but a plane within this of the axis always counts (a tight set keeps its real planes) [deg]
  spacing_strip_width_k: 2.0   # scanline: a plane narrower than this x the normal neighbourhood radius (k-th neighbour distance) and
  spacing_strip_max_deg: 10.0  # ... more than this off the set axis [deg] is an edge strip (a rounded crease), not a joint: left out
                               # (count: spacing_edge_strips); 0 = keep them. Also left out, always: planes nearer another set's axis than
                               # their own (spacing_other_set_planes). Surveyed DFN sites, 16 sites / 64 sets: 56 within 15 % of the
                               # visible planes' mean with the second rule alone, 59 with both (docs/validation/discontinuities.md)
  spacing_strip_plane_k: 1.0   # scanline: an edge strip whose long axis lies within this x the set's angular spread of the set's mean
                               # plane is a narrow exposure of one of its planes: it goes back on the line with the normal
                               # perpendicular to that axis nearest the set axis (count: spacing_narrow_planes); 0 = never
  spacing_crease_side_share: 0.25 # an edge strip fitted nearer another set's axis is still tested as a strip of this set (its normal is fixed
                               # only about its long axis), unless it lies within spacing_window_min_deg of that axis or runs between
                               # planes of two other sets: points of each within the normal neighbourhood of it, >= this x its points
                               # (issue 29s: on the chain sites the sides 0.37-3.2 x, stray contacts <= 0.17 x); 0 = drop every such strip
  # --- set validation (automatic mode): a density peak is a joint set only if a family of planes holds it;
  # rejected peaks are listed under rejected_sets in joint_sets.json with their figures and the reason ---
  spacing_strip_no_bridge: true # scanline grouping: a cluster narrower than spacing_strip_width_k x the normal neighbourhood radius may join a
                               # surface but not link two (a strip along the edge between two planes is within both tolerances; issue 29q:
                               # a 115-point strip chained two J1 planes 1.1 m apart into one position)
  set_min_effective_planes: 0.0    # (sum n)^2 / sum n^2 over its planes' point counts; 0 = off (a set forming the face has one big
                                   # plane and a few small ones: 1.2-1.5 on the fracture-network sites)
  # parallel family: of its planes (>= spacing_min_points points, normal within set_parallel_window_deg of the axis) the largest
  # group mutually parallel within set_parallel_cone_deg of one of them must hold >= set_min_parallel_planes planes, >= set_min_parallel_share
  # of them by number and >= set_min_parallel_point_share of their points (block-closing fractures, each oriented on its own, fail;
  # chosen on synthetic sites seeds 0-3 at 3 and 4 cm, where the feasible range was 0.33-0.37 / 0.20-0.36, checked on seeds 4-6)
  set_parallel_cone_deg: 20.0      # (5 before issue 29: the planes of one set scatter, Fisher K 300-400 gives ~6 deg plane to plane
                                   # and 2 planes of a set were 11 deg apart on a fracture-network site; = the window: planes near the axis)
  set_parallel_window_deg: 20.0
  set_min_parallel_planes: 2       # (5 before issue 29: a 10 x 8 m outcrop exposes 2-8 planes per set) distinct planes in the group (offsets along the normal > spacing_coplanar_m apart: the pieces of
                                   # one surface, e.g. a crest, count once); 0 = no minimum
  plane_exposure_k: 2.5            # a plane under spacing_min_points points counts for the family when its exposure reaches them:
                                   # its cluster grown over the free points (on no plane of spacing_min_points, outside the face
                                   # cluster) within this x the set's plane noise of its fitted plane, ring by ring within the set's
                                   # DBSCAN eps, if the cluster holds at least half of it; only counted (no point moves, the spacing
                                   # uses the clusters); 0 = its own points
  set_min_parallel_share: 0.35     # 0 = off
  set_min_parallel_point_share: 0.28  # 0 = off
  set_axis_from_planes: true       # a set's reported axis is the mean pole of its structural planes (principal axis of their normals,
                                   # weighted by points, planes within set_parallel_window_deg), not the density mode (the mode sits on
                                   # the largest plane; an outcrop shows few planes per set: up to 5 deg apart on the fracture-network sites)
  seed: 0                      # seed of every random subsample (plots, eps statistics)
  # --- experimental: off-by-default methods beyond DSE, measured on the synthetic sites (figures below) ---
  experimental:
    slope_face_shoulder_deg: 0.0 # look this far [deg] from the face for a face-parallel set that makes only a shoulder on the face's pole
                                 # cluster (density excess over its mirror image about the large-scale face direction = mode of the coarse
                                 # normals); 0 = off. Off by default: on the synthetic 3 cm sites (25) it finds the J1 of seeds 2 and 3, but
                                 # 2.6-3.5 deg too steep, and adds a slope-face "set" (68-70 deg dip) on seeds 2 and 5
    slope_face_shoulder_excess: 0.5  # a shoulder node counts when its excess over the mirror image is >= this share of its density
    merge_rms_ratio: null        # co-planar clusters merge only when their union fits one plane with an rms <= this x their pooled own-plane rms
                                 # (the set-axis test merges adjacent planes of one set a few degrees apart); 0/null = off (DSE)
    split_rms_ratio: null        # split DBSCAN clusters (>= spacing_min_points points) whose rms about their own plane exceeds this x
                                 # the set's median cluster rms into planar pieces (2-planes k-means + DBSCAN); 0/null = off (DSE)
    absorb_iterations: 0         # border completion: rounds in which points on no plane (and not on the slope face) within one DBSCAN
                                 # eps of a plane join it ... (planes lose a border band whose k-NN neighbourhoods cross the edge); 0 = off
    absorb_rms_k: 2.5            # ... when within this x the plane's rms residual of its fitted plane
                                 # (split / own-plane merge / border completion: on the synthetic 3 cm sites (25) dominant planes
                                 # 37 -> 43 vs 47 (seed 4), 61 -> 67 vs 84 (seed 1), 57 -> 62 vs 65 (seed 5); set validation judges
                                 # the planes without split / own-plane merge). Off by default: with 2.0 / 1.5 / 1 the committed
                                 # demo site (bags/site) keeps 7 dominant planes instead of 9 and its tracking template 10 edges
                                 # instead of 51, and the edge tracker no longer holds the demo session
