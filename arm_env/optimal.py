"""The reference of the harness (:mod:`arm_env.evaluate`): how many control steps an
optimal controller needs from a continuous start — one collision-free control step to a
corner of the start's grid cell and the exact planner's optimal grid path from there — and
the controller that takes that path (:func:`planner_controller`)."""

from __future__ import annotations

import math

import torch
from torch import Tensor

from arm_env.planner import Plan
from arm_env.plant import Controller, split_state
from arm_env.sim import wrap_angle


def _corners(plan: Plan, q: Tensor) -> Tensor:
    """The ``2^n`` grid indices of the grid cell around each ``q`` ``(N, n)`` → ``(N, 2^n, n)``."""
    n, m = q.shape[-1], plan.points_per_joint
    low = torch.floor(wrap_angle(q) / plan.resolution).long()  # (N, n)
    bits = torch.cartesian_prod(*[torch.tensor([0, 1], device=q.device)] * n).reshape(-1, n)
    return torch.remainder(low[:, None, :] + bits, m)


def _first_steps(plan: Plan, q: Tensor) -> tuple[Tensor, Tensor]:
    """For each start, the steps to the goal through each corner of its grid cell (``inf``
    where the corner is not free, not reachable, or the step to it is blocked) and the
    corners ``(N, 2^n, n)``."""
    sim = plan.sim
    corners = _corners(plan, q)
    target = plan.grid_state(corners)  # (N, C, n)
    dq = wrap_angle(target - q[:, None])
    ok = ~sim.blocked(q[:, None].expand_as(dq), dq)
    steps = plan.steps[tuple(corners.unbind(-1))]
    free = plan.free[tuple(corners.unbind(-1))]
    count = torch.where(ok & free & (steps >= 0), steps.double(), math.inf)
    return count, corners


def optimal_steps(plan: Plan, q: Tensor) -> Tensor:
    """The reference for continuous starts ``q`` ``(N, n)``: 0 in the goal cell, else one
    collision-free control step to a corner of the start's grid cell plus the optimal grid
    path from that corner, the best over the corners (``inf``: none reaches the goal)."""
    q = plan.sim.check_state(q)
    count, _ = _first_steps(plan, q)
    best = 1 + count.amin(1)
    goal = None if plan.goal is None else plan.goal
    return torch.where(plan.sim.reached(q, goal), 0.0, best)


def planner_controller(plan: Plan) -> Controller:
    """The optimal controller the reference describes: from an off-grid state one step to
    the best corner of its grid cell, then along an optimal grid path (the move to a
    neighbour with the fewest steps left, among the allowed ones)."""
    sim, moves = plan.sim, plan.moves
    m = plan.points_per_joint

    def control(state: Tensor) -> Tensor:
        q, _ = split_state(state, sim.n_joints)
        index = plan.grid_index(q)
        on_grid = (wrap_angle(plan.grid_state(index) - q).abs() < 1e-6).all(-1)
        # on the grid: the allowed move with the fewest steps left
        after = torch.remainder(index[:, None, :] + moves, m)  # (N, K, n)
        left = plan.steps[tuple(after.unbind(-1))].double()
        allowed = plan.allowed[(slice(None), *index.unbind(-1))].T  # (N, K)
        left = torch.where(allowed & (left >= 0), left, math.inf)
        grid_target = plan.grid_state(after[torch.arange(q.shape[0]), left.argmin(1)])
        # off the grid: the best corner
        count, corners = _first_steps(plan, q)
        corner_target = plan.grid_state(corners[torch.arange(q.shape[0]), count.argmin(1)])
        target = torch.where(on_grid[:, None], grid_target, corner_target)
        return wrap_angle(target - q)

    return control
