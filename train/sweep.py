"""A map sweep: the headline pipeline (``train/evaluator_control.py``: explore the map, learn
the critic, evaluator-based control, the harness) on many maps, one line each in a summary
table (markdown, JSON, TensorBoard).

    python train/sweep.py --maps wall,open,path/to/map.txt [--maps-dir DIR]
        [--critic nnc-antq-walls] [--dream 5] [--trials 100] [--horizon 50] [--starts 400]
        [--quick] [--seed 0] [--device cpu] [--logdir DIR] [--summary-json PATH] [--resume RUN_DIR]
    torchrun --nproc-per-node N train/sweep.py …   (the maps shared among N processes)

Each map is one run of ``evaluator_control.py`` with the same settings, as a process of its
own (nothing is tuned per map); its row is that run's summary.  Under ``torchrun`` the ranks
take the maps from one queue (whichever rank is free takes the next map) and rank 0 writes
the table; on several machines each rank's runs write under the run folder of its own
machine and the rows come to rank 0 over the process group.  Every finished map's row is
saved under ``RUN_DIR/rows/``: ``--resume RUN_DIR`` (same settings) runs only the missing maps.
"""

from __future__ import annotations

import experiment_tools.threads  # noqa: F401  (first: OpenMP waits without spinning)

# isort: split

import time
from dataclasses import dataclass
from pathlib import Path

from arm_env import load_map
from arm_env.control.critics import CRITICS
from experiment_tools.arm_runs import ArmRunArgs, script_argv
from experiment_tools.experiment import (
    finish_table,
    option,
    parse,
    run_main,
    run_rows,
    run_script,
    start_table,
)

HERE = Path(__file__).resolve().parent
COLUMNS = (
    "success_rate",
    "reachable_success_rate",
    "path_ratio",
    "mean_final_distance",
    "value_rmse",
    "train_seconds",
    "seconds",
)


@dataclass
class Args(ArmRunArgs):
    maps: str = option("", "comma-separated map names or files")
    maps_dir: str = option("", "a folder: every *.txt map in it too")
    # the main job's critic (scripts/demo.sh)
    critic: str = option("nnc-antq-walls", "evaluator_control.py --critic", choices=CRITICS)
    dream: int = option(5, "evaluator_control.py --dream (NNC)", interval="[0, inf)")
    starts: int = option(400, "starts explored per map", interval="[1, inf)")
    resume: str = option("", "run folder of a killed run to finish")
    jobs: int = option(0, "rows at a time (0: one per core/rank)", interval="[0, inf)")


def map_list(args) -> list[str]:
    """The maps asked for, in order (the folder's sorted), each loaded once to fail early."""
    maps = [m for m in args.maps.split(",") if m]
    if args.maps_dir:
        folder = Path(args.maps_dir)
        if not folder.is_dir():
            raise SystemExit(f"--maps-dir {folder} is not a folder")
        maps += [str(p) for p in sorted(folder.glob("*.txt"))]
    if not maps:
        raise SystemExit("give the maps: --maps wall,open,… and/or --maps-dir DIR")
    if len(set(maps)) != len(maps):
        raise SystemExit(f"a map is named twice in {maps}")
    for m in maps:
        try:
            load_map(m)
        except (OSError, ValueError) as error:
            raise SystemExit(f"map {m!r}: {error}") from None
    return maps


def main() -> None:
    args = parse(Args, __doc__)
    maps = map_list(args)
    if args.quick:  # what evaluator_control.py --quick runs
        args.cap(trials=16, horizon=30)
    table = start_table("sweep", args, "sweep")
    world, writer, logdir, threads = table.world, table.writer, table.logdir, table.threads
    settings = {k: getattr(args, k) for k in ("critic", "dream", "quick", "device", "seed",
                "trials", "horizon", "starts")}  # fmt: skip
    # the maps by content, so that a resumed sweep refuses a map file that changed
    settings["maps"] = [[m, load_map(m).to_text()] for m in maps]

    def run_row(i: int) -> dict:
        out = logdir / f"{i:03d}-{Path(maps[i]).stem}"
        argv = script_argv(HERE / "evaluator_control.py", args, out) + [
            "--map", maps[i],
            "--critic", args.critic,
            "--dream", str(args.dream),
            "--starts", str(args.starts),
        ]  # fmt: skip
        start = time.perf_counter()
        row = {"map": maps[i], **run_script(argv, out / "summary.json", maps[i], threads)}
        row["map_name"], row["map"] = row.pop("map"), maps[i]
        print(f"{maps[i]}: success {row['success_rate']:.3f} ({time.perf_counter() - start:.0f} s)")
        return row

    rows = run_rows(world, logdir / "rows", settings, len(maps), run_row, jobs=table.jobs)
    if rows is None:
        world.close()
        return
    success = [row["success_rate"] for row in rows]
    figures = {
        "maps": len(rows),
        "critic": args.critic,
        "sim_backend": args.sim_backend,
        "trials": args.trials,
        "world_size": world.size,
        "mean_success_rate": sum(success) / len(success),
        "min_success_rate": min(success),
        "seconds": time.perf_counter() - table.begin,
    }
    finish_table(
        writer, logdir, "sweep", rows, "map", COLUMNS, figures, args.summary_json, tag_rows=False
    )
    world.close()


if __name__ == "__main__":
    run_main(main)
