"""Global control (thesis §8.2): MLP (Table 8.6), RBF (Table 8.7) and NNC (Table 8.8,
with the one-sample-per-cluster and winner-takes-all variants) policies learnt from the
fractured GA solutions of a map, each a configuration of the controller architecture
(policy → plant) and judged by the evaluation harness.

    python train/global_control.py [--model mlp|rbf|nnc|nnc-first|nnc-wta] [--map wall]
        [--dataset PATH] [--trials 100] [--horizon 50] [--save-trajectories PATH]
        [--quick] [--seed 0] [--device cpu] [--logdir DIR] [--summary-json PATH]

Without ``--dataset`` the script explores the map itself first (``--starts`` start states,
``--ga-trials`` GA trials) and saves the dataset in the run folder.  Inputs are the joint
angles, outputs the fractured control steps (``±max_step`` per joint; the thesis used
``±π/100`` with its own step size).  Samples are split into train and test by path, so
that no test sample comes from a path the model was trained on.
"""

from __future__ import annotations

import experiment_tools.threads  # noqa: F401  (first: OpenMP waits without spinning)

# isort: split

import math
import time
from dataclasses import dataclass

import torch

from arm_env import wrap_angle
from arm_env.control.plant import ArmPlant
from arm_env.harness.evaluate import evaluate, harness_generator
from arm_env.pictures.charts import line_chart
from arm_env.pictures.render import log_image, save_png
from arm_env.planning.planner import cached_plan
from experiment_tools.arm_runs import (
    ControlArgs,
    ExplorationArgs,
    exploration_data,
    finish_evaluation,
    three_segments_only,
)
from experiment_tools.experiment import option, parse, run_main, start_run
from torchfuzzy import MLP, NNC, RBF
from torchfuzzy.control import AdaptiveModel, Mocca, Policy

MODELS = ("mlp", "rbf", "nnc", "nnc-first", "nnc-wta")
NNC_MODE = {"nnc": "mean", "nnc-first": "first", "nnc-wta": "wta"}
# the thesis's figure for its own map (ours differs): global NNC, 100 trials, 50 steps
THESIS = {"nnc": {"success_rate": 0.28, "mean_final_distance": 9.75}}


@dataclass
class Args(ControlArgs, ExplorationArgs):
    model: str = option("nnc", "the global controller's Function", choices=MODELS)
    starts: int = option(100, "starts explored without --dataset", interval="[1, inf)")
    sigma: float = option(0.8, "NNC σ (§8.2.3: best near 0.8)", interval="(0, inf)")
    radius: float = option(0.4, "NNC cluster radius", interval="(0, inf)")
    hidden: str = option("20,12", "MLP hidden layer sizes")
    centers: int = option(200, "RBF hidden units (§8.2.2: 200)", interval="[1, inf)")
    epochs: int = option(200, "MLP/RBF training epochs", interval="[1, inf)")
    lr: float = option(3e-3, "MLP/RBF Adam learning rate", interval="(0, inf)")
    test_fraction: float = option(0.2, "share of paths held out", interval="[0, 1)")


def rmse(model, x, y) -> float:
    with torch.no_grad():
        return float((model(x) - y).square().mean().sqrt())


def fit_gradient(model, x, y, xt, yt, args, writer, tag) -> None:
    """Adam on the squared error, full batch, train and test RMSE per epoch."""
    optimizer = torch.optim.Adam(model.parameters(), lr=args.lr)
    for epoch in range(args.epochs):
        loss = (model(x) - y).square().mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        writer.add_scalar(f"{tag}/rmse_train", float(loss.detach().sqrt()), epoch)
        writer.add_scalar(f"{tag}/rmse_test", rmse(model, xt, yt), epoch)


def fit_nnc(args, x, y, xt, yt, writer, sigma: float, tag: str | None) -> NNC:
    """One pass over the samples in chunks, train (seen so far) and test RMSE against the
    number of samples (Figs 8.22–8.24)."""
    nnc = NNC(3, 3, radius=args.radius, sigma=sigma, mode=NNC_MODE[args.model], dtype=x.dtype)
    chunk = max(1, x.shape[0] // 40)
    for start in range(0, x.shape[0], chunk):
        nnc.partial_fit(x[start : start + chunk], y[start : start + chunk])
        if tag is not None:
            seen = start + chunk
            writer.add_scalar(f"{tag}/rmse_train", rmse(nnc, x[:seen], y[:seen]), seen)
            writer.add_scalar(f"{tag}/rmse_test", rmse(nnc, xt, yt), seen)
            writer.add_scalar(f"{tag}/nodes", nnc.n_nodes, seen)
    return nnc


def main() -> None:
    args = parse(Args, __doc__)
    three_segments_only(args, "train/global_control.py")
    if args.quick:
        args.cap(starts=12, max_generations=30, trials=16, epochs=20, centers=20)
    begin = time.perf_counter()
    writer, logdir = start_run("global_control", args)
    sim = args.make_sim()
    n = sim.n_joints
    g = torch.Generator().manual_seed(args.seed)
    fractured, _ = exploration_data(args, sim, logdir)
    x, y = fractured.state.to(sim.dtype), fractured.action.to(sim.dtype)
    paths = fractured.lengths.shape[0]
    order = torch.randperm(paths, generator=g).to(sim.device)
    test_paths = order[: max(1, int(round(args.test_fraction * paths)))] if paths > 1 else order[:0]
    is_test = torch.isin(fractured.path, test_paths)
    xt, yt, x, y = x[is_test], y[is_test], x[~is_test], y[~is_test]

    train_begin = time.perf_counter()
    step = sim.max_step
    if args.model == "mlp":
        hidden = tuple(int(v) for v in args.hidden.split(",") if v)
        function = MLP(3, hidden, n, output="sigmoid", output_range=(-step, step), dtype=sim.dtype)
        fit_gradient(function, x, y, xt, yt, args, writer, "mlp")
    elif args.model == "rbf":
        function = RBF(3, min(args.centers, x.shape[0]), n, dtype=sim.dtype)
        function.fit(x, y, generator=torch.Generator().manual_seed(args.seed))
        fit_gradient(function, x, y, xt, yt, args, writer, "rbf")
    else:
        function = fit_nnc(args, x, y, xt, yt, writer, args.sigma, args.model)
        # the σ sweep of Fig 8.25: train and test error against σ
        sigmas = [0.2, 0.4, 0.6, 0.8, 1.0, 1.4] if not args.quick else [0.4, 0.8]
        errors = {"train": [], "test": []}
        for s in sigmas:
            swept = fit_nnc(args, x, y, xt, yt, writer, s, None)
            errors["train"].append(rmse(swept, x, y))
            errors["test"].append(rmse(swept, xt, yt) if xt.numel() else math.nan)
            writer.add_scalar("sigma_sweep/rmse_train", errors["train"][-1], int(round(100 * s)))
            writer.add_scalar("sigma_sweep/rmse_test", errors["test"][-1], int(round(100 * s)))
        chart = line_chart(sigmas, errors, "NNC RMSE against sigma (Fig 8.25)", "sigma", "RMSE")
        log_image(writer, "sigma_sweep/chart", chart)
        save_png(chart, logdir / "sigma_sweep.png")
    train_seconds = time.perf_counter() - train_begin

    # the controller: policy → plant, a configuration of the architecture
    policy = Policy(function, -step, step, features=lambda state: state[:, :n])

    # the adaptive model (Fig 6.1) learns the plant from the trials' own transitions
    def delta(state, nxt):  # joint angles wrap around; the goal does not change
        return torch.cat([wrap_angle(nxt[:, :n] - state[:, :n]), nxt[:, n:] - state[:, n:]], -1)

    model = AdaptiveModel(
        MLP(2 * n + 2, (64,), n + 2, dtype=sim.dtype), n + 2, n, lr=3e-3, delta=delta
    )
    controller = Mocca(plant=ArmPlant(sim), adaptive_model=model, policy=policy)
    solved = cached_plan(sim)
    evaluation = evaluate(
        sim,
        controller.actor("policy"),
        args.trials,
        args.horizon,
        harness_generator(args.seed),
        plan=solved,
        on_step=controller.observe,
    )
    # its one-step error on the held-out fractured steps (which it never saw)
    goal = sim.goal.to(sim.dtype).expand(xt.shape[0], 2)
    held_out = fractured.next_state[is_test].to(sim.dtype)
    model_error = (
        model.prediction_error(torch.cat([xt, goal], -1), yt, torch.cat([held_out, goal], -1))
        if xt.numel()
        else math.nan
    )
    figures = {
        "train_samples": int(x.shape[0]),
        "test_samples": int(xt.shape[0]),
        "rmse_train": rmse(function, x, y),
        "rmse_test": rmse(function, xt, yt) if xt.numel() else math.nan,
        "adaptive_model_rmse": model_error,
        "train_seconds": train_seconds,
        **({"nodes": function.n_nodes} if isinstance(function, NNC) else {}),
        **{f"thesis_{k}": v for k, v in THESIS.get(args.model, {}).items()},
    }
    identity = {"model": args.model}
    finish_evaluation(writer, logdir, sim, evaluation, args, identity, figures, begin)


if __name__ == "__main__":
    run_main(main)
