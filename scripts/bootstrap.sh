#!/usr/bin/env bash
# Idempotent setup of the pip-based ROS 2 Jazzy toolchain and the colcon workspace.
#
#   1. creates .venv/ (Python 3.11) in the repository when it is missing;
#   2. installs requirements/requirements.txt when the file changed since the last install;
#   3. repairs the include paths that the ROS wheels' CMake exports name (trap 2 of
#      shared/notes/ros2-jazzy-from-pip.md);
#   4. runs `colcon build --symlink-install` when a build-relevant file of ros2_ws/src
#      changed since the last build.
# A second run with nothing changed takes a few seconds. Set OCM_FORCE_BUILD=1 to rebuild.
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$repo/.venv"
ws="$repo/ros2_ws"
log() { echo "[bootstrap] $*" >&2; }

python_bin="${OCM_PYTHON:-}"
if [ -z "$python_bin" ]; then
  for candidate in python3.11 python3; do
    if command -v "$candidate" >/dev/null 2>&1 &&
       "$candidate" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
      python_bin="$candidate"; break
    fi
  done
fi
if [ ! -x "$venv/bin/python" ]; then
  [ -n "$python_bin" ] || { log "Python 3.11 is required (the ROS 2 Jazzy wheels are cp311)"; exit 1; }
  log "creating $venv"
  "$python_bin" -m venv "$venv"
fi

req="$repo/requirements/requirements.txt"
req_hash="$(sha256sum "$req" | cut -d' ' -f1)"
stamp="$venv/.ocm-requirements.sha256"
if [ "$(cat "$stamp" 2>/dev/null)" != "$req_hash" ]; then
  log "installing pinned requirements (first time: about 2 minutes)"
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$req"
  echo "$req_hash" > "$stamp"
fi

# Trap 2: the wheels' exported CMake targets name the build machine's include folders.
"$venv/bin/python" - "$venv" <<'PY'
import pathlib
import sys
import sysconfig

import numpy

venv = pathlib.Path(sys.argv[1])
fixes = {
    '/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include':
        numpy.get_include(),
    '/opt/python/cp311-cp311/include/python3.11': sysconfig.get_paths()['include'],
}
changed = 0
for path in (venv / 'share').rglob('*.cmake'):
    text = path.read_text(errors='surrogateescape')
    new = text
    for old, fixed in fixes.items():
        new = new.replace(old, fixed)
    if new != text:
        path.write_text(new, errors='surrogateescape')
        changed += 1
if changed:
    print(f'[bootstrap] repaired include paths in {changed} CMake files', file=sys.stderr)
PY

# Build only when something colcon cares about changed. With --symlink-install, edits to
# existing Python modules need no rebuild; new files, setup.py (its entry points; it is
# hashed by content, the other .py files by name only), package.xml and interface
# definitions do.
src_hash="$(bash "$repo/scripts/src_hash.sh" "$ws/src")"
build_stamp="$ws/install/.ocm-build.sha256"
if [ "${OCM_FORCE_BUILD:-0}" = 1 ] || [ "$(cat "$build_stamp" 2>/dev/null)" != "$src_hash" ]; then
  log "colcon build: ros2_ws/src changed (from nothing: about 40 s on 2 cores)"
  # shellcheck disable=SC1091
  source "$venv/bin/activate"
  export AMENT_PREFIX_PATH="$venv" CMAKE_PREFIX_PATH="$venv"
  (cd "$ws" && colcon build --symlink-install --event-handlers console_cohesion- \
     --cmake-args -DBUILD_TESTING=OFF -DPython3_EXECUTABLE="$venv/bin/python" \
     > "$ws/colcon-build.log" 2>&1) || {
    log "colcon build failed; the last lines of ros2_ws/colcon-build.log:"
    tail -n 40 "$ws/colcon-build.log" >&2
    exit 1
  }
  echo "$src_hash" > "$build_stamp"
fi
