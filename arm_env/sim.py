"""The batched arm simulator (SPEC §5, thesis chapter 4, Table 1.1).

An n-segment planar arm, its base at the origin of a grid-world, moves by joint-angle
increments under Aristotelian dynamics (§4.2.3: no momentum, all joints start and stop
together).  Every function takes states with any leading batch shape and runs as a handful
of tensor operations: no Python loop over arms and no host synchronisation inside
:meth:`ArmSim.step`, on CPU or CUDA.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import Tensor

from arm_env.collision import ObstacleIndex, Segments, _first_order_room, _parabola_room
from arm_env.distance import bfs_distance, corner_table, smooth_distance
from arm_env.maps import GridMap, load_map
from torchfuzzy.records import TensorRecord


def wrap_angle(q: Tensor) -> Tensor:
    """Wrap angles into ``(-π, π]``."""
    return math.pi - torch.remainder(math.pi - q, 2 * math.pi)


@dataclass(frozen=True)
class ArmParams:
    """What defines an arm (the gymnax params shape); :class:`ArmSim` holds the tensors.

    Attributes:
        lengths: segment lengths, base first (cells).
        max_step: the largest joint-angle change of one control step (radians).
        effort_weight: weight of the step's effort in the reward.
        contact_tolerance: a motion stops at its first contact: the first configuration
            found along it within this distance (cells) of an obstacle or the map edge and
            not moving away (see :meth:`ArmSim.advance`).  It never comes closer than half
            of it.
    """

    lengths: tuple[float, ...] = (3.0, 3.0, 3.0)
    max_step: float = math.pi / 20
    effort_weight: float = 0.1
    contact_tolerance: float = 1e-3

    @property
    def n_joints(self) -> int:
        return len(self.lengths)


@dataclass
class StepResult(TensorRecord):
    """What one control step reports (Table 1.1), every field with the batch's leading shape.

    Attributes:
        q: ``(..., n)`` joint angles after the step, wrapped to ``(-π, π]``.
        points: ``(..., n + 1, 2)`` base, joints and tip.
        blocked: ``(...)`` the arm stopped short at a contact (or did not move: a colliding
            start, a non-finite state or action).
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


class _Advance(NamedTuple):
    """The state of continuous collision (:meth:`ArmSim._advance`), one arm per column.

    ``q`` ``(n, A)`` the start of the current step, ``dq`` the step; ``t``, ``room`` and
    ``nearest`` ``(A,)`` the last measurement (motion parameter, room, clearance);
    ``left`` steps after this one in the current action; ``phase`` (0: measure the step's
    start, 1: advancing, 2: done, 4: the action stopped, to be recorded); ``blocked`` (the
    current action stopped short); ``ahead`` (the motion parameter up to which the arm is
    proven to stay beyond the coasting floor); ``action`` (its index).  ``pieces``
    ``(M, n, A)`` and ``counts`` ``(M, A)`` every action's step and number of steps;
    ``ends`` ``(M, n, A)`` and ``stops`` ``(M, A)`` the results of the actions done."""

    q: Tensor
    dq: Tensor
    t: Tensor
    room: Tensor
    nearest: Tensor
    left: Tensor
    phase: Tensor
    blocked: Tensor
    ahead: Tensor
    action: Tensor
    pieces: Tensor
    counts: Tensor
    ends: Tensor
    stops: Tensor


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
        contact_tolerance: see :class:`ArmParams` (cells).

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

    def __init__(
        self,
        map: GridMap | str = "wall",
        lengths: Sequence[float] = (3.0, 3.0, 3.0),
        max_step: float = math.pi / 20,
        device=None,
        dtype: torch.dtype = torch.float32,
        effort_weight: float = 0.1,
        collision: str = "auto",
        contact_tolerance: float = 1e-3,
    ) -> None:
        lengths = tuple(float(v) for v in lengths)
        if not lengths or any(not (v > 0 and math.isfinite(v)) for v in lengths):
            raise ValueError(f"lengths must be positive and finite, got {lengths}")
        if not (0 < max_step <= math.pi):
            raise ValueError(f"max_step must lie in (0, π], got {max_step}")
        if not dtype.is_floating_point:
            raise TypeError(f"dtype must be a floating-point dtype, got {dtype}")
        self.map = load_map(map) if not isinstance(map, GridMap) else map
        # clearances are measured less this margin, far above the rounding error of a point
        # (a few ulps of the map's size) and far below the contact tolerance
        self.margin = 16 * torch.finfo(dtype).eps * max(self.map.height, self.map.width)
        if not (4 * self.margin <= contact_tolerance <= 0.1):
            raise ValueError(
                f"contact_tolerance must lie in [{4 * self.margin:.2g}, 0.1] cells for {dtype} on "
                f"this map (well above rounding, well below a cell), got {contact_tolerance}"
            )
        self.params = ArmParams(
            lengths, float(max_step), float(effort_weight), float(contact_tolerance)
        )
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.dtype = dtype
        self.height, self.width = self.map.height, self.map.width
        self.occupancy = self.map.occupancy.to(self.device)
        self.lengths = torch.tensor(lengths, device=self.device, dtype=dtype)
        self.unreachable = float(self.height * self.width)  # beyond any real distance
        self.obstacles = ObstacleIndex(
            self.map.occupancy, max(lengths), collision, self.device, dtype
        )
        # the floors of continuous collision: contact and coasting (see advance)
        self._floors = torch.tensor(
            [contact_tolerance / 2, self.COAST * contact_tolerance], device=self.device, dtype=dtype
        )
        self._goal_table: Tensor | None = None
        self._goal_table_corners: Tensor | None = None
        # joint j stays within lengths[0] + … + lengths[j] of the base
        self._edge_reachable = torch.tensor(
            [
                sum(lengths[: j + 1]) > min(self.height, self.width) / 2 - self.EDGE_CLEAR
                for j in range(len(lengths))
            ],
            device=self.device,
        )
        if self.map.goal is not None:
            self.goal = torch.tensor(self.map.goal, device=self.device)
            self.goal_field = bfs_distance(self.occupancy, self.map.goal).to(dtype)
            self._goal_corners = corner_table(self.goal_field)  # for smooth_distance
        else:
            self.goal, self.goal_field, self._goal_corners = None, None, None

    @property
    def n_joints(self) -> int:
        return self.params.n_joints

    @property
    def max_step(self) -> float:
        return self.params.max_step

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
        on_obstacle = self.obstacles.segment_tests(
            xs[..., :-1], ys[..., :-1], xs[..., 1:], ys[..., 1:]
        )  # (..., n)
        return off_map.any(-1) | on_obstacle.any(-1)

    def clearance(self, q: Tensor) -> Tensor:
        """``(..., n)`` → ``(...)``: the arm's distance (cells) to the nearest obstacle or
        the map edge, less the rounding margin of continuous collision: at most 0 for a
        configuration that touches an obstacle or lies within rounding error of one (such
        an arm cannot move).  The window collision method caps it at one cell."""
        q = self.check_state(q)
        flat = q.reshape(-1, self.n_joints).T.contiguous()
        return self._measure(flat, torch.zeros_like(flat))[1].reshape(q.shape[:-1])

    # ------------------------------------------------------------------ goal
    def distance(self, q: Tensor, goal: Tensor | None = None) -> Tensor:
        """Smoothed obstacle-aware distance (cells) from the tip to the goal, ``(...)``;
        ``self.unreachable`` (H·W) where the goal cannot be reached."""
        q = self.check_state(q)
        return self._distance(self._points(q)[..., -1, :], goal)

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
        """One control step: clip ``dq`` to ``±max_step`` and move all joints together
        along the straight line from ``q`` to ``q + dq`` until the first contact (see
        :meth:`advance`).  A non-finite ``q`` or ``dq`` leaves the arm where it is,
        ``blocked``: a controller's NaN never spreads into the batch."""
        q, dq = self._check_action(q, dq)
        end, blocked = self._advance(q, dq[..., None, :])
        end, blocked = end[..., 0, :], blocked[..., 0]
        effort = (end - q).abs().sum(-1)
        effort = torch.where(torch.isfinite(effort), effort, 0.0)
        new_q = wrap_angle(end)
        points = self._points(new_q)
        tip = points[..., -1, :]
        distance = self._distance(tip, goal)
        reward = -(distance + self.params.effort_weight * effort)
        return StepResult(
            q=new_q,
            points=points,
            blocked=blocked,
            reached=self._reached(tip, goal),
            distance=distance,
            effort=effort,
            reward=reward,
        )

    def blocked(self, q: Tensor, dq: Tensor) -> Tensor:
        """``(...)``: would the step from ``q`` by ``dq`` stop short (the collision rule of
        :meth:`step` alone, for planners)?"""
        q, dq = self._check_action(q, dq)
        return self._advance(q, dq[..., None, :])[1][..., 0]

    def control_steps(self, dq: Tensor) -> tuple[Tensor, Tensor]:
        """How a motion ``dq`` of any size is executed: ``k = ⌈max_j |dq_j| / max_step⌉``
        equal control steps (at least one) of ``dq / k`` each (clipped to ``±max_step``
        against rounding).  Returns ``k`` ``(...)`` as a float tensor and the step
        ``(..., n)``; :func:`arm_env.motion.execute` and :func:`arm_env.explore.fracture`
        both cut motions this way."""
        dq = self.check_state(dq, "dq")
        count = torch.ceil(dq.abs().amax(-1) / self.max_step * (1 - 1e-6)).clamp_min(1)
        count = torch.where(torch.isfinite(count), count, 1.0)
        return count, (dq / count[..., None]).clamp(-self.max_step, self.max_step)

    def _motion(self, q: Tensor, dq: Tensor) -> tuple[Tensor, Tensor]:
        """Checked states and motions, broadcast against each other."""
        q, dq = self.check_state(q), self.check_state(dq, "dq")
        if dq.shape != q.shape:
            try:
                q, dq = torch.broadcast_tensors(q, dq)
            except RuntimeError:
                raise ValueError(
                    f"dq of shape {tuple(dq.shape)} does not broadcast with q of shape "
                    f"{tuple(q.shape)}"
                ) from None
        return q, dq

    def _check_action(self, q: Tensor, dq: Tensor) -> tuple[Tensor, Tensor]:
        q, dq = self._motion(q, dq)
        # clipped, but a non-finite command stays non-finite: the arm will not move
        return q, torch.where(torch.isfinite(dq), dq.clamp(-self.max_step, self.max_step), dq)

    def advance(self, q: Tensor, dq: Tensor) -> tuple[Tensor, Tensor]:
        """Continuous collision along one straight joint-space motion (SPEC §5): the arm
        moves from ``q`` towards ``q + dq`` (``dq`` not clipped) and stops at its first
        contact.  Returns the configuration where it stops (not wrapped) and ``blocked``.

        Conservative advancement: at a configuration ``q + t·dq`` the arm measures, for
        every segment and obstacle, how far ``t`` may grow before the segment could come
        within ``floor = tolerance / 2`` of the obstacle (:meth:`ObstacleIndex.clearance`:
        the larger of a first-order bound from the segment's speed and a second-order one
        from a separating line), jumps there and measures again.  With ``tolerance`` the
        simulator's :attr:`ArmParams.contact_tolerance`:

        - the arm never comes closer than ``floor`` to an obstacle or the map edge (nor,
          where it starts closer, closer than it starts), so no motion passes through one
          at any resolution;
        - it stops, ``blocked``, at the first measured configuration within ``tolerance``
          of an obstacle (a contact); from a start within ``tolerance`` it moves only
          while each measurement finds it farther away (by more than ``tolerance / 64``):
          an arm resting against a wall can leave it but not push into or slide along it;
        - a start that touches an obstacle (or lies within rounding of one) cannot move.

        A motion of several control steps (:func:`arm_env.motion.execute`) skips, without a
        measurement, every whole step that a measurement has proven to stay beyond :attr:`COAST`
        tolerances of everything (such a step cannot meet a contact, so it ends where it is
        aimed, as :meth:`step` ends it), and a step that stopped where it began ends the
        motion (every later step would repeat it).

        The number of measurements is data-dependent (one or two far from obstacles, a
        few when closing in on a contact), so the batch is advanced in rounds of
        :attr:`ROUND` measurements with one host synchronisation per round; arms that are
        done leave the batch.
        """
        q, dq = self._motion(q, dq)
        end, blocked = self._advance(q, dq[..., None, :])
        return end[..., 0, :], blocked[..., 0]

    #: measurements per round of :meth:`advance` between host synchronisations
    ROUND = 2
    #: the coasting floor, in contact tolerances: a motion proven to stay this far from
    #: everything cannot meet a contact and is not measured (see :meth:`_advance_iteration`)
    COAST = 2.0
    #: a guard that is never reached: the measurements of a motion are finite (see
    #: :meth:`_advance_iteration`)
    MAX_ROUNDS = 1 << 22

    def _advance(self, q: Tensor, dq: Tensor, count: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Actions one after another from ``q`` ``(..., n)``: action ``m`` is ``count[..., m]``
        (default 1) consecutive steps by ``dq[..., m, :]`` ``(..., M, n)``, each as
        :meth:`advance`, the next from where the last stopped, wrapped.  Returns the end
        configuration of every action ``(..., M, n)`` (not wrapped) and whether any of its
        steps stopped short ``(..., M)``.

        All actions of all arms advance in one loop (an arm goes on to its next action as
        soon as it ends one), so a batch pays the few last measurements of its slowest arm
        once, not once per action."""
        shape, n = dq.shape, self.n_joints
        if count is None:
            count = torch.ones(shape[:-1], device=self.device, dtype=self.dtype)
        pieces = dq.reshape(-1, *shape[-2:]).permute(1, 2, 0)  # (M, n, A)
        state = self._advance_start(q.reshape(-1, n).T, pieces, count.reshape(-1, shape[-2]).T)
        final = state
        idx = torch.arange(pieces.shape[-1], device=self.device)  # arms in state's columns
        rounds = 0
        while idx.numel():
            state = self._advance_round(state)
            done = state.phase == 2
            if bool(done.any()):
                final = _Advance(*(f.index_copy(-1, idx, g) for f, g in zip(final, state)))
                keep = (~done).nonzero().squeeze(-1)
                idx = idx[keep]
                state = _Advance(*(f.index_select(-1, keep) for f in state))
            rounds += 1
            if rounds > self.MAX_ROUNDS:
                raise RuntimeError("continuous collision did not converge (please report)")
        ends = final.ends.permute(2, 0, 1).reshape(shape)
        return ends, final.stops.T.bool().reshape(shape[:-1])

    def _advance_start(self, q: Tensor, pieces: Tensor, counts: Tensor) -> _Advance:
        """The state of :meth:`_advance` (see :class:`_Advance`) before its first action."""
        zero = torch.zeros_like(q[0])
        state = _Advance(
            q, pieces[0], zero, zero, zero, counts[0] - 1, zero, zero, zero, zero,
            pieces, counts, torch.zeros_like(pieces), torch.zeros_like(counts),
        )  # fmt: skip
        return self._begin_action(state, torch.ones_like(zero, dtype=torch.bool))

    def _begin_action(self, s: _Advance, mask: Tensor) -> _Advance:
        """Where ``mask``: the current action begins from ``s.q``, to be measured first.  A
        non-finite step becomes no motion, blocked (a controller's NaN never spreads); a
        non-finite start is stuck where it is, blocked, at its first measurement."""
        bad = mask & ~torch.isfinite(s.dq).all(0)  # a non-finite start is stuck anyway
        zero = torch.zeros_like(s.t)
        return s._replace(
            dq=torch.where(bad, 0.0, s.dq),
            t=torch.where(mask, zero, s.t),
            ahead=torch.where(mask, zero, s.ahead),
            blocked=torch.where(mask, bad.to(zero), s.blocked),
            phase=torch.where(mask, zero, s.phase),
        )

    def _finish_action(self, s: _Advance, mask: Tensor) -> _Advance:
        """Where ``mask``: record the current action's end (``q + dq·t``) and whether it was
        blocked; begin the next action from there (wrapped), or be done."""
        m = s.action.long()
        end = s.q + s.dq * s.t
        slot = mask & (torch.arange(s.stops.shape[0], device=m.device)[:, None] == m)  # (M, A)
        s = s._replace(
            ends=torch.where(slot[:, None], end, s.ends),
            stops=torch.where(slot, s.blocked, s.stops),
        )
        nxt = mask & (m + 1 < s.stops.shape[0])
        m = (m + 1).clamp_max(s.stops.shape[0] - 1)
        piece = s.pieces.gather(0, m.expand(1, *s.q.shape))[0]
        s = s._replace(
            q=torch.where(nxt, wrap_angle(end), s.q),
            dq=torch.where(nxt, piece, s.dq),
            left=torch.where(nxt, s.counts.gather(0, m[None])[0] - 1, s.left),
            action=torch.where(nxt, m.to(s.action), s.action),
            phase=torch.where(mask & ~nxt, 2.0, s.phase),
        )
        return self._begin_action(s, nxt)

    def _advance_round(self, state: _Advance) -> _Advance:
        """:attr:`ROUND` measurements."""
        for _ in range(self.ROUND):
            state = self._advance_iteration(state)
        return state

    def _advance_iteration(self, s: _Advance) -> _Advance:
        """One measurement for every arm (see :class:`_Advance`).

        Finitely many per step: an advancing arm more than ``tolerance`` from every
        obstacle has room of at least ``tolerance / (2 b)`` (``b`` its speed bound), and
        one within ``tolerance`` goes on only while it gains ``tolerance / 64`` per
        measurement."""
        tolerance = self.params.contact_tolerance
        q, dq, t, room, nearest, left, phase, blocked, ahead = s[:9]
        # a step whose room reaches its end is done without another measurement; the
        # next step, if any, starts there and is measured now
        ends = (phase == 1) & (t + room >= 1)
        more = ends & (left > 0)
        q = torch.where(more, wrap_angle(q + dq), q)  # = q + dq · t at t = 1, as step ends
        left, ahead = left - more.to(left), ahead - more.to(ahead)
        # coasting: a whole step proven to stay beyond the coasting floor (farther than
        # the tolerance from everything) ends where it is aimed, unblocked, whatever it
        # would measure on the way — it is skipped without a measurement
        coast = more & (ahead >= 1) & (left > 0)
        while bool(coast.any()):
            q = torch.where(coast, wrap_angle(q + dq), q)
            left, ahead = left - coast.to(left), ahead - coast.to(ahead)
            coast &= (ahead >= 1) & (left > 0)
        last = more & (ahead >= 1) & (left == 0)  # the last step, proven clear to its end
        ends, more = ends & ~more | last, more & ~last
        t = torch.where(more, 0.0, torch.where(ends, 1.0, t))
        phase = torch.where(more, 0.0, phase)
        # actions that end here or stopped at the last measurement: the next one begins
        finish = ends | (phase == 4)
        s = self._finish_action(s._replace(q=q, t=t, left=left, phase=phase, ahead=ahead), finish)
        q, dq, t, room, nearest, left, phase, blocked, ahead = s[:9]
        init, moving = phase == 0, phase == 1
        t_try = torch.where(moving, t + room, 0.0)
        hits, near_new, (room_new, coast_new) = self._measure(q + dq * t_try, dq)
        # a start that touches (or is within rounding of) an obstacle cannot move
        stuck = init & (hits | ~(near_new > 0))
        begin = init & ~stuck
        in_zone, was_in_zone = near_new <= tolerance, nearest <= tolerance
        gains = near_new > nearest + tolerance / 64
        lost = hits | ~torch.isfinite(near_new)  # never: the room is proven (a safeguard)
        back = moving & (lost | (in_zone & was_in_zone & ~gains))  # stays where it was
        arrive = moving & ~back & in_zone & ~was_in_zone  # the first contact: stops there
        accept = begin | (moving & ~back)
        t = torch.where(accept, t_try, t)
        room = torch.where(accept, room_new, room)
        nearest = torch.where(accept, near_new, nearest)
        ahead = torch.where(accept, torch.maximum(ahead, t_try + coast_new), ahead)
        stopped = stuck | back | arrive
        # a step stopped where it began starts the next one from the same configuration,
        # which then stops there too, and so on: the action's remaining steps are done
        again = stopped & (t == 0) & ((wrap_angle(q) == q) | ~torch.isfinite(q)).all(0)
        left = torch.where(again, 0.0, left)
        more = stopped & (left > 0)  # the next step starts where this one stopped
        q = torch.where(more, wrap_angle(q + dq * t), q)
        t, ahead = torch.where(more, 0.0, t), torch.where(more, 0.0, ahead)
        left = left - more.to(left)
        phase = torch.where(begin, 1.0, phase)
        phase = torch.where(more, 0.0, torch.where(stopped, 4.0, phase))  # 4: to finish
        blocked = torch.where(stopped, 1.0, blocked)
        return s._replace(
            q=q, t=t, room=room, nearest=nearest, left=left, phase=phase, blocked=blocked,
            ahead=ahead,
        )  # fmt: skip

    #: joints this far (cells) or farther from the map edge in every configuration leave
    #: the edge out of the clearance
    EDGE_CLEAR = 0.1

    def _measure(self, q: Tensor, dq: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Configurations in columns ``q`` ``(n, A)`` moving by ``dq`` per unit of the
        motion parameter → ``hits`` ``(A,)`` (the exact test of :meth:`collides`), the
        clearance to the obstacles and the map edge less a rounding margin, and the rooms
        ``(2, A)`` (see :meth:`advance`) to the contact floor and to the coasting floor.

        All segments (and, in :meth:`ObstacleIndex.clearance`, all obstacle boxes) are
        measured by one broadcast expression: a measurement is a fixed number of tensor
        operations whatever the arm and the map, which is what it costs for the few arms
        left in the last rounds of a motion."""
        h, w, margin, floors = self.height, self.width, self.margin, self._floors
        lengths = self.lengths[:, None]  # (n, 1)
        phi, omega = q.cumsum(0), dq.cumsum(0)  # (n, A) absolute angles and turn rates
        cos, sin = phi.cos(), phi.sin()
        turn = omega * lengths  # each segment's far end about its near end
        start = torch.zeros_like(q[:1])
        inf = torch.full_like(start, math.inf)

        def chain(step: Tensor) -> Tensor:  # (n, A) per segment → (n + 1, A) per point
            return torch.cat([start, step.cumsum(0)])

        # base, joints and tip: positions, velocities, acceleration bounds (n + 1, A)
        x, y = chain(cos * lengths), chain(sin * lengths)
        vx, vy = chain(-sin * turn), chain(cos * turn)
        acc = chain(turn.abs() * omega.abs())
        speed = turn.abs().cumsum(0)  # (n, A) bounds the speed of every point of a segment
        # the map's inside is convex: a segment leaves it only at an end; the base never
        # does, nor a joint that cannot come within EDGE_CLEAR of the edge
        px, py, reach = x[1:], y[1:], self._edge_reachable[:, None]
        edge = torch.where(reach, torch.minimum(w / 2 - px.abs(), h / 2 - py.abs()), math.inf)
        hits = (edge <= 0).any(0)
        sides = torch.stack(
            [w / 2 - margin - px, w / 2 - margin + px, h / 2 - margin - py, h / 2 - margin + py]
        )
        rates = torch.stack([-vx[1:], vx[1:], -vy[1:], vy[1:]])  # (4, n, A)
        edge = torch.minimum(torch.cat([inf, edge[:-1]]), edge)  # (n, A) per segment
        segments = Segments(
            x[:-1], y[:-1], x[1:], y[1:], vx[:-1], vy[:-1], vx[1:], vy[1:], acc[:-1], acc[1:], speed
        )
        meets, distance, box_rooms = self.obstacles.clearance(segments, floors, margin)
        hits = hits | meets.any(0)
        nearest = (torch.minimum(distance, edge) - margin).amin(0)
        floor = floors.view(-1, 1, 1, 1)  # (F, 1, 1, 1) against (4, n, A)
        point_room = _parabola_room(sides - floor, rates, acc[1:]).amin(1)  # (F, n, A)
        point_room = torch.where(reach, point_room, math.inf)
        line_room = torch.minimum(
            torch.cat([inf.expand_as(point_room[:, :1]), point_room[:, :-1]], 1), point_room
        )
        edge_room = torch.maximum(_first_order_room(edge - margin - floor[:, 0], speed), line_room)
        return hits, nearest, torch.minimum(box_rooms, edge_room).amin(1)  # rooms (F, A)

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
        kept, total, tries = [self.lengths.new_zeros(0, self.n_joints)], 0, 0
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
            f"{self.params.lengths}, max_step={self.max_step:.4f}, "
            f"device={self.device})"
        )
