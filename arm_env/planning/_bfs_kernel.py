"""The planner's breadth-first search, compiled: one queue over the grid, each state
popped once and each of its moves' predecessors tried once — ``(2 reach + 1)^n − 1``
checks per state, where the sweep of :func:`arm_env.planning.planner._bfs_sweeps` rolls
the whole grid once per move and step.  The two give the same table (tested); this one
takes 0.30 s for a whole search of ``wall``'s 80³ grid against the sweeps' 1.44 s (and
stops early where only some states are needed), which with the goal's entry compiled too
lets the harness plan every goal of a map (goal-conditioned control).

Importing this module imports numba; the kernel compiles on first use and is cached on disk.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

UNREACHED = -1


@njit(cache=True, nogil=True)
def _search(goal, entry, allowed, moves, free, side, needed, extra):  # pragma: no cover
    """``goal``, ``entry``, ``free``: flat bool ``(S,)``; ``allowed`` ``(K, S)``; ``moves``
    ``(K, n)`` grid steps; ``side`` points per joint.  Returns int32 ``(S,)`` steps.

    ``needed`` (flat bool, or empty: all): the search may stop ``extra`` steps after the
    step that labels the last needed state; states farther than that stay unlabelled."""
    size = free.shape[0]
    k_moves, n = moves.shape
    steps = np.full(size, UNREACHED, dtype=np.int32)
    queue = np.empty(size, dtype=np.int64)
    head = tail = 0
    for s in range(size):
        if goal[s] and free[s]:
            steps[s] = 0
            queue[tail] = s
            tail += 1
    # the states one off-grid step from the goal count 1 (the sweep's `entry` joins its
    # first frontier): queued behind the goal layer, ahead of what the goal layer reaches,
    # so that the queue stays in order of steps
    for s in range(size):
        if entry[s] and free[s] and steps[s] == UNREACHED:
            steps[s] = 1
            queue[tail] = s
            tail += 1
    digits = np.empty(n, dtype=np.int64)
    reach = 0
    offsets = np.zeros(k_moves, dtype=np.int64)  # each move's flat offset, unwrapped
    for k in range(k_moves):
        for j in range(n):
            offsets[k] = offsets[k] * side + moves[k, j]
            reach = max(reach, abs(moves[k, j]))
    remaining = 0
    for s in range(needed.shape[0]):
        remaining += needed[s] and steps[s] == UNREACHED
    stop = 2**31 - 1  # the last step to label
    if needed.shape[0] and remaining == 0:
        stop = 1 + extra
    while head < tail:
        s = queue[head]
        head += 1
        if steps[s] + 1 > stop:
            break
        rest = s  # s's grid index, last joint fastest
        interior = True  # no move from s wraps around: its predecessors by flat offsets
        for j in range(n - 1, -1, -1):
            digits[j] = rest % side
            rest //= side
            interior = interior and reach <= digits[j] < side - reach
        d = steps[s] + 1
        for k in range(k_moves):
            if interior:
                p = s - offsets[k]
            else:
                p = 0  # the predecessor p with p + move_k = s
                for j in range(n):
                    p = p * side + (digits[j] - moves[k, j]) % side
            if steps[p] == UNREACHED and allowed[k, p] and free[p]:
                steps[p] = d
                queue[tail] = p
                tail += 1
                if needed.shape[0] and needed[p]:
                    remaining -= 1
                    if remaining == 0:
                        stop = d + extra
    return steps


def bfs(goal, allowed, moves, free, entry=None, needed=None, extra=2):
    """:func:`_search` for torch tensors of the planner's shapes (``goal``, ``free``,
    ``entry``, ``needed`` ``(M,) * n``; ``allowed`` ``(K,) + (M,) * n``) → int32 steps
    ``(M,) * n``.  It holds no lock of Python's: two searches run on two threads at once."""
    import torch

    shape = tuple(goal.shape)
    flat = lambda t: np.ascontiguousarray(t.reshape(-1).cpu().numpy())  # noqa: E731
    entry_np = flat(entry) if entry is not None else np.zeros(goal.numel(), dtype=np.bool_)
    allowed_np = np.ascontiguousarray(allowed.reshape(allowed.shape[0], -1).cpu().numpy())
    moves_np = np.ascontiguousarray(moves.cpu().numpy().astype(np.int64))
    needed_np = flat(needed) if needed is not None else np.zeros(0, dtype=np.bool_)
    steps = _search(flat(goal), entry_np, allowed_np, moves_np, flat(free), shape[0], needed_np,
                    int(extra))  # fmt: skip
    return torch.from_numpy(steps).reshape(shape).to(goal.device)


@njit(cache=True)
def _inside_row(s, q, lengths, lattice, step, turns, left, top, margin, at, out):  # noqa: E501  # pragma: no cover
    """State ``q[s]``: the moves of the lattice ``{−lattice … lattice}^n`` (without the zero
    move; index ``k`` in lattice order, the last joint fastest) that might put the tip
    within ``margin`` of the goal's square ``[left, left + 1] × [top − 1, top]``; counted,
    or (``at >= 0``) written to ``out[at:]``.

    The segments' absolute angles move by whole multiples of the lattice step, so the
    state's segment vectors are tabled once per multiple (``turns``: the cosine and sine of
    each multiple of ``step``) and a move costs additions only.  Whole families of moves are
    dismissed together: those sharing the first joint's turn where the tip with the other
    joints unturned lies farther from the square than the others can move it, and those
    sharing every joint's turn but the last where the tip lies farther than the last
    segment's arc (a chord is at most its arc)."""
    n = q.shape[1]
    side = 2 * lattice + 1
    reach = (turns.shape[0] - 1) // 2
    step = abs(step)
    table = np.empty((n, turns.shape[0], 2))
    phi = 0.0
    for i in range(n):
        phi += q[s, i]
        x, y = lengths[i] * np.cos(phi), lengths[i] * np.sin(phi)
        for c in range(turns.shape[0]):  # the segment turned by c − reach steps
            table[i, c, 0] = x * turns[c, 0] - y * turns[c, 1]
            table[i, c, 1] = x * turns[c, 1] + y * turns[c, 0]
    # how far the tip can move when the joints after the first turn (segment i by up to
    # (i − 1) · lattice steps beyond the first joint's turn), and when only the last does
    rest = margin
    for i in range(1, n):
        rest += lengths[i] * i * lattice * step
    arc = lengths[n - 1] * lattice * step + margin
    middle = side ** (n - 2) if n >= 2 else 1  # turns of the joints between first and last
    zero = (side**n - 1) // 2  # the zero move's place in the full lattice
    count = 0
    for m1 in range(-lattice, lattice + 1):
        x = table[0, m1 + reach, 0]
        y = table[0, m1 + reach, 1]
        for i in range(1, n):
            x += table[i, m1 + reach, 0]
            y += table[i, m1 + reach, 1]
        dx = max(left - x, 0.0, x - left - 1)
        dy = max(top - 1 - y, 0.0, y - top)
        if n == 1 or dx * dx + dy * dy > rest * rest:
            if n == 1:  # one joint: the first joint's turn is the move
                full = m1 + lattice
                inside = x >= left - margin and x <= left + 1 + margin
                inside = inside and y <= top + margin and y >= top - 1 - margin
                if full != zero and inside:
                    if at >= 0:
                        out[at + count] = full - (full > zero)
                    count += 1
            continue
        for mid in range(middle):
            # the joints 2 … n − 1: digits of mid, the first of them slowest
            c = m1
            x0 = table[0, m1 + reach, 0]
            y0 = table[0, m1 + reach, 1]
            digits = mid
            power = middle
            for i in range(1, n - 1):
                power //= side
                c += digits // power - lattice
                digits %= power
                x0 += table[i, c + reach, 0]
                y0 += table[i, c + reach, 1]
            mx = x0 + table[n - 1, c + reach, 0]  # the last joint unturned
            my = y0 + table[n - 1, c + reach, 1]
            dx = max(left - mx, 0.0, mx - left - 1)
            dy = max(top - 1 - my, 0.0, my - top)
            if dx * dx + dy * dy > arc * arc:
                continue
            base = ((m1 + lattice) * middle + mid) * side
            for m in range(-lattice, lattice + 1):
                x = x0 + table[n - 1, c + m + reach, 0]
                y = y0 + table[n - 1, c + m + reach, 1]
                full = base + m + lattice
                if (
                    full != zero and x >= left - margin and x <= left + 1 + margin
                    and y <= top + margin and y >= top - 1 - margin
                ):  # fmt: skip
                    if at >= 0:
                        out[at + count] = full - (full > zero)
                    count += 1
    return count


@njit(cache=True)
def inside_serial(q, lengths, lattice, step, turns, left, top, margin, starts, out):  # noqa: E501  # pragma: no cover
    for s in range(q.shape[0]):
        at = starts[s] if starts.shape[0] else -1
        count = _inside_row(s, q, lengths, lattice, step, turns, left, top, margin, at, out)
        if not starts.shape[0]:
            out[s] = count


@njit(cache=True, parallel=True)
def inside_parallel(q, lengths, lattice, step, turns, left, top, margin, starts, out):  # noqa: E501  # pragma: no cover
    for s in prange(q.shape[0]):
        at = starts[s] if starts.shape[0] else -1
        count = _inside_row(s, q, lengths, lattice, step, turns, left, top, margin, at, out)
        if not starts.shape[0]:
            out[s] = count


INSIDE = {False: inside_serial, True: inside_parallel}


def inside_pairs(q, lengths, lattice, step, left, top, margin=1e-9):
    """The (state, move) pairs whose move of the lattice ``{−lattice … lattice}^n · step``
    (the zero move left out, lattice order: the planner's) may put the tip in the
    goal's square (to ``margin``: rounding), by state and then in lattice order, as numpy
    index arrays: the candidates of the planner's entry into the goal
    (:func:`arm_env.planning.planner.goal_entry`), which the simulator's own test then
    confirms.  Two passes: each state's count, then its moves."""
    from torchfuzzy._numba import LOCK, threads, use_threads

    q = np.ascontiguousarray(q, dtype=np.float64)
    reach = int(lattice) * q.shape[1]
    angle = np.arange(-reach, reach + 1) * float(step)
    turns = np.ascontiguousarray(np.stack([np.cos(angle), np.sin(angle)], 1))
    lengths = np.ascontiguousarray(lengths, dtype=np.float64)
    args = (q, lengths, int(lattice), float(step), turns, float(left), float(top), float(margin))
    counts = np.zeros(q.shape[0], dtype=np.int64)
    with LOCK:
        parallel = use_threads(threads() if q.shape[0] >= 256 else 1)
        INSIDE[parallel](*args, np.zeros(0, dtype=np.int64), counts)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
        moves = np.zeros(int(counts.sum()), dtype=np.int64)
        INSIDE[parallel](*args, starts, moves)
    return np.repeat(np.arange(q.shape[0]), counts), moves
