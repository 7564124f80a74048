"""Sharded exploration: solutions per second of ``train/explore.py`` under ``torchrun`` with
``--ranks`` processes of one thread each, against the same run in one process of one thread.

python benchmarks/ranks.py [--quick] [--ranks 2] [--starts 200] [--repeats 3] [--device cpu]

Both explore the same starts (blocks of 50 with streams of their own, one GA trial) and must
write the same dataset (``same_dataset``); the times are the scripts' own ``seconds`` (the
exploration, without start-up), medians over the repeats, the two alternating.  On a machine
with fewer cores than ranks the ratio measures the oversubscription, not the scaling.
"""

from __future__ import annotations

import experiment_tools.threads  # noqa: F401  (first: OpenMP waits without spinning)

# isort: split

import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import torch

from experiment_tools.benchmark import parse_args, report

ROOT = Path(__file__).resolve().parents[1]


def explore(folder: Path, ranks: int, starts: int, generations: int, device: str) -> dict:
    launcher = [sys.executable]
    if ranks > 1:
        launcher += ["-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={ranks}"]
    argv = [*launcher, str(ROOT / "train" / "explore.py"), "--map", "wall", "--starts",
            str(starts), "--block-size", "50" if starts >= 100 else "4", "--trials", "1",
            "--max-generations", str(generations), "--consistency-starts", "0", "--pictures",
            "0", "--device", device, "--logdir", str(folder), "--summary-json",
            str(folder / "s.json")]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(argv, capture_output=True, text=True, env=env)
    if done.returncode != 0:
        raise SystemExit(done.stderr[-3000:])
    return json.loads((folder / "s.json").read_text())


def main() -> None:
    args = parse_args(
        __doc__.splitlines()[0],
        ranks=(int, 2, "processes of the sharded run"),
        starts=(int, 200, "starts explored"),
    )
    starts, generations = (8, 10) if args.quick else (args.starts, 300)
    times = {1: [], args.ranks: []}
    same = True
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            data = {}
            for ranks in (1, args.ranks):
                folder = Path(tmp) / f"{ranks}-{r}"
                times[ranks].append(
                    explore(folder, ranks, starts, generations, args.device)["seconds"]
                )
                data[ranks] = torch.load(folder / "exploration.pt", weights_only=True)
            same &= torch.equal(data[1]["actions"], data[args.ranks]["actions"])
    one, many = (statistics.median(times[k]) for k in (1, args.ranks))
    report(
        "ranks",
        one,
        many,
        f"train/explore.py in one process of one thread ({starts} starts, one GA trial), "
        f"seconds (medians of {args.repeats})",
        args.device,
        ranks=args.ranks,
        starts=starts,
        solutions_per_second=starts / many,
        baseline_solutions_per_second=starts / one,
        same_dataset=bool(same),
        cores=os.cpu_count(),
    )


if __name__ == "__main__":
    main()
