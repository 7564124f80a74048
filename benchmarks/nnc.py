"""NNC single-pass training and inference against the per-sample reference loop.

    python benchmarks/nnc.py [--quick] [--device cpu|cuda] [--samples N] [--radius R]

Data: N samples uniform in the joint box [-π, π]^3 with a scalar target (the global
controller's state space, §8.2.3).  The default radius gives about 1,400 nodes, more than the
thesis's largest NNC (801 clusters).

Inference for control (``inference_ratio``): an evaluator on ``(sin q, cos q)`` with about
12,000 nodes, queried for 64 candidates in a box of ±2 control steps around 512 states
(32,768 queries, one search round of evaluator-based control): the local sum over nearby
nodes against the sum over every node (``NNC.forward_dense``), same outputs within
``NNC.LOCAL_TOLERANCE``.
"""

from __future__ import annotations

import experiment_tools.threads  # noqa: F401  (first: OpenMP waits without spinning)

# isort: split

import math

import torch

from experiment_tools.benchmark import median_seconds, parse_args, report
from torchfuzzy import NNC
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
    # the baseline is slow but its time swings by a third from one run to the next here
    # (2.9-4.5 s): the median of three runs (one with --quick)
    baseline = median_seconds(
        lambda: nnc_fit_per_sample(x, y, args.radius), 1 if args.quick else 3, args.device,
        warmup=0,
    )  # fmt: skip
    centers, _, counts = nnc_fit_per_sample(x, y, args.radius)
    if not (torch.equal(centers, model.centers) and torch.equal(counts, model.counts)):
        raise SystemExit("fast and reference NNC disagree; not reporting a ratio")

    probe = ((torch.rand(n, 3, generator=g) * 2 - 1) * math.pi).to(args.device)
    infer = median_seconds(lambda: model(probe), args.repeats, args.device)

    # the evaluator's case: sin/cos features, many nodes, clustered queries
    m, states = (3_000, 64) if args.quick else (24_000, 512)
    q = (torch.rand(m, 3, generator=g, dtype=torch.float64) * 2 - 1) * math.pi
    features = lambda q: torch.cat([q.sin(), q.cos()], -1)  # noqa: E731
    value = NNC(6, 1, radius=0.1, sigma=0.1, mode="max", bias=1e-6, dtype=torch.float64)
    value = value.to(args.device).fit(
        features(q).to(args.device),
        100 * torch.rand(m, 1, generator=g, dtype=torch.float64).to(args.device),
    )
    box = (torch.rand(states, 64, 3, generator=g, dtype=torch.float64) * 2 - 1) * 2 * math.pi / 20
    queries = features((q[:states, None] + box).reshape(-1, 3)).to(args.device)
    local = median_seconds(lambda: value(queries), args.repeats, args.device)
    dense = median_seconds(lambda: value.forward_dense(queries), args.repeats, args.device)
    gap = float((value(queries) - value.forward_dense(queries)).abs().max())
    if gap > NNC.LOCAL_TOLERANCE * float(value.values.abs().max()):
        raise SystemExit(f"local and dense NNC inference differ by {gap}; not reporting")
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
        inference_ratio=dense / local,
        inference_nodes=value.n_nodes,
        inference_queries=int(queries.shape[0]),
        inference_dense_seconds=dense,
        inference_local_seconds=local,
        inference_max_difference=gap,
    )


if __name__ == "__main__":
    main()
