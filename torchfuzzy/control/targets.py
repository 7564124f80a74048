"""Helpers the critics share: temporal-difference targets and Polyak averaging."""

from __future__ import annotations

import torch
from torch import Tensor, nn


def td_target(
    reward: Tensor, next_value: Tensor, terminated: Tensor, gamma: float, goal_value: float = 0.0
) -> Tensor:
    """``r + γ V(s')`` where the episode goes on, ``r + goal_value`` where ``s'`` is
    terminal (no bootstrapping past a terminal state).  A truncated episode (the time
    limit) is *not* terminal: it bootstraps like any other step."""
    if not 0 <= gamma <= 1:
        raise ValueError(f"gamma must lie in [0, 1], got {gamma}")
    terminated = terminated.to(torch.bool)
    return torch.where(terminated, reward + goal_value, reward + gamma * next_value)


@torch.no_grad()
def polyak_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """``θ_target ← (1 − τ) θ_target + τ θ_source`` for every parameter and floating buffer
    (``tau = 1`` copies)."""
    if not 0 < tau <= 1:
        raise ValueError(f"tau must lie in (0, 1], got {tau}")
    pairs = list(zip(target.parameters(), source.parameters())) + [
        (t, s) for t, s in zip(target.buffers(), source.buffers()) if t.is_floating_point()
    ]
    for t, s in pairs:
        if t.shape != s.shape:
            raise ValueError(
                f"target and source differ in shape: {tuple(t.shape)} vs {tuple(s.shape)}"
            )
        t.lerp_(s, tau)
