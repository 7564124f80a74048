"""The arm's side of the critics (thesis §8.3): features, the value of a path
that ends short, collision states for wall nodes, the candidate check of the action search,
and the value error against the exact planner.

- :func:`angle_features`: ``(sin q, cos q)``; a state at +π and one at −π are the same
  point, so every critic sees the joint space's wrap-around.
- :func:`distance_values`, :func:`end_values`: the value of a path's final state when it
  ends short of the goal (0 by default; the thesis's distance rule on request).
- :func:`path_dataset`: fractured GA paths → the single-pass samples of
  :func:`torchfuzzy.control.values.value_samples`.
- :func:`collision_states`: random colliding states (the zero-value wall nodes of §8.3.5).
- :func:`straight_move_clear`: the search's ``feasible``: the straight move to a candidate
  does not stop at a contact.
- :func:`value_error`: the critic's RMSE against the planner's exact value over the
  reachable free grid states, and near obstacles separately.
- :func:`value_slice_image`: a slice of a value function beside the exact one.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from arm_env.exploration.explore import Fractured
from arm_env.planning.planner import Plan
from arm_env.world.sim import ArmSim, wrap_angle
from torchfuzzy._validation import check_size
from torchfuzzy.control.values import path_ends, path_values, value_samples

#: states whose arm lies within this many cells of an obstacle count as near obstacles
NEAR_OBSTACLE_CELLS = 1.0


def angle_features(q: Tensor) -> Tensor:
    """``(..., n)`` joint angles → ``(..., 2n)`` ``[sin q, cos q]``."""
    return torch.cat([q.sin(), q.cos()], -1)


def angle_circles(n: int) -> tuple[tuple[int, int], ...]:
    """The ``(sin, cos)`` pairs of :func:`angle_features` of ``n`` joints (an NNC's
    ``circles``)."""
    return tuple((i, n + i) for i in range(n))


def tip_speed(sim: ArmSim) -> float:
    """The farthest the tip can travel in one control step (cells): every joint turning by
    ``max_step`` moves the tip by at most ``max_step`` times the joint's reach."""
    lengths = list(sim.params.lengths)
    reach = sum(sum(lengths[j:]) for j in range(len(lengths)))
    return sim.max_step * reach


#: how a path that ends short of the goal values its final state (:func:`end_values`)
END_RULES = ("zero", "distance")


def distance_values(
    sim: ArmSim, distance: Tensor, gamma: float = 0.97, goal_value: float = 100.0
) -> Tensor:
    """The value of a state a path ends in short of the goal, from its smoothed distance to
    the goal (cells): ``goal_value · γ^k`` with ``k = max(1, ⌈D / s⌉)``, ``s`` the tip's top
    speed (:func:`tip_speed`) — as if the tip could close the remaining distance in a
    straight line at full speed, at least one step away.  Falls with the distance, never
    reaches ``goal_value``, and is 0 (to rounding) where the goal cannot be reached
    (distance ``H · W``)."""
    k = torch.ceil(distance / tip_speed(sim)).clamp_min(1)
    return goal_value * gamma**k


def end_values(
    sim: ArmSim,
    fractured: Fractured,
    gamma: float = 0.97,
    goal_value: float = 100.0,
    rule: str = "zero",
) -> Tensor:
    """``(P,)`` the value of each fractured path's final state, used where the path ends
    short of the goal.

    - ``"zero"`` (the default): 0.  A path that did not reach the goal shows no way to it, so
      none of its states is credited with one; the Ant-Q continuation still raises those of
      its states that meet a node of a path that did reach the goal.
    - ``"distance"``: :func:`distance_values` of the final distance — the thesis's rule
      (§8.3.3: the highest value of a path "resembles the overall fitness" of its GA
      solution).  Walking such a path back from its end makes its *end* the best state on
      it: where the GA was stuck (pushing against an obstacle a cell or two from the goal,
      the goal many steps away around it) the critic gets a local maximum worth about one
      step to the goal, and evaluator-based control stops there (the README gives the
      figures: every failure of the distance rule on ``wall`` ended at such a state).
    """
    if rule not in END_RULES:
        raise ValueError(f"rule must be one of {', '.join(END_RULES)}, got {rule!r}")
    paths = int(fractured.path.max()) + 1 if fractured.path.numel() else 0
    distance = fractured.next_distance.new_zeros(paths)
    if rule == "zero":
        return distance
    last = path_ends(fractured.path)
    distance[fractured.path[last]] = fractured.next_distance[last]
    return distance_values(sim, distance, gamma, goal_value)


def path_dataset(
    sim: ArmSim,
    fractured: Fractured,
    gamma: float = 0.97,
    goal_value: float = 100.0,
    end_rule: str = "zero",
) -> tuple[Tensor, Tensor, Tensor]:
    """Fractured paths → ``(states (S, n), values (S,), path (S,))``: each path walked from
    its final state to its start, states valued by :func:`~torchfuzzy.control.values.path_values`
    with :func:`end_values` (``end_rule``) for paths that end short."""
    end = end_values(sim, fractured, gamma, goal_value, end_rule)
    values = path_values(fractured.transitions, fractured.path, end, gamma, goal_value)
    return value_samples(fractured.transitions, fractured.path, values, end, gamma, goal_value)


def collision_states(sim: ArmSim, count: int, generator: torch.Generator | None = None) -> Tensor:
    """``(count, n)`` states drawn uniformly from the colliding configurations."""
    check_size(count, "count", minimum=0)
    kept, total = [], 0
    for _ in range(1000):
        if total >= count:
            break
        q = torch.rand(max(64, 4 * (count - total)), sim.n_joints, generator=generator)
        q = wrap_angle((q.to(dtype=sim.dtype, device=sim.device) * 2 - 1) * math.pi)
        q = q[sim.collides(q)]
        kept.append(q)
        total += q.shape[0]
    else:
        raise RuntimeError("could not find colliding states (is the map empty?)")
    return torch.cat(kept)[:count] if kept else sim.lengths.new_zeros(0, sim.n_joints)


def straight_move_clear(sim: ArmSim) -> Callable[[Tensor, Tensor], Tensor]:
    """The search's ``feasible`` (:class:`torchfuzzy.control.StateSearch`): ``(state (B, S),
    target (B, K, n)) → (B, K)`` the straight joint-space move from the state's joint angles
    to the target does not stop at a contact (the simulator's continuous collision)."""
    n = sim.n_joints

    def feasible(state: Tensor, target: Tensor) -> Tensor:
        b, k, _ = target.shape
        q = state[:, None, :n].expand(b, k, n)
        return ~sim.advance(q, wrap_angle(target - q))[1]

    return feasible


@dataclass
class ValueReference:
    """What :func:`value_error` compares against, computed once per plan: the reachable free
    grid states ``(G, n)``, their exact values ``(G,)`` and whether each lies within
    :data:`NEAR_OBSTACLE_CELLS` of an obstacle or the map edge ``(G,)``."""

    states: Tensor
    exact: Tensor
    near: Tensor


def value_reference(
    plan: Plan, gamma: float = 0.97, goal_value: float = 100.0, chunk: int = 1 << 15
) -> ValueReference:
    """The grid and exact values of :func:`value_error` (one clearance pass over the grid)."""
    states = plan.grid_state((plan.steps >= 0).nonzero())
    clearance = torch.cat([plan.sim.clearance(part) for part in states.split(chunk)])
    return ValueReference(
        states, plan.value(states, gamma, goal_value), clearance < NEAR_OBSTACLE_CELLS
    )


def value_error(
    plan: Plan,
    value: Callable[[Tensor], Tensor],
    gamma: float = 0.97,
    goal_value: float = 100.0,
    chunk: int = 1 << 15,
    reference: ValueReference | None = None,
) -> dict[str, float]:
    """RMSE of ``value`` (joint angles ``(N, n)`` → ``(N,)``) against the exact value
    ``goal_value · γ^steps`` over the reachable free grid states, over those whose arm lies
    within :data:`NEAR_OBSTACLE_CELLS` of an obstacle or the map edge (``near``), and over the
    rest (``far``).  Pass ``reference`` (:func:`value_reference` of the same plan, γ and goal
    value) to measure several critics, or one critic often, without recomputing the grid."""
    if reference is None:
        reference = value_reference(plan, gamma, goal_value, chunk)
    states, exact, near = reference.states, reference.exact, reference.near
    with torch.no_grad():
        guess = torch.cat([value(part).reshape(-1) for part in states.split(chunk)])
    error = (guess.double() - exact.double()).square()

    def rmse(mask):
        return float(error[mask].mean().sqrt()) if bool(mask.any()) else math.nan

    everything = torch.ones_like(near)
    return {
        "value_rmse": rmse(everything),
        "value_rmse_near_obstacles": rmse(near),
        "value_rmse_far_from_obstacles": rmse(~near),
        "value_states": int(states.shape[0]),
        "value_states_near_obstacles": int(near.sum()),
    }


def _slice_index(plan: Plan, last_joint: float) -> int:
    """The grid index of the later joints nearest ``last_joint``."""
    return int(round(last_joint / plan.resolution)) % plan.points_per_joint


def value_slice(
    plan: Plan, value: Callable[[Tensor], Tensor], last_joint: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The critic's and the exact value over the grid's ``(q1, q2)`` plane at the grid value
    of the last joints nearest ``last_joint``: two ``(m, m)`` arrays indexed ``[q2, q1]`` in
    increasing angle, NaN where the state collides, and the ``m`` angles of either axis."""
    sim = plan.sim
    m = plan.points_per_joint
    fixed = _slice_index(plan, last_joint)
    i, j = torch.meshgrid(torch.arange(m), torch.arange(m), indexing="ij")
    index = torch.stack([i, j] + [torch.full_like(i, fixed)] * (sim.n_joints - 2), -1)
    index = index.reshape(-1, sim.n_joints).to(sim.device)
    states = plan.grid_state(index)
    free = plan.free[tuple(index.unbind(-1))]
    with torch.no_grad():
        guess = value(states).reshape(-1).double().cpu()
    exact = plan.value(states).double().cpu()
    guess[~free.cpu()] = math.nan
    exact[~free.cpu()] = math.nan
    angles = plan.grid_state(torch.arange(m)[:, None]).reshape(-1).double().cpu()
    order = angles.argsort()  # grid index → angle wraps at π: the axes in increasing angle
    guess, exact = (v.reshape(m, m)[order][:, order].T.numpy() for v in (guess, exact))
    return guess, exact, angles[order].numpy()


def value_slice_image(
    plan: Plan,
    value: Callable[[Tensor], Tensor],
    last_joint: float = 0.0,
    goal_value: float = 100.0,
) -> np.ndarray:
    """:func:`value_slice` drawn: the critic's value (left) beside the exact one (right) on
    one colour scale ``[0, goal_value]`` with its colour bar, the joint angles ``q1``, ``q2``
    on the axes in radians, states that collide black."""
    from arm_env.pictures.charts import value_maps_chart

    guess, exact, angles = value_slice(plan, value, last_joint)
    half = plan.resolution / 2
    extent = (angles[0] - half, angles[-1] + half, angles[0] - half, angles[-1] + half)
    shown = float(plan.grid_state(torch.tensor([_slice_index(plan, last_joint)]))[0])
    title = f"value over (q1, q2), the later joints at {shown:.2f} rad"
    maps = {"critic": guess, "exact (planner)": exact}
    return value_maps_chart(maps, extent, goal_value, "q1 (rad)", "q2 (rad)", title)
