"""Every controller of the project on one map, with the same trials: local, global,
evaluator-based with each critic, ADHDP in both forms, and the baseline a user would
otherwise pick (Stable-Baselines3's PPO, the ``[rl]`` extra) — a markdown table, a JSON file
and TensorBoard.

    python train/compare.py [--map wall] [--dataset PATH] [--trials 100] [--horizon 50]
        [--controllers NAME,...] [--quick] [--seed 0] [--device cpu] [--logdir DIR]
        [--summary-json PATH]

One exploration serves every controller that learns from GA solutions: the script explores
the map itself (``--starts``) unless ``--dataset`` names a saved one, then runs each
controller's own script on it (``--dataset``, the same ``--trials``, ``--horizon`` and
``--seed``, hence the same start states: every script draws the harness's starts from the
seed alone).  The controllers that learn online (ADHDP, PPO) explore the map themselves and
get ``--map`` only.  Each row is what that script reports — its summary JSON — so the table
holds nothing the scripts do not.  ``--map`` takes any map file; nothing is tuned per map.

Under ``torchrun --nproc-per-node N`` the ranks explore the blocks of the shared exploration
together, then take the controllers from one queue (the online learners, the longest, first),
each run as a process of its own (``run_script``: forked from a server that imported torch
and the project once); rank 0 writes the table.  Without ``torchrun`` the rows run ``--jobs``
at a time (default one per core, each with its share of the threads).  Every finished row is
saved under ``RUN_DIR/rows/`` and the exploration's blocks under
``RUN_DIR/exploration-checkpoints/``: ``--resume RUN_DIR`` (same settings) finishes a killed
comparison without redoing them.
"""

from __future__ import annotations

import experiment_tools.threads  # noqa: F401  (first: OpenMP waits without spinning)

# isort: split

import json
import time
from dataclasses import dataclass
from importlib.util import find_spec
from pathlib import Path

from arm_env import load_map
from arm_env.control.critics import CRITICS
from arm_env.exploration.explore import explore_and_save, load_exploration
from experiment_tools.arm_runs import ArmRunArgs, ExplorationArgs, script_argv
from experiment_tools.experiment import (
    finish_table,
    option,
    parse,
    run_main,
    run_rows,
    run_script,
    start_table,
)
from torchfuzzy.distributed import atomic_write

HERE = Path(__file__).resolve().parent
#: name → (script, its arguments); local controllers learn on the open map and are judged
#: on this one (they take the goal as input and ignore obstacles, §8.1); the OWN_DATA
#: scripts learn from their own experience (or, OMPL, plan) and take no dataset
CONTROLLERS: dict[str, tuple[str, tuple[str, ...]]] = {
    "local-flc": ("local_control.py", ("--model", "flc")),
    "local-ffn": ("local_control.py", ("--model", "ffn", "--starts", "500")),
    "global-mlp": ("global_control.py", ("--model", "mlp")),
    "global-rbf": ("global_control.py", ("--model", "rbf")),
    "global-nnc": ("global_control.py", ("--model", "nnc")),
    "global-nnc-wta": ("global_control.py", ("--model", "nnc-wta")),
    # each critic as the thesis (or TD(λ)) has it: Ant-Q without the graph continuation (the
    # roadmap critic, of the moves between nodes only, is not the thesis's)
    **{
        f"evaluator-{critic}": ("evaluator_control.py", ("--critic", critic, "--reach", "0"))
        for critic in CRITICS
        if critic != "nnc-roadmap"
    },
    # the main job's critic: the single pass continued over moves, then five rounds of dreaming
    "evaluator-nnc-antq-walls-dream": (
        "evaluator_control.py",
        ("--critic", "nnc-antq-walls", "--dream", "5"),
    ),
    "adhdp-stable": ("adhdp.py", ("--form", "stable")),
    "adhdp-paper": ("adhdp.py", ("--form", "paper")),
    "ppo": ("ppo.py", ()),
    # the motion planner a user would otherwise pick: planning per start, nothing learnt
    "ompl": ("ompl_control.py", ()),
}
#: rows that need an optional package, and the package (left out, with a line, without it)
NEEDS = {"ompl": "ompl"}
OWN_DATA = ("adhdp.py", "ppo.py", "ompl_control.py")
#: the order the rows are handed out in: the longest first, so that the rows that finish
#: last are short ones and the two slots end together.  Each row's seconds as measured here
#: (2 cores, two rows at a time, one thread each); a row not listed goes last.  Only the
#: order depends on it, never a row's result
ROW_SECONDS = {
    "ppo": 353, "adhdp-stable": 201, "adhdp-paper": 48, "evaluator-td-anfis": 42,
    "evaluator-td-ffn": 42, "evaluator-nnc-antq-walls-dream": 35, "evaluator-td-rbf": 35,
    "evaluator-td-mlp": 25, "global-rbf": 16, "evaluator-nnc": 12, "local-ffn": 12,
    "ompl": 12, "global-nnc": 8, "global-nnc-wta": 7, "evaluator-nnc-antq": 6,
    "evaluator-nnc-antq-walls": 5, "evaluator-nnc-biased": 5, "global-mlp": 4,
    "evaluator-exact": 3, "local-flc": 2,
}  # fmt: skip
COLUMNS = (
    "success_rate",
    "mean_final_distance",
    "reachable_success_rate",
    "path_ratio",
    "planner_path_ratio",
    "value_rmse",
    "explore_seconds",
    "train_seconds",
    "critic_seconds",
    "learn_seconds",
    "planning_seconds_per_trial",
    "seconds",
)


@dataclass
class Args(ArmRunArgs, ExplorationArgs):
    controllers: str = option("", "comma-separated subset (all)")
    resume: str = option("", "run folder of a killed run to finish")
    jobs: int = option(0, "rows at a time (0: one per core/rank)", interval="[0, inf)")


def main() -> None:
    args = parse(Args, __doc__)
    names = [v for v in args.controllers.split(",") if v] or list(CONTROLLERS)
    unknown = [v for v in names if v not in CONTROLLERS]
    if unknown:
        raise SystemExit(f"unknown controllers {unknown}; valid: {', '.join(CONTROLLERS)}")
    missing = [v for v in names if v in NEEDS and find_spec(NEEDS[v]) is None]
    for name in missing:  # said, and left out: the other rows need nothing extra
        print(f"{name}: left out, it needs the {NEEDS[name]} package (pip install "
              f"'torchfuzzy-control[{NEEDS[name]}]')", flush=True)  # fmt: skip
    names = [v for v in names if v not in missing]
    if args.quick:
        args.cap(starts=12, trials=16)
    table = start_table("compare", args, "comparison")
    world, writer, logdir, threads = table.world, table.writer, table.logdir, table.threads
    # what the rows depend on: a resumed comparison must have been started with the same
    settings = {k: getattr(args, k) for k in ("map", "dataset", "quick", "device", "seed",
                "trials", "horizon", "starts", "ga_trials", "max_generations")}  # fmt: skip
    settings["map_text"] = load_map(args.map).to_text()
    dataset = args.dataset
    explore_seconds = 0.0
    if not dataset and any(CONTROLLERS[v][0] not in OWN_DATA for v in names):
        sim = args.make_sim(world.device(args.device))
        start = time.perf_counter()
        generations = 30 if args.quick else args.max_generations
        path = logdir / "exploration.pt"
        timing = logdir / "exploration_seconds.json"
        if world.broadcast(path.exists() and timing.exists()):  # a resumed run's exploration
            explore_seconds = world.broadcast(
                json.loads(timing.read_text()) if world.is_main else None
            )
        else:
            explore_and_save(sim, args.starts, path, args.seed, args.ga_trials, generations,
                             world, logdir / "exploration-checkpoints")  # fmt: skip
            explore_seconds = world.broadcast(time.perf_counter() - start)  # rank 0's time
            if world.is_main:
                atomic_write(timing, json.dumps(explore_seconds))
        # rank 0's dataset where every rank's scripts can read it (no shared filesystem
        # needed: a rank that does not see the file writes the copy it is sent)
        if world.is_main:
            load_exploration(path, sim)  # a bad dataset is refused here, before any row runs
        data = world.broadcast(path.read_bytes() if world.is_main else None)
        if not path.exists():
            atomic_write(path, data)
        dataset = str(path)
        if world.is_main:
            print(f"explored {args.starts} starts in {explore_seconds:.0f} s", flush=True)

    def run_row(i: int) -> dict:
        name = names[i]
        script, extra = CONTROLLERS[name]
        out = logdir / name
        argv = [*script_argv(HERE / script, args, out), *extra]
        if script == "local_control.py":
            argv += ["--eval-map", args.map]
        elif script in OWN_DATA:
            argv += ["--map", args.map]
        else:
            argv += ["--map", args.map, "--dataset", dataset]
        start = time.perf_counter()
        row = {"controller": name, **run_script(argv, out / "summary.json", name, threads)}
        if script != "local_control.py" and script not in OWN_DATA:
            # the shared exploration is part of what every learner needed
            row["explore_seconds"] = explore_seconds
        # what it took to get this controller from nothing: its exploration and its training
        row["learn_seconds"] = row.get("explore_seconds", 0.0) + row.get("train_seconds", 0.0)
        print(f"{name}: success {row['success_rate']:.3f} ({time.perf_counter() - start:.0f} s)")
        return row

    # the rows not finished yet, from one queue, the longest first
    rows = run_rows(
        world, logdir / "rows", {**settings, "controllers": names}, len(names), run_row,
        order=lambda i: -ROW_SECONDS.get(names[i], 0),
        jobs=table.jobs,
    )  # fmt: skip
    if rows is None:
        world.close()
        return
    figures = {
        "map": args.map,
        "trials": args.trials,
        "horizon": args.horizon,
        "controllers": len(rows),
        "sim_backend": args.sim_backend,
        "world_size": world.size,
        "explore_seconds": explore_seconds,
        "dataset": dataset,
        "seconds": time.perf_counter() - table.begin,
    }
    # the JSON file: one row per controller, named, with its script's summary keys
    finish_table(writer, logdir, "compare", rows, "controller", COLUMNS, figures, args.summary_json)
    world.close()


if __name__ == "__main__":
    run_main(main)
