"""The arm as a block of the controller architecture (:mod:`torchfuzzy.control`): plant,
fixed model and rewarder.

A plant state is one tensor per arm, ``(B, n + 2)``: the ``n`` joint angles and the goal
cell ``(row, col)`` as floats — the goal travels with the state, so that dreaming can
preset random goals and local controllers can read theirs.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from arm_env.control.episode import BLOCKED_PENALTY, GOAL_BONUS, ArmState, progress_reward
from arm_env.world.sim import ArmSim
from torchfuzzy.control import Plant, PlantStep

#: a controller of the arm: plant states ``(B, n + 2)`` → actions ``(B, n)``
Controller = Callable[[Tensor], Tensor]


def plant_state(state: ArmState) -> Tensor:
    """An episode state as the plant's ``(B, n + 2)`` tensor."""
    return torch.cat([state.q, state.goal.to(state.q.dtype)], -1)


def with_goals(q: Tensor, goals: Tensor) -> Tensor:
    """Joint angles ``(B, n)`` and goal cells ``(B, 2)`` (or one ``(2,)`` for all) → plant
    states ``(B, n + 2)``."""
    return torch.cat([q, goals.to(device=q.device, dtype=q.dtype).expand(q.shape[0], 2)], -1)


def with_map_goal(sim: ArmSim, q: Tensor) -> Tensor:
    """Joint angles ``(B, n)`` → plant states ``(B, n + 2)`` with the map's goal."""
    return with_goals(q, sim.goal)


def split_state(state: Tensor, n_joints: int) -> tuple[Tensor, Tensor]:
    """A plant state → joint angles ``(B, n)`` and goal cells ``(B, 2)`` long."""
    return state[:, :n_joints], state[:, n_joints:].round().long()


class ArmPlant(Plant):
    """:meth:`ArmSim.step <arm_env.world.sim.ArmSim.step>` as a plant (or, on a second simulator
    of the same map, as the fixed model): ``(q, goal), Δq → (q', goal)``, terminated when
    the tip is in the goal cell; ``info`` carries ``blocked``, ``distance`` and ``effort``.
    """

    def __init__(self, sim: ArmSim) -> None:
        super().__init__(sim.n_joints + 2, sim.n_joints)
        self.sim = sim
        # a Function's dtype and device follow its tensors: the plant's are the simulator's
        self.register_buffer("_anchor", torch.zeros(0, device=sim.device, dtype=sim.dtype))

    def transition(self, state: Tensor, action: Tensor) -> PlantStep:
        self.check_pair(state, action)
        q, goal = split_state(state, self.sim.n_joints)
        result = self.sim.step(q, action, goal)
        return PlantStep(
            next_state=torch.cat([result.q, state[:, self.sim.n_joints :]], -1),
            terminated=result.reached,
            info={"blocked": result.blocked, "distance": result.distance, "effort": result.effort},
        )


def arm_reward(
    sim: ArmSim, goal_bonus: float = GOAL_BONUS, blocked_penalty: float = BLOCKED_PENALTY
):
    """The rewarder of the arm: :func:`~arm_env.control.episode.progress_reward` (progress in the
    smoothed obstacle-aware distance, effort, goal bonus, contact penalty) — the reward of
    the episode API and the Gymnasium environments too."""

    def reward(state: Tensor, action: Tensor, step: PlantStep) -> Tensor:
        q, goal = split_state(state, sim.n_joints)
        before = sim.distance(q, goal)
        after = step.info.get("distance")
        if after is None:
            nq, ngoal = split_state(step.next_state, sim.n_joints)
            after = sim.distance(sim.check_state(nq), ngoal)
        effort = step.info.get("effort", action.abs().sum(-1))
        blocked = step.info.get("blocked", torch.zeros_like(step.terminated))
        return progress_reward(
            sim, before, after, effort, step.terminated, blocked, goal_bonus, blocked_penalty
        )

    return reward
