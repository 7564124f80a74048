"""The compiled backend of continuous collision (:mod:`arm_env.world.ccd`): one numba kernel runs
each arm's whole loop — measurements, jumps, coasting, every step of every action — and
the arms in parallel (``prange``) on as many threads as torch uses; :func:`step_batch` is
the whole control step of :meth:`ArmSim.step <arm_env.world.sim.ArmSim.step>` in one kernel.

Every expression mirrors one of the eager backend (``ContinuousCollision._measure``,
``ObstacleIndex.clearance``, ``_closest``, ``_box_room``, ``_parabola_room``,
``_first_order_room`` and the state machine of ``ContinuousCollision._iteration``), so that
in float64 the two take the same decisions and agree to the last bits of ``cos`` and
``sin`` (torch's vectorised ones and libm's may differ by an ulp).  Two things differ, and
neither changes a decision (see :func:`_measure` and :func:`_advance_arm`): a measurement
is one running minimum over segments and boxes that skips the pairs whose lower bounds
cannot lower it, and it is capped where its value no longer matters.  The kernels compute
in float64 whatever the simulator's dtype; a float32 simulator's states are rounded and
wrapped as torch wraps float32 tensors (:func:`_wrap_as`), after every control step.

Importing this module imports numba; the kernels compile on their first call (seconds; the
README gives the measured time) and are cached on disk beside this file (``cache=True``),
so a later process loads them in well under a second.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch
from numba import njit, prange
from torch import Tensor

from torchfuzzy._numba import LOCK, threads, use_threads

PI = math.pi
TWO_PI = 2 * math.pi
INF = math.inf
RECTANGLES, WINDOW = 0, 1
#: the rows of a measurement's scratch: points' x, y, velocities, acceleration bounds
#: (n + 1 points); segments' speed bounds, edge clearances and edge rooms (n)
X, Y, VX, VY, ACC, SPEED, EDGE, PR0, PR1 = range(9)


@njit(cache=True, error_model="numpy")
def _wrap(a):
    """``π − remainder(π − a, 2π)``, torch's ``remainder`` (fmod, then the divisor's sign)."""
    r = np.fmod(PI - a, TWO_PI)
    if r != 0.0 and r < 0.0:
        r += TWO_PI
    return PI - r


PI32, TWO_PI32 = np.float32(PI), np.float32(TWO_PI)


@njit(cache=True, error_model="numpy")
def _wrap_as(a, single):
    """A state's angle wrapped as the simulator stores it: in float64, or, for a float32
    simulator, rounded to float32 and wrapped in float32 arithmetic as torch wraps a
    float32 tensor (so that a control step's end is the same float32 state whether it is
    a step of :func:`step_batch` or one inside a longer motion of :func:`advance_batch`)."""
    if not single:
        return _wrap(a)
    x = np.float32(a)
    r = np.fmod(PI32 - x, TWO_PI32)
    if r != np.float32(0.0) and r < np.float32(0.0):
        r += TWO_PI32
    return np.float64(PI32 - r)


@njit(cache=True, error_model="numpy")
def _minimum(a, b):
    """``torch.minimum``: NaN if either is."""
    if a != a or b != b:
        return math.nan
    return a if a <= b else b


@njit(cache=True, error_model="numpy")
def _maximum(a, b):
    """``torch.maximum``: NaN if either is."""
    if a != a or b != b:
        return math.nan
    return a if a >= b else b


@njit(cache=True, error_model="numpy")
def _clamp(i, lo, hi):
    """An integer clamped to ``[lo, hi]``."""
    return lo if i < lo else (hi if i > hi else i)


@njit(cache=True, error_model="numpy")
def _first_order_room(gap, speed):
    if speed > 0.0:
        return (0.0 if gap < 0.0 else gap) / speed  # clamp_min(0) keeps a NaN
    return INF


@njit(cache=True, error_model="numpy")
def _parabola_room(gap, rate, acceleration):
    gap = 0.0 if gap < 0.0 else gap
    root = math.sqrt(rate * rate + 2.0 * acceleration * gap)
    if rate >= 0.0:
        if acceleration > 0.0:
            return (rate + root) / acceleration
        return INF
    return 2.0 * gap / (root - rate)


@njit(cache=True, error_model="numpy")
def _meets(x0, y0, x1, y1, cx, cy, ex, ey):
    dx, dy = x1 - x0, y1 - y0
    ax, ay = abs(dx), abs(dy)
    ux, uy = cx - (x0 + x1) / 2.0, cy - (y0 + y1) / 2.0
    apart_x = abs(ux) - (ex + ax / 2.0)
    apart_y = abs(uy) - (ey + ay / 2.0)
    return apart_x <= 0.0 and apart_y <= 0.0 and abs(dx * uy - dy * ux) <= ax * ey + ay * ex


@njit(cache=True, error_model="numpy")
def _candidate(best, bx, by, ox, oy):
    """The running minimum of squared distances, the first one kept on a tie."""
    d = ox * ox + oy * oy
    if d < best:
        return d, ox, oy
    return best, bx, by


@njit(cache=True, error_model="numpy")
def _box_room(
    xa, ya, xe, ye, vxa, vya, vxe, vye, acc_a, acc_e, speed, cx, cy, ex, ey, f0, f1, m, coast
):  # fmt: skip
    """Distance from a segment to a box it does not meet and its rooms for the two floors
    (the second, the coasting floor, only with ``coast``: 0 otherwise)."""
    dx, dy = xe - xa, ye - ya
    # the closest pair: a segment end to the box, or a box corner to the segment, in the
    # eager order (end a, end e, corners (-,-), (-,+), (+,-), (+,+))
    lo_x, hi_x, lo_y, hi_y = cx - ex, cx + ex, cy - ey, cy + ey
    ox = xa - _minimum(_maximum(xa, lo_x), hi_x)
    oy = ya - _minimum(_maximum(ya, lo_y), hi_y)
    best, gx, gy = ox * ox + oy * oy, ox, oy
    ox = xe - _minimum(_maximum(xe, lo_x), hi_x)
    oy = ye - _minimum(_maximum(ye, lo_y), hi_y)
    best, gx, gy = _candidate(best, gx, gy, ox, oy)
    length2 = dx * dx + dy * dy
    for k in range(4):
        kx = cx + (-ex if k < 2 else ex)
        ky = cy + (-ey if k % 2 == 0 else ey)
        u = ((kx - xa) * dx + (ky - ya) * dy) / length2
        u = _minimum(_maximum(u, 0.0), 1.0)
        best, gx, gy = _candidate(best, gx, gy, xa + u * dx - kx, ya + u * dy - ky)
    gap = math.sqrt(best)
    if gap > 0.0:
        gx, gy = gx / gap, gy / gap
    else:
        gx, gy = 1.0, 0.0
    support = gx * cx + gy * cy + ex * abs(gx) + ey * abs(gy) + m
    side_a = gx * xa + gy * ya - support
    side_e = gx * xe + gy * ye - support
    rate_a = gx * vxa + gy * vya
    rate_e = gx * vxe + gy * vye
    line0 = _line_room(side_a, side_e, rate_a, rate_e, acc_a, acc_e, f0)
    room0 = _maximum(_first_order_room(gap - m - f0, speed), line0)
    if not coast:
        return gap, room0, 0.0
    line1 = _line_room(side_a, side_e, rate_a, rate_e, acc_a, acc_e, f1)
    room1 = _maximum(_first_order_room(gap - m - f1, speed), line1)
    return gap, room0, room1


@njit(cache=True, error_model="numpy")
def _line_room(side_a, side_e, rate_a, rate_e, acc_a, acc_e, floor):
    """The room of a segment's two ends against a separating line, above ``floor``."""
    return _minimum(
        _parabola_room(side_a - floor, rate_a, acc_a), _parabola_room(side_e - floor, rate_e, acc_e)
    )


@njit(cache=True, error_model="numpy")
def _edge_room(px, py, vx, vy, a, hw, hh, floor):
    """The room of a joint against the four map edges (``hw``, ``hh``: the half sizes less
    the margin), above ``floor``."""
    return _minimum(
        _minimum(_parabola_room(hw - px - floor, -vx, a), _parabola_room(hw + px - floor, vx, a)),
        _minimum(_parabola_room(hh - py - floor, -vy, a), _parabola_room(hh + py - floor, vy, a)),
    )


@njit(cache=True, error_model="numpy")
def _hits_window(x0, y0, x1, y1, h, w, k, pad, padded):
    """The window method's exact test (``ObstacleIndex._hits_window``)."""
    col0 = int(math.ceil(_minimum(x0, x1) + w / 2.0)) - 1
    row0 = int(math.ceil(h / 2.0 - _maximum(y0, y1))) - 1
    dx, dy = x1 - x0, y1 - y0
    mid = (dx - dy) / 2.0
    half = (abs(dx) + abs(dy)) / 2.0
    pad_w = w + 2 * pad
    for i in range(k):
        row = row0 + i
        bottom = h / 2.0 - row - 1.0
        if not (_maximum(y0, y1) >= bottom and _minimum(y0, y1) <= bottom + 1.0):
            continue  # reads padded cell 0 (free)
        across_row = dx * (bottom - y0) + mid
        row_index = (_clamp(row, -pad, h + pad - 1) + pad) * pad_w
        for j in range(k):
            col = col0 + j
            left = col - w / 2.0
            if not (_maximum(x0, x1) >= left and _minimum(x0, x1) <= left + 1.0):
                continue
            s = across_row - dy * (left - x0)
            if abs(s) <= half and padded[row_index + _clamp(col, -pad, w + pad - 1) + pad]:
                return True
    return False


#: slack (cells) that keeps :func:`_separation` below every computed segment–box distance
#: (whose rounding is ~1e-13 cells on maps of at most a few thousand cells)
SLACK = 1e-9


@njit(cache=True, error_model="numpy")
def _separation(x0, y0, x1, y1, cx, cy, ex, ey):
    """A lower bound of the distance between a segment and a box (the gap between the box
    and the segment's bounding box, less :data:`SLACK`), and whether they may meet: the
    first two conditions of :func:`_meets`, computed by the same expressions."""
    apart_x = abs(cx - (x0 + x1) / 2.0) - (ex + abs(x1 - x0) / 2.0)
    apart_y = abs(cy - (y0 + y1) / 2.0) - (ey + abs(y1 - y0) / 2.0)
    sx, sy = _maximum(apart_x, 0.0), _maximum(apart_y, 0.0)
    return math.sqrt(sx * sx + sy * sy) - SLACK, apart_x <= 0.0 and apart_y <= 0.0


@njit(cache=True, error_model="numpy")
def _holds_obstacle(g, row, col):
    """Is cell ``(row, col)`` an obstacle (cells off the map read as free)?"""
    pad = g.pad
    index = (_clamp(row, -pad, g.h + pad - 1) + pad) * (g.w + 2 * pad)
    return g.padded[index + _clamp(col, -pad, g.w + pad - 1) + pad]


@njit(cache=True, error_model="numpy")
def _measure(q, dq, buf, g, coast, near_cap, room_cap, coast_cap):
    """One measurement of one arm (``ContinuousCollision._measure`` with
    ``ObstacleIndex.clearance``): hits, clearance and the rooms to the contact and coasting
    floors (the second only with ``coast``, else 0).  ``buf`` ``(9, n + 1)`` is scratch.

    The eager backend takes minima over boxes, then over segments; here every candidate
    goes into one running minimum (the same value: a minimum is exact and ``v − margin``
    is monotone), which starts at a cap: the clearance, room and coasting room returned
    are ``min(true value, cap)`` (``inf`` caps: the true values).  :func:`_advance_arm`
    sets caps above which every value leads it to the same decisions.  A segment–box pair
    that may not meet is skipped where a lower bound of its distance (:func:`_separation`)
    and that bound's first-order rooms already reach the running minima: its room is at
    least its first-order room (``max(first, line)``), which cannot fall below the bound's,
    so the minima are what measuring it would leave them."""
    n = q.shape[0]
    m, f0, f1, h, w = g.margin, g.f0, g.f1, g.h, g.w
    buf[X, 0] = buf[Y, 0] = buf[VX, 0] = buf[VY, 0] = buf[ACC, 0] = 0.0
    phi = omega = total = 0.0
    for i in range(n):
        phi += q[i]
        omega += dq[i]
        cos, sin = math.cos(phi), math.sin(phi)
        turn = omega * g.lengths[i]
        buf[X, i + 1] = buf[X, i] + cos * g.lengths[i]
        buf[Y, i + 1] = buf[Y, i] + sin * g.lengths[i]
        buf[VX, i + 1] = buf[VX, i] + -sin * turn
        buf[VY, i + 1] = buf[VY, i] + cos * turn
        buf[ACC, i + 1] = buf[ACC, i] + abs(turn) * abs(omega)
        total += abs(turn)
        buf[SPEED, i] = total
    if not math.isfinite(phi):  # a non-finite state (its angles' sum is not finite either)
        return False, math.nan, math.nan, math.nan  # is stuck, as eager measures it
    # the map edge: joints that can reach it (the base never does)
    hits = False
    hw, hh = w / 2.0 - m, h / 2.0 - m
    for j in range(n):
        if not g.reach[j]:
            buf[EDGE, j], buf[PR0, j], buf[PR1, j] = INF, INF, INF
            continue
        px, py, a = buf[X, j + 1], buf[Y, j + 1], buf[ACC, j + 1]
        buf[EDGE, j] = _minimum(w / 2.0 - abs(px), h / 2.0 - abs(py))
        hits = hits or buf[EDGE, j] <= 0.0
        vx, vy = buf[VX, j + 1], buf[VY, j + 1]
        buf[PR0, j] = _edge_room(px, py, vx, vy, a, hw, hh, f0)
        buf[PR1, j] = _edge_room(px, py, vx, vy, a, hw, hh, f1) if coast else 0.0
    # running minima: distance (before the margin), rooms of both floors
    near, room0, room1 = near_cap + m, room_cap, coast_cap if coast else 0.0
    for i in range(n):
        seg_edge = _minimum(buf[EDGE, i - 1], buf[EDGE, i]) if i > 0 else buf[EDGE, i]
        line0 = _minimum(buf[PR0, i - 1], buf[PR0, i]) if i > 0 else buf[PR0, i]
        speed = buf[SPEED, i]
        near = _minimum(near, seg_edge)
        room0 = _minimum(room0, _maximum(_first_order_room(seg_edge - m - f0, speed), line0))
        if coast:
            line1 = _minimum(buf[PR1, i - 1], buf[PR1, i]) if i > 0 else buf[PR1, i]
            room1 = _minimum(room1, _maximum(_first_order_room(seg_edge - m - f1, speed), line1))
        xa, ya, xe, ye = buf[X, i], buf[Y, i], buf[X, i + 1], buf[Y, i + 1]
        row0 = col0 = 0  # the window method's first cell (below)
        if g.method == WINDOW:
            row0 = int(math.ceil(h / 2.0 - _maximum(ya, ye))) - 2
            col0 = int(math.ceil(_minimum(xa, xe) + w / 2.0)) - 2
            # every cell beyond the window is a cell away at least: distance capped at 1
            hits = hits or _hits_window(xa, ya, xe, ye, h, w, g.k, g.pad, g.padded)
            near = _minimum(near, 1.0)
            room0 = _minimum(room0, _first_order_room(1.0 - m - f0, speed))
            if coast:
                room1 = _minimum(room1, _first_order_room(1.0 - m - f1, speed))
        # the boxes: every rectangle, or the obstacle cells of the segment's window grown
        # by one cell on every side (size × size cells from row0, col0)
        size = g.k + 2
        boxes = g.boxes.shape[0] if g.method == RECTANGLES else size * size
        for b in range(boxes):
            if g.method == RECTANGLES:
                cx, cy, ex, ey = g.boxes[b, 0], g.boxes[b, 1], g.boxes[b, 2], g.boxes[b, 3]
            else:
                row, col = row0 + b // size, col0 + b % size
                if not _holds_obstacle(g, row, col):
                    continue
                cx, cy, ex, ey = col - w / 2.0 + 0.5, h / 2.0 - row - 0.5, 0.5, 0.5
            bound, overlap = _separation(xa, ya, xe, ye, cx, cy, ex, ey)
            if not overlap and bound >= near:
                skip = _first_order_room(bound - m - f0, speed) >= room0
                if coast:
                    skip = skip and _first_order_room(bound - m - f1, speed) >= room1
                if skip:
                    continue  # cannot lower any minimum
            if _meets(xa, ya, xe, ye, cx, cy, ex, ey):
                hits = hits or g.method == RECTANGLES  # the window method's test is its own
                near, room0, room1 = 0.0, 0.0, 0.0
                continue
            gap, r0, r1 = _box_room(
                xa, ya, xe, ye, buf[VX, i], buf[VY, i], buf[VX, i + 1], buf[VY, i + 1],
                buf[ACC, i], buf[ACC, i + 1], speed, cx, cy, ex, ey, f0, f1, m, coast,
            )  # fmt: skip
            near, room0 = _minimum(near, gap), _minimum(room0, r0)
            if coast:
                room1 = _minimum(room1, r1)
    return hits, near - m, room0, room1


def _split(arms: int, count: int) -> tuple[int, int]:
    """Threads and chunks of arms for a batch: one thread below :data:`PARALLEL_ARMS` arms
    (waking a second costs more than it gains), else chunks that balance arms whose
    motions take different numbers of measurements."""
    if arms < PARALLEL_ARMS or count == 1:
        return 1, 1
    return count, min(arms, count * CHUNKS_PER_THREAD)


#: how far (in the motion parameter) the caps of :func:`_measure` lie beyond the values
#: at which a decision changes: far above rounding, so ``t + cap >= 1`` where it should be
CAP_SLACK = 1e-9
#: the smallest batch run on several threads
PARALLEL_ARMS = 256
#: chunks of arms per thread
CHUNKS_PER_THREAD = 8
#: rows of a chunk's scratch: the measurement's (see X … PR1), then q, dq, probe, and a
#: step's piece and end
SCRATCH_ROWS = 14


@njit(cache=True, error_model="numpy")
def _measure_chunk(c, chunks, q, dq, g, hits, nearest, rooms, scratch):
    """:func:`_measure` (both floors, uncapped) of the arms of chunk ``c``: configurations
    ``q`` ``(A, n)`` moving by ``dq`` ``(A, n)`` into ``hits``, ``nearest`` ``(A,)`` and
    ``rooms`` ``(2, A)``."""
    arms, n = q.shape
    buf, point, motion = scratch[:9], scratch[9, :n], scratch[10, :n]
    for a in range(c * arms // chunks, (c + 1) * arms // chunks):
        for j in range(n):
            point[j], motion[j] = q[a, j], dq[a, j]
        hits[a], nearest[a], rooms[0, a], rooms[1, a] = _measure(
            point, motion, buf, g, True, INF, INF, INF
        )
    return True


@njit(cache=True, error_model="numpy")
def measure_serial(q, dq, g, chunks, hits, nearest, rooms):
    scratch = np.empty((SCRATCH_ROWS, q.shape[1] + 1))
    for c in range(chunks):
        _measure_chunk(c, chunks, q, dq, g, hits, nearest, rooms, scratch)


@njit(cache=True, parallel=True, error_model="numpy")
def measure_parallel(q, dq, g, chunks, hits, nearest, rooms):
    scratch = np.empty((chunks, SCRATCH_ROWS, q.shape[1] + 1))
    for c in prange(chunks):
        _measure_chunk(c, chunks, q, dq, g, hits, nearest, rooms, scratch[c])


@njit(cache=True, error_model="numpy")
def _advance_arm(q, pieces, counts, ends, stops, dq, probe, buf, g):
    """One arm's actions from ``q`` ``(n,)`` (float64, overwritten): ``pieces`` ``(M, n)``,
    ``counts`` ``(M,)``; writes ``ends`` ``(M, n)`` and ``stops`` ``(M,)``; returns False
    where it ran out of measurements (never; a safeguard).  ``dq``, ``probe`` ``(n,)`` and
    ``buf`` ``(9, n + 1)`` are float64 scratch.  ``ContinuousCollision._iteration`` is the
    same state machine for a batch, one measurement at a time.

    Measurements are capped (see :func:`_measure`) where the value no longer changes a
    decision: a clearance beyond twice the tolerance is only compared with the tolerance;
    a room that reaches the step's end ends the step, whatever it is; a coasting room that
    covers every step left in the action lets them all coast."""
    actions, n = pieces.shape
    tolerance = g.tolerance
    measurements = 0
    for act in range(actions):
        bad = False
        for j in range(n):
            bad = bad or not math.isfinite(pieces[act, j])
        for j in range(n):
            dq[j] = 0.0 if bad else pieces[act, j]  # a non-finite step: no motion, blocked
        left, blocked, ahead, t = counts[act] - 1.0, bad, 0.0, 0.0
        while True:  # one step from q by dq: measure its start
            if measurements > g.max_measurements:
                return False
            measurements += 1
            # the coasting room serves only a step with more steps after it
            hits, near, room, coast_room = _measure(
                q, dq, buf, g, left > 0.0, 2.0 * tolerance, 1.0 + CAP_SLACK, left + 1.0 + CAP_SLACK
            )
            # a start that touches (or is within rounding of) an obstacle cannot move
            stopped = hits or not near > 0.0
            if not stopped:
                nearest = near
                ahead = _maximum(ahead, coast_room)
                while not t + room >= 1.0:  # advancing (a NaN room measures on, as eager does)
                    if measurements > g.max_measurements:
                        return False
                    measurements += 1
                    t_try = t + room
                    for j in range(n):
                        probe[j] = q[j] + dq[j] * t_try
                    hits, near, room_new, coast_room = _measure(
                        probe, dq, buf, g, left > 0.0, 2.0 * tolerance,
                        1.0 - t_try + CAP_SLACK, left + 1.0 - t_try + CAP_SLACK,
                    )  # fmt: skip
                    in_zone, was_in_zone = near <= tolerance, nearest <= tolerance
                    gains = near > nearest + tolerance / 64.0
                    lost = hits or not math.isfinite(near)  # never: the room is proven
                    if lost or (in_zone and was_in_zone and not gains):
                        stopped = True  # stays where it was
                        break
                    t, room, nearest = t_try, room_new, near
                    ahead = _maximum(ahead, t_try + coast_room)
                    if in_zone and not was_in_zone:
                        stopped = True  # the first contact: stops there
                        break
            if stopped:
                blocked = True
                # a step stopped where it began starts the next one from the same
                # configuration, which stops there too: the action's steps are done
                again = t == 0.0
                for j in range(n):
                    same = _wrap_as(q[j], g.single) == q[j]
                    again = again and (same or not math.isfinite(q[j]))
                if again:
                    left = 0.0
                if left > 0.0:  # the next step starts where this one stopped
                    for j in range(n):
                        q[j] = _wrap_as(q[j] + dq[j] * t, g.single)
                    t, ahead, left = 0.0, 0.0, left - 1.0
                    continue
                break
            # the step's room reaches its end
            if left > 0.0:
                for j in range(n):
                    q[j] = _wrap_as(q[j] + dq[j], g.single)
                left, ahead = left - 1.0, ahead - 1.0
                # coasting: whole steps proven to stay beyond the coasting floor
                while ahead >= 1.0 and left > 0.0:
                    for j in range(n):
                        q[j] = _wrap_as(q[j] + dq[j], g.single)
                    left, ahead = left - 1.0, ahead - 1.0
                if ahead >= 1.0 and left == 0.0:  # the last step, proven clear
                    t = 1.0
                    break
                t = 0.0
                continue
            t = 1.0
            break
        for j in range(n):
            probe[j] = q[j] + dq[j] * t  # the end, in float64 whatever the dtype of ends
            ends[act, j] = probe[j]
        stops[act] = blocked
        if act + 1 < actions:  # the next action starts where this one ended, wrapped
            for j in range(n):
                q[j] = _wrap_as(probe[j], g.single)
    return True


@njit(cache=True, error_model="numpy")
def _advance_chunk(c, chunks, q0, pieces, counts, g, ends, stops, scratch):
    """``ContinuousCollision.advance`` of the arms of chunk ``c``: ``q0`` ``(A, n)`` by
    ``pieces`` ``(A, M, n)`` and ``counts`` ``(A, M)`` into ``ends`` ``(A, M, n)`` (not
    wrapped) and ``stops`` ``(A, M)``; False where an arm did not converge."""
    arms, actions, n = pieces.shape
    buf, q, dq, probe = scratch[:9], scratch[9, :n], scratch[10, :n], scratch[11, :n]
    ok = True
    for a in range(c * arms // chunks, (c + 1) * arms // chunks):
        for j in range(n):
            q[j] = q0[a, j]
        ok &= _advance_arm(q, pieces[a], counts[a], ends[a], stops[a], dq, probe, buf, g)
    return ok


@njit(cache=True, error_model="numpy")
def advance_serial(q0, pieces, counts, g, chunks, ends, stops):
    scratch = np.empty((SCRATCH_ROWS, q0.shape[1] + 1))
    ok = True
    for c in range(chunks):
        ok &= _advance_chunk(c, chunks, q0, pieces, counts, g, ends, stops, scratch)
    return ok


@njit(cache=True, parallel=True, error_model="numpy")
def advance_parallel(q0, pieces, counts, g, chunks, ends, stops):
    scratch = np.empty((chunks, SCRATCH_ROWS, q0.shape[1] + 1))
    converged = np.ones(chunks, np.bool_)
    for c in prange(chunks):
        converged[c] = _advance_chunk(c, chunks, q0, pieces, counts, g, ends, stops, scratch[c])
    return converged.all()


@njit(cache=True, error_model="numpy")
def _smooth_distance(x, y, g, table, offset, unreachable):
    """``arm_env.world.distance.smooth_distance`` of one point: the bilinear blend of the four
    corner values found in ``table`` ``(…, 5)`` (:func:`~arm_env.world.distance.corner_table`,
    flattened; ``offset`` picks a goal's table) for the point's block and own cell."""
    if not (math.isfinite(x) and math.isfinite(y)):
        return unreachable
    h, w = g.h, g.w
    x, y = x + w / 2.0, h / 2.0 - y
    col = _clamp(int(math.floor(x)), 0, w - 1)
    row = _clamp(int(math.floor(y)), 0, h - 1)
    gx, gy = x - 0.5, y - 0.5
    c0 = _clamp(int(math.floor(gx)), -1, w - 1)
    r0 = _clamp(int(math.floor(gy)), -1, h - 1)
    fx = _minimum(_maximum(gx - c0, 0.0), 1.0)
    fy = _minimum(_maximum(gy - r0, 0.0), 1.0)
    own = (2 if row > r0 else 0) + (1 if col > c0 else 0)
    entry = ((r0 + 1) * (w + 1) + (c0 + 1)) * 4 + own + offset
    top = table[entry, 0] * (1 - fx) + table[entry, 1] * fx
    bottom = table[entry, 2] * (1 - fx) + table[entry, 3] * fx
    value = top * (1 - fy) + bottom * fy
    if not table[entry, 4] > 0.0 or not math.isfinite(value):
        return unreachable
    return value


@njit(cache=True, error_model="numpy")
def _step_chunk(c, chunks, q0, dq0, g, max_step, table, offsets, goals, weight, out, scratch):
    """``ArmSim.step`` of the arms of chunk ``c`` of ``q0`` by ``dq0`` ``(A, n)``: the clipped step,
    its continuous collision, the wrapped end (as :func:`_wrap_as` stores it: what follows
    is computed from the state the caller gets), the points, the smoothed distance
    of the tip to each arm's goal (``table`` rows from ``offsets`` ``(A,)`` or ``(1,)``,
    goal cells ``goals`` ``(A, 2)`` or ``(1, 2)``), reached, effort and reward, written into
    ``out`` = (new_q, points, blocked, reached, distance, effort, reward, unreachable)."""
    new_q, points, blocked, reached, distance, effort, reward, unreachable = out
    arms, n = q0.shape
    buf, q, dq = scratch[:9], scratch[9, :n], scratch[10, :n]
    probe, piece, end = scratch[11, :n], scratch[12:13, :n], scratch[13:14, :n]
    stop, count = np.zeros(1, np.bool_), np.ones(1)
    ok = True
    for a in range(c * arms // chunks, (c + 1) * arms // chunks):
        for j in range(n):  # clipped, but a non-finite command stays non-finite
            v = dq0[a, j]
            piece[0, j] = _minimum(_maximum(v, -max_step), max_step) if math.isfinite(v) else v
            q[j] = q0[a, j]
        ok &= _advance_arm(q, piece, count, end, stop, dq, probe, buf, g)
        blocked[a] = stop[0]
        spent = 0.0
        for j in range(n):
            spent += abs(end[0, j] - q0[a, j])
        spent = spent if math.isfinite(spent) else 0.0
        phi = x = y = 0.0
        points[a, 0, 0] = points[a, 0, 1] = 0.0
        for j in range(n):
            angle = _wrap_as(end[0, j], g.single)
            new_q[a, j] = angle
            phi += angle
            x += math.cos(phi) * g.lengths[j]
            y += math.sin(phi) * g.lengths[j]
            points[a, j + 1, 0], points[a, j + 1, 1] = x, y
        i = a if offsets.shape[0] > 1 else 0
        d = _smooth_distance(x, y, g, table, offsets[i], unreachable)
        distance[a], effort[a], reward[a] = d, spent, -(d + weight * spent)
        left = goals[i, 1] - g.w / 2.0
        top = g.h / 2.0 - goals[i, 0]
        reached[a] = x >= left and x <= left + 1.0 and y <= top and y >= top - 1.0
    return ok


@njit(cache=True, error_model="numpy")
def step_serial(q0, dq0, g, chunks, max_step, table, offsets, goals, weight, out):
    scratch = np.empty((SCRATCH_ROWS, q0.shape[1] + 1))
    ok = True
    for c in range(chunks):
        ok &= _step_chunk(
            c, chunks, q0, dq0, g, max_step, table, offsets, goals, weight, out, scratch
        )
    return ok


@njit(cache=True, parallel=True, error_model="numpy")
def step_parallel(q0, dq0, g, chunks, max_step, table, offsets, goals, weight, out):
    scratch = np.empty((chunks, SCRATCH_ROWS, q0.shape[1] + 1))
    converged = np.ones(chunks, np.bool_)
    for c in prange(chunks):
        converged[c] = _step_chunk(
            c, chunks, q0, dq0, g, max_step, table, offsets, goals, weight, out, scratch[c]
        )
    return converged.all()


#: the batch kernels, serial and parallel (see :func:`torchfuzzy._numba.variants`)
MEASURE = {False: measure_serial, True: measure_parallel}
ADVANCE = {False: advance_serial, True: advance_parallel}
STEP = {False: step_serial, True: step_parallel}


class Geometry(NamedTuple):
    """What the kernels know of an arm and its map (every field of :class:`CompiledCollision`
    in one argument)."""

    lengths: np.ndarray  # (n,) float64
    reach: np.ndarray  # (n,) bool: the joints that can come within EDGE_CLEAR of the edge
    h: int
    w: int
    margin: float
    tolerance: float
    f0: float  # the contact floor
    f1: float  # the coasting floor
    method: int  # RECTANGLES or WINDOW
    boxes: np.ndarray  # (R, 4) centres and half sizes of the rectangles
    k: int  # the window size
    pad: int
    padded: np.ndarray  # the padded occupancy, flattened
    single: bool  # states are float32 (see _wrap_as)
    # an arm that needs more measurements than this is reported as not converging (never:
    # the eager backend's guard, ContinuousCollision.max_measurements)
    max_measurements: int


class CompiledCollision:
    """The compiled backend of a :class:`~arm_env.world.ccd.ContinuousCollision`: its geometry
    as NumPy arrays, the kernels called on zero-copy views of CPU tensors of the
    simulator's dtype (the kernels compute in float64 and write in that dtype)."""

    def __init__(self, engine) -> None:
        obstacles = engine.obstacles
        self.dtype = engine.dtype
        floors = engine.floors.double()
        self.geometry = Geometry(
            lengths=engine.lengths.detach().cpu().double().numpy(),
            reach=engine.edge_reachable.cpu().numpy(),
            h=int(engine.height),
            w=int(engine.width),
            margin=float(engine.margin),
            tolerance=float(engine.tolerance),
            f0=float(floors[0]),
            f1=float(floors[1]),
            method=WINDOW if obstacles.method == "window" else RECTANGLES,
            boxes=np.array(obstacles.boxes, dtype=np.float64).reshape(-1, 4),
            k=int(obstacles.window),
            pad=int(obstacles.pad),
            padded=obstacles.padded.cpu().numpy(),
            single=self.dtype == torch.float32,
            max_measurements=int(engine.max_measurements),
        )
        # compile (or load from numba's cache) now, on one arm: a build failure surfaces
        # when the simulator is made, where auto can still fall back to eager
        one = torch.zeros(1, engine.n_joints, dtype=self.dtype)
        self.advance(one, one[:, None], torch.ones(1, 1, dtype=self.dtype))
        self.measure(one, one)

    def _split(self, arms: int) -> tuple[bool, int]:
        """Whether a batch runs in parallel (torch's intra-op threads at most, set as
        numba's) and in how many chunks."""
        count, chunks = _split(arms, threads())
        return use_threads(count), chunks

    def advance(self, q: Tensor, steps: Tensor, counts: Tensor) -> tuple[Tensor, Tensor]:
        ends = torch.empty(steps.shape, dtype=self.dtype)
        stops = torch.empty(steps.shape[:-1], dtype=torch.bool)
        with LOCK:
            parallel, chunks = self._split(q.shape[0])
            converged = ADVANCE[parallel](
                _array(q), _array(steps), _array(counts), self.geometry, chunks, ends.numpy(),
                stops.numpy(),
            )  # fmt: skip
        _check(converged)
        return ends, stops

    def measure(self, q: Tensor, dq: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        arms = q.shape[0]
        hits = torch.empty(arms, dtype=torch.bool)
        nearest, rooms = torch.empty(arms, dtype=self.dtype), torch.empty(2, arms, dtype=self.dtype)
        with LOCK:
            parallel, chunks = self._split(arms)
            MEASURE[parallel](
                _array(q), _array(dq), self.geometry, chunks, hits.numpy(), nearest.numpy(),
                rooms.numpy(),
            )  # fmt: skip
        return hits, nearest, rooms

    def step(
        self, q: Tensor, dq: Tensor, max_step: float, table: Tensor, offsets: Tensor,
        goals: Tensor, weight: float, unreachable: float,
    ) -> tuple[Tensor, ...]:  # fmt: skip
        """The fused control step (:func:`step_batch`) of ``q`` and ``dq`` ``(..., n)``: the
        fields of :class:`~arm_env.world.sim.StepResult` in order, with ``q``'s batch shape."""
        shape, n = q.shape[:-1], q.shape[-1]
        out = (
            torch.empty(*shape, n, dtype=self.dtype),
            torch.empty(*shape, n + 1, 2, dtype=self.dtype),
            torch.empty(shape, dtype=torch.bool),
            torch.empty(shape, dtype=torch.bool),
            *(torch.empty(shape, dtype=self.dtype) for _ in range(3)),
        )
        rows = (v.numpy().reshape(-1, *v.shape[len(shape) :]) for v in out)
        q, dq = _array(q).reshape(-1, n), _array(dq).reshape(-1, n)
        with LOCK:
            parallel, chunks = self._split(q.shape[0])
            converged = STEP[parallel](
                q, dq, self.geometry, chunks, max_step, table.numpy(),
                offsets.numpy(), goals.numpy(), weight, (*rows, unreachable),
            )  # fmt: skip
        _check(converged)
        return out


def _check(converged: bool) -> None:
    if not converged:
        raise RuntimeError("continuous collision did not converge (please report)")


def _array(x: Tensor) -> np.ndarray:
    """A C-contiguous NumPy view of a CPU tensor (a copy only where it is not contiguous)."""
    return x.detach().contiguous().numpy()
