"""One thread setting for a run, and threads that wait without spinning.

Import this module before torch: every training script and benchmark does, first thing.  It
sets ``OMP_WAIT_POLICY=PASSIVE`` unless the environment already names a policy.  OpenMP (the
pool behind torch's intra-op threads) reads the policy once, when torch loads it; by default
an idle thread spins after every parallel region, and a run full of short regions then
keeps both cores busy while it waits.  Measured on the 2-core machine, two runs of
``evaluator_control.py --map wall --critic nnc-antq-walls --dream 1 --trials 100`` started
together each took 3.3 times as long as one alone (99 s against 30 s) with the default
policy, and 1.5 times (47-49 s against 33 s) with ``PASSIVE``; one run alone is a few per
cent slower.  Numba's kernels start no pool of their own spinning in this way
(:mod:`torchfuzzy._numba`: their threads follow torch's).

:func:`set_threads` is the one setting of how many threads a run uses: torch's intra-op
threads, so numba's kernels too, and the BLAS pools numpy and scikit-learn use
(``threadpoolctl``).  The scripts take it as ``--threads``.
"""

from __future__ import annotations

import os
import sys

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

#: torch was imported before this module: its pool keeps the policy it loaded with
TORCH_FIRST = "torch" in sys.modules


def set_threads(count: int) -> None:
    """Run on ``count`` threads: torch's intra-op threads (numba's kernels follow them) and
    the BLAS pools of numpy and scikit-learn."""
    import torch
    from threadpoolctl import threadpool_limits

    if int(count) != count or count < 1:
        raise ValueError(f"threads must be a positive whole number, got {count!r}")
    torch.set_num_threads(int(count))
    threadpool_limits(int(count))
