"""Exact segment-versus-obstacle tests, batched (SPEC §5: obstacle cells are closed squares,
touching one is a collision).

Both tests use the separating-axis theorem for a segment against a closed axis-aligned box:
they meet iff their extents overlap on x and on y and the box's corners do not all lie
strictly on one side of the segment's line.  With ``s(c) = d × (c − m)``, ``d = p1 − p0``
and ``m`` the segment's midpoint, a box with centre ``c`` and half sizes ``(ex, ey)`` has
its corners on both sides (or on the line) iff ``|s(c)| ≤ |dx|·ey + |dy|·ex``.

Two ways to enumerate the boxes, chosen per map by :class:`ObstacleIndex`:

- ``rectangles``: the obstacle cells merged into few maximal rectangles (the union of closed
  squares equals the union of the closed rectangles), every segment tested against all of
  them — cheapest when a map's obstacles are a few walls (``wall`` is 2 rectangles);
- ``window``: every segment tested against the K × K cells its bounding box can touch, read
  from a padded occupancy grid — a cost independent of how many obstacles the map has.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

COLLISION_METHODS = ("auto", "rectangles", "window")


def obstacle_rectangles(occupancy: Tensor) -> Tensor:
    """Greedy cover of the obstacle cells by disjoint maximal rectangles: ``(R, 4)`` world
    boxes ``x0, y0, x1, y1`` (a cell ``(row, col)`` spans ``x ∈ [col − W/2, col + 1 − W/2]``,
    ``y ∈ [H/2 − row − 1, H/2 − row]``)."""
    grid = occupancy.detach().cpu().bool().tolist()
    h, w = len(grid), len(grid[0])
    used = [[False] * w for _ in range(h)]
    boxes = []
    for r in range(h):  # runs once per map, over cells: plain loops are clearest
        for c in range(w):
            if not grid[r][c] or used[r][c]:
                continue
            c1 = c
            while c1 + 1 < w and grid[r][c1 + 1] and not used[r][c1 + 1]:
                c1 += 1
            r1 = r
            while r1 + 1 < h and all(
                grid[r1 + 1][j] and not used[r1 + 1][j] for j in range(c, c1 + 1)
            ):
                r1 += 1
            for i in range(r, r1 + 1):
                for j in range(c, c1 + 1):
                    used[i][j] = True
            boxes.append([c - w / 2, h / 2 - r1 - 1, c1 + 1 - w / 2, h / 2 - r])
    return torch.tensor(boxes, dtype=torch.float64).reshape(-1, 4)


def _coordinates(p0: Tensor, p1: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """``x0, y0, x1, y1`` as contiguous tensors: elementwise ops on strided views of the
    ``(..., 2)`` points run several times slower."""
    return tuple(c.contiguous() for c in (p0[..., 0], p0[..., 1], p1[..., 0], p1[..., 1]))


class ObstacleIndex:
    """A map's obstacles prepared for batched segment tests.

    Args:
        occupancy: ``(H, W)`` bool.
        max_length: the longest segment that will be tested (sets the window size).
        method: ``"auto"`` (rectangles when there are at most as many as window cells),
            ``"rectangles"`` or ``"window"``.
    """

    def __init__(
        self, occupancy: Tensor, max_length: float, method: str = "auto", device=None, dtype=None
    ) -> None:
        if method not in COLLISION_METHODS:
            raise ValueError(f"unknown collision method {method!r}; valid: {COLLISION_METHODS}")
        self.height, self.width = occupancy.shape
        # a segment of length L touches at most floor(L) + 2 cells along each axis
        self.window = math.floor(max_length) + 2
        rectangles = obstacle_rectangles(occupancy)
        if method == "auto":
            method = "rectangles" if rectangles.shape[0] <= self.window**2 else "window"
        self.method = method
        self.rectangles = rectangles.to(device=device, dtype=dtype or torch.float32)
        k = self.window
        padded = torch.zeros(self.height + 2 * k, self.width + 2 * k, dtype=torch.bool)
        padded[k:-k, k:-k] = occupancy.cpu()
        self.padded = padded.flatten().to(device)

    def hits(self, p0: Tensor, p1: Tensor) -> Tensor:
        """``(..., 2)`` segment ends → ``(...)``: does the segment touch an obstacle?"""
        if self.method == "rectangles":
            return self._hits_rectangles(p0, p1)
        return self._hits_window(p0, p1)

    def _hits_rectangles(self, p0: Tensor, p1: Tensor) -> Tensor:
        if self.rectangles.shape[0] == 0:
            return torch.zeros(p0.shape[:-1], dtype=torch.bool, device=p0.device)
        return self._rectangle_tests(p0, p1, with_gaps=False)[0].any(0)

    def _rectangle_columns(self, like: Tensor) -> list[Tensor]:
        """Centres and half sizes ``cx, cy, ex, ey`` of the rectangles, each ``(R, 1, …, 1)``
        against ``like``'s shape: rectangles lead, so the broadcast ops run over long
        contiguous rows."""
        shape = (-1,) + (1,) * like.dim()
        boxes = self.rectangles.to(like.dtype)
        centre = (boxes[:, :2] + boxes[:, 2:]) / 2
        half = (boxes[:, 2:] - boxes[:, :2]) / 2
        return [c.reshape(shape) for c in (*centre.unbind(-1), *half.unbind(-1))]

    def _rectangle_tests(self, p0: Tensor, p1: Tensor, with_gaps: bool):
        """``meets`` ``(R, ...)`` — segment against every rectangle, the separating-axis
        test in centre form — and, with ``with_gaps``, the squared distance between each
        segment's bounding box and each rectangle ``(R, ...)`` (0 where they overlap)."""
        x0, y0, x1, y1 = _coordinates(p0, p1)
        cx, cy, ex, ey = self._rectangle_columns(x0)
        dx, dy = x1 - x0, y1 - y0
        ax, ay = dx.abs(), dy.abs()
        ux = cx - (x0 + x1) / 2  # rectangle centre relative to the segment's midpoint
        uy = cy - (y0 + y1) / 2
        gap_x = ux.abs() - (ex + ax / 2)  # > 0: apart along x
        gap_y = uy.abs() - (ey + ay / 2)
        overlap = (gap_x <= 0) & (gap_y <= 0)
        # s = d × (centre - midpoint); over the corners s spans ± (|dx| ey + |dy| ex)
        s = dx * uy - dy * ux
        meets = overlap & (s.abs() <= ax * ey + ay * ex)
        if not with_gaps:
            return meets, None
        gap2 = gap_x.clamp_min(0).square() + gap_y.clamp_min(0).square()
        return meets, gap2

    def hits_and_clearance(self, p0: Tensor, p1: Tensor) -> tuple[Tensor, Tensor]:
        """Per segment, :meth:`hits` and a lower bound on the distance to the obstacles,
        sharing the work: the distance from the segment's bounding box to the nearest
        rectangle (``rectangles``; 0 when touching), or 0 for the ``window`` method (which
        knows only the cells near a segment)."""
        if self.method != "rectangles":
            return self.hits(p0, p1), p0.new_zeros(p0.shape[:-1])
        if self.rectangles.shape[0] == 0:
            nothing = torch.zeros(p0.shape[:-1], dtype=torch.bool, device=p0.device)
            return nothing, p0.new_full(p0.shape[:-1], math.inf)
        meets, gap2 = self._rectangle_tests(p0, p1, with_gaps=True)
        clearance = torch.where(meets, 0.0, gap2).amin(0).sqrt()
        return meets.any(0), clearance

    def _hits_window(self, p0: Tensor, p1: Tensor) -> Tensor:
        h, w, k = self.height, self.width, self.window
        x0, y0, x1, y1 = (c[..., None] for c in _coordinates(p0, p1))  # (..., 1)
        # the window starts at the column whose right edge is at or left of min x (a touch
        # counts), and at the row whose bottom edge is at or above max y
        col0 = torch.ceil(torch.minimum(x0, x1) + w / 2).long() - 1
        row0 = torch.ceil(h / 2 - torch.maximum(y0, y1)).long() - 1
        offsets = torch.arange(k, device=p0.device)
        cols, rows = col0 + offsets, row0 + offsets  # (..., K)
        left = cols.to(p0.dtype) - w / 2  # column c spans x ∈ [left, left + 1]
        bottom = h / 2 - rows.to(p0.dtype) - 1  # row r spans y ∈ [bottom, bottom + 1]
        col_ok = (torch.maximum(x0, x1) >= left) & (torch.minimum(x0, x1) <= left + 1)
        row_ok = (torch.maximum(y0, y1) >= bottom) & (torch.minimum(y0, y1) <= bottom + 1)
        # for a unit square s spans s(lower-left corner) + [lo, hi] with
        # lo = min(0, dx) + min(0, -dy), hi = max(0, dx) + max(0, -dy): test |s + mid| ≤ half
        dx, dy = x1 - x0, y1 - y0
        mid = (dx - dy) / 2
        half = (dx.abs() + dy.abs()) / 2
        across_row = dx * (bottom - y0) + mid  # (..., K)
        across_col = dy * (left - x0)
        s = across_row[..., :, None] - across_col[..., None, :]  # (..., K rows, K cols)
        straddles = s.abs() <= half[..., None]
        # a window row or column outside the bounding box reads padded cell 0 (free); cells
        # off the map read as free (leaving the map is tested separately)
        pad_w = w + 2 * k
        row_index = torch.where(row_ok, (rows.clamp(-k, h + k - 1) + k) * pad_w, 0)
        col_index = torch.where(col_ok, cols.clamp(-k, w + k - 1) + k, 0)
        blocked = self.padded[row_index[..., :, None] + col_index[..., None, :]]
        return (straddles & blocked).flatten(-2).any(-1)
