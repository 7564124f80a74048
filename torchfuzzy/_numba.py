"""What the project's numba kernels share (torchfuzzy's NNC sum, arm_env's simulator): one
lock and the threads they run on.

Every kernel comes in a serial and a parallel build (two functions: numba's disk cache
would not tell two builds of one function apart).  A serial call starts no thread pool:
processes that each run one thread — torchrun's ranks, the table scripts' rows — would
otherwise fight over the cores with their pools' idle threads, which spin for a while after
every parallel region (two such processes each ran an order of magnitude slower; the
README has the figure).

Importing this module imports numba."""

from __future__ import annotations

import threading

import numba
import torch

#: concurrent calls of the kernels from several Python threads take turns: numba's threads
#: are set per call from torch's, and not every threading layer of numba runs two parallel
#: regions at once
LOCK = threading.Lock()


def threads() -> int:
    """torch's intra-op threads, at most numba's."""
    return max(1, min(torch.get_num_threads(), numba.config.NUMBA_NUM_THREADS))


def use_threads(count: int) -> bool:
    """Whether a kernel runs in parallel on ``count`` threads (set as numba's)."""
    if count > 1:
        numba.set_num_threads(count)
    return count > 1
