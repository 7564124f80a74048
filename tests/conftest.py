"""Threads for the suite.  ``scripts/test.sh`` runs it on every core with pytest-xdist (one
worker a core): each worker, and every script a test starts from it, then runs on one
thread, so that the workers share the cores instead of fighting over them — set here,
before any test module imports torch, as OpenMP reads it once.  Idle OpenMP threads wait
without spinning, as in the scripts (``experiment_tools.threads``)."""

import os

if os.environ.get("PYTEST_XDIST_WORKER"):
    os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
