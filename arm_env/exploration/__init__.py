"""Exploration (thesis ch. 7): the batched GA over starts, fracturing into control steps,
datasets with provenance and the records they hold."""
