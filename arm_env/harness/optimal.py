"""The reference of the harness (:mod:`arm_env.harness.evaluate`): how many control steps an
optimal controller needs from a continuous start, bounded from both sides on the planner's
fine grid (:mod:`arm_env.planning.planner`).

- :func:`optimal_steps`, the reference: a lower bound.  A continuous path of ``T`` control
  steps, rounded state by state to the nearest grid state, is ``T`` grid moves (a joint
  that turns at most ``max_step = reach`` grid steps rounds to a move of at most ``reach``)
  from the grid state nearest the start to one within half a grid step of the goal cell:
  the planner's ``bound`` table counts those moves over the free grid states (exact in
  free space; see below for a path that grazes an obstacle).
- :func:`planner_steps`, what the planner's own path takes: one control step to the best
  grid state within reach, the optimal grid path from there, its last step entering the
  goal cell off the grid where that is shorter (:func:`~arm_env.planning.planner.goal_entry`) —
  the path :func:`planner_controller` takes, an upper bound on the limit.

The harness does not take either table's word for reachability: :func:`executed_planner_steps`
runs :func:`planner_controller` from the starts in the simulator, and a start counts as
reachable only where that executed path (or the judged controller's own trial) reaches the
goal — every move of the reference is one the simulator made.

The limit lies between the two: on ``wall`` they differ by 0.8 steps on average (12.7 and
13.5 over the harness's 500 starts), and the exact critic's search of the step box takes
13.3 — fewer than the planner's path from a quarter of the starts, fewer than the bound from
2 of them (a path that grazes an obstacle, where the rounded path would pass a grid state
touching it, which the bound's grid search does not follow).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from arm_env.control.plant import ArmPlant, Controller, split_state, with_goals
from arm_env.planning.planner import Plan, goal_entry
from arm_env.world.sim import wrap_angle
from torchfuzzy.control import rollout


def _corners(plan: Plan, q: Tensor) -> Tensor:
    """The ``2^n`` grid indices of the grid cell around each ``q`` ``(N, n)`` → ``(N, 2^n, n)``."""
    n, m = q.shape[-1], plan.points_per_joint
    low = torch.floor(wrap_angle(q) / plan.resolution).long()  # (N, n)
    bits = torch.cartesian_prod(*[torch.tensor([0, 1], device=q.device)] * n).reshape(-1, n)
    return torch.remainder(low[:, None, :] + bits, m)


def _within_reach(plan: Plan, q: Tensor) -> tuple[Tensor, Tensor]:
    """The grid indices ``(N, K, n)`` around each ``q`` ``(N, n)`` that might lie within one
    control step, and whether each does (``(N, K)`` bool: every joint within ``max_step``,
    wrapped, to 1e-6 rad: the rounding of a step that ended on a grid state).  Per joint the
    ``2 reach + 2`` grid points upwards from ``floor(q / resolution) − reach`` cover every
    grid point in reach, ``K = (2 reach + 2)^n`` in all."""
    n, m, res = q.shape[-1], plan.points_per_joint, plan.resolution
    span = 2 * plan.reach + 2
    low = torch.floor(wrap_angle(q) / res).long() - plan.reach  # (N, n)
    offsets = torch.arange(span, device=q.device)
    grid = torch.cartesian_prod(*[offsets] * n).reshape(-1, n)  # (K, n)
    index = low[:, None, :] + grid  # unwrapped: index · res is near q
    near = (index.to(q.dtype) * res - wrap_angle(q)[:, None]).abs() <= plan.sim.max_step + 1e-6
    return torch.remainder(index, m), near.all(-1)


def _first_steps(plan: Plan, q: Tensor) -> tuple[Tensor, Tensor]:
    """For each start, the steps to the goal through each grid state within one control step
    (``inf`` where it is out of reach, not free, not reachable, or the step to it is
    blocked) and those grid states' indices ``(N, K, n)``."""
    sim = plan.sim
    index, near = _within_reach(plan, q)
    steps = plan.steps[tuple(index.unbind(-1))]
    candidate = near & plan.free[tuple(index.unbind(-1))] & (steps >= 0)
    rows, cols = candidate.nonzero(as_tuple=True)  # check the steps of the candidates only
    target = plan.grid_state(index[rows, cols])
    ok = torch.zeros_like(candidate)
    ok[rows, cols] = ~sim.blocked(q[rows], wrap_angle(target - q[rows]))
    count = torch.where(ok, steps.double(), math.inf)
    return count, index


def optimal_steps(plan: Plan, q: Tensor) -> Tensor:
    """The reference for continuous starts ``q`` ``(N, n)``, a lower bound (module
    docstring): 0 in the goal cell, else at least 1 and the planner's ``bound`` at the grid
    state nearest ``q`` — or, where that grid state is not free or not reached (next to an
    obstacle), the least bound over the corners of ``q``'s grid cell (``inf``: none reaches
    the goal, and neither can any controller)."""
    q = plan.sim.check_state(q)
    bound = torch.where(plan.bound >= 0, plan.bound.double(), math.inf)
    nearest = bound[tuple(plan.grid_index(q).unbind(-1))]
    corners = bound[tuple(_corners(plan, q).unbind(-1))].amin(1)
    best = torch.where(torch.isfinite(nearest), nearest, corners)
    return torch.where(plan.sim.reached(q, plan.goal), 0.0, best.clamp_min(1))


def planner_steps(plan: Plan, q: Tensor) -> Tensor:
    """What the planner's own path takes from continuous starts ``q`` ``(N, n)`` (module
    docstring): 0 in the goal cell, 1 where one step of the entry lattice enters it
    (:func:`~arm_env.planning.planner.goal_entry`), else one collision-free control step to a grid
    state in reach plus the optimal grid path from there, the best over those grid states
    (``inf``: none reaches the goal)."""
    q = plan.sim.check_state(q)
    count, _ = _first_steps(plan, q)
    best = 1 + count.amin(1)
    enters, _ = goal_entry(plan.sim, q, plan.goal)
    best = torch.where(enters, 1.0, best)
    return torch.where(plan.sim.reached(q, plan.goal), 0.0, best)


def planner_controller(plan: Plan) -> Controller:
    """The optimal controller the reference describes: into the goal where one step of the
    entry lattice gets there, else to the grid state in reach with the fewest steps left
    (from a grid state, the planner's best move; from an off-grid start, onto the grid)."""
    sim = plan.sim

    def control(state: Tensor) -> Tensor:
        q, _ = split_state(state, sim.n_joints)
        count, index = _first_steps(plan, q)
        target = plan.grid_state(index[torch.arange(q.shape[0]), count.argmin(1)])
        enters, move = goal_entry(sim, q, plan.goal)
        return torch.where(enters[:, None], move, wrap_angle(target - q))

    return control


def executed_planner_steps(plan: Plan, q: Tensor) -> Tensor:
    """The control steps :func:`planner_controller` takes from starts ``q`` ``(N, n)`` when
    the simulator executes them (``inf`` where its path does not reach the goal; 0 in the
    goal cell): the planner's reference as the arm makes it, not as the grid claims it.
    Only starts the table calls reachable (:func:`planner_steps`) are run, for at most
    twice the table's longest count.  One batched rollout; on ``wall`` 500 starts take
    about 0.7 s."""
    sim = plan.sim
    q = sim.check_state(q)
    claimed = planner_steps(plan, q)
    out = torch.where(claimed == 0, 0.0, math.inf).to(torch.float64)
    rows = (torch.isfinite(claimed) & (claimed > 0)).nonzero().squeeze(1)
    if rows.numel() == 0:
        return out
    horizon = 2 * int(claimed[rows].max())
    with torch.no_grad():
        goal = sim.goal if plan.goal is None else plan.goal  # the plan's goal, the arm's
        done = rollout(planner_controller(plan), ArmPlant(sim), with_goals(q[rows], goal), horizon)
    reached = done.terminated.any(0)
    steps = done.alive.sum(0).double()
    out[rows] = torch.where(reached, steps, math.inf)
    return out


def certify(bound: Tensor, planned: Tensor, steps: Tensor, reached: Tensor) -> Tensor:
    """The reference steps of trials that took ``steps`` and ``reached`` the goal or not,
    given a ``bound`` on the fewest steps and the ``planned`` steps a planner's path took
    as the simulator executed it (``inf``: none reached): float64 ``(N,)``, finite exactly
    where the executed plan or the trial itself reached the goal — the smaller of bound and
    plan, or the trial's own steps where neither has a finite count."""
    optimal = torch.minimum(bound.double(), planned.double())
    optimal = torch.where(torch.isfinite(optimal), optimal, steps.double())
    return torch.where(torch.isfinite(planned) | reached, optimal, math.inf)
