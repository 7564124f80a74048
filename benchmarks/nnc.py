"""NNC single-pass training and inference against the per-sample reference loop.

    python benchmarks/nnc.py [--quick] [--device cpu|cuda] [--samples N] [--radius R]

Data: N samples uniform in the joint box [-π, π]^3 with a scalar target (the global
controller's state space, §8.2.3).  The default radius gives about 1,400 nodes, more than the
thesis's largest NNC (801 clusters).
"""

from __future__ import annotations

import math

import torch

from torchfuzzy import NNC
from torchfuzzy.benchmark import median_seconds, parse_args, report
from torchfuzzy.reference import nnc_fit_per_sample


def main() -> None:
    args = parse_args(
        __doc__.splitlines()[0],
        samples=(int, 100_000, "training samples"),
        radius=(float, 0.5, "cluster radius"),
    )
    n = 5_000 if args.quick else args.samples
    g = torch.Generator().manual_seed(0)
    x = ((torch.rand(n, 3, generator=g) * 2 - 1) * math.pi).to(args.device)
    y = torch.randn(n, 1, generator=g).to(args.device)
    model = NNC(3, 1, radius=args.radius, sigma=args.radius, device=args.device)

    ours = median_seconds(lambda: model.fit(x, y), args.repeats, args.device)
    # the baseline is slow: one repetition of it (after a short warm-up) is enough to time it
    baseline = median_seconds(
        lambda: nnc_fit_per_sample(x, y, args.radius), 1, args.device, warmup=0
    )
    centers, _, counts = nnc_fit_per_sample(x, y, args.radius)
    if not (torch.equal(centers, model.centers) and torch.equal(counts, model.counts)):
        raise SystemExit("fast and reference NNC disagree; not reporting a ratio")

    probe = ((torch.rand(n, 3, generator=g) * 2 - 1) * math.pi).to(args.device)
    infer = median_seconds(lambda: model(probe), args.repeats, args.device)
    report(
        "nnc",
        baseline,
        ours,
        "per-sample Python loop (torchfuzzy.reference.nnc_fit_per_sample), same data, same result",
        args.device,
        samples=n,
        nodes=model.n_nodes,
        radius=args.radius,
        fit_samples_per_second=n / ours,
        baseline_samples_per_second=n / baseline,
        inference_samples_per_second=n / infer,
    )


if __name__ == "__main__":
    main()
