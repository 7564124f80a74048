"""ADHDP (thesis §2.5.2.1, Appendix II; SPEC §7): an action-dependent actor-critic trained
online on the batched simulator, with no model of the arm — a configuration of the
controller architecture (policy → plant, the rewarder's reward to the learner) evaluated by
the harness.

    python train/adhdp.py [--actor ffn] [--critic mlp] [--form stable] [--map wall]
        [--steps 1000000] [--trials 100] [--horizon 50] [--save-trajectories PATH]
        [--quick] [--seed 0] [--device cpu] [--logdir DIR] [--summary-json PATH]

Actors (``--actor``): ``mlp``, ``ffn`` (GaussianFFN, 32 rules) or ``anfis``; critics
(``--critic``): ``mlp`` or ``ffn``; both on ``(sin q, cos q)`` (the critic also on the action,
in units of the bound).  The MLPs have ReLU hidden units (256, 256) by default
(``--activation sigmoid`` gives eq 2.5's): with the thesis's sigmoid units the critic did not
learn an action's effect on Q at all within the budget (measured: its Q varied 6× less across
a state's candidate actions than their rewards did), and the actor, steered by it, pushed
into the walls.  ``--form paper`` is Si & Wang's online form (no replay, no target networks),
``--form stable`` the form practice uses (replay, target networks, policy delay).

The reward (``arm_env.plant.arm_reward``, the same for every run): progress in the smoothed
obstacle-aware distance (cells) minus the simulator's effort weight times the step's
effort, a goal bonus of 100 and −1 for a step that stopped at a contact.

Training runs ``--arms`` arms at a time from random free starts, episodes of ``--horizon``
steps, until ``--steps`` simulator steps (arm-steps); every ``--eval-every`` rollouts the
harness runs the greedy actor on a fixed set of ``--test-trials`` starts.  With a fuzzy
actor the run folder gets its rules (``actor_rules.txt``), which load back with
``torchfuzzy.from_rules_text``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import torch
from tqdm import tqdm

from arm_env import ArmSim
from arm_env.evaluate import HEADLINE_KEYS, evaluate, log_evaluation
from arm_env.planner import cached_plan
from arm_env.plant import ArmPlant, arm_reward, with_map_goal
from arm_env.value import angle_features
from torchfuzzy import ANFIS, MLP, GaussianFFN
from torchfuzzy.control import ADHDP, FORMS, Mocca, Rewarder
from torchfuzzy.experiment import finish_run, parse, start_run

ACTORS = ("mlp", "ffn", "anfis")
CRITICS = ("mlp", "ffn")


@dataclass
class Args:
    actor: str = field(default="ffn", metadata={"help": ", ".join(ACTORS)})
    critic: str = field(default="mlp", metadata={"help": ", ".join(CRITICS)})
    form: str = field(default="stable", metadata={"help": ", ".join(FORMS)})
    map: str = field(default="wall", metadata={"help": "shipped map name or map file path"})
    quick: bool = field(default=False, metadata={"help": "a CI-sized run"})
    device: str = field(default="cpu", metadata={"help": "torch device"})
    seed: int = field(default=0, metadata={"help": "random seed"})
    logdir: str = field(default="", metadata={"help": "TensorBoard folder"})
    summary_json: str = field(default="", metadata={"help": "write the final figures here"})
    save_trajectories: str = field(default="", metadata={"help": "save the trials' paths here"})
    trials: int = field(default=100, metadata={"help": "evaluation trials"})
    horizon: int = field(default=50, metadata={"help": "control steps per trial and episode"})
    steps: int = field(default=1_000_000, metadata={"help": "training budget, simulator steps"})
    arms: int = field(default=256, metadata={"help": "arms simulated together in training"})
    eval_every: int = field(default=10, metadata={"help": "rollouts between test evaluations"})
    test_trials: int = field(default=100, metadata={"help": "fixed test starts"})
    gamma: float = field(default=0.97, metadata={"help": "discount per control step"})
    exploration: float = field(default=0.3, metadata={"help": "action noise, share of bound"})
    actor_lr: float = field(default=1e-3, metadata={"help": "actor Adam learning rate"})
    critic_lr: float = field(default=1e-3, metadata={"help": "critic Adam learning rate"})
    batch_size: int = field(default=256, metadata={"help": "stable form: minibatch"})
    updates: int = field(default=4, metadata={"help": "stable form: critic steps per step"})
    warmup: int = field(default=50, metadata={"help": "first control steps: random actions"})
    hidden: str = field(default="256,256", metadata={"help": "MLP hidden layer sizes"})
    activation: str = field(default="relu", metadata={"help": "MLP hidden units"})
    rules: int = field(default=32, metadata={"help": "GaussianFFN rules (actor and critic)"})


def make_function(kind: str, d: int, out: int, args, sim: ArmSim, x: torch.Tensor):
    """An actor's or critic's Function, placed on ``x`` (random free states) where it has a
    placement; the consequents start at zero so that the first actions are small."""
    kw = {"dtype": sim.dtype, "device": sim.device}
    g = torch.Generator().manual_seed(args.seed)
    if kind == "mlp":
        hidden = tuple(int(v) for v in args.hidden.split(",") if v)
        function = MLP(d, hidden, out, activation=args.activation, **kw)
        with torch.no_grad():  # start at zero output: the actor's tanh is not saturated
            function.layers[-1].weight.mul_(0.01)
            function.layers[-1].bias.zero_()
        return function
    if kind == "ffn":
        function = GaussianFFN(d, args.rules, out, **kw).initialize(x, generator=g)
    else:
        function = ANFIS(d, 2, out, membership="gaussian", order=0, **kw).initialize(x, generator=g)
    with torch.no_grad():
        for name, p in function.named_parameters():
            if "consequent" in name:
                p.zero_()
    return function


def joint_names(n: int) -> tuple[list[str], list[str]]:
    inputs = [f"sin_q{j + 1}" for j in range(n)] + [f"cos_q{j + 1}" for j in range(n)]
    return inputs, [f"dq{j + 1}" for j in range(n)]


def main() -> None:
    args = parse(Args, __doc__.splitlines()[0])
    if args.actor not in ACTORS:
        raise SystemExit(f"--actor must be one of {', '.join(ACTORS)}, got {args.actor!r}")
    if args.critic not in CRITICS:
        raise SystemExit(f"--critic must be one of {', '.join(CRITICS)}, got {args.critic!r}")
    if args.form not in FORMS:
        raise SystemExit(f"--form must be one of {', '.join(FORMS)}, got {args.form!r}")
    if args.steps < 1 or args.arms < 1 or args.eval_every < 1:
        raise SystemExit("--steps, --arms and --eval-every must be positive")
    if args.quick:
        args.steps, args.arms = min(args.steps, 2_000), min(args.arms, 32)
        args.trials, args.test_trials = min(args.trials, 16), min(args.test_trials, 16)
        args.horizon, args.rules = min(args.horizon, 30), min(args.rules, 8)
        args.warmup, args.hidden = min(args.warmup, 10), "32,32"
    begin = time.perf_counter()
    writer, logdir = start_run("adhdp", args)
    sim = ArmSim(args.map, device=args.device)
    n = sim.n_joints
    g = torch.Generator().manual_seed(args.seed)

    def features(state: torch.Tensor) -> torch.Tensor:
        return angle_features(state[:, :n])

    placement = angle_features(sim.sample_free(2048, g)).to(sim.dtype)
    actor = make_function(args.actor, 2 * n, n, args, sim, placement)
    critic_x = torch.cat([placement, torch.rand(2048, n, generator=g).to(placement) * 2 - 1], 1)
    critic = make_function(args.critic, 3 * n, 1, args, sim, critic_x)
    adhdp = ADHDP(
        actor, critic, sim.max_step, features, form=args.form, gamma=args.gamma,
        actor_lr=args.actor_lr, critic_lr=args.critic_lr, exploration=args.exploration,
        batch_size=args.batch_size, updates=args.updates, warmup=args.warmup, generator=g,
    )  # fmt: skip
    # the controller: policy → plant, the rewarder's reward to the ADHDP learner
    controller = Mocca(
        plant=ArmPlant(sim),
        policy=adhdp.behaviour,
        rewarder=Rewarder(arm_reward(sim)),
        learner=adhdp,
    )
    plan = cached_plan(sim)

    def test(trials: int, seed: int):
        with torch.no_grad():
            return evaluate(
                sim, adhdp.actor, trials, args.horizon, torch.Generator().manual_seed(seed),
                plan=plan,
            )  # fmt: skip

    train_begin = time.perf_counter()
    steps = rollouts = 0
    test_seconds = 0.0
    bar = tqdm(total=args.steps, desc="ADHDP steps", unit="step", disable=None)
    while steps < args.steps:
        starts = sim.sample_free(args.arms, g, outside_goal=True)
        done = controller.run("exploitation", with_map_goal(sim, starts), args.horizon)
        live = int(done.alive.sum())
        steps += live
        rollouts += 1
        bar.update(live)
        writer.add_scalar("train/td_error", adhdp.last["td_error"], steps)
        writer.add_scalar("train/actor_objective", adhdp.last["actor_objective"], steps)
        writer.add_scalar("train/success", float(done.terminated.any(0).double().mean()), steps)
        writer.add_scalar("train/return", float(done.reward.nan_to_num().sum(0).mean()), steps)
        if rollouts % args.eval_every == 0 or steps >= args.steps:
            test_begin = time.perf_counter()
            figures = test(args.test_trials, args.seed + 2).summary()  # the same starts each time
            test_seconds += time.perf_counter() - test_begin
            writer.add_scalar("test/success_rate", figures["success_rate"], steps)
            writer.add_scalar("test/mean_final_distance", figures["mean_final_distance"], steps)
    bar.close()
    train_seconds = time.perf_counter() - train_begin - test_seconds

    if args.actor in ("ffn", "anfis"):  # the fuzzy actor's rules, readable and reloadable
        inputs, outputs = joint_names(n)
        text = actor.rules_text(input_names=inputs, output_names=outputs)
        (logdir / "actor_rules.txt").write_text(text)
    torch.save(
        {"actor": adhdp.actor.state_dict(), "critic": critic.state_dict(), "args": vars(args)},
        logdir / "adhdp.pt",
    )

    evaluation = test(args.trials, args.seed + 1)
    log_evaluation(writer, "evaluation", sim, evaluation, folder=logdir)
    if args.save_trajectories:
        evaluation.save_trajectories(args.save_trajectories, sim)
    figures = evaluation.summary()
    summary = {
        "map": sim.map.name,
        "actor": args.actor,
        "critic": args.critic,
        "form": args.form,
        **{k: figures[k] for k in HEADLINE_KEYS},
        "mean_steps": figures["mean_steps"],
        "blocked_step_fraction": figures["blocked_step_fraction"],
        "trials": args.trials,
        "horizon": args.horizon,
        "train_steps": steps,
        "train_rollouts": rollouts,
        "critic_steps": adhdp.critic_steps,
        "td_error": adhdp.last["td_error"],
        "actor_objective": adhdp.last["actor_objective"],
        "train_seconds": train_seconds,
        "test_seconds": test_seconds,
        "seconds": time.perf_counter() - begin,
    }
    finish_run(writer, logdir, summary, args.summary_json or None)


if __name__ == "__main__":
    main()
