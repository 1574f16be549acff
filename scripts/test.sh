#!/usr/bin/env bash
# Runs the whole test suite on a fresh or set-up machine: installs what is
# missing (scripts/setup.sh, which rebuilds the package only when cpp/,
# python/, CMakeLists.txt or pyproject.toml changed since the last install),
# then pytest. Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/python -m pytest -q -p no:cacheprovider "$@"
