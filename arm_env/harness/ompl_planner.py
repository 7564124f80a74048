"""OMPL (the Open Motion Planning Library, ``pip install ompl``: 2.0.1 ships a Python 3.11
wheel) as the arm's motion planner: a sampling-based planner — RRT-Connect by default, RRT*,
PRM* or BIT* — plans one start at a time into the goal cell, under the simulator's own rules.

- The space is the joint angles, each in ``[-π, π]`` (OMPL's real-vector space: a path does
  not wrap round a joint's ±π, which a learnt controller may; the motions between its
  waypoints do take the short way, as the simulator does).
- A state is valid where :meth:`ArmSim.collides <arm_env.world.sim.ArmSim.collides>` says it
  does not collide; a motion between two states is valid where every control step it is cut
  into (:meth:`ArmSim.control_steps <arm_env.world.sim.ArmSim.control_steps>`) is unblocked
  (:meth:`ArmSim.blocked <arm_env.world.sim.ArmSim.blocked>`): the motions a plan is made of
  are the ones the simulator then executes, so its paths replay.
- The goal is the goal cell: satisfied where the tip is in it, sampled from a pool of free
  states whose tip is there.

:class:`OmplPlanner` plans and shortens a path, :func:`ompl_controller` turns the plans into a
controller of the harness (state → action): each start is planned the first time the
controller sees it, and its path's control steps are then replayed step by step.
"""

from __future__ import annotations

import functools
import math
import time

import torch
from torch import Tensor

from arm_env.control.plant import Controller, split_state
from arm_env.harness.optimal import certify
from arm_env.planning.planner import _goal_gap
from arm_env.world.sim import ArmSim, wrap_angle

#: the planners a user can pick, by name
PLANNERS = ("rrtconnect", "rrtstar", "prmstar", "bitstar")


def require_ompl():
    """The ``ompl`` package, or a clear error saying how to install it."""
    try:
        import ompl  # noqa: F401
        from ompl import base, geometric, util
    except ImportError as error:
        raise ImportError(
            f"the OMPL planner needs the ompl package ({error}): pip install "
            "'torchfuzzy-control[ompl]' (OMPL 2.0.1 ships wheels for Python 3.11)"
        ) from error
    return base, geometric, util


class OmplPlanner:
    """Plans for ``sim``'s arm into its goal cell with OMPL.

    Args:
        sim: the simulator (map, arm, collision rule); its goal cell is the goal.
        planner: one of :data:`PLANNERS`.
        time_limit: seconds of planning per start (a start not solved by then fails).
        simplify: seconds spent shortening each solution (OMPL's path simplifier).
        goal_states: free states with the tip in the goal cell the goal is sampled from.
        seed: OMPL's random seed and the goal pool's.
    """

    def __init__(
        self,
        sim: ArmSim,
        planner: str = "rrtconnect",
        time_limit: float = 1.0,
        simplify: float = 0.5,
        goal_states: int = 64,
        seed: int = 0,
    ) -> None:
        ob, og, ou = require_ompl()
        if planner not in PLANNERS:
            raise ValueError(f"unknown planner {planner!r}; valid: {', '.join(PLANNERS)}")
        if not (time_limit > 0 and simplify >= 0):
            raise ValueError(
                f"time_limit must be > 0 and simplify >= 0, got {time_limit}, {simplify}"
            )
        if sim.goal is None:
            raise ValueError("the map has no goal cell for OMPL to plan into")
        ou.setLogLevel(ou.LOG_ERROR)
        ou.RNG.setSeed(int(seed) + 1)  # OMPL refuses seed 0
        self.sim, self.time_limit, self.simplify = sim, float(time_limit), float(simplify)
        n = sim.n_joints
        self._space = ob.RealVectorStateSpace(n)
        bounds = ob.RealVectorBounds(n)
        bounds.setLow(-math.pi)
        bounds.setHigh(math.pi)
        self._space.setBounds(bounds)
        self._si = ob.SpaceInformation(self._space)
        self._si.setStateValidityChecker(self._valid)
        motion_validator, goal_region = _classes()
        self._motion = motion_validator(self._si, self)
        self._si.setMotionValidator(self._motion)
        self._si.setup()
        pool = _goal_pool(sim, goal_states, torch.Generator().manual_seed(seed))
        self._goal = goal_region(self._si, self, pool)
        self._planner_name = planner
        self._ob, self._og = ob, og
        self.checks = 0  # states and motions checked (the cost of planning)

    # ----------------------------------------------------------------- the rules
    def _q(self, state) -> Tensor:
        n = self.sim.n_joints
        return torch.tensor([state[i] for i in range(n)], dtype=self.sim.dtype)

    def _valid(self, state) -> bool:
        self.checks += 1
        return not bool(self.sim.collides(self._q(state)[None])[0])

    def motion_steps(self, a: Tensor, b: Tensor) -> tuple[Tensor, Tensor]:
        """The control steps of the motion ``a → b`` (the short way round): their start
        states ``(k, n)`` and the step ``(n,)``."""
        count, step = self.sim.control_steps(wrap_angle(b - a))
        k = int(count)
        return wrap_angle(a + step * torch.arange(k, dtype=a.dtype)[:, None]), step

    def _motion_clear(self, a: Tensor, b: Tensor) -> bool:
        self.checks += 1
        starts, step = self.motion_steps(a, b)
        return not bool(self.sim.blocked(starts, step.expand_as(starts)).any())

    # ----------------------------------------------------------------- planning
    def plan(self, q: Tensor) -> Tensor | None:
        """A shortened path ``(M, n)`` of waypoints from ``q`` ``(n,)`` whose last one has
        the tip in the goal cell, or ``None`` where none was found in ``time_limit``."""
        ob, og = self._ob, self._og
        start = self._si.allocState()
        for i, v in enumerate(wrap_angle(q.to(self.sim.dtype)).tolist()):
            start[i] = v
        problem = ob.ProblemDefinition(self._si)
        problem.addStartState(start)
        problem.setGoal(self._goal)
        planner = {"rrtconnect": og.RRTConnect, "rrtstar": og.RRTstar, "prmstar": og.PRMstar,
                   "bitstar": og.BITstar}[self._planner_name](self._si)  # fmt: skip
        planner.setProblemDefinition(problem)
        planner.setup()
        solved = planner.solve(self.time_limit)
        if not solved or not problem.hasExactSolution():
            return None
        path = problem.getSolutionPath()
        if self.simplify > 0:
            og.PathSimplifier(self._si).simplify(path, self.simplify)
        n = self.sim.n_joints
        waypoints = [[path.getState(i)[j] for j in range(n)] for i in range(path.getStateCount())]
        return torch.tensor(waypoints, dtype=self.sim.dtype)

    def control_path(self, q: Tensor) -> tuple[Tensor, Tensor] | None:
        """The plan from ``q`` as the simulator executes it: the states ``(T + 1, n)`` and
        the actions ``(T, n)`` of its control steps, ending at the step that puts the tip in
        the goal cell; ``None`` where no plan was found or its execution does not get there."""
        waypoints = self.plan(q)
        if waypoints is None:
            return None
        states, actions = [wrap_angle(q.to(self.sim.dtype))], []
        for b in waypoints[1:]:
            starts, step = self.motion_steps(states[-1], b)
            for _ in range(starts.shape[0]):
                result = self.sim.step(states[-1][None], step[None])
                states.append(result.q[0])
                actions.append(step)
                if bool(result.blocked[0]):
                    return None  # cannot happen for a validated motion
                if bool(result.reached[0]):
                    return torch.stack(states), torch.stack(actions)
        return None


def _goal_pool(sim: ArmSim, count: int, generator: torch.Generator, rounds: int = 100) -> Tensor:
    """Up to ``count`` free states with the tip in the goal cell, drawn uniformly (rejection:
    batches of free states, the ones in the goal kept; an arm of many segments puts its tip
    in one cell rarely, so up to ``rounds`` batches)."""
    kept, total = [], 0
    for _ in range(rounds):
        batch = sim.sample_free(max(4000, 200 * count), generator)
        batch = batch[sim.reached(batch)]
        kept.append(batch)
        total += batch.shape[0]
        if total >= count:
            break
    pool = torch.cat(kept)[:count]
    if pool.shape[0] == 0:
        raise ValueError("no free state puts the tip in the goal cell: nothing to plan into")
    return pool


@functools.cache
def _classes():
    """The OMPL subclasses, made once, when OMPL is first imported (an optional extra)."""
    ob = require_ompl()[0]

    class MotionValidator(ob.MotionValidator):
        def __init__(self, si, owner: OmplPlanner) -> None:
            super().__init__(si)
            self.owner = owner

        def checkMotion(self, a, b, *rest) -> bool:
            owner = self.owner
            return owner._motion_clear(owner._q(a), owner._q(b))

    class GoalRegion(ob.GoalSampleableRegion):
        def __init__(self, si, owner: OmplPlanner, pool: Tensor) -> None:
            super().__init__(si)
            self.owner, self.pool = owner, pool.tolist()
            self.setThreshold(0.0)
            self._next = 0

        def distanceGoal(self, state) -> float:
            owner = self.owner
            q = owner._q(state)[None]
            return 0.0 if bool(owner.sim.reached(q)[0]) else float(_goal_gap(owner.sim, q, None)[0])

        def sampleGoal(self, state) -> None:
            q = self.pool[self._next % len(self.pool)]
            self._next += 1
            for i, v in enumerate(q):
                state[i] = v

        def maxSampleCount(self) -> int:
            return len(self.pool)

    return MotionValidator, GoalRegion


def ompl_controller(planner: OmplPlanner) -> tuple[Controller, dict[str, float]]:
    """The harness's controller made of ``planner``'s plans, and its running figures
    (``planned``: starts planned, ``solved``, ``seconds``: planning time in all).

    Each arm is planned the first time the controller sees its state; its path's control
    steps are then replayed, looked up by the state the arm is in (the simulator is
    deterministic, so an arm that follows its plan is always in a state the plan recorded).
    An arm whose start could not be solved stays where it is."""
    n = planner.sim.n_joints
    table: dict[bytes, Tensor] = {}
    figures = {"planned": 0, "solved": 0, "seconds": 0.0}

    def key(q: Tensor) -> bytes:
        return wrap_angle(q).to(torch.float64).cpu().numpy().tobytes()

    def control(state: Tensor) -> Tensor:
        q, _ = split_state(state, n)
        out = torch.zeros_like(q)
        for row in range(q.shape[0]):
            k = key(q[row])
            if k not in table:
                begin = time.perf_counter()
                made = planner.control_path(q[row])
                figures["seconds"] += time.perf_counter() - begin
                figures["planned"] += 1
                table[k] = torch.zeros(n, dtype=q.dtype)
                if made is not None:
                    figures["solved"] += 1
                    for s, a in zip(made[0][:-1], made[1]):
                        table[key(s)] = a
            out[row] = table[k].to(out)
        return out

    return control, figures


def ompl_reference(
    planner: OmplPlanner, starts: Tensor, steps: Tensor, reached: Tensor
) -> tuple[Tensor, Tensor]:
    """The harness's reference where the joint grid is out of reach (arms of more than
    three segments): OMPL plans each start in its time limit, shortened, and the simulator
    executes the plan (:meth:`OmplPlanner.control_path`).  Returns ``(reachable, planned)``,
    float64 ``(N,)``: ``planned`` the executed plan's control steps (``inf`` where none was
    found, or its execution fails); ``reachable`` finite — the plan's steps, or the trial's
    own where only the trial reached the goal — exactly where the plan or the judged trial
    reached the goal (:func:`~arm_env.harness.optimal.certify`, as for the planner's grid).
    There is no lower bound: a path ratio against ``planned`` is at least 1 only where
    OMPL's path is optimal (the planner path ratio)."""
    planned = torch.full((starts.shape[0],), math.inf, dtype=torch.float64)
    for row in range(starts.shape[0]):
        made = planner.control_path(starts[row].cpu())
        if made is not None:
            planned[row] = float(made[1].shape[0])
    planned = planned.to(starts.device)
    return certify(planned, planned, steps, reached), planned  # the plan its own bound
