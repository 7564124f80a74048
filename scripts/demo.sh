#!/usr/bin/env bash
# Sets up .venv (see scripts/env.sh) and runs the main job (train/demo.py).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
source scripts/env.sh
python train/demo.py "$@"
