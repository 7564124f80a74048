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
        # centres and half sizes as Python floats: the tests use them as scalars
        self.boxes = [
            ((x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) / 2, (y1 - y0) / 2)
            for x0, y0, x1, y1 in rectangles.tolist()
        ]
        k = self.window
        padded = torch.zeros(self.height + 2 * k, self.width + 2 * k, dtype=torch.bool)
        padded[k:-k, k:-k] = occupancy.cpu()
        self.padded = padded.flatten().to(device)

    def hits(self, p0: Tensor, p1: Tensor) -> Tensor:
        """``(..., 2)`` segment ends → ``(...)``: does the segment touch an obstacle?"""
        return self.segment_tests(*_coordinates(p0, p1))[0]

    def segment_tests(
        self, x0: Tensor, y0: Tensor, x1: Tensor, y1: Tensor, clearance: bool = False
    ) -> tuple[Tensor, Tensor | None]:
        """Segments given by their end coordinates (tensors of one shape, any shape) →
        ``hits`` of that shape and, with ``clearance``, a lower bound on each segment's
        distance to the obstacles: the distance from its bounding box to the nearest
        rectangle (``rectangles``; 0 when touching), or 0 for the ``window`` method, which
        knows only the cells near a segment.

        Elementwise throughout, one rectangle at a time: under ``torch.compile`` the whole
        test becomes one fused loop."""
        if self.method == "window":
            hits = self._hits_window(x0, y0, x1, y1)
            return hits, (torch.zeros_like(x0) if clearance else None)
        hits = torch.zeros_like(x0, dtype=torch.bool)
        gap2 = torch.full_like(x0, math.inf) if clearance else None
        dx, dy = x1 - x0, y1 - y0
        ax, ay = dx.abs(), dy.abs()
        mx, my = (x0 + x1) / 2, (y0 + y1) / 2
        for cx, cy, ex, ey in self.boxes:  # centres and half sizes, Python floats
            ux, uy = cx - mx, cy - my  # rectangle centre relative to the segment's midpoint
            gap_x = ux.abs() - (ex + ax / 2)  # > 0: apart along x
            gap_y = uy.abs() - (ey + ay / 2)
            # s = d × (centre - midpoint); over the corners s spans ± (|dx| ey + |dy| ex)
            meets = (gap_x <= 0) & (gap_y <= 0) & ((dx * uy - dy * ux).abs() <= ax * ey + ay * ex)
            hits = hits | meets
            if clearance:
                apart = gap_x.clamp_min(0).square() + gap_y.clamp_min(0).square()
                gap2 = torch.minimum(gap2, torch.where(meets, 0.0, apart))
        return hits, (gap2.sqrt() if clearance else None)

    def _hits_window(self, x0: Tensor, y0: Tensor, x1: Tensor, y1: Tensor) -> Tensor:
        h, w, k = self.height, self.width, self.window
        x0, y0, x1, y1 = (c[..., None] for c in (x0, y0, x1, y1))  # (..., 1)
        device, dtype = x0.device, x0.dtype
        # the window starts at the column whose right edge is at or left of min x (a touch
        # counts), and at the row whose bottom edge is at or above max y
        col0 = torch.ceil(torch.minimum(x0, x1) + w / 2).long() - 1
        row0 = torch.ceil(h / 2 - torch.maximum(y0, y1)).long() - 1
        offsets = torch.arange(k, device=device)
        cols, rows = col0 + offsets, row0 + offsets  # (..., K)
        left = cols.to(dtype) - w / 2  # column c spans x ∈ [left, left + 1]
        bottom = h / 2 - rows.to(dtype) - 1  # row r spans y ∈ [bottom, bottom + 1]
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
