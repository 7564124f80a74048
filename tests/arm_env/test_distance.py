import math

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from arm_env import (
    ArmSim,
    bfs_distance,
    corner_table,
    from_text,
    load_map,
    random_map,
    smooth_distance,
)
from arm_env.world import reference as ref


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), density=st.floats(0.0, 0.4))
def test_bfs_matches_plain_python_bfs(seed, density):
    grid = random_map(12, 16, density=density, walls=3, seed=seed)
    occupancy = grid.occupancy
    goals = torch.tensor([grid.goal, (0, 0), (11, 15)])
    batched = bfs_distance(occupancy, goals)
    for g, goal in enumerate(goals.tolist()):
        expected = ref.bfs_distance(occupancy.numpy(), tuple(goal))
        np.testing.assert_array_equal(batched[g].numpy(), expected)
        np.testing.assert_array_equal(bfs_distance(occupancy, tuple(goal)).numpy(), expected)


def test_wall_field_goes_around_the_wall():
    grid = load_map("wall")
    field = bfs_distance(grid.occupancy, grid.goal)
    assert field[10, 3] == 0 and math.isinf(field[10, 6])
    assert field[10, 7] == 8  # around the end of the one-cell wall, not through it
    assert field[10, 5] == 2


def test_unreachable_cells_are_explicit():
    grid = from_text("....#.\n....#.\nG...#.\n....#.\n....#.\n....#.\n")
    field = bfs_distance(grid.occupancy, grid.goal)
    assert math.isinf(field[0, 5]) and field[0, 0] == 2
    sim = ArmSim(from_text("......\n......\n......\n......\n......\n.....G\n"), lengths=(1.0,))
    assert sim.unreachable == 36


def _points_in(grid, n, seed):
    g = torch.Generator().manual_seed(seed)
    x = (torch.rand(n, generator=g) - 0.5) * (grid.width - 1e-3)
    y = (torch.rand(n, generator=g) - 0.5) * (grid.height - 1e-3)
    return torch.stack([x, y], 1).double()


def test_smooth_distance_equals_bfs_at_cell_centres_and_stays_within_one():
    grid = random_map(seed=5, density=0.2)
    field = bfs_distance(grid.occupancy, grid.goal).double()
    rows, cols = torch.meshgrid(torch.arange(20), torch.arange(20), indexing="ij")
    centres = torch.stack([cols + 0.5 - 10, 10 - rows - 0.5], -1).double()
    value = smooth_distance(field, centres, unreachable=1e9)
    finite = torch.isfinite(field)
    torch.testing.assert_close(value[finite], field[finite])
    assert bool((value[~finite] == 1e9).all())
    points = _points_in(grid, 5000, 1)
    col = (points[:, 0] + 10).floor().long()
    row = (10 - points[:, 1]).floor().long()
    own = field[row, col]
    ok = torch.isfinite(own)
    smooth = smooth_distance(field, points, unreachable=1e9)
    assert bool(((smooth[ok] - own[ok]).abs() <= 1.0 + 1e-9).all())


def test_smooth_distance_never_leaks_through_an_obstacle():
    # two free cells touching only at a corner, far apart by path: the diagonal must not mix
    grid = from_text("G.....\n.#....\n#.....\n......\n......\n......\n")
    field = bfs_distance(grid.occupancy, grid.goal).double()
    assert field[1, 0] == 1 and field[2, 1] == 5
    near_corner = torch.tensor([[-2.02, 1.02]], dtype=torch.float64)  # in cell (1, 0)
    value = float(smooth_distance(field, near_corner, unreachable=99.0))
    assert value <= 1.5  # it stays with its own cell's distance, not pulled toward 5
    beside = torch.tensor([[-1.98, 0.98]], dtype=torch.float64)  # in cell (2, 1)
    assert float(smooth_distance(field, beside, unreachable=99.0)) >= 4.5


def test_smooth_distance_is_continuous_in_the_open():
    grid = load_map("open")
    field = bfs_distance(grid.occupancy, grid.goal).double()
    t = torch.linspace(0, 1, 2001, dtype=torch.float64)[:, None]
    line = torch.tensor([-8.7, 6.3]) * (1 - t) + torch.tensor([7.9, -8.1]) * t
    values = smooth_distance(field, line, unreachable=1e9)
    assert float(values.diff().abs().max()) < 0.02


def test_per_point_goal_table():
    sim = ArmSim("wall", dtype=torch.float64)
    table = sim.goal_table()
    assert table.shape == (400, 20, 20)
    points = _points_in(sim.map, 200, 2)
    goal_index = torch.full((200,), 10 * 20 + 3)
    torch.testing.assert_close(
        smooth_distance(table, points, goal_index, 1e9),
        smooth_distance(sim.goal_field, points, unreachable=1e9),
    )


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 10_000), density=st.floats(0.0, 0.4))
def test_smooth_distance_matches_the_per_point_reference(seed, density):
    grid = random_map(10, 14, density=density, walls=2, seed=seed)
    field = bfs_distance(grid.occupancy, grid.goal).double()
    g = torch.Generator().manual_seed(seed)
    points = (torch.rand(400, 2, generator=g, dtype=torch.float64) - 0.5) * 18  # some off-map
    points[:100] = torch.round(points[:100] * 2) / 2  # on grid lines and cell centres
    batched = smooth_distance(field, points, unreachable=1e9)
    expected = [ref.smooth_distance(field.numpy(), p.tolist(), 1e9) for p in points]
    np.testing.assert_allclose(batched.numpy(), expected, rtol=1e-12, atol=1e-12)
    # the corner table kept by the caller gives the same values
    table = corner_table(field)
    assert table.shape == (11, 15, 4, 5)
    assert torch.equal(smooth_distance(field, points, unreachable=1e9, table=table), batched)
