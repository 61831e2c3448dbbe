# Template settings of the committed synthetic site (bags/site), merged over config/template.yaml's defaults
# (rock_susceptibility.template.pipeline.DEFAULTS); `rockar prepare all` reads it through prepare_site.yaml.
format_version: 1
# The site's cloud has a 5 cm spacing, sparser than the discontinuity stage's 2 cm subsample, so it is
# analysed as it is, and 1500 points (the paper's threshold on its subsampled cloud) are 3.75 m^2 of rock.
# With 1500 the VGSI finds two prominent planes in the initial view (30 segments, 9.8 m of edges), and in
# one demo run the edge tracker held the look_away session on 22 % of its frames, at a 7.8 cm median error.
# With 800 (2 m^2): five planes (46 segments, 26 m), and 43-44 % of the frames at 2.4-2.5 cm, which is what
# the bag allows (the target is out of view for 6.3 of its 13 s).
dominant:
  min_points: 800
