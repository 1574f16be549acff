#!/usr/bin/env bash
# Checks, without installing anything, that every pin of constraints.txt still
# resolves on the package registry, together, for the package with all its
# extras (pip's resolver in dry-run mode, ignoring what is installed). Run it
# now and then, or before a release: a pin whose release was yanked or whose
# wheel is gone shows here before a fresh machine's set-up fails.
#
#   bash scripts/check-constraints.sh
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python; [ -x "$PY" ] || PY=${PYTHON:-python3}
"$PY" -m pip --disable-pip-version-check install --dry-run --ignore-installed -q \
  -c constraints.txt -r <(grep -E '^[A-Za-z0-9_.-]+==' constraints.txt) \
  2> >(grep -v "is ignored: it is neither" >&2) \
  && echo "[check-constraints] all $(grep -cE '^[A-Za-z0-9_.-]+==' constraints.txt) pins resolve together"
