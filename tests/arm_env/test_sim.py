import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from arm_env import ArmSim, from_text, random_map, wrap_angle
from arm_env import reference as ref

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


def test_batched_step_equals_single_arms_and_the_numpy_reference():
    sim = ArmSim("wall", dtype=torch.float64)
    g = torch.Generator().manual_seed(0)
    q = sim.sample_free(200, g)
    dq = (torch.rand(200, 3, generator=g, dtype=torch.float64) * 2 - 1) * 0.4
    batch = sim.step(q, dq)
    for i in range(0, 200, 7):
        alone = sim.step(q[i], dq[i])
        for name in ("q", "points", "blocked", "reached", "distance", "effort", "reward"):
            torch.testing.assert_close(
                getattr(alone, name), getattr(batch, name)[i], rtol=0, atol=0
            )
    occupancy, lengths = sim.map.occupancy.numpy(), np.array(sim.params.lengths)
    blocked_count = 0
    for i in range(200):
        new_q, blocked, effort = ref.step(
            q[i].numpy(), dq[i].numpy(), lengths, occupancy, sim.max_step, sim.substeps
        )
        assert bool(batch.blocked[i]) == blocked
        blocked_count += blocked
        torch.testing.assert_close(
            batch.q[i], wrap_angle(torch.from_numpy(new_q)), atol=1e-12, rtol=0
        )
        assert float(batch.effort[i]) == pytest.approx(effort, abs=1e-12)
    assert 5 < blocked_count < 195  # the case mix exercises both outcomes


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
    assert sim.substeps == 12  # ⌈(π/20) · (9 + 6 + 3) / 0.25⌉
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


def test_no_tunnelling_through_a_one_cell_wall():
    # a full-height wall one cell thick at x ∈ [4, 5]
    grid = _open(obstacles=[(r, 14) for r in range(20)], goal=(10, 3))
    sim = ArmSim(grid, dtype=torch.float64)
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
    assert bool(sim.reached(torch.tensor([PI, 0.0, 0.0], dtype=torch.float64)) is not None)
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
