"""Plain per-arm Python/NumPy versions of the simulator's rules, for tests and benchmarks.

Nothing here is batched: one arm, one segment, one sub-step at a time, as a first
implementation would be written.  Never use it for real work.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np


def forward_kinematics(q: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """``(n,)`` → ``(n + 1, 2)`` points, base first."""
    points = [np.zeros(2)]
    angle = 0.0
    for qi, length in zip(q, lengths):
        angle += qi
        points.append(points[-1] + length * np.array([math.cos(angle), math.sin(angle)]))
    return np.stack(points)


def obstacle_boxes(occupancy: np.ndarray) -> np.ndarray:
    """``(M, 4)`` boxes ``x0, y0, x1, y1`` of the obstacle cells of an ``(H, W)`` map."""
    h, w = occupancy.shape
    rows, cols = np.nonzero(occupancy)
    x0 = cols - w / 2
    y0 = h / 2 - rows - 1
    return np.stack([x0, y0, x0 + 1, y0 + 1], 1).astype(np.float64)


def segment_hits_boxes(p0: np.ndarray, p1: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Liang–Barsky clipping of one segment against many closed boxes: ``(M,)`` bool."""
    hit = np.ones(len(boxes), dtype=bool)
    t_in = np.zeros(len(boxes))
    t_out = np.ones(len(boxes))
    for axis in (0, 1):
        lo, hi = boxes[:, axis], boxes[:, axis + 2]
        d = p1[axis] - p0[axis]
        if d == 0:
            hit &= (lo <= p0[axis]) & (p0[axis] <= hi)
            continue
        t1, t2 = (lo - p0[axis]) / d, (hi - p0[axis]) / d
        t_in = np.maximum(t_in, np.minimum(t1, t2))
        t_out = np.minimum(t_out, np.maximum(t1, t2))
    return hit & (t_in <= t_out)


def collides(q, lengths, occupancy, boxes=None) -> bool:
    h, w = occupancy.shape
    boxes = obstacle_boxes(occupancy) if boxes is None else boxes
    points = forward_kinematics(q, lengths)
    if np.any(np.abs(points[:, 0]) >= w / 2) or np.any(np.abs(points[:, 1]) >= h / 2):
        return True
    for p0, p1 in zip(points[:-1], points[1:]):
        if len(boxes) and segment_hits_boxes(p0, p1, boxes).any():
            return True
    return False


def collides_sampled(q, lengths, occupancy, samples: int = 4000) -> bool:
    """Collision by dense point sampling along every segment (misses grazing contacts)."""
    h, w = occupancy.shape
    points = forward_kinematics(q, lengths)
    t = np.linspace(0.0, 1.0, samples)[:, None]
    for p0, p1 in zip(points[:-1], points[1:]):
        along = p0 + t * (p1 - p0)
        if np.any(np.abs(along[:, 0]) >= w / 2) or np.any(np.abs(along[:, 1]) >= h / 2):
            return True
        cols = np.floor(along[:, 0] + w / 2).astype(int)
        rows = np.floor(h / 2 - along[:, 1]).astype(int)
        if occupancy[rows.clip(0, h - 1), cols.clip(0, w - 1)].any():
            return True
    return False


def step(q, dq, lengths, occupancy, max_step, substeps, boxes=None):
    """One control step of one arm: ``(new_q, blocked, effort)`` (angles not wrapped)."""
    boxes = obstacle_boxes(occupancy) if boxes is None else boxes
    q = np.asarray(q, dtype=np.float64)
    dq = np.clip(np.asarray(dq, dtype=np.float64), -max_step, max_step)
    if collides(q, lengths, occupancy, boxes):
        return q.copy(), True, 0.0
    last = q.copy()
    for k in range(1, substeps + 1):
        candidate = q + dq * (k / substeps)
        if collides(candidate, lengths, occupancy, boxes):
            return last, True, float(np.abs(last - q).sum())
        last = candidate
    return last, False, float(np.abs(last - q).sum())


def bfs_distance(occupancy: np.ndarray, goal: tuple[int, int]) -> np.ndarray:
    """Breadth-first search over free cells, 4-connected, from ``goal``; inf elsewhere."""
    h, w = occupancy.shape
    dist = np.full((h, w), math.inf)
    if occupancy[goal]:
        return dist
    dist[goal] = 0
    queue = deque([goal])
    while queue:
        r, c = queue.popleft()
        for nr, nc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            if 0 <= nr < h and 0 <= nc < w and not occupancy[nr, nc] and dist[nr, nc] == math.inf:
                dist[nr, nc] = dist[r, c] + 1
                queue.append((nr, nc))
    return dist


def smooth_distance(field: np.ndarray, point, unreachable: float) -> float:
    """One point's smoothed distance in an ``(H, W)`` field (``inf`` off the free space):
    bilinear between the four cell centres around it, a corner that is blocked, off the map
    or not connected to the point's own cell inside the block replaced by the mean of its
    usable edge neighbours (or by the own cell's value)."""
    h, w = field.shape
    x, y = point[0] + w / 2, h / 2 - point[1]
    col = min(max(math.floor(x), 0), w - 1)
    row = min(max(math.floor(y), 0), h - 1)
    if not math.isfinite(field[row, col]):
        return unreachable
    c0 = min(max(math.floor(x - 0.5), -1), w - 1)
    r0 = min(max(math.floor(y - 0.5), -1), h - 1)
    fx = min(max(x - 0.5 - c0, 0.0), 1.0)
    fy = min(max(y - 0.5 - r0, 0.0), 1.0)
    cells = [(r0, c0), (r0, c0 + 1), (r0 + 1, c0), (r0 + 1, c0 + 1)]
    value = [
        field[r, c] if 0 <= r < h and 0 <= c < w and math.isfinite(field[r, c]) else None
        for r, c in cells
    ]
    own = cells.index((row, col))
    edges = {0: (1, 2), 1: (0, 3), 2: (0, 3), 3: (1, 2)}
    usable = [k == own or (k in edges[own] and value[k] is not None) for k in range(4)]
    diagonal = 3 - own  # reached through a usable edge cell
    if value[diagonal] is not None and any(usable[k] for k in edges[own]):
        usable[diagonal] = True
    corners = []
    for k in range(4):
        if usable[k]:
            corners.append(value[k])
            continue
        near = [value[j] for j in edges[k] if usable[j]]
        corners.append(sum(near) / len(near) if near else field[row, col])
    top = corners[0] * (1 - fx) + corners[1] * fx
    bottom = corners[2] * (1 - fx) + corners[3] * fx
    return top * (1 - fy) + bottom * fy
