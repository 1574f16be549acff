#!/usr/bin/env bash
# Runs the whole test suite on a fresh or set-up machine: installs what is
# missing (scripts/setup.sh, which rebuilds the package only when cpp/,
# python/, CMakeLists.txt or pyproject.toml changed since the last install),
# then the lint (ruff), the type check (mypy), and pytest over tests/ and the
# docstring examples of the installed package. Extra arguments go to pytest.
# pytest runs in SNEROADSEG_TEST_WORKERS processes (pytest-xdist; default
# auto, one per CPU; 0 runs in this process, e.g. for pdb). Results do not
# depend on it: every kernel gives the same bits whatever its thread count.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
echo "[test] ruff check (lint)"
.venv/bin/python -m ruff check python tests bench
echo "[test] mypy (types of python/sneroadseg)"
.venv/bin/python -m mypy
echo "[test] pytest: tests/ and the docstring examples of the installed package"
# From / so that the installed package is found, not the python/ source folder.
PY="$PWD/.venv/bin/python"
PKG=$(cd / && "$PY" -c 'import os, sneroadseg; print(os.path.dirname(sneroadseg.__file__))')
exec .venv/bin/python -m pytest -q -p no:cacheprovider -n "${SNEROADSEG_TEST_WORKERS:-auto}" \
    --doctest-modules tests "$PKG" "$@"
