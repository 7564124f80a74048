"""Episodes on the arm in the gymnax shape (thesis Table 1.1): a torch state with a
leading batch dimension and pure functions ``reset``, ``observe`` and ``step``.

The stateless simulator (:class:`~arm_env.world.sim.ArmSim`: ``step(q, dq)``, ``collides``,
``forward_kinematics``, ``distance``, ``sample_free``) is the physics; an episode adds a
goal per arm and a clock, and tells ``terminated`` (the tip reached the goal cell) from
``truncated`` (the time limit).  The evaluation harness, the Gymnasium adapter and the
control plant all run on this one API.

Example:
    >>> sim = ArmSim("wall")
    >>> episodes = ArmEpisodes(sim, horizon=50)
    >>> state = episodes.reset(4, torch.Generator().manual_seed(0))
    >>> state, out = episodes.step(state, torch.zeros(4, 3))
    >>> out.terminated.shape, out.observation.shape
    (torch.Size([4]), torch.Size([4, 10]))
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from arm_env.world.sim import ArmSim
from torchfuzzy._validation import check_size
from torchfuzzy.records import TensorRecord

#: the reward's goal bonus and contact penalty (:func:`progress_reward`)
GOAL_BONUS = 100.0
BLOCKED_PENALTY = 1.0


def progress_reward(
    sim: ArmSim,
    before: Tensor,
    after: Tensor,
    effort: Tensor,
    reached: Tensor,
    blocked: Tensor,
    goal_bonus: float = GOAL_BONUS,
    blocked_penalty: float = BLOCKED_PENALTY,
) -> Tensor:
    """The arm's reward for one control step, the same for every learner and environment:
    progress in the smoothed obstacle-aware distance (``before − after``, cells), minus the
    simulator's effort weight times the step's effort (``Σ |Δq|``), plus ``goal_bonus`` on
    reaching the goal and minus ``blocked_penalty`` for a step that stopped at a contact.
    Summed over an episode the progress terms telescope: the distance covered."""
    reward = before - after - sim.params.effort_weight * effort
    return (
        reward + goal_bonus * reached.to(reward.dtype) - blocked_penalty * blocked.to(reward.dtype)
    )


@dataclass
class ArmState(TensorRecord):
    """One state per arm.

    Attributes:
        q: ``(B, n)`` joint angles.
        goal: ``(B, 2)`` long goal cells ``(row, col)``.
        elapsed: ``(B,)`` long control steps taken in the episode.
    """

    q: Tensor
    goal: Tensor
    elapsed: Tensor


@dataclass
class EpisodeStep(TensorRecord):
    """What :meth:`ArmEpisodes.step` reports, per arm (Table 1.1 and the episode's end).

    Attributes:
        observation: ``(B, 3n + 1)`` after the step (see :meth:`ArmEpisodes.observe`).
        reward: ``(B,)`` :func:`progress_reward`.
        terminated: ``(B,)`` the tip is in the goal cell.
        truncated: ``(B,)`` the time limit was reached first.
        blocked: ``(B,)`` the step stopped short at a contact (or did not move).
        distance: ``(B,)`` smoothed obstacle-aware distance to the goal (cells).
        effort: ``(B,)`` ``Σ |Δq|`` executed.
    """

    observation: Tensor
    reward: Tensor
    terminated: Tensor
    truncated: Tensor
    blocked: Tensor
    distance: Tensor
    effort: Tensor


class ArmEpisodes:
    """Episodes of at most ``horizon`` control steps on ``sim``.

    Args:
        sim: the simulator.
        horizon: the time limit (control steps); ``truncated`` when it is reached.  ``None``:
            no limit here (a Gymnasium ``TimeLimit`` wrapper keeps it instead).
    """

    def __init__(self, sim: ArmSim, horizon: int | None = 50) -> None:
        if horizon is not None:
            check_size(horizon, "horizon (an int, or None for no limit)")
        self.sim, self.horizon = sim, horizon

    @property
    def observation_size(self) -> int:
        return 3 * self.sim.n_joints + 1

    def default_goal(self, batch: int) -> Tensor:
        if self.sim.goal is None:
            raise ValueError(f"map {self.sim.map.name!r} has no goal; pass goal=(row, col) cells")
        return self.sim.goal.expand(batch, 2).clone()

    def reset(
        self,
        batch: int,
        generator: torch.Generator | None = None,
        goal: Tensor | None = None,
        q: Tensor | None = None,
    ) -> ArmState:
        """``batch`` episodes from uniformly random collision-free states with the tip
        outside the goal cell (or from ``q``: finite, free, outside the goal), goals ``goal``
        ``(batch, 2)`` (default the map's)."""
        check_size(batch, "batch")
        goal = self.default_goal(batch) if goal is None else self._check_goal(goal, batch)
        if q is None:
            q = self._sample_outside(goal, generator)
        else:
            q = self.sim.check_state(q).expand(batch, self.sim.n_joints).clone()
            self.sim.check_starts(q, goal)  # finite, free, outside the goal
        elapsed = torch.zeros(batch, dtype=torch.long, device=self.sim.device)
        return ArmState(q=q, goal=goal, elapsed=elapsed)

    def restart(self, state: ArmState, mask: Tensor, generator=None) -> ArmState:
        """``state`` with the arms where ``mask`` ``(B,)`` is True started again: a fresh
        random start (as :meth:`reset` draws it, for the whole batch) and a zeroed clock,
        the goal kept — the autoreset of the vector environments."""
        fresh = self.reset(state.q.shape[0], generator, goal=state.goal)
        return state.replace(
            q=torch.where(mask[:, None], fresh.q, state.q),
            elapsed=torch.where(mask, 0, state.elapsed),
        )

    def _sample_outside(self, goal: Tensor, generator) -> Tensor:
        """Uniform collision-free states with each tip outside its own goal cell."""
        return self.sim.sample_free(goal.shape[0], generator, outside_goal=True, goal=goal)

    def _check_goal(self, goal: Tensor, batch: int) -> Tensor:
        if not isinstance(goal, Tensor) or goal.is_floating_point() or goal.shape[-1:] != (2,):
            raise ValueError("goal must be an integer tensor of (row, col) cells, shape (..., 2)")
        goal = goal.to(self.sim.device).long().expand(batch, 2).clone()
        rows, cols = goal.unbind(-1)
        if bool(
            ((rows < 0) | (rows >= self.sim.height) | (cols < 0) | (cols >= self.sim.width)).any()
        ):
            raise ValueError(f"goal cells must lie on the {self.sim.height}×{self.sim.width} map")
        return goal

    def observe(self, state: ArmState) -> Tensor:
        """Table 1.1: the ``n`` joint angles, the x-y of every joint after the base and of
        the tip (``2n``) and the smoothed distance to the goal — ``(B, 3n + 1)``."""
        points = self.sim.forward_kinematics(state.q)[:, 1:].flatten(1)
        distance = self.sim.distance(state.q, state.goal)[:, None]
        return torch.cat([state.q, points, distance], 1)

    def step(self, state: ArmState, action: Tensor) -> tuple[ArmState, EpisodeStep]:
        """One control step of every arm (``action`` ``(B, n)``, clipped to ``±max_step``;
        a non-finite action leaves its arm where it is, blocked)."""
        before = self.sim.distance(state.q, state.goal)
        result = self.sim.step(state.q, action, state.goal)
        reward = progress_reward(
            self.sim, before, result.distance, result.effort, result.reached, result.blocked
        )
        elapsed = state.elapsed + 1
        terminated = result.reached
        if self.horizon is None:
            truncated = torch.zeros_like(terminated)
        else:
            truncated = (elapsed >= self.horizon) & ~terminated
        nxt = ArmState(q=result.q, goal=state.goal, elapsed=elapsed)
        points = result.points[:, 1:].flatten(1)
        observation = torch.cat([result.q, points, result.distance[:, None]], 1)
        return nxt, EpisodeStep(
            observation=observation,
            reward=reward,
            terminated=terminated,
            truncated=truncated,
            blocked=result.blocked,
            distance=result.distance,
            effort=result.effort,
        )
