import math
from functools import partial

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from arm_env import ArmSim, from_text, load_map, random_map, wrap_angle
from arm_env.world import reference as ref
from arm_env.world.collision import ObstacleIndex, Segments, obstacle_rectangles
from arm_env.world.motion import move

PI = math.pi


def _open(width=20, height=20, obstacles=(), goal=(10, 3)):
    rows = [["."] * width for _ in range(height)]
    for r, c in obstacles:
        rows[r][c] = "#"
    rows[goal[0]][goal[1]] = "G"
    return from_text("\n".join("".join(r) for r in rows) + "\n")


def test_forward_kinematics_hand_poses():
    sim = ArmSim("open", dtype=torch.float64)
    q = torch.tensor(
        [[0, 0, 0], [PI / 2, -PI / 2, 0], [0, PI / 2, PI / 2], [PI, 0, 0]], dtype=torch.float64
    )
    points = sim.forward_kinematics(q)
    expected = torch.tensor(
        [
            [[0, 0], [3, 0], [6, 0], [9, 0]],
            [[0, 0], [0, 3], [3, 3], [6, 3]],
            [[0, 0], [3, 0], [3, 3], [0, 3]],
            [[0, 0], [-3, 0], [-6, 0], [-9, 0]],
        ],
        dtype=torch.float64,
    )
    torch.testing.assert_close(points, expected, atol=1e-12, rtol=0)
    assert sim.forward_kinematics(torch.zeros(2, 5, 3, dtype=torch.float64)).shape == (2, 5, 4, 2)


@pytest.mark.parametrize("method", ["rectangles", "window"])
@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), density=st.floats(0.0, 0.3))
def test_collides_matches_the_exact_and_the_sampled_reference(method, seed, density):
    grid = random_map(16, 20, density=density, walls=3, seed=seed)
    sim = ArmSim(grid, lengths=(3.0, 2.5, 2.0), collision=method, dtype=torch.float64)
    g = torch.Generator().manual_seed(seed)
    q = (torch.rand(300, 3, generator=g, dtype=torch.float64) * 2 - 1) * PI
    ours = sim.collides(q).numpy()
    occupancy, lengths = grid.occupancy.numpy(), np.array([3.0, 2.5, 2.0])
    exact = np.array([ref.collides(qi, lengths, occupancy) for qi in q.numpy()])
    np.testing.assert_array_equal(ours, exact)
    sampled = np.array([ref.collides_sampled(qi, lengths, occupancy, 800) for qi in q.numpy()])
    assert not np.any(sampled & ~ours)  # a sampled point inside an obstacle is a collision


@pytest.mark.parametrize("method", ["rectangles", "window"])
def test_exact_contact_cases(method):
    # obstacle cell (9, 12): x ∈ [2, 3], y ∈ [0, 1] — directly above the straight arm's line
    sim = ArmSim(_open(obstacles=[(9, 12)]), collision=method, dtype=torch.float64)
    straight = torch.zeros(3, dtype=torch.float64)
    assert bool(sim.collides(straight))  # the segment runs along the cell's bottom edge
    down = torch.tensor([-1e-9, 0, 0], dtype=torch.float64)
    assert not bool(sim.collides(down))  # just below it: free
    # along a grid line between two free cells: free
    free = ArmSim(_open(obstacles=[(5, 5)]), collision=method, dtype=torch.float64)
    assert not bool(free.collides(straight))
    # touching a corner: a one-segment arm ending exactly at the cell's corner (2, 0)
    tip = ArmSim(_open(obstacles=[(9, 12)]), lengths=(2.0,), collision=method, dtype=torch.float64)
    assert bool(tip.collides(torch.zeros(1, dtype=torch.float64)))
    short = ArmSim(
        _open(obstacles=[(9, 12)]), lengths=(1.999,), collision=method, dtype=torch.float64
    )
    assert not bool(short.collides(torch.zeros(1, dtype=torch.float64)))


def test_map_border_is_a_collision():
    sim = ArmSim("open", lengths=(3.0, 3.0, 4.0), dtype=torch.float64)  # reaches x = 10 exactly
    assert bool(sim.collides(torch.zeros(3, dtype=torch.float64)))
    shorter = ArmSim("open", lengths=(3.0, 3.0, 3.999), dtype=torch.float64)
    assert not bool(shorter.collides(torch.zeros(3, dtype=torch.float64)))
    down = torch.tensor([-PI / 2, 0, 0], dtype=torch.float64)
    assert bool(sim.collides(down)) and not bool(shorter.collides(down))  # the bottom edge


def dense_collides(sim: ArmSim, start: torch.Tensor, end: torch.Tensor, resolution=0.01):
    """Does the straight joint-space motion from ``start`` to ``end`` (unwrapped, ``(A, n)``)
    touch an obstacle anywhere, checked with the static test so densely that no point of
    the arm moves more than ``resolution`` cells between checks?"""
    delta = end - start
    reach = sim.lengths.flip(0).cumsum(0).flip(0)  # lengths beyond each joint
    count = int(torch.ceil((delta.abs() * reach).sum(-1).max() / resolution)) + 1
    hit = torch.zeros(start.shape[0], dtype=torch.bool)
    for part in torch.linspace(0, 1, count, dtype=start.dtype).split(128):
        hit |= sim.collides(start[:, None] + delta[:, None] * part[:, None]).any(-1)
    return hit


def unwrapped(q_from, q_to):
    return q_from + wrap_angle(q_to - q_from)


@pytest.mark.parametrize("method", ["rectangles", "window"])
def test_batched_step_equals_single_arms_and_the_numpy_reference(method):
    grid = random_map(16, 20, density=0.15, walls=3, seed=1)
    sim = ArmSim(grid, dtype=torch.float64, collision=method)
    g = torch.Generator().manual_seed(0)
    q = sim.sample_free(80, g)
    dq = (torch.rand(80, 3, generator=g, dtype=torch.float64) * 2 - 1) * 0.4
    batch = sim.step(q, dq)
    for i in range(0, 80, 7):
        alone = sim.step(q[i], dq[i])
        for name in ("q", "points", "blocked", "reached", "distance", "effort", "reward"):
            torch.testing.assert_close(
                getattr(alone, name), getattr(batch, name)[i], rtol=0, atol=0
            )
    occupancy, lengths = grid.occupancy.numpy(), np.array(sim.params.lengths)
    # the reference measures the same boxes: the merged rectangles, or every cell with
    # distances capped at one cell as the window method's
    boxes = obstacle_rectangles(grid.occupancy).numpy() if method == "rectangles" else None
    cap = None if method == "rectangles" else 1.0
    rule = (sim.max_step, sim.params.contact_tolerance, sim.margin, boxes, cap)
    blocked_count = 0
    for i in range(80):
        new_q, blocked, effort = ref.step(q[i].numpy(), dq[i].numpy(), lengths, occupancy, *rule)
        assert bool(batch.blocked[i]) == blocked
        blocked_count += blocked
        torch.testing.assert_close(
            batch.q[i], wrap_angle(torch.from_numpy(new_q)), atol=1e-9, rtol=0
        )
        assert float(batch.effort[i]) == pytest.approx(effort, abs=1e-9)
    assert 8 < blocked_count < 72  # the case mix exercises both outcomes


def test_step_semantics():
    sim = ArmSim("open", dtype=torch.float64)
    q = torch.tensor([0.3, -0.2, 0.1], dtype=torch.float64)
    result = sim.step(q, torch.tensor([1.0, -1.0, 0.05], dtype=torch.float64))
    step = sim.max_step
    torch.testing.assert_close(result.q, q + torch.tensor([step, -step, 0.05], dtype=torch.float64))
    assert not bool(result.blocked)
    assert float(result.effort) == pytest.approx(2 * step + 0.05)
    assert float(result.reward) == pytest.approx(
        -(float(result.distance) + 0.1 * float(result.effort))
    )
    torch.testing.assert_close(result.distance, sim.distance(result.q))
    wrapped = sim.step(
        torch.tensor([PI - 0.01, 0, 0], dtype=torch.float64), torch.tensor([0.1, 0, 0]).double()
    )
    assert float(wrapped.q[0]) == pytest.approx(-PI + 0.09)
    # a colliding start cannot move
    stuck = ArmSim("wall", dtype=torch.float64)
    start = torch.tensor([PI / 2, 0, 0], dtype=torch.float64)
    assert bool(stuck.collides(start))
    result = stuck.step(start, torch.full((3,), 0.1, dtype=torch.float64))
    assert bool(result.blocked) and torch.equal(result.q, start) and float(result.effort) == 0


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_a_one_segment_arm_stops_just_short_of_the_first_contact(dtype):
    # obstacle cell (9, 12): x ∈ [2, 3], y ∈ [0, 1]; a segment of length 2.5 turning
    # anticlockwise from -0.3 rad first touches the cell's corner (2, 0) at angle 0
    sim = ArmSim(_open(obstacles=[(9, 12)]), lengths=(2.5,), dtype=dtype, max_step=0.5)
    result = sim.step(torch.tensor([-0.3], dtype=dtype), torch.tensor([0.5], dtype=dtype))
    tolerance = sim.params.contact_tolerance
    assert bool(result.blocked)
    # stopped where the segment is within tolerance of the corner, never closer than half
    # of it: the distance from the corner (2, 0) to the segment is 2 sin(-angle)
    gap = 2 * math.sin(-float(result.q[0]))
    assert tolerance / 2 - 1e-5 <= gap <= tolerance + 1e-5
    # one more push into the obstacle does not move it; turning back does
    push = sim.step(result.q, torch.tensor([0.5], dtype=dtype))
    assert bool(push.blocked) and torch.equal(push.q, result.q)
    back = sim.step(result.q, torch.tensor([-0.5], dtype=dtype))
    assert not bool(back.blocked)
    torch.testing.assert_close(back.q, result.q - 0.5)


@pytest.mark.parametrize("backend", ["compiled", "eager"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("method", ["rectangles", "window"])
def test_no_executed_motion_collides_at_any_resolution(dtype, method, backend):
    # random maps, random states, long actions: every motion checked every 0.01 cell
    for seed in range(2):
        grid = random_map(16, 20, density=0.2, walls=3, seed=seed) if seed else "wall"
        sim = ArmSim(grid, dtype=dtype, collision=method, backend=backend)
        g = torch.Generator().manual_seed(seed)
        q = sim.sample_free(200, g)
        blocked = 0
        for _ in range(3):
            dq = (torch.rand(q.shape, generator=g, dtype=dtype) * 2 - 1) * 0.5
            result = sim.step(q, dq)
            assert not bool(dense_collides(sim, q, unwrapped(q, result.q)).any())
            blocked += int(result.blocked.sum())
            q = result.q
        moved, stopped = move(sim, q, (torch.rand(q.shape, generator=g, dtype=dtype) * 2 - 1) * 3)
        assert not bool(sim.collides(moved).any())
        assert blocked > 20 and int(stopped.sum()) > 20  # contacts happened


def test_a_motion_cut_in_two_stops_where_the_whole_one_does():
    # the same straight motion as one step or as two half steps: both stop at the first
    # contact, so within the contact tolerance of each other
    sim = ArmSim("wall", dtype=torch.float64)
    g = torch.Generator().manual_seed(2)
    q = sim.sample_free(2000, g)
    dq = (torch.rand(q.shape, generator=g, dtype=torch.float64) * 2 - 1) * sim.max_step
    whole = sim.step(q, dq)
    half = sim.step(sim.step(q, dq / 2).q, dq / 2)
    assert int(whole.blocked.sum()) > 50
    # a graze that comes within the tolerance band may count as a contact in one and not
    # the other (1 of these 2000 motions)
    assert int((whole.blocked != half.blocked).sum()) <= 2
    free = ~whole.blocked & ~half.blocked
    torch.testing.assert_close(half.q[free], whole.q[free], atol=1e-12, rtol=0)
    # both stop within the tolerance band of the same contact; along a shallow approach
    # that band is long (measured: median 6e-6, 99 % 1.4e-2, max 3.7e-2 cells)
    both = whole.blocked & half.blocked
    apart = (half.points[both] - whole.points[both]).norm(dim=-1).amax(-1)
    tolerance = sim.params.contact_tolerance
    assert float(apart.median()) < tolerance / 10
    assert float(apart.quantile(0.99)) < 20 * tolerance and float(apart.max()) < 50 * tolerance


def test_a_non_finite_action_or_state_leaves_the_arm_where_it_is():
    sim = ArmSim("wall")
    q = sim.sample_free(4, torch.Generator().manual_seed(0))
    dq = torch.full_like(q, 0.05)
    dq[1, 2] = float("nan")
    dq[2, 0] = float("inf")
    result = sim.step(q, dq)
    assert result.blocked.tolist() == [False, True, True, False]
    assert torch.equal(result.q[1:3], q[1:3]) and result.effort[1:3].tolist() == [0.0, 0.0]
    assert bool(torch.isfinite(result.q).all())
    bad = q.clone()
    bad[0, 0] = float("nan")
    out = sim.step(bad, torch.full_like(q, 0.05))
    assert bool(out.blocked[0]) and bool(out.q[0].isnan().any()) and not bool(out.blocked[3])


@pytest.mark.parametrize("backend", ["compiled", "eager"])
def test_no_tunnelling_through_a_one_cell_wall(backend):
    # a full-height wall one cell thick at x ∈ [4, 5]
    grid = _open(obstacles=[(r, 14) for r in range(20)], goal=(10, 3))
    sim = ArmSim(grid, dtype=torch.float64, backend=backend)
    g = torch.Generator().manual_seed(1)
    q = sim.sample_free(4000, g)
    for _ in range(10):  # sweep everything as fast as allowed, many times
        dq = (torch.rand(q.shape, generator=g, dtype=torch.float64) * 2 - 1) * 10
        result = sim.step(q, dq)
        assert bool((result.points[..., 0] < 4).all())  # nothing ever gets to or past the wall
        q = result.q
    assert not bool(sim.collides(q).any())


def test_reached_and_distance_with_per_arm_goals():
    sim = ArmSim("wall", dtype=torch.float64)
    # the tip at (-9, 0) lies left of the goal cell (10, 3), x ∈ [-7, -6], y ∈ [-1, 0]
    assert not bool(sim.reached(torch.tensor([PI, 0.0, 0.0], dtype=torch.float64)))
    x, y = sim.map.cell_center(10, 3)  # the goal cell's centre: reach it with one segment
    one = ArmSim("wall", lengths=(math.hypot(x, y),), dtype=torch.float64)
    q = torch.tensor([math.atan2(y, x)], dtype=torch.float64)
    assert bool(one.reached(q)) and float(one.distance(q)) == pytest.approx(0.0, abs=1e-9)
    goals = torch.tensor([[10, 3], [0, 0]])
    both = torch.stack([q, q])
    assert one.reached(both, goals).tolist() == [True, False]
    other = ArmSim(sim.map.with_goal((0, 0)), lengths=(math.hypot(x, y),), dtype=torch.float64)
    torch.testing.assert_close(one.distance(both, goals)[1], other.distance(q))


def test_sample_free_is_free_seeded_and_outside_the_goal():
    sim = ArmSim("wall")
    a = sim.sample_free(500, torch.Generator().manual_seed(3), outside_goal=True)
    b = sim.sample_free(500, torch.Generator().manual_seed(3), outside_goal=True)
    assert torch.equal(a, b) and a.shape == (500, 3)
    assert not bool(sim.collides(a).any()) and not bool(sim.reached(a).any())
    assert bool((a.abs() <= PI).all())


def test_bad_input_errors():
    sim = ArmSim("wall")
    with pytest.raises(ValueError, match=r"last dimension 3 \(joints\), got shape \(4, 2\)"):
        sim.step(torch.zeros(4, 2), torch.zeros(4, 2))
    with pytest.raises(TypeError, match="floating-point"):
        sim.collides(torch.zeros(3, dtype=torch.long))
    with pytest.raises(ValueError, match="does not broadcast"):
        sim.step(torch.zeros(4, 3), torch.zeros(5, 3))
    with pytest.raises(ValueError, match="integer tensor of \\(row, col\\)"):
        sim.distance(torch.zeros(3), goal=torch.tensor([1.5, 2.0]))
    with pytest.raises(ValueError, match="lengths must be positive"):
        ArmSim("wall", lengths=(3.0, -1.0))
    with pytest.raises(ValueError, match="max_step"):
        ArmSim("wall", max_step=0.0)
    with pytest.raises(ValueError, match="unknown collision method"):
        ArmSim("wall", collision="bvh")
    nogoal = ArmSim(from_text("....\n....\n....\n....\n", require_goal=False), lengths=(1.0,))
    with pytest.raises(ValueError, match="has no goal"):
        nogoal.distance(torch.zeros(1))


def test_obstacle_rectangles_cover_exactly_the_obstacle_cells():
    for seed in range(5):
        grid = random_map(12, 15, density=0.3, walls=2, seed=seed)
        boxes = obstacle_rectangles(grid.occupancy)
        h, w = grid.occupancy.shape
        covered = torch.zeros(h, w, dtype=torch.int64)
        for x0, y0, x1, y1 in boxes.tolist():
            cols = range(int(x0 + w / 2), int(x1 + w / 2))
            rows = range(int(h / 2 - y1), int(h / 2 - y0))
            for r in rows:
                for c in cols:
                    covered[r, c] += 1
        assert torch.equal(covered, grid.occupancy.long())  # every cell once, nothing else
    assert obstacle_rectangles(load_map("wall").occupancy).shape == (2, 4)
    assert obstacle_rectangles(load_map("open").occupancy).shape == (0, 4)


@pytest.mark.parametrize("method", ["rectangles", "window"])
def test_obstacle_index_tests_and_distances_directly(method):
    # one obstacle cell (9, 12): x ∈ [2, 3], y ∈ [0, 1]
    index = ObstacleIndex(_open(obstacles=[(9, 12)]).occupancy, 3.0, method, None, torch.float64)
    assert index.method == method
    t = partial(torch.tensor, dtype=torch.float64)
    x0, y0 = t([0.0, 0.0, 2.5, 0.0, 4.0]), t([0.0, -1.0, 2.0, 1.0, 0.0])
    x1, y1 = t([3.0, 3.0, 2.5, 1.0, 4.0]), t([0.0, -1.0, 3.0, 1.0, 2.0])
    # along the bottom edge (touches), 1 below, from 1 above the top, 1 left of it, 1 right
    assert index.segment_tests(x0, y0, x1, y1).tolist() == [True, False, False, False, False]
    zero = torch.zeros(5, dtype=torch.float64)
    right = zero + 1  # every segment slides rightwards at unit speed, no acceleration
    moving = Segments(x0, y0, x1, y1, right, zero, right, zero, zero, zero, right)
    hits, distance, (room,) = index.clearance(moving, t([0.0]), 0.0)
    assert hits.tolist() == [True, False, False, False, False]
    torch.testing.assert_close(distance, t([0.0, 1.0, 1.0, 1.0, 1.0]))
    # touching: no room; sliding past below or above, or moving away on the right: the
    # separating line never gets closer (unbounded); heading into it from the left: the
    # distance at unit speed
    # distance at unit speed.  The window method sees cells a cell away at most: its room
    # is capped at the first-order room for a distance of 1
    cap = 1.0 if method == "window" else math.inf
    torch.testing.assert_close(room, t([0.0, cap, cap, 1.0, cap]))
    floor = index.clearance(moving, t([0.25]), 0.0)[2][0]
    cap = 0.75 if method == "window" else math.inf
    torch.testing.assert_close(floor, t([0.0, cap, cap, 0.75, cap]))
