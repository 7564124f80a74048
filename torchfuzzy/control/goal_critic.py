"""One critic for every goal (goal-conditioned evaluator control): single-pass value
assignment over a roadmap of the states walked.

The critics of :mod:`torchfuzzy.control.critics` learn one goal: their node values are the
steps left to it along the paths.  A state walked on the way to one goal is as good a
waypoint for any other, so here every state walked — a GA path's, a dream's, whatever goal
it was heading for — places a node of one :class:`~torchfuzzy.nnc.NNC` over the state's
features with the goal left out, and the moves the plant can make between nodes
(``node_moves``, as the graph continuation of an Ant-Q critic uses them) join them into a
roadmap.  A goal's node values are then the Ant-Q continuation taken to its fixed point
from the goal's own nodes:

    ``V_i(g) = goal_value · γ^{k_i(g)}``, ``k_i(g)`` the fewest control steps (a move's
    length over the step bound, fractional) of a chain of moves from node ``i`` to a node
    at the goal (``k = 0``) or one a single step from it (``k = 1``),

the values :func:`~torchfuzzy.control.graph_continuation` reaches from those nodes, here
by Dijkstra's search (SciPy) since each goal starts from nothing.  They are computed when a
goal is first asked for and kept; a query ``(state, goal)`` reads the goal's column of the
node values through the NNC's own weights (:meth:`~torchfuzzy.nnc.NNC.forward_columns`), so
a batch of states with as many goals costs one neighbour search.  Wall nodes (zero value
for every goal) mark states the plant forbids, as in §8.3.5.

What a task adds comes in as functions: the state's features and its goal, and which
nodes are at (or a step from) a goal.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from torchfuzzy._validation import NotFittedError, check_finite
from torchfuzzy.control.critics import (
    NodeMoves,
    Sampler,
    SinglePassConfig,
    dreaming_rounds,
    node_leaders,
)
from torchfuzzy.neighbours import check_circles
from torchfuzzy.nnc import NNC

#: ``(node states (M, S), goal (G,)) → (M,)`` control steps into the goal without a move
#: between nodes: 0 at the goal, 1 where one step enters it, ``inf`` elsewhere
GoalSteps = Callable[[Tensor, Tensor], Tensor]


class GoalCritic(nn.Module):
    """A critic of every goal at once (see the module docstring): ``critic(state) → (B,)``
    values, each state valued for the goal it carries.

    Args:
        in_features: the features' size (the goal left out).
        config: a :class:`~torchfuzzy.control.SinglePassConfig` (its ``radius``, ``sigma``,
            ``bias``, ``gamma``, ``goal_value``, ``walls`` and ``wall_sigma``; the variant
            must be ``antq`` with ``graph``: the values are Ant-Q's over the moves).
        features: ``state → features`` of the states without their goal.
        goal_of: ``state (B, S) → (B, G)`` integer goals (the goal part of the state).
        goal_steps: ``(node states, goal) → (M,)`` steps into the goal without a move
            (:data:`GoalSteps`).
        node_moves: ``node states (M, S) → (source, target, steps)``, the moves the plant
            can make between nodes (every goal's roadmap).
        wall_states: ``(count, generator) → states`` the plant forbids (``config.walls``).
        circles: pairs of features that hold an angle's ``(sin, cos)`` (speed only).
    """

    def __init__(
        self,
        in_features: int,
        config: SinglePassConfig,
        features: Callable[[Tensor], Tensor],
        goal_of: Callable[[Tensor], Tensor],
        goal_steps: GoalSteps,
        node_moves: NodeMoves,
        wall_states: Sampler | None = None,
        circles: Sequence[tuple[int, int]] = (),
    ) -> None:
        super().__init__()
        if config.variant != "antq" or not config.graph:
            raise ValueError(
                "a goal critic's values are Ant-Q's over the moves between nodes: it needs "
                f"variant='antq' and graph=True, got {config.variant!r}, graph={config.graph}"
            )
        if config.walls and wall_states is None:
            raise ValueError(f"config.walls = {config.walls} needs a wall_states sampler")
        self.in_features, self.config = int(in_features), config
        self.features, self.goal_of, self.goal_steps = features, goal_of, goal_steps
        self.node_moves, self.wall_states = node_moves, wall_states
        self.circles = check_circles(circles, self.in_features)
        self.function: NNC | None = None
        self._states: Tensor | None = None  # every state learnt
        self._nodes: Tensor | None = None  # (M,) the leading state of each learnt node
        self._graph = None  # scipy CSR of the reversed moves, (M, M)
        self._values: dict[tuple[int, ...], Tensor] = {}  # goal → (M + walls,) node values

    # ------------------------------------------------------------------ learning
    def fit(self, states: Tensor, generator: torch.Generator | None = None) -> dict[str, Any]:
        """Learn the roadmap of ``states`` ``(N, S)`` afresh (everything before forgotten)."""
        self._states = None
        return self.learn(states, generator)

    def learn(self, states: Tensor, generator: torch.Generator | None = None) -> dict[str, Any]:
        """Add ``states`` to the roadmap and refit: nodes, moves, wall nodes; every goal's
        values are computed again when next asked for.  Returns ``nodes``, ``samples``,
        ``graph_moves`` and ``wall_nodes``."""
        if states.dim() != 2 or states.shape[0] == 0:
            raise ValueError(f"states must be a non-empty (N, S) batch, got {tuple(states.shape)}")
        check_finite(states, "the states")
        self._states = states if self._states is None else torch.cat([self._states, states])
        cfg, states = self.config, self._states
        x = self.features(states).to(states.dtype)
        nnc = NNC(self.in_features, 1, cfg.radius, cfg.sigma, mode="max", bias=cfg.bias,
                  circles=self.circles)  # fmt: skip
        nnc = nnc.to(device=states.device, dtype=states.dtype)
        nnc.fit(x, x.new_zeros(x.shape[0], 1))
        # a node's state is its leader's, the sample that made it
        self._nodes = node_leaders(nnc, x, nnc.assigned)
        source, target, steps = self.node_moves(states[self._nodes])
        m = nnc.n_nodes
        from scipy.sparse import csr_matrix

        # reversed: node i's steps are those of a move i → j plus j's, so the search runs
        # from the goal's nodes along the moves backwards
        self._graph = csr_matrix(
            (steps.double().cpu().numpy(), (target.cpu().numpy(), source.cpu().numpy())),
            shape=(m, m),
        )
        info: dict[str, Any] = {"nodes": m, "samples": int(x.shape[0]),
                                "graph_moves": int(source.shape[0])}  # fmt: skip
        if cfg.walls:
            walls = self.wall_states(cfg.walls, generator)
            nnc.add_nodes(self.features(walls).to(x), x.new_zeros(walls.shape[0], 1),
                          cfg.wall_sigma)  # fmt: skip
            info["wall_nodes"] = int(walls.shape[0])
        self.function, self._values = nnc, {}
        return info

    @property
    def samples(self) -> int:
        return 0 if self._states is None else int(self._states.shape[0])

    @property
    def node_states(self) -> Tensor:
        """``(M, S)`` the learnt nodes' states (wall nodes left out)."""
        self._fitted()
        return self._states[self._nodes]

    # ------------------------------------------------------------------ values
    def node_values(self, goal: Tensor) -> Tensor:
        """``(M + walls,)`` every node's value for ``goal`` ``(G,)`` (kept once computed)."""
        self._fitted()
        key = tuple(int(v) for v in goal.reshape(-1).tolist())
        if key not in self._values:
            self._values[key] = self._solve(goal)
        return self._values[key]

    def _solve(self, goal: Tensor) -> Tensor:
        from scipy.sparse.csgraph import dijkstra

        cfg, nnc = self.config, self.function
        m = self._graph.shape[0]
        start = self.goal_steps(self.node_states, goal).double().cpu().numpy()  # (M,)
        if start.shape != (m,):
            raise ValueError(f"goal_steps must return ({m},) steps, got {start.shape}")
        steps = np.full(m, np.inf)
        for k in np.unique(start[np.isfinite(start)]):  # 0, then 1: one search each
            sources = np.flatnonzero(start == k)
            found = dijkstra(self._graph, directed=True, indices=sources, min_only=True)
            steps = np.minimum(steps, found + k)
        values = torch.zeros(nnc.n_nodes, dtype=nnc.values.dtype, device=nnc.values.device)
        reached = torch.from_numpy(np.isfinite(steps))
        k = torch.from_numpy(np.where(np.isfinite(steps), steps, 0.0))
        learnt = (cfg.goal_value * cfg.gamma**k).where(reached, 0.0)
        values[:m] = learnt.to(values)
        return values

    def forward(self, state: Tensor) -> Tensor:
        self._fitted()
        goals = self.goal_of(state)
        if goals.dim() != 2 or goals.shape[0] != state.shape[0]:
            raise ValueError(f"goal_of must return (B, G) goals, got {tuple(goals.shape)}")
        if state.shape[0] == 0:
            return state.new_zeros(0)
        if bool((goals == goals[:1]).all()):  # one goal (a map's): no sort of every row
            unique, column = goals[:1], goals.new_zeros(goals.shape[0])
        else:
            unique, column = torch.unique(goals, dim=0, return_inverse=True)
        values = torch.stack([self.node_values(g) for g in unique], 1)  # (M + walls, U)
        x = self.features(state).to(self.function.dtype)
        return self.function.forward_columns(x, values, column).to(state.dtype)

    def _fitted(self) -> None:
        if self.function is None:
            raise NotFittedError("the goal critic has not been fitted; call fit first")


def learn_roadmap_by_dreaming(
    critic: GoalCritic,
    controller,
    sample_state: Callable[[int], Tensor],
    rounds: int,
    batch: int,
    steps: int,
    generator: torch.Generator | None = None,
    writer=None,
    show: bool = True,
) -> dict[str, Any]:
    """``rounds`` dreams of the goal critic's own controller (an
    :class:`~torchfuzzy.control.EvaluatorControl` judging with ``critic``): ``batch``
    states from ``sample_state``, each with its own goal, ``steps`` control steps on the
    model, and every state a dream visits joins the roadmap — where the controller went
    is where the next one needs nodes, whichever goal it was after.  Returns the last
    fit's figures with each round's ``dream_reached_<round>``; a bar over the rounds on a
    terminal, a line per round elsewhere (``show``)."""
    if controller.evaluator is not critic:
        raise ValueError("the controller must judge with the critic it teaches")

    def one_round() -> tuple[float, dict[str, Any]]:
        done = controller.dream(sample_state, batch, steps)
        visited = done.next_state[done.alive]  # (visits, S): every state a dream reached
        info = critic.learn(visited, generator=generator)
        return float(done.terminated.any(0).double().mean()), info

    return dreaming_rounds(one_round, rounds, batch, "their goals", "roadmap", writer, show)
