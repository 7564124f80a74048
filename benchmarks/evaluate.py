"""The evaluation harness: 1,024 trials of the NNC global controller on `wall` evaluated as
one batch, against the same controller and harness evaluated one trial at a time.

python benchmarks/evaluate.py [--quick] [--device cpu|cuda] [--trials 1024] [--loop-trials 32]

The NNC is learnt from a short exploration (``--starts`` starts, one short GA trial): the
benchmark times the harness, not the controller's quality.  The loop evaluates
``--loop-trials`` of the starts; seconds per trial are compared.
"""

from __future__ import annotations

import experiment_tools.threads  # noqa: F401  (first: OpenMP waits without spinning)

# isort: split

import statistics

import torch

from arm_env import ArmSim, wrap_angle
from arm_env.control.plant import ArmPlant
from arm_env.exploration.explore import default_ga, explore_global, fracture
from arm_env.harness.evaluate import evaluate
from experiment_tools.benchmark import median_seconds, parse_args, report
from torchfuzzy import NNC
from torchfuzzy.control import Mocca, Policy


def main() -> None:
    args = parse_args(
        __doc__.splitlines()[0],
        trials=(int, 1024, "trials evaluated in one batch"),
        loop_trials=(int, 32, "of those, how many the one-at-a-time loop evaluates"),
        starts=(int, 32, "starts explored for the NNC's data"),
        horizon=(int, 50, "control steps per trial"),
    )
    trials, loop_n = (64, 4) if args.quick else (args.trials, args.loop_trials)
    if not 1 <= loop_n <= trials:
        raise SystemExit(f"--loop-trials must lie in 1 … --trials ({trials}), got {loop_n}")
    sim = ArmSim("wall", device=args.device)
    g = torch.Generator().manual_seed(0)
    starts = sim.sample_free(8 if args.quick else args.starts, g, outside_goal=True)
    ga = default_ga(sim, trials=1, max_generations=10 if args.quick else 60)
    solutions = explore_global(sim, starts, ga, g)
    steps = fracture(sim, solutions.starts, solutions.actions)
    nnc = NNC(3, 3, radius=0.4, sigma=0.8, device=sim.device).fit(steps.state, steps.action)
    n, step = sim.n_joints, sim.max_step
    policy = Policy(nnc, -step, step, features=lambda state: state[:, :n])
    controller = Mocca(plant=ArmPlant(sim), policy=policy).actor("policy")
    starts = sim.sample_free(trials, torch.Generator().manual_seed(1), outside_goal=True)
    spread = [i * trials // loop_n for i in range(loop_n)]
    results = {}

    def batched():
        results["batched"] = evaluate(sim, controller, trials, args.horizon, starts=starts)

    def looped():
        results["looped"] = [
            evaluate(sim, controller, 1, args.horizon, starts=starts[i : i + 1]) for i in spread
        ]

    batched(), looped()  # warm-up
    times = {"batched": [], "looped": []}
    for _ in range(args.repeats):
        for name, fn in (("batched", batched), ("looped", looped)):
            times[name].append(median_seconds(fn, 1, args.device, warmup=0))
    t_batch, t_loop = (statistics.median(times[name]) for name in ("batched", "looped"))
    # the harness is batch-independent (tested); an NNC's distances are computed by matrix
    # products whose rounding depends on the batch, which contacts can amplify
    gaps = [
        float(wrap_angle(one.q[0] - results["batched"].q[i]).abs().max())
        for one, i in zip(results["looped"], spread)
    ]
    report(
        "evaluate",
        t_loop / loop_n,
        t_batch / trials,
        f"the same harness and NNC controller evaluating one trial at a time ({loop_n} of the "
        f"trials, spread evenly), seconds per trial (medians of {args.repeats} runs)",
        args.device,
        trials=trials,
        horizon=args.horizon,
        nodes=nnc.n_nodes,
        trials_per_second=trials / t_batch,
        baseline_trials_per_second=loop_n / t_loop,
        batched_seconds=t_batch,
        loop_seconds=t_loop,
        loop_max_state_difference=max(gaps),
        success_rate=results["batched"].summary()["success_rate"],
    )


if __name__ == "__main__":
    main()
