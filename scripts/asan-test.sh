#!/usr/bin/env bash
# Runs the C++-facing tests (normals parity, bad input, fuzz) against an
# AddressSanitizer + UndefinedBehaviorSanitizer build of sneroadseg._core.
#
#   bash scripts/asan-test.sh [extra pytest args]
#
# The ASan module is built into build/dev-asan by dev-build.sh. Python itself
# is not instrumented, so libasan must be preloaded; leak detection is off
# because the interpreter keeps objects alive until exit by design. The
# package is copied to a temporary folder with the ASan module in place of the
# normal one, so the working tree is left untouched.
set -euo pipefail
cd "$(dirname "$0")/.."
SNEROADSEG_SANITIZE=ON bash scripts/dev-build.sh
so=$(ls build/dev-asan/_core*.so)
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
cp -r python/sneroadseg "$tmp/"
rm -f "$tmp"/sneroadseg/_core*.so
cp "$so" "$tmp/sneroadseg/"
libasan=$(g++ -print-file-name=libasan.so)
libubsan=$(g++ -print-file-name=libubsan.so)
tests=${ASAN_TESTS:-"tests/test_normals_parity.py tests/test_normals.py tests/test_fuzz_bindings.py"}
# The GIL timing tests measure speed, meaningless under ASan's slowdown.
LD_PRELOAD="$libasan $libubsan" \
ASAN_OPTIONS=detect_leaks=0:abort_on_error=1:halt_on_error=1 \
UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=1 \
PYTHONPATH="$tmp" .venv/bin/python -m pytest $tests -q -p no:cacheprovider \
  -k "not faster_together and not same_time and not python_runs" "$@"
