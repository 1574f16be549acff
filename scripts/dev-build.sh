#!/usr/bin/env bash
# Developer build: compiles the extension into build/dev and copies it next to
# the sources, so `PYTHONPATH=python .venv/bin/python -m pytest` tests the
# working tree without reinstalling. A lock lets several shells call it at once.
#   SNEROADSEG_SANITIZE=ON bash scripts/dev-build.sh   # ASan + UBSan build (build/dev-asan)
set -euo pipefail
cd "$(dirname "$0")/.."
SAN=${SNEROADSEG_SANITIZE:-OFF}
BUILD=build/dev; [ "$SAN" = ON ] && BUILD=build/dev-asan
mkdir -p "$BUILD"
exec 9>"$BUILD/.lock"
flock 9
PYBIND=$(.venv/bin/python -c 'import pybind11; print(pybind11.get_cmake_dir())')
if [ ! -f "$BUILD/build.ninja" ]; then
  cmake -S . -B "$BUILD" -G Ninja -DCMAKE_BUILD_TYPE=Release -Dpybind11_DIR="$PYBIND" \
    -DPython_EXECUTABLE="$PWD/.venv/bin/python" -DSNEROADSEG_SANITIZE="$SAN" >/dev/null
fi
cmake --build "$BUILD" -j 2
if [ "$SAN" != ON ]; then
  # Copy then rename: overwriting the .so in place crashes processes that have it mapped.
  for so in "$BUILD"/_core*.so; do
    cp -f "$so" "python/sneroadseg/.$(basename "$so").tmp"
    mv -f "python/sneroadseg/.$(basename "$so").tmp" "python/sneroadseg/$(basename "$so")"
  done
fi
