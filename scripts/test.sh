#!/usr/bin/env bash
# Sets up .venv (see scripts/env.sh) and runs the whole test suite plus the linter.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
source scripts/env.sh
ruff check .
python -m pytest "$@"
