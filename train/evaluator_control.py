"""Evaluator-based control (thesis §8.3): a critic of the joint space and, every
control step, a batched search for the best-valued state near the arm (action evolution
with action deduction) — a configuration of the controller architecture (optimiser →
plant, judged by the evaluator) evaluated by the harness.

    python train/evaluator_control.py [--critic nnc-antq-walls] [--map wall] [--dataset PATH]
        [--trials 100] [--horizon 50] [--save-trajectories PATH] [--quick] [--seed 0]
        [--device cpu] [--logdir DIR] [--summary-json PATH]

Critics (``--critic``), all learning ``V = 100 · γ^k`` (``k`` control steps to the goal) on
``(sin q, cos q)``:

- ``nnc``: single-pass value assignment (§8.3.3) learnt by an NNC (Table 8.9);
- ``nnc-biased``: the same with biased activation (§8.3.3), the value falling to 0 far
  from the data;
- ``nnc-antq``: biased, and Ant-Q maximum values (§8.3.4): a path that meets a node of
  higher value continues from it;
- ``nnc-antq-walls``: Ant-Q, and zero-value wall nodes at random collision states with their
  own σ (§8.3.5);
- ``td-mlp``, ``td-rbf``, ``td-ffn``, ``td-anfis``: TD(λ) critics (MLP, RBF, GaussianFFN,
  ANFIS), offline from the fractured GA paths, then online from their own exploring
  rollouts from random states (dreaming on a copy of the simulator);
- ``exact``: the planner's exact value — the upper bound, so that the table tells the
  critic's failures from the search's.

The single-pass critics value the states of a GA path that ends short of the goal at 0
(``--end-rule zero``); ``--end-rule distance`` is the thesis's rule, where such a path ends at
a value that falls with its final distance — which makes the state where the GA got stuck
a false maximum of the critic (``arm_env.value.end_values``).

Lengths (the NNC radius and σ, the wall σ, the search box) are given in control steps
(``max_step``), so that they mean the same on any map and arm; nothing is tuned to a map.
Without ``--dataset`` the script explores the map itself (``--starts`` starts).

Under ``torchrun --nproc-per-node N`` the ranks share the work (``torchfuzzy.distributed``):
the exploration's blocks of starts, the TD critic's minibatches (DistributedDataParallel:
rank 0's initial weights, gradients averaged) and its online rollouts (each rank drives
``--td-arms / N`` arms with its own random stream; all ranks learn from all of them), and the
evaluation's trials (the single-process trials, each rank running its share).  The NNC critics
are fitted by every rank alike (one pass, seconds).  Rank 0 writes the logs and the summary
(``world_size`` in it).  Without ``torchrun`` it is the single-process run.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import torch
from torch import Tensor, nn
from tqdm import tqdm

from arm_env import ArmSim, wrap_angle
from arm_env.evaluate import HEADLINE_KEYS, evaluate, log_evaluation
from arm_env.explore import Fractured, explore_and_save, load_dataset
from arm_env.planner import Plan, cached_plan
from arm_env.plant import ArmPlant, split_state, with_map_goal
from arm_env.render import log_image, save_png
from arm_env.value import (
    END_RULES,
    angle_features,
    collision_states,
    path_dataset,
    straight_move_clear,
    value_error,
    value_reference,
    value_slice_image,
)
from torchfuzzy import ANFIS, MLP, NNC, RBF, GaussianFFN
from torchfuzzy.control import (
    Evaluator,
    Mocca,
    StateSearch,
    TDCritic,
    Transitions,
    ant_q_values,
    join_paths,
    path_major,
    path_values,
    rollout,
    value_samples,
)
from torchfuzzy.distributed import World, block_generator
from torchfuzzy.experiment import finish_run, parse, start_run

CRITICS = (
    "nnc",
    "nnc-biased",
    "nnc-antq",
    "nnc-antq-walls",
    "td-mlp",
    "td-rbf",
    "td-ffn",
    "td-anfis",
    "exact",
)
#: dreaming: an episode whose last this-many steps moved less than one control step is stuck
STUCK_STEPS = 5
# the thesis's figures on its own map (ours differs): 100 trials, 50 steps
THESIS = {
    "nnc": {"success_rate": 0.27, "mean_final_distance": 7.90},
    "nnc-biased": {"success_rate": 0.69, "mean_final_distance": 4.05},
    "nnc-antq": {"success_rate": 0.80, "mean_final_distance": 2.58},
    "nnc-antq-walls": {"success_rate": 0.88, "mean_final_distance": 1.41},
}


@dataclass
class Args:
    critic: str = field(default="nnc-antq-walls", metadata={"help": ", ".join(CRITICS)})
    map: str = field(default="wall", metadata={"help": "shipped map name or map file path"})
    dataset: str = field(default="", metadata={"help": "a saved exploration to learn from"})
    quick: bool = field(default=False, metadata={"help": "a CI-sized run"})
    device: str = field(default="cpu", metadata={"help": "torch device"})
    sim_backend: str = field(
        default="auto", metadata={"help": "continuous collision: auto, eager or compiled"}
    )
    seed: int = field(default=0, metadata={"help": "random seed"})
    logdir: str = field(default="", metadata={"help": "TensorBoard folder"})
    summary_json: str = field(default="", metadata={"help": "write the final figures here"})
    save_trajectories: str = field(default="", metadata={"help": "save the trials' paths here"})
    trials: int = field(default=100, metadata={"help": "evaluation trials"})
    horizon: int = field(default=50, metadata={"help": "control steps per trial"})
    starts: int = field(default=400, metadata={"help": "starts explored without --dataset"})
    ga_trials: int = field(default=1, metadata={"help": "GA trials when exploring"})
    max_generations: int = field(default=300, metadata={"help": "GA generation cap"})
    gamma: float = field(default=0.97, metadata={"help": "discount per control step"})
    end_rule: str = field(
        default="zero", metadata={"help": "value where a GA path ends short: zero|distance"}
    )
    radius: float = field(default=0.5, metadata={"help": "NNC radius, in control steps"})
    sigma: float = field(default=0.5, metadata={"help": "NNC σ, in control steps"})
    bias: float = field(default=0.01, metadata={"help": "biased activation (nnc-biased on)"})
    walls: int = field(default=100, metadata={"help": "wall nodes (nnc-antq-walls)"})
    wall_sigma: float = field(default=0.5, metadata={"help": "wall nodes' σ, in control steps"})
    box: float = field(default=2.0, metadata={"help": "search box half-width, control steps"})
    candidates: int = field(default=64, metadata={"help": "search candidates per round"})
    rounds: int = field(default=3, metadata={"help": "search rounds (>1: cross-entropy)"})
    check: bool = field(default=True, metadata={"help": "reject candidates whose move collides"})
    dream: int = field(default=0, metadata={"help": "NNC: rounds of dreamt paths learnt too"})
    dream_arms: int = field(default=500, metadata={"help": "arms per dreaming round"})
    lam: float = field(default=0.8, metadata={"help": "TD(λ) trace decay"})
    td_epochs: int = field(default=40, metadata={"help": "TD passes over the GA paths"})
    td_online: int = field(default=6, metadata={"help": "TD online rounds of rollouts"})
    td_arms: int = field(default=256, metadata={"help": "arms per online round"})
    td_online_epochs: int = field(default=5, metadata={"help": "TD passes per online round"})
    epsilon: float = field(default=0.2, metadata={"help": "random-action share when online"})
    hidden: str = field(default="64,64", metadata={"help": "td-mlp hidden layer sizes"})
    units: int = field(default=200, metadata={"help": "td-rbf / td-ffn units"})
    lr: float = field(default=3e-3, metadata={"help": "TD Adam learning rate"})


class ExactValue(nn.Module):
    """The planner's exact value of the grid state nearest each state (``state → (B,)``)."""

    def __init__(self, plan: Plan, gamma: float) -> None:
        super().__init__()
        self.plan, self.gamma = plan, gamma

    def forward(self, state: Tensor) -> Tensor:
        q = state[:, : self.plan.sim.n_joints]
        return self.plan.value(q, self.gamma).to(state.dtype)


def fit_single_pass(args, sim, states, values, path, features, generator):
    """An NNC critic learnt in one pass from walked paths (§8.3.3–8.3.5)."""
    n = sim.n_joints
    x = angle_features(states).to(sim.dtype)
    step = sim.max_step
    mode = "mean" if args.critic in ("nnc", "nnc-biased") else "max"
    bias = 0.0 if args.critic == "nnc" else args.bias
    nnc = NNC(2 * n, 1, args.radius * step, args.sigma * step, mode=mode, bias=bias)
    nnc = nnc.to(device=sim.device, dtype=sim.dtype)
    nnc.fit(x, values[:, None])
    info = {"nodes": nnc.n_nodes, "samples": int(x.shape[0])}
    if mode == "max":  # Ant-Q: continue from the higher node values, then learn those
        node = nnc.nearest(x)
        continued, sweeps = ant_q_values(values, node, path, args.gamma)
        nnc.fit(x, continued[:, None])
        info.update(antq_sweeps=sweeps, antq_raised=float((continued > values).double().mean()))
    if args.critic == "nnc-antq-walls":
        walls = collision_states(sim, args.walls, generator)
        sigma = args.wall_sigma * step
        nnc.add_nodes(angle_features(walls), walls.new_zeros(walls.shape[0], 1), sigma)
        info["wall_nodes"] = int(walls.shape[0])
    return Evaluator(nnc, features), info


def dream(args, sim, evaluator, generator):
    """The dreaming mode (§6.3): the fixed model preset to random states, the controller
    acting on it as if online.  The episodes that reach the goal are walked like GA paths;
    an episode that ends stuck (its last ``STUCK_STEPS`` steps moved the arm less than one
    control step in all) marks its final state as a trap: a local maximum of the critic
    that the search cannot leave.  Returns the walked samples ``(states, values, path)``,
    the trap states and the share of episodes that reached the goal."""
    n = sim.n_joints
    starts = sim.sample_free(args.dream_arms, generator, outside_goal=True)
    state = with_map_goal(sim, starts)
    controller = Mocca(
        model=ArmPlant(sim),  # the simulator is stateless: it is its own fixed model
        optimiser=make_search(args, sim, generator),
        evaluator=evaluator,
    )
    with torch.no_grad():
        done = controller.run("planning", state, args.horizon)
    reached = done.terminated.any(0)
    q = done.next_state[..., :n]  # (T, B, n)
    recent = wrap_angle(q[-1] - q[-1 - min(STUCK_STEPS, q.shape[0] - 1)]).abs().amax(-1)
    traps = q[-1][~reached & (recent < sim.max_step)]
    flat, path = path_major(done)
    keep = reached[path]
    flat, path = flat[keep], path[keep]
    _, path = torch.unique_consecutive(path, return_inverse=True)
    flat = flat.replace(state=flat.state[:, :n], next_state=flat.next_state[:, :n])
    end = flat.state.new_zeros(int(reached.sum()))  # every kept path ends in the goal
    values = path_values(flat, path, end, args.gamma)
    states, values, path = value_samples(flat, path, values, end, args.gamma)
    return states, values, path, traps, float(reached.double().mean())


def single_pass_critic(args, sim, fractured, features, writer, generator):
    """NNC value assignment and its variants from the GA paths, then (``--dream``) from the
    paths it dreams its way along to the goal, with zero-value nodes at the traps where its
    dreams got stuck (the wall penalisation of §8.3.5 applied to the critic's own local
    maxima)."""
    states, values, path = path_dataset(sim, fractured, args.gamma, end_rule=args.end_rule)
    evaluator, info = fit_single_pass(args, sim, states, values, path, features, generator)
    traps = states.new_zeros(0, sim.n_joints)
    for round_ in range(args.dream):
        more_states, more_values, more_path, more_traps, reached = dream(
            args, sim, evaluator, generator
        )
        writer.add_scalar("dream/reached", reached, round_)
        if more_path.numel():
            states = torch.cat([states, more_states])
            values = torch.cat([values, more_values])
            path = torch.cat([path, more_path + int(path.max()) + 1])
        traps = torch.cat([traps, more_traps])
        evaluator, info = fit_single_pass(args, sim, states, values, path, features, generator)
        if traps.shape[0]:
            zero = traps.new_zeros(traps.shape[0], 1)
            evaluator.function.add_nodes(
                angle_features(traps), zero, args.wall_sigma * sim.max_step
            )
        info[f"dream_reached_{round_}"] = reached
        info["trap_nodes"] = int(traps.shape[0])
    return evaluator, info


def td_function(args, sim, x: Tensor):
    """The Function a TD critic learns with, placed on the data where it has a placement."""
    d = x.shape[1]
    g = torch.Generator().manual_seed(args.seed)
    kw = {"dtype": sim.dtype, "device": sim.device}
    name = args.critic.removeprefix("td-")
    if name == "mlp":
        hidden = tuple(int(v) for v in args.hidden.split(",") if v)
        return MLP(d, hidden, 1, output="sigmoid", **kw)
    if name == "rbf":
        return RBF(d, min(args.units, x.shape[0]), 1, **kw).fit(
            x, x.new_zeros(x.shape[0], 1), generator=g
        )
    if name == "ffn":
        return GaussianFFN(d, min(args.units, x.shape[0]), 1, **kw).initialize(x, generator=g)
    return ANFIS(d, 2, 1, membership="gaussian", **kw).initialize(x, generator=g)


def td_critic(args, sim, fractured, features, writer, generator, plan, reference, world):
    """TD(λ): offline on the fractured GA paths, then online on its own rollouts (shared
    among the ranks of ``world``)."""
    n = sim.n_joints

    def with_goal(t: Transitions) -> Transitions:  # plant states carry the goal
        return t.replace(
            state=with_map_goal(sim, t.state.to(sim.dtype)),
            next_state=with_map_goal(sim, t.next_state.to(sim.dtype)),
        )

    offline = (with_goal(fractured.transitions), fractured.path)
    x = features(offline[0].state)
    critic = TDCritic(
        td_function(args, sim, x), features, args.gamma, args.lam, lr=args.lr, world=world
    )

    def exact_error():
        value = value_error(plan, lambda q: critic(with_map_goal(sim, q)), reference=reference)
        return value["value_rmse"]

    epoch = 0
    for _ in range(args.td_epochs):
        fit = critic.fit(*offline, generator=generator)
        writer.add_scalar("td/return_rmse", fit, epoch)
        writer.add_scalar("td/td_error_train", critic.td_error(offline[0]), epoch)
        if epoch % 10 == 0 and world.is_main:
            writer.add_scalar("td/value_rmse", exact_error(), epoch)
        epoch += 1
    # online: its own exploring rollouts from random states on a copy of the simulator
    # (dreaming), an ε share of random actions
    model = ArmPlant(sim)  # the fixed model: the simulator is stateless, so it is its own copy
    # each rank rolls out its share of the arms with its own stream; the minibatches of the
    # fit are drawn from `generator`, the same on every rank
    own = block_generator(args.seed, world.rank + 1) if world.distributed else generator
    arms = len(world.share(range(args.td_arms)))
    search = make_search(args, sim, own)
    experience = [offline]
    held_out = None
    rounds = range(args.td_online)
    for round_ in tqdm(rounds, desc="TD online rounds", disable=None if world.is_main else True):
        actor = exploring(lambda s: search(s, None, critic), args.epsilon, sim.max_step, n, own)
        starts = sim.sample_free(arms, own, outside_goal=True)
        done = rollout(actor, model, with_map_goal(sim, starts), args.horizon)
        reached = world.all_gather(done.terminated.any(0).cpu())
        # every rank's rollouts, in rank order, on every rank
        rollouts = [
            (t.to(sim.device), p.to(sim.device))
            for t, p in world.all_gather(tuple(x.to("cpu") for x in path_major(done)))
        ]
        if held_out is None:  # the first round's rollouts are the TD test set
            held_out = join_paths(rollouts)[0]
        experience.extend(rollouts)
        data = join_paths(experience)
        for _ in range(args.td_online_epochs):
            fit = critic.fit(*data, generator=generator)
            writer.add_scalar("td/return_rmse", fit, epoch)
            writer.add_scalar("td/td_error_train", critic.td_error(data[0]), epoch)
            writer.add_scalar("td/td_error_test", critic.td_error(held_out), epoch)
            epoch += 1
        if world.is_main:
            writer.add_scalar("td/value_rmse", exact_error(), epoch)
        writer.add_scalar("td/online_success", float(torch.cat(reached).double().mean()), round_)
    info = {"td_epochs": epoch, "td_error": critic.td_error(offline[0])}
    return critic, info


def exploring(actor, epsilon: float, bound: float, n: int, generator):
    """``actor`` with an ``epsilon`` share of uniformly random actions in ``±bound``."""

    def act(state: Tensor) -> Tensor:
        action = actor(state)
        b = state.shape[0]
        coin = torch.rand(b, generator=generator).to(state.device) < epsilon
        noise = (torch.rand(b, n, generator=generator, dtype=torch.float64) * 2 - 1) * bound
        return torch.where(coin[:, None], noise.to(action), action)

    return act


def make_search(args, sim: ArmSim, generator) -> StateSearch:
    n = sim.n_joints

    def terminal(state: Tensor) -> Tensor:
        q, goal = split_state(state, n)
        return sim.reached(q, goal)

    return StateSearch(
        width=args.box * sim.max_step,
        bound=sim.max_step,
        action_size=n,
        candidates=args.candidates,
        rounds=args.rounds,
        feasible=straight_move_clear(sim) if args.check else None,
        terminal=terminal,
        difference=lambda target, state: wrap_angle(target - state),
        generator=generator,
    )


def main() -> None:
    args = parse(Args, __doc__.splitlines()[0])
    if args.critic not in CRITICS:
        raise SystemExit(f"--critic must be one of {', '.join(CRITICS)}, got {args.critic!r}")
    if args.end_rule not in END_RULES:
        raise SystemExit(f"--end-rule must be one of {', '.join(END_RULES)}, got {args.end_rule!r}")
    if args.quick:
        args.starts, args.max_generations = min(args.starts, 12), 30
        args.trials, args.horizon = min(args.trials, 16), min(args.horizon, 30)
        args.td_epochs, args.td_online, args.td_arms = (
            min(args.td_epochs, 3),
            min(args.td_online, 1),
            16,
        )
        args.units = min(args.units, 20)
        args.dream_arms = min(args.dream_arms, 16)
    begin = time.perf_counter()
    world = World.from_env(args.device)
    args.device = world.device(args.device)
    writer, logdir = start_run("evaluator_control", args, world)
    sim = ArmSim(args.map, device=args.device, backend=args.sim_backend)
    n = sim.n_joints
    g = torch.Generator().manual_seed(args.seed)
    explore_seconds = 0.0
    if args.dataset:
        data = load_dataset(args.dataset, sim)
    else:
        explore_begin = time.perf_counter()
        path = explore_and_save(
            sim, args.starts, logdir / "exploration.pt", args.seed, args.ga_trials,
            args.max_generations, world,
        )  # fmt: skip
        # rank 0's dataset on every rank (no shared filesystem needed)
        data = world.broadcast(load_dataset(path, sim) if world.is_main else None)
        explore_seconds = time.perf_counter() - explore_begin
    fractured = Fractured.from_dict(data["fractured"]).to(sim.device)
    plan = world.main_first(lambda: cached_plan(sim))  # solved once, then loaded
    reference = value_reference(plan, args.gamma)  # the exact values the critic is judged by

    def features(state: Tensor) -> Tensor:
        return angle_features(state[:, :n])

    critic_begin = time.perf_counter()
    if args.critic == "exact":
        evaluator, info = ExactValue(plan, args.gamma), {}
    elif args.critic.startswith("nnc"):
        evaluator, info = single_pass_critic(args, sim, fractured, features, writer, g)
    else:
        evaluator, info = td_critic(
            args, sim, fractured, features, writer, g, plan, reference, world
        )
    critic_seconds = time.perf_counter() - critic_begin

    # the controller: optimiser → plant, the evaluator judging the candidates
    own = block_generator(args.seed, world.rank + 1) if world.distributed else g
    controller = Mocca(
        plant=ArmPlant(sim), optimiser=make_search(args, sim, own), evaluator=evaluator
    )
    control_begin = time.perf_counter()
    evaluation = evaluate(
        sim,
        controller.actor("optimiser"),
        args.trials,
        args.horizon,
        torch.Generator().manual_seed(args.seed + 1),
        plan=plan,
        world=world,
    )
    control_seconds = time.perf_counter() - control_begin
    if not world.is_main:  # rank 0 judges the critic and writes the results
        world.close()
        return

    def value_of(q: Tensor) -> Tensor:
        return evaluator(with_map_goal(sim, q))

    errors = value_error(plan, value_of, reference=reference)
    picture = value_slice_image(plan, value_of)
    log_image(writer, "critic/value_slice", picture)
    save_png(picture, logdir / "value_slice.png")
    log_evaluation(writer, "evaluation", sim, evaluation, folder=logdir)
    if args.save_trajectories:
        evaluation.save_trajectories(args.save_trajectories, sim)
    if args.critic != "exact":  # the learnt critic, to reload (the exact one is the plan)
        torch.save(
            {"critic": args.critic, "state_dict": evaluator.state_dict()}, logdir / "critic.pt"
        )
    figures = evaluation.summary()
    summary = {
        "map": sim.map.name,
        "sim_backend": sim.ccd.backend,
        "critic": args.critic,
        **{k: figures[k] for k in HEADLINE_KEYS},
        "mean_steps": figures["mean_steps"],
        "blocked_step_fraction": figures["blocked_step_fraction"],
        "trials": args.trials,
        "horizon": args.horizon,
        "world_size": world.size,
        **errors,
        **info,
        "paths": int(fractured.lengths.shape[0]),
        "explore_seconds": explore_seconds,
        "critic_seconds": critic_seconds,
        "train_seconds": explore_seconds + critic_seconds,
        "control_seconds": control_seconds,
        "seconds": time.perf_counter() - begin,
    }
    for key, value in THESIS.get(args.critic, {}).items():
        summary[f"thesis_{key}"] = value
    finish_run(writer, logdir, summary, args.summary_json or None)
    world.close()


if __name__ == "__main__":
    main()
