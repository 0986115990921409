#!/usr/bin/env bash
# Idempotent set-up: virtual environment in .venv, pinned requirements, colcon build of ros2_ws.
# A second run with nothing changed takes seconds; a change under ros2_ws/src triggers a rebuild
# (not an edit of an existing Python module: the build links them).
# Usage: scripts/setup.sh [test] [bench]. Always installs requirements/runtime.txt and build.txt;
# `test` adds requirements/test.txt (pytest, ruff, mypy; scripts/test.sh and lint.sh pass it),
# `bench` adds requirements/bench.txt (scripts/bench.sh passes it). Each file is reinstalled only
# when its content changed (hash stamp per file in .venv/.cdpr).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
venv="${CDPR_VENV:-$root/.venv}"
py="${PYTHON:-python3}"

need() { command -v "$1" >/dev/null 2>&1 || { echo "setup: '$1' not found; install $2 (e.g. apt-get install $2)" >&2; exit 1; }; }
need "$py" python3
need cmake cmake
need cc "gcc (build-essential)"
need c++ "g++ (build-essential)"
"$py" -c 'import sys; assert sys.version_info[:2] == (3, 11)' 2>/dev/null || {
  echo "setup: Python 3.11 is required (the ROS 2 Jazzy wheels are cp311); found $("$py" --version 2>&1)" >&2; exit 1; }
"$py" -c 'import venv, ensurepip' 2>/dev/null || { echo "setup: the python3 venv module is missing; install python3-venv" >&2; exit 1; }

sets=(runtime build)
for arg in "$@"; do
  case "$arg" in
    test|bench) sets+=("$arg") ;;
    *) echo "setup: unknown requirement set '$arg' (known: test, bench)" >&2; exit 2 ;;
  esac
done
stamp_dir="$venv/.cdpr"
if [ ! -x "$venv/bin/python" ]; then
  echo "setup: creating virtual environment $venv"
  "$py" -m venv "$venv"
fi
mkdir -p "$stamp_dir"
install_args=() changed=()
for set in "${sets[@]}"; do
  file="$root/requirements/$set.txt"
  [ -f "$file" ] || { echo "setup: $file is missing" >&2; exit 1; }
  if [ "$(cat "$stamp_dir/requirements-$set.sha256" 2>/dev/null)" != "$(sha256sum "$file" | cut -d' ' -f1)" ]; then
    install_args+=(-r "$file") changed+=("$set")
  fi
done
if [ ${#changed[@]} -gt 0 ]; then
  echo "setup: installing pinned requirements: ${changed[*]} (about 30 s)"
  "$venv/bin/python" -m pip install --disable-pip-version-check -q "${install_args[@]}"
  for set in "${changed[@]}"; do
    sha256sum "$root/requirements/$set.txt" | cut -d' ' -f1 > "$stamp_dir/requirements-$set.sha256"
    case "$set" in runtime|build) rm -f "$stamp_dir/build.sha256" ;; esac  # rebuild against them
  done
fi

# shellcheck disable=SC1091
. "$root/scripts/env.sh"
# What the build depends on: the list of files (an added or removed file: new entry points, data
# files, modules) and the content of every file but the Python modules, which --symlink-install links
# (an edit of an existing .py file needs no rebuild; setup.py does).
src_hash="$(cd "$root/ros2_ws/src" && {
  find . -type f -not -path '*/__pycache__/*' -not -name '*.pyc' | LC_ALL=C sort
  find . -type f -not -path '*/__pycache__/*' -not -name '*.pyc' \( -not -name '*.py' -o -name setup.py \) -print0 \
    | LC_ALL=C sort -z | xargs -0 sha256sum
} | sha256sum | cut -d' ' -f1)"
if [ "$(cat "$stamp_dir/build.sha256" 2>/dev/null)" != "$src_hash" ] || [ ! -f "$root/ros2_ws/install/setup.bash" ]; then
  echo "setup: colcon build"
  (cd "$root/ros2_ws" && colcon --log-base log build --symlink-install \
      --event-handlers console_cohesion- status- summary+ \
      --cmake-args -DPython3_EXECUTABLE="$venv/bin/python" -DBUILD_TESTING=OFF >build.log 2>&1) || {
    echo "setup: colcon build failed; last lines of ros2_ws/build.log:" >&2; tail -40 "$root/ros2_ws/build.log" >&2; exit 1; }
  echo "$src_hash" > "$stamp_dir/build.sha256"
fi
echo "setup: ready (source scripts/env.sh to use the stack in your shell)"
