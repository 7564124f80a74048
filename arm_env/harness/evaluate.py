"""The evaluation harness: one way to judge every controller (thesis §1.5, §8.2.3).

:func:`evaluate` runs ``trials`` episodes at once from uniformly random collision-free
starts (tip outside the goal cell, drawn from a seeded generator) for at most ``horizon``
control steps: one controller call and one simulator step per control step for all live
trials, through the same :func:`torchfuzzy.control.rollout` every controller runs on.  A
trial ends when the tip enters the goal cell (success) or at the horizon.

With the exact planner (:func:`arm_env.planning.planner.plan`) it also reports which starts can
reach the goal at all and how many steps an optimal controller needs, bounded from both
sides (:mod:`arm_env.harness.optimal`): the reference :func:`optimal_steps`, a lower bound no
controller beats (``path_ratio`` divides by it), and the steps of the planner's own path,
executed by :func:`planner_controller` in the simulator (``planner_path_ratio`` divides by
it).  Reachability rests on executed moves only (:func:`certified_reference`): a start is
reachable where the planner's executed path or the judged trial reaches the goal, never
on the grid's word alone.  :mod:`arm_env.harness.report` draws and logs
an evaluation, :mod:`arm_env.harness.replay` checks a saved one; their names are
re-exported here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor
from tqdm import tqdm

from arm_env.control.episode import ArmEpisodes
from arm_env.control.plant import ArmPlant, Controller, plant_state
from arm_env.harness.ompl_planner import OmplPlanner, ompl_reference
from arm_env.harness.optimal import (
    certify,
    executed_planner_steps,
    optimal_steps,
    planner_controller,
    planner_steps,
)
from arm_env.harness.replay import (
    TRAJECTORY_FORMAT,
    harness_generator,
    harness_goals,
    replay_trajectories,
    trajectory_settings,
)
from arm_env.planning.planner import Plan, PlanGrid
from arm_env.world.sim import ArmSim, wrap_angle
from torchfuzzy._validation import check_size
from torchfuzzy.control import rollout
from torchfuzzy.distributed import World, atomic_save
from torchfuzzy.records import TensorRecord

__all__ = [  # the harness, and the names of its reference and replay
    "HEADLINE_KEYS", "Controller", "Evaluation", "evaluate", "goal_reference", "harness_generator",
    "harness_goals", "optimal_steps",
    "planner_controller", "planner_steps", "replay_trajectories",
]  # fmt: skip


#: the harness figures every control script puts at the head of its summary
HEADLINE_KEYS = (
    "success_rate",
    "mean_final_distance",
    "median_final_distance",
    "reachable_fraction",
    "reachable_success_rate",
    "path_ratio",
    "planner_path_ratio",
)


@dataclass
class Evaluation(TensorRecord):
    """Per-trial outcome of :func:`evaluate`.

    Attributes:
        q: ``(N, T + 1, n)`` the state after each control step, ``q[:, 0]`` the start;
            after a trial ends its last state repeats.
        goal: ``(N, 2)`` goal cells.
        steps: ``(N,)`` control steps taken.
        reached: ``(N,)`` the tip entered the goal cell.
        final_distance: ``(N,)`` smoothed obstacle-aware distance at the end (cells).
        start_distance: ``(N,)`` the same at the start.
        path_length: ``(N,)`` joint-space path length ``Σ ‖Δq‖`` (radians).
        blocked_steps: ``(N,)`` steps that stopped at a contact.
        optimal_steps: ``(N,)`` the reference, a lower bound on the steps to the goal
            (``inf``: no executed path reaches the goal), NaN without a plan
            (:func:`certified_reference`).
        planner_steps: ``(N,)`` the steps of the planner's own path as the simulator
            executed it (``inf``: it does not reach the goal), NaN without a plan.
    """

    q: Tensor
    goal: Tensor
    steps: Tensor
    reached: Tensor
    final_distance: Tensor
    start_distance: Tensor
    path_length: Tensor
    blocked_steps: Tensor
    optimal_steps: Tensor
    planner_steps: Tensor
    #: whose goals: ``"map"``, the map's; ``"random"``, each trial its own cell drawn by the
    #: harness (``evaluate(goals="random")``, which replay draws again); ``"per-trial"``,
    #: each trial its own cell given by the caller
    goal_kind: str = "map"
    #: what the reference is: ``"grid"``, the planner's (a lower bound and the planner's
    #: path), ``"ompl"``, OMPL's executed plans (no lower bound: ``path_ratio`` is left out),
    #: or ``"none"``
    reference: str = "none"

    @property
    def per_trial_goals(self) -> bool:
        return self.goal_kind != "map"

    @property
    def trials(self) -> int:
        return self.q.shape[0]

    @property
    def horizon(self) -> int:
        return self.q.shape[1] - 1

    def summary(self) -> dict[str, float]:
        """The figures every control script reports."""
        reached = self.reached
        reachable = torch.isfinite(self.optimal_steps)
        planned = not bool(torch.isnan(self.optimal_steps).any())
        out = {
            "success_rate": float(reached.double().mean()),
            "mean_final_distance": float(self.final_distance.mean()),
            "median_final_distance": float(self.final_distance.median()),
            "mean_steps": float(self.steps.double().mean()),
            "mean_path_length": float(self.path_length.mean()),
            "blocked_step_fraction": float(
                self.blocked_steps.sum() / self.steps.sum().clamp_min(1)
            ),
            "trials": self.trials,
            "horizon": self.horizon,
        }
        nan = float("nan")
        if planned:
            hit = reached & reachable
            out["reachable_fraction"] = float(reachable.double().mean())
            out["reachable_success_rate"] = (
                float(hit.sum() / reachable.sum()) if bool(reachable.any()) else nan
            )
            bound = self.reference != "ompl"  # OMPL's plans bound the optimum from above only
            out["path_ratio"] = self._path_ratio(self.optimal_steps) if bound else nan
            out["planner_path_ratio"] = self._path_ratio(self.planner_steps)
        else:
            out["reachable_fraction"] = out["reachable_success_rate"] = out["path_ratio"] = nan
            out["planner_path_ratio"] = nan
        return out

    def _path_ratio(self, reference: Tensor) -> float:
        """Mean steps ÷ ``reference`` over the trials that reached a goal it reaches."""
        hit = self.reached & torch.isfinite(reference)
        if not bool(hit.any()):
            return math.nan
        return float((self.steps[hit].double() / reference[hit].double().clamp_min(1)).mean())

    def trajectory_data(self, sim: ArmSim) -> dict:
        """What :meth:`save_trajectories` writes: the format, the settings the trials ran
        under (:func:`arm_env.harness.replay.trajectory_settings`), whether the goals are the map's
        or each trial's own (:attr:`goal_kind`), and the trials' ``q``, ``steps``,
        ``reached`` and ``goal``."""
        return {
            "format": TRAJECTORY_FORMAT,
            "settings": trajectory_settings(sim),
            "goals": self.goal_kind,
            "q": self.q.cpu(),
            "steps": self.steps.cpu(),
            "reached": self.reached.cpu(),
            "goal": self.goal.cpu(),
        }

    def save_trajectories(self, path: str | Path, sim: ArmSim) -> Path:
        """One ``torch.save`` of :meth:`trajectory_data`, so that the figures can be replayed
        under the simulator's rules (:func:`arm_env.harness.replay.replay_trajectories`)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_save(self.trajectory_data(sim), path)
        return path


def evaluate(
    sim: ArmSim,
    controller: Controller,
    trials: int = 100,
    horizon: int = 50,
    generator: torch.Generator | None = None,
    plan: Plan | PlanGrid | OmplPlanner | None = None,
    starts: Tensor | None = None,
    goals: Tensor | str | None = None,
    on_step=None,
    world: World | None = None,
    progress: bool | None = False,
) -> Evaluation:
    """Evaluate ``controller`` (plant state ``(B, n + 2)`` → action ``(B, n)``) on ``sim``'s
    map and goal; see the module docstring.  ``starts`` ``(trials, n)`` replaces the random
    starts; ``goals`` ``(trials, 2)`` gives every trial its own goal cell, ``"random"`` has
    the harness draw them first from ``generator`` (:func:`harness_goals`, the draw replay
    repeats), then the starts with each tip outside its own goal: the reference is
    then each trial's own goal's where ``plan`` is the planner's grid
    (:class:`~arm_env.planning.planner.PlanGrid`, :func:`goal_reference`), and left out
    where it is one goal's plan.  ``plan`` an :class:`~arm_env.harness.ompl_planner.
    OmplPlanner` (the map's goal): OMPL's executed plans are the reference
    (:func:`~arm_env.harness.ompl_planner.ompl_reference`), where the joint grid is out of
    reach.  A controller
    output of the wrong shape or with a non-finite entry is a ``ValueError`` naming the
    trials.  ``on_step`` is passed on to the rollout (for example
    :meth:`torchfuzzy.control.Mocca.observe`, so that an adaptive model learns from the
    trials).

    ``world`` (several ranks under ``torchrun``) shares the trials: every rank draws the
    same starts, runs every ``world.size``-th trial, and every rank gets the whole
    evaluation back in trial order (the trials are the single-process ones; each rank's
    controller acts with its own random stream).

    ``progress``: a bar of control steps (``None``: on a terminal only, on rank 0;
    ``False``, the default: none)."""
    check_size(trials, "trials", minimum=1)
    episodes = ArmEpisodes(sim, horizon)
    if generator is None:
        generator = torch.Generator().manual_seed(0)
    if starts is not None:
        starts = sim.check_state(starts)
        if starts.shape != (trials, sim.n_joints):
            raise ValueError(
                f"starts must have shape ({trials}, {sim.n_joints}), got {tuple(starts.shape)}"
            )
    kind = "map" if goals is None else "per-trial"
    if isinstance(goals, str):
        if goals != "random":
            raise ValueError(f"goals must be a (trials, 2) tensor, 'random' or None, got {goals!r}")
        goals, kind = harness_goals(sim, trials, generator), "random"
    state = episodes.reset(trials, generator, goal=goals, q=starts)  # checks the starts
    if world is not None and world.distributed:
        mine = torch.arange(trials, device=sim.device)[world.rank :: world.size]
        part = evaluate(
            sim, controller, mine.numel(), horizon, generator, plan, state.q[mine],
            None if goals is None else goals[mine], on_step,
            progress=progress if world.is_main else False,
        ) if mine.numel() else None  # fmt: skip
        gathered = world.all_gather(None if part is None else (mine.cpu(), part.to("cpu")))
        index = torch.cat([g[0] for g in gathered if g is not None])
        whole = Evaluation.cat([g[1] for g in gathered if g is not None])
        whole = whole[torch.argsort(index)].to(sim.device)
        whole.goal_kind = kind
        return whole
    n = sim.n_joints
    blocked_steps = torch.zeros(trials, dtype=torch.long, device=sim.device)

    bar = tqdm(total=horizon, desc="control steps", leave=False,
               disable=True if progress is False else None)  # fmt: skip

    def watch(index, live, action, step):
        _check_action(action, index, n)
        blocked_steps.index_add_(0, index, step.info["blocked"].long())
        bar.update(1)
        if on_step is not None:
            on_step(index, live, action, step)

    with torch.no_grad(), bar:  # judging, not training (an on_step hook may enable grad)
        done = rollout(controller, ArmPlant(sim), plant_state(state), horizon, on_step=watch)
    states = torch.cat([done.state[:1], done.next_state])[..., :n]  # (T + 1, N, n)
    moved = wrap_angle(states[1:] - states[:-1]).norm(dim=-1) * done.alive  # (T, N)
    q = states[-1]
    steps, reached = done.alive.sum(0), done.terminated.any(0)
    reference = "grid"
    if isinstance(plan, PlanGrid):
        every = state.goal if goals is not None else None
        optimal, planned = goal_reference(plan, states[0], every, steps, reached)
    elif isinstance(plan, OmplPlanner) and goals is None:
        optimal, planned = ompl_reference(plan, states[0], steps, reached)
        reference = "ompl"
    elif plan is not None and goals is None:
        optimal, planned = certified_reference(plan, states[0], steps, reached)
    else:
        reference = "none"
        optimal = planned = torch.full((trials,), math.nan, dtype=torch.float64, device=sim.device)
    return Evaluation(
        q=states.transpose(0, 1).contiguous(),
        goal=state.goal,
        steps=steps,
        reached=reached,
        final_distance=sim.distance(q, state.goal),
        start_distance=sim.distance(states[0], state.goal),
        path_length=moved.sum(0),
        blocked_steps=blocked_steps,
        optimal_steps=optimal.double(),
        planner_steps=planned.double(),
        goal_kind=kind,
        reference=reference,
    )


def certified_reference(
    plan: Plan, starts: Tensor, steps: Tensor, reached: Tensor
) -> tuple[Tensor, Tensor]:
    """The reference of the trials from ``starts``, resting only on moves the simulator
    made: ``(optimal, planned)``, float64 ``(N,)``.

    A start is reachable where the planner's controller, executed from it
    (:func:`~arm_env.harness.optimal.executed_planner_steps`), reaches the goal, or where
    the judged trial itself did; elsewhere both are ``inf``, whatever the grid claims.
    ``planned`` is the executed planner path's steps; ``optimal`` the lower bound
    (:func:`~arm_env.harness.optimal.optimal_steps`), at most ``planned``, and a trial's
    own steps where the bound has no finite count for a start that trial reached."""
    planned = executed_planner_steps(plan, starts)
    return certify(optimal_steps(plan, starts), planned, steps, reached), planned


def goal_reference(
    grid: PlanGrid, starts: Tensor, goals: Tensor | None, steps: Tensor, reached: Tensor
) -> tuple[Tensor, Tensor]:
    """:func:`certified_reference` of trials with goals of their own ``goals`` ``(N, 2)``
    (``None``: the map's): the grid solved for each goal in turn
    (:meth:`~arm_env.planning.planner.PlanGrid.solve`), each goal's trials judged against
    its plan — searched only as far as its trials' starts need — which is then let go (one
    goal's tables in memory at a time)."""
    n = starts.shape[0]
    optimal = torch.empty(n, dtype=torch.float64, device=starts.device)
    planned = torch.empty_like(optimal)
    if goals is None:
        unique, which = [None], torch.zeros(n, dtype=torch.long, device=starts.device)
    else:
        unique, which = torch.unique(goals, dim=0, return_inverse=True)
    for k, goal in enumerate(unique):
        rows = (which == k).nonzero().squeeze(1)
        optimal[rows], planned[rows] = certified_reference(
            grid.solve(goal, starts[rows]), starts[rows], steps[rows], reached[rows]
        )
    return optimal, planned


def _check_action(action, index: Tensor, n: int) -> None:
    if not isinstance(action, Tensor) or not action.is_floating_point():
        raise ValueError(
            f"the controller must return a floating-point tensor, got {type(action).__name__}"
        )
    if action.shape != (index.numel(), n):
        raise ValueError(
            f"the controller must return shape ({index.numel()}, {n}) for the live trials, "
            f"got {tuple(action.shape)}"
        )
    bad = ~torch.isfinite(action).all(-1)
    if bool(bad.any()):
        trials = index[bad].tolist()
        shown = ", ".join(str(t) for t in trials[:10]) + (" …" if len(trials) > 10 else "")
        raise ValueError(f"the controller's output is not finite for trials {shown}")
