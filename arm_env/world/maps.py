"""Grid maps (thesis §4.2.2): occupancy, goal cell, text files, a random generator.

A map file is plain text, one line per grid row, the first line the top row (largest y):
``.`` free, ``#`` obstacle, ``G`` the goal (a free cell).  Cell ``(row, col)`` covers
``x ∈ [col - W/2, col + 1 - W/2]``, ``y ∈ [H/2 - row - 1, H/2 - row]``; the arm's base is at
the origin, so on an even-sized map it sits on the corner shared by the four central cells.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

from torchfuzzy.distributed import atomic_write

MAPS_DIR = Path(__file__).resolve().parent / "maps"
#: the most cells a map may have a side: checked before any field is computed
MAX_SIDE = 1024
SYMBOLS = {".": False, "#": True, "G": False}


class MapFormatError(ValueError):
    """A malformed map file; the message names the file, line and column."""

    def __init__(self, source: str, line: int, column: int, message: str) -> None:
        super().__init__(f"{source}, line {line}, column {column}: {message}")
        self.source, self.line, self.column = source, line, column


@dataclass(frozen=True, eq=False)
class GridMap:
    """An ``H × W`` grid of unit cells with obstacles and (optionally) one goal cell.

    Attributes:
        occupancy: ``(H, W)`` bool, True on obstacles; row 0 is the top row.
        goal: ``(row, col)`` of the goal cell, or None.
        name: where the map came from (a shipped name, a path or ``"<text>"``).
    """

    occupancy: Tensor
    goal: tuple[int, int] | None = None
    name: str = "<map>"

    def __post_init__(self) -> None:
        grid = self.occupancy
        if not isinstance(grid, Tensor) or grid.dtype != torch.bool or grid.dim() != 2:
            shape = tuple(grid.shape) if isinstance(grid, Tensor) else type(grid).__name__
            kind = grid.dtype if isinstance(grid, Tensor) else ""
            raise ValueError(f"occupancy must be a 2-D bool tensor, got {kind} {shape}")
        height, width = grid.shape
        if height < 2 or width < 2:
            raise ValueError(f"a map needs at least 2×2 cells, got {height}×{width}")
        if height > MAX_SIDE or width > MAX_SIDE:
            raise ValueError(
                f"a {height}×{width} map is larger than {MAX_SIDE} cells a side (its distance "
                "fields and planner grow with the cells; the arm reaches a few cells)"
            )
        if self.goal is not None:
            row, col = self.goal
            if not (0 <= row < height and 0 <= col < width):
                raise ValueError(f"goal {self.goal} lies outside the {height}×{width} map")
            if bool(grid[row, col]):
                raise ValueError(f"goal {self.goal} is an obstacle cell")

    @property
    def height(self) -> int:
        return self.occupancy.shape[0]

    @property
    def width(self) -> int:
        return self.occupancy.shape[1]

    def base_cells(self) -> list[tuple[int, int]]:
        """Cells whose closed square contains the base (the origin): 4 on an even-sized map."""
        rows = _covering(self.height / 2, self.height)
        cols = _covering(self.width / 2, self.width)
        return [(r, c) for r in rows for c in cols]

    def cell_center(self, row: int, col: int) -> tuple[float, float]:
        return col + 0.5 - self.width / 2, self.height / 2 - row - 0.5

    def to_text(self) -> str:
        rows = []
        for r, line in enumerate(self.occupancy.tolist()):
            chars = ["#" if blocked else "." for blocked in line]
            if self.goal is not None and self.goal[0] == r:
                chars[self.goal[1]] = "G"
            rows.append("".join(chars))
        return "\n".join(rows) + "\n"

    def save(self, path: str | Path) -> Path:
        return atomic_write(path, self.to_text())  # the old file or the whole new one

    def with_goal(self, goal: tuple[int, int]) -> GridMap:
        row, col = goal
        return GridMap(self.occupancy, (row, col), self.name)  # checked there

    def __eq__(self, other: object) -> bool:
        return isinstance(other, GridMap) and self.to_text() == other.to_text()

    def __hash__(self) -> int:
        return hash(self.to_text())


def _covering(offset: float, size: int) -> list[int]:
    """Indices of the cells whose closed span contains coordinate ``offset`` (0 … size)."""
    low = math.floor(offset)
    cells = [low - 1, low] if float(offset).is_integer() else [low]
    return [i for i in cells if 0 <= i < size]


def from_text(text: str, source: str = "<text>", require_goal: bool = True) -> GridMap:
    """Parse map text (see the module docstring); errors name ``source``, line and column."""
    if not isinstance(text, str):
        raise TypeError(f"map text must be a str, got {type(text).__name__}")
    lines = text.splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise MapFormatError(source, 1, 1, "the map is empty")
    width = len(lines[0])
    goals: list[tuple[int, int]] = []
    rows = []
    for r, line in enumerate(lines):
        if len(line) != width:
            column = min(len(line), width) + 1
            raise MapFormatError(
                source, r + 1, column, f"ragged row: {len(line)} cells, the first row has {width}"
            )
        for c, ch in enumerate(line):
            if ch not in SYMBOLS:
                raise MapFormatError(
                    source, r + 1, c + 1, f"unknown character {ch!r} (use '.', '#' or 'G')"
                )
            if ch == "G":
                goals.append((r, c))
        rows.append([SYMBOLS[ch] for ch in line])
    if len(goals) > 1:
        (r, c) = goals[1]
        raise MapFormatError(source, r + 1, c + 1, f"several goals ({len(goals)}); a map has one")
    if require_goal and not goals:
        raise MapFormatError(source, 1, 1, "no goal cell 'G'")
    grid = GridMap(torch.tensor(rows, dtype=torch.bool), goals[0] if goals else None, source)
    for r, c in grid.base_cells():
        if rows[r][c]:
            raise MapFormatError(
                source, r + 1, c + 1, "the arm's base (the map centre) touches an obstacle"
            )
    return grid


def load_map(name_or_path: str | Path, require_goal: bool = True) -> GridMap:
    """A shipped map by name (``"wall"``, ``"open"``) or any map file by path."""
    if isinstance(name_or_path, GridMap):
        return name_or_path
    path = Path(name_or_path)
    shipped = MAPS_DIR / f"{name_or_path}.txt"
    if not path.is_file() and shipped.is_file():
        return from_text(shipped.read_text(), str(name_or_path), require_goal)
    if not path.is_file():
        names = ", ".join(sorted(p.stem for p in MAPS_DIR.glob("*.txt")))
        raise FileNotFoundError(
            f"no map file {str(path)!r} and no shipped map of that name ({names})"
        )
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as error:
        line = path.read_bytes()[: error.start].count(b"\n") + 1
        raise MapFormatError(
            str(path), line, 1, f"not a text map file ({error.reason} at byte {error.start})"
        ) from None
    return from_text(text, str(path), require_goal)


def shipped_maps() -> list[str]:
    return sorted(p.stem for p in MAPS_DIR.glob("*.txt"))


def random_map(
    height: int = 20,
    width: int = 20,
    density: float = 0.05,
    walls: int = 2,
    wall_length: tuple[int, int] = (3, 8),
    seed: int | None = None,
    goal: bool = True,
    base_clearance: int = 1,
) -> GridMap:
    """A seeded random map: ``walls`` straight wall segments (random length in
    ``wall_length``, horizontal or vertical), then single obstacle cells until ``density`` of
    the map is blocked; the cells within ``base_clearance`` of the base are kept free, and
    the goal is a random free cell reachable from the base cells."""
    from arm_env.world.distance import bfs_distance

    if height < 2 or width < 2:
        raise ValueError(f"a map needs at least 2×2 cells, got {height}×{width}")
    if not 0 <= density < 1:
        raise ValueError(f"density must lie in [0, 1), got {density}")
    low, high = wall_length
    if not (isinstance(low, int) and isinstance(high, int) and 1 <= low <= high):
        raise ValueError(
            f"wall_length must be (low, high) with 1 <= low <= high, got {wall_length}"
        )
    g = torch.Generator().manual_seed(
        seed if seed is not None else int(torch.randint(2**31, ()).item())
    )
    blocked = torch.zeros(height, width, dtype=torch.bool)

    def rand(n: int) -> int:
        return int(torch.randint(n, (), generator=g))

    for _ in range(walls):
        length = wall_length[0] + rand(wall_length[1] - wall_length[0] + 1)
        r, c = rand(height), rand(width)
        if rand(2):
            blocked[r, c : c + length] = True
        else:
            blocked[r : r + length, c] = True
    target = int(density * height * width)
    while int(blocked.sum()) < target:
        blocked[rand(height), rand(width)] = True
    probe = GridMap(blocked.clone())
    for r, c in probe.base_cells():
        r0, c0 = max(r - base_clearance, 0), max(c - base_clearance, 0)
        blocked[r0 : r + base_clearance + 1, c0 : c + base_clearance + 1] = False
    grid = GridMap(blocked, None, f"random(seed={seed})")
    if not goal:
        return grid
    r, c = grid.base_cells()[0]
    reachable = torch.isfinite(bfs_distance(blocked, (r, c)))
    for rb, cb in grid.base_cells():  # not the base cells themselves
        reachable[rb, cb] = False
    candidates = reachable.nonzero()
    if candidates.shape[0] == 0:
        raise ValueError("the random map has no free cell reachable from the base for a goal")
    row, col = candidates[rand(candidates.shape[0])].tolist()
    return GridMap(blocked, (row, col), grid.name)
