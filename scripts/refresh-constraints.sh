#!/usr/bin/env bash
# Rewrites constraints.txt with the newest releases that the package's
# requirements admit: installs torch (the CPU build, pinned by hand below),
# the build back-end and the package with every extra into a throw-away
# virtual environment, without the current pins, and freezes what it got.
# Review the diff, run `bash scripts/test.sh`, and commit both together.
#
#   bash scripts/refresh-constraints.sh
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
"$PY" -m venv "$TMP/venv"
PIP=("$TMP/venv/bin/python" -m pip --disable-pip-version-check -q)
# torch first and by hand: an unpinned torch resolves to a CUDA build of several GB.
TORCH=$(grep -E '^torch==' constraints.txt)
"${PIP[@]}" install "$TORCH"
"${PIP[@]}" install scikit-build-core pybind11 ninja
"${PIP[@]}" install --no-build-isolation ".[test,export,pretrained]"
HEADER=$(sed -n '/^[^#]/q;p' constraints.txt)
{ echo "$HEADER"
  "$TMP/venv/bin/python" -m pip freeze --all | grep -v '^sneroadseg' | sed -E 's/^(torch==[^+]*)\+.*$/\1/'
} > constraints.txt.new
mv constraints.txt.new constraints.txt
git --no-pager diff --stat -- constraints.txt || true
echo "[refresh] constraints.txt rewritten; now run: bash scripts/test.sh"
