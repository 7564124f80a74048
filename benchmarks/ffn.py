"""GaussianFFN forward + backward throughput against a per-rule loop of the same math.

python benchmarks/ffn.py [--quick] [--device cpu|cuda] [--batch B] [--rules R]
"""

from __future__ import annotations

import experiment_tools.threads  # noqa: F401  (first: OpenMP waits without spinning)

# isort: split

import torch

from experiment_tools.benchmark import median_seconds, parse_args, report
from torchfuzzy import GaussianFFN
from torchfuzzy.reference import ffn_reference


def main() -> None:
    args = parse_args(
        __doc__.splitlines()[0],
        batch=(int, 4096, "samples per step"),
        rules=(int, 64, "rules"),
    )
    batch, rules = (256, 8) if args.quick else (args.batch, args.rules)
    torch.manual_seed(0)
    ffn = GaussianFFN(3, rules, 3, device=args.device)
    x = torch.rand(batch, 3, device=args.device) * 2 - 1
    target = torch.rand(batch, 3, device=args.device)

    def ours():
        ffn.zero_grad()
        torch.mean((ffn(x) - target) ** 2).backward()

    def baseline():
        ffn.zero_grad()
        torch.mean(
            (ffn_reference(x, ffn.centers, ffn.sigmas, ffn.consequents) - target) ** 2
        ).backward()

    torch.testing.assert_close(ffn(x), ffn_reference(x, ffn.centers, ffn.sigmas, ffn.consequents))
    steps = 20
    t_ours = median_seconds(lambda: [ours() for _ in range(steps)], args.repeats, args.device)
    t_base = median_seconds(lambda: [baseline() for _ in range(steps)], args.repeats, args.device)
    report(
        "ffn",
        t_base,
        t_ours,
        "per-rule Python loop of eq 2.10 (torchfuzzy.reference.ffn_reference), forward + backward",
        args.device,
        batch=batch,
        rules=rules,
        samples_per_second=batch * steps / t_ours,
        baseline_samples_per_second=batch * steps / t_base,
    )


if __name__ == "__main__":
    main()
