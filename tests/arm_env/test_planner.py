import itertools
import math
from collections import deque

import pytest
import torch

from arm_env import ArmSim, from_text, wrap_angle
from arm_env.planning.planner import lattice_moves, plan

SMALL_MAP = "........\n...#....\n.G.#....\n........\n......##\n........\n........\n........\n"


def _reference_steps(sim, resolution, reach):
    """Plain BFS over the grid with one simulator call per state and move; one step from
    the goal also where a move of the quarter-step lattice enters the goal cell."""
    m = round(2 * math.pi / resolution)
    n = sim.n_joints
    states = list(itertools.product(range(m), repeat=n))
    angle = lambda s: wrap_angle(torch.tensor(s, dtype=sim.dtype) * resolution)  # noqa: E731
    # free: clear by more than rounding, as the simulator's continuous collision needs
    free = {s: bool(sim.clearance(angle(s)) > 0) for s in states}
    goal = [s for s in states if free[s] and bool(sim.reached(angle(s)))]
    moves = [v for v in itertools.product(range(-reach, reach + 1), repeat=n) if any(v)]
    quarter = [v for v in itertools.product(range(-4, 5), repeat=n) if any(v)]
    steps = dict.fromkeys(goal, 0)
    for s in states:  # the last step off the grid
        if s in steps or not free[s]:
            continue
        for v in quarter:
            dq = torch.tensor(v, dtype=sim.dtype) * (sim.max_step / 4)
            if bool(sim.reached(wrap_angle(angle(s) + dq))) and not bool(sim.blocked(angle(s), dq)):
                steps[s] = 1
                break
    queue = deque(sorted(steps, key=steps.get))
    while queue:
        s = queue.popleft()
        for v in moves:
            t = tuple((a + b) % m for a, b in zip(s, v))
            if t in steps or not free[t]:
                continue
            # the move from t to s, with the simulator's own continuous collision
            if bool(sim.blocked(angle(t), -torch.tensor(v, dtype=sim.dtype) * resolution)):
                continue
            steps[t] = steps[s] + 1
            queue.append(t)
    return {s: steps.get(s, -1) for s in states}, free


@pytest.mark.parametrize("reach", [1, 2])
def test_planner_matches_a_plain_bfs(reach):
    sim = ArmSim(
        from_text(SMALL_MAP), lengths=(1.5, 1.2), max_step=math.pi / 8, dtype=torch.float64
    )
    solved = plan(sim, reach=reach)
    expected, free = _reference_steps(sim, math.pi / 8 / reach, reach)
    for s, value in expected.items():
        assert int(solved.steps[s]) == value, s
        assert bool(solved.free[s]) == free[s]
    assert any(v > 2 for v in expected.values())
    # the fine grid holds the coarse one: never more steps at a coarse grid state
    if reach == 2:
        coarse = plan(sim, reach=1)
        at_coarse = solved.steps[::2, ::2]
        both = (coarse.steps >= 0) & (at_coarse >= 0)
        assert bool((at_coarse[both] <= coarse.steps[both]).all())
        assert bool(((coarse.steps >= 0) <= (at_coarse >= 0)).all())


def test_wall_plan_every_free_state_reaches_the_goal_and_paths_execute():
    sim = ArmSim("wall")
    solved = plan(sim)
    assert solved.points_per_joint == 80 and solved.steps.shape == (80, 80, 80)
    reachable = solved.steps >= 0
    assert bool((solved.free <= reachable).all())  # the claim about the wall map
    assert bool((solved.bound <= solved.steps).all())  # the bound is one
    assert solved.memory_bytes < 8 * 2**20
    g = torch.Generator().manual_seed(0)
    starts = sim.sample_free(8, g, outside_goal=True)
    steps = solved.steps_to_goal(starts)
    # a start's nearest grid state can touch an obstacle (the harness steps to one in reach)
    finite = torch.isfinite(steps)
    assert int(finite.sum()) >= 6 and bool((steps[finite] >= 1).all())
    starts, steps = starts[finite], steps[finite]
    values = solved.value(starts)
    torch.testing.assert_close(values, 100 * 0.97**steps)
    for start, count in zip(starts, steps.tolist()):
        path = solved.path(start)
        assert len(path) == count + 1
        state = path[0]
        for nxt in path[1:]:  # executing the plan on the simulator reaches the goal
            result = sim.step(state, wrap_angle(nxt - state))
            assert not bool(result.blocked)
            state = result.q
        assert bool(sim.reached(state))


def test_planner_errors():
    sim = ArmSim("wall")
    with pytest.raises(ValueError, match="exceeds max_step"):
        plan(sim, resolution=0.5)
    with pytest.raises(ValueError, match="whole multiple"):
        plan(sim, resolution=0.15, reach=1)
    with pytest.raises(ValueError, match="reach must be >= 1, got 0"):
        plan(sim, reach=0)
    solved = plan(ArmSim(from_text(SMALL_MAP), lengths=(1.5, 1.2), max_step=math.pi / 4))
    with pytest.raises(ValueError, match="one state"):
        solved.path(torch.zeros(3, 2))


def test_cached_plan_loads_what_it_solved_and_resolves_a_bad_file(tmp_path):
    import math

    from arm_env.planning.planner import cached_plan

    sim = ArmSim("wall", max_step=math.pi / 4)  # 8 points per joint: a fast grid
    first = cached_plan(sim, directory=tmp_path)
    files = list((tmp_path / "plans").glob("*.pt"))
    assert len(files) == 1
    again = cached_plan(sim, directory=tmp_path)
    assert torch.equal(again.steps, first.steps) and torch.equal(again.bound, first.bound)
    # another collision setting is another plan, in another file
    other = ArmSim("wall", max_step=math.pi / 4, contact_tolerance=2e-3)
    cached_plan(other, directory=tmp_path)
    assert len(list((tmp_path / "plans").glob("*.pt"))) == 2
    files[0].write_bytes(b"garbage")
    solved = cached_plan(sim, directory=tmp_path)
    assert torch.equal(solved.steps, first.steps)


def test_goal_entry_finds_the_first_clear_move_into_the_goal_in_lattice_order():
    from arm_env.planning.planner import ENTRY_LATTICE, goal_entry

    sim = ArmSim(from_text(SMALL_MAP))
    g = torch.Generator().manual_seed(0)
    q = sim.sample_free(4000, g)
    # keep the states within two steps of the tip's reach of the goal, and some far ones
    tip_reach = sim.max_step * sum((i + 1) * L for i, L in enumerate(sim.params.lengths))
    from arm_env.planning.planner import _goal_gap

    gap = _goal_gap(sim, q, None)
    near = q[gap <= 2 * tip_reach][:80]
    q = torch.cat([near, q[gap > 2 * tip_reach][:20]])
    found, chosen = goal_entry(sim, q)
    steps = range(-ENTRY_LATTICE, ENTRY_LATTICE + 1)
    lattice = [v for v in itertools.product(steps, repeat=sim.n_joints) if any(v)]
    moves = torch.tensor(lattice, dtype=sim.dtype) * (sim.max_step / ENTRY_LATTICE)
    expected_found = torch.zeros_like(found)
    expected = torch.zeros_like(chosen)
    for i in range(q.shape[0]):  # move by move into the goal, in lattice order
        for k in sim.reached(wrap_angle(q[i] + moves)).nonzero().squeeze(1).tolist():
            if not bool(sim.blocked(q[i, None], moves[k, None])[0]):
                expected_found[i], expected[i] = True, moves[k]
                break
    assert 0 < int(expected_found.sum()) < near.shape[0]  # some enter, some cannot
    assert torch.equal(found, expected_found) and torch.equal(chosen, expected)


def test_compiled_search_equals_the_sweeps_and_one_grid_solves_every_goal():
    """The queue search of the CPU and the whole-grid sweeps (the GPU's) give the same
    table, for any goal and entry states; a grid solved for a goal is the plan of that
    goal, bit for bit."""
    from arm_env.planning._bfs_kernel import bfs
    from arm_env.planning.planner import _bfs_sweeps, plan_grid

    sim = ArmSim("wall", dtype=torch.float64)
    grid = plan_grid(sim, reach=1)
    g = torch.Generator().manual_seed(0)
    for goal in (None, (3, 15), (17, 4)):
        solved = grid.solve(goal)
        alone = plan(sim, goal, reach=1)
        assert torch.equal(solved.steps, alone.steps) and torch.equal(solved.bound, alone.bound)
        assert int(solved.steps.max()) > 5
        goal_states = (solved.steps == 0) & grid.free
        entry = (torch.rand(grid.shape, generator=g) < 0.001) & grid.free & ~goal_states
        compiled = bfs(goal_states, grid.allowed, grid.moves, grid.free, entry)
        assert torch.equal(compiled, _bfs_sweeps(goal_states, grid.allowed, grid.moves,
                                                 grid.free, entry))  # fmt: skip


@pytest.mark.parametrize("lengths", [(3.0, 3.0, 3.0), (2.0, 1.5), (1.0, 1.0, 1.0, 1.0)])
def test_compiled_entry_candidates_hold_every_move_into_the_goal(lengths):
    """The compiled pass's candidates (moves dismissed in families) are exactly the moves
    that put the tip in the goal cell, by the simulator's own test, in lattice order."""
    from arm_env.planning._bfs_kernel import inside_pairs

    sim = ArmSim("open", lengths=lengths, dtype=torch.float64)
    n, lattice = sim.n_joints, 2
    g = torch.Generator().manual_seed(0)
    goal = sim.tip_cells(sim.sample_free(1, g))[0]
    q = sim.sample_free(400, g)
    offsets = torch.arange(-lattice, lattice + 1)
    units = torch.cartesian_prod(*[offsets] * n).reshape(-1, n)
    units = units[units.abs().amax(1) > 0]
    moves = units.double() * (sim.max_step / lattice)
    inside = sim.reached(wrap_angle(q[:, None] + moves), goal)
    expected = inside.nonzero(as_tuple=True)
    assert expected[0].numel() > 10
    left, top = float(goal[1]) - sim.width / 2, sim.height / 2 - float(goal[0])
    state, k = inside_pairs(q.numpy(), sim.lengths.numpy(), lattice, sim.max_step / lattice,
                            left, top, margin=0.0)  # fmt: skip
    assert state.tolist() == expected[0].tolist() and k.tolist() == expected[1].tolist()


def test_cached_grid_loads_what_it_built_and_builds_again_a_torn_or_forged_file(tmp_path):
    from arm_env.planning.planner import cached_grid, plan_grid

    sim = ArmSim("wall", max_step=math.pi / 10)
    built = cached_grid(sim, directory=tmp_path, reach=1)
    (path,) = (tmp_path / "grids").glob("*.pt")
    loaded = cached_grid(sim, directory=tmp_path, reach=1)
    assert torch.equal(loaded.allowed, built.allowed) and torch.equal(loaded.free, built.free)
    assert torch.equal(loaded.solve().steps, plan_grid(sim, reach=1).solve().steps)
    whole = path.read_bytes()
    path.write_bytes(whole[: len(whole) // 2])  # killed while writing, without the rename
    assert torch.equal(cached_grid(sim, directory=tmp_path, reach=1).allowed, built.allowed)
    # every move allowed, the digest recomputed: the sample of moves re-checked refuses it
    import numpy as np

    data = torch.load(path, weights_only=True)
    data["allowed"] = torch.from_numpy(np.full(data["allowed"].shape, 255, dtype=np.uint8))
    from arm_env.planning.planner import _GRID_FIELDS, _content_digest

    data["digest"] = _content_digest(data, _GRID_FIELDS)
    torch.save(data, path)
    assert torch.equal(cached_grid(sim, directory=tmp_path, reach=1).allowed, built.allowed)


def test_lattice_moves_leave_out_only_the_zero_move_in_lattice_order():
    moves = lattice_moves(3, 2)
    assert moves.shape == (5**3 - 1, 3) and moves.dtype == torch.int64
    assert bool(moves.abs().amax(1).gt(0).all()) and int(moves.abs().max()) == 2
    # the last joint fastest: the rows read as base-5 numbers rise, skipping the middle one
    number = ((moves + 2) * torch.tensor([25, 5, 1])).sum(1)
    assert number.tolist() == [k for k in range(125) if k != 62]
    assert lattice_moves(1, 1).tolist() == [[-1], [1]]
