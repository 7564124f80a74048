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

import hashlib
import itertools
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

from arm_env.world.sim import ArmSim, wrap_angle
from torchfuzzy._validation import check_size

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


def _resolution(sim: ArmSim, resolution: float | None, reach: int) -> float:
    check_size(reach, "reach", minimum=1)
    return float(sim.max_step / reach if resolution is None else resolution)


def plan(
    sim: ArmSim,
    goal: tuple[int, int] | Tensor | None = None,
    resolution: float | None = None,
    chunk: int = 1 << 14,
    reach: int = 2,
) -> Plan:
    """Solve the grid exactly (see the module docstring).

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
    goal_cell = None if goal is None else torch.as_tensor(goal, device=sim.device).long()
    axes = [torch.arange(m, device=sim.device)] * n
    index = torch.cartesian_prod(*axes).reshape(-1, n)  # (S, n), last joint fastest
    states = wrap_angle(index.to(sim.dtype) * resolution)
    # free: clear of every obstacle by more than rounding (a state that touches one within
    # rounding cannot move under the simulator's rule)
    clearance = torch.cat([sim.clearance(part) for part in states.split(chunk)])
    free = clearance > 0
    reached = torch.cat([sim.reached(part, goal_cell) for part in states.split(chunk)])
    goal_states = free & reached

    moves = [v for v in itertools.product(range(-reach, reach + 1), repeat=n) if any(v)]
    moves = torch.tensor(moves, device=sim.device)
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
    free, goal_states = free.reshape(shape), goal_states.reshape(shape)

    # one step from the goal also: the states whose last step enters the goal cell off the
    # grid (the goal's edge lies between grid states; a controller's last step is free)
    gap = torch.cat([_goal_gap(sim, part, goal_cell) for part in states.split(chunk)])
    near = (free & ~goal_states).reshape(-1) & (gap <= _tip_reach(sim))
    entry = torch.zeros_like(near)
    entry[near] = goal_entry(sim, states[near], goal_cell, chunk=chunk)[0]
    entry = entry.reshape(shape)

    steps = _bfs(goal_states, allowed, moves, free, entry)
    # the lower bound (arm_env.harness.optimal): a continuous path rounded state by state to the
    # grid is as many grid moves, from the grid state nearest its start to one within half
    # a grid step of the goal cell
    half_step = _tip_reach(sim) * resolution / (2 * sim.max_step)  # the tip's, in cells
    halo = (free & ~goal_states).reshape(-1) & (gap <= half_step)
    near_goal = goal_states.reshape(-1).clone()
    near_goal[halo] = _touches_goal(sim, states[halo], goal_cell, resolution / 2, chunk)
    bound = _bfs(near_goal.reshape(shape), allowed, moves, free)
    # the planner's own path is one the arm takes: the limit is never above it (a last
    # step off the grid is not a grid move of the rounded path)
    bound = torch.where((steps >= 0) & ((bound < 0) | (bound > steps)), steps, bound)
    return Plan(sim, resolution, steps, free, moves, goal_cell, time.perf_counter() - start, bound)


def _bfs(goal: Tensor, allowed: Tensor, moves: Tensor, free: Tensor, entry=None) -> Tensor:
    """Control steps to ``goal`` from every grid state (``UNREACHED`` where none), one
    breadth-first sweep per step backwards over the ``allowed`` moves; ``entry``: grid
    states one step away besides the moves into ``goal``."""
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
    lattice of ``2 points + 1`` per joint)?"""
    offsets = torch.arange(-points, points + 1, device=sim.device).to(sim.dtype)
    box = torch.cartesian_prod(*[offsets * (half / points)] * sim.n_joints)
    box = box.reshape(-1, sim.n_joints)
    rows = max(1, chunk // box.shape[0])
    parts = [sim.reached(wrap_angle(part[:, None] + box), goal).any(1) for part in q.split(rows)]
    return torch.cat(parts) if parts else torch.zeros(0, dtype=torch.bool, device=sim.device)


#: the lattice of a last step into the goal: every joint by a multiple of ``max_step / 4``
ENTRY_LATTICE = 4


def _tip_reach(sim: ArmSim) -> float:
    """How far (cells) the tip can move in one control step: segment ``i`` turns by at most
    ``i · max_step``, its end by at most ``L_i`` times that."""
    return sim.max_step * sum((i + 1) * length for i, length in enumerate(sim.params.lengths))


def _goal_gap(sim: ArmSim, q: Tensor, goal: Tensor | None) -> Tensor:
    """``(N,)`` the tip's distance (cells, L2) to the goal cell's square, 0 inside."""
    tip = sim.forward_kinematics(q)[..., -1, :]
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
    offsets = torch.arange(-lattice, lattice + 1, device=sim.device)
    moves = torch.cartesian_prod(*[offsets] * n).reshape(-1, n)
    moves = moves[moves.abs().amax(1) > 0].to(sim.dtype) * (sim.max_step / lattice)
    found = torch.zeros(q.shape[0], dtype=torch.bool, device=sim.device)
    chosen = q.new_zeros(q.shape)
    rows = max(1, chunk // moves.shape[0])
    for start in range(0, q.shape[0], rows):
        part = q[start : start + rows]
        inside = sim.reached(wrap_angle(part[:, None] + moves), goal)  # (P, K)
        # every move into the goal checked at once (at most `chunk` of them), then each
        # state's first clear one in lattice order: the one a check move by move finds
        state, k = inside.nonzero(as_tuple=True)  # by state, then in lattice order
        if state.numel() == 0:
            continue
        clear = ~sim.blocked(part[state], moves[k])
        pair = clear.nonzero().squeeze(1)
        first = torch.full((part.shape[0],), state.numel(), device=sim.device)
        first = first.scatter_reduce(0, state[pair], pair, "amin")
        hit = (first < state.numel()).nonzero().squeeze(1)
        found[start + hit] = True
        chosen[start + hit] = moves[k[first[hit]]]
    return found, chosen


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
    h = hashlib.sha256(repr(data["resolution"]).encode())
    for name in (*_PLAN_FIELDS, "goal"):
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
    root = Path(
        directory or os.environ.get("TORCHFUZZY_CACHE", Path.home() / ".cache" / "torchfuzzy")
    )
    path = root / "plans" / f"{_rule_fingerprint(sim, resolution, reach, goal)}.pt"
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
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_suffix(f".{os.getpid()}.tmp")
    data = {name: getattr(solved, name).cpu() for name in _PLAN_FIELDS}
    data.update(
        resolution=solved.resolution, goal=None if solved.goal is None else solved.goal.cpu()
    )
    data["digest"] = _plan_digest(data)
    torch.save(data, partial)
    os.replace(partial, path)  # atomic: a reader never sees half a file
    return solved
