"""The exact planner on a map: build figures, steps-to-goal statistics, and a picture of an
optimal path from a random start (the physical-limit baseline of thesis ch. 3).

    python train/plan.py [--map wall] [--reach 2] [--seed 0] [--png PATH] [--logdir DIR]
        [--summary-json PATH]
"""

from __future__ import annotations

import experiment_tools.threads  # noqa: F401  (first: OpenMP waits without spinning)

# isort: split

from dataclasses import dataclass

import torch

from arm_env import ArmSim
from arm_env.pictures.render import log_image, render, save_png
from arm_env.planning.planner import plan
from arm_env.world.ccd import BACKENDS
from experiment_tools.experiment import RunArgs, finish_run, option, parse, run_main, start_run


@dataclass
class Args(RunArgs):
    map: str = option("wall", "shipped map name or map file path")
    sim_backend: str = option("auto", "continuous collision", choices=BACKENDS)
    png: str = option("", "PNG of an optimal path (default in logdir)")
    gamma: float = option(0.97, "discount per control step", interval="(0, 1]")
    reach: int = option(
        2, "grid steps per joint a move takes (2: the fine grid; 1: the thesis's)",
        interval="[1, inf)",
    )  # fmt: skip


def main() -> None:
    args = parse(Args, __doc__)
    writer, logdir = start_run("plan", args)
    sim = ArmSim(args.map, device=args.device, backend=args.sim_backend)
    solved = plan(sim, reach=args.reach)
    steps, free = solved.steps, solved.free
    reachable = steps >= 0
    finite = steps[reachable].float()
    writer.add_histogram("plan/steps_to_goal", finite.cpu(), 0)

    g = torch.Generator().manual_seed(args.seed)
    start = sim.sample_free(1, g, outside_goal=True)[0]
    path = solved.path(start)
    picture = render(sim, q=path[-1], trajectory=path)
    png = save_png(picture, args.png or logdir / "optimal_path.png")
    log_image(writer, "plan/optimal_path", picture)
    summary = {
        "map": args.map,
        "sim_backend": sim.ccd.backend,
        "reach": solved.reach,
        "points_per_joint": solved.points_per_joint,
        "grid_states": int(steps.numel()),
        "free_states": int(free.sum()),
        "free_states_reaching_goal": int((free & reachable).sum()),
        "all_free_reach_goal": bool((free <= reachable).all()),
        "median_steps": float(finite.median()),
        "max_steps": int(finite.max()),
        "mean_value": float((100 * args.gamma**finite).mean()),
        "build_seconds": solved.build_seconds,
        "memory_mb": solved.memory_bytes / 2**20,
        "pictured_path_steps": len(path) - 1,
        "png": str(png),
    }
    finish_run(writer, logdir, summary, args.summary_json or None)


if __name__ == "__main__":
    run_main(main)
