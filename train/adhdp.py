"""ADHDP (thesis §2.5.2.1, Appendix II): an action-dependent actor-critic trained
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
learn an action's effect on Q at all within the budget (its Q varied several times less
across a state's candidate actions than their rewards did; figures in the README), and the
actor, steered by it, pushed into the walls.  ``--form paper`` is Si & Wang's online form
(no replay, no target networks), ``--form stable`` the form practice uses (replay, target
networks, policy delay).

The reward (``arm_env.control.plant.arm_reward``, the same for every run): progress in the smoothed
obstacle-aware distance (cells) minus the simulator's effort weight times the step's
effort, a goal bonus of 100 and −1 for a step that stopped at a contact.

Training runs ``--arms`` arms at a time from random free starts, episodes of ``--horizon``
steps, until ``--steps`` simulator steps (arm-steps); every ``--eval-every`` rollouts the
harness runs the greedy actor on a fixed set of ``--test-trials`` starts.  With a fuzzy
actor the run folder gets its rules (``actor_rules.txt``), which load back with
``torchfuzzy.from_rules_text``.

Under ``torchrun --nproc-per-node N`` the ranks learn data-parallel (``ADHDP(world=…)``:
DistributedDataParallel actor and critic): each rank drives ``--arms / N`` arms with its own
random stream into its own replay buffer, every update averages the ranks' gradients, and a
rank whose arms all finished a rollout early pads it with replay updates so that the ranks
keep step; ``--steps`` counts the arm-steps of all ranks.  The test and final evaluations
share their trials among the ranks; rank 0 writes the results.

Every ``--checkpoint-every`` rollouts each rank saves its training state (networks with
targets, optimisers, replay buffer, step counters, random stream) atomically under
``RUN_DIR/checkpoints/``; ``--resume RUN_DIR`` continues a killed run from the last one with
the same settings and number of ranks (``--steps`` may be raised), and ends where the
uninterrupted run would have.
"""

from __future__ import annotations

import experiment_tools.threads  # noqa: F401  (first: OpenMP waits without spinning)

# isort: split

import time
from dataclasses import dataclass

import torch
from tqdm import tqdm

from arm_env import ArmSim
from arm_env.control.plant import ArmPlant, arm_reward, with_map_goal
from arm_env.control.value import angle_features
from arm_env.harness.evaluate import evaluate, harness_generator
from arm_env.planning.planner import cached_plan
from experiment_tools.arm_runs import ControlArgs, finish_evaluation, three_segments_only
from experiment_tools.experiment import option, parse, resume_into, run_main, start_run
from torchfuzzy import ANFIS, MLP, GaussianFFN
from torchfuzzy.control import ADHDP, FORMS, Mocca, Rewarder
from torchfuzzy.distributed import BlockCheckpoints, World, atomic_save, atomic_write

ACTORS = ("mlp", "ffn", "anfis")
CRITICS = ("mlp", "ffn")


@dataclass
class Args(ControlArgs):
    actor: str = option("ffn", "the actor's Function", choices=ACTORS)
    critic: str = option("mlp", "the critic's Function", choices=CRITICS)
    form: str = option("stable", "paper (Si & Wang) or stable (TD3's tricks)", choices=FORMS)
    steps: int = option(1_000_000, "training budget, simulator steps", interval="[1, inf)")
    arms: int = option(256, "arms simulated together in training", interval="[1, inf)")
    eval_every: int = option(10, "rollouts between test evaluations", interval="[1, inf)")
    test_trials: int = option(100, "fixed test starts", interval="[1, inf)")
    gamma: float = option(0.97, "discount per control step", interval="(0, 1]")
    exploration: float = option(0.3, "action noise, share of bound", interval="[0, inf)")
    actor_lr: float = option(1e-3, "actor Adam learning rate", interval="(0, inf)")
    critic_lr: float = option(1e-3, "critic Adam learning rate", interval="(0, inf)")
    batch_size: int = option(256, "stable form: minibatch", interval="[1, inf)")
    updates: int = option(4, "stable form: critic steps per step", interval="[1, inf)")
    warmup: int = option(50, "first control steps: random actions", interval="[0, inf)")
    hidden: str = option("256,256", "MLP hidden layer sizes")
    activation: str = option("relu", "MLP hidden units")
    rules: int = option(32, "GaussianFFN rules (actor and critic)", interval="[1, inf)")
    checkpoint_every: int = option(20, "rollouts between checkpoints", interval="[1, inf)")
    resume: str = option("", "run folder of a killed run to finish")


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
    args = parse(Args, __doc__)
    three_segments_only(args, "train/adhdp.py")
    if args.quick:
        args.cap(steps=2_000, arms=32, trials=16, test_trials=16, horizon=30, rules=8, warmup=10)
        args.hidden = "32,32"
    resume_into(args, "checkpoints", "ADHDP")
    begin = time.perf_counter()
    world = World.from_env(args.device)
    args.device = world.device(args.device)
    writer, logdir = start_run("adhdp", args, world)
    sim = args.make_sim()
    n = sim.n_joints
    init_stream = torch.Generator().manual_seed(args.seed)  # the networks' initialisation
    # the arms' starts, exploration and replay: one stream per rank (the same one in one
    # process)
    rank_stream = world.rank_stream(args.seed, init_stream)
    arms = len(world.share(range(args.arms)))
    if arms == 0:
        raise SystemExit(f"--arms {args.arms} is fewer than the {world.size} ranks")

    def features(state: torch.Tensor) -> torch.Tensor:
        return angle_features(state[:, :n])

    placement = angle_features(sim.sample_free(2048, init_stream)).to(sim.dtype)
    actor = make_function(args.actor, 2 * n, n, args, sim, placement)
    critic_x = torch.cat(
        [placement, torch.rand(2048, n, generator=init_stream).to(placement) * 2 - 1], 1
    )
    critic = make_function(args.critic, 3 * n, 1, args, sim, critic_x)
    adhdp = ADHDP(
        actor, critic, sim.max_step, features, form=args.form, gamma=args.gamma,
        actor_lr=args.actor_lr, critic_lr=args.critic_lr, exploration=args.exploration,
        batch_size=args.batch_size, updates=args.updates, warmup=args.warmup, generator=rank_stream,
        world=world,
    )  # fmt: skip
    # the controller: policy → plant, the rewarder's reward to the ADHDP learner
    controller = Mocca(
        plant=ArmPlant(sim),
        policy=adhdp.behaviour,
        rewarder=Rewarder(arm_reward(sim)),
        learner=adhdp,
    )
    plan = world.main_first(lambda: cached_plan(sim))

    def test(trials: int, generator: torch.Generator):
        with torch.no_grad():
            return evaluate(
                sim, adhdp.actor, trials, args.horizon, generator, plan=plan, world=world
            )

    def test_starts() -> torch.Generator:  # the test curve's fixed starts, not the harness's
        return torch.Generator().manual_seed(args.seed + 2)

    # what the training depends on (a resumed run must match; --steps may grow)
    ignored = ("steps", "logdir", "summary_json", "save_trajectories", "resume", "trials")
    settings = {k: v for k, v in vars(args).items() if k not in ignored}
    checkpoints = BlockCheckpoints(
        logdir / "checkpoints", {**settings, "world_size": world.size}, world, prefix="rank"
    )
    steps = rollouts = 0
    test_seconds = trained_before = 0.0
    if args.resume:
        if world.rank not in checkpoints.finished():
            raise SystemExit(f"--resume {args.resume}: no checkpoint of rank {world.rank}")
        saved = checkpoints.load(world.rank)
        adhdp.load_training_state(saved["adhdp"])
        steps, rollouts = saved["steps"], saved["rollouts"]
        test_seconds, trained_before = saved["test_seconds"], saved["train_seconds"]
    train_begin = time.perf_counter()
    bar = tqdm(
        total=args.steps,
        initial=steps,
        desc="ADHDP steps",
        unit="step",
        disable=None if world.is_main else True,
    )
    while steps < args.steps:
        starts = sim.sample_free(arms, rank_stream, outside_goal=True)
        learnt = adhdp.control_steps
        done = controller.run("exploitation", with_map_goal(sim, starts), args.horizon)
        if world.distributed:  # every rank learns `horizon` times per rollout
            adhdp.pad(args.horizon - (adhdp.control_steps - learnt))
        live = sum(world.all_gather(int(done.alive.sum())))
        steps += live
        rollouts += 1
        bar.update(live)
        writer.add_scalar("train/td_error", adhdp.last["td_error"], steps)
        writer.add_scalar("train/actor_objective", adhdp.last["actor_objective"], steps)
        writer.add_scalar("train/success", float(done.terminated.any(0).double().mean()), steps)
        writer.add_scalar("train/return", float(done.reward.nan_to_num().sum(0).mean()), steps)
        if rollouts % args.eval_every == 0 or steps >= args.steps:
            test_begin = time.perf_counter()
            figures = test(args.test_trials, test_starts()).summary()  # the same each time
            test_seconds += time.perf_counter() - test_begin
            writer.add_scalar("test/success_rate", figures["success_rate"], steps)
            writer.add_scalar("test/mean_final_distance", figures["mean_final_distance"], steps)
        if rollouts % args.checkpoint_every == 0 and steps < args.steps:
            so_far = trained_before + time.perf_counter() - train_begin
            checkpoints.save(world.rank, {
                "adhdp": adhdp.training_state(), "steps": steps, "rollouts": rollouts,
                "test_seconds": test_seconds, "train_seconds": so_far,
            })  # fmt: skip
    bar.close()
    train_seconds = trained_before + time.perf_counter() - train_begin - test_seconds
    if not world.is_main:  # the final evaluation shares its trials, then rank 0 writes
        test(args.trials, harness_generator(args.seed))
        world.close()
        return

    if args.actor in ("ffn", "anfis"):  # the fuzzy actor's rules, readable and reloadable
        inputs, outputs = joint_names(n)
        text = actor.rules_text(input_names=inputs, output_names=outputs)
        atomic_write(logdir / "actor_rules.txt", text)
    atomic_save(
        {"actor": adhdp.actor.state_dict(), "critic": critic.state_dict(), "args": vars(args)},
        logdir / "adhdp.pt",
    )

    evaluation = test(args.trials, harness_generator(args.seed))
    identity = {"actor": args.actor, "critic": args.critic, "form": args.form}
    figures = {
        "train_steps": steps,
        "train_rollouts": rollouts,
        "critic_steps": adhdp.critic_steps,
        "td_error": adhdp.last["td_error"],
        "actor_objective": adhdp.last["actor_objective"],
        "train_seconds": train_seconds,
        "test_seconds": test_seconds,
    }
    finish_evaluation(writer, logdir, sim, evaluation, args, identity, figures, begin, world)
    world.close()


if __name__ == "__main__":
    run_main(main)
