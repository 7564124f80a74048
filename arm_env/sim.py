"""The batched arm simulator (SPEC §5, thesis chapter 4, Table 1.1).

An n-segment planar arm, its base at the origin of a grid-world, moves by joint-angle
increments under Aristotelian dynamics (§4.2.3: no momentum, all joints start and stop
together).  Every function takes states with any leading batch shape and runs as a handful
of tensor operations: no Python loop over arms and no host synchronisation inside
:meth:`ArmSim.step`, on CPU or CUDA.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from arm_env.collision import ObstacleIndex
from arm_env.distance import bfs_distance, corner_table, smooth_distance
from arm_env.maps import GridMap, load_map


def _compiled(fn):
    """``fn`` through ``torch.compile`` with dynamic sizes and the arm's and map's float
    constants baked in (by default dynamo passes every Python float in as a tensor, which
    costs a conversion per float per call).  Where the compiler cannot run (no C++
    toolchain, say) it warns once and runs ``fn`` eagerly: same results, only slower."""
    compiled = [torch.compile(fn, dynamic=True)]
    specialize_float = torch._dynamo.config.patch(specialize_float=True)  # reused: cheaper

    def call(*args):
        try:
            with specialize_float:
                return compiled[0](*args)
        except torch._dynamo.exc.BackendCompilerFailed as error:
            warnings.warn(
                f"torch.compile of {fn.__name__} failed ({str(error).splitlines()[0]}); "
                "running it eagerly",
                RuntimeWarning,
                stacklevel=2,
            )
            compiled[0] = fn
            return fn(*args)

    return call


def wrap_angle(q: Tensor) -> Tensor:
    """Wrap angles into ``(-π, π]``."""
    return math.pi - torch.remainder(math.pi - q, 2 * math.pi)


@dataclass(frozen=True)
class ArmParams:
    """What defines an arm (the gymnax params shape); :class:`ArmSim` holds the tensors.

    Attributes:
        lengths: segment lengths, base first (cells).
        max_step: the largest joint-angle change of one control step (radians).
        substep_travel: no point of the arm moves farther than this (cells) between two
            collision checks of a step.
        effort_weight: weight of the step's effort in the reward.
    """

    lengths: tuple[float, ...] = (3.0, 3.0, 3.0)
    max_step: float = math.pi / 20
    substep_travel: float = 0.25
    effort_weight: float = 0.1

    @property
    def n_joints(self) -> int:
        return len(self.lengths)

    @property
    def substeps(self) -> int:
        """Sub-steps per control step: a joint ``i`` turning by ``max_step`` moves a point at
        most ``max_step · (lengths beyond joint i)``, so this many equal sub-steps keep every
        point's travel per sub-step within ``substep_travel`` for any action."""
        reach = sum(sum(self.lengths[i:]) for i in range(self.n_joints))
        return max(1, math.ceil(self.max_step * reach / self.substep_travel - 1e-9))


@dataclass
class StepResult:
    """What one control step reports (Table 1.1), every field with the batch's leading shape.

    Attributes:
        q: ``(..., n)`` joint angles after the step, wrapped to ``(-π, π]``.
        points: ``(..., n + 1, 2)`` base, joints and tip.
        blocked: ``(...)`` the arm stopped short at its last collision-free sub-step.
        reached: ``(...)`` the tip lies in the goal cell.
        distance: ``(...)`` smoothed obstacle-aware distance of the tip to the goal (cells).
        effort: ``(...)`` ``Σ |Δq|`` actually executed.
        reward: ``(...)`` ``-(distance + effort_weight · effort)``.
    """

    q: Tensor
    points: Tensor
    blocked: Tensor
    reached: Tensor
    distance: Tensor
    effort: Tensor
    reward: Tensor


class ArmSim:
    r"""An n-segment arm in a grid-world with obstacles, batched over any number of arms.

    Args:
        map: a :class:`~arm_env.maps.GridMap`, a shipped map's name or a map file's path.
        lengths: segment lengths (cells), base first.
        max_step: largest joint-angle increment per control step.
        device, dtype: where and in what precision states live.
        effort_weight: weight of a step's effort in its reward.
        collision: how obstacles are enumerated for the exact segment test (see
            :mod:`arm_env.collision`): ``"auto"``, ``"rectangles"`` or ``"window"``.
        compile: run each round of :meth:`move` through ``torch.compile`` (one fused
            kernel instead of some sixty small ops: several times faster for large batches,
            after about 2 minutes of compilation on 2 cores the first time; PyTorch keeps
            the kernels in its on-disk cache).  The compiled kernel computes the same test,
            with the compiler's own ``sin``/``cos``, which may differ from eager mode's in
            the last bit.

    States ``q`` are ``(..., n)`` relative joint angles (``q1`` from the +x axis, ``q_i``
    relative to segment ``i-1``); goals, where given, are ``(..., 2)`` integer ``(row, col)``
    cells, one per arm (default: the map's goal).

    Example:
        >>> sim = ArmSim("wall")
        >>> q = sim.sample_free(4, generator=torch.Generator().manual_seed(0))
        >>> result = sim.step(q, torch.full_like(q, 0.1))
        >>> result.q.shape, result.blocked.shape
        (torch.Size([4, 3]), torch.Size([4]))
    """

    #: steps of :meth:`move`'s search per round (one compiled kernel, one host sync)
    ROUND_STEPS = 8

    def __init__(
        self,
        map: GridMap | str = "wall",
        lengths: Sequence[float] = (3.0, 3.0, 3.0),
        max_step: float = math.pi / 20,
        device=None,
        dtype: torch.dtype = torch.float32,
        effort_weight: float = 0.1,
        collision: str = "auto",
        compile: bool = False,
    ) -> None:
        lengths = tuple(float(v) for v in lengths)
        if not lengths or any(not (v > 0 and math.isfinite(v)) for v in lengths):
            raise ValueError(f"lengths must be positive and finite, got {lengths}")
        if not (0 < max_step <= math.pi):
            raise ValueError(f"max_step must lie in (0, π], got {max_step}")
        if not dtype.is_floating_point:
            raise TypeError(f"dtype must be a floating-point dtype, got {dtype}")
        self.map = load_map(map) if not isinstance(map, GridMap) else map
        self.params = ArmParams(lengths, float(max_step), effort_weight=float(effort_weight))
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.dtype = dtype
        self.height, self.width = self.map.height, self.map.width
        self.occupancy = self.map.occupancy.to(self.device)
        self.lengths = torch.tensor(lengths, device=self.device, dtype=dtype)
        self.unreachable = float(self.height * self.width)  # beyond any real distance
        self.obstacles = ObstacleIndex(
            self.map.occupancy, max(lengths), collision, self.device, dtype
        )
        self._goal_table: Tensor | None = None
        self._goal_table_corners: Tensor | None = None
        # segment k stays within lengths[0] + … + lengths[k] of the base: no edge limit
        # for a segment that cannot reach the map's edge from any configuration
        self._edge_reachable = [
            sum(lengths[: k + 1]) >= min(self.height, self.width) / 2 for k in range(len(lengths))
        ]
        self.compiled = bool(compile)
        self._round = _compiled(self._sweep_round) if compile else None
        self._start = _compiled(self._sweep_start) if compile else None
        if self.map.goal is not None:
            self.goal = torch.tensor(self.map.goal, device=self.device)
            self.goal_field = bfs_distance(self.occupancy, self.map.goal).to(dtype)
            self._goal_corners = corner_table(self.goal_field)  # for smooth_distance
        else:
            self.goal, self.goal_field, self._goal_corners = None, None, None
        has_goal = self.goal is not None
        self._goal_distance = _compiled(self._map_goal_distance) if compile and has_goal else None

    @property
    def n_joints(self) -> int:
        return self.params.n_joints

    @property
    def max_step(self) -> float:
        return self.params.max_step

    @property
    def substeps(self) -> int:
        return self.params.substeps

    def goal_table(self) -> Tensor:
        """``(H·W, H, W)`` distance fields for every goal cell (built on first use)."""
        if self._goal_table is None:
            cells = self.height * self.width
            if cells > 4096:
                raise ValueError(
                    f"per-arm goals need a distance field per cell; a {self.height}×{self.width}"
                    " map is too large for that table (at most 4096 cells)"
                )
            goals = torch.cartesian_prod(
                torch.arange(self.height, device=self.device),
                torch.arange(self.width, device=self.device),
            )
            self._goal_table = bfs_distance(self.occupancy, goals).to(self.dtype)
        return self._goal_table

    # ------------------------------------------------------------------ checks
    def check_state(self, q: Tensor, name: str = "q") -> Tensor:
        if not isinstance(q, Tensor):
            raise TypeError(f"{name} must be a torch.Tensor, got {type(q).__name__}")
        if not q.is_floating_point():
            raise TypeError(f"{name} must be a floating-point tensor, got dtype {q.dtype}")
        if q.dim() == 0 or q.shape[-1] != self.n_joints:
            raise ValueError(
                f"{name} must have last dimension {self.n_joints} (joints), got shape "
                f"{tuple(q.shape)}"
            )
        if q.device != self.device:
            raise ValueError(f"{name} is on {q.device} but the simulator is on {self.device}")
        return q.to(self.dtype)

    def _goal_index(self, goal: Tensor | None, batch_shape: torch.Size) -> Tensor | None:
        """None for the map's goal, else each arm's index into :meth:`goal_table`."""
        if goal is None:
            if self.goal is None:
                raise ValueError(f"map {self.map.name!r} has no goal; pass goal=(row, col) cells")
            return None
        if not isinstance(goal, Tensor) or goal.is_floating_point() or goal.shape[-1:] != (2,):
            raise ValueError("goal must be an integer tensor of (row, col) cells, shape (..., 2)")
        goal = goal.to(self.device).long()
        goal = goal.expand(*batch_shape, 2)
        return goal[..., 0] * self.width + goal[..., 1]

    # ------------------------------------------------------------------ geometry
    def forward_kinematics(self, q: Tensor) -> Tensor:
        """``(..., n)`` joint angles → ``(..., n + 1, 2)`` points, base first, tip last."""
        q = self.check_state(q)
        return self._points(q)

    def _points(self, q: Tensor) -> Tensor:
        phi = q.cumsum(-1)  # absolute segment angles
        steps = torch.stack([phi.cos(), phi.sin()], -1) * self.lengths[:, None]  # (..., n, 2)
        base = steps.new_zeros(*steps.shape[:-2], 1, 2)
        return torch.cat([base, steps.cumsum(-2)], -2)

    def collides(self, q: Tensor) -> Tensor:
        """``(..., n)`` → ``(...)``: does any segment touch an obstacle cell (closed squares)
        or touch or leave the map edge?  Self-collision is ignored."""
        return self._collides(self._points(self.check_state(q)))

    def _collides(self, points: Tensor) -> Tensor:
        h, w = self.height, self.width
        xs, ys = points[..., 0].contiguous(), points[..., 1].contiguous()
        off_map = (xs.abs() >= w / 2) | (ys.abs() >= h / 2)
        on_obstacle, _ = self.obstacles.segment_tests(
            xs[..., :-1], ys[..., :-1], xs[..., 1:], ys[..., 1:]
        )  # (..., n)
        return off_map.any(-1) | on_obstacle.any(-1)

    # ------------------------------------------------------------------ goal
    def distance(self, q: Tensor, goal: Tensor | None = None) -> Tensor:
        """Smoothed obstacle-aware distance (cells) from the tip to the goal, ``(...)``;
        ``self.unreachable`` (H·W) where the goal cannot be reached."""
        q = self.check_state(q)
        if goal is None and self._goal_distance is not None:  # compiled, for the map's goal
            fresh = q.reshape(-1, self.n_joints).clone()  # a view in would add guards
            if fresh.shape[0] == 1:
                return self._goal_distance(fresh.repeat(2, 1))[:1].reshape(q.shape[:-1])
            return self._goal_distance(fresh).reshape(q.shape[:-1])
        return self._distance(self._points(q)[..., -1, :], goal)

    def _map_goal_distance(self, q: Tensor) -> Tensor:
        return self._distance(self._points(q)[..., -1, :], None)

    def _distance(self, tip: Tensor, goal: Tensor | None) -> Tensor:
        index = self._goal_index(goal, tip.shape[:-1])
        if index is None:
            field, table = self.goal_field, self._goal_corners
        else:
            field = self.goal_table()
            if self._goal_table_corners is None:
                self._goal_table_corners = corner_table(field)
            table = self._goal_table_corners
        value = smooth_distance(field, tip, index, self.unreachable, table)
        return torch.where(torch.isfinite(value), value, self.unreachable)

    def reached(self, q: Tensor, goal: Tensor | None = None) -> Tensor:
        """``(...)``: is the tip inside the goal cell (closed square)?"""
        q = self.check_state(q)
        return self._reached(self._points(q)[..., -1, :], goal)

    def _reached(self, tip: Tensor, goal: Tensor | None) -> Tensor:
        if goal is None:
            if self.goal is None:
                raise ValueError(f"map {self.map.name!r} has no goal; pass goal=(row, col) cells")
            cell = self.goal.expand(*tip.shape[:-1], 2)
        else:
            self._goal_index(goal, tip.shape[:-1])  # validates
            cell = goal.to(self.device).long().expand(*tip.shape[:-1], 2)
        left = cell[..., 1].to(tip.dtype) - self.width / 2
        top = self.height / 2 - cell[..., 0].to(tip.dtype)
        x, y = tip[..., 0], tip[..., 1]
        return (x >= left) & (x <= left + 1) & (y <= top) & (y >= top - 1)

    # ------------------------------------------------------------------ dynamics
    def step(self, q: Tensor, dq: Tensor, goal: Tensor | None = None) -> StepResult:
        """One control step: clip ``dq`` to ``±max_step``, move all joints together in
        :attr:`substeps` equal sub-steps, and stop at the last collision-free one.

        No host synchronisation: the sub-step count is fixed by the arm, not by the data.
        """
        q, dq = self._check_action(q, dq)
        reached_q, blocked = self._sweep(q, dq)
        effort = (reached_q - q).abs().sum(-1)
        new_q = wrap_angle(reached_q)
        points = self._points(new_q)
        tip = points[..., -1, :]
        distance = self._distance(tip, goal)
        reward = -(distance + self.params.effort_weight * effort)
        return StepResult(
            new_q, points, blocked, self._reached(tip, goal), distance, effort, reward
        )

    def blocked(self, q: Tensor, dq: Tensor) -> Tensor:
        """``(...)``: would the step from ``q`` by ``dq`` stop short (the collision rule of
        :meth:`step` alone, for planners)?"""
        return self._sweep(*self._check_action(q, dq))[1]

    def _check_action(self, q: Tensor, dq: Tensor) -> tuple[Tensor, Tensor]:
        q = self.check_state(q)
        dq = self.check_state(dq, "dq")
        if dq.shape != q.shape:
            try:
                q, dq = torch.broadcast_tensors(q, dq)
            except RuntimeError:
                raise ValueError(
                    f"dq of shape {tuple(dq.shape)} does not broadcast with q of shape "
                    f"{tuple(q.shape)}"
                ) from None
        return q, dq.clamp(-self.max_step, self.max_step)

    def _sweep(self, q: Tensor, dq: Tensor) -> tuple[Tensor, Tensor]:
        """The configuration at the last collision-free sub-step and whether it stopped
        short.  The start and every sub-step are checked in groups of sub-steps sized to keep
        the working set near 2^15 arm configurations."""
        count = self.substeps
        fractions = torch.arange(count + 1, device=q.device, dtype=q.dtype) / count
        batch = max(1, q[..., 0].numel())
        group = max(1, (1 << 15) // batch)
        hits = []
        for start in range(0, count + 1, group):  # a fixed number of groups: no loop over arms
            f = fractions[start : start + group]
            candidates = q[..., None, :] + dq[..., None, :] * f[:, None]  # (..., g, n)
            hits.append(self._collides(self._points(candidates)))
        hit = torch.cat(hits, -1)  # (..., count + 1); index 0 is the start
        first_hit = torch.where(hit.any(-1), hit.long().argmax(-1), count + 1)
        last_free = (first_hit - 1).clamp_min(0)  # a colliding start stays where it is
        return q + dq * fractions[last_free][..., None], first_hit <= count

    def move(self, q: Tensor, dq: Tensor, work: int | None = None) -> tuple[Tensor, Tensor]:
        """One continuous motion by ``dq`` of any size (not clipped to ``max_step``), all
        joints starting and stopping together, stopping at the last collision-free sub-step.

        The sub-steps follow the rule of :meth:`step` — equal sub-steps, ``count`` of them,
        with at most ``substep_travel`` of travel for any point — but not every one is
        checked: a free sub-step whose segments are ``c_k`` away from every obstacle and
        the map edge proves free every sub-step near enough that no point of segment ``k``
        moves ``c_k`` (a ball around it, in sub-steps, on both sides).  The search keeps,
        per arm, ``lo`` — every sub-step before it proven free — and ``hi``, the first
        sub-step known to collide; each step of the search checks a few sub-steps from
        ``lo`` on and moves ``lo`` past the balls that join up with it.  The result is
        exactly that of checking every sub-step (tested).  Unlike :meth:`step` this loops in
        rounds until every arm is done (a host synchronisation per round); it is for
        exploration, not for control.

        Compiled, a round is :attr:`ROUND_STEPS` steps in one kernel (eager, one step).
        Each step checks ``k`` sub-steps per arm still moving, spaced so that balls the size
        of the smallest seen join up (consecutive sub-steps near an obstacle), with ``k``
        chosen so that a step checks about ``work`` configurations: many arms moving means
        one sub-step each (the step is compute-bound), few left means up to 64 (it is
        overhead-bound).  ``work`` defaults to 2^10 compiled and 2^14 eager (where each
        step costs some sixty operations): the best of the values tried (2^9 to 2^15) for
        one start and for many at once in ``benchmarks/explore.py``.  Arms that are done
        leave the batch once a quarter of it is done.

        Returns:
            the new ``q`` (wrapped) and ``blocked``, with ``q``'s leading shape.
        """
        q, dq = self.check_state(q), self.check_state(dq, "dq")
        q, dq = torch.broadcast_tensors(q, dq)
        shape, n = q.shape, self.n_joints
        q, dq = q.reshape(-1, n), dq.reshape(-1, n)
        if work is None:
            work = 1 << 10 if self.compiled else 1 << 14
        if isinstance(work, bool) or not isinstance(work, int) or work < 1:
            raise ValueError(f"work must be a positive int, got {work!r}")
        first = max(1, min(64, work // max(1, q.shape[0])))
        # fresh tensors in and out of the (compiled) parts: views would add guards
        motion = torch.cat([q, dq], -1)
        if self.compiled and motion.shape[0] == 1:
            # the compiler specialises a batch of one: run two copies rather than compile
            # every kernel again for it (and below, never leave a single column)
            moved, blocked = self.move(q.repeat(2, 1), dq.repeat(2, 1), work)
            return moved[:1].reshape(shape), blocked[:1].reshape(shape[:-1])
        state = (self._start or self._sweep_start)(motion, first)
        count = state[2 * n].clone()
        exact = 2 / torch.finfo(self.dtype).eps  # integers up to this are exact
        if q.numel() and not bool(count.max() <= exact):
            raise ValueError(
                f"dq is too large: a motion of more than {exact:.0f} sub-steps cannot be "
                f"indexed in {self.dtype}"
            )
        hi = count + 1
        idx = torch.arange(q.shape[0], device=q.device)  # the arms in state's columns
        sweep_round = self._round or self._sweep_round
        while idx.numel():
            k = max(1, min(64, work // idx.numel()))
            state, finished, done = sweep_round(state, k)
            done = int(done)
            # a finished arm's column is left as it is by later rounds, so columns are
            # dropped only once a quarter of them are done: fewer, larger copies.  Every
            # column's hi is written out then; an unfinished one's is overwritten later
            if 4 * done >= idx.numel():
                hi.index_copy_(0, idx, state[3 * n + 2])
                if done == idx.numel():
                    break
                keep = (~finished).nonzero().squeeze(-1)
                if self.compiled and keep.numel() == 1:  # two columns, the same arm
                    keep = keep.repeat(2)
                idx, state = idx[keep], state.index_select(1, keep)
        final, blocked = self._sweep_end(motion, count, hi)  # a few ops: faster eager
        return final.reshape(shape), blocked.reshape(shape[:-1])

    def _sweep_start(self, motion: Tensor, first: int) -> Tensor:
        """The search state of :meth:`move` (see :meth:`_sweep_round`) for motions
        ``motion`` ``(A, 2n)`` (``q`` then ``dq``), the first round checking ``first``
        sub-steps each.  Joint by joint (no scans): one pass under ``torch.compile``."""
        n = self.n_joints
        q, dq = motion[:, :n], motion[:, n:]
        reach = self.lengths.flip(0).cumsum(0).flip(0)  # lengths beyond each joint
        travel = (dq.abs() * reach).sum(-1)  # bound on any point's displacement
        count = torch.ceil(travel / self.params.substep_travel).clamp_min(1)
        # bound on how far segment k's points move per sub-step: segment i turns at
        # ω_i = δ_1 + … + δ_i, so a point of segment k moves at most Σ_{i≤k} L_i |ω_i|
        omega, bound, steps = 0.0, 0.0, []
        for j, length in enumerate(self.params.lengths):
            omega = omega + dq[:, j]
            bound = bound + omega.abs() * length
            steps.append(bound / count)
        rows = [q[:, j] for j in range(n)] + [dq[:, j] for j in range(n)] + [count, *steps]
        lo = torch.zeros_like(count)  # every sub-step before lo is proven free
        hi = count + 1  # the first sub-step known to collide (none yet)
        spacing = torch.ceil(count / first)
        return torch.stack([*rows, lo, hi, spacing])

    def _sweep_end(self, motion: Tensor, count: Tensor, hi: Tensor) -> tuple[Tensor, Tensor]:
        """The configuration at the last free sub-step before ``hi`` (wrapped) ``(A, n)``
        and ``blocked``."""
        n = self.n_joints
        blocked = hi <= count
        done_at = torch.where(blocked, (hi - 1).clamp_min(0), count)  # the last free sub-step
        final = motion[:, :n] + motion[:, n:] * (done_at / count)[:, None]
        return wrap_angle(final), blocked

    def _sweep_round(self, state: Tensor, k: int) -> tuple[Tensor, Tensor, Tensor]:
        """One round of :meth:`move`'s search for arms in columns of ``state`` ``(3n + 4, A)``:
        rows ``q`` (n), ``dq`` (n), ``count``, per-segment step bound (n), ``lo``, ``hi`` and
        the sample spacing.  A round is :attr:`ROUND_STEPS` steps one after the other, each
        checking ``k`` sub-steps ``lo, lo + gap, …`` below ``hi``; returns the updated state,
        which arms are done (a finished arm's column stays as it is) and how many."""
        n = self.n_joints
        q, dq, count = state[:n], state[n : 2 * n], state[2 * n]
        step, lo, hi, gap = (
            state[2 * n + 1 : 3 * n + 1],
            state[3 * n + 1],
            state[3 * n + 2],
            state[-1],
        )
        i = torch.arange(k, device=state.device, dtype=state.dtype)[:, None]
        for _ in range(self.ROUND_STEPS if self.compiled else 1):  # unrolled when compiled
            end = torch.minimum(hi, count + 1)  # candidates: sub-steps lo … end - 1
            s = torch.minimum(lo + i * gap, end - 1)  # (k, A)
            hits, ball = self._probe(q, dq, count, step, s)
            hi = torch.minimum(hi, torch.where(hits, s, math.inf).amin(0))
            # s proves free s - ball + 1 … s + ball - 1.  Samples at most gap apart whose
            # balls all reach half-way to their neighbours (ball ≥ reach) make one run from
            # lo (sample 0 sits there), so lo moves to the end of that run: past the last
            # sample with such a ball before the first without, or past the last sample.
            # Written without reading a neighbour's value, so that it compiles to one pass
            reach = torch.ceil((gap + 1) / 2)
            good = ~hits & (ball >= reach)
            run_end = torch.where(
                i == 0,
                torch.where(hits, lo, lo + ball),  # sample 0 at lo: its own ball
                torch.minimum(lo + (i - 1) * gap, end - 1) + reach,  # past sample i - 1's
            )
            last = torch.where(good & (i == k - 1), s + ball, math.inf)
            lo = torch.minimum(torch.where(good, math.inf, run_end), last).amin(0)
            # the next spacing: balls as small as the smallest seen still join
            smallest = torch.where(hits, math.inf, ball).amin(0)
            gap = torch.minimum((2 * smallest - 1).clamp_min(1), count)
        state = torch.cat([state[: 3 * n + 1], lo[None], hi[None], gap[None]])
        finished = (lo >= hi) | (lo > count)
        return state, finished, finished.sum()

    def _probe(
        self, q: Tensor, dq: Tensor, count: Tensor, step: Tensor, s: Tensor
    ) -> tuple[Tensor, Tensor]:
        """Check sub-steps ``s`` ``(k, A)`` of the motions in columns ``q``, ``dq``, ``step``
        ``(n, A)``, ``count`` ``(A,)``: ``hits`` and, where free, the ball — how many
        sub-steps either way the clearances prove free (at least 1; 0 where it hits).

        Elementwise, one segment at a time, in the operation order of :meth:`_points` and
        :meth:`_collides` (so eager results match :meth:`collides` bit for bit)."""
        h, w = self.height, self.width
        margin = 64 * torch.finfo(self.dtype).eps * max(h, w)
        f = s / count
        zero = torch.zeros_like(f)
        phi, x0, y0 = zero, zero, zero
        edge0 = torch.minimum(w / 2 - x0.abs(), h / 2 - y0.abs())
        hits, room = edge0 <= 0, torch.full_like(f, math.inf)
        for j, length in enumerate(self.params.lengths):
            phi = phi + (q[j] + dq[j] * f)
            x1, y1 = x0 + phi.cos() * length, y0 + phi.sin() * length
            edge1 = torch.minimum(w / 2 - x1.abs(), h / 2 - y1.abs())
            meets, clearance = self.obstacles.segment_tests(x0, y0, x1, y1, clearance=True)
            hits = hits | meets | (edge1 <= 0)
            if self._edge_reachable[j]:
                clearance = torch.minimum(clearance, torch.minimum(edge0, edge1))
            segment_room = (clearance - margin).clamp_min(0) / step[j]
            room = torch.minimum(room, torch.where(step[j] > 0, segment_room, math.inf))
            x0, y0, edge0 = x1, y1, edge1
        return hits, torch.where(hits, 0.0, torch.ceil(room).clamp_min(1))

    def sample_free(
        self,
        n: int,
        generator: torch.Generator | None = None,
        outside_goal: bool = False,
        goal: Tensor | None = None,
    ) -> Tensor:
        """``(n, joints)`` states drawn uniformly from the collision-free configurations
        (rejection sampling), optionally with the tip outside the goal cell."""
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise ValueError(f"n must be a non-negative int, got {n!r}")
        kept, total, tries = [], 0, 0
        while total < n:
            tries += 1
            if tries > 1000:
                raise RuntimeError("could not find collision-free states (is the map full?)")
            batch = max(2 * (n - total), 64)
            q = torch.rand(batch, self.n_joints, generator=generator, dtype=self.dtype) * 2 - 1
            q = wrap_angle(q.to(self.device) * math.pi)
            points = self._points(q)
            ok = ~self._collides(points)
            if outside_goal:
                ok &= ~self._reached(points[..., -1, :], None if goal is None else goal)
            q = q[ok]
            kept.append(q)
            total += q.shape[0]
        return torch.cat(kept)[:n]

    def __repr__(self) -> str:
        return (
            f"ArmSim(map={self.map.name!r}, {self.height}×{self.width}, lengths="
            f"{self.params.lengths}, max_step={self.max_step:.4f}, substeps={self.substeps}, "
            f"device={self.device})"
        )
