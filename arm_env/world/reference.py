"""Plain per-arm Python/NumPy versions of the simulator's rules, for tests and benchmarks.

Nothing here is batched: one arm, one segment, one obstacle box, one measurement at a
time, as a first implementation would be written, with geometry written independently of
the batched code (Liang–Barsky clipping, closest points between segments).  Never use it
for real work.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from arm_env.world import ccd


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


def closest_points(p0, p1, box) -> tuple[float, np.ndarray, np.ndarray]:
    """Distance between segment ``p0 p1`` and closed box ``x0, y0, x1, y1``, with the
    closest point of each (the segment's first): 0 and the segment's start if they meet,
    else the nearest of the closest pairs between the segment and the box's four edges."""
    if segment_hits_boxes(p0, p1, box[None])[0]:
        return 0.0, p0.copy(), p0.copy()
    x0, y0, x1, y1 = box
    corners = [np.array(c, dtype=float) for c in ((x0, y0), (x1, y0), (x1, y1), (x0, y1))]
    best = (math.inf, None, None)
    for k in range(4):
        a, b = _segment_pair(p0, p1, corners[k], corners[(k + 1) % 4])
        d = float(np.linalg.norm(a - b))
        if d < best[0]:
            best = (d, a, b)
    return best


def _segment_pair(p, q, r, s):
    """Closest points between segments ``p q`` and ``r s`` (not crossing): the smallest
    of the four end-to-segment projections."""

    def project(point, a, b):
        d = b - a
        u = min(max(float(np.dot(point - a, d) / np.dot(d, d)), 0.0), 1.0)
        return a + u * d

    pairs = [(p, project(p, r, s)), (q, project(q, r, s))]
    pairs += [(project(r, p, q), r), (project(s, p, q), s)]
    return min(pairs, key=lambda ab: float(np.linalg.norm(ab[0] - ab[1])))


def parabola_room(gap, rate, acceleration) -> float:
    """The largest ``τ`` with ``gap + rate τ − acceleration τ² / 2 ≥ min(gap, 0)``."""
    gap = max(gap, 0.0)
    if acceleration == 0:
        return math.inf if rate >= 0 else gap / -rate
    # the positive root of acceleration τ² / 2 − rate τ − gap = 0
    return (rate + math.sqrt(rate * rate + 2 * acceleration * gap)) / acceleration


EDGE_CLEAR = ccd.EDGE_CLEAR  # joints this far from the edge always leave it out


def measure(q, dq, lengths, occupancy, boxes, floor, margin, cap=None):
    """The measurement of continuous collision (:meth:`arm_env.ArmSim.advance`) at one
    configuration ``q`` moving by ``dq`` per unit of the motion parameter: ``(hits,
    clearance, room)``, one segment and one box at a time."""
    h, w = occupancy.shape
    phi = np.cumsum(q)
    omega = np.cumsum(dq)
    joints = [np.zeros(2)]
    speeds, accs, velocities = [], [0.0], [np.zeros(2)]
    for i, length in enumerate(lengths):
        joints.append(joints[-1] + length * np.array([math.cos(phi[i]), math.sin(phi[i])]))
        velocities.append(
            velocities[-1] + length * omega[i] * np.array([-math.sin(phi[i]), math.cos(phi[i])])
        )
        accs.append(accs[-1] + length * omega[i] ** 2)
        speeds.append((speeds[-1] if speeds else 0.0) + length * abs(omega[i]))
    hits = collides(q, lengths, occupancy)
    clearance, room = math.inf, math.inf
    edge_gap = [min(w / 2 - abs(p[0]), h / 2 - abs(p[1])) for p in joints]
    edge_room = []
    reach = np.concatenate([[0.0], np.cumsum(lengths)])
    for j, (p, v, a) in enumerate(zip(joints, velocities, accs)):
        if reach[j] <= min(h, w) / 2 - EDGE_CLEAR:  # never within EDGE_CLEAR of the edge
            edge_gap[j] = math.inf
            edge_room.append(math.inf)
            continue
        lines = [(w / 2 - p[0], -v[0]), (w / 2 + p[0], v[0]), (h / 2 - p[1], -v[1])]
        lines.append((h / 2 + p[1], v[1]))
        edge_room.append(min(parabola_room(g - margin - floor, r, a) for g, r in lines))

    def first_order(gap, speed):
        return max(gap, 0.0) / speed if speed > 0 else math.inf

    for k in range(len(lengths)):
        a, e = joints[k], joints[k + 1]
        edge = min(edge_gap[k], edge_gap[k + 1])
        segment_clear = edge
        segment_room = max(
            first_order(edge - margin - floor, speeds[k]), min(edge_room[k], edge_room[k + 1])
        )
        for box in boxes:
            d, on_segment, on_box = closest_points(a, e, box)
            if d == 0:
                segment_clear, segment_room = 0.0, 0.0
                continue
            if cap is not None and d >= cap:
                continue  # beyond the cap the first-order bound below covers it
            g = (on_segment - on_box) / d
            centre = (box[:2] + box[2:]) / 2
            half = (box[2:] - box[:2]) / 2
            support = g @ centre + half[0] * abs(g[0]) + half[1] * abs(g[1])
            line = min(
                parabola_room(g @ a - support - margin - floor, g @ velocities[k], accs[k]),
                parabola_room(g @ e - support - margin - floor, g @ velocities[k + 1], accs[k + 1]),
            )
            segment_clear = min(segment_clear, d)
            segment_room = min(segment_room, max(first_order(d - margin - floor, speeds[k]), line))
        if cap is not None:
            segment_clear = min(segment_clear, cap)
            segment_room = min(segment_room, first_order(cap - margin - floor, speeds[k]))
        clearance = min(clearance, segment_clear - margin)
        room = min(room, segment_room)
    return hits, clearance, room


def advance(q, dq, lengths, occupancy, tolerance, margin, boxes=None, cap=None):
    """Continuous collision of one arm along one straight motion, as
    :meth:`arm_env.ArmSim.advance` states it: ``(end, blocked)`` (not wrapped)."""
    boxes = obstacle_boxes(occupancy) if boxes is None else boxes
    q, dq = np.asarray(q, dtype=np.float64), np.asarray(dq, dtype=np.float64)
    floor = tolerance / 2
    hits, clearance, room = measure(q, dq, lengths, occupancy, boxes, floor, margin, cap)
    if hits or not clearance > 0:
        return q.copy(), True
    t = 0.0
    while True:
        t_try = min(t + room, 1.0)
        if t_try >= 1:
            return q + dq, False
        hits, new_clearance, new_room = measure(
            q + dq * t_try, dq, lengths, occupancy, boxes, floor, margin, cap
        )
        if new_clearance <= tolerance and clearance <= tolerance:
            if hits or not new_clearance > clearance + tolerance / 64:
                return q + dq * t, True  # in contact and not getting away: stays
        elif hits:
            return q + dq * t, True
        t, entered = t_try, new_clearance <= tolerance < clearance
        clearance, room = new_clearance, new_room
        if entered:
            return q + dq * t, True  # the first contact


def step(q, dq, lengths, occupancy, max_step, tolerance, margin, boxes=None, cap=None):
    """One control step of one arm: ``(new_q, blocked, effort)`` (angles not wrapped)."""
    q = np.asarray(q, dtype=np.float64)
    dq = np.clip(np.asarray(dq, dtype=np.float64), -max_step, max_step)
    end, blocked = advance(q, dq, lengths, occupancy, tolerance, margin, boxes, cap)
    return end, blocked, float(np.abs(end - q).sum())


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
