"""Single-pass value assignment (thesis §8.3.3–8.3.5): the values a critic learns
from solution paths, before any learning.

The value of a state is the discounted goal value ``V = goal_value · γ^k``, ``k`` the
control steps left to the goal along the path.  Paths come as path-major
:class:`~torchfuzzy.control.Transitions` (every path's steps in order, one after another, as
:func:`arm_env.exploration.explore.fracture` writes them) with ``path`` ids; a step whose
next state is terminal is an *anchor* of value ``goal_value`` one step on, and so is a
path's last step when the path ends short (truncated): its final state is worth the caller's
``end_value``.

- :func:`path_values`: each state's value, walking every path from its last state back to
  its first (§8.3.3).
- :func:`value_samples`: the states and values in that walking order, terminal and final
  states included — what an :class:`~torchfuzzy.nnc.NNC` learns in one pass.
- :func:`ant_q_values`: the Ant-Q continuation (§8.3.4): a path that meets a node of
  higher value continues from that value.
- :func:`graph_continuation`: the same continuation between nodes rather than along paths:
  a node a move away from a node of higher value continues from it, the move counted in
  its (fractional) control steps.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchfuzzy._validation import check_finite
from torchfuzzy.control.mocca import Transitions


def _check_gamma(gamma: float) -> float:
    if not 0 < gamma <= 1:
        raise ValueError(f"gamma must lie in (0, 1], got {gamma}")
    return float(gamma)


def path_ends(path: Tensor) -> Tensor:
    """``(N,)`` bool: the entry ends its path (the next entry has another path id)."""
    last = torch.ones(path.shape[0], dtype=torch.bool, device=path.device)
    last[:-1] = path[1:] != path[:-1]
    return last


def path_columns(path: Tensor, from_end: bool = False) -> list[Tensor]:
    """Entry indices grouped by their place in their path (path ids contiguous): column
    ``k`` holds every path's ``k``-th entry — counted from the path's end with
    ``from_end`` — so that a walk along all paths at once steps through the columns."""
    n = path.shape[0]
    if n == 0:
        return []
    index = torch.arange(n, device=path.device)
    if from_end:
        end = torch.where(path_ends(path), index, n).flip(0).cummin(0).values.flip(0)
        place = end - index
    else:
        start = torch.ones_like(index, dtype=torch.bool)
        start[1:] = path[1:] != path[:-1]
        place = index - torch.where(start, index, 0).cummax(0).values
    return [(place == k).nonzero().squeeze(1) for k in range(int(place.max()) + 1)]


def _anchors(transitions: Transitions, path: Tensor) -> tuple[Tensor, Tensor]:
    """``last`` (the step ends its path) and, per step, the position of its anchor (the first
    step at or after it whose next state is terminal or that ends the path)."""
    t = path.shape[0]
    if transitions.state.shape[0] != t:
        raise ValueError(f"path has {t} entries for {transitions.state.shape[0]} transitions")
    if t and bool((path[1:] < path[:-1]).any()):
        raise ValueError("transitions must be path-major: path ids non-decreasing")
    if t and (int(path[0]) != 0 or bool(((path[1:] - path[:-1]) > 1).any())):
        raise ValueError("path ids must run 0, 1, 2, … without gaps (Paths.renumbered)")
    last = path_ends(path)
    anchor = transitions.terminated.to(torch.bool) | last
    position = torch.arange(t, device=path.device)
    big = torch.full_like(position, t)
    anchor_at = torch.where(anchor, position, big).flip(0).cummin(0).values.flip(0)
    return last, anchor_at


def path_values(
    transitions: Transitions,
    path: Tensor,
    end_value: Tensor,
    gamma: float = 0.97,
    goal_value: float = 100.0,
) -> Tensor:
    """``(T,)`` the value of each transition's *state*.

    Walking a path from its end: the state before a terminal next state is worth
    ``γ · goal_value``; the state before a path's final (non-terminal) state is worth
    ``γ · end_value[path]``; every earlier state ``γ`` times the next one's value.  So a
    state ``k`` steps before the goal is worth ``goal_value · γ^k``.

    Args:
        transitions: path-major transitions (``state``, ``terminated``).
        path: ``(T,)`` each transition's path id (non-decreasing).
        end_value: ``(P,)`` the value of each path's final state when the path ends short
            of the goal (ignored for paths whose last step terminates).
        gamma: discount per control step.
        goal_value: the value of a terminal state.
    """
    gamma = _check_gamma(gamma)
    _, anchor_at = _anchors(transitions, path)
    paths = int(path.max()) + 1 if path.numel() else 0
    if end_value.dim() != 1 or end_value.shape[0] < paths:
        raise ValueError(
            f"end_value must have one value per path, ({paths},), got {tuple(end_value.shape)}"
        )
    check_finite(end_value, "end_value")
    terminal = transitions.terminated.to(torch.bool)[anchor_at]
    end_value = end_value.to(transitions.state.dtype)
    anchor_value = torch.where(terminal, goal_value, end_value[path[anchor_at]])
    steps = (anchor_at - torch.arange(path.shape[0], device=path.device) + 1).to(anchor_value)
    return anchor_value * gamma**steps


def value_samples(
    transitions: Transitions,
    path: Tensor,
    values: Tensor,
    end_value: Tensor,
    gamma: float = 0.97,
    goal_value: float = 100.0,
) -> tuple[Tensor, Tensor, Tensor]:
    """The single-pass training set: every path walked from its last state to its first.

    Returns ``states (S, d)``, ``values (S,)`` and ``path_of (S,)``: per path its final
    state (``goal_value`` if terminal, else ``end_value``), then each step's state from the
    last to the first, with ``values`` (from :func:`path_values` or :func:`ant_q_values`);
    terminal next states in the middle of a path (the tip passed through the goal) are
    included with ``goal_value`` just after the step that reached them.
    """
    last, _ = _anchors(transitions, path)
    terminated = transitions.terminated.to(torch.bool)
    t = path.shape[0]
    position = torch.arange(t, device=path.device)
    # per step: (its next state, if terminal or final) then (its own state); ordered by
    # path ascending, position descending, next state first
    extra = terminated | last
    extra_value = torch.where(terminated, goal_value, end_value.to(values)[path])
    states = torch.cat([transitions.next_state[extra], transitions.state])
    out_values = torch.cat([extra_value[extra], values])
    path_of = torch.cat([path[extra], path])
    # sort key: path major, then later positions first, next-state entries before states
    rank = torch.cat([2 * position[extra] + 1, 2 * position])
    key = path_of * (2 * t + 2) + (2 * t + 1 - rank)
    order = key.argsort(stable=True)
    return states[order], out_values[order], path_of[order]


def ant_q_values(
    base: Tensor,
    node: Tensor,
    path: Tensor,
    gamma: float = 0.97,
    max_sweeps: int = 100,
) -> tuple[Tensor, int]:
    """The Ant-Q continuation of §8.3.4, to its fixed point.

    Walking a path backwards, a state that belongs to a node of higher value than the
    path's own continues from the node's value: ``v_t = max(base_t, γ v_prev, node value)``,
    ``v_prev`` the value of the sample walked just before (the state after it in time; the
    first sample of a path has only its own ``base``).  A node is worth the highest value of
    its samples (NNC mode ``"max"``).  One sweep walks every path once against the node
    values of the previous sweep; sweeps repeat until no value changes, so the result does
    not depend on the order of the paths (the thesis's single pass is the first sweep).
    Values only grow and take finitely many values, so the sweeps end.

    Args:
        base: ``(S,)`` the plain values in walking order (:func:`value_samples`).
        node: ``(S,)`` the node each sample belongs to.
        path: ``(S,)`` path ids; within a path, samples are in walking order (last first).
        gamma: discount per control step.
        max_sweeps: a cap on the sweeps (a ``RuntimeError`` beyond it).

    Returns:
        the continued values ``(S,)`` and the number of sweeps taken.
    """
    gamma = _check_gamma(gamma)
    s = base.shape[0]
    if not (node.shape == path.shape == (s,)):
        raise ValueError(
            f"base, node and path must all have shape ({s},), got {tuple(node.shape)} and "
            f"{tuple(path.shape)}"
        )
    if s == 0:
        return base.clone(), 0
    columns = path_columns(path)  # each sample's place in its path's walk
    n_nodes = int(node.max()) + 1
    values = base.clone()
    for sweep in range(1, max_sweeps + 1):
        best = values.new_full((n_nodes,), -torch.inf).scatter_reduce(
            0, node, values, "amax", include_self=True
        )
        new = values.clone()
        for k, rows in enumerate(columns):
            carried = base[rows] if k == 0 else torch.maximum(base[rows], gamma * new[rows - 1])
            new[rows] = torch.maximum(carried, best[node[rows]])
        if torch.equal(new, values):
            return values, sweep
        values = new
    raise RuntimeError(f"the Ant-Q continuation did not settle in {max_sweeps} sweeps")


def graph_continuation(
    values: Tensor, source: Tensor, target: Tensor, steps: Tensor, gamma: float = 0.97
) -> tuple[Tensor, int]:
    """Node values continued over the moves between nodes, to their fixed point:
    ``v_i = max(v_i, γ^{s_ij} v_j)`` for every move ``i → j`` of ``s_ij`` control steps.

    The Ant-Q continuation (:func:`ant_q_values`, §8.3.4) lets a path continue from a node
    of higher value only where the path passes *through* that node; the nodes' values
    then keep the whole-step counts of the paths that made them, and two paths a step apart
    never learn from each other.  Here a node continues from every node the plant can move
    it to, the move counted in fractional control steps (its length over the step bound),
    so that the values approach ``γ`` to the length of the shortest chain of moves — the
    single-pass values' slope inside what would be a flat node.  Values only grow; with
    ``γ ≤ 1`` and positive steps no cycle gains, so the sweeps (each over every move, as in
    Bellman–Ford) end within one per node.

    Args:
        values: ``(M,)`` node values (Ant-Q's).
        source, target: ``(E,)`` long, the moves ``source → target`` between nodes.
        steps: ``(E,)`` each move's control steps, positive (fractional allowed).
        gamma: discount per control step.

    Returns:
        the continued values ``(M,)`` and the number of sweeps taken.
    """
    gamma = _check_gamma(gamma)
    m = values.shape[0]
    if values.dim() != 1:
        raise ValueError(f"values must have shape (M,), got {tuple(values.shape)}")
    e = steps.shape[0] if steps.dim() == 1 else -1
    if not (source.shape == target.shape == steps.shape == (e,)):
        raise ValueError(
            f"source, target and steps must all have shape (E,), got {tuple(source.shape)}, "
            f"{tuple(target.shape)} and {tuple(steps.shape)}"
        )
    if source.dtype.is_floating_point or target.dtype.is_floating_point:
        raise ValueError("source and target must be integer node indices")
    check_finite(values, "values")
    check_finite(steps, "steps")
    if e and bool((steps <= 0).any()):
        raise ValueError("every move must take a positive number of steps")
    if e and (
        int(source.min()) < 0
        or int(target.min()) < 0
        or max(int(source.max()), int(target.max())) >= m
    ):
        raise ValueError(f"moves must join nodes 0 … {m - 1}")
    discount = gamma ** steps.to(values)
    for sweep in range(1, m + 2):
        new = values.scatter_reduce(0, source, discount * values[target], "amax")
        if torch.equal(new, values):
            return values, sweep
        values = new
    raise RuntimeError("graph_continuation did not settle: a cycle gains value")  # unreachable
