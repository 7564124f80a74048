#!/usr/bin/env bash
# Sets up .venv (see scripts/env.sh) and runs the main job: exploration by action evolution
# on the default `wall` map (train/explore.py), 200 starts and one GA trial so that it ends in
# minutes on 2 cores; extra arguments are passed on and win (e.g. --starts 1000 --trials 5,
# the full Table 7.1 run).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
source scripts/env.sh
python train/explore.py --map wall --starts 200 --trials 1 "$@"
