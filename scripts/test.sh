#!/usr/bin/env bash
# Sets up .venv (see scripts/env.sh) and runs the whole test suite plus the linter.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
source scripts/env.sh
ruff check .
# one worker a core (pytest-xdist; tests/conftest.py gives each one thread), the idle one
# taking the queued tests of the busy one; "-n 0" after it runs the suite in one process
python -m pytest -n auto --dist worksteal "$@"
