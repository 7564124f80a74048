"""ANFIS hybrid-learning epoch time on Mackey–Glass (500 × 4, 16 rules) against a per-rule
loop implementation of the same math (torchfuzzy.reference.anfis_hybrid_epoch_reference).

python benchmarks/anfis.py [--quick] [--device cpu|cuda] [--epochs E]
"""

from __future__ import annotations

import experiment_tools.threads  # noqa: F401  (first: OpenMP waits without spinning)

# isort: split

import torch

from experiment_tools.benchmark import median_seconds, parse_args, report
from torchfuzzy import ANFIS
from torchfuzzy.anfis import JangStepRule
from torchfuzzy.datasets import JANG_DATA, load_jang_file, mackey_glass_dataset
from torchfuzzy.reference import anfis_hybrid_epoch_reference

DATA = JANG_DATA / "mackey_glass.trn"


def main() -> None:
    args = parse_args(__doc__.splitlines()[0], epochs=(int, 20, "epochs per timed run"))
    epochs = 3 if args.quick else args.epochs
    if DATA.exists():
        x, y = load_jang_file(DATA)
    else:  # the same kind of data, generated
        x, y = (t[:500] for t in mackey_glass_dataset())
    x, y = x.to(args.device), y.to(args.device)
    template = ANFIS(4, 2, 1, dtype=torch.float64, device=args.device).initialize(x)
    start = {k: v.detach().clone() for k, v in template.membership.params.items()}
    index = template.rule_layer.term_index.cpu()

    def ours() -> ANFIS:
        model = ANFIS(4, 2, 1, dtype=torch.float64, device=args.device)
        with torch.no_grad():
            for k, v in start.items():
                model.membership.params[k].copy_(v)
        # a fixed step length, as in the reference (Jang's adaptation would change it)
        rule = JangStepRule(model.premise_parameters(), 0.01, increase=1.0, decrease=1.0)
        return model.fit(x, y, epochs=epochs, optimizer=rule)

    def baseline() -> dict[str, torch.Tensor]:
        params = {k: v.cpu() for k, v in start.items()}
        for _ in range(epochs):
            params, _, _, _ = anfis_hybrid_epoch_reference(
                x.cpu(), y.cpu(), "bell", params, index, 0.01
            )
        return params

    # the same math: both runs end at the same premises
    mine, theirs = ours().membership.params, baseline()
    for k in theirs:
        torch.testing.assert_close(mine[k].detach().cpu(), theirs[k], rtol=1e-6, atol=1e-8)
    t_ours = median_seconds(ours, args.repeats, args.device)
    t_base = median_seconds(baseline, args.repeats, "cpu")
    report(
        "anfis",
        t_base,
        t_ours,
        "per-rule loop of the hybrid epoch (torchfuzzy.reference.anfis_hybrid_epoch_reference)",
        args.device,
        samples=x.shape[0],
        rules=template.n_rules,
        epochs=epochs,
        ours_epoch_seconds=t_ours / epochs,
        baseline_epoch_seconds=t_base / epochs,
    )


if __name__ == "__main__":
    main()
