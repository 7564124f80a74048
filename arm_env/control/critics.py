"""The arm's side of the headline pipeline (thesis §8.3): the critics of
:mod:`torchfuzzy.control.critics` and evaluator-based control, set up for the arm.

What is the arm's own stays here, behind small adapters: its features ``(sin q, cos q)``
(:func:`arm_features`), the wall nodes at random collision states (:func:`wall_sampler`),
free start states outside the goal (:func:`free_starts`), the search's collision check
and angle wrap (:func:`arm_search`), the planner's exact value (:class:`ExactValue`), and
the GA paths in the plant's state form (:func:`arm_paths`), the clear moves between an Ant-Q
critic's nodes (:func:`node_moves`).

:data:`CRITICS` names every critic; :func:`learn_critic` learns one from a fractured
exploration under an :class:`ArmCriticConfig`, and :func:`arm_controller` puts it into an
:class:`~torchfuzzy.control.EvaluatorControl` of the arm.  Lengths (the NNC radius and σ,
the wall σ, the search box) are given in control steps (``max_step``), so that they mean
the same on any map and arm; nothing is tuned to a map.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from arm_env.control.plant import ArmPlant, split_state, with_goals, with_map_goal
from arm_env.control.value import (
    END_RULES,
    angle_circles,
    angle_features,
    collision_states,
    end_values,
    straight_move_clear,
    value_error,
)
from arm_env.exploration.explore import Fractured
from arm_env.planning.planner import Plan
from arm_env.world.sim import ArmSim, wrap_angle
from torchfuzzy import ANFIS, MLP, RBF, GaussianFFN
from torchfuzzy._validation import check_options, check_positive, option
from torchfuzzy.control import (
    EvaluatorControl,
    GoalCritic,
    Paths,
    SinglePassConfig,
    SinglePassCritic,
    StateSearch,
    TDConfig,
    TDCritic,
    learn_by_dreaming,
    learn_roadmap_by_dreaming,
    train_td,
)
from torchfuzzy.control.blocks import SEARCH_SCORES, SEARCH_STEPS
from torchfuzzy.distributed import World
from torchfuzzy.function import Function
from torchfuzzy.neighbours import radius_search

#: every critic of evaluator-based control, all learning ``V = 100 · γ^k`` (``k`` control
#: steps to the goal) on ``(sin q, cos q)``
CRITICS: dict[str, str] = {
    "nnc": "single-pass value assignment learnt by an NNC (§8.3.3, Table 8.9)",
    "nnc-biased": "the same with biased activation: the value falls to 0 off the data",
    "nnc-antq": "biased, Ant-Q maximum values (§8.3.4), continued between nodes a move apart",
    "nnc-antq-walls": "Ant-Q and zero-value wall nodes at random collision states (§8.3.5)",
    "nnc-roadmap": "every state walked a node, valued by the fewest control steps over the "
    "clear moves between nodes to the goal, and wall nodes: for any goal (learn_goal_critic)",
    "td-mlp": "TD(λ) over an MLP, offline on the GA paths, then online on its dreams",
    "td-rbf": "TD(λ) over an RBF network",
    "td-ffn": "TD(λ) over a GaussianFFN",
    "td-anfis": "TD(λ) over an ANFIS",
    "exact": "the planner's exact value: the upper bound, telling the critic's failures "
    "from the search's",
}
#: the goals a critic learns and the harness judges it on
GOALS = {
    "map": "the map's goal cell (the thesis's task)",
    "random": "every goal: one critic over (angles, goal), each trial its own goal cell",
}
#: the critics that learn every goal at once (:class:`~torchfuzzy.control.GoalCritic`): the
#: roadmap critic, and the Ant-Q critics under ``goals="random"`` (learnt as a roadmap then)
GOAL_CRITICS = ("nnc-roadmap", "nnc-antq-walls", "nnc-antq")
SINGLE_PASS = {"nnc": "plain", "nnc-biased": "biased", "nnc-antq": "antq", "nnc-antq-walls": "antq",
               "nnc-roadmap": "antq"}  # fmt: skip
#: the critics with wall nodes
WALL_CRITICS = ("nnc-antq-walls", "nnc-roadmap")
#: dreaming: an episode whose last this-many steps moved less than one control step is stuck
STUCK_STEPS = 5


#: what the search values a candidate by: ``auto`` picks by critic (:class:`ArmCriticConfig`)
SCORES = {"auto": "by critic: step for exact, target for a learnt one", **SEARCH_SCORES}
_POSITIVE, _SHARE = "(0, inf)", "[0, 1]"


@dataclass(frozen=True)
class ArmCriticConfig:
    """A critic of :data:`CRITICS` and the search that controls with it; lengths in control
    steps.  The defaults are the main job's but for ``dream`` (it dreams five rounds).  Each
    field is an :func:`~torchfuzzy._validation.option` (a default, a help line, its choices
    or interval): the constructor checks them, and ``train/evaluator_control.py``'s command
    line is built from them.

    Attributes:
        critic: a name of :data:`CRITICS`.
        gamma: discount per control step.
        end_rule: the value where a GA path ends short (:data:`arm_env.control.value.END_RULES`).
        radius, sigma, bias: the NNC's radius, σ and biased activation.
        walls, wall_sigma: wall nodes (``nnc-antq-walls``, ``nnc-roadmap``) and their σ
            (trap nodes too).
        reach: Ant-Q critics: node values continued over the clear moves of at most this
            many control steps between nodes (:func:`node_moves`,
            :func:`~torchfuzzy.control.graph_continuation`); 0: the thesis's Ant-Q alone.
        dream, dream_arms: rounds of dreaming (NNC critics) and arms per round.
        horizon: control steps per dream and online rollout (and per trial of the
            harness that judges it, in the scripts).
        box, candidates, rounds, check: the search box's half-width, candidates per
            round, rounds (>1: cross-entropy), candidates whose move collides rejected.
        step, score, lattice: the search's step rule, what it values a candidate by and
            the lattice of steps among its candidates (:class:`StateSearch`); ``score``
            ``"auto"``: where the step ends for ``exact`` (its value is exact a step ahead),
            the target for a learnt critic (whose value between its nodes dips: a target
            two steps ahead leaps over the dip, Fig 8.29).
        interpolate: ``exact``: the planner's steps interpolated between grid states.
        lam, td_epochs, td_online, td_arms, td_online_epochs, epsilon, lr: TD(λ)'s trace
            decay, offline passes, online rounds, arms per round, passes per round,
            random-action share, Adam learning rate.
        hidden, units: ``td-mlp``'s hidden sizes; ``td-rbf``/``td-ffn``'s units.
        seed: the TD function's initial placement.
        goals: ``map``, the map's goal, or ``random``: one critic of every goal (the Ant-Q
            critics, :func:`learn_goal_critic`), each dream and trial its own goal.
    """

    critic: str = option("nnc-antq-walls", "the critic", choices=CRITICS)
    gamma: float = option(0.97, "discount per control step", interval="(0, 1]")
    end_rule: str = option("zero", "value where a GA path ends short", choices=END_RULES)
    radius: float = option(0.5, "NNC radius, in control steps", interval=_POSITIVE)
    sigma: float = option(0.5, "NNC σ, in control steps", interval=_POSITIVE)
    bias: float = option(0.01, "biased activation (nnc-biased on)", interval=_SHARE)
    walls: int = option(100, "wall nodes (nnc-antq-walls, nnc-roadmap)", interval="[0, inf)")
    wall_sigma: float = option(0.5, "wall nodes' σ, in control steps", interval=_POSITIVE)
    reach: float = option(
        2.0,
        "Ant-Q: values continued between nodes this many steps apart (0: off)",
        interval="[0, inf)",
    )
    dream: int = option(0, "NNC: rounds of dreamt paths learnt too", interval="[0, inf)")
    dream_arms: int = option(500, "arms per dreaming round", interval="[1, inf)")
    horizon: int = option(50, "control steps per trial, dream and online rollout",
                          interval="[1, inf)")  # fmt: skip
    box: float = option(2.0, "search box half-width, control steps", interval=_POSITIVE)
    candidates: int = option(64, "search candidates per round", interval="[1, inf)")
    rounds: int = option(3, "search rounds (>1: cross-entropy)", interval="[1, inf)")
    check: bool = option(True, "reject candidates whose move collides")
    step: str = option("box", "search step toward its target", choices=SEARCH_STEPS)
    score: str = option("auto", "what the search values a candidate by", choices=SCORES)
    lattice: bool = option(True, "add the lattice of steps to the candidates")
    interpolate: bool = option(True, "exact: steps interpolated between grid states")
    lam: float = option(0.8, "TD(λ) trace decay", interval=_SHARE)
    td_epochs: int = option(40, "TD passes over the GA paths", interval="[0, inf)")
    td_online: int = option(6, "TD online rounds of dreams", interval="[0, inf)")
    td_arms: int = option(256, "arms per online round", interval="[1, inf)")
    td_online_epochs: int = option(5, "TD passes per online round", interval="[1, inf)")
    epsilon: float = option(0.2, "random-action share when online", interval=_SHARE)
    lr: float = option(3e-3, "TD Adam learning rate", interval=_POSITIVE)
    hidden: tuple[int, ...] = option((64, 64), "td-mlp hidden layer sizes")
    units: int = option(200, "td-rbf / td-ffn units", interval="[1, inf)")
    seed: int = option(0, "random seed (the TD function's initial placement)")
    goals: str = option("map", "the goals learnt and judged", choices=GOALS)

    def __post_init__(self) -> None:
        check_options(self)
        roadmap = self.goals == "random" or self.critic == "nnc-roadmap"
        if roadmap and (self.critic not in GOAL_CRITICS or self.reach <= 0):
            raise ValueError(
                f"goals={self.goals!r} with critic {self.critic!r} learns a roadmap over the "
                f"moves between its nodes: critic {' or '.join(map(repr, GOAL_CRITICS))} with "
                f"reach > 0, got {self.critic!r}, reach {self.reach}"
            )


class ExactValue(nn.Module):
    """The planner's exact value ``100 · γ^k`` (``state → (B,)``): ``k`` the planner's steps
    at the grid state nearest each state — flat across a grid cell, so that a search cannot
    tell a state near the next cell from one near the last — or, ``interpolate=True``,
    ``k`` interpolated multilinearly between the reached corners of the state's grid cell
    (weights of unreached or colliding corners left out; 0 where no corner is reached)."""

    def __init__(self, plan: Plan, gamma: float, interpolate: bool = False) -> None:
        super().__init__()
        self.plan, self.gamma, self.interpolate = plan, gamma, bool(interpolate)

    def forward(self, state: Tensor) -> Tensor:
        q = plant_angles(self.plan.sim, state)
        if not self.interpolate:
            return self.plan.value(q, self.gamma).to(state.dtype)
        plan, n = self.plan, q.shape[1]
        x = wrap_angle(q.double()) / plan.resolution
        low = torch.floor(x)
        frac, low = x - low, low.long()
        steps = q.new_zeros(q.shape[0], dtype=torch.float64)
        weights = torch.zeros_like(steps)
        corners = torch.cartesian_prod(*[torch.tensor([0, 1])] * n).reshape(-1, n)
        for corner in corners.tolist():
            offset = torch.tensor(corner, device=q.device)
            index = torch.remainder(low + offset, plan.points_per_joint)
            k = plan.steps[tuple(index.unbind(-1))].double()
            w = torch.ones_like(steps)
            for j, bit in enumerate(corner):
                w = w * (frac[:, j] if bit else 1 - frac[:, j])
            w = torch.where(k >= 0, w, 0.0)
            steps, weights = steps + w * k.clamp_min(0), weights + w
        value = 100.0 * self.gamma ** (steps / weights.clamp_min(1e-12))
        return torch.where(weights > 0, value, 0.0).to(state.dtype)


def plant_angles(sim: ArmSim, state: Tensor) -> Tensor:
    """The joint angles ``(B, n)`` of plant states ``(B, n + 2)`` (angles and goal cell):
    the one state form critics take, checked, so that bare angles are refused instead of
    read as a state with a goal."""
    n = sim.n_joints
    if state.dim() != 2 or state.shape[1] != n + 2:
        raise ValueError(
            f"a critic takes plant states (B, {n + 2}): {n} joint angles and the goal cell; "
            f"got shape {tuple(state.shape)} (bare angles: with_map_goal(sim, q))"
        )
    return state[:, :n]


def arm_features(sim: ArmSim) -> Callable[[Tensor], Tensor]:
    """A plant state ``(B, n + 2)`` → ``(sin q, cos q)`` (the goal is the map's: the
    features leave it out)."""
    return lambda state: angle_features(plant_angles(sim, state))


def arm_paths(sim: ArmSim, fractured: Fractured) -> Paths:
    """The fractured GA paths in the plant's state form (joint angles and the map's goal),
    the form every critic learns and judges."""
    goal = lambda q: with_map_goal(sim, q.to(device=sim.device, dtype=sim.dtype))  # noqa: E731
    return fractured.map_states(goal)


def moves_within(q: Tensor, reach: float, step: float) -> tuple[Tensor, Tensor, Tensor]:
    """The pairs of joint-angle rows ``q (M, n)`` at most ``reach`` steps of ``step`` apart
    in every joint (wrapped) and not equal: ``(source, target, steps)`` by source, then
    target, ``steps`` the largest joint's wrapped angle over ``step``.

    The pairs lie within ``√n · 2 sin(reach · step / 2)`` of each other in the angles'
    features ``(sin q, cos q)``: a fixed-radius search finds them
    (:func:`torchfuzzy.neighbours.radius_search`), and each is then measured exactly."""
    m, n = q.shape
    chord = 2 * math.sin(min(reach * step, math.pi) / 2)
    features = angle_features(q).double().cpu().numpy()
    search = radius_search(features, math.sqrt(n) * chord * (1 + 1e-9), angle_circles(n))
    indptr, indices = search.rows(features)
    source = torch.repeat_interleave(torch.arange(m), torch.from_numpy(np.diff(indptr)))
    source, target = source.to(q.device), torch.from_numpy(indices).to(q.device)
    far = wrap_angle(q[target, 0] - q[source, 0]).abs()
    for j in range(1, n):
        far = torch.maximum(far, wrap_angle(q[target, j] - q[source, j]).abs())
    far = far / step
    keep = ((far <= reach) & (far > 0)).nonzero().squeeze(1)
    order = (source[keep] * m + target[keep]).argsort()
    return source[keep][order], target[keep][order], far[keep][order]


def node_moves(sim: ArmSim, reach: float) -> Callable[[Tensor], tuple[Tensor, Tensor, Tensor]]:
    """Node states ``(M, n + 2)`` → the straight joint-space moves between nodes at most
    ``reach`` control steps apart (:func:`moves_within`) that the arm can make without a
    contact (the simulator's continuous collision, as the search checks its candidates):
    ``(source, target, steps)``, ``steps`` fractional."""
    check_positive(reach, "reach")
    step = sim.max_step
    move_clear = straight_move_clear(sim)  # the search's own check of a candidate's move

    def moves(states: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        q = plant_angles(sim, states)
        source, target, steps = moves_within(q, reach, step)
        clear = torch.ones_like(source, dtype=torch.bool)
        chunk = 1 << 16
        for begin in range(0, source.shape[0], chunk):
            a, b = q[source[begin : begin + chunk]], q[target[begin : begin + chunk]]
            clear[begin : begin + chunk] = move_clear(a, b[:, None])[:, 0]
        return source[clear], target[clear], steps[clear]

    return moves


def free_starts(sim: ArmSim, generator: torch.Generator | None) -> Callable[[int], Tensor]:
    """``count → (count, n + 2)`` plant states at random free configurations, the tip
    outside the goal (the states dreams start from)."""
    return lambda count: with_map_goal(sim, sim.sample_free(count, generator, outside_goal=True))


def wall_sampler(sim: ArmSim) -> Callable[[int, torch.Generator | None], Tensor]:
    """``(count, generator) → (count, n + 2)`` random colliding states (the wall nodes)."""
    return lambda count, generator: with_map_goal(sim, collision_states(sim, count, generator))


def search_score(config: ArmCriticConfig) -> str:
    """The search's ``score`` under ``config`` (``"auto"`` resolved by critic)."""
    if config.score != "auto":
        return config.score
    return "step" if config.critic == "exact" else "target"


def arm_search(sim: ArmSim, config: ArmCriticConfig, generator) -> StateSearch:
    """Action evolution with action deduction on the arm: a box of ``config.box`` control
    steps, steps of at most ``max_step``, angles wrapped, the straight move to a candidate
    checked for contact (``config.check``), a candidate with the tip in the goal a goal."""
    n = sim.n_joints

    def terminal(state: Tensor) -> Tensor:
        q, goal = split_state(state, n)
        return sim.reached(q, goal)

    return StateSearch(
        width=config.box * sim.max_step,
        bound=sim.max_step,
        action_size=n,
        candidates=config.candidates,
        rounds=config.rounds,
        feasible=straight_move_clear(sim) if config.check else None,
        terminal=terminal,
        difference=lambda target, state: wrap_angle(target - state),
        generator=generator,
        step=config.step,
        score=search_score(config),
        lattice=config.lattice,
    )


def arm_controller(
    sim: ArmSim, critic: Callable[[Tensor], Tensor], config: ArmCriticConfig, generator
) -> EvaluatorControl:
    """Evaluator-based control of the arm: ``critic`` judging, :func:`arm_search` acting,
    the simulator the plant and (stateless) its own fixed model."""
    return EvaluatorControl(critic, arm_search(sim, config, generator), plant=ArmPlant(sim))


def single_pass_config(sim: ArmSim, config: ArmCriticConfig) -> SinglePassConfig:
    """The library's settings of an NNC critic, lengths in radians."""
    step = sim.max_step
    return SinglePassConfig(
        variant=SINGLE_PASS[config.critic],
        radius=config.radius * step,
        sigma=config.sigma * step,
        bias=config.bias,
        gamma=config.gamma,
        walls=config.walls if config.critic in WALL_CRITICS else 0,
        wall_sigma=config.wall_sigma * step,
        graph=config.reach > 0 and SINGLE_PASS[config.critic] == "antq",
    )


def td_function(sim: ArmSim, config: ArmCriticConfig, x: Tensor) -> Function:
    """The Function a TD critic learns with, placed on the features ``x`` where it has a
    placement."""
    d = x.shape[1]
    g = torch.Generator().manual_seed(config.seed)
    kw = {"dtype": sim.dtype, "device": sim.device}
    name = config.critic.removeprefix("td-")
    if name == "mlp":
        return MLP(d, config.hidden, 1, output="sigmoid", **kw)
    if name == "rbf":
        units = min(config.units, x.shape[0])
        return RBF(d, units, 1, **kw).fit(x, x.new_zeros(x.shape[0], 1), generator=g)
    if name == "ffn":
        return GaussianFFN(d, min(config.units, x.shape[0]), 1, **kw).initialize(x, generator=g)
    return ANFIS(d, 2, 1, membership="gaussian", **kw).initialize(x, generator=g)


def learn_critic(
    config: ArmCriticConfig,
    sim: ArmSim,
    fractured: Fractured,
    generator: torch.Generator,
    plan: Plan | None = None,
    world: World | None = None,
    writer=None,
    value_reference=None,
    show: bool = True,
) -> tuple[nn.Module, dict[str, Any]]:
    """Learn ``config.critic`` from a fractured exploration; returns the critic (``state
    → (B,)`` values of plant states) and its figures.

    - NNC critics: single-pass value assignment of the GA paths, then ``config.dream``
      rounds of dreaming (:func:`~torchfuzzy.control.learn_by_dreaming`).
    - TD critics: :func:`~torchfuzzy.control.train_td` offline on the GA paths, then
      online on its own exploring dreams (shared among the ranks of ``world``).
    - ``exact``: the planner's value (``plan`` needed, or solved here).

    ``generator`` draws wall nodes, dreams and minibatches; under ``torchrun`` each rank
    dreams its TD share with its own stream (:meth:`~torchfuzzy.distributed.World.rank_stream`).
    ``writer`` takes the learning curves; ``value_reference``
    (:func:`arm_env.control.value.value_reference`) adds ``td/value_rmse`` to them.
    ``show``: the dreaming rounds' bar or lines (on rank 0; False: silent)."""
    world = world or World()
    if config.critic == "nnc-roadmap" or config.goals == "random":
        return learn_goal_critic(config, sim, fractured, generator, world, writer, show)
    if config.critic == "exact":
        if plan is None:
            from arm_env.planning.planner import cached_plan

            plan = cached_plan(sim)
        return ExactValue(plan, config.gamma, config.interpolate), {}
    paths = arm_paths(sim, fractured)
    features = arm_features(sim)
    if config.critic in SINGLE_PASS:
        single = single_pass_config(sim, config)
        moves = node_moves(sim, config.reach) if single.graph else None
        critic = SinglePassCritic(2 * sim.n_joints, single, features, wall_sampler(sim), moves,
                                  circles=angle_circles(sim.n_joints))  # fmt: skip
        end = end_values(sim, fractured, config.gamma, rule=config.end_rule)
        info = critic.fit(paths, end, generator=generator)
        if config.dream:
            controller = arm_controller(sim, critic, config, generator)
            info = learn_by_dreaming(
                critic, controller, free_starts(sim, generator), config.dream,
                config.dream_arms, config.horizon, generator, writer, show=show and world.is_main,
            )  # fmt: skip
        return critic, info
    x = features(paths.transitions.state)
    critic = TDCritic(
        td_function(sim, config, x), features, config.gamma, config.lam, lr=config.lr,
        world=world,
    )  # fmt: skip
    stream = world.rank_stream(config.seed, generator)
    td = TDConfig(
        epochs=config.td_epochs,
        online_rounds=config.td_online,
        online_batch=config.td_arms,
        online_steps=config.horizon,
        online_epochs=config.td_online_epochs,
        epsilon=config.epsilon,
        bound=sim.max_step,
    )

    def exact_error() -> float:
        judged = value_error(
            plan, lambda q: critic(with_map_goal(sim, q)), reference=value_reference
        )
        return judged["value_rmse"]

    info = train_td(
        critic, paths, td, arm_controller(sim, critic, config, stream),
        free_starts(sim, stream), generator, stream, world, writer,
        exact_error if plan is not None and value_reference is not None else None,
    )  # fmt: skip
    return critic, info


# ------------------------------------------------------------------ every goal at once
def random_goal_starts(sim: ArmSim, generator: torch.Generator | None) -> Callable[[int], Tensor]:
    """``count → (count, n + 2)`` plant states at random free configurations, each with
    its own goal cell (:meth:`ArmSim.sample_goals <arm_env.world.sim.ArmSim.sample_goals>`)
    and the tip outside it: the dreams of a goal critic."""
    from arm_env.control.episode import ArmEpisodes

    episodes = ArmEpisodes(sim, None)

    def sample(count: int) -> Tensor:
        goals = sim.sample_goals(count, generator)
        return with_goals(episodes.reset(count, generator, goal=goals).q, goals)

    return sample


def arm_goal_steps(sim: ArmSim) -> Callable[[Tensor, Tensor], Tensor]:
    """``(node states, goal cell (2,)) → (M,)`` steps into the goal without a move between
    nodes: 0 with the tip in the cell, 1 where one control step of the planner's entry
    lattice puts it there unblocked (:func:`~arm_env.planning.planner.goal_entry`), ``inf``
    elsewhere."""
    from arm_env.planning.planner import goal_entry

    def steps(states: Tensor, goal: Tensor) -> Tensor:
        q = plant_angles(sim, states)
        cell = goal.to(sim.device).long()
        out = torch.full((q.shape[0],), math.inf, dtype=torch.float64, device=q.device)
        inside = sim.reached(q, cell)
        out[inside] = 0.0
        outside = (~inside).nonzero().squeeze(1)
        enters = goal_entry(sim, q[outside], cell)[0]
        out[outside[enters]] = 1.0
        return out

    return steps


def learn_goal_critic(
    config: ArmCriticConfig,
    sim: ArmSim,
    fractured: Fractured,
    generator: torch.Generator,
    world: World | None = None,
    writer=None,
    show: bool = True,
) -> tuple[GoalCritic, dict[str, Any]]:
    """The roadmap critic (``nnc-roadmap``, and the Ant-Q critics under ``goals="random"``):
    the roadmap of the exploration's states (:class:`~torchfuzzy.control.GoalCritic`;
    whichever goals its paths were after: a node's value is its goal's, not its path's),
    then ``config.dream`` rounds of dreams from random free starts — to random goals
    (:func:`random_goal_starts`) under ``goals="random"``, to the map's goal otherwise —
    every state they visit joining the roadmap
    (:func:`~torchfuzzy.control.learn_roadmap_by_dreaming`)."""
    world = world or World()
    n = sim.n_joints
    single = single_pass_config(sim, config)
    zero_goal = lambda q: with_goals(q, q.new_zeros(2, dtype=torch.long))  # noqa: E731
    critic = GoalCritic(
        2 * n, single, arm_features(sim), lambda state: split_state(state, n)[1],
        arm_goal_steps(sim), node_moves(sim, config.reach),
        wall_states=lambda count, g: zero_goal(collision_states(sim, count, g)),
        circles=angle_circles(n),
    )  # fmt: skip
    t = fractured.transitions
    ends = torch.cat([fractured.begins[1:], fractured.begins.new_ones(1)])  # each path's last
    q = torch.cat([t.state, t.next_state[ends]]).to(device=sim.device, dtype=sim.dtype)
    info = critic.fit(zero_goal(q), generator)
    if config.dream:
        controller = arm_controller(sim, critic, config, generator)
        every_goal = config.goals == "random"
        starts = random_goal_starts(sim, generator) if every_goal else free_starts(sim, generator)
        info = learn_roadmap_by_dreaming(
            critic, controller, starts, config.dream,
            config.dream_arms, config.horizon, generator, writer, show=show and world.is_main,
        )  # fmt: skip
    return critic, info
