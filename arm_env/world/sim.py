"""The batched arm simulator (thesis chapter 4, Table 1.1).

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

import torch
from torch import Tensor

from arm_env.world.ccd import ContinuousCollision, wrap_angle
from arm_env.world.collision import ObstacleIndex
from arm_env.world.distance import bfs_distance, corner_table, smooth_distance
from arm_env.world.maps import GridMap, load_map
from torchfuzzy._validation import check_size
from torchfuzzy.records import TensorRecord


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


class ArmSim:
    r"""An n-segment arm in a grid-world with obstacles, batched over any number of arms.

    Args:
        map: a :class:`~arm_env.world.maps.GridMap`, a shipped map's name or a map file's path.
        lengths: segment lengths (cells), base first.
        max_step: largest joint-angle increment per control step.
        device, dtype: where and in what precision states live.
        effort_weight: weight of a step's effort in its reward.
        collision: how obstacles are enumerated for the exact segment test (see
            :mod:`arm_env.world.collision`): ``"auto"``, ``"rectangles"`` or ``"window"``.
        contact_tolerance: see :class:`ArmParams` (cells).
        backend: what runs continuous collision (:mod:`arm_env.world.ccd`): ``"auto"`` (the
            compiled kernel on the CPU where it builds, else eager torch operations),
            ``"eager"`` or ``"compiled"``; :attr:`ccd` ``.backend`` says which runs.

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
        backend: str = "auto",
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
        h, w = self.map.height, self.map.width
        if 4 * self.margin > 0.1:  # no contact tolerance fits: the map is too large for it
            raise ValueError(
                f"a {h}×{w} map is too large for {dtype}: its rounding error ({self.margin:.2g} "
                "cells) leaves no room for a contact tolerance below 0.1 cells; use "
                "dtype=torch.float64"
            )
        if not (4 * self.margin <= contact_tolerance <= 0.1):
            raise ValueError(
                f"contact_tolerance must lie in [{4 * self.margin:.2g}, 0.1] cells for {dtype} on "
                f"this {h}×{w} map (well above rounding, well below a cell), got "
                f"{contact_tolerance}"
                + (
                    "; on a map this large use dtype=torch.float64 (or a larger tolerance)"
                    if contact_tolerance < 4 * self.margin
                    else ""
                )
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
        self._goal_table: Tensor | None = None
        self._goal_table_corners: Tensor | None = None
        self._kernel_tables: dict[bool, Tensor] = {}
        self._no_offset = torch.zeros(1, dtype=torch.long)  # the compiled step's goal rows
        # the compiled step's clip bound: max_step in the states' dtype, as the eager
        # step's clamp rounds it (float32(π/20) is a hair above π/20)
        self._clip_bound = float(torch.tensor(max_step, dtype=dtype))
        self.ccd = ContinuousCollision(
            self.lengths, self.height, self.width, self.obstacles, contact_tolerance,
            self.margin, backend,
        )  # fmt: skip
        if self.map.goal is not None:
            self.goal = torch.tensor(self.map.goal, device=self.device)
            self._goal_cells = self.goal[None]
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
        off = (goal < 0).any(-1) | (goal[..., 0] >= self.height) | (goal[..., 1] >= self.width)
        if bool(off.any()):  # a flat index would wrap onto another cell
            cell = goal[off][0].tolist()
            raise ValueError(f"goal {cell} is off the {self.height}×{self.width} map")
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
        or touch or leave the map edge?  Self-collision is ignored.  A state with a
        non-finite angle collides: it is no configuration, so it is never free."""
        q = self.check_state(q)
        return self._collides(self._points(q)) | ~torch.isfinite(q).all(-1)

    def check_starts(self, q: Tensor, goal: Tensor | None = None, name: str = "starts") -> Tensor:
        """``q`` ``(B, n)`` as start states: finite, collision-free and with the tip outside
        the goal cell (the map's, or ``goal`` ``(B, 2)``); otherwise a ``ValueError`` naming
        the first offending rows."""
        q = self.check_state(q, name)
        problems = [("are not finite", ~torch.isfinite(q).all(-1)), ("collide", self.collides(q))]
        if goal is not None or self.goal is not None:
            problems.append(("are in the goal cell", self.reached(q, goal)))
        for problem, bad in problems:
            if bool(bad.any()):
                rows = bad.reshape(-1).nonzero().squeeze(-1).tolist()
                shown = ", ".join(map(str, rows[:10])) + (" …" if len(rows) > 10 else "")
                raise ValueError(f"{name} {shown} {problem}")
        return q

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
        flat = q.reshape(-1, self.n_joints)
        return self.ccd.measure(flat, torch.zeros_like(flat))[1].reshape(q.shape[:-1])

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
            field, table = self.goal_table(), self._distance_table()
        value = smooth_distance(field, tip, index, self.unreachable, table)
        return torch.where(torch.isfinite(value), value, self.unreachable)

    def _distance_table(self) -> Tensor:
        """The corner table (:func:`~arm_env.world.distance.corner_table`) of every goal cell."""
        if self._goal_table_corners is None:
            self._goal_table_corners = corner_table(self.goal_table())
        return self._goal_table_corners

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
        ``blocked``: a controller's NaN never spreads into the batch.

        With the compiled backend the whole step — clipping, collision, kinematics,
        distance, reward — is one kernel (:func:`arm_env.world._ccd_kernel.step_batch`) that
        mirrors the operations below."""
        if self.ccd.backend == "compiled":
            return self._compiled_step(*self._motion(q, dq), goal)
        q, dq = self._check_action(q, dq)
        end, blocked = self.ccd.advance(q, dq[..., None, :])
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

    def _compiled_step(self, q: Tensor, dq: Tensor, goal: Tensor | None) -> StepResult:
        index = self._goal_index(goal, q.shape[:-1])
        if index is None:
            table, offsets, goals = self._kernel_table(False), self._no_offset, self._goal_cells
        else:
            blocks = (self.height + 1) * (self.width + 1) * 4  # table rows per goal
            table, offsets = self._kernel_table(True), index.reshape(-1) * blocks
            goals = goal.to(self.device).long().expand(*q.shape[:-1], 2).reshape(-1, 2)
        out = self.ccd.compiled.step(
            q, dq, self._clip_bound, table, offsets, goals, self.params.effort_weight,
            self.unreachable,
        )  # fmt: skip
        return StepResult(*out)

    def _kernel_table(self, per_arm: bool) -> Tensor:
        """The corner table of the map's goal, or of every goal cell (``per_arm``), as the
        compiled step reads it: float64 rows of 5, made once."""
        if per_arm not in self._kernel_tables:
            table = self._distance_table() if per_arm else self._goal_corners
            self._kernel_tables[per_arm] = table.reshape(-1, 5).double().contiguous()
        return self._kernel_tables[per_arm]

    def blocked(self, q: Tensor, dq: Tensor) -> Tensor:
        """``(...)``: would the step from ``q`` by ``dq`` stop short (the collision rule of
        :meth:`step` alone, for planners)?"""
        q, dq = self._check_action(q, dq)
        return self.ccd.advance(q, dq[..., None, :])[1][..., 0]

    def control_steps(self, dq: Tensor) -> tuple[Tensor, Tensor]:
        """How a motion ``dq`` of any size is executed: ``k = ⌈max_j |dq_j| / max_step⌉``
        equal control steps (at least one) of ``dq / k`` each (clipped to ``±max_step``
        against rounding).  Returns ``k`` ``(...)`` as a float tensor and the step
        ``(..., n)``; :func:`arm_env.world.motion.execute` and
        :func:`arm_env.exploration.explore.fracture` both cut motions this way."""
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
        """Continuous collision along one straight joint-space motion (thesis §4.2.3): the arm
        moves from ``q`` towards ``q + dq`` (``dq`` not clipped) and stops at its first
        contact.  Returns the configuration where it stops (not wrapped) and ``blocked``.

        The rule (conservative advancement, contacts, coasting) is
        :meth:`arm_env.world.ccd.ContinuousCollision.advance`'s, run by :attr:`ccd`.
        """
        q, dq = self._motion(q, dq)
        end, blocked = self.ccd.advance(q, dq[..., None, :])
        return end[..., 0, :], blocked[..., 0]

    def sample_free(
        self,
        n: int,
        generator: torch.Generator | None = None,
        outside_goal: bool = False,
        goal: Tensor | None = None,
    ) -> Tensor:
        """``(n, joints)`` states drawn uniformly from the collision-free configurations
        (rejection sampling), optionally with the tip outside the goal cell: the map's, one
        ``goal`` ``(2,)``, or each state's own, ``goal`` ``(n, 2)`` (the states whose tip
        lies in their goal drawn again)."""
        check_size(n, "n", minimum=0)
        if outside_goal and goal is not None and goal.dim() == 2:
            if goal.shape != (n, 2):
                raise ValueError(f"goal must be (2,) or ({n}, 2) cells, got {tuple(goal.shape)}")
            q = self.sample_free(n, generator)
            for _ in range(1000):
                inside = self.reached(q, goal)
                if not bool(inside.any()):
                    return q
                redo = inside.nonzero().squeeze(-1)
                q[redo] = self.sample_free(redo.numel(), generator)
            raise RuntimeError("could not find states with the tip outside the goal cell")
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

    def tip_cells(self, q: Tensor) -> Tensor:
        """``(..., 2)`` long: the ``(row, col)`` cell each state's tip lies in (the lower
        and left cell where it lies on an edge; clamped to the map)."""
        tip = self.forward_kinematics(self.check_state(q))[..., -1, :]
        col = torch.floor(tip[..., 0] + self.width / 2).long().clamp(0, self.width - 1)
        row = torch.floor(self.height / 2 - tip[..., 1]).long().clamp(0, self.height - 1)
        return torch.stack([row, col], -1)

    def sample_goals(self, n: int, generator: torch.Generator | None = None) -> Tensor:
        """``(n, 2)`` goal cells where the arm can put its tip: the tip cells of uniform
        random free states (:meth:`sample_free`), so that a cell is drawn as often as the
        arm's free configurations put the tip there — every one free and inside the map,
        none that no configuration reaches."""
        check_size(n, "n", minimum=0)
        kept, total = [torch.zeros(0, 2, dtype=torch.long, device=self.device)], 0
        for _ in range(1000):
            if total >= n:
                return torch.cat(kept)[:n]
            q = self.sample_free(max(2 * (n - total), 64), generator)
            cells = self.tip_cells(q)
            inside = (
                self.reached(q, cells)
                & ~self.map.occupancy.to(self.device)[cells[:, 0], cells[:, 1]]
            )
            kept.append(cells[inside])
            total += int(inside.sum())
        raise RuntimeError("could not find goal cells the tip reaches (is the map full?)")

    def __repr__(self) -> str:
        return (
            f"ArmSim(map={self.map.name!r}, {self.height}×{self.width}, lengths="
            f"{self.params.lengths}, max_step={self.max_step:.4f}, "
            f"device={self.device})"
        )
