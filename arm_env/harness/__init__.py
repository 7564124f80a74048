"""The evaluation harness: evaluate with its optimal-path bounds, the step breakdown, replay of
saved trials and the run's report."""
