#!/usr/bin/env bash
# Sets up .venv (see scripts/env.sh) and runs the main job: exploration by action evolution
# on the default `wall` map (train/explore.py; extra arguments are passed on, e.g. --starts 100).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
source scripts/env.sh
python train/explore.py --map wall "$@"
