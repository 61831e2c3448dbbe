#!/usr/bin/env bash
# Regenerate the committed sample data in bags/ (see bags/README.md).
# Deterministic: the same seeds give the same site and the same messages.
# Usage: bags/generate.sh            site + the three bags (~3-6 min on 2 busy cores)
#        bags/generate.sh sessions   keep bags/site, re-render the three bags
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(dirname "$here")"
rockar="$root/rockar"
py=python3
if [ -x "$root/.venv/bin/rockar" ]; then rockar="$root/.venv/bin/rockar"; py="$root/.venv/bin/python"; fi

SITE_SEED=7
# a small site keeps bags/ under its size budget (README: "Size budget")
SITE_ARGS=(--set width_m=15 --set height_m=12 --set point_spacing_m=0.05 --set texel_m=0.0175)
QUALITY=70   # JPEG quality of camera/image_raw/compressed
start=$(date +%s)
cd "$root"   # relative paths end up in session.json

if [ "${1:-all}" != "sessions" ]; then
  rm -rf bags/site
  "$rockar" sim site --seed "$SITE_SEED" --out bags/site "${SITE_ARGS[@]}"
fi

session() {  # name scenario seconds seed [extra args]
  local name=$1 scenario=$2 seconds=$3 seed=$4
  shift 4
  rm -rf "bags/${name:?}"
  "$rockar" sim session --site bags/site --scenario "$scenario" --seconds "$seconds" --seed "$seed" \
    --compressed --quality "$QUALITY" --out "bags/$name" --quiet "$@"
}

session front     front      6.0  1
session look_away look_away 13.0  2
session low_light low_light  4.0  3 --lux 150

echo "generated in $(( $(date +%s) - start )) s"
for d in site front look_away low_light; do du -sh "bags/$d"; done
du -sh bags; echo "$(du -sb bags | cut -f1) bytes"
"$py" bags/describe.py
