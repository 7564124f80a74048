"""Demo: learn a 2-D function with a GaussianFFN (backprop) and an NNC (single pass), log the
train/test curves to TensorBoard and print the learned rules.

    python train/demo.py [--quick] [--device cpu] [--seed 0] [--logdir DIR] [--summary-json PATH]

Target: f(x1, x2) = sin(x1) cos(x2) on [-π, π]².
"""

from __future__ import annotations

import experiment_tools.threads  # noqa: F401  (first: OpenMP waits without spinning)

# isort: split

import math
import time
from dataclasses import dataclass

import torch
from tqdm import tqdm

from experiment_tools.experiment import RunArgs, finish_run, option, parse, run_main, start_run
from torchfuzzy import NNC, GaussianFFN
from torchfuzzy.distributed import atomic_save


@dataclass
class Args(RunArgs):
    rules: int = option(16, "GaussianFFN rules", interval="[1, inf)")
    epochs: int = option(300, "GaussianFFN training epochs", interval="[1, inf)")
    samples: int = option(2000, "training samples", interval="[2, inf)")
    radius: float = option(0.5, "NNC cluster radius", interval="(0, inf)")
    sigma: float = option(0.4, "NNC smoothing sigma", interval="(0, inf)")


def target(x: torch.Tensor) -> torch.Tensor:
    return x[:, :1].sin() * x[:, 1:].cos()


def main() -> None:
    args = parse(Args, __doc__)
    if args.quick:
        args.cap(epochs=40, samples=400)
    writer, logdir = start_run("demo", args)
    g = torch.Generator().manual_seed(args.seed)
    x_train = ((torch.rand(args.samples, 2, generator=g) * 2 - 1) * math.pi).to(args.device)
    x_test = ((torch.rand(1000, 2, generator=g) * 2 - 1) * math.pi).to(args.device)
    y_train, y_test = target(x_train), target(x_test)
    rmse = lambda model, x, y: float(torch.sqrt(torch.mean((model(x) - y) ** 2)))  # noqa: E731

    # GaussianFFN: rules placed by k-means, consequents by least squares, then backprop
    start = time.perf_counter()
    ffn = GaussianFFN(2, args.rules, 1, device=args.device).initialize(
        x_train, y_train, generator=g
    )
    optimiser = torch.optim.Adam(ffn.parameters(), lr=0.01)
    for epoch in tqdm(range(args.epochs), desc="GaussianFFN", leave=False):
        optimiser.zero_grad()
        loss = torch.mean((ffn(x_train) - y_train) ** 2)
        loss.backward()
        optimiser.step()
        with torch.no_grad():
            writer.add_scalar("ffn/rmse_train", loss.sqrt().item(), epoch)
            writer.add_scalar("ffn/rmse_test", rmse(ffn, x_test, y_test), epoch)
    ffn_seconds = time.perf_counter() - start

    # NNC: one pass; the curves follow the number of samples seen (thesis Fig 8.22)
    start = time.perf_counter()
    nnc = NNC(2, 1, radius=args.radius, sigma=args.sigma, device=args.device)
    step = max(1, args.samples // 50)
    for seen in tqdm(range(step, args.samples + 1, step), desc="NNC", leave=False):
        nnc.partial_fit(x_train[seen - step : seen], y_train[seen - step : seen])
        with torch.no_grad():
            writer.add_scalar("nnc/rmse_train", rmse(nnc, x_train[:seen], y_train[:seen]), seen)
            writer.add_scalar("nnc/rmse_test", rmse(nnc, x_test, y_test), seen)
            writer.add_scalar("nnc/nodes", nnc.n_nodes, seen)
    nnc_seconds = time.perf_counter() - start

    atomic_save(ffn.state_dict(), logdir / "ffn.pt")
    atomic_save(nnc.state_dict(), logdir / "nnc.pt")
    print("GaussianFFN rules:")
    print(ffn.rules_text(input_names=["x1", "x2"], output_names=["y"], labels=3, precision=2))
    print("NNC rules (the 8 most active on the test data):")
    nnc_rules = nnc.rules_text(input_names=["x1", "x2"], output_names=["y"], precision=2, x=x_test)
    lines = nnc_rules.splitlines()
    active = sorted(lines[1:], key=lambda line: -float(line.rsplit("# firing", 1)[1]))[:8]
    print("\n".join([lines[0], *active]) + "\n")
    with torch.no_grad():
        summary = {
            "ffn_rules": args.rules,
            "ffn_rmse_train": rmse(ffn, x_train, y_train),
            "ffn_rmse_test": rmse(ffn, x_test, y_test),
            "ffn_seconds": ffn_seconds,
            "nnc_nodes": nnc.n_nodes,
            "nnc_rmse_train": rmse(nnc, x_train, y_train),
            "nnc_rmse_test": rmse(nnc, x_test, y_test),
            "nnc_seconds": nnc_seconds,
        }
    finish_run(writer, logdir, summary, args.summary_json or None)


if __name__ == "__main__":
    run_main(main)
