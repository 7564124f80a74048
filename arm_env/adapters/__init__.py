"""Adapters to other libraries: Gymnasium (one arm; a vector env) and Stable-Baselines3 (a
VecEnv)."""
