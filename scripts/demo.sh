#!/usr/bin/env bash
# Sets up .venv (see scripts/env.sh) and runs the main job: the headline pipeline on the
# default `wall` map (train/evaluator_control.py) — GA exploration of 400 starts, a TD(λ) RBF
# critic learnt from the fractured solutions and its own rollouts, evaluator-based control
# of 500 arms, the harness's evaluation.  Extra arguments are passed on and win (e.g.
# --critic nnc-antq-walls, --trials 100, --map path/to/map.txt).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
source scripts/env.sh
python train/evaluator_control.py --map wall --critic td-rbf --trials 500 "$@"
