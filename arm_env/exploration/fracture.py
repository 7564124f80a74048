"""Fracturing (thesis §7.2.3): every action of a GA solution cut into equal control steps
of at most ``max_step`` per joint (all joints starting and stopping together), executed with
:meth:`ArmSim.step <arm_env.world.sim.ArmSim.step>` — the path-major transitions critics learn
from (:class:`Fractured`)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from arm_env.world.sim import ArmSim
from torchfuzzy.control import Paths, Transitions
from torchfuzzy.control.values import path_ends


@dataclass
class Fractured(Paths):
    """Every solution's actions as control steps (§7.2.3): the
    :class:`~torchfuzzy.control.Paths` that critics and replay learn from (path ``p`` is
    solution ``p``), with what each step measured.  What :class:`~torchfuzzy.control.Paths`
    does to them (``select``, ``map_states``, ``cat`` of mixed kinds) gives plain paths.

    Attributes:
        transitions: ``(T, ...)`` ``state``, ``action`` (the commanded step), ``reward``
            (the simulator's), ``next_state``, ``terminated`` (the tip is in the goal cell
            after the step), ``truncated`` (the path's last step ends short of the goal),
            ``alive`` (all True).
        path: ``(T,)`` which solution each step belongs to.
        index: ``(T,)`` the step's position in its path (0 first).
        distance, next_distance: ``(T,)`` distance to the goal before and after the step.
        blocked: ``(T,)`` the step stopped short.
    """

    index: Tensor
    distance: Tensor
    next_distance: Tensor
    blocked: Tensor

    def __post_init__(self) -> None:
        super().__post_init__()
        n = self.path.shape[0]
        for name in ("index", "distance", "next_distance", "blocked"):
            if getattr(self, name).shape != (n,):
                raise ValueError(
                    f"{name} must have shape ({n},) like path, got "
                    f"{tuple(getattr(self, name).shape)}"
                )

    @property
    def state(self) -> Tensor:
        return self.transitions.state

    @property
    def action(self) -> Tensor:
        return self.transitions.action

    @property
    def next_state(self) -> Tensor:
        return self.transitions.next_state


def fracture(sim: ArmSim, starts: Tensor, actions: Tensor, goal: Tensor | None = None) -> Fractured:
    """Cut every action ``(P, A, n)`` into its :meth:`ArmSim.control_steps` (``k =
    ⌈max_j |g_j| / max_step⌉`` equal steps) and execute them with :meth:`ArmSim.step` from
    ``starts`` ``(P, n)``.  :func:`arm_env.world.motion.execute` runs an action as exactly
    these steps, so the fractured paths end where :func:`execute` ends, bit for bit.

    All paths advance together, one control step per round; a path whose current action has
    fewer steps idles (its rows are dropped), so the result holds only real steps.
    """
    starts = sim.check_state(starts)
    p, a, n = actions.shape
    steps, deltas = sim.control_steps(actions)
    steps = steps.long()
    rows = []
    q = starts
    distance = sim.distance(q, goal)
    position = torch.zeros(p, dtype=torch.long, device=q.device)
    if p == 0 or a == 0:
        raise ValueError(
            f"fracture needs at least one solution and one action, got actions of shape "
            f"{tuple(actions.shape)}"
        )
    for j in range(a):
        count = steps[:, j]
        delta = deltas[:, j]
        for k in range(int(count.max())):  # rounds; paths with fewer steps idle
            live = k < count
            result = sim.step(q, torch.where(live[:, None], delta, 0.0), goal)
            rows.append(
                (
                    live,
                    position.clone(),
                    q,
                    delta,
                    result.q,
                    distance,
                    result.distance,
                    result.blocked,
                    result.reached,
                    result.reward,
                )
            )
            q = torch.where(live[:, None], result.q, q)
            distance = torch.where(live, result.distance, distance)
            position += live.long()
    live, index, state, action, nxt, dist, next_dist, blocked, reached, reward = (
        torch.stack(t, 0) for t in zip(*rows)
    )  # each (rounds, P, …)
    path = torch.arange(p, device=q.device).expand(live.shape)
    order = live.T.nonzero()  # path-major: (path, round)
    pick = (order[:, 1], order[:, 0])
    path, index = path[pick], index[pick]
    last = path_ends(path)
    terminated = reached[pick]
    transitions = Transitions(
        state=state[pick],
        action=action[pick],
        reward=reward[pick],
        next_state=nxt[pick],
        terminated=terminated,
        truncated=last & ~terminated,
        alive=torch.ones_like(terminated),
    )
    return Fractured(
        transitions=transitions,
        path=path,
        index=index,
        distance=dist[pick],
        next_distance=next_dist[pick],
        blocked=blocked[pick],
    )
