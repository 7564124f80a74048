"""A TD(λ) critic for any differentiable Function (thesis §2.5.2).

The critic learns the same value as single-pass value assignment
(:mod:`torchfuzzy.control.values`): ``V(s) = goal_value · γ^k``, ``k`` the control steps
to the goal — zero reward on every step, a terminal state worth ``goal_value``.  It learns
from path-major transitions (each path's steps in order, one path after another, with path
ids): the fractured GA paths offline, its own rollouts online.

The λ-return of a step (the forward view of TD(λ), recomputed with the current critic
before each pass over the data) is, walking each path backwards,

- ``G_t = γ · goal_value`` where the next state is terminal (the goal): no bootstrapping
  past it;
- ``G_t = γ · V(s'_t)`` at the path's last step when it is not terminal — truncated by a
  time limit or by the end of the data: the value goes on beyond it;
- ``G_t = γ · ((1 − λ) V(s'_t) + λ G_{t+1})`` otherwise.

``λ = 0`` is one-step TD; ``λ = 1`` the Monte-Carlo return where a path reaches the goal.

With ``rewards=True`` the critic learns the discounted return of the transitions' own
rewards instead, ``G_t = r_t + γ · …`` in every line above — the value of a task whose
reward is not a goal at the end (a pendulum kept upright, say); where such a task has no
terminal state, only the truncated and the mixed lines apply.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor, nn

from torchfuzzy._validation import check_finite
from torchfuzzy.control.mocca import Transitions
from torchfuzzy.control.paths import Paths
from torchfuzzy.control.values import path_columns
from torchfuzzy.distributed import World, data_parallel, shard_rows
from torchfuzzy.function import Function


def lambda_returns(
    next_value: Tensor,
    terminated: Tensor,
    path: Tensor,
    gamma: float,
    lam: float,
    goal_value: float = 100.0,
    reward: Tensor | None = None,
) -> Tensor:
    """``(N,)`` λ-returns of path-major steps (see the module docstring).

    Args:
        next_value: ``(N,)`` the critic's value of each step's next state.
        terminated: ``(N,)`` the next state is terminal.
        path: ``(N,)`` path ids, non-decreasing.
        gamma, lam: discount and trace decay, both in ``[0, 1]``.
        goal_value: a terminal state's value.
        reward: ``(N,)`` each step's reward, added to its return (``G_t = r_t + γ · …``);
            ``None``: zero on every step (the goal-value form).
    """
    if not 0 <= gamma <= 1 or not 0 <= lam <= 1:
        raise ValueError(f"gamma and lam must lie in [0, 1], got {gamma} and {lam}")
    if next_value.shape != terminated.shape or next_value.shape != path.shape:
        raise ValueError(
            f"next_value, terminated and path must have one shape, got {tuple(next_value.shape)}, "
            f"{tuple(terminated.shape)} and {tuple(path.shape)}"
        )
    if path.numel() > 1 and bool((path[1:] < path[:-1]).any()):
        raise ValueError("steps must be path-major: path ids non-decreasing")
    if reward is not None and reward.shape != next_value.shape:
        raise ValueError(
            f"reward must have shape {tuple(next_value.shape)}, got {tuple(reward.shape)}"
        )
    check_finite(next_value, "next_value")
    if reward is not None:
        check_finite(reward, "reward")
    terminated = terminated.to(torch.bool)
    target = torch.where(terminated, goal_value, next_value)
    returns = torch.empty_like(next_value)
    for k, rows in enumerate(path_columns(path, from_end=True)):
        if k == 0:
            returns[rows] = gamma * target[rows]
        else:
            later = returns[rows + 1]
            mixed = (1 - lam) * next_value[rows] + lam * later
            returns[rows] = gamma * torch.where(terminated[rows], goal_value, mixed)
        if reward is not None:
            returns[rows] += reward[rows].to(returns)
    return returns


class TDCritic(nn.Module):
    """``V(s) = scale · f(features(s))`` for any differentiable Function ``f`` with one
    output, learnt by TD(λ) (see the module docstring): ``f`` learns the value in units of
    ``scale`` (by default ``goal_value``), so that its natural output range fits.

    Call it like an evaluator: ``critic(state) → (B,)`` values.

    Args:
        function: ``f``, one output.
        features: ``state → input`` (default the state itself).
        gamma: discount per control step.
        lam: the trace decay λ.
        goal_value: a terminal state's value.
        lr: Adam learning rate.
        batch_size: steps per gradient step.
        rewards: learn the return of the transitions' rewards (``False``: zero reward on
            every step, the value ``goal_value · γ^k``).
        scale: the unit ``f`` learns in (default ``goal_value``).
        world: a :class:`~torchfuzzy.distributed.World` of several ranks (under
            ``torchrun``) trains data-parallel: ``f`` is wrapped in DistributedDataParallel,
            every rank holds the same transitions and draws the same minibatches, computes
            the loss on its share of each minibatch's rows, and the averaged gradient steps
            every rank's copy alike.  In a world of one (the default) nothing changes.
    """

    def __init__(
        self,
        function: Function,
        features: Callable[[Tensor], Tensor] | None = None,
        gamma: float = 0.97,
        lam: float = 0.8,
        goal_value: float = 100.0,
        lr: float = 3e-3,
        batch_size: int = 1024,
        rewards: bool = False,
        scale: float | None = None,
        world: World | None = None,
    ) -> None:
        super().__init__()
        if function.out_features != 1:
            raise ValueError(f"a critic's function has one output, got {function.out_features}")
        if not 0 < gamma <= 1 or not 0 <= lam <= 1:
            raise ValueError(f"gamma must lie in (0, 1] and lam in [0, 1], got {gamma}, {lam}")
        if batch_size < 1:
            raise ValueError(f"batch_size must be positive, got {batch_size}")
        scale = goal_value if scale is None else scale
        if not scale > 0:
            raise ValueError(f"scale must be positive, got {scale}")
        self.function, self.features = function, features
        self.gamma, self.lam, self.goal_value = float(gamma), float(lam), float(goal_value)
        self.batch_size, self.rewards, self.scale = int(batch_size), bool(rewards), float(scale)
        self.world = world or World()
        # the training path: rank 0's parameters on every rank, gradients averaged
        # (kept out of the module tree, so that the state dict holds f's parameters once)
        self._trained = (data_parallel(function, self.world),)
        self.optimizer = torch.optim.Adam(function.parameters(), lr=lr)

    def _raw(self, state: Tensor, train: bool = False) -> Tensor:
        x = state if self.features is None else self.features(state)
        f = self._trained[0] if train else self.function
        return f(x.to(self.function.dtype))[..., 0]

    def forward(self, state: Tensor) -> Tensor:
        return (self.scale * self._raw(state)).to(state.dtype)

    def _reward(self, transitions: Transitions) -> Tensor | None:
        if not self.rewards:
            return None
        reward = transitions.reward
        if not bool(torch.isfinite(reward).all()):
            row = int((~torch.isfinite(reward)).nonzero()[0, 0])
            raise ValueError(
                f"a critic with rewards=True learns from finite rewards; transition {row} has "
                f"{float(reward[row])} (a rollout without a rewarder?)"
            )
        return reward

    @torch.no_grad()
    def returns(self, paths: Paths) -> Tensor:
        """The λ-returns of ``paths`` under the current critic."""
        t = paths.transitions
        next_value = (
            torch.cat([self(part) for part in t.next_state.split(1 << 15)])
            if t.next_state.shape[0]
            else t.next_state.new_zeros(0)
        )
        return lambda_returns(
            next_value, t.terminated, paths.path, self.gamma, self.lam, self.goal_value,
            self._reward(t),
        )  # fmt: skip

    @torch.no_grad()
    def td_error(self, transitions: Transitions) -> float:
        """RMS one-step TD error ``r + γ · V(s') − V(s)`` (``γ · goal_value`` past a
        terminal state; ``r`` 0 without ``rewards``) over the transitions."""
        if not transitions.state.shape[0]:
            return float("nan")
        target = torch.where(
            transitions.terminated.to(torch.bool),
            self.gamma * self.goal_value,
            self.gamma * self(transitions.next_state),
        )
        reward = self._reward(transitions)
        if reward is not None:
            target = target + reward.to(target)
        return float((target - self(transitions.state)).square().mean().sqrt())

    def fit(self, paths: Paths, epochs: int = 1, generator: torch.Generator | None = None) -> float:
        """``epochs`` passes over ``paths``: λ-returns recomputed with the current critic,
        then shuffled minibatches of ``(V(s) − G)²``.  Returns the last pass's RMS error to
        the returns (value units; over this rank's rows in a world of several)."""
        if not isinstance(paths, Paths):
            raise TypeError(f"fit learns from a Paths record, got {type(paths).__name__}")
        if epochs < 1:
            raise ValueError(f"epochs must be positive, got {epochs}")
        t, path = paths.transitions, paths.path
        n = t.state.shape[0]
        if n == 0:
            raise ValueError("no transitions to learn from")
        check_finite(t.state, "the paths' states")  # one NaN would poison every parameter
        check_finite(t.next_state, "the paths' next states")
        last = float("nan")
        for _ in range(epochs):
            target = self.returns(paths) / self.scale
            order = torch.randperm(n, generator=generator).to(path.device)
            total, count = 0.0, 0
            for rows in order.split(self.batch_size):
                mine = shard_rows(rows, self.world)
                error = self._raw(t.state[mine], train=True) - target[mine].to(self.function.dtype)
                loss = error.square().mean()
                self.optimizer.zero_grad()
                loss.backward()
                self.optimizer.step()
                total += float(loss.detach()) * mine.numel()
                count += mine.numel()
            last = (total / count) ** 0.5 * self.scale
        return last
