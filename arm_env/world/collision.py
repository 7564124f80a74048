"""Exact segment-versus-obstacle tests, batched (obstacle cells are closed squares,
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
from typing import NamedTuple

import torch
from torch import Tensor

COLLISION_METHODS = ("auto", "rectangles", "window")


class Segments(NamedTuple):
    """Moving segments for :meth:`ObstacleIndex.clearance`, every field of one shape: the
    ends ``a`` (towards the base) and ``e``, their velocities (per unit of the motion
    parameter), bounds on their accelerations and a bound on the speed of every point."""

    xa: Tensor
    ya: Tensor
    xe: Tensor
    ye: Tensor
    vxa: Tensor
    vya: Tensor
    vxe: Tensor
    vye: Tensor
    acc_a: Tensor
    acc_e: Tensor
    speed: Tensor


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
        self.box_tensors = (
            tuple(
                torch.tensor(v, device=device, dtype=dtype or torch.float32).reshape(-1)
                for v in zip(*self.boxes)
            )
            if self.boxes
            else ()
        )
        # the window, grown by one cell for distances, never reads past the padding
        k = self.pad = self.window + 2
        padded = torch.zeros(self.height + 2 * k, self.width + 2 * k, dtype=torch.bool)
        padded[k:-k, k:-k] = occupancy.cpu()
        self.padded = padded.flatten().to(device)

    def hits(self, p0: Tensor, p1: Tensor) -> Tensor:
        """``(..., 2)`` segment ends → ``(...)``: does the segment touch an obstacle?"""
        return self.segment_tests(*_coordinates(p0, p1))

    def segment_tests(self, x0: Tensor, y0: Tensor, x1: Tensor, y1: Tensor) -> Tensor:
        """Segments given by their end coordinates (tensors of one shape, any shape) →
        ``hits`` of that shape.

        Elementwise throughout, one rectangle at a time (``rectangles``), so that the test
        fuses into one loop under ``torch.compile``."""
        if self.method == "window":
            return self._hits_window(x0, y0, x1, y1)
        hits = torch.zeros_like(x0, dtype=torch.bool)
        for cx, cy, ex, ey in self.boxes:  # centres and half sizes, Python floats
            hits = hits | _meets(x0, y0, x1, y1, cx, cy, ex, ey)
        return hits

    def clearance(self, sg: Segments, floors: Tensor, margin: float):
        """For moving segments (see :class:`Segments`, every field of one shape): ``hits``
        (the exact test of :meth:`segment_tests`), each segment's distance to the
        obstacles (0 where it touches one) and, for every floor of ``floors`` ``(F,)``, its
        room ``(F, ...)``: a ``τ`` such that no point of it comes within ``floor + margin`` of an
        obstacle — or, where it is already that close, closer than it is — while the motion
        parameter grows by up to ``τ``.

        The room is the larger of two bounds, both proven per obstacle box:

        - first order: the distance can shrink no faster than the segment's speed bound;
        - a separating line: the box lies on one side of the line normal to their closest
          pair (with the box's support, so any normal is valid), the segment — the hull of
          its two ends — on the other while both ends are; each end's signed distance to
          the line is bounded below by its value, its exact rate and the bound on the
          end's acceleration (a parabola).  Unlike the first bound, it lets an arm close to
          a wall move along or away from it in large steps.

        Every box at once, in a last dimension, and every floor in a first one: the cost
        of a measurement is a fixed number of tensor operations (for a few arms that
        number, not the arithmetic, is what it costs).  ``rectangles``: all rectangles.
        ``window``: the obstacle cells of the segment's window grown by one cell on every
        side; every other cell is at least one cell away, so distances are capped at 1 and
        the room at the first-order bound for 1."""
        cells = Segments(*(v[..., None] for v in sg))  # boxes in a last dimension
        if self.method == "window":
            hits = self._hits_window(sg.xa, sg.ya, sg.xe, sg.ye)
            (cx, cy, ex, ey), present = self._window_boxes(sg)
            meets = _meets(cells.xa, cells.ya, cells.xe, cells.ye, cx, cy, ex, ey) & present
            distance, rooms = _box_room(cells, cx, cy, ex, ey, floors, margin)
            distance = torch.where(present, torch.where(meets, 0.0, distance), 1.0)
            distance = distance.amin(-1).clamp_max(1.0)
            rooms = torch.where(present, torch.where(meets, 0.0, rooms), math.inf).amin(-1)
            floor = floors.view(-1, *([1] * sg.speed.dim()))
            return (
                hits,
                distance,
                torch.minimum(rooms, _first_order_room(1.0 - margin - floor, sg.speed)),
            )
        if not self.boxes:
            far = torch.full_like(sg.xa, math.inf)
            return (
                torch.zeros_like(sg.xa, dtype=torch.bool),
                far,
                far.expand(len(floors), *far.shape),
            )
        cx, cy, ex, ey = self.box_tensors  # (R,)
        meets = _meets(cells.xa, cells.ya, cells.xe, cells.ye, cx, cy, ex, ey)  # (..., R)
        gap, rooms = _box_room(cells, cx, cy, ex, ey, floors, margin)
        distance = torch.where(meets, 0.0, gap).amin(-1)
        return meets.any(-1), distance, torch.where(meets, 0.0, rooms).amin(-1)

    def _window_boxes(self, sg):
        """The cells of each segment's window grown by one cell on every side, as boxes
        ``(..., C)`` and whether each holds an obstacle."""
        h, w, k, pad = self.height, self.width, self.window, self.pad
        x0, y0, x1, y1 = (c[..., None] for c in (sg.xa, sg.ya, sg.xe, sg.ye))  # (..., 1)
        col0 = torch.ceil(torch.minimum(x0, x1) + w / 2).long() - 2
        row0 = torch.ceil(h / 2 - torch.maximum(y0, y1)).long() - 2
        offsets = torch.arange(k + 2, device=x0.device)
        cols = (col0 + offsets)[..., None, :]  # (..., 1, K+2)
        rows = (row0 + offsets)[..., :, None]  # (..., K+2, 1)
        pad_w = w + 2 * pad
        index = (rows.clamp(-pad, h + pad - 1) + pad) * pad_w + cols.clamp(-pad, w + pad - 1) + pad
        present = self.padded[index].flatten(-2)  # off the map reads as free
        cx = (cols.to(x0.dtype) - w / 2 + 0.5).expand(index.shape).flatten(-2)
        cy = (h / 2 - rows.to(x0.dtype) - 0.5).expand(index.shape).flatten(-2)
        return (cx, cy, 0.5, 0.5), present

    def _hits_window(self, x0: Tensor, y0: Tensor, x1: Tensor, y1: Tensor) -> Tensor:
        h, w, k, pad = self.height, self.width, self.window, self.pad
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
        pad_w = w + 2 * pad
        row_index = torch.where(row_ok, (rows.clamp(-pad, h + pad - 1) + pad) * pad_w, 0)
        col_index = torch.where(col_ok, cols.clamp(-pad, w + pad - 1) + pad, 0)
        blocked = self.padded[row_index[..., :, None] + col_index[..., None, :]]
        return (straddles & blocked).flatten(-2).any(-1)


def _meets(x0, y0, x1, y1, cx, cy, ex, ey) -> Tensor:
    """The separating-axis test of segments against a closed box (centre ``cx, cy``, half
    sizes ``ex, ey``)."""
    dx, dy = x1 - x0, y1 - y0
    ax, ay = dx.abs(), dy.abs()
    ux, uy = cx - (x0 + x1) / 2, cy - (y0 + y1) / 2  # centre from the midpoint
    apart_x = ux.abs() - (ex + ax / 2)
    apart_y = uy.abs() - (ey + ay / 2)
    # s = d × (centre - midpoint); over the corners s spans ± (|dx| ey + |dy| ex)
    return (apart_x <= 0) & (apart_y <= 0) & ((dx * uy - dy * ux).abs() <= ax * ey + ay * ex)


def _box_room(sg: Segments, cx, cy, ex, ey, floors: Tensor, margin: float):
    """Distance from moving segments to a box they do not meet and the room for each of
    the ``(F,)`` floors (see :meth:`ObstacleIndex.clearance`), ``(F, ...)``; meaningless
    where they meet."""
    dx, dy = sg.xe - sg.xa, sg.ye - sg.ya
    gap2, gx, gy = _closest(sg.xa, sg.ya, sg.xe, sg.ye, dx, dy, cx, cy, ex, ey)
    gap = gap2.sqrt()
    # the separating line's unit normal g; any unit vector is valid, because the box's
    # support h(g) = g·c + ex|gx| + ey|gy| keeps the whole box on its side
    safe = gap > 0
    scale = torch.where(safe, gap, 1.0)
    gx, gy = torch.where(safe, gx / scale, 1.0), torch.where(safe, gy / scale, 0.0)
    support = gx * cx + gy * cy + ex * gx.abs() + ey * gy.abs() + margin
    # both ends at once: (2, ...) signed distances to the line, their rates and bounds
    side = torch.stack([gx * sg.xa + gy * sg.ya, gx * sg.xe + gy * sg.ye]) - support
    rate = torch.stack([gx * sg.vxa + gy * sg.vya, gx * sg.vxe + gy * sg.vye])
    acc = torch.stack(torch.broadcast_tensors(sg.acc_a, sg.acc_e))
    floor = floors.view(-1, *([1] * side.dim()))  # (F, 1, …)
    line = _parabola_room(side - floor, rate, acc).amin(1)  # (F, ...)
    first = _first_order_room(gap - margin - floor[:, 0], sg.speed)
    return gap, torch.maximum(first, line)


_CORNERS = ((-1.0, -1.0, 1.0, 1.0), (-1.0, 1.0, -1.0, 1.0))  # x and y signs of a box's corners


def _closest(xa, ya, xe, ye, dx, dy, cx, cy, ex, ey):
    """Squared distance between a segment and a closed box that it does not meet, and the
    vector ``(gx, gy)`` from the box's closest point to the segment's.  Two disjoint convex
    polygons are closest at a vertex of one of them: a segment end to the box, or a box
    corner to the segment — all six candidates in a leading dimension."""
    px, py = torch.stack([xa, xe]), torch.stack([ya, ye])  # (2, ...) the ends
    end_x = px - torch.clamp(px, cx - ex, cx + ex)
    end_y = py - torch.clamp(py, cy - ey, cy + ey)
    corners = torch.tensor(_CORNERS, dtype=xa.dtype, device=xa.device)
    shape = (4,) + (1,) * max(xa.dim(), cx.dim())
    kx = cx + corners[0].view(shape) * ex  # (4, ...)
    ky = cy + corners[1].view(shape) * ey
    u = (((kx - xa) * dx + (ky - ya) * dy) / (dx * dx + dy * dy)).clamp(0, 1)
    corner_x, corner_y = xa + u * dx - kx, ya + u * dy - ky
    ox, oy = torch.broadcast_tensors(end_x, end_y)
    ox = torch.cat([ox, corner_x.expand(4, *ox.shape[1:])])
    oy = torch.cat([oy, corner_y.expand(4, *oy.shape[1:])])
    best, which = (ox * ox + oy * oy).min(0)
    which = which[None]
    return best, ox.gather(0, which)[0], oy.gather(0, which)[0]


def _first_order_room(gap: Tensor, speed: Tensor) -> Tensor:
    """How far a point whose distance to an obstacle is ``gap`` (less the floor) moves at a
    speed of at most ``speed`` before it could reach the floor: ``gap / speed`` (inf for a
    point that does not move)."""
    return torch.where(speed > 0, gap.clamp_min(0) / speed, math.inf)


def _parabola_room(gap: Tensor, rate: Tensor, acceleration: Tensor) -> Tensor:
    """The largest ``τ`` for which ``gap + rate·τ − acceleration·τ²/2`` stays at or above
    ``min(gap, 0)``: how far a point whose signed distance to a line is ``gap`` (less the
    floor), moving at ``rate`` towards (< 0) or away from it with bounded acceleration, can
    go without crossing the floor (or, below it, without losing ground)."""
    gap = gap.clamp_min(0)
    root = (rate * rate + 2 * acceleration * gap).sqrt()
    away = torch.where(acceleration > 0, (rate + root) / acceleration, math.inf)
    towards = 2 * gap / (root - rate)
    return torch.where(rate >= 0, away, towards)
