"""NNC single-pass training and inference against the per-sample reference loop.

    python benchmarks/nnc.py [--quick] [--device cpu|cuda] [--samples N] [--radius R]

Data: N samples uniform in the joint box [-π, π]^3 with a scalar target (the global
controller's state space, §8.2.3).  The default radius gives about 1,400 nodes, more than the
thesis's largest NNC (801 clusters).

Inference for control: an evaluator on ``(sin q, cos q)`` with about 20,000 nodes (the
main job's critic ends with 19,281), queried for 64 candidates in a box of ±2 control steps
around 512 states (32,768 queries, one search round of evaluator-based control):

- ``local_vs_balltree``: the local sum as it was — scikit-learn's ball tree finding each
  query's nodes within ``cutoff · σ`` as a sparse graph, then the compiled sum over its rows
  — against the compiled grid search that sums the neighbours as it finds them
  (``torchfuzzy.neighbours.GridSearch``, the joint angles declared as ``circles``).  The
  two find the same neighbours, and with the tree's rows put in the grid's order the same
  outputs to the last bit (checked before any figure is reported).
- ``inference_ratio``: the sum over every node (``NNC.forward_dense``) against the local
  sum, the same outputs within ``NNC.LOCAL_TOLERANCE``.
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
    circles = ((0, 3), (1, 4), (2, 5))
    value = NNC(6, 1, radius=0.1, sigma=0.1, mode="max", bias=1e-6, circles=circles,
                dtype=torch.float64)  # fmt: skip
    value = value.to(args.device).fit(
        features(q).to(args.device),
        100 * torch.rand(m, 1, generator=g, dtype=torch.float64).to(args.device),
    )
    box = (torch.rand(states, 64, 3, generator=g, dtype=torch.float64) * 2 - 1) * 2 * math.pi / 20
    queries = features((q[:states, None] + box).reshape(-1, 3)).to(args.device)
    # the median of 3 runs of this 50-ms call swung from 4.3 to 7.0 in local_vs_balltree
    # from one benchmark run to the next: both sides of that ratio run for a second
    fast = 0.0 if args.quick else 1.0
    local = median_seconds(lambda: value(queries), args.repeats, args.device, min_seconds=fast)
    dense = median_seconds(lambda: value.forward_dense(queries), args.repeats, args.device)
    gap = float((value(queries) - value.forward_dense(queries)).abs().max())
    if gap > NNC.LOCAL_TOLERANCE * float(value.values.abs().max()):
        raise SystemExit(f"local and dense NNC inference differ by {gap}; not reporting")
    tree_seconds, tree_gap = _ball_tree_baseline(value, queries, args, fast)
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
        local_vs_balltree=tree_seconds / local,
        balltree_seconds=tree_seconds,
        balltree_max_difference=tree_gap,
        inference_ratio=dense / local,
        inference_nodes=value.n_nodes,
        inference_queries=int(queries.shape[0]),
        inference_dense_seconds=dense,
        inference_local_seconds=local,
        inference_max_difference=gap,
    )


def _ball_tree_baseline(
    value: NNC, queries: torch.Tensor, args, min_seconds: float
) -> tuple[float, float]:
    """The ball-tree local sum's time on ``queries``, and how far its outputs lie from the
    grid's (it adds each query's neighbours in the tree's order: rounding apart).  Exits
    where the two find other neighbours, or where, added in one order, they differ at all."""
    import numpy as np

    from torchfuzzy import _nnc_kernel
    from torchfuzzy.neighbours import BallTreeSearch

    radius = value.cutoff * float(value.sigmas.max())
    points = value.centers.numpy()
    tree = BallTreeSearch(points, radius)
    x = queries.numpy()
    shift = value.counts.new_zeros(value.n_nodes)  # mode "max": no count shift

    def old_path():
        indptr, indices = tree.rows(x)
        return _nnc_kernel.softmax_rows(queries, value.centers, value.sigmas, shift,
                                        value.values, value.bias, indptr, indices)  # fmt: skip

    seconds = median_seconds(old_path, args.repeats, args.device, min_seconds=min_seconds)
    grid = value._search()
    grid_out, _, counts = grid.softmax(x, value.sigmas.square().numpy(), shift.numpy(),
                                       value.values.numpy(), value.bias)  # fmt: skip
    indptr, indices = tree.rows(x)
    if not np.array_equal(np.diff(indptr), counts):
        raise SystemExit("the grid and the ball tree find other neighbours; not reporting")
    rows = np.split(indices, indptr[1:-1])
    ordered = np.concatenate([r[np.argsort(grid.rank[r])] for r in rows]).astype(np.int64)
    same_order, _ = _nnc_kernel.softmax_rows(queries, value.centers, value.sigmas, shift,
                                             value.values, value.bias, indptr, ordered)  # fmt: skip
    if not torch.equal(same_order, torch.from_numpy(grid_out)):
        raise SystemExit("the grid's sum differs from the CSR kernel's in one order; not reporting")
    return seconds, float((old_path()[0] - torch.from_numpy(grid_out)).abs().max())


if __name__ == "__main__":
    main()
