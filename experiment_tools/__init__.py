"""What the training scripts (``train/``) and benchmarks (``benchmarks/``) share, kept apart
from the two libraries, which never import it (as CleanRL keeps ``cleanrl_utils`` apart):

- :mod:`experiment_tools.experiment`: arguments checked as they are parsed (``RunArgs``,
  ``option``), run folders with their manifest, resumable runs, TensorBoard writers, the
  summary a script prints;
- :mod:`experiment_tools.arm_runs`: what the arm scripts add (``ArmRunArgs``, the harness
  seed, exploring or loading a dataset, the end of a run with its trajectory digest);
- :mod:`experiment_tools.benchmark`: the benchmarks' timing and their one JSON line.
"""
