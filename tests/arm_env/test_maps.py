import pytest
import torch

from arm_env import MapFormatError, from_text, load_map, random_map, shipped_maps
from arm_env.world.maps import MAPS_DIR


def test_wall_map_is_the_spec_drawing():
    grid = load_map("wall")
    assert (grid.height, grid.width) == (20, 20)
    assert grid.goal == (10, 3)
    assert int(grid.occupancy.sum()) == 16
    assert grid.occupancy[0:6, 9:11].all() and grid.occupancy[8:12, 6].all()
    assert grid.to_text() == (MAPS_DIR / "wall.txt").read_text()
    assert sorted(grid.base_cells()) == [(9, 9), (9, 10), (10, 9), (10, 10)]
    assert grid.cell_center(10, 3) == (-6.5, -0.5)
    assert {"open", "wall"} <= set(shipped_maps())
    assert int(load_map("open").occupancy.sum()) == 0


def test_save_and_reload(tmp_path):
    grid = random_map(seed=3)
    path = grid.save(tmp_path / "m.txt")
    again = load_map(path)
    assert again == grid and torch.equal(again.occupancy, grid.occupancy)
    assert again.goal == grid.goal


@pytest.mark.parametrize(
    "text, where, what",
    [
        ("....\n...\n.G..\n....\n", "line 2, column 4", "ragged row"),
        ("....\n..x.\n.G..\n....\n", "line 2, column 3", "unknown character 'x'"),
        ("....\n....\n....\n....\n", "line 1, column 1", "no goal"),
        ("G...\n....\n....\n...G\n", "line 4, column 4", "several goals"),
        ("....\n.#..\n.G..\n....\n", "line 2, column 2", "base"),
        ("", "line 1, column 1", "empty"),
    ],
)
def test_malformed_maps_name_file_line_and_column(text, where, what):
    with pytest.raises(MapFormatError, match=what) as info:
        from_text(text, source="bad.txt")
    assert str(info.value).startswith(f"bad.txt, {where}:")


def test_malformed_file_error_names_the_path(tmp_path):
    path = tmp_path / "broken.txt"
    path.write_text("..\n.?\n")
    with pytest.raises(MapFormatError, match=r"broken.txt, line 2, column 2: unknown"):
        load_map(path)
    with pytest.raises(FileNotFoundError, match="no shipped map of that name.*open, .*wall"):
        load_map("nowhere")


def test_goal_rules():
    grid = from_text("....\n....\n....\n....\n", require_goal=False)
    assert grid.goal is None
    blocked = from_text("#...\n....\n....\n..G.\n")
    with pytest.raises(ValueError, match="is an obstacle"):
        blocked.with_goal((0, 0))
    with pytest.raises(ValueError, match="outside"):
        blocked.with_goal((4, 0))
    assert blocked.with_goal((0, 1)).goal == (0, 1)


def test_random_maps_are_seeded_and_usable():
    a, b = random_map(seed=7, density=0.1), random_map(seed=7, density=0.1)
    assert a == b and a != random_map(seed=8, density=0.1)
    assert float(a.occupancy.float().mean()) >= 0.08
    for r, c in a.base_cells():
        assert not a.occupancy[r, c]
    assert a.goal is not None and not a.occupancy[a.goal]
    with pytest.raises(ValueError, match="density"):
        random_map(density=1.5)
