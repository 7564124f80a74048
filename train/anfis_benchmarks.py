"""Jang's (1993) ANFIS benchmarks reproduced with hybrid learning.

    python train/anfis_benchmarks.py [--example all|sinc|three-input|mackey-glass|
        mackey-glass-generated] [--quick] [--device cpu] [--logdir DIR] [--summary-json PATH]

- ``sinc``: example 1, z = sinc(x)·sinc(y), 121 grid points on [-10, 10]², 16 rules.
- ``three-input``: example 2, (1 + x^0.5 + y^-1 + z^-1.5)², 216 train / 125 check points,
  8 rules, average percentage error.
- ``mackey-glass``: example 4 on Jang's own files (torchfuzzy/data/jang), Jang's initial bell terms
  (a = 0.444045, b = 2, centres 0.425606 and 1.313696 on every input), 16 rules.
- ``mackey-glass-generated``: the same on a series this script integrates by RK4
  (τ = 17, x(0) = 1.2), t = 118…1117, first 500 pairs train, last 500 check.

Train/check curves go to TensorBoard under ``<example>/rmse_train``, ``<example>/rmse_check``;
the summary table sets our figures beside the paper's.  With ``--example mackey-glass`` the
summary JSON holds ``train_rmse``, ``check_rmse``, ``ndei`` and ``seconds`` at the top level.
"""

from __future__ import annotations

import experiment_tools.threads  # noqa: F401  (first: OpenMP waits without spinning)

# isort: split

import time
from dataclasses import dataclass
from pathlib import Path

import torch
from tqdm import tqdm

from experiment_tools.experiment import RunArgs, finish_run, option, parse, run_main, start_run
from torchfuzzy import ANFIS
from torchfuzzy import datasets as jang
from torchfuzzy.anfis import rmse
from torchfuzzy.datasets import JANG_DATA
from torchfuzzy.distributed import atomic_save, atomic_write

EXAMPLES = ("sinc", "three-input", "mackey-glass", "mackey-glass-generated")
# Jang (1993): figures printed in the paper, for the table
PAPER = {
    "three-input": {"train_ape": 0.043, "check_ape": 1.066},
    "mackey-glass": {"check_rmse": 0.0015, "ndei": 0.007},
    "mackey-glass-generated": {"ndei": 0.007},
}


@dataclass
class Args(RunArgs):
    example: str = option("all", "the example", choices=("all", *EXAMPLES))
    data_dir: str = option(str(JANG_DATA), "Jang's .trn/.chk files")
    epochs: int = option(0, "epochs (0: the example's own)", interval="[0, inf)")
    step_size: float = option(0.1, "Jang's initial step size k", interval="(0, inf)")


def run_example(name: str, args: Args, writer) -> dict[str, float]:
    dev, f64 = args.device, torch.float64
    low_high = None
    if name == "sinc":
        x_train, y_train = jang.sinc_2d()
        x_check = y_check = None
        model = ANFIS(2, 4, 1, dtype=f64, device=dev)
        epochs = 250
    elif name == "three-input":
        x_train, y_train, x_check, y_check = jang.three_input()
        model = ANFIS(3, 2, 1, dtype=f64, device=dev)
        epochs = 200
    else:
        if name == "mackey-glass":
            x_train, y_train = jang.load_jang_file(Path(args.data_dir) / "mackey_glass.trn")
            x_check, y_check = jang.load_jang_file(Path(args.data_dir) / "mackey_glass.chk")
            low_high = (0.425606, 1.313696)  # Jang's initial terms: a = (c2 - c1) / 2, b = 2
        else:
            x, y = jang.mackey_glass_dataset()
            x_train, y_train, x_check, y_check = x[:500], y[:500], x[500:], y[500:]
        model = ANFIS(4, 2, 1, dtype=f64, device=dev)
        epochs = 500
    epochs = args.epochs or (10 if args.quick else epochs)
    to = lambda t: None if t is None else t.to(dev)  # noqa: E731
    x_train, y_train, x_check, y_check = map(to, (x_train, y_train, x_check, y_check))
    model.initialize(x_train)
    if low_high is not None:
        low, high = (torch.full((4,), v, dtype=f64, device=dev) for v in low_high)
        model.membership.spread(low, high)

    bar = tqdm(total=epochs, desc=name, leave=False, disable=args.quick)

    def log(epoch: int, figures: dict[str, float]) -> None:
        writer.add_scalar(f"{name}/rmse_train", figures["train_rmse"], epoch)
        if "check_rmse" in figures:
            writer.add_scalar(f"{name}/rmse_check", figures["check_rmse"], epoch)
        writer.add_scalar(f"{name}/step_size", figures["step_size"], epoch)
        bar.update(epoch < epochs)

    start = time.perf_counter()
    model.fit(
        x_train,
        y_train,
        epochs=epochs,
        step_size=args.step_size,
        x_check=x_check,
        y_check=y_check,
        callback=log,
    )
    seconds = time.perf_counter() - start
    bar.close()
    with torch.no_grad():
        result = {"epochs": epochs, "seconds": seconds, "train_rmse": rmse(model(x_train), y_train)}
        if x_check is not None:
            result["check_rmse"] = rmse(model(x_check), y_check)
        if name == "three-input":
            result["train_ape"] = jang.ape(model(x_train), y_train)
            result["check_ape"] = jang.ape(model(x_check), y_check)
        if name.startswith("mackey-glass"):
            result["ndei"] = jang.ndei(model(x_check), y_check)
    atomic_write(Path(writer.log_dir) / f"{name}.rules.txt", model.rules_text())
    atomic_save(model.state_dict(), Path(writer.log_dir) / f"{name}.pt")
    return result


def main() -> None:
    args = parse(Args, __doc__)
    writer, logdir = start_run("anfis_benchmarks", args)
    names = EXAMPLES if args.example == "all" else (args.example,)
    results = {name: run_example(name, args, writer) for name in names}

    print(f"{'example':<24}{'figure':<12}{'paper':>10}{'ours':>12}")
    for name, result in results.items():
        for key, value in result.items():
            if key in ("epochs", "seconds"):
                continue
            paper = PAPER.get(name, {}).get(key)
            shown = "—" if paper is None else f"{paper:g}"
            print(f"{name:<24}{key:<12}{shown:>10}{value:>12.5g}")
    summary: dict[str, object] = {"examples": ",".join(names)}
    if len(names) == 1:
        summary.update(results[names[0]])
    else:
        for name, result in results.items():
            summary.update({f"{name}/{k}": v for k, v in result.items()})
    finish_run(writer, logdir, summary, args.summary_json or None)


if __name__ == "__main__":
    run_main(main)
