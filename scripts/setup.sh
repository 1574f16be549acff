#!/usr/bin/env bash
# Installs everything sneroadseg needs on a Debian machine, idempotently:
# system packages (Eigen, OpenCV, a C++ compiler), a virtual environment in
# .venv, the CPU build of PyTorch, and the package itself with its test and
# export extras. Safe to run again; it skips what is already there.
#
#   bash scripts/setup.sh            # install
#   SNEROADSEG_NATIVE=ON bash scripts/setup.sh   # opt-in -march=native build
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3}
APT_PKGS=(g++ cmake libeigen3-dev libopencv-dev)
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
  echo "[setup] apt-get install ${missing[*]}"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

if [ ! -x .venv/bin/python ]; then
  echo "[setup] creating .venv"
  "$PY" -m venv .venv
fi
PIP=(.venv/bin/python -m pip --disable-pip-version-check -q)
# Silence the mirror's "Location ... is ignored" noise, keep real errors.
pip_() { "${PIP[@]}" "$@" 2> >(grep -v "is ignored: it is neither" >&2); }

# The pinned CPU build first: an unpinned torch makes pip pull a CUDA build of several GB.
if ! .venv/bin/python -c 'import torch' >/dev/null 2>&1; then
  echo "[setup] installing torch==2.13.0 (CPU)"
  pip_ install "torch==2.13.0"
fi

echo "[setup] building and installing sneroadseg"
pip_ install scikit-build-core pybind11 ninja
pip_ install --no-build-isolation ".[test,export]"
echo "[setup] done: $(.venv/bin/python -c 'import sneroadseg, torch; print("sneroadseg", sneroadseg.__version__, "torch", torch.__version__)')"
