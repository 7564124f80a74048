"""Obstacle-aware distances (thesis §7.3.1–7.3.2).

- :func:`bfs_distance`: the grid Manhattan distance, a 4-connected breadth-first search over
  free cells from goal cells, for many goals at once; ``inf`` marks obstacles and cells that
  cannot reach the goal.
- :func:`smooth_distance`: that field made continuous at any point of the plane by bilinear
  interpolation between the four cell centres around the point, using only cells connected
  to the point's own cell inside that 2 × 2 block, so a value never leaks through an
  obstacle.  What it interpolates depends on the field only and is kept in a
  :func:`corner_table`, so that a lookup is one gather and a bilinear blend.
"""

from __future__ import annotations

import torch
from torch import Tensor

UNREACHABLE = float("inf")


def bfs_distance(occupancy: Tensor, goals: Tensor | tuple[int, int]) -> Tensor:
    """Steps from every cell to the goal cell, for one goal or a batch of goals.

    Args:
        occupancy: ``(H, W)`` bool, True on obstacles.
        goals: ``(row, col)`` or a ``(G, 2)`` integer tensor of goal cells.

    Returns:
        ``(H, W)`` (one goal) or ``(G, H, W)`` float32 distances; ``inf`` on obstacles and
        on cells with no free 4-connected path to the goal.  Each sweep advances every
        goal's frontier by one cell with tensor shifts (no loop over cells or goals).
    """
    single = not isinstance(goals, Tensor)
    goals = torch.as_tensor(goals, device=occupancy.device).reshape(-1, 2).long()
    h, w = occupancy.shape
    if bool(((goals < 0) | (goals >= torch.tensor([h, w], device=goals.device))).any()):
        raise ValueError(f"goal cells must lie inside the {h}×{w} map, got {goals.tolist()}")
    free = ~occupancy
    count = goals.shape[0]
    dist = torch.full((count, h, w), UNREACHABLE, device=occupancy.device)
    frontier = torch.zeros(count, h, w, dtype=torch.bool, device=occupancy.device)
    frontier[torch.arange(count, device=goals.device), goals[:, 0], goals[:, 1]] = True
    frontier &= free
    step = 0
    while bool(frontier.any()):  # at most H·W sweeps
        dist[frontier] = step
        grown = torch.zeros_like(frontier)
        grown[:, 1:] |= frontier[:, :-1]
        grown[:, :-1] |= frontier[:, 1:]
        grown[:, :, 1:] |= frontier[:, :, :-1]
        grown[:, :, :-1] |= frontier[:, :, 1:]
        frontier = grown & free & torch.isinf(dist)
        step += 1
    return dist[0] if single else dist


# corners of a 2 × 2 block in order (top-left, top-right, bottom-left, bottom-right), their
# edge neighbours inside the block, and the diagonal
_EDGE = ((1, 2), (0, 3), (0, 3), (1, 2))
_DIAGONAL = (3, 2, 1, 0)


def corner_table(field: Tensor) -> Tensor:
    """What :func:`smooth_distance` interpolates, for every 2 × 2 block of cell centres and
    each of its corners as the point's own cell: ``(..., H + 1, W + 1, 4, 5)`` for fields
    ``(..., H, W)`` — block ``(r0 + 1, c0 + 1)`` has top-left cell ``(r0, c0)``, ``r0`` from
    -1 — holding the four corner values and 1 where the own cell has a finite distance.

    A corner that is an obstacle, unreachable, off the map or not connected to the own cell
    inside the block takes the mean of its usable edge neighbours (or the own cell's value),
    so values never cross an obstacle.  The table depends on the field only: built once,
    every lookup is a gather and a bilinear blend.
    """
    h, w = field.shape[-2:]
    device = field.device
    r0 = torch.arange(-1, h, device=device)[:, None, None]  # (H + 1, 1, 1)
    c0 = torch.arange(-1, w, device=device)[None, :, None]  # (1, W + 1, 1)
    own = torch.arange(4, device=device)[None, None, :]  # (1, 1, 4)
    rows = torch.stack([r0, r0, r0 + 1, r0 + 1], -1).expand(h + 1, w + 1, 4, 4)
    cols = torch.stack([c0, c0 + 1, c0, c0 + 1], -1).expand(h + 1, w + 1, 4, 4)
    inside = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
    flat = field.reshape(*field.shape[:-2], h * w)
    index = rows.clamp(0, h - 1) * w + cols.clamp(0, w - 1)  # (H + 1, W + 1, 4 own, 4)
    values = flat[..., index]
    values = torch.where(inside, values, UNREACHABLE)
    free = torch.isfinite(values)
    is_own = torch.nn.functional.one_hot(own.expand(h + 1, w + 1, 4), 4).bool()
    own_value = torch.where(is_own, values, 0.0).sum(-1, keepdim=True)  # inf stays inf
    own_value = torch.where((is_own & ~free).any(-1, keepdim=True), UNREACHABLE, own_value)

    # usable corners: free and connected to the own cell inside the block
    edge_of_own = torch.zeros_like(is_own)
    for k in range(4):
        for j in _EDGE[k]:
            edge_of_own[..., j] |= is_own[..., k]
    usable = free & (is_own | edge_of_own)
    via_edge = torch.zeros_like(usable)  # the diagonal, reached through a usable edge cell
    for k in range(4):
        diagonal = is_own[..., _DIAGONAL[k]]
        via_edge[..., k] = diagonal & (usable[..., _EDGE[k][0]] | usable[..., _EDGE[k][1]])
    usable = usable | (free & via_edge)
    own_finite = torch.isfinite(own_value)
    safe_own = torch.where(own_finite, own_value, 0.0)
    filled = torch.where(usable, values, 0.0)
    fill = torch.empty_like(values)
    for k in range(4):
        a, b = _EDGE[k]
        total = filled[..., a] + filled[..., b]
        n = usable[..., a].to(values.dtype) + usable[..., b].to(values.dtype)
        fill[..., k] = torch.where(n > 0, total / n.clamp_min(1), safe_own[..., 0])
    corners = torch.where(usable, values, fill)
    return torch.cat([corners, own_finite.to(values.dtype)], -1)


def smooth_distance(
    field: Tensor,
    points: Tensor,
    goal_index: Tensor | None = None,
    unreachable: float = UNREACHABLE,
    table: Tensor | None = None,
) -> Tensor:
    """Continuous distance of world points ``(..., 2)`` in a distance field.

    ``field`` is one ``(H, W)`` field for all points, or a table ``(G, H, W)`` of fields with
    ``goal_index`` ``(...)`` picking each point's field.  Between the centres of the 2 × 2
    block of cells around a point the value is bilinear; a corner of the block that is an obstacle,
    unreachable or not connected to the point's own cell within the block takes the mean
    of its usable edge neighbours (or the own cell's value), so values never cross an
    obstacle.  A point in an obstacle or unreachable cell gets ``unreachable``; points off
    the map are clamped to its border cells.  ``table``: ``corner_table(field)``, when the
    caller keeps it (it is built from ``field`` otherwise).
    """
    h, w = field.shape[-2:]
    table = corner_table(field) if table is None else table
    x = points[..., 0] + w / 2  # map units, 0 … W from the left edge
    y = h / 2 - points[..., 1]  # 0 … H from the top edge
    col = x.floor().long().clamp(0, w - 1)
    row = y.floor().long().clamp(0, h - 1)
    gx, gy = x - 0.5, y - 0.5  # in cell-centre coordinates
    c0 = gx.floor().long().clamp(-1, w - 1)
    r0 = gy.floor().long().clamp(-1, h - 1)
    fx = (gx - c0).clamp(0, 1)
    fy = (gy - r0).clamp(0, 1)
    # the own cell is one of the block's corners: (row, col) is (r0 or r0 + 1, c0 or c0 + 1)
    own = (row > r0).long() * 2 + (col > c0).long()
    entry = ((r0 + 1) * (w + 1) + (c0 + 1)) * 4 + own
    if goal_index is not None:
        entry = entry + goal_index * ((h + 1) * (w + 1) * 4)
    found = table.reshape(-1, 5)[entry]  # (..., 5)
    top = found[..., 0] * (1 - fx) + found[..., 1] * fx
    bottom = found[..., 2] * (1 - fx) + found[..., 3] * fx
    value = top * (1 - fy) + bottom * fy
    return torch.where(found[..., 4] > 0, value, unreachable)
