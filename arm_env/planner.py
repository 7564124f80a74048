"""The exact joint-space planner: the physical-limit baseline (thesis ch. 3).

Every joint angle is put on a grid of ``resolution`` spacing (default ``max_step``, wrapping
around at ±π).  A move changes each joint by −1, 0 or +1 grid step and is allowed when the
simulator's own continuous collision lets the arm make it unblocked.  Moves are not
symmetric (an arm within the contact tolerance of a wall may leave it but not approach it),
so every one of the ``3^n − 1`` moves is checked from every grid state; one breadth-first
search backwards from the goal states — free grid states with the tip in the goal cell —
gives the optimal number of control steps from every grid state, and with it the exact
discounted value ``100 · γ^steps`` of §7.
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

from arm_env.sim import ArmSim, wrap_angle

UNREACHED = -1


@dataclass
class Plan:
    """The solved grid: ``steps`` ``(M,) * n`` int32 (−1 where the goal cannot be reached or
    the grid state collides), with the grid's ``resolution`` and the build figures."""

    sim: ArmSim
    resolution: float
    steps: Tensor
    free: Tensor
    moves: Tensor  # (K, n) every move
    allowed: Tensor  # (K, M, …, M) move k from a grid state is allowed
    goal: Tensor | None
    build_seconds: float

    @property
    def points_per_joint(self) -> int:
        return self.steps.shape[0]

    @property
    def memory_bytes(self) -> int:
        tensors = (self.steps, self.free, self.allowed, self.moves)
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
        """An optimal path ``(steps + 1, n)`` of grid states from the grid state nearest
        ``q`` (one state, shape ``(n,)``) to a goal state; a ``ValueError`` if unreachable."""
        if q.dim() != 1:
            raise ValueError(f"path takes one state of shape (n,), got {tuple(q.shape)}")
        index = self.grid_index(q)
        remaining = int(self.steps[tuple(index.tolist())])
        if remaining < 0:
            raise ValueError("the goal cannot be reached from this state's grid state")
        m = self.points_per_joint
        route = [index]
        while remaining > 0:  # one query, steps long
            here = route[-1]
            for k, move in enumerate(self.moves.tolist()):
                after = torch.remainder(here + torch.tensor(move, device=here.device), m)
                if not bool(self.allowed[(k, *here.tolist())]):
                    continue
                if int(self.steps[tuple(after.tolist())]) == remaining - 1:
                    route.append(after)
                    remaining -= 1
                    break
            else:  # cannot happen for a consistent table
                raise RuntimeError("inconsistent plan: no neighbour one step closer")
        return self.grid_state(torch.stack(route))


def plan(
    sim: ArmSim,
    goal: tuple[int, int] | Tensor | None = None,
    resolution: float | None = None,
    chunk: int = 1 << 14,
) -> Plan:
    """Solve the grid exactly (see the module docstring).

    Args:
        sim: the simulator (its map, arm and collision rule).
        goal: a ``(row, col)`` goal cell (default the map's).
        resolution: grid spacing in radians, at most ``sim.max_step`` so that a move is one
            control step; ``2π`` must be a whole multiple of it.
        chunk: grid states checked per batch.
    """
    start = time.perf_counter()
    resolution = float(sim.max_step if resolution is None else resolution)
    if resolution > sim.max_step + 1e-12:
        raise ValueError(
            f"resolution {resolution} exceeds max_step {sim.max_step}: a move would not be "
            "one control step"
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

    moves = [v for v in itertools.product((-1, 0, 1), repeat=n) if any(v)]
    moves = torch.tensor(moves, device=sim.device)
    allowed = torch.zeros(len(moves), states.shape[0], dtype=torch.bool, device=sim.device)
    lengths = torch.tensor(sim.params.lengths, dtype=torch.float64, device=sim.device)
    tolerance = sim.params.contact_tolerance
    for k, move in enumerate(moves):  # 26 moves for 3 joints; each checks every state
        dq = move.to(sim.dtype) * resolution
        # no point of the arm moves farther than the speed bound of the simulator's
        # measurement (Σ_i L_i |ω_i|, ω_i the absolute turn of segment i): a state that
        # much plus twice the contact tolerance clear of everything cannot meet a contact
        # on this move, so only the others are checked (the same verdict, far fewer steps)
        bound = float((lengths * (move.double() * resolution).cumsum(0).abs()).sum())
        sure = clearance > bound + 2 * tolerance
        ok = sure.clone()
        check = (~sure & free).nonzero().squeeze(-1)
        for part in check.split(chunk):
            ok[part] = ~sim.blocked(states[part], dq)
        allowed[k] = ok & free
    shape = (m,) * n
    allowed = allowed.reshape(len(moves), *shape)
    free, goal_states = free.reshape(shape), goal_states.reshape(shape)

    dims = tuple(range(n))
    steps = torch.full(shape, UNREACHED, dtype=torch.int32, device=sim.device)
    frontier = goal_states
    distance = 0
    while bool(frontier.any()):  # one sweep per step of distance
        steps[frontier] = distance
        grown = torch.zeros_like(frontier)
        for k, move in enumerate(moves.tolist()):
            # s ← s + move: allowed at s, frontier at s + move
            grown |= allowed[k] & torch.roll(frontier, [-v for v in move], dims)
        frontier = grown & free & (steps == UNREACHED)
        distance += 1
    return Plan(
        sim, resolution, steps, free, moves, allowed, goal_cell, time.perf_counter() - start
    )


def _rule_fingerprint(sim: ArmSim, resolution: float, goal) -> str:
    """What a plan depends on: the map, the arm, the collision rule's settings and the
    source of the code that decides collisions — any change gives another fingerprint."""
    import arm_env._ccd_kernel
    import arm_env.ccd
    import arm_env.collision
    import arm_env.planner
    import arm_env.sim

    parts = [
        sim.map.to_text(),
        repr(tuple(sim.params.lengths)),
        repr(sim.max_step),
        repr(sim.params.contact_tolerance),
        str(sim.dtype),
        sim.obstacles.method,
        repr(resolution),
        repr(None if goal is None else tuple(int(v) for v in goal)),
    ]
    for module in (
        arm_env.sim,
        arm_env.collision,
        arm_env.ccd,
        arm_env._ccd_kernel,
        arm_env.planner,
    ):
        parts.append(Path(module.__file__).read_text())
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:32]


_PLAN_FIELDS = ("steps", "free", "moves", "allowed")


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


def cached_plan(
    sim: ArmSim,
    goal: tuple[int, int] | Tensor | None = None,
    resolution: float | None = None,
    directory: str | Path | None = None,
) -> Plan:
    """:func:`plan`, kept on disk: the solved grid is saved under ``directory`` (default
    ``$TORCHFUZZY_CACHE`` or ``~/.cache/torchfuzzy``, folder ``plans``) by a fingerprint of
    everything it depends on (map, arm, collision settings and the source of the collision
    code), and loaded instead of solved when the fingerprint matches and its content is what
    was saved (a digest of its tensors, kept in the file).  A plan that does not load, or
    does not match its digest, is solved again."""
    resolution = float(sim.max_step if resolution is None else resolution)
    root = Path(
        directory or os.environ.get("TORCHFUZZY_CACHE", Path.home() / ".cache" / "torchfuzzy")
    )
    path = root / "plans" / f"{_rule_fingerprint(sim, resolution, goal)}.pt"
    if path.exists():
        try:
            data = torch.load(path, weights_only=True)
            if data.get("digest") != _plan_digest(data):
                raise ValueError("the cached plan's content is not what was saved")
            start = time.perf_counter()
            return Plan(
                sim,
                float(data["resolution"]),
                data["steps"].to(sim.device),
                data["free"].to(sim.device),
                data["moves"].to(sim.device),
                data["allowed"].to(sim.device),
                None if data["goal"] is None else data["goal"].to(sim.device),
                time.perf_counter() - start,
            )
        except Exception:  # unreadable, another layout or a wrong content (several types)
            pass  # solve again and overwrite it
    solved = plan(sim, goal, resolution)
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
