#!/usr/bin/env bash
# Build the workspace's tf2_msgs interface package (ros_ws/src/tf2_msgs) into a prefix, by default the venv.
#
#   scripts/build_tf2_msgs.sh [--prefix DIR] [--python PY] [--check]
#
# --check: only say whether the installed build is up to date (exit 0) or not (exit 1); builds nothing.
#
# tf2_msgs is not on PyPI; its Jazzy definitions are in ros_ws/src/tf2_msgs and the rosidl generators,
# ament_cmake and the typesupports are (scripts/tf2_msgs_build.lock).  colcon builds it like any ament_cmake
# interface package, installed merged into the prefix: the wheels' loader puts <prefix>/lib on
# LD_LIBRARY_PATH, <prefix>/lib/python3.X/site-packages is the venv's, and <prefix>/share/ament_index is where
# AMENT_PREFIX_PATH (= sys.prefix) looks.
#
# Idempotent and cached: the build directory (ros_ws/build/tf2_msgs_<prefix hash>/) is kept, and a stamp of every input
# (<prefix>/share/tf2_msgs/rockar-build.sha256) skips the build when nothing changed and the import works.
#
# Never fails the bootstrap: without cmake / a C and C++ compiler / make / the Python headers (and no root to
# apt-get them), or when the build fails, it says why, writes <prefix>/share/rockar/tf2_msgs.status and
# exits 0.  RockAR then runs without live TF: the nodes publish none, and recordings still carry /tf and
# /tf_static, written with rosbags' typestore (docs/tf.md, "Fallback").
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
prefix="$root/.venv"
py=""
check=0
while [ $# -gt 0 ]; do
  case "$1" in
    --prefix) prefix="$2"; shift 2 ;;
    --python) py="$2"; shift 2 ;;
    --check) check=1; shift ;;
    *) echo "usage: $0 [--prefix DIR] [--python PY] [--check]" >&2; exit 2 ;;
  esac
done
[ -n "$py" ] || py="$prefix/bin/python"
pkg="$root/ros_ws/src/tf2_msgs"
status_dir="$prefix/share/rockar"
say() { printf '[bootstrap] tf2_msgs: %s\n' "$*" >&2; }
fallback() {
  if works; then
    say "$* - keeping the tf2_msgs installed earlier"
    exit 0
  fi
  mkdir -p "$status_dir"
  printf 'unavailable: %s\n' "$*" > "$status_dir/tf2_msgs.status"
  say "NOT built ($*)."
  say "RockAR runs without live /tf; recordings still get /tf and /tf_static from the poses (docs/tf.md)."
  exit 0
}
works() { "$py" -c 'from tf2_msgs.msg import TFMessage; TFMessage()' >/dev/null 2>&1; }

want=$(cd "$pkg" && cat CMakeLists.txt package.xml msg/*.msg srv/*.srv action/*.action \
  "$root/scripts/tf2_msgs_build.lock" "$root/scripts/build_tf2_msgs.sh" | sha256sum | cut -d' ' -f1)
want="$want $("$py" -c 'import sys; print(sys.version.split()[0])' 2>/dev/null || echo none)"
stamp="$prefix/share/tf2_msgs/rockar-build.sha256"
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ] && works; then
  say "up to date"
  exit 0
fi
if [ "$check" = 1 ]; then
  say "not built, or its inputs changed since (run the bootstrap)"
  exit 1
fi

# --- tools: cmake, make, C and C++ compilers, the Python headers -----------------------------------------
missing=()
for tool in cmake make; do command -v "$tool" >/dev/null 2>&1 || missing+=("$tool"); done
command -v cc >/dev/null 2>&1 || command -v gcc >/dev/null 2>&1 || missing+=("gcc")
command -v c++ >/dev/null 2>&1 || command -v g++ >/dev/null 2>&1 || missing+=("g++")
pyinc=$("$py" -c 'import sysconfig; print(sysconfig.get_paths()["include"])' 2>/dev/null || echo /nonexistent)
[ -f "$pyinc/Python.h" ] || missing+=("python3-dev")
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 && [ -z "${ROCKAR_NO_APT:-}" ]; then
    say "installing ${missing[*]} (apt-get)"
    (apt-get install -y -qq "${missing[@]}" >/dev/null 2>&1 \
      || { apt-get update -qq >/dev/null 2>&1 && apt-get install -y -qq "${missing[@]}" >/dev/null 2>&1; }) \
      || fallback "apt-get install ${missing[*]} failed"
  else
    fallback "missing ${missing[*]}: run 'sudo apt-get install ${missing[*]}' and re-run the bootstrap"
  fi
fi

# --- the generators (pinned; requirements.lock constrains what they share with the runtime) -------------
say "installing the rosidl generators and ament_cmake (scripts/tf2_msgs_build.lock)"
"$py" -m pip install -q --disable-pip-version-check -c "$root/requirements.lock" -r "$root/scripts/tf2_msgs_build.lock" \
  || fallback "pip could not install scripts/tf2_msgs_build.lock"

# --- colcon build, merged into the prefix -----------------------------------------------------------------
# one cached build directory per install prefix (CMake's cache names the prefix and the interpreter)
build_base="$root/ros_ws/build/tf2_msgs_$(printf '%s' "$prefix" | sha256sum | cut -c1-12)"
log="$root/ros_ws/log/tf2_msgs-build.log"
mkdir -p "$build_base" "$(dirname "$log")"
build() {
  env AMENT_PREFIX_PATH="$prefix" CMAKE_PREFIX_PATH="$prefix" \
    "$prefix/bin/colcon" --log-base "$root/ros_ws/log" build \
    --base-paths "$pkg" --build-base "$build_base" --install-base "$prefix" --merge-install \
    --event-handlers console_direct+ \
    --cmake-args -DPython3_EXECUTABLE="$py" -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release >"$log" 2>&1
}
say "building with colcon (a first build takes about a minute; log $log)"
if ! build; then
  # a cached build directory from another prefix / interpreter / checkout: start it afresh once
  if [ -d "$build_base/tf2_msgs" ]; then
    say "the cached build failed; rebuilding from a clean build directory"
    rm -rf "$build_base/tf2_msgs"
    build && built=1 || built=0
  else
    built=0
  fi
  if [ "$built" = 0 ]; then
    tail -n 20 "$log" >&2 || true
    fallback "the colcon build failed (see $log)"
  fi
fi
works || fallback "built, but 'from tf2_msgs.msg import TFMessage' fails in $py"
echo "$want" > "$stamp"
rm -f "$status_dir/tf2_msgs.status"
say "built and installed into $prefix"
