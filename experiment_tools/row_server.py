"""What the fork server of a table's rows loads once (:func:`experiment_tools.experiment.run_script`
forks every row of ``compare.py`` and ``sweep.py`` from it), so that no row pays for it:

- torch, numba, the project and TensorBoard (``experiment_tools.arm_runs``): about 2.5 s of
  imports;
- matplotlib's figure and Agg canvas, which draw a run's charts;
- numba's compiler made ready: the first kernel a process compiles or loads from numba's
  cache costs 0.6–0.8 s more than the next (its registries of types and functions are
  filled), whichever kernel it is.  A kernel of this module's own pays it here.

Nothing here starts a thread pool: a process forked from this one starts its own."""

from __future__ import annotations

import experiment_tools.threads  # noqa: F401  (first: OpenMP waits without spinning)

# isort: split

import numba

import experiment_tools.arm_runs  # noqa: F401

try:  # the [train] extra's; a row that draws imports it itself
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: F401
    from matplotlib.figure import Figure  # noqa: F401
except ImportError:  # pragma: no cover - exercised only without the extra
    pass


@numba.njit
def _ready() -> int:
    return 0


_ready()
