#!/usr/bin/env bash
# Installs everything sneroadseg needs on a Debian machine, idempotently:
# system packages (Eigen, a C++ compiler), a virtual environment in
# .venv, the CPU build of PyTorch, and the package itself with its test and
# export extras. Every Python package comes at the version pinned in
# constraints.txt (pip's -c), so a fresh machine gets what CI got. Safe to run again; it skips what is already there, and the
# package build too when nothing it is built from changed since the last
# install (a hash of cpp/, python/, CMakeLists.txt, pyproject.toml and constraints.txt, kept in
# .venv/sneroadseg-build.sha256). Each step says what it does, about how long
# it takes on a 2-core machine, and how long it took.
#
#   bash scripts/setup.sh            # install
#   SNEROADSEG_NATIVE=ON bash scripts/setup.sh   # opt-in -march=native build
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3}
T0=$SECONDS
step() { echo "[setup] $*"; STEP_T0=$SECONDS; }
took() { echo "[setup]   ... done in $((SECONDS - STEP_T0)) s"; }
APT_PKGS=(g++ cmake libeigen3-dev)
if ! "$PY" -c 'import venv, ensurepip' >/dev/null 2>&1; then APT_PKGS+=(python3-venv); fi
if ! "$PY" -c 'import sysconfig, os, sys; sys.exit(not os.path.exists(os.path.join(sysconfig.get_paths()["include"], "Python.h")))'; then
  APT_PKGS+=(python3-dev)
fi

missing=()
for p in "${APT_PKGS[@]}"; do
  dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
if ((${#missing[@]})); then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  step "apt-get install ${missing[*]} (system packages: about 1-3 minutes)"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
  took
fi

if [ ! -x .venv/bin/python ]; then
  step "creating .venv (seconds)"
  "$PY" -m venv .venv
  took
fi
PIP=(.venv/bin/python -m pip --disable-pip-version-check -q)
PINS=(-c constraints.txt)
# Silence the mirror's "Location ... is ignored" noise, keep real errors.
pip_() { "${PIP[@]}" "$@" 2> >(grep -v "is ignored: it is neither" >&2); }

# The pinned CPU build first: an unpinned torch makes pip pull a CUDA build of several GB.
if ! .venv/bin/python -c 'import torch' >/dev/null 2>&1; then
  step "installing torch==2.13.0, CPU build (a download of about 200 MB: 1-5 minutes)"
  pip_ install "${PINS[@]}" "torch==2.13.0"
  took
fi

# What the installed package is built from. The install is not editable, so the
# Python sources count as much as the C++ ones.
source_hash() {
  { find cpp python CMakeLists.txt pyproject.toml constraints.txt -type f \
      ! -name '*.so' ! -name '*.pyc' ! -name '.*' ! -path '*/__pycache__/*' -print0 | LC_ALL=C sort -z |
      xargs -0 sha256sum; echo "SNEROADSEG_NATIVE=${SNEROADSEG_NATIVE:-OFF}"; } | sha256sum | cut -d' ' -f1
}
STAMP=.venv/sneroadseg-build.sha256
HASH=$(source_hash)
if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$HASH" ] && .venv/bin/python -c 'import sneroadseg._core' >/dev/null 2>&1; then
  echo "[setup] sneroadseg is installed and current (sources unchanged since the last build): no rebuild"
else
  rm -f "$STAMP"
  step "building and installing sneroadseg (C++ extension and the Python package: about 3-6 minutes)"
  # pip and setuptools first (the venv's own copies), then the build back-end, then
  # the package: all at their pins, replacing any installed version that differs.
  pip_ install "${PINS[@]}" pip setuptools
  pip_ install "${PINS[@]}" scikit-build-core pybind11 ninja
  pip_ install --no-build-isolation "${PINS[@]}" ".[test,export,pretrained]"
  echo "$HASH" > "$STAMP"
  took
fi
echo "[setup] done in $((SECONDS - T0)) s: $(.venv/bin/python -c 'import sneroadseg, torch; print("sneroadseg", sneroadseg.__version__, "torch", torch.__version__)')"
