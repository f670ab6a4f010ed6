#!/usr/bin/env bash
# Prints the hash of what colcon cares about in a source tree (scripts/bootstrap.sh
# rebuilds when it changes): every file's content, except the .py modules, which count by
# name only (--symlink-install serves their edits at once). setup.py counts by content: its
# entry points are built into the install.
set -euo pipefail
cd "$1"
find . -type f ! -path '*/__pycache__/*' ! -name '*.pyc' -print0 |
  sort -z | xargs -0 sh -c 'for f; do case "$f" in */setup.py) sha256sum "$f";; *.py) echo "$f";;
    *) sha256sum "$f";; esac; done' _ |
  sha256sum | cut -d' ' -f1
