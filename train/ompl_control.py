"""The competitor a user would otherwise pick: a sampling-based motion planner from OMPL
(RRT-Connect by default; RRT*, PRM*, BIT*) planning every start of the harness into the goal
cell under the simulator's own collision rule, its paths executed as control steps and
judged by the same harness as every learnt controller (``arm_env.harness.ompl_planner``).
Needs the ``[ompl]`` extra (OMPL 2.0.1, Python 3.11 wheels).

    python train/ompl_control.py [--planner rrtconnect] [--time-limit 1.0] [--simplify 0.5]
        [--map wall] [--trials 100] [--horizon 50] [--save-trajectories PATH] [--quick]
        [--seed 0] [--logdir DIR] [--summary-json PATH]

There is nothing to train: the cost is planning, per start, and the summary reports it
(``planning_seconds_per_trial``) beside the harness's figures.  A start the planner does not
solve within ``--time-limit`` counts as a failure (the arm stays where it is).
"""

from __future__ import annotations

import experiment_tools.threads  # noqa: F401  (first: OpenMP waits without spinning)

# isort: split

import time
from dataclasses import dataclass

from arm_env.harness.evaluate import evaluate, harness_generator
from arm_env.harness.ompl_planner import PLANNERS, OmplPlanner, ompl_controller
from arm_env.planning.planner import cached_plan
from experiment_tools.arm_runs import ControlArgs, finish_evaluation, three_segments_only
from experiment_tools.experiment import option, parse, run_main, start_run


@dataclass
class Args(ControlArgs):
    planner: str = option("rrtconnect", "the OMPL planner", choices=PLANNERS)
    time_limit: float = option(1.0, "planning seconds per start", interval="(0, inf)")
    simplify: float = option(0.5, "seconds shortening each path", interval="[0, inf)")


def main() -> None:
    args = parse(Args, __doc__)
    three_segments_only(args, "train/ompl_control.py")
    if args.device != "cpu":
        raise SystemExit("train/ompl_control.py plans on the CPU (OMPL is a CPU library)")
    sim = args.make_sim("cpu")
    begin = time.perf_counter()
    try:  # OMPL is imported when the planner is made
        planner = OmplPlanner(sim, args.planner, args.time_limit, args.simplify, seed=args.seed)
    except ImportError as error:
        raise SystemExit(f"train/ompl_control.py: {error}") from None
    if args.quick:
        args.cap(trials=16, horizon=30)
    writer, logdir = start_run("ompl_control", args)
    control, planned = ompl_controller(planner)
    evaluation = evaluate(sim, control, args.trials, args.horizon, harness_generator(args.seed),
                          plan=cached_plan(sim))  # fmt: skip
    figures = {
        "solved_fraction": planned["solved"] / max(planned["planned"], 1),
        "planning_seconds": planned["seconds"],
        "planning_seconds_per_trial": planned["seconds"] / args.trials,
        "checks": planner.checks,
        "time_limit": args.time_limit,
    }
    identity = {"planner": f"ompl-{args.planner}"}
    finish_evaluation(writer, logdir, sim, evaluation, args, identity, figures, begin)


if __name__ == "__main__":
    run_main(main)
