"""Exploration by action evolution (thesis ch. 7): the batched GA of Table 7.1 finds
3-action sequences to the goal from many random start states at once; the solutions are
fractured into control steps and saved as a dataset with their provenance.

    python train/explore.py [--map wall] [--starts 1000] [--local] [--quick] [--seed 0]
        [--device cpu] [--logdir DIR] [--summary-json PATH] [--resume RUN_DIR]
    torchrun --nproc-per-node N train/explore.py …   (the same run shared among N processes)

The starts are explored in blocks of ``--block-size``
(``arm_env.exploration.explore.explore_sharded``): each block draws its starts and its GA
from its own random stream (seed, block), so the dataset is the same for any number of
ranks; under ``torchrun`` each rank explores its share of the blocks and rank 0 writes the
dataset (its provenance names the world size). Every finished block is saved under
``RUN_DIR/checkpoints/``; ``--resume RUN_DIR`` continues a killed run without exploring
those blocks again (any number of ranks; the settings must be the ones the run was started
with, or it is refused).

``seconds`` in the summary is the wall time of the exploration in this invocation,
``explored_starts`` the starts it explored (fewer than ``starts`` when resumed).

``--local`` runs the local exploration of §8.1.2 instead: an obstacle-free map, one action
towards a random target point, Euclidean distance.
"""

from __future__ import annotations

import experiment_tools.threads  # noqa: F401  (first: OpenMP waits without spinning)

# isort: split

import math
import time
from dataclasses import dataclass

import numpy as np
import torch

from arm_env import ArmSim
from arm_env.exploration.explore import (
    BLOCK_SIZE,
    consistency,
    default_ga,
    explore_global,
    explore_local,
    explore_sharded,
    fracture,
    load_exploration,
    save_dataset,
)
from arm_env.pictures.render import log_image, render, save_png
from arm_env.world.ccd import BACKENDS, wrap_angle
from experiment_tools.experiment import (
    RunArgs,
    finish_run,
    option,
    parse,
    resume_into,
    run_main,
    start_run,
)
from torchfuzzy.distributed import World, blocks, finished_parts


@dataclass
class Args(RunArgs):
    map: str = option("wall", "shipped map name or map file path")
    sim_backend: str = option("auto", "continuous collision", choices=BACKENDS)
    starts: int = option(1000, "random start states to explore", interval="[1, inf)")
    local: bool = option(False, "local exploration (§8.1.2)")
    population: int = option(100, "GA population (Table 7.1)", interval="[2, inf)")
    trials: int = option(5, "GA trials (Table 7.1)", interval="[1, inf)")
    stagnation: int = option(30, "stop after this many stagnant gens", interval="[1, inf)")
    max_generations: int = option(300, "generation cap per trial", interval="[1, inf)")
    consistency_starts: int = option(8, "starts re-explored (§7.5)", interval="[0, inf)")
    consistency_repeats: int = option(3, "repeats per such start", interval="[1, inf)")
    pictures: int = option(4, "solutions drawn to TensorBoard", interval="[0, inf)")
    block_size: int = option(BLOCK_SIZE, "starts per random stream", interval="[1, inf)")
    resume: str = option("", "run folder of a killed run to finish")


def main() -> None:
    args = parse(Args, __doc__)
    if args.quick:
        args.cap(starts=24, trials=1, max_generations=40)
        args.cap(consistency_starts=2, consistency_repeats=2)
    resume_into(args, "checkpoints", "exploration")
    world = World.from_env(args.device)
    args.device = world.device(args.device)
    writer, logdir = start_run("explore", args, world)  # rank 0's folder on every rank
    sim = ArmSim(
        "open" if args.local and args.map == "wall" else args.map,
        device=args.device,
        backend=args.sim_backend,
    )
    ga = default_ga(
        sim,
        actions=1 if args.local else 3,
        population=args.population,
        trials=args.trials,
        stagnation=args.stagnation,
        max_generations=args.max_generations,
    )
    step = [0]

    def log_generation(trial, generation, best, mean):
        alive = ~torch.isnan(best)
        writer.add_scalar("ga/best_fitness", float(best[alive].mean()), step[0])
        writer.add_scalar("ga/mean_fitness", float(mean[alive].mean()), step[0])
        writer.add_scalar("ga/active_problems", int(alive.sum()), step[0])
        step[0] += 1

    checkpoints = logdir / "checkpoints"
    before = set(finished_parts(checkpoints))
    begin = time.perf_counter()
    solutions = explore_sharded(
        sim,
        args.starts,
        args.seed,
        ga,
        local=args.local,
        block_size=args.block_size,
        world=world,
        checkpoints=checkpoints,
        callback=log_generation,
        progress=False if args.quick else None,
    )
    seconds = time.perf_counter() - begin
    if not world.is_main:  # rank 0 writes the dataset and the summary
        world.close()
        return
    parts = blocks(args.starts, args.block_size)
    explored = sum(len(part) for b, part in enumerate(parts) if b not in before)

    def explore(batch_starts, batch_targets, generator):
        if args.local:
            return explore_local(sim, batch_starts, batch_targets, ga, generator)
        return explore_global(sim, batch_starts, ga, generator)

    starts, targets = solutions.starts, solutions.targets
    reached, distance = solutions.reached, solutions.distance
    generations = solutions.generations.float()
    writer.add_histogram("explore/final_distance", distance.cpu(), 0)

    # solution consistency (§7.5): the same starts explored again with other seeds
    # (--consistency-starts 0 or --consistency-repeats below 2 skip it: NaN)
    spread = math.nan
    if args.consistency_starts > 0 and args.consistency_repeats > 1:
        picked = starts[: args.consistency_starts]
        repeats = picked.repeat(args.consistency_repeats, 1)
        again = explore(
            repeats,
            None
            if targets is None
            else targets[: args.consistency_starts].repeat(args.consistency_repeats, 1),
            torch.Generator().manual_seed(args.seed + 1),
        )
        runs = list(again.actions.reshape(args.consistency_repeats, args.consistency_starts, -1))
        spread = consistency(runs)

    pictures = []
    if args.pictures > 0:
        shown = slice(0, args.pictures)
        fractured = fracture(sim, solutions.starts[shown], solutions.actions[shown])
        pictures = [
            render(sim, q=path[-1], trajectory=path, cell_pixels=16)
            for path in fractured.sequences()
        ]
    picture = None
    if pictures:
        strip = np.concatenate(pictures, 1)
        log_image(writer, "explore/solutions", strip)
        picture = save_png(strip, logdir / "solutions.png")
    steps = fracture(sim, solutions.starts, solutions.actions)
    dataset = save_dataset(
        logdir / "exploration.pt",
        sim,
        solutions,
        steps,
        ga,
        args.seed,
        "local" if args.local else "global",
        world_size=world.size,
        block_size=args.block_size,
    )
    # the fractured control steps are what a controller learns from: they must end where the
    # solutions end (the simulator executes a solution as exactly these steps)
    saved = load_exploration(dataset, sim).fractured.to("cpu")
    last = torch.cumsum(saved.lengths, 0) - 1
    end_gap = wrap_angle(saved.next_state[last] - solutions.states[:, -1].cpu()).abs()
    summary = {
        "map": sim.map.name,
        "sim_backend": sim.ccd.backend,
        "kind": "local" if args.local else "global",
        "starts": args.starts,
        "reached_fraction": float(reached.float().mean()),
        "mean_final_distance": float(distance.mean()),
        "median_final_distance": float(distance.median()),
        "world_size": world.size,
        "block_size": args.block_size,
        "explored_starts": explored,
        "resumed_from": args.resume or None,
        "seconds": seconds,
        "solutions_per_second": explored / seconds,
        "mean_generations": float(generations.mean()),
        "solution_consistency_std": spread,
        "consistency_starts": args.consistency_starts,
        "consistency_repeats": args.consistency_repeats,
        "fractured_end_max_abs_difference": float(end_gap.max()) if end_gap.numel() else 0.0,
        "fractured_blocked_step_fraction": float(saved.blocked.float().mean()),
        "dataset": str(dataset),
        "picture": str(picture),
    }
    if not args.local:  # reaching the map's goal (local runs aim at targets instead)
        reached_at_end = saved.transitions.terminated[saved.ends]
        summary["fractured_reached_fraction"] = float(reached_at_end.float().mean())
    finish_run(writer, logdir, summary, args.summary_json or None)
    world.close()


if __name__ == "__main__":
    run_main(main)
