"""Where a controller's steps go: every step of an evaluation judged against the planner's
count of steps left (:func:`arm_env.harness.optimal.planner_steps`) at the state it starts from.

A step *gains* when the count falls by one or more, and is *lost* otherwise: *flat* when the
count stays (the step ended where the planner needs as many steps as before — for the exact
critic, typically a move within a set of equal value), *back* when it rises.  A lost step
is *at an obstacle* when the arm was within ``near`` cells of one (or of the map's edge)
before it.  The first lost step of a trial is where it parts from every optimal path.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from arm_env.harness.evaluate import Evaluation
from arm_env.harness.optimal import planner_steps
from arm_env.planning.planner import Plan


def step_breakdown(plan: Plan, evaluation: Evaluation, near: float = 1.0) -> dict[str, float]:
    """The step accounts of ``evaluation``'s trials that reached the goal from a start the
    planner reaches (module docstring): means per trial of the planner's count at the start
    (``planner``), the steps taken (``steps``), the lost steps (``lost``; ``flat`` and
    ``back``; ``near_obstacle``), the share of trials with no lost step (``optimal_share``)
    and the mean step at which a trial first loses one (``first_lost``, over the trials
    that lose one)."""
    sim = plan.sim
    counted = evaluation.reached & torch.isfinite(evaluation.planner_steps)
    q, steps = evaluation.q[counted], evaluation.steps[counted]
    if q.shape[0] == 0:
        raise ValueError("no trial reached the goal from a start the planner reaches")
    trials, horizon = q.shape[0], q.shape[1] - 1
    t = torch.arange(horizon + 1, device=q.device)[None]
    # only the states each trial went through: after its end the last state repeats
    visited = t <= steps[:, None]  # (trials, horizon + 1)
    left = torch.full(visited.shape, math.inf, dtype=torch.float64, device=q.device)
    left[visited] = planner_steps(plan, q[visited])
    live = visited[:, 1:]  # step t starts at state t < steps
    clearance = torch.full(live.shape, math.inf, dtype=q.dtype, device=q.device)
    clearance[live] = sim.clearance(q[:, :-1][live])
    change = left[:, 1:] - left[:, :-1]  # −1: on an optimal path
    lost = live & (change >= 0)
    flat, back = lost & (change == 0), lost & (change > 0)
    blocked = lost & (clearance < near)
    first = torch.where(lost, torch.arange(horizon, device=q.device)[None], horizon).amin(1)
    loses = lost.any(1)

    def per_trial(mask: Tensor) -> float:
        return float(mask.sum(1).double().mean())

    return {
        "trials": trials,
        "planner": float(left[:, 0].mean()),
        "steps": float(steps.double().mean()),
        "lost": per_trial(lost),
        "flat": per_trial(flat),
        "back": per_trial(back),
        "near_obstacle": per_trial(blocked),
        "optimal_share": float((~loses).double().mean()),
        "first_lost": float(first[loses].double().mean()) if bool(loses.any()) else float("nan"),
    }
