#!/usr/bin/env bash
# Creates (once) and activates the project's virtual environment in .venv.
#
# PyTorch is installed *before* the project, pinned to the CPU build that installs
# quickly (a bare `torch` requirement on a fresh environment would pull a
# multi-GB CUDA build).  Bring your own torch instead by setting TORCH_SPEC
# (e.g. TORCH_SPEC="torch==2.14.1"), or by creating .venv yourself with torch
# already in it: an importable torch is never replaced.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
PYTHON=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    "$PYTHON" -m venv .venv
fi
# shellcheck disable=SC1091
source .venv/bin/activate
stamp=.venv/.torchfuzzy-installed
# (found without importing it: an import takes seconds, and every run sources this file)
installed() { python -c "import importlib.util, sys; sys.exit(importlib.util.find_spec('$1') is None)"; }
if ! installed torch; then
    python -m pip install --quiet --upgrade pip
    python -m pip install --quiet "${TORCH_SPEC:-torch==2.13.0}"
fi
# Re-install the project when its metadata changed since the last install.
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
    python -m pip install --quiet -e ".[dev,docs,gym,rl,train,ompl]"
    touch "$stamp"
fi
# pyfuzzylite (the FLL interop tests run against it) declares numpy<2 but runs with numpy 2:
# installed without its dependencies, so that it never downgrades the project's numpy.
if ! installed fuzzylite; then
    python -m pip install --quiet --no-deps "pyfuzzylite==8.0.6"
fi
