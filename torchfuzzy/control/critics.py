"""Critics learnt from walked paths, and evaluator-based control (thesis §8.3): the
headline pipeline for any plant.

- :class:`SinglePassCritic`: single-pass value assignment (§8.3.3) learnt by an
  :class:`~torchfuzzy.nnc.NNC` — plain, biased (the value falls to 0 away from the data),
  Ant-Q (§8.3.4: a path that meets a node of higher value continues from it), with
  zero-value *wall nodes* at states the plant forbids (§8.3.5) and *trap nodes* where the
  controller got stuck; optionally continued between nodes a move apart
  (:func:`~torchfuzzy.control.graph_continuation`).
- :func:`train_td`: a :class:`~torchfuzzy.control.TDCritic` over any Function, offline on
  paths, then online on its own exploring dreams.
- :class:`EvaluatorControl`: critic + search + plant (and model): the controller that
  every control step searches for the action or state the critic values most — a
  configuration of :class:`~torchfuzzy.control.Mocca` whose ``dreaming`` mode drives the
  model from random states as if online.
- :func:`dream`: one dreaming round, its paths to the goal and its traps.
- :func:`learn_by_dreaming`: a single-pass critic learns its own dreamt paths too.

Nothing here knows a particular plant: what a task adds (its features, the states it
forbids, how states are sampled, what a path ending short is worth) comes in as functions.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn
from tqdm import tqdm

from torchfuzzy._validation import (
    check_finite,
    check_interval,
    check_positive,
    check_size,
    choose,
)
from torchfuzzy.control.blocks import BoxSearch, Plant, Rewarder, StateSearch
from torchfuzzy.control.mocca import Mocca, Transitions
from torchfuzzy.control.paths import Paths
from torchfuzzy.control.td import TDCritic
from torchfuzzy.control.values import (
    ant_q_values,
    graph_continuation,
    path_values,
    value_samples,
)
from torchfuzzy.distributed import World
from torchfuzzy.neighbours import check_circles
from torchfuzzy.nnc import NNC

#: single-pass value assignment's variants (§8.3.3–8.3.4)
VARIANTS = {
    "plain": "mean node values, no bias (§8.3.3)",
    "biased": "mean node values, biased activation: the value falls to 0 off the data",
    "antq": "biased, Ant-Q maximum values (§8.3.4)",
}

Sampler = Callable[[int, "torch.Generator | None"], Tensor]  # (count, generator) → states
#: node states ``(M, S)`` → the moves between them the plant can make: ``(source, target,
#: steps)``, each ``(E,)``, ``steps`` the move's control steps (fractional)
NodeMoves = Callable[[Tensor], tuple[Tensor, Tensor, Tensor]]


@dataclass(frozen=True)
class SinglePassConfig:
    """Settings of a :class:`SinglePassCritic`; lengths are in the units of the critic's
    features.

    Attributes:
        variant: one of :data:`VARIANTS`.
        radius, sigma: the NNC's node radius and Gaussian width.
        bias: the biased activation (``biased`` and ``antq``; ``plain`` uses 0).
        gamma: discount per control step; ``V = goal_value · γ^k``.
        goal_value: a terminal state's value.
        walls: wall nodes drawn at every fit (0: none).
        wall_sigma: the wall and trap nodes' width.
        graph: ``antq`` only: after the Ant-Q continuation along the paths, continue the
            node values over the moves between nodes
            (:func:`~torchfuzzy.control.graph_continuation`, the critic's ``node_moves``).
    """

    variant: str = "antq"
    radius: float = 0.5
    sigma: float = 0.5
    bias: float = 0.01
    gamma: float = 0.97
    goal_value: float = 100.0
    walls: int = 0
    wall_sigma: float = 0.5
    graph: bool = False

    def __post_init__(self) -> None:
        choose(self.variant, VARIANTS, "single-pass variant")
        if self.graph and self.variant != "antq":
            raise ValueError(
                f"graph continuation continues Ant-Q's maximum node values; variant "
                f"{self.variant!r} keeps mean values (use variant='antq' or graph=False)"
            )
        for name in ("radius", "sigma", "wall_sigma"):
            check_positive(getattr(self, name), name)
        check_interval(self.gamma, "(0, 1]", "gamma")
        check_interval(self.bias, "[0, 1]", "bias")
        check_size(self.walls, "walls", minimum=0)


class SinglePassCritic(nn.Module):
    """A critic learnt in one pass from walked paths (thesis §8.3.3–8.3.5): every path is
    walked from its end to its start, its states valued ``goal_value · γ^k`` (``k`` steps
    to the goal, or to the path's end valued ``end_value``), and an NNC learns the samples;
    the Ant-Q variant then raises each sample to the best value of its node continued along
    its path and learns those, and with ``config.graph`` continues the node values over the
    moves ``node_moves`` finds between the nodes' states.  Wall nodes (zero value,
    ``wall_sigma`` wide) are drawn afresh by ``wall_states`` at every fit; trap nodes (zero
    value) stay once added.

    Call it like an evaluator: ``critic(state) → (B,)`` values.  :meth:`learn` adds more
    paths (and traps) and refits on everything learnt so far.

    Args:
        in_features: the features' size.
        config: a :class:`SinglePassConfig`.
        features: ``state → features`` (default: the state itself).
        wall_states: ``(count, generator) → states`` the plant forbids (needed when
            ``config.walls > 0``).
        node_moves: node states ``(M, S)`` → the moves the plant can make between them,
            ``(source, target, steps)`` (needed when ``config.graph``).
        circles: pairs of features that hold an angle's ``(sin, cos)``: the NNC's
            neighbour search runs over the angle (:class:`~torchfuzzy.nnc.NNC`'s
            ``circles``; speed only).
    """

    def __init__(
        self,
        in_features: int,
        config: SinglePassConfig,
        features: Callable[[Tensor], Tensor] | None = None,
        wall_states: Sampler | None = None,
        node_moves: NodeMoves | None = None,
        circles: Sequence[tuple[int, int]] = (),
    ) -> None:
        super().__init__()
        if config.walls and wall_states is None:
            raise ValueError(f"config.walls = {config.walls} needs a wall_states sampler")
        if config.graph and node_moves is None:
            raise ValueError("config.graph needs node_moves (the moves between node states)")
        self.in_features, self.config = int(in_features), config
        self.features, self.wall_states, self.node_moves = features, wall_states, node_moves
        self.circles = check_circles(circles, self.in_features)
        self.function: NNC | None = None
        self._samples: tuple[Tensor, Tensor, Tensor] | None = None  # states, values, path
        self._traps: Tensor | None = None

    def _x(self, state: Tensor) -> Tensor:
        return state if self.features is None else self.features(state)

    def forward(self, state: Tensor) -> Tensor:
        if self.function is None:
            raise RuntimeError("the single-pass critic has not been fitted; call fit first")
        return self.function(self._x(state).to(self.function.dtype))[..., 0].to(state.dtype)

    @property
    def samples(self) -> int:
        return 0 if self._samples is None else int(self._samples[0].shape[0])

    def fit(
        self,
        paths: Paths,
        end_value: Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> dict[str, Any]:
        """Learn ``paths`` afresh (everything learnt before is forgotten, traps too).

        Args:
            paths: the walked paths.
            end_value: ``(P,)`` the value of each path's final state where it ends short
                of the goal (default 0: such a path shows no way to the goal).
            generator: the wall nodes' random stream.

        Returns the fit's figures: ``nodes``, ``samples``, and ``antq_sweeps``,
        ``antq_raised``, ``wall_nodes``, ``trap_nodes`` where they apply."""
        self._samples, self._traps = None, None
        return self.learn(paths, end_value, generator=generator)

    def learn(
        self,
        paths: Paths | None = None,
        end_value: Tensor | None = None,
        traps: Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> dict[str, Any]:
        """Add ``paths`` (as :meth:`fit`) and ``traps`` (states to value 0) to what was
        learnt, and refit on all of it."""
        if paths is not None and paths.n_paths:
            self._add_paths(paths, end_value)
        if traps is not None and traps.shape[0]:
            self._traps = traps if self._traps is None else torch.cat([self._traps, traps])
        if self._samples is None:
            raise ValueError("no paths to learn from")
        return self._refit(generator)

    def _add_paths(self, paths: Paths, end_value: Tensor | None) -> None:
        cfg, t = self.config, paths.transitions
        check_finite(t.state, "the paths' states")
        check_finite(t.next_state, "the paths' next states")
        if end_value is None:
            end_value = t.state.new_zeros(paths.n_paths)
        if end_value.shape != (paths.n_paths,):
            raise ValueError(
                f"end_value must have shape ({paths.n_paths},), got {tuple(end_value.shape)}"
            )
        values = path_values(t, paths.path, end_value, cfg.gamma, cfg.goal_value)
        states, values, path = value_samples(
            t, paths.path, values, end_value, cfg.gamma, cfg.goal_value
        )
        if self._samples is not None:
            old_states, old_values, old_path = self._samples
            states = torch.cat([old_states, states])
            values = torch.cat([old_values, values])
            path = torch.cat([old_path, path + int(old_path.max()) + 1])
        self._samples = (states, values, path)

    def _refit(self, generator: torch.Generator | None) -> dict[str, Any]:
        cfg = self.config
        states, values, path = self._samples
        x = self._x(states).to(states.dtype)
        mode = "max" if cfg.variant == "antq" else "mean"
        bias = 0.0 if cfg.variant == "plain" else cfg.bias
        nnc = NNC(self.in_features, 1, cfg.radius, cfg.sigma, mode=mode, bias=bias,
                  circles=self.circles)  # fmt: skip
        nnc = nnc.to(device=states.device, dtype=states.dtype)
        nnc.fit(x, values[:, None])
        info: dict[str, Any] = {"nodes": nnc.n_nodes, "samples": int(x.shape[0])}
        if mode == "max":  # Ant-Q: continue from the higher node values, then learn those
            node = nnc.nearest(x)
            continued, sweeps = ant_q_values(values, node, path, cfg.gamma)
            nnc.refit_values(continued[:, None])  # the same nodes: they depend on x alone
            info.update(antq_sweeps=sweeps, antq_raised=float((continued > values).double().mean()))
            if cfg.graph:
                info.update(self._continue_over_moves(nnc, states, x, node))
        if cfg.walls:
            walls = self.wall_states(cfg.walls, generator)
            nnc.add_nodes(self._x(walls), walls.new_zeros(walls.shape[0], 1), cfg.wall_sigma)
            info["wall_nodes"] = int(walls.shape[0])
        if self._traps is not None:
            traps = self._traps
            nnc.add_nodes(self._x(traps), traps.new_zeros(traps.shape[0], 1), cfg.wall_sigma)
            info["trap_nodes"] = int(traps.shape[0])
        self.function = nnc
        return info

    def _continue_over_moves(
        self, nnc: NNC, states: Tensor, x: Tensor, node: Tensor
    ) -> dict[str, Any]:
        """:func:`graph_continuation` of the fitted (learnt, not yet wall) nodes over the
        moves between their states — a node's state is its leader's, the sample that made
        it, whose features are the node's centre (``node``: each sample's nearest node)."""
        source, target, steps = self.node_moves(states[node_leaders(nnc, x, node)])
        before = nnc.values[:, 0]
        after, sweeps = graph_continuation(before, source, target, steps, self.config.gamma)
        raised = float((after > before).double().mean())
        nnc.values = after[:, None].to(nnc.values)
        return {"graph_moves": int(source.shape[0]), "graph_sweeps": sweeps, "graph_raised": raised}


def node_leaders(nnc: NNC, x: Tensor, node: Tensor) -> Tensor:
    """``(M,)`` each fitted node's leading sample: the first of the samples ``x`` (``node``:
    each one's node) at its node's centre — the sample that made the node, whose state is
    the node's state for the moves between nodes."""
    leader = (x - nnc.centers[node]).square().sum(1) == 0
    index = torch.arange(x.shape[0], device=x.device)
    first = torch.full((nnc.n_nodes,), x.shape[0], dtype=torch.long, device=x.device)
    first = first.scatter_reduce(0, node[leader], index[leader], "amin")
    if bool((first == x.shape[0]).any()):  # a node's centre is a sample: cannot happen
        raise RuntimeError("a node without its leading sample")
    return first


class EvaluatorControl(Mocca):
    """Evaluator-based control (thesis §8.3): every control step, ``search`` looks for the
    action (:class:`BoxSearch`, through ``model``) or the nearby state
    (:class:`StateSearch`, by action deduction) that ``critic`` values most.

    ``act(state)`` is the controller (what a harness evaluates); ``run("exploration",
    ...)`` drives the plant, ``run("planning", ...)`` the model, and :meth:`dream` drives
    the model from sampled states — every mode of :class:`Mocca`.

    Args:
        critic: ``state → (B,)`` values (any evaluator: a :class:`SinglePassCritic`, a
            :class:`~torchfuzzy.control.TDCritic`, an exact value).
        search: the action search.
        plant: the plant it controls.
        model: a model of the plant for planning and dreaming (default: the plant itself,
            right for a stateless simulator, which is its own fixed model).
        rewarder: optional ``(state, action, step) → reward`` (rollouts then carry it).
        goal_value: a terminal state's value.
    """

    def __init__(
        self,
        critic: Callable[[Tensor], Tensor],
        search: BoxSearch | StateSearch,
        plant: Plant | None = None,
        model: Plant | None = None,
        rewarder: Rewarder | None = None,
        goal_value: float = 100.0,
    ) -> None:
        if plant is None and model is None:
            raise ValueError("evaluator control needs a plant or a model")
        super().__init__(
            plant=plant,
            model=model if model is not None else plant,
            search=search,
            evaluator=critic,
            rewarder=rewarder,
            goal_value=goal_value,
        )

    def act(self, state: Tensor) -> Tensor:
        """The controller's actions for a batch of states."""
        return self.actor("search")(state)

    def dream(
        self,
        sample_state: Callable[[int], Tensor],
        batch: int,
        steps: int,
        actor: Callable[[Tensor], Tensor] | None = None,
    ) -> Transitions:
        """Mocca's ``dreaming`` mode: ``batch`` states from ``sample_state`` and ``steps``
        control steps on the model (``actor``: the controller with exploration, say)."""
        with torch.no_grad():
            return self.run(
                "dreaming", steps=steps, sample_state=sample_state, batch=batch, actor=actor
            )


def exploring(
    actor: Callable[[Tensor], Tensor],
    epsilon: float,
    bound: float | Tensor,
    generator: torch.Generator | None = None,
) -> Callable[[Tensor], Tensor]:
    """``actor`` with an ``epsilon`` share of uniformly random actions in ``±bound``."""
    check_interval(epsilon, "[0, 1]", "epsilon")

    def act(state: Tensor) -> Tensor:
        action = actor(state)
        b = state.shape[0]
        coin = torch.rand(b, generator=generator).to(state.device) < epsilon
        u = torch.rand(action.shape, generator=generator, dtype=torch.float64) * 2 - 1
        noise = u * torch.as_tensor(bound, dtype=torch.float64)
        return torch.where(coin[:, None], noise.to(action), action)

    return act


@dataclass
class Dream:
    """One dreaming round (:func:`dream`).

    Attributes:
        paths: the episodes that reached the goal.
        traps: ``(K, S)`` final states of episodes that ended stuck.
        reached: the share of episodes that reached the goal.
    """

    paths: Paths
    traps: Tensor
    reached: float


def dream(
    controller: EvaluatorControl,
    sample_state: Callable[[int], Tensor],
    batch: int,
    steps: int,
    stuck_steps: int = 5,
) -> Dream:
    """The dreaming mode (§6.3) as a critic's teacher: the model preset to ``batch``
    sampled states, the controller acting on it as if online for ``steps``.  The episodes
    that reach the goal are paths to learn like any other; an episode that ends *stuck* —
    its last ``stuck_steps`` steps moved the state less than one step bound in all (the
    search's ``difference`` and ``bound``) — marks its final state as a trap: a local
    maximum of the critic that the search cannot leave."""
    search = controller.search
    if not hasattr(search, "difference") or not hasattr(search, "bound"):
        raise ValueError("dream needs a search with difference and bound (a StateSearch)")
    done = controller.dream(sample_state, batch, steps)
    reached = done.terminated.any(0)
    n = search.action_size
    q = done.next_state[..., :n]  # (T, B, n)
    earlier = q[-1 - min(stuck_steps, q.shape[0] - 1)]
    moved = search.difference(q[-1], earlier).abs().amax(-1)
    traps = done.next_state[-1][~reached & (moved < search.bound)]
    paths = Paths.from_rollout(done)
    return Dream(paths.select(paths.reached), traps, float(reached.double().mean()))


def learn_by_dreaming(
    critic: SinglePassCritic,
    controller: EvaluatorControl,
    sample_state: Callable[[int], Tensor],
    rounds: int,
    batch: int,
    steps: int,
    generator: torch.Generator | None = None,
    writer=None,
    show: bool = True,
) -> dict[str, Any]:
    """``rounds`` of :func:`dream` with ``controller`` (whose critic is ``critic``): each
    round's paths to the goal are learnt too (valued from the goal), its traps become
    zero-value nodes, and the critic is refit.  Returns the last fit's figures with each
    round's ``dream_reached_<round>``.

    With ``show`` (rank 0 of a world; False for the others), a terminal sees a bar over the
    rounds, and output that is not a terminal (a log file) one line per round with its
    figures and seconds: a round of the main job takes about 20 s."""
    if controller.evaluator is not critic:
        raise ValueError("the controller must judge with the critic it teaches")

    def one_round() -> tuple[float, dict[str, Any]]:
        dreamt = dream(controller, sample_state, batch, steps)
        info = critic.learn(dreamt.paths, traps=dreamt.traps, generator=generator)
        info.setdefault("trap_nodes", 0)
        return dreamt.reached, info

    return dreaming_rounds(one_round, rounds, batch, "the goal", "critic", writer, show)


def dreaming_rounds(
    one_round: Callable[[], tuple[float, dict[str, Any]]],
    rounds: int,
    batch: int,
    goal: str = "the goal",
    learner: str = "critic",
    writer=None,
    show: bool = True,
) -> dict[str, Any]:
    """What every way of learning from dreams shares: ``rounds`` calls of ``one_round``
    (a round of ``batch`` dreams learnt: the share that reached ``goal`` and the refit's
    figures), ``dream/reached`` to TensorBoard, a bar over the rounds on a terminal and
    otherwise a line per round (``show``), and the last figures with each round's
    ``dream_reached_<round>``."""
    info: dict[str, Any] = {}
    reached = {}
    bar = tqdm(range(rounds), desc="dreaming rounds", disable=None if show else True)
    for round_ in bar:
        start = time.perf_counter()
        share, info = one_round()
        if writer is not None:
            writer.add_scalar("dream/reached", share, round_)
        reached[f"dream_reached_{round_}"] = share
        if show and bar.disable:  # not a terminal (tqdm draws nothing there): one line
            print(
                f"dreaming round {round_ + 1}/{rounds}: {share:.1%} of {batch} dreams "
                f"reached {goal}; {learner} refit on {info.get('nodes', '?')} nodes "
                f"({time.perf_counter() - start:.1f} s)",
                flush=True,
            )
    return {**info, **reached}


@dataclass(frozen=True)
class TDConfig:
    """How :func:`train_td` trains a TD critic.

    Attributes:
        epochs: passes over the offline paths.
        online_rounds: rounds of the critic's own exploring dreams.
        online_batch: dreams (episodes) per round, over all ranks.
        online_steps: control steps per dream.
        online_epochs: passes over everything after each round.
        epsilon: the share of random actions in a dream.
        bound: the random actions' bound (scalar or ``(action_size,)``).
    """

    epochs: int = 40
    online_rounds: int = 6
    online_batch: int = 256
    online_steps: int = 50
    online_epochs: int = 5
    epsilon: float = 0.2
    bound: float | tuple[float, ...] = 1.0

    def __post_init__(self) -> None:
        for name in ("epochs", "online_rounds"):
            check_size(getattr(self, name), name, minimum=0)
        for name in ("online_batch", "online_steps", "online_epochs"):
            check_size(getattr(self, name), name)
        check_interval(self.epsilon, "[0, 1]", "epsilon")


def train_td(
    critic: TDCritic,
    offline: Paths | None,
    config: TDConfig,
    controller: EvaluatorControl | None = None,
    sample_state: Callable[[int], Tensor] | None = None,
    generator: torch.Generator | None = None,
    stream: torch.Generator | None = None,
    world: World | None = None,
    writer=None,
    value_error: Callable[[], float] | None = None,
) -> dict[str, Any]:
    """TD(λ) for ``critic``: ``config.epochs`` passes over ``offline`` paths, then
    ``config.online_rounds`` rounds of its own exploring dreams (``controller``, judging
    with ``critic``, driving its model from ``sample_state``'s states with an
    ``epsilon`` share of random actions), each round's dreams learnt with all before.

    Args:
        critic: the TD critic being learnt.
        offline: paths to learn first (``None``: none).
        config: a :class:`TDConfig`.
        controller, sample_state: the dreams' controller and start sampler ``(count) →
            states`` (needed when there are online rounds).
        generator: the minibatches' stream (the same on every rank).
        stream: the dreams' stream (this rank's own; default ``generator``).
        world: under ``torchrun``, each rank dreams its share of ``online_batch`` and all
            ranks learn from all dreams, in rank order.
        writer: optional TensorBoard writer (``td/...`` curves).
        value_error: optional ``() → float``, logged as ``td/value_rmse`` on rank 0.

    Returns ``td_epochs`` (passes made) and ``td_error`` (RMS one-step TD error on the
    offline transitions, or on the first dreams without them)."""
    world = world or World()
    stream = generator if stream is None else stream
    if config.online_rounds and (controller is None or sample_state is None):
        raise ValueError("online rounds need a controller and a sample_state")
    if controller is not None and controller.evaluator is not critic:
        raise ValueError("the controller must judge with the critic it trains")
    if offline is None and not config.online_rounds:
        raise ValueError("nothing to learn from: no offline paths and no online rounds")

    def log(name: str, value: float, step: int) -> None:
        if writer is not None:
            writer.add_scalar(name, value, step)

    epoch = 0
    if offline is not None:
        passes = tqdm(
            range(config.epochs), desc="TD passes", disable=None if world.is_main else True
        )
        for _ in passes:
            log("td/return_rmse", critic.fit(offline, generator=generator), epoch)
            log("td/td_error_train", critic.td_error(offline.transitions), epoch)
            if epoch % 10 == 0 and world.is_main and value_error is not None:
                log("td/value_rmse", value_error(), epoch)
            epoch += 1
    experience = [offline] if offline is not None else []
    first_dreams = None
    arms = len(world.share(range(config.online_batch)))
    rounds = range(config.online_rounds)
    for round_ in tqdm(rounds, desc="TD online rounds", disable=None if world.is_main else True):
        actor = exploring(controller.act, config.epsilon, config.bound, stream)
        done = controller.dream(sample_state, arms, config.online_steps, actor=actor)
        reached = world.all_gather(done.terminated.any(0).cpu())
        device = done.state.device
        # every rank's dreams, in rank order, on every rank
        dreams = [p.to(device) for p in world.all_gather(Paths.from_rollout(done).to("cpu"))]
        fresh = Paths.cat(dreams).transitions
        if first_dreams is None:
            first_dreams = fresh
        # the test error: on this round's dreams before the critic learns them (rollouts it
        # has never trained on; each round's are new, so the curve is held out throughout)
        log("td/td_error_test", critic.td_error(fresh), epoch)
        experience.extend(dreams)
        data = Paths.cat(experience)
        for _ in range(config.online_epochs):
            log("td/return_rmse", critic.fit(data, generator=generator), epoch)
            log("td/td_error_train", critic.td_error(data.transitions), epoch)
            epoch += 1
        if world.is_main and value_error is not None:
            log("td/value_rmse", value_error(), epoch)
        log("td/online_success", float(torch.cat(reached).double().mean()), round_)
    first = offline.transitions if offline is not None else first_dreams
    return {"td_epochs": epoch, "td_error": critic.td_error(first)}
