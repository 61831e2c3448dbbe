#!/usr/bin/env bash
# Regenerate the committed sample data in bags/ (see bags/README.md).
# Deterministic: the same seeds give the same site, survey and messages.
# Usage: bags/generate.sh            truth + survey + the three bags (~10-20 min on 2 busy cores)
#        bags/generate.sh sessions   keep bags/site and bags/survey, re-render the three bags
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(dirname "$here")"
rockar="$root/rockar"
py=python3
if [ -x "$root/.venv/bin/rockar" ]; then rockar="$root/.venv/bin/rockar"; py="$root/.venv/bin/python"; fi

SITE_SEED=7
SURVEY_SEED=7
# the true rock: a fracture network, 15 m x 12 m, joints at 0.6x the default spacings (README: "Size budget")
SITE_ARGS=(--set width_m=15 --set height_m=12 --set erosion_m=0.35 --spacing-scale 0.6
           --set point_spacing_m=0.07 --set texel_m=0.0175)
# the office's model of it: the survey error model's defaults, the dense cloud thinned to 5 cm for delivery
SURVEY_ARGS=(--set output_spacing_m=0.05)
QUALITY=65   # JPEG quality of camera/image_raw/compressed
start=$(date +%s)
cd "$root"   # relative paths end up in session.json

if [ "${1:-all}" != "sessions" ]; then
  rm -rf bags/site bags/survey
  "$rockar" sim dfn --seed "$SITE_SEED" --out bags/site "${SITE_ARGS[@]}"
  "$rockar" sim survey --truth bags/site --out bags/survey --seed "$SURVEY_SEED" "${SURVEY_ARGS[@]}"
  rm bags/survey/survey_truth.npz  # the simulator's per-point truth is no office product (and 1.9 MB)
fi

session() {  # name scenario seconds seed [extra args]
  local name=$1 scenario=$2 seconds=$3 seed=$4
  shift 4
  rm -rf "bags/${name:?}"
  # rendered from the truth (bags/site) through the field camera; ground truth in the survey's frame
  "$rockar" sim session --site bags/site --scenario "$scenario" --seconds "$seconds" --seed "$seed" \
    --field --model-frame bags/survey --compressed --quality "$QUALITY" --out "bags/$name" --quiet "$@"
}

session front     front      6.0  1
session look_away look_away 13.0  2
session low_light low_light  4.0  3 --lux 141

echo "generated in $(( $(date +%s) - start )) s"
for d in site survey front look_away low_light; do du -sh "bags/$d"; done
du -sh bags; echo "$(du -sb bags | cut -f1) bytes"
"$py" bags/describe.py
