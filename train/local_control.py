"""Local control (thesis §8.1): the fuzzy logic controller of Table 8.2 through the
per-joint transform of Fig 8.3, and MLP (Table 8.4) and GaussianFFN (Table 8.5) controllers
on the Table 8.3 inputs learnt from local exploration (§8.1.2: the open map, random targets,
one GA action each, fractured into control steps).  Each controller is a configuration of
the controller architecture (policy → plant) judged by the evaluation harness on local
tasks: open map, a reachable target cell per trial; the success rate is reported against
the tip's start distance from the target (a curve).

    python train/local_control.py [--model flc|mlp|ffn] [--starts 2000] [--trials 100]
        [--horizon 50] [--save-trajectories PATH] [--dataset PATH] [--quick] [--seed 0]
        [--device cpu] [--logdir DIR] [--summary-json PATH]

The learning curves of Figs 8.5–8.10 (small, medium and large networks on 5, 50 and 500
samples) go to TensorBoard under ``curves/<size>_<samples>/``; the controller itself is the
medium network trained on every sample the exploration gave.
"""

from __future__ import annotations

import experiment_tools.threads  # noqa: F401  (first: OpenMP waits without spinning)

# isort: split

import math
import time
from dataclasses import dataclass

import torch

from arm_env import ArmSim
from arm_env.control.local_frame import (
    cell_center,
    fuzzy_joint_controller,
    local_inputs,
    point_cell,
)
from arm_env.control.plant import ArmPlant, split_state
from arm_env.exploration.explore import (
    default_ga,
    explore_local,
    fracture,
    load_exploration,
    save_dataset,
)
from arm_env.harness.evaluate import evaluate, harness_generator
from arm_env.planning.planner import cached_plan
from experiment_tools.arm_runs import ControlArgs, finish_evaluation, three_segments_only
from experiment_tools.experiment import option, parse, run_main, start_run
from torchfuzzy import FIS, MLP, GaussianFFN
from torchfuzzy.control import Mocca, Policy
from torchfuzzy.distributed import atomic_write
from torchfuzzy.fis import JOINT_CONTROL_RULES

MODELS = ("flc", "mlp", "ffn")
SIZES = {"mlp": {"small": (5,), "medium": (20, 12), "large": (100, 60)},
         "ffn": {"small": 5, "medium": 40, "large": 100}}  # fmt: skip
SAMPLES = (5, 50, 500)


@dataclass
class Args(ControlArgs):
    model: str = option("ffn", "the local controller", choices=MODELS)
    map: str = option("open", "an obstacle-free map")
    dataset: str = option("", "a saved local exploration")
    starts: int = option(2000, "local exploration starts", interval="[1, inf)")
    max_generations: int = option(100, "GA generation cap", interval="[1, inf)")
    epochs: int = option(300, "training epochs", interval="[1, inf)")
    lr: float = option(1e-2, "Adam learning rate", interval="(0, inf)")
    test_fraction: float = option(0.2, "share of paths held out", interval="[0, 1)")
    eval_map: str = option("", "judge on this map's goal instead of local tasks (compare.py)")


def random_targets(sim: ArmSim, count: int, g: torch.Generator) -> torch.Tensor:
    """Goal cells the tip can reach: the cells of the tips of random free states."""
    tips = sim.forward_kinematics(sim.sample_free(count, g))[:, -1]
    return point_cell(sim, tips)


def local_data(sim, args, g, logdir):
    """Fractured local solutions as (Table 8.3 inputs, control step) samples, with paths."""
    if args.dataset:
        solutions = load_exploration(args.dataset, sim).solutions
        starts, actions, targets = solutions.starts, solutions.actions, solutions.targets
        if targets is None:
            raise SystemExit(f"--dataset {args.dataset}: a global exploration has no targets")
    else:
        starts = sim.sample_free(args.starts, g)
        cells = random_targets(sim, args.starts, g)
        targets = cell_center(sim, cells)
        ga = default_ga(sim, 1, trials=1, max_generations=args.max_generations)
        solutions = explore_local(sim, starts, targets, ga, g)
        actions = solutions.actions
    targets = targets.to(sim.device, sim.dtype)
    steps = fracture(sim, starts.to(sim.device), actions.to(sim.device))
    if not args.dataset:
        save_dataset(logdir / "exploration.pt", sim, solutions, steps, ga, args.seed, "local")
    x = local_inputs(sim, steps.state, targets[steps.path])
    return x, steps.action, steps.path, int(steps.lengths.shape[0])


def train(model, x, y, xt, yt, epochs, lr, writer=None, tag=None) -> None:
    optimizer = torch.optim.Adam(model.parameters(), lr=lr)
    for epoch in range(epochs):
        loss = (model(x) - y).square().mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if writer is not None:
            with torch.no_grad():
                test = (model(xt) - yt).square().mean().sqrt() if xt.numel() else torch.nan
            writer.add_scalar(f"{tag}/rmse_train", float(loss.detach().sqrt()), epoch)
            writer.add_scalar(f"{tag}/rmse_test", float(test), epoch)


def make(kind: str, size: str, n: int, step: float, dtype):
    if kind == "mlp":
        return MLP(
            6, SIZES["mlp"][size], n, output="sigmoid", output_range=(-step, step), dtype=dtype
        )
    return GaussianFFN(6, SIZES["ffn"][size], n, dtype=dtype)


def success_curve(evaluation, start_tip_distance, width: float = 1.0):
    """Success rate in bins of the tip's start distance from the target (cells)."""
    top = (
        int(math.ceil(float(start_tip_distance.max()) / width)) if start_tip_distance.numel() else 0
    )
    curve = []
    for b in range(top):
        inside = (start_tip_distance >= b * width) & (start_tip_distance < (b + 1) * width)
        if bool(inside.any()):
            rate = float(evaluation.reached[inside].double().mean())
            curve.append(
                {
                    "start_distance": (b + 0.5) * width,
                    "trials": int(inside.sum()),
                    "success_rate": rate,
                }
            )
    return curve


def local_actor_on(sim: ArmSim, function):
    """The local controller acting on ``sim`` (its own goals): the Table 8.3 inputs through
    ``function``, or the fuzzy controller rebuilt for ``sim``."""
    n, step = sim.n_joints, sim.max_step
    if function is None:
        return fuzzy_joint_controller(sim, FIS.from_text(JOINT_CONTROL_RULES))

    def features(state):
        q, goal = split_state(state, n)
        return local_inputs(sim, q, cell_center(sim, goal))

    return Policy(function, -step, step, features=features)


def main() -> None:
    args = parse(Args, __doc__)
    three_segments_only(args, "train/local_control.py")
    if args.quick:
        args.cap(starts=64, max_generations=20, trials=16, epochs=30)
    begin = time.perf_counter()
    writer, logdir = start_run("local_control", args)
    sim = args.make_sim()
    if sim.map.occupancy.any():
        raise SystemExit(f"local control runs on an obstacle-free map; {args.map!r} has obstacles")
    n, step = sim.n_joints, sim.max_step
    g = torch.Generator().manual_seed(args.seed)
    train_seconds, extra = 0.0, {}
    function = None  # the fuzzy controller has no learnt function
    if args.model == "flc":
        atomic_write(logdir / "rules.txt", JOINT_CONTROL_RULES)
    else:
        x, y, path, paths = local_data(sim, args, g, logdir)
        test_paths = torch.randperm(paths, generator=g)[: max(1, round(args.test_fraction * paths))]
        is_test = torch.isin(path, test_paths.to(path.device))
        xt, yt, x, y = x[is_test], y[is_test], x[~is_test], y[~is_test]
        # Figs 8.5–8.10: network size against the number of samples
        for size in ("small", "medium", "large"):
            for count in SAMPLES:
                if count > x.shape[0]:
                    continue
                pick = torch.randperm(x.shape[0], generator=g)[:count]
                model = make(args.model, size, n, step, sim.dtype)
                train(
                    model,
                    x[pick],
                    y[pick],
                    xt,
                    yt,
                    args.epochs,
                    args.lr,
                    writer,
                    f"curves/{size}_{count}",
                )
        train_begin = time.perf_counter()
        function = make(args.model, "medium", n, step, sim.dtype)
        train(function, x, y, xt, yt, args.epochs, args.lr, writer, f"{args.model}/all")
        train_seconds = time.perf_counter() - train_begin
        with torch.no_grad():
            extra["rmse_train"] = float((function(x) - y).square().mean().sqrt())
            extra["rmse_test"] = float((function(xt) - yt).square().mean().sqrt())
        extra["train_samples"], extra["test_samples"] = int(x.shape[0]), int(xt.shape[0])
        if isinstance(function, GaussianFFN):
            atomic_write(logdir / "rules.txt", function.rules_text())
    # judged on local tasks of this map, or (--eval-map) on another map's goal
    task = args.make_sim(map_name=args.eval_map) if args.eval_map else sim
    actor = local_actor_on(task, function)
    controller = Mocca(plant=ArmPlant(task), policy=actor if isinstance(actor, Policy) else None)
    act = controller.actor("policy") if controller.policy is not None else actor
    harness = harness_generator(args.seed)
    curve = []
    if args.eval_map:
        # the same trials as every other controller of the map (train/compare.py): the
        # harness's random starts, the map's goal, the exact plan's figures
        with torch.no_grad():
            evaluation = evaluate(
                task, act, args.trials, args.horizon, harness, plan=cached_plan(task)
            )
        sim = task
    else:
        starts = sim.sample_free(args.trials, harness)
        goals = random_targets(sim, args.trials, harness)
        inside = sim.reached(starts, goals)
        while bool(inside.any()):  # a start already in its target cell is no task
            goals[inside] = random_targets(sim, int(inside.sum()), harness)
            inside = sim.reached(starts, goals)
        with torch.no_grad():
            evaluation = evaluate(sim, act, args.trials, args.horizon, starts=starts, goals=goals)
        tip = sim.forward_kinematics(starts)[:, -1]
        start_tip = (tip - cell_center(sim, goals)).norm(dim=-1)
        curve = success_curve(evaluation, start_tip)
        for point in curve:
            writer.add_scalar(
                "evaluation/success_by_start_distance",
                point["success_rate"],
                int(point["start_distance"]),
            )
    # without --eval-map the reachable figures are NaN: every trial has its own goal and the
    # exact plan is per goal (a minute each); the targets are cells of tips of free states,
    # reachable by construction
    figures = {
        **extra,
        **({"success_by_start_distance": curve} if curve else {}),
        "train_seconds": train_seconds,
    }
    finish_evaluation(writer, logdir, sim, evaluation, args, {"model": args.model}, figures, begin)


if __name__ == "__main__":
    run_main(main)
