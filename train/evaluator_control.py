"""Evaluator-based control (thesis §8.3): a critic of the joint space and, every
control step, a batched search for the best-valued state near the arm (action evolution
with action deduction) — a configuration of the controller architecture (search → plant,
judged by the evaluator) evaluated by the harness.

    python train/evaluator_control.py [--critic nnc-antq-walls] [--map wall] [--dataset PATH]
        [--dream 5] [--goals map|random] [--trials 100] [--horizon 50]
        [--save-trajectories PATH] [--quick]
        [--quiet] [--seed 0] [--device cpu] [--logdir DIR] [--summary-json PATH]

The pipeline is the library's (``arm_env.control.critics``, ``torchfuzzy.control.critics``); this
script is its configuration.  Critics (``--critic``, ``arm_env.control.critics.CRITICS``), all
learning ``V = 100 · γ^k`` (``k`` control steps to the goal) on ``(sin q, cos q)``: ``nnc``,
``nnc-biased``, ``nnc-antq``, ``nnc-antq-walls`` (single-pass value assignment, §8.3.3–8.3.5;
the Ant-Q ones continue their node values over the clear moves of up to ``--reach`` control
steps between nodes, ``--reach 0``: the thesis's Ant-Q alone; ``--dream N``: N rounds of its
own dreamt paths learnt too), ``td-mlp``, ``td-rbf``, ``td-ffn``, ``td-anfis`` (TD(λ),
offline on the fractured GA paths, then online on its own exploring dreams), ``nnc-roadmap``
(every state walked a node, valued by the fewest control steps over the clear moves between
nodes to the goal: ``arm_env.control.critics.learn_goal_critic``; the critic for arms of
more than three segments, ``--segments N``) and ``exact`` (the planner's value: the upper
bound).

The single-pass critics value the states of a GA path that ends short of the goal at 0
(``--end-rule zero``); ``--end-rule distance`` is the thesis's rule
(``arm_env.control.value.end_values``).  Lengths (the NNC radius and σ, the wall σ, the
search box) are given in control steps.  Without ``--dataset`` the script explores the map
itself (``--starts`` starts) and saves the exploration in its run folder.

``--goals random``: one critic of every goal of the map (``nnc-roadmap``, or the Ant-Q
critics, learnt as a roadmap then): the exploration gives each start its own
goal cell, the dreams random goals, and each trial of the harness its own goal cell drawn
from the harness's stream, judged against the planner's reference for that goal (the grid
built once per map, solved per goal).  ``--goals map`` (the default) is the thesis's task.

Under ``torchrun --nproc-per-node N`` the ranks share the exploration's blocks, the TD
critic's minibatches and online dreams, and the evaluation's trials; rank 0 writes the logs
and the summary (``world_size`` in it).
"""

from __future__ import annotations

import experiment_tools.threads  # noqa: F401  (first: OpenMP waits without spinning)

# isort: split

import time
from dataclasses import dataclass, fields

import torch

from arm_env import ArmSim
from arm_env.control.critics import (
    ArmCriticConfig,
    arm_controller,
    learn_critic,
)
from arm_env.control.plant import with_map_goal
from arm_env.control.value import value_error, value_reference, value_slice_image
from arm_env.harness.breakdown import step_breakdown
from arm_env.harness.evaluate import evaluate, harness_generator
from arm_env.pictures.render import log_image, save_png
from arm_env.planning.planner import cached_grid, cached_plan, grid_fits
from experiment_tools.arm_runs import (
    ControlArgs,
    ExplorationArgs,
    exploration_data,
    finish_evaluation,
)
from experiment_tools.experiment import (
    option,
    options_of,
    parse,
    report_phase,
    run_main,
    start_run,
)
from torchfuzzy.control import GoalCritic
from torchfuzzy.distributed import World, atomic_save

# the thesis's figures on its own map (ours differs): 100 trials, 50 steps
THESIS = {
    "nnc": {"success_rate": 0.27, "mean_final_distance": 7.90},
    "nnc-biased": {"success_rate": 0.69, "mean_final_distance": 4.05},
    "nnc-antq": {"success_rate": 0.80, "mean_final_distance": 2.58},
    "nnc-antq-walls": {"success_rate": 0.88, "mean_final_distance": 1.41},
}


def ompl_reference_planner(sim: ArmSim, every_goal: bool, seed: int):
    """The harness's reference for an arm whose joint grid is out of reach: an
    :class:`~arm_env.harness.ompl_planner.OmplPlanner` (RRT-Connect, 1 s a start, 0.5 s of
    shortening) for the map's goal, or ``None`` (with a line saying why) where OMPL is not
    installed or the goals are random (OMPL plans one goal)."""
    if every_goal:
        print("no reference: OMPL's plans are for the map's goal, not each trial's", flush=True)
        return None
    from arm_env.harness.ompl_planner import OmplPlanner

    try:
        return OmplPlanner(sim, seed=seed)
    except ImportError as error:
        print(f"no reference: {error}", flush=True)
        return None


@dataclass
class Args(ControlArgs, ExplorationArgs, options_of(ArmCriticConfig)):
    """The run's options; the critic's and the search's are :class:`ArmCriticConfig`'s."""

    quiet: bool = option(False, "print no progress (no bars, no phase lines): the summary only")

    def critic_config(self) -> ArmCriticConfig:
        return ArmCriticConfig(**{f.name: getattr(self, f.name) for f in fields(ArmCriticConfig)})


def main() -> None:
    args = parse(Args, __doc__)
    if args.quick:
        args.cap(starts=12, max_generations=30, trials=16, horizon=30, td_epochs=3, td_online=1)
        args.cap(td_arms=16, units=20, dream_arms=16)
    try:  # the critic's settings together (goals random with a critic that cannot, ...)
        config = args.critic_config()
    except ValueError as error:
        raise SystemExit(f"error: {error}") from None
    begin = time.perf_counter()
    world = World.from_env(args.device)
    args.device = world.device(args.device)
    writer, logdir = start_run("evaluator_control", args, world)
    sim = args.make_sim()
    if args.critic == "exact" and not grid_fits(sim):  # before any work
        raise SystemExit(f"error: --critic exact needs the planner's grid, out of reach for {sim}")
    stream = torch.Generator().manual_seed(args.seed)  # the run's random stream
    # each phase a line when it ends (and a bar while it runs, on a terminal)
    show = world.is_main and not args.quiet
    progress = False if args.quiet else None
    every_goal = args.goals == "random"
    fractured, explore_seconds = exploration_data(
        args, sim, logdir, world, progress, goals=every_goal
    )
    source = args.dataset or f"{args.starts} starts"
    paths = int(fractured.lengths.shape[0])
    report_phase("exploration", f"{paths} paths from {source}", explore_seconds, show)
    plan_begin = time.perf_counter()
    if not grid_fits(sim):  # more joints than the planner's grid holds: OMPL's reference
        plan, grid = None, ompl_reference_planner(sim, every_goal, args.seed)
        what = "OMPL's plans per start" if grid is not None else "no reference"
        what += " (the joint grid is out of reach)"
    elif every_goal:  # the planner's grid, solved for each trial's goal by the harness
        grid = world.main_first(lambda: cached_grid(sim))  # built once, then loaded
        plan = grid.solve() if sim.goal is not None else None  # the map's, to judge values
        what = "the planner's grid, every trial's goal solved on it"
    else:
        plan = grid = world.main_first(lambda: cached_plan(sim))  # solved once, then loaded
        what = "the exact planner's values"
    report_phase("plan", what, time.perf_counter() - plan_begin, show)
    # the exact values the critic is judged by (for the map's goal)
    reference = None if plan is None else value_reference(plan, args.gamma)

    critic_begin = time.perf_counter()
    critic, info = learn_critic(
        config, sim, fractured, stream, plan, world, writer, reference, show=show
    )
    critic_seconds = time.perf_counter() - critic_begin
    nodes = f", {info['nodes']} nodes" if "nodes" in info else ""
    report_phase("critic", f"{args.critic}{nodes}", critic_seconds, show)
    # the controller's search draws from this rank's stream (the run's in one process)
    rank_stream = world.rank_stream(args.seed, stream)
    controller = arm_controller(sim, critic, config, rank_stream)
    control_begin = time.perf_counter()
    evaluation = evaluate(
        sim, controller.act, args.trials, args.horizon, harness_generator(args.seed),
        plan=grid, goals="random" if every_goal else None, world=world, progress=progress,
    )  # fmt: skip
    control_seconds = time.perf_counter() - control_begin
    if not world.is_main:  # rank 0 judges the critic and writes the results
        world.close()
        return
    reached = evaluation.summary()["success_rate"]  # the harness's figure, as summarised
    what = f"{reached:.1%} of {args.trials} arms reached the goal"
    report_phase("control", what, control_seconds, show)

    def value_of(q: torch.Tensor) -> torch.Tensor:
        return critic(with_map_goal(sim, q))

    # the critic's values for the map's goal against the exact ones, where it has a goal
    errors = value_error(plan, value_of, reference=reference) if plan is not None else {}
    # where the steps go, against the planner's count of steps left (arm_env.harness.breakdown;
    # for the map's goal)
    accounts = {}
    if bool(evaluation.reached.any()) and not every_goal and plan is not None:
        accounts = step_breakdown(plan, evaluation)
    lost = {f"steps_{k}": v for k, v in accounts.items() if k not in ("trials", "steps")}
    if plan is not None:
        picture = value_slice_image(plan, value_of)
        log_image(writer, "critic/value_slice", picture)
        save_png(picture, logdir / "value_slice.png")
    # the learnt critic, to reload (the exact one is the plan; a goal critic's values are
    # its roadmap's, computed per goal, which a state dict does not hold)
    if args.critic != "exact" and not isinstance(critic, GoalCritic):
        atomic_save(
            {"critic": args.critic, "state_dict": critic.state_dict()}, logdir / "critic.pt"
        )
    figures = {
        **errors,
        **lost,
        **info,
        "paths": paths,
        "explore_seconds": explore_seconds,
        "critic_seconds": critic_seconds,
        "train_seconds": explore_seconds + critic_seconds,
        "control_seconds": control_seconds,
        **{f"thesis_{k}": v for k, v in THESIS.get(args.critic, {}).items()},
    }
    identity = {"critic": args.critic}
    finish_evaluation(writer, logdir, sim, evaluation, args, identity, figures, begin, world)
    world.close()


if __name__ == "__main__":
    run_main(main)
