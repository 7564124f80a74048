"""Exploration by action evolution (thesis ch. 7, SPEC §6): the batched GA of Table 7.1 finds
3-action sequences to the goal from many random start states at once; the solutions are
fractured into control steps and saved as a dataset with their provenance.

    python train/explore.py [--map wall] [--starts 1000] [--local] [--quick] [--seed 0]
        [--device cpu] [--logdir DIR] [--summary-json PATH]

``seconds`` in the summary is the wall time of the exploration.

``--local`` runs the local exploration of §8.1.2 instead: an obstacle-free map, one action
towards a random target point, Euclidean distance.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch
from tqdm import tqdm

from arm_env import ArmSim, wrap_angle
from arm_env.explore import (
    Fractured,
    Solutions,
    consistency,
    default_ga,
    explore_global,
    explore_local,
    fracture,
    load_dataset,
    save_dataset,
)
from arm_env.render import log_image, render, save_png
from torchfuzzy.experiment import finish_run, parse, start_run


@dataclass
class Args:
    map: str = field(default="wall", metadata={"help": "shipped map name or map file path"})
    starts: int = field(default=1000, metadata={"help": "random start states to explore"})
    local: bool = field(default=False, metadata={"help": "local exploration (§8.1.2)"})
    quick: bool = field(default=False, metadata={"help": "a CI-sized run"})
    device: str = field(default="cpu", metadata={"help": "torch device"})
    seed: int = field(default=0, metadata={"help": "random seed"})
    logdir: str = field(default="", metadata={"help": "TensorBoard folder"})
    summary_json: str = field(default="", metadata={"help": "write the final figures here"})
    population: int = field(default=100, metadata={"help": "GA population (Table 7.1)"})
    trials: int = field(default=5, metadata={"help": "GA trials (Table 7.1)"})
    stagnation: int = field(default=30, metadata={"help": "stop after this many stagnant gens"})
    max_generations: int = field(default=300, metadata={"help": "generation cap per trial"})
    batch: int = field(default=1000, metadata={"help": "start states per GA batch"})
    consistency_starts: int = field(default=8, metadata={"help": "starts re-explored (§7.5)"})
    consistency_repeats: int = field(default=3, metadata={"help": "repeats per such start"})
    pictures: int = field(default=4, metadata={"help": "solutions drawn to TensorBoard"})


def main() -> None:
    args = parse(Args, __doc__.splitlines()[0])
    if args.quick:
        args.starts, args.trials, args.max_generations = min(args.starts, 24), 1, 40
        args.consistency_starts, args.consistency_repeats = 2, 2
    if args.starts < 1 or args.batch < 1:
        raise SystemExit("--starts and --batch must be >= 1")
    writer, logdir = start_run("explore", args)
    sim = ArmSim(
        "open" if args.local and args.map == "wall" else args.map,
        device=args.device,
    )
    g = torch.Generator().manual_seed(args.seed)
    ga = default_ga(
        sim,
        actions=1 if args.local else 3,
        population=args.population,
        trials=args.trials,
        stagnation=args.stagnation,
        max_generations=args.max_generations,
    )
    starts = sim.sample_free(args.starts, g, outside_goal=not args.local)
    targets = None
    if args.local:  # reachable targets: the tips of other random free states
        targets = sim.forward_kinematics(sim.sample_free(args.starts, g))[:, -1]

    bar = tqdm(desc="GA generations", unit="gen", disable=args.quick)
    step = [0]

    def log_generation(trial, generation, best, mean):
        alive = ~torch.isnan(best)
        writer.add_scalar("ga/best_fitness", float(best[alive].mean()), step[0])
        writer.add_scalar("ga/mean_fitness", float(mean[alive].mean()), step[0])
        writer.add_scalar("ga/active_problems", int(alive.sum()), step[0])
        step[0] += 1
        bar.update()
        bar.set_postfix(trial=trial, active=int(alive.sum()))

    def explore(batch_starts, batch_targets, generator):
        if args.local:
            return explore_local(sim, batch_starts, batch_targets, ga, generator, log_generation)
        return explore_global(sim, batch_starts, ga, generator, callback=log_generation)

    begin = time.perf_counter()
    parts = []
    for i in range(0, args.starts, args.batch):
        chunk = slice(i, i + args.batch)
        parts.append(explore(starts[chunk], None if targets is None else targets[chunk], g))
    seconds = time.perf_counter() - begin
    bar.close()
    solutions = Solutions.cat(parts)  # the batches joined field by field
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
            render(sim, q=path[-1], trajectory=path, cell_pixels=16) for path in fractured.paths()
        ]
    picture = None
    if pictures:
        strip = np.concatenate(pictures, 1)
        log_image(writer, "explore/solutions", strip)
        picture = save_png(strip, logdir / "solutions.png")
    dataset = save_dataset(
        logdir / "exploration.pt",
        sim,
        solutions,
        ga,
        args.seed,
        "local" if args.local else "global",
    )
    # the fractured control steps are what a controller learns from: they must end where the
    # solutions end (the simulator executes a solution as exactly these steps)
    saved = Fractured.from_dict(load_dataset(dataset, sim)["fractured"])
    last = torch.cumsum(saved.lengths, 0) - 1
    end_gap = wrap_angle(saved.next_state[last] - solutions.states[:, -1].cpu()).abs()
    summary = {
        "map": sim.map.name,
        "kind": "local" if args.local else "global",
        "starts": args.starts,
        "reached_fraction": float(reached.float().mean()),
        "mean_final_distance": float(distance.mean()),
        "median_final_distance": float(distance.median()),
        "seconds": seconds,
        "solutions_per_second": args.starts / seconds,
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
        summary["fractured_reached_fraction"] = float(saved.reached[last].float().mean())
    finish_run(writer, logdir, summary, args.summary_json or None)


if __name__ == "__main__":
    main()
