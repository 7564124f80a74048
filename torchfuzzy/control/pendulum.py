"""Gymnasium's ``Pendulum-v1`` swing-up as a batched torch plant: a second, standard
control task for the library's controllers (ADHDP, TD critics with evaluator-based
control), with no dependency on Gymnasium.

The dynamics are Gymnasium's, step for step (``gymnasium.envs.classic_control.pendulum``;
the tests compare the two from the same states and actions): a pole of mass ``m = 1`` and
length ``l = 1`` under gravity ``g = 10``, torque ``u ∈ [−2, 2]``, time step ``dt = 0.05``,

- ``θ̇' = clip(θ̇ + (3g / 2l · sin θ + 3 / (m l²) · u) · dt, −8, 8)``, ``θ' = θ + θ̇' · dt``;
- reward ``−(normalize(θ)² + 0.1 θ̇² + 0.001 u²)`` (``θ = 0`` is upright);
- no terminal state; an episode is truncated after 200 steps.

A plant state is ``(θ, θ̇)`` (Gymnasium's internal state; its observation is ``(cos θ,
sin θ, θ̇)``, see :func:`state_from_observation`).  Gymnasium's action space is float32 and
its arithmetic rounds the torque terms in float32; :class:`Pendulum` does the same, so
that the two agree to the last bit in float64.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from torchfuzzy.control.blocks import Plant, PlantStep

MAX_SPEED, MAX_TORQUE, DT, G, M, L = 8.0, 2.0, 0.05, 10.0, 1.0, 1.0
#: Gymnasium's episode length (its ``TimeLimit``)
EPISODE_STEPS = 200
#: Gymnasium's reset distribution: ``θ ~ U(−π, π)``, ``θ̇ ~ U(−1, 1)``
RESET_HIGH = (math.pi, 1.0)


def angle_normalize(theta: Tensor) -> Tensor:
    """Angles into ``[−π, π)``, as Gymnasium computes them for the cost."""
    return ((theta + math.pi) % (2 * math.pi)) - math.pi


def _torque(action: Tensor) -> Tensor:
    """The clipped torque in float32, as Gymnasium's float32 action array carries it."""
    return action[:, 0].to(torch.float32).clamp(-MAX_TORQUE, MAX_TORQUE)


def pendulum_cost(state: Tensor, action: Tensor) -> Tensor:
    """``(B,)`` the cost of each ``(state, action)``: Gymnasium's reward negated."""
    theta, speed = state[:, 0], state[:, 1]
    u = _torque(action)
    effort = (0.001 * u**2).to(state.dtype)  # float32 in Gymnasium too
    return angle_normalize(theta) ** 2 + 0.1 * speed**2 + effort


def pendulum_reward(state: Tensor, action: Tensor, step: PlantStep | None = None) -> Tensor:
    """The rewarder of the pendulum (a :class:`~torchfuzzy.control.Rewarder`'s function):
    ``−cost`` of the step taken from ``state``."""
    return -pendulum_cost(state, action)


class Pendulum(Plant):
    """The batched pendulum: ``(θ, θ̇), (u,) → (θ', θ̇')``, never terminated; ``info``
    carries each transition's ``cost`` (the reward negated).

    Args:
        dtype, device: of the states it makes (float64 for Gymnasium's arithmetic).
    """

    def __init__(self, dtype: torch.dtype = torch.float64, device=None) -> None:
        super().__init__(2, 1)
        # a Function's dtype and device follow its tensors
        self.register_buffer("_anchor", torch.zeros(0, dtype=dtype, device=device))

    def transition(self, state: Tensor, action: Tensor) -> PlantStep:
        self.check_pair(state, action)
        if not bool(torch.isfinite(state).all()) or not bool(torch.isfinite(action).all()):
            raise ValueError("the pendulum's states and actions must be finite")
        theta, speed = state[:, 0], state[:, 1]
        torque = (3.0 / (M * L**2) * _torque(action)).to(state.dtype)  # float32, as Gymnasium
        speed = speed + (3 * G / (2 * L) * torch.sin(theta) + torque) * DT
        speed = speed.clamp(-MAX_SPEED, MAX_SPEED)
        theta = theta + speed * DT
        done = torch.zeros(state.shape[0], dtype=torch.bool, device=state.device)
        return PlantStep(
            next_state=torch.stack([theta, speed], -1),
            terminated=done,
            info={"cost": pendulum_cost(state, action)},
        )


def pendulum_features(state: Tensor) -> Tensor:
    """``(θ, θ̇)`` → ``(cos θ, sin θ, θ̇ / 8)``: Gymnasium's observation, the speed scaled
    to ``[−1, 1]`` so that every input of a critic or actor spans the same range."""
    return torch.stack([state[:, 0].cos(), state[:, 0].sin(), state[:, 1] / MAX_SPEED], -1)


def state_from_observation(observation: Tensor) -> Tensor:
    """Gymnasium's observations ``(B, 3)`` ``(cos θ, sin θ, θ̇)`` → plant states ``(θ, θ̇)``
    (``θ`` in ``(−π, π]``)."""
    if observation.dim() != 2 or observation.shape[1] != 3:
        raise ValueError(f"observations must have shape (B, 3), got {tuple(observation.shape)}")
    obs = observation.to(torch.float64)
    return torch.stack([torch.atan2(obs[:, 1], obs[:, 0]), obs[:, 2]], -1)


def sample_states(
    count: int,
    generator: torch.Generator | None = None,
    high: tuple[float, float] = (math.pi, MAX_SPEED),
    dtype: torch.dtype = torch.float64,
) -> Tensor:
    """``(count, 2)`` states uniform in ``[−high, high]`` — by default every angle and
    speed (the states dreams start from); :data:`RESET_HIGH` is Gymnasium's reset."""
    u = torch.rand(count, 2, generator=generator, dtype=torch.float64) * 2 - 1
    return (u * torch.tensor(high, dtype=torch.float64)).to(dtype)
