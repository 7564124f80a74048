"""Continuous collision of the arm (thesis §4.2.3): the engine behind
:meth:`ArmSim.step <arm_env.world.sim.ArmSim.step>`, :func:`arm_env.world.motion.execute` and every
feasibility check.

A motion is a straight line in joint space; the arm moves along it until its first contact
with an obstacle or the map edge and stops there.  The rule is conservative advancement
(:meth:`ContinuousCollision.advance`): at a configuration the arm *measures* how far the
motion parameter may grow before any of its segments could come within a floor of an
obstacle, jumps there, and measures again.  One public entry point,
:meth:`ContinuousCollision.advance`, runs a batch of arms, each through a sequence of
actions of several control steps; :meth:`ContinuousCollision.measure` is one measurement
(the clearance of static configurations).

Two backends give the same results (tested against each other):

- ``"eager"``: torch tensor operations, every arm of the batch in the columns of one state
  (:class:`_Advance`), advanced in rounds of :attr:`ROUND` measurements with one host
  synchronisation per round; arms that are done leave the batch.  Runs on any device, and
  is the reference the compiled backend is tested against.
- ``"compiled"``: the whole per-arm loop — every measurement, jump, coast and action of one
  arm — in one `numba <https://numba.pydata.org>`_ kernel (:mod:`arm_env.world._ccd_kernel`), arms
  in parallel on torch's intra-op threads, no host synchronisation at all.  CPU tensors,
  float64 arithmetic whatever the simulator's dtype (ends are rounded to it).

Why numba: the cost of the eager backend is not its arithmetic (a measurement is a few
thousand flops) but the ~400 tensor operations of a measurement round and the host
synchronisation after each round; a kernel that keeps one arm's loop in registers removes
both.  Numba compiles the kernel from Python source that mirrors the eager expressions line
for line (so the two are easy to compare and keep equal), installs from PyPI as a wheel
with no compiler on the machine, shares the CPU tensors' memory through NumPy without a
copy, and caches the compiled machine code on disk (``cache=True``): the first call of a
fresh install compiles for a few seconds, later processes load it in well under one.  A
C++ operator (``torch.utils.cpp_extension``) would need a compiler and ~a minute of build
on every fresh machine; Triton and numba-cuda cover only GPUs.  On CUDA tensors the eager
backend runs (``auto``), with its one synchronisation per round and none per arm.

``backend="auto"`` picks ``compiled`` on the CPU where numba imports (it is a dependency
of the project) and ``eager`` elsewhere; where the kernel cannot be built or loaded,
``auto`` falls back to ``eager`` with one warning.

The one op torch code calls is :meth:`ContinuousCollision.advance` (and the fused step
behind :meth:`ArmSim.step <arm_env.world.sim.ArmSim.step>`), a method rather than a
``torch.library`` operator: an operator's dispatch would add tens of microseconds to a call
that takes about 80 for 64 arms, and nothing here traces through the simulator
(``torch.compile``, autograd) — collision is not differentiable.
"""

from __future__ import annotations

import math
import warnings
from enum import IntEnum
from typing import NamedTuple

import torch
from torch import Tensor

from arm_env.world.collision import ObstacleIndex, Segments, _first_order_room, _parabola_room

#: the backends of :class:`ContinuousCollision` (``auto`` resolves to one of the others)
BACKENDS = ("auto", "eager", "compiled")

#: measurements per round of the eager backend between host synchronisations
ROUND = 2
#: the coasting floor, in contact tolerances: a motion proven to stay this far from
#: everything cannot meet a contact and is not measured (see :meth:`ContinuousCollision.advance`)
COAST = 2.0
#: a guard that is never reached: the measurements of a motion are finite
MAX_ROUNDS = 1 << 22
#: joints this far (cells) or farther from the map edge in every configuration leave
#: the edge out of the clearance
EDGE_CLEAR = 0.1


def wrap_angle(q: Tensor) -> Tensor:
    """Wrap angles into ``(-π, π]``."""
    return math.pi - torch.remainder(math.pi - q, 2 * math.pi)


class Phase(IntEnum):
    """Where one arm stands in the eager backend's loop (:class:`_Advance`)."""

    #: the current step begins: its start is measured next
    START = 0
    #: the arm advances along the current step, measuring as it goes
    ADVANCING = 1
    #: every action is done
    DONE = 2
    #: the current action stopped (a contact, a colliding start): recorded next
    STOPPED = 4


class _Advance(NamedTuple):
    """The state of the eager backend, one arm per column.

    ``q`` ``(n, A)`` the start of the current step, ``dq`` the step; ``t``, ``room`` and
    ``nearest`` ``(A,)`` the last measurement (motion parameter, room, clearance);
    ``left`` steps after this one in the current action; ``phase`` (:class:`Phase`);
    ``blocked`` (the current action stopped short); ``ahead`` (the motion parameter up to
    which the arm is proven to stay beyond the coasting floor); ``action`` (its index).
    ``pieces`` ``(M, n, A)`` and ``counts`` ``(M, A)`` every action's step and number of
    steps; ``ends`` ``(M, n, A)`` and ``stops`` ``(M, A)`` the results of the actions done."""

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


class ContinuousCollision:
    r"""Continuous collision of an n-segment arm among a map's obstacles (see the module
    docstring), batched over arms.

    Args:
        lengths: ``(n,)`` segment lengths (cells), base first.
        height, width: the map's size (cells); the base sits at its centre.
        obstacles: the map's :class:`~arm_env.world.collision.ObstacleIndex`.
        tolerance: the contact tolerance (cells, see :meth:`advance`).
        margin: clearances are measured less this rounding margin (cells).
        backend: ``"auto"``, ``"eager"`` or ``"compiled"`` (see the module docstring).

    Attributes:
        backend: the backend that runs, ``"eager"`` or ``"compiled"``.
        compiled: the compiled backend's kernels
            (:class:`arm_env.world._ccd_kernel.CompiledCollision`), ``None`` on the eager one.
    """

    #: the measurements an arm may take before it is reported as not converging (a guard
    #: that is never reached), shared with the compiled backend
    max_measurements = ROUND * MAX_ROUNDS

    def __init__(
        self,
        lengths: Tensor,
        height: int,
        width: int,
        obstacles: ObstacleIndex,
        tolerance: float,
        margin: float,
        backend: str = "auto",
    ) -> None:
        if backend not in BACKENDS:
            raise ValueError(f"unknown simulator backend {backend!r}; valid: {BACKENDS}")
        self.lengths, self.height, self.width = lengths, height, width
        self.device, self.dtype = lengths.device, lengths.dtype
        self.obstacles, self.tolerance, self.margin = obstacles, float(tolerance), float(margin)
        self.n_joints = lengths.shape[0]
        # the floors of continuous collision: contact and coasting (see advance)
        self.floors = torch.tensor(
            [tolerance / 2, COAST * tolerance], device=self.device, dtype=self.dtype
        )
        # joint j stays within lengths[0] + … + lengths[j] of the base
        reach = lengths.detach().cpu().double().cumsum(0)
        self.edge_reachable = (reach > min(height, width) / 2 - EDGE_CLEAR).to(self.device)
        self.compiled = None
        self.backend = self._resolve(backend)

    def _resolve(self, backend: str) -> str:
        if backend == "eager":
            return "eager"
        if self.device.type != "cpu":
            if backend == "compiled":
                raise ValueError(
                    f"the compiled simulator backend runs on CPU tensors, not {self.device}; "
                    "use backend='eager' (or 'auto') there"
                )
            return "eager"
        try:
            from arm_env.world._ccd_kernel import CompiledCollision

            self.compiled = CompiledCollision(self)
        except Exception as error:  # numba missing, or the kernel does not build or load
            if backend == "compiled":
                raise RuntimeError(
                    f"the compiled simulator backend is unavailable: {error}"
                ) from error
            warnings.warn(
                f"the compiled simulator backend is unavailable ({type(error).__name__}: "
                f"{error}); continuous collision runs on the eager backend (slower)",
                RuntimeWarning,
                stacklevel=4,
            )
            return "eager"
        return "compiled"

    # ------------------------------------------------------------------ entry points
    def advance(
        self, q: Tensor, steps: Tensor, counts: Tensor | None = None
    ) -> tuple[Tensor, Tensor]:
        """Actions one after another from ``q`` ``(..., n)``: action ``m`` is
        ``counts[..., m]`` (default 1) consecutive steps by ``steps[..., m, :]``
        ``(..., M, n)``, the next from where the last stopped, wrapped.  Returns the end
        configuration of every action ``(..., M, n)`` (not wrapped) and whether any of its
        steps stopped short ``(..., M)``.  Shapes, dtypes and devices are the caller's to
        check (:class:`~arm_env.world.sim.ArmSim` does).

        One step from ``q`` by ``dq`` moves along ``q + t·dq``, ``t ∈ [0, 1]``, by
        conservative advancement: at a configuration the arm measures, for every segment
        and obstacle, how far ``t`` may grow before the segment could come within
        ``floor = tolerance / 2`` of the obstacle (:meth:`ObstacleIndex.clearance`: the
        larger of a first-order bound from the segment's speed and a second-order one from
        a separating line), jumps there and measures again.  So:

        - the arm never comes closer than ``floor`` to an obstacle or the map edge (nor,
          where it starts closer, closer than it starts), so no motion passes through one
          at any resolution;
        - it stops, ``blocked``, at the first measured configuration within ``tolerance``
          of an obstacle (a contact); from a start within ``tolerance`` it moves only
          while each measurement finds it farther away (by more than ``tolerance / 64``):
          an arm resting against a wall can leave it but not push into or slide along it;
        - a start that touches an obstacle (or lies within rounding of one) cannot move;
        - a non-finite step is no motion, blocked; a non-finite start stays, blocked.

        Several steps skip, without a measurement, every whole step that a measurement has
        proven to stay beyond :data:`COAST` tolerances of everything (such a step cannot
        meet a contact, so it ends where it is aimed), and a step that stopped where it
        began ends the action (every later step would repeat it).

        All actions of all arms advance in one loop (an arm goes on to its next action as
        soon as it ends one), so a batch pays the few last measurements of its slowest arm
        once, not once per action."""
        shape, n = steps.shape, self.n_joints
        if counts is None:
            counts = torch.ones(shape[:-1], device=self.device, dtype=self.dtype)
        q = q.reshape(-1, n)
        steps, counts = steps.reshape(-1, *shape[-2:]), counts.reshape(-1, shape[-2])
        if self.backend == "compiled":
            ends, stops = self.compiled.advance(q, steps, counts)
        else:
            ends, stops = self._advance_eager(q, steps, counts)
        return ends.reshape(shape), stops.reshape(shape[:-1])

    def measure(self, q: Tensor, dq: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """One measurement of configurations ``q`` ``(A, n)`` moving by ``dq`` ``(A, n)``
        per unit of the motion parameter: ``hits`` ``(A,)`` (the exact test of
        :meth:`ArmSim.collides <arm_env.world.sim.ArmSim.collides>`), the clearance to the
        obstacles and the map edge less the rounding margin ``(A,)``, and the rooms
        ``(2, A)`` to the contact floor and to the coasting floor."""
        if self.backend == "compiled":
            return self.compiled.measure(q, dq)
        hits, nearest, rooms = self._measure(q.T.contiguous(), dq.T.contiguous())
        return hits, nearest, rooms

    # ------------------------------------------------------------------ eager backend
    def _advance_eager(self, q: Tensor, steps: Tensor, counts: Tensor) -> tuple[Tensor, Tensor]:
        """:meth:`advance` for ``q`` ``(A, n)``, ``steps`` ``(A, M, n)``, ``counts``
        ``(A, M)`` in torch operations, the arms in the columns of one :class:`_Advance`."""
        pieces = steps.permute(1, 2, 0)  # (M, n, A)
        state = self._start(q.T, pieces, counts.T)
        final = state
        idx = torch.arange(pieces.shape[-1], device=self.device)  # arms in state's columns
        rounds = 0
        while idx.numel():
            for _ in range(ROUND):
                state = self._iteration(state)
            done = state.phase == Phase.DONE
            if bool(done.any()):
                final = _Advance(*(f.index_copy(-1, idx, g) for f, g in zip(final, state)))
                keep = (~done).nonzero().squeeze(-1)
                idx = idx[keep]
                state = _Advance(*(f.index_select(-1, keep) for f in state))
            rounds += 1
            if rounds > MAX_ROUNDS:
                raise RuntimeError("continuous collision did not converge (please report)")
        return final.ends.permute(2, 0, 1), final.stops.T.bool()

    def _start(self, q: Tensor, pieces: Tensor, counts: Tensor) -> _Advance:
        """The state before the first action (see :class:`_Advance`)."""
        zero = torch.zeros_like(q[0])
        phase = torch.full_like(zero, Phase.START, dtype=torch.int8)
        state = _Advance(
            q, pieces[0], zero, zero, zero, counts[0] - 1, phase, zero, zero, zero,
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
            phase=s.phase.masked_fill(mask, Phase.START),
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
            phase=s.phase.masked_fill(mask & ~nxt, Phase.DONE),
        )
        return self._begin_action(s, nxt)

    def _iteration(self, s: _Advance) -> _Advance:
        """One measurement for every arm (see :class:`_Advance`).

        Finitely many per step: an advancing arm more than ``tolerance`` from every
        obstacle has room of at least ``tolerance / (2 b)`` (``b`` its speed bound), and
        one within ``tolerance`` goes on only while it gains ``tolerance / 64`` per
        measurement."""
        tolerance = self.tolerance
        q, dq, t, room, nearest, left, phase, blocked, ahead = s[:9]
        # a step whose room reaches its end is done without another measurement; the
        # next step, if any, starts there and is measured now
        ends = (phase == Phase.ADVANCING) & (t + room >= 1)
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
        phase = phase.masked_fill(more, Phase.START)
        # actions that end here or stopped at the last measurement: the next one begins
        finish = ends | (phase == Phase.STOPPED)
        s = self._finish_action(s._replace(q=q, t=t, left=left, phase=phase, ahead=ahead), finish)
        q, dq, t, room, nearest, left, phase, blocked, ahead = s[:9]
        init, moving = phase == Phase.START, phase == Phase.ADVANCING
        t_try = torch.where(moving, t + room, 0.0)
        hits, near_new, (room_new, coast_new) = self._measure(q + dq * t_try, dq)
        # a start that touches (or is within rounding of) an obstacle cannot move, nor a
        # non-finite one (whose clearance is NaN, except on a map with nothing in reach)
        stuck = init & (hits | ~(near_new > 0) | ~torch.isfinite(q).all(0))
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
        phase = phase.masked_fill(begin, Phase.ADVANCING)
        phase = phase.masked_fill(stopped, Phase.STOPPED).masked_fill(more, Phase.START)
        blocked = torch.where(stopped, 1.0, blocked)
        return s._replace(
            q=q, t=t, room=room, nearest=nearest, left=left, phase=phase, blocked=blocked,
            ahead=ahead,
        )  # fmt: skip

    def _measure(self, q: Tensor, dq: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """:meth:`measure` in torch operations, configurations in columns ``q`` ``(n, A)``
        moving by ``dq``: ``hits`` ``(A,)``, the clearance ``(A,)`` and the rooms ``(2, A)``.

        All segments (and, in :meth:`ObstacleIndex.clearance`, all obstacle boxes) are
        measured by one broadcast expression: a measurement is a fixed number of tensor
        operations whatever the arm and the map, which is what it costs for the few arms
        left in the last rounds of a motion."""
        h, w, margin, floors = self.height, self.width, self.margin, self.floors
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
        px, py, reach = x[1:], y[1:], self.edge_reachable[:, None]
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
