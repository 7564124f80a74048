#!/usr/bin/env bash
# Sets up .venv (see scripts/env.sh) and runs the main job: the headline pipeline on the
# default `wall` map (train/evaluator_control.py) — GA exploration of 400 starts, an NNC
# critic learnt in one pass from the fractured solutions (Ant-Q values continued over the
# moves between its nodes, wall nodes), five rounds of dreaming (its own paths from random
# states learnt too, zero-value nodes where it got stuck), evaluator-based control of 500
# arms, the harness's evaluation.  Extra
# arguments are passed on and win (e.g. --critic td-rbf, --trials 100, --map path/to/map.txt).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
source scripts/env.sh
python train/evaluator_control.py --map wall --critic nnc-antq-walls --dream 5 --trials 500 "$@"
