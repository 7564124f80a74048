"""Global exploration on `wall`: solutions per second for 256 start states explored in one
batched GA run, against the same GA run one start at a time in a loop.

python benchmarks/explore.py [--quick] [--device cpu|cuda] [--starts 256] [--loop-starts 32]

The loop explores ``--loop-starts`` of the starts, spread evenly over them: GA runs differ
in length from start to start (tens to hundreds of generations), so a few neighbouring
starts would be an unrepresentative sample.  The mean generations of both runs are reported.

Both runs use the same simulator, warmed up before the timing starts.
"""

from __future__ import annotations

import experiment_tools.threads  # noqa: F401  (first: OpenMP waits without spinning)

# isort: split

import statistics

import torch

from arm_env import ArmSim
from arm_env.exploration.explore import default_ga, explore_global
from experiment_tools.benchmark import median_seconds, parse_args, report


def main() -> None:
    args = parse_args(
        __doc__.splitlines()[0],
        starts=(int, 256, "start states explored in the batched run"),
        loop_starts=(int, 32, "of those, how many the one-at-a-time loop explores"),
        trials=(int, 1, "GA trials (Table 7.1 has 5; the ratio does not depend on it)"),
    )
    starts_n, loop_n = (16, 2) if args.quick else (args.starts, args.loop_starts)
    if not 1 <= loop_n <= starts_n:
        raise SystemExit(f"--loop-starts must lie in 1 … --starts ({starts_n}), got {loop_n}")
    sim = ArmSim("wall", device=args.device)
    starts = sim.sample_free(starts_n, torch.Generator().manual_seed(0), outside_goal=True)
    ga = default_ga(sim, trials=args.trials, max_generations=40 if args.quick else 300)
    # warm up both shape classes before timing either
    warm_up = default_ga(sim, trials=1, max_generations=2)
    for count in (starts_n, 1):
        explore_global(sim, starts[:count], warm_up, torch.Generator().manual_seed(0))

    results = {}

    def batched():
        results["batched"] = explore_global(sim, starts, ga, torch.Generator().manual_seed(1))

    spread = [i * starts_n // loop_n for i in range(loop_n)]

    def looped():
        results["looped"] = [
            explore_global(sim, starts[i : i + 1], ga, torch.Generator().manual_seed(2 + i))
            for i in spread
        ]

    # the two alternate, so that a slow spell of the machine hits both; medians
    times = {"batched": [], "looped": []}
    for _ in range(args.repeats):
        for name, fn in (("batched", batched), ("looped", looped)):
            times[name].append(median_seconds(fn, 1, args.device, warmup=0))
    t_batch, t_loop = (statistics.median(times[name]) for name in ("batched", "looped"))
    batched, looped = results["batched"], results["looped"]
    per_solution_batch = t_batch / starts_n
    per_solution_loop = t_loop / loop_n
    report(
        "explore",
        per_solution_loop,
        per_solution_batch,
        f"the same GA (trials={args.trials}) and simulator run one start at a time in a Python "
        f"loop ({loop_n} of the starts, spread evenly), seconds per solution (medians of "
        f"{args.repeats} runs)",
        args.device,
        starts=starts_n,
        solutions_per_second=1 / per_solution_batch,
        baseline_solutions_per_second=1 / per_solution_loop,
        reached_fraction=float(batched.reached.float().mean()),
        loop_reached_fraction=float(torch.cat([r.reached for r in looped]).float().mean()),
        mean_generations=float(batched.generations.float().mean()),
        loop_mean_generations=float(torch.cat([r.generations for r in looped]).float().mean()),
        batched_seconds=t_batch,
        loop_seconds=t_loop,
    )


if __name__ == "__main__":
    main()
