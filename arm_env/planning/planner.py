"""The exact joint-space planner: the physical-limit baseline (thesis ch. 3).

Every joint angle is put on a grid of ``resolution`` spacing (wrapping around at ±π).  A
move — one control step — changes each joint by ``−reach … +reach`` grid steps and is
allowed when the simulator's own continuous collision lets the arm make it unblocked.
Moves are not symmetric (an arm within the contact tolerance of a wall may leave it but not
approach it), so every one of the ``(2 reach + 1)^n − 1`` moves is checked from every grid
state; one breadth-first search backwards from the goal states — free grid states with the
tip in the goal cell — gives the optimal number of control steps from every grid state, and
with it the exact discounted value ``100 · γ^steps`` of §7.

The default is the fine grid: half a control step (``reach = 2``, ``resolution =
max_step / 2``).  The grid of one control step (``reach = 1``, the thesis's) steps over
passages a tip can thread: on a map whose goal lies in a one-cell tunnel it finds no path
from any start, while the arm reaches the goal from nearly all of them; the fine grid holds
the coarse one (every second point, every coarse move), so its counts are never higher, and
it finds those paths.  It costs ~30× the coarse solve (9 s instead of 0.3 s on ``wall``,
80³ states × 124 moves), once: :func:`cached_plan` keeps it on disk.
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

from arm_env.world.sim import ArmSim, wrap_angle
from torchfuzzy._validation import check_size
from torchfuzzy.distributed import atomic_save

UNREACHED = -1


@dataclass
class Plan:
    """The solved grid: ``steps`` ``(M,) * n`` int32, the control steps of the planner's path
    from every grid state (−1 where the goal cannot be reached or the grid state collides);
    ``bound`` the same shape, the lower bound's moves to the goal's half-step halo
    (:mod:`arm_env.harness.optimal`); the grid's ``resolution`` and the build figures."""

    sim: ArmSim
    resolution: float
    steps: Tensor
    free: Tensor
    moves: Tensor  # (K, n) every move, in grid steps
    goal: Tensor | None
    build_seconds: float
    bound: Tensor | None = None

    @property
    def reach(self) -> int:
        """Grid steps per joint in one control step."""
        return int(self.moves.abs().max())

    @property
    def points_per_joint(self) -> int:
        return self.steps.shape[0]

    @property
    def memory_bytes(self) -> int:
        tensors = [t for t in (self.steps, self.free, self.moves, self.bound) if t is not None]
        return sum(t.numel() * t.element_size() for t in tensors)

    def grid_index(self, q: Tensor) -> Tensor:
        """``(..., n)`` states → ``(..., n)`` indices of the nearest grid state."""
        q = self.sim.check_state(q)
        m = self.points_per_joint
        return torch.remainder(torch.round(wrap_angle(q) / self.resolution).long(), m)

    def grid_state(self, index: Tensor) -> Tensor:
        return wrap_angle(index.to(self.sim.dtype) * self.resolution)

    def steps_to_goal(self, q: Tensor) -> Tensor:
        """Optimal control steps from the nearest grid state, float, ``inf`` if the goal
        cannot be reached from it (or it collides)."""
        index = self.grid_index(q)
        steps = self.steps[tuple(index.unbind(-1))]
        return torch.where(steps >= 0, steps.to(self.sim.dtype), math.inf)

    def value(self, q: Tensor, gamma: float = 0.97, goal_value: float = 100.0) -> Tensor:
        """The exact discounted value ``goal_value · γ^steps`` (0 where unreachable)."""
        steps = self.steps_to_goal(q)
        return torch.where(torch.isfinite(steps), goal_value * gamma**steps, 0.0)

    def path(self, q: Tensor) -> Tensor:
        """An optimal path ``(steps + 1, n)`` from the grid state nearest ``q`` (one state,
        shape ``(n,)``) into the goal cell: grid states, the last one off the grid where
        the last step enters the goal between grid states; a ``ValueError`` if
        unreachable."""
        if q.dim() != 1:
            raise ValueError(f"path takes one state of shape (n,), got {tuple(q.shape)}")
        index = self.grid_index(q)
        remaining = int(self.steps[tuple(index.tolist())])
        if remaining < 0:
            raise ValueError("the goal cannot be reached from this state's grid state")
        m, sim = self.points_per_joint, self.sim
        route = [self.grid_state(index)]
        while remaining > 0:  # one query, steps long
            after = torch.remainder(index + self.moves, m)  # (K, n)
            closer = (self.steps[tuple(after.unbind(-1))] == remaining - 1).nonzero()[:, 0]
            start = self.grid_state(index).expand(closer.numel(), -1)
            ok = ~sim.blocked(start, self.moves[closer].to(sim.dtype) * self.resolution)
            if bool(ok.any()):
                index = after[closer[ok.nonzero()[0, 0]]]
                route.append(self.grid_state(index))
            elif remaining == 1:  # the last step enters the goal cell off the grid
                enters, move = goal_entry(sim, route[-1][None], self.goal)
                if not bool(enters[0]):
                    raise RuntimeError("inconsistent plan: no step into the goal")
                route.append(wrap_angle(route[-1] + move[0]))
            else:  # cannot happen for a consistent table
                raise RuntimeError("inconsistent plan: no neighbour one step closer")
            remaining -= 1
        return torch.stack(route)


def lattice_moves(n: int, reach: int, device: torch.device | str | None = None) -> Tensor:
    """The moves ``{−reach … reach}^n`` without the zero move, ``((2 reach + 1)^n − 1, n)``
    whole steps in lattice order (the last joint fastest): the order the compiled kernels
    number them in (:mod:`arm_env.planning._bfs_kernel`)."""
    offsets = torch.arange(-reach, reach + 1, device=device)
    units = torch.cartesian_prod(*[offsets] * n).reshape(-1, n)
    return units[units.abs().amax(1) > 0]


def _resolution(sim: ArmSim, resolution: float | None, reach: int) -> float:
    check_size(reach, "reach", minimum=1)
    return float(sim.max_step / reach if resolution is None else resolution)


@dataclass
class PlanGrid:
    """The goal-independent part of a plan: the grid states, which are free, and which of
    the moves the simulator lets the arm make from each (``allowed`` ``(K,) + (M,) * n``).
    It is most of a plan's cost (9 s of the 9.3 s on ``wall``); :meth:`solve` then plans
    one goal cell on it — every goal of a map from one grid (goal-conditioned control)."""

    sim: ArmSim
    resolution: float
    reach: int
    states: Tensor  # (S, n) the grid states, last joint fastest
    free: Tensor  # (M,) * n
    allowed: Tensor  # (K,) + (M,) * n
    moves: Tensor  # (K, n) every move, in grid steps
    chunk: int
    build_seconds: float

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(self.free.shape)

    @functools.cached_property
    def tips(self) -> Tensor:
        """``(S, 2)`` every grid state's tip (computed once: each goal measures from it)."""
        parts = [self.sim.forward_kinematics(p)[..., -1, :] for p in self.states.split(self.chunk)]
        return torch.cat(parts)

    def solve(
        self, goal: tuple[int, int] | Tensor | None = None, starts: Tensor | None = None
    ) -> Plan:
        """The plan into ``goal`` (a ``(row, col)`` cell; default the map's) on this grid:
        the states whose tip lies in the goal, the states one step of which enters it off
        the grid, and the two breadth-first searches (the planner's steps and the lower
        bound's moves, :mod:`arm_env.harness.optimal`), side by side on the CPU.

        ``starts`` ``(N, n)``: the plan is wanted for these starts only (the harness's
        reference for one goal's trials), and the searches stop two steps after the last
        grid state within a control step of a start is labelled: the table is exact up to
        there and unlabelled beyond (a plan for the whole grid, ``starts=None``, costs
        about twice as much; about 1.1 s on ``wall``)."""
        begin = time.perf_counter()
        sim, chunk, shape, states = self.sim, self.chunk, self.shape, self.states
        goal_cell = None if goal is None else torch.as_tensor(goal, device=sim.device).long()
        free = self.free.reshape(-1)
        # the goal's states and its neighbourhood: only states whose tip lies within one
        # step's reach of the goal cell can be in it or enter it (_tip_reach)
        gap = _square_gap(sim, self.tips, goal_cell)
        near = free & (gap <= _tip_reach(sim))
        goal_states = torch.zeros_like(free)
        goal_states[near] = sim.reached(states[near], goal_cell)
        # one step from the goal also: the states whose last step enters the goal cell off
        # the grid (the goal's edge lies between grid states; a controller's last step is free)
        entry = torch.zeros_like(free)
        outside = near & ~goal_states
        entry[outside] = goal_entry(sim, states[outside], goal_cell, chunk=chunk)[0]
        # the lower bound (arm_env.harness.optimal): a continuous path rounded state by
        # state to the grid is as many grid moves, from the grid state nearest its start to
        # one within half a grid step of the goal cell
        half_step = _tip_reach(sim) * self.resolution / (2 * sim.max_step)  # the tip's, cells
        halo = free & ~goal_states & (gap <= half_step)
        near_goal = goal_states.clone()
        near_goal[halo] = _touches_goal(sim, states[halo], goal_cell, self.resolution / 2, chunk)
        needed = None if starts is None else self._around(starts)
        searches = [
            (goal_states.reshape(shape), entry.reshape(shape)),
            (near_goal.reshape(shape), None),
        ]
        if sim.device.type == "cpu":  # the compiled searches release the GIL: two at once
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(2) as pool:
                steps, bound = pool.map(
                    lambda job: _bfs(job[0], self.allowed, self.moves, self.free, job[1], needed),
                    searches,
                )
        else:
            steps, bound = (
                _bfs(g, self.allowed, self.moves, self.free, e, needed) for g, e in searches
            )
        # the planner's own path is one the arm takes: the limit is never above it (a last
        # step off the grid is not a grid move of the rounded path)
        bound = torch.where((steps >= 0) & ((bound < 0) | (bound > steps)), steps, bound)
        seconds = time.perf_counter() - begin
        return Plan(sim, self.resolution, steps, self.free, self.moves, goal_cell, seconds, bound)

    def _around(self, starts: Tensor) -> Tensor:
        """``(M,) * n`` bool: the free grid states within a control step of ``starts`` (the
        box of ``2 reach + 2`` grid points a joint around each, as the reference reads)."""
        starts = self.sim.check_state(starts).reshape(-1, self.sim.n_joints)
        n, m = starts.shape[1], self.shape[0]
        span = torch.arange(2 * self.reach + 2, device=starts.device)
        box = torch.cartesian_prod(*[span] * n).reshape(-1, n)
        low = torch.floor(wrap_angle(starts) / self.resolution).long() - self.reach
        index = torch.remainder(low[:, None, :] + box, m).reshape(-1, n)
        around = torch.zeros(self.shape, dtype=torch.bool, device=starts.device)
        around[tuple(index.unbind(-1))] = True
        return around & self.free


#: the largest table of allowed moves the planner builds (one byte per state and move; 63 MB
#: on ``wall``'s fine grid; four joints would need 26 GB)
MAX_GRID_BYTES = 1 << 30


def grid_bytes(sim: ArmSim, resolution: float | None = None, reach: int = 2) -> int:
    """The bytes of :func:`plan_grid`'s table of allowed moves for ``sim``'s arm: ``M^n``
    states × ``(2 reach + 1)^n − 1`` moves (the grid the planner refuses beyond
    :data:`MAX_GRID_BYTES`)."""
    resolution = _resolution(sim, resolution, reach)
    m, n = round(2 * math.pi / resolution), sim.n_joints
    return m**n * ((2 * reach + 1) ** n - 1)


def grid_fits(sim: ArmSim, reach: int = 2) -> bool:
    """Does the planner's grid of ``sim``'s arm fit (:data:`MAX_GRID_BYTES`)?"""
    return grid_bytes(sim, reach=reach) <= MAX_GRID_BYTES


def plan_grid(
    sim: ArmSim, resolution: float | None = None, chunk: int = 1 << 14, reach: int = 2
) -> PlanGrid:
    """The grid of :func:`plan` (its arguments but the goal), every move checked from every
    free grid state: :class:`PlanGrid`."""
    start = time.perf_counter()
    resolution = _resolution(sim, resolution, reach)
    if reach * resolution > sim.max_step + 1e-12:
        raise ValueError(
            f"resolution {resolution} × reach {reach} exceeds max_step {sim.max_step}: a move "
            "would not be one control step"
        )
    m = round(2 * math.pi / resolution)
    if m < 3 or abs(m * resolution - 2 * math.pi) > 1e-9:
        raise ValueError(f"2π must be a whole multiple (≥ 3) of resolution, got {resolution}")
    n = sim.n_joints
    size = grid_bytes(sim, resolution, reach)
    if size > MAX_GRID_BYTES:
        moves = (2 * reach + 1) ** n - 1
        raise ValueError(
            f"the joint grid of {m}^{n} = {m**n:,} states × {moves} moves needs "
            f"{size / 2**30:.1f} GiB for its moves (at most {MAX_GRID_BYTES / 2**30:.0f} GiB): "
            f"out of reach for {n} joints; the harness's reference for this arm is OMPL's"
        )
    axes = [torch.arange(m, device=sim.device)] * n
    index = torch.cartesian_prod(*axes).reshape(-1, n)  # (S, n), last joint fastest
    states = wrap_angle(index.to(sim.dtype) * resolution)
    # free: clear of every obstacle by more than rounding (a state that touches one within
    # rounding cannot move under the simulator's rule)
    clearance = torch.cat([sim.clearance(part) for part in states.split(chunk)])
    free = clearance > 0

    moves = lattice_moves(n, reach, sim.device)
    allowed = torch.zeros(len(moves), states.shape[0], dtype=torch.bool, device=sim.device)
    lengths = torch.tensor(sim.params.lengths, dtype=torch.float64, device=sim.device)
    tolerance = sim.params.contact_tolerance
    for k, move in enumerate(moves):  # 26 moves for 3 joints (reach 1); each checks every state
        dq = move.to(sim.dtype) * resolution
        # no point of the arm moves farther than the speed bound of the simulator's
        # measurement (Σ_i L_i |ω_i|, ω_i the absolute turn of segment i): a state that
        # much plus twice the contact tolerance clear of everything cannot meet a contact
        # on this move, so only the others are checked (the same verdict, far fewer steps)
        speed = float((lengths * (move.double() * resolution).cumsum(0).abs()).sum())
        sure = clearance > speed + 2 * tolerance
        ok = sure.clone()
        check = (~sure & free).nonzero().squeeze(-1)
        for part in check.split(chunk):
            ok[part] = ~sim.blocked(states[part], dq)
        allowed[k] = ok & free
    shape = (m,) * n
    allowed = allowed.reshape(len(moves), *shape)  # the search's only (64 MB on wall)
    seconds = time.perf_counter() - start
    return PlanGrid(sim, resolution, reach, states, free.reshape(shape), allowed, moves, chunk,
                    seconds)  # fmt: skip


def plan(
    sim: ArmSim,
    goal: tuple[int, int] | Tensor | None = None,
    resolution: float | None = None,
    chunk: int = 1 << 14,
    reach: int = 2,
) -> Plan:
    """Solve the grid exactly (see the module docstring): :func:`plan_grid`, then
    :meth:`PlanGrid.solve` for ``goal``.

    Args:
        sim: the simulator (its map, arm and collision rule).
        goal: a ``(row, col)`` goal cell (default the map's).
        resolution: grid spacing in radians (default ``sim.max_step / reach``);
            ``reach · resolution`` at most ``sim.max_step`` so that a move is one control
            step; ``2π`` must be a whole multiple of it.
        chunk: grid states checked per batch.
        reach: grid steps per joint a move may take: a move changes every joint by
            ``−reach … +reach`` grid steps (``(2 reach + 1)^n − 1`` moves).  The default,
            2 on a grid of half the control step, is the fine plan of the module docstring;
            ``reach=1`` is the thesis's grid of one control step.
    """
    grid = plan_grid(sim, resolution, chunk, reach)
    solved = grid.solve(goal)
    solved.build_seconds += grid.build_seconds
    return solved


def _bfs(
    goal: Tensor, allowed: Tensor, moves: Tensor, free: Tensor, entry=None, needed=None
) -> Tensor:
    """Control steps to ``goal`` from every grid state (``UNREACHED`` where none), a
    breadth-first search backwards over the ``allowed`` moves; ``entry``: grid states one
    step away besides the moves into ``goal``.  On the CPU the compiled queue
    (:mod:`arm_env.planning._bfs_kernel`), elsewhere the sweeps of :func:`_bfs_sweeps`
    (whole-grid tensor operations, which a GPU runs well): the same table.  ``needed``:
    the compiled search may stop two steps after it labels the last of these states."""
    if goal.device.type == "cpu":
        from arm_env.planning._bfs_kernel import bfs

        return bfs(goal, allowed, moves, free, entry, needed)
    return _bfs_sweeps(goal, allowed, moves, free, entry)


def _bfs_sweeps(goal: Tensor, allowed: Tensor, moves: Tensor, free: Tensor, entry=None) -> Tensor:
    """:func:`_bfs` as one sweep of the whole grid per step (the reference of the compiled
    queue): the frontier of each step rolled back over every move."""
    dims = tuple(range(goal.dim()))
    steps = torch.full(goal.shape, UNREACHED, dtype=torch.int32, device=goal.device)
    frontier = goal & free
    distance = 0
    while bool(frontier.any()):
        steps[frontier] = distance
        grown = entry.clone() if distance == 0 and entry is not None else torch.zeros_like(goal)
        for k, move in enumerate(moves.tolist()):
            # s ← s + move: allowed at s, frontier at s + move
            grown |= allowed[k] & torch.roll(frontier, [-v for v in move], dims)
        frontier = grown & free & (steps == UNREACHED)
        distance += 1
    return steps


def _touches_goal(
    sim: ArmSim, q: Tensor, goal: Tensor | None, half: float, chunk: int, points: int = 2
) -> Tensor:
    """``(N,)``: does the tip lie in the goal cell somewhere in the box ``q ± half`` (on a
    lattice of ``2 points + 1`` per joint)?  On the CPU the compiled pass of the goal's
    entry finds the lattice points that may (:func:`_moves_inside`) and the simulator's own
    test confirms them."""
    n = sim.n_joints
    box = lattice_moves(n, points, sim.device).to(sim.dtype) * (half / points)
    touches = sim.reached(q, goal) if q.shape[0] else torch.zeros(0, dtype=torch.bool)
    if q.device.type == "cpu":
        state, k = _moves_inside(sim, q, goal, box, points, half / points)
        sure = sim.reached(wrap_angle(q[state] + box[k]), goal)
        touches[state[sure]] = True
        return touches
    rows = max(1, chunk // box.shape[0])
    parts = [sim.reached(wrap_angle(part[:, None] + box), goal).any(1) for part in q.split(rows)]
    return touches | torch.cat(parts) if parts else touches


#: the lattice of a last step into the goal: every joint by a multiple of ``max_step / 4``
ENTRY_LATTICE = 4


def _tip_reach(sim: ArmSim) -> float:
    """How far (cells) the tip can move in one control step: segment ``i`` turns by at most
    ``i · max_step``, its end by at most ``L_i`` times that."""
    return sim.max_step * sum((i + 1) * length for i, length in enumerate(sim.params.lengths))


def _goal_gap(sim: ArmSim, q: Tensor, goal: Tensor | None) -> Tensor:
    """``(N,)`` the tip's distance (cells, L2) to the goal cell's square, 0 inside."""
    return _square_gap(sim, sim.forward_kinematics(q)[..., -1, :], goal)


def _square_gap(sim: ArmSim, tip: Tensor, goal: Tensor | None) -> Tensor:
    """:func:`_goal_gap` of tip points ``(N, 2)``."""
    cell = sim.goal if goal is None else goal
    left = cell[1].to(tip.dtype) - sim.width / 2
    top = sim.height / 2 - cell[0].to(tip.dtype)
    dx = (left - tip[..., 0]).clamp_min(0) + (tip[..., 0] - left - 1).clamp_min(0)
    dy = (top - 1 - tip[..., 1]).clamp_min(0) + (tip[..., 1] - top).clamp_min(0)
    return torch.hypot(dx, dy)


def goal_entry(
    sim: ArmSim, q: Tensor, goal: Tensor | None = None, lattice: int = ENTRY_LATTICE,
    chunk: int = 1 << 14,
) -> tuple[Tensor, Tensor]:  # fmt: skip
    """Can one control step from ``q`` ``(N, n)`` put the tip in the goal cell — some move of
    the lattice ``{−lattice … lattice}^n · max_step / lattice`` that ends with the tip in
    the goal and is not blocked?  Returns ``(N,)`` bool and such a move ``(N, n)`` (0 where
    there is none): the first clear move in lattice order of those into the goal.  A state
    whose tip lies farther from the goal than one step can move it (:func:`_tip_reach`) has
    none, and is not tried."""
    found = torch.zeros(q.shape[0], dtype=torch.bool, device=sim.device)
    chosen = q.new_zeros(q.shape)
    if q.shape[0] == 0:
        return found, chosen
    gap = torch.cat([_goal_gap(sim, part, goal) for part in q.split(chunk)])
    near = (gap <= _tip_reach(sim)).nonzero().squeeze(1)
    if near.numel():
        found[near], chosen[near] = _entry_moves(sim, q[near], goal, lattice, chunk)
    return found, chosen


def _entry_moves(
    sim: ArmSim, q: Tensor, goal: Tensor | None, lattice: int, chunk: int
) -> tuple[Tensor, Tensor]:
    """:func:`goal_entry` for every state of ``q``, tried."""
    n = sim.n_joints
    moves = lattice_moves(n, lattice, sim.device).to(sim.dtype) * (sim.max_step / lattice)
    found = torch.zeros(q.shape[0], dtype=torch.bool, device=sim.device)
    chosen = q.new_zeros(q.shape)
    rows = max(1, chunk // moves.shape[0]) if q.device.type != "cpu" else 1 << 16
    for start in range(0, q.shape[0], rows):
        part = q[start : start + rows]
        # the moves that may put the tip in the goal, by state and then in lattice order
        state, k = _moves_inside(sim, part, goal, moves, lattice)
        if state.numel() == 0:
            continue
        # each state's first move into the goal that is clear, in lattice order (the one a
        # check move by move finds): the states' first candidates at once, then the second
        # of those still without one, the third, then windows of ranks twice as wide each
        # time ([3, 5), [5, 9), ...): most states' first move into the goal is clear, and a
        # state with hundreds of candidates (an arm of many joints by the goal) has its
        # moves checked a window at a time, not all; each candidate confirmed by the
        # simulator's own test.  All lower ranks were checked first, so a window's first
        # clear move is the state's first.
        rank = torch.arange(state.numel(), device=sim.device)
        begins = torch.ones_like(state, dtype=torch.bool)
        begins[1:] = state[1:] != state[:-1]
        rank = rank - torch.cummax(torch.where(begins, rank, 0), 0).values
        done = torch.zeros(part.shape[0], dtype=torch.bool, device=sim.device)
        low, last = 0, int(rank.max())
        while low <= last:
            high = low + (1 if low < 3 else low - 1)
            pick = ~done[state] & (rank >= low) & (rank < high)
            low = high
            pair = pick.nonzero().squeeze(1)
            pair = pair[sim.reached(wrap_angle(part[state[pair]] + moves[k[pair]]), goal)]
            if pair.numel() == 0:
                continue
            clear = pair[~sim.blocked(part[state[pair]], moves[k[pair]])]
            first = torch.full((part.shape[0],), state.numel(), device=sim.device)
            first = first.scatter_reduce(0, state[clear], clear, "amin")
            hit = (first < state.numel()).nonzero().squeeze(1)
            done[hit] = True
            found[start + hit] = True
            chosen[start + hit] = moves[k[first[hit]]]
    return found, chosen


def _moves_inside(
    sim: ArmSim, q: Tensor, goal: Tensor | None, moves: Tensor, lattice: int,
    step: float | None = None,
) -> tuple[Tensor, Tensor]:  # fmt: skip
    """The ``(state, move)`` pairs of states ``q`` and lattice ``moves`` that may put the
    tip in the goal cell, by state and then in lattice order: every pair that does, and on
    the CPU a few more (to rounding), for the simulator's test to confirm.  On the CPU a
    compiled pass over the pairs finds them (:func:`arm_env.planning._bfs_kernel.
    inside_pairs`: a move costs additions, and the moves of the last joint alone are
    dismissed together where they cannot reach the cell); elsewhere the simulator tests
    every pair.  ``step``: the lattice's spacing (default ``max_step / lattice``)."""
    if q.device.type == "cpu":
        from arm_env.planning._bfs_kernel import inside_pairs

        cell = sim.goal if goal is None else goal
        left = float(cell[1]) - sim.width / 2
        top = sim.height / 2 - float(cell[0])
        state, k = inside_pairs(
            q.double().numpy(), sim.lengths.double().cpu().numpy(), lattice,
            sim.max_step / lattice if step is None else step, left, top,
        )  # fmt: skip
        return torch.from_numpy(state), torch.from_numpy(k)
    rows = max(1, (1 << 14) // moves.shape[0])
    states, ks = [], []
    for start in range(0, q.shape[0], rows):
        part = q[start : start + rows]
        inside = sim.reached(wrap_angle(part[:, None] + moves), goal)  # (P, K)
        state, k = inside.nonzero(as_tuple=True)
        states.append(state + start)
        ks.append(k)
    return torch.cat(states), torch.cat(ks)


def _rule_fingerprint(sim: ArmSim, resolution: float, reach: int, goal) -> str:
    """What a plan depends on: the map, the arm, the collision rule's settings and the
    source of the code that decides collisions — any change gives another fingerprint."""
    import arm_env.planning.planner
    import arm_env.world._ccd_kernel
    import arm_env.world.ccd
    import arm_env.world.collision
    import arm_env.world.sim

    parts = [
        sim.map.to_text(),
        repr(tuple(sim.params.lengths)),
        repr(sim.max_step),
        repr(sim.params.contact_tolerance),
        str(sim.dtype),
        sim.obstacles.method,
        repr(resolution),
        repr(reach),
        repr(None if goal is None else tuple(int(v) for v in goal)),
    ]
    for module in (
        arm_env.world.sim,
        arm_env.world.collision,
        arm_env.world.ccd,
        arm_env.world._ccd_kernel,
        arm_env.planning.planner,
    ):
        parts.append(Path(module.__file__).read_text())
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:32]


_PLAN_FIELDS = ("steps", "free", "moves", "bound")


def _plan_digest(data: dict) -> str:
    """A hash of a cached plan's tensors: a file whose content is not what was saved (edited,
    or another plan under this name) does not match and is solved again."""
    return _content_digest(data, (*_PLAN_FIELDS, "goal"))


#: the tensors of a cached grid (:func:`cached_grid`), its digest's content
_GRID_FIELDS = ("free", "allowed", "moves")


def _content_digest(data: dict, names: tuple[str, ...]) -> str:
    """A hash of a cached file's ``resolution`` and its tensors ``names`` (``None`` skipped)."""
    h = hashlib.sha256(repr(data["resolution"]).encode())
    for name in names:
        t = data[name]
        h.update(name.encode())
        if t is not None:
            h.update(t.contiguous().numpy().tobytes())
    return h.hexdigest()


def consistent_sample(p: Plan, count: int = 256, seed: int = 0) -> bool:
    """Does a seeded sample of ``count`` reached grid states obey the search that made the
    table?  Each must be free; a goal state (tip in the goal cell) must count 0 steps, any
    other ``s > 0`` and have a move the simulator makes unblocked to a state counting
    ``s − 1`` (or, at ``s = 1``, a step into the goal off the grid).  A table edited by
    hand — counts doubled, a region made reachable — fails at almost every state; 256
    states cost a few milliseconds on ``wall``."""
    sim, m, n = p.sim, p.points_per_joint, p.sim.n_joints
    reached = (p.steps >= 0).reshape(-1).nonzero().squeeze(1)
    if reached.numel() == 0:
        return True
    g = torch.Generator().manual_seed(seed)
    pick = reached[torch.randint(reached.numel(), (min(count, reached.numel()),), generator=g)]
    index = torch.stack(torch.unravel_index(pick.cpu(), (m,) * n), -1).to(p.steps.device)
    steps = p.steps[tuple(index.unbind(-1))].long()
    q = p.grid_state(index)
    if not bool(p.free[tuple(index.unbind(-1))].all()) or not bool((sim.clearance(q) > 0).all()):
        return False
    in_goal = sim.reached(q, p.goal)
    if not torch.equal(in_goal, steps == 0):
        return False
    ok = in_goal.clone()
    after = torch.remainder(index[:, None, :] + p.moves, m)  # (S, K, n)
    closer = p.steps[tuple(after.unbind(-1))].long() == (steps - 1)[:, None]
    rows, cols = closer.nonzero(as_tuple=True)
    if rows.numel():
        clear = ~sim.blocked(q[rows], p.moves[cols].to(sim.dtype) * p.resolution)
        ok[rows[clear]] = True
    last = (~ok & (steps == 1)).nonzero().squeeze(1)
    if last.numel():
        ok[last] = goal_entry(sim, q[last], p.goal)[0]
    return bool(ok.all())


def cached_plan(
    sim: ArmSim,
    goal: tuple[int, int] | Tensor | None = None,
    resolution: float | None = None,
    directory: str | Path | None = None,
    reach: int = 2,
) -> Plan:
    """:func:`plan`, kept on disk: the solved grid is saved under ``directory`` (default
    ``$TORCHFUZZY_CACHE`` or ``~/.cache/torchfuzzy``, folder ``plans``) by a fingerprint of
    everything it depends on (map, arm, collision settings and the source of the collision
    code), and loaded instead of solved when the fingerprint matches and its content is what
    was saved (a digest of its tensors, kept in the file).  A plan that does not load, or
    does not match its digest, is solved again."""
    resolution = _resolution(sim, resolution, reach)
    fingerprint = _rule_fingerprint(sim, resolution, reach, goal)
    path = _cache_root(directory) / "plans" / f"{fingerprint}.pt"
    if path.exists():
        try:
            data = torch.load(path, weights_only=True)
            if data.get("digest") != _plan_digest(data):
                raise ValueError("the cached plan's content is not what was saved")
            start = time.perf_counter()
            loaded = Plan(
                sim,
                float(data["resolution"]),
                data["steps"].to(sim.device),
                data["free"].to(sim.device),
                data["moves"].to(sim.device),
                None if data["goal"] is None else data["goal"].to(sim.device),
                time.perf_counter() - start,
                data["bound"].to(sim.device),
            )
            # the digest is an unkeyed hash: it catches corruption, not an edit with the
            # digest recomputed.  A sample of the table is solved again locally instead
            if not consistent_sample(loaded):
                raise ValueError("the cached plan disagrees with the simulator")
            return loaded
        except Exception:  # unreadable, another layout or a wrong content (several types)
            pass  # solve again and overwrite it
    solved = plan(sim, goal, resolution, reach=reach)
    data = {name: getattr(solved, name).cpu() for name in _PLAN_FIELDS}
    data.update(
        resolution=solved.resolution, goal=None if solved.goal is None else solved.goal.cpu()
    )
    data["digest"] = _plan_digest(data)
    atomic_save(data, path)  # a reader never sees half a file
    return solved


def _cache_root(directory: str | Path | None) -> Path:
    return Path(
        directory or os.environ.get("TORCHFUZZY_CACHE", Path.home() / ".cache" / "torchfuzzy")
    )


def consistent_grid_sample(grid: PlanGrid, count: int = 512, seed: int = 0) -> bool:
    """Does a seeded sample of ``count`` (move, grid state) pairs say what the simulator
    does — a state free exactly where it is clear of every obstacle, a move allowed exactly
    where the state is free and the simulator makes the move unblocked?  The check of a
    loaded grid, as :func:`consistent_sample` is a loaded plan's."""
    sim = grid.sim
    g = torch.Generator().manual_seed(seed)
    k_moves, size = grid.moves.shape[0], grid.states.shape[0]
    state = torch.randint(size, (count,), generator=g).to(sim.device)
    move = torch.randint(k_moves, (count,), generator=g).to(sim.device)
    q = grid.states[state]
    free = grid.free.reshape(-1)[state]
    if not torch.equal(free, sim.clearance(q) > 0):
        return False
    allowed = grid.allowed.reshape(k_moves, -1)[move, state]
    dq = grid.moves[move].to(sim.dtype) * grid.resolution
    expected = free.clone()
    expected[free] = ~sim.blocked(q[free], dq[free])
    return torch.equal(allowed, expected)


def cached_grid(
    sim: ArmSim,
    resolution: float | None = None,
    directory: str | Path | None = None,
    reach: int = 2,
) -> PlanGrid:
    """:func:`plan_grid`, kept on disk beside the cached plans (:func:`cached_plan`: the
    same fingerprint, the same digest of the content, folder ``grids``; the allowed moves
    packed eight to a byte, 8 MB on ``wall``), and checked on loading against the simulator
    at a sample of moves (:func:`consistent_grid_sample`); one that does not load or check
    is built again."""
    import numpy as np

    resolution = _resolution(sim, resolution, reach)
    fingerprint = _rule_fingerprint(sim, resolution, reach, None)
    path = _cache_root(directory) / "grids" / f"{fingerprint}.pt"

    if path.exists():
        try:
            start = time.perf_counter()
            data = torch.load(path, weights_only=True)
            if data.get("digest") != _content_digest(data, _GRID_FIELDS):
                raise ValueError("the cached grid's content is not what was saved")
            shape = tuple(data["shape"])
            bits = np.unpackbits(data["allowed"].numpy())[: math.prod(shape)]
            allowed = torch.from_numpy(bits.astype(bool)).reshape(shape).to(sim.device)
            m, n = shape[1], sim.n_joints
            index = torch.cartesian_prod(*[torch.arange(m, device=sim.device)] * n).reshape(-1, n)
            loaded = PlanGrid(
                sim, float(data["resolution"]), reach,
                wrap_angle(index.to(sim.dtype) * float(data["resolution"])),
                data["free"].to(sim.device), allowed, data["moves"].to(sim.device), 1 << 14,
                time.perf_counter() - start,
            )  # fmt: skip
            if not consistent_grid_sample(loaded):
                raise ValueError("the cached grid disagrees with the simulator")
            return loaded
        except Exception:  # unreadable, another layout or a wrong content (several types)
            pass  # build again and overwrite it
    built = plan_grid(sim, resolution, reach=reach)
    packed = np.packbits(built.allowed.cpu().numpy().reshape(-1))
    data = {
        "resolution": built.resolution,
        "shape": list(built.allowed.shape),
        "free": built.free.cpu(),
        "allowed": torch.from_numpy(packed),
        "moves": built.moves.cpu(),
    }
    data["digest"] = _content_digest(data, _GRID_FIELDS)
    atomic_save(data, path)  # a reader never sees half a file
    return built
