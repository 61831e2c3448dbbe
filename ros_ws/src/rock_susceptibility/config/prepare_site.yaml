# `rockar prepare all` on the committed survey (bags/survey/) of the synthetic rock (bags/site/, see bags/README.md).
# Relative paths are relative to this file.  Sections: the discontinuity stage's parameters
# (config/discontinuities.yaml, DiscontinuityConfig), overrides of config/susceptibility.yaml,
# and extra arguments for `rockar prepare template`.
format_version: 1
cloud: ../../../../bags/survey/cloud.ply  # the office's model (UAV survey), not the rock
mesh: ../../../../bags/survey/mesh.obj    # its Poisson mesh, textured from the flight photos
discontinuities:
  k: 30
  eta_max: 0.2
susceptibility:
  kinematics:
    tolerance_deg: 20.0     # paper: t = 20°
  figures: true
template:
  kind: pro_sp              # pro_sp | center | all
  config: template_site.yaml  # this site's dominance threshold (its cloud is 5 cm: see the file)
  # the site's camera, and its predefined initial pose (where the recorded sessions start)
  args: [--camera, ../../../../bags/site/camera.yaml, --init-pose, ../../../../bags/site/ground_truth.json]
