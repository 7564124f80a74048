"""The compiled kernels of :class:`~torchfuzzy.NNC` inference (eq 2.11 over each query's
nearby nodes), queries in parallel: the softmax of every query over the nodes a neighbour
search found near it, read from the neighbour graph's CSR arrays (:func:`softmax_rows`),
and the grid search of :class:`~torchfuzzy.neighbours.GridSearch`, which finds the
neighbours and can sum them as it goes — no ``(neighbours, features)`` tensors in between.
The sums compute in float64 the expressions of :meth:`NNC._local_sum
<torchfuzzy.NNC._local_sum>`'s torch path (kept as the reference and for other devices),
which they match to float32 rounding (tested).

Importing this module imports numba; the kernel compiles on first use and is cached on disk.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from numba import njit, prange
from torch import Tensor

from torchfuzzy._numba import LOCK, threads, use_threads


@njit(cache=True, error_model="numpy")
def _logit(i, node, x, centers, square, shift):
    """``−|x_i − c_node|² / σ² + shift``, in float64."""
    d2 = 0.0
    for f in range(x.shape[1]):
        d = np.float64(x[i, f]) - centers[node, f]
        d2 += d * d
    return -d2 / square[node] + shift[node]


@njit(cache=True, error_model="numpy")
def _softmax_row(i, x, centers, square, shift, values, bias, indptr, indices, out, kept):
    """For query ``i`` and its neighbours ``indices[indptr[i]:indptr[i + 1]]``: logits
    ``−|x − c|² / σ² + shift`` (``square`` = σ², ``shift`` the log counts or 0), the softmax
    over them and a bias node of activation ``bias``, weighing ``values``; ``kept`` the
    total activation of the neighbours."""
    outputs = values.shape[1]
    start, stop = indptr[i], indptr[i + 1]
    top = -math.inf
    for k in range(start, stop):
        top = max(top, _logit(i, indices[k], x, centers, square, shift))
    if not math.isfinite(top):
        top = 0.0
    total = 0.0
    for o in range(outputs):
        out[i, o] = 0.0
    for k in range(start, stop):  # the logits again: cheaper than a buffer per thread
        node = indices[k]
        g = math.exp(_logit(i, node, x, centers, square, shift) - top)
        total += g
        for o in range(outputs):
            out[i, o] += g * values[node, o]
    _finish_row(i, total, top, bias, out, kept)


@njit(cache=True, error_model="numpy")
def _finish_row(i, total, top, bias, out, kept):
    """Row ``i``'s weighted sum ``out[i]`` over its neighbours' total activation ``total``
    (shifted by ``top``) plus the bias node, and the neighbours' unshifted total."""
    denominator = total + bias * math.exp(-top)
    denominator = denominator if denominator > 0.0 else 1.0
    for o in range(out.shape[1]):
        out[i, o] /= denominator
    kept[i] = total * math.exp(top)


@njit(cache=True, error_model="numpy")
def softmax_serial(x, centers, square, shift, values, bias, indptr, indices, out, kept):
    for i in range(x.shape[0]):
        _softmax_row(i, x, centers, square, shift, values, bias, indptr, indices, out, kept)


@njit(cache=True, parallel=True, error_model="numpy")
def softmax_parallel(x, centers, square, shift, values, bias, indptr, indices, out, kept):
    for i in prange(x.shape[0]):
        _softmax_row(i, x, centers, square, shift, values, bias, indptr, indices, out, kept)


SOFTMAX_ROWS = {False: softmax_serial, True: softmax_parallel}
#: the fewest queries summed on several threads
PARALLEL_ROWS = 256


def softmax_rows(
    x: Tensor, centers: Tensor, sigmas: Tensor, shift: Tensor, values: Tensor, bias: float,
    indptr: np.ndarray, indices: np.ndarray,
) -> tuple[Tensor, Tensor]:  # fmt: skip
    """The local sums of :func:`_softmax_rows` for CPU tensors: outputs ``(N, O)`` and the
    neighbours' total activation ``(N,)``, in ``x``'s dtype."""
    n = x.shape[0]
    out = np.empty((n, values.shape[1]))
    kept = np.empty(n)
    array = lambda t: t.detach().double().contiguous().numpy()  # noqa: E731
    with LOCK:
        parallel = use_threads(threads() if n >= PARALLEL_ROWS else 1)
        SOFTMAX_ROWS[parallel](
            x.detach().contiguous().numpy(), array(centers), array(sigmas.square()),
            array(shift), array(values), float(bias), indptr, indices, out, kept,
        )  # fmt: skip
    return torch.from_numpy(out).to(x.dtype), torch.from_numpy(kept).to(x.dtype)


# ---------------------------------------------------------------- the neighbour grid
# A uniform grid of cells over G coordinates of the inputs: an angle per declared circle
# (``atan2`` of its pair of inputs, periodic) and each other input as it is (its first and
# last cells open-ended: they hold no node, and the queries beyond the nodes).  A node
# within the search radius R of a query lies within a known reach of it in every grid
# coordinate (R itself for an input, the chord bound for an angle), so in the cells at most
# ``J = ⌊reach / side⌋ + 1`` away from the query's own.  The queries are taken cell by cell:
# the nodes of a query cell's block (less the cells whose least distance from it exceeds R)
# are gathered once and every query of the cell is measured against them, a loop the
# compiler vectorises.
#
# Cells are keyed ``Σ cell_g · stride_g`` (dimension 0 the most significant); the nodes are
# kept sorted by (key, index) and a block's cells are read in ascending key order, so each
# query's neighbours come out in that one order whatever the query: the order every sum
# below adds them in.  The cells that follow each other in the last dimension hold
# consecutive nodes, read as one run (two where they wrap round a circle).
#
# ``grid`` is the tuple (sines, cosines, linear, lows, sides, cells, strides, starts, reach,
# shrink): the circles' input pairs, the other inputs; per dimension the grid's origin, cell
# side, cell count, key stride and the queries' reach; ``starts[key]`` the first sorted node
# of each cell (``starts[-1]`` = M); and the factor ``(1 − ε)²`` (a hair less) by which a
# cell's least squared distance is shrunk (ε: how far the points lie off their circles,
# :func:`torchfuzzy.neighbours.chord_reach`).


@njit(cache=True, error_model="numpy")
def _coordinate(x, i, g, sines, cosines, linear):
    """Grid coordinate ``g`` of row ``i``: an angle for ``g < len(sines)``, else an input."""
    circles = sines.shape[0]
    if g < circles:
        return math.atan2(np.float64(x[i, sines[g]]), np.float64(x[i, cosines[g]]))
    return np.float64(x[i, linear[g - circles]])


@njit(cache=True, error_model="numpy")
def _keys_block(start, stop, x, sines, cosines, linear, lows, sides, cells, strides, keys):
    circles = sines.shape[0]
    for i in range(start, stop):
        key = 0
        for g in range(lows.shape[0]):
            u = _coordinate(x, i, g, sines, cosines, linear)
            c = math.floor((u - lows[g]) / sides[g])
            if g < circles:
                c = int(c) % cells[g]
            else:  # the open-ended first and last cells take every query beyond the nodes
                c = int(min(max(c, 0.0), cells[g] - 1.0))
            key += c * strides[g]
        keys[i] = key


@njit(cache=True, error_model="numpy")
def grid_keys_serial(bounds, x, sines, cosines, linear, lows, sides, cells, strides, keys):
    for b in range(bounds.shape[0] - 1):
        _keys_block(bounds[b], bounds[b + 1], x, sines, cosines, linear, lows, sides, cells,
                    strides, keys)  # fmt: skip


@njit(cache=True, parallel=True, error_model="numpy")
def grid_keys_parallel(bounds, x, sines, cosines, linear, lows, sides, cells, strides, keys):
    for b in prange(bounds.shape[0] - 1):
        _keys_block(bounds[b], bounds[b + 1], x, sines, cosines, linear, lows, sides, cells,
                    strides, keys)  # fmt: skip


@njit(cache=True, error_model="numpy")
def _block_cells(key, grid, lists, terms, lengths):
    """For the query cell ``key``: ``lists[g, :lengths[g]]`` the cells of dimension ``g``
    that its queries' reach covers, ascending, and ``terms[g, k]`` the least a node of that
    cell adds to a query's squared distance (``4 sin²(δ/2) (1 − ε)²`` over an angle gap
    ``δ`` between the two cells, ``δ²`` over an input's)."""
    sines, cosines, linear, lows, sides, cells, strides, starts, reach, shrink = grid
    circles = sines.shape[0]
    for g in range(lows.shape[0]):
        n = cells[g]
        c = (key // strides[g]) % n
        far = int(math.floor(reach[g] / sides[g])) + 1
        count = 0
        if g < circles:
            lo, hi = c - far, c + far
            if hi - lo + 1 >= n:  # the reach wraps the whole circle: every cell once
                lo, hi = 0, n - 1
            else:
                lo, hi = lo % n, hi % n
            if lo > hi:  # across the wrap: [0, hi], then [lo, n)
                for k in range(hi + 1):
                    lists[g, count] = k
                    count += 1
                hi = n - 1
            for k in range(lo, hi + 1):
                lists[g, count] = k
                count += 1
        else:
            for k in range(max(c - far, 0), min(c + far, n - 1) + 1):
                lists[g, count] = k
                count += 1
        for k in range(count):
            apart = abs(lists[g, k] - c)
            if g < circles:
                apart = min(apart, n - apart)
            # the cells between, less a hair: rounding may put a node a hair off its cell
            gap = max(0.0, (apart - 1) * sides[g] - 1e-12)
            if g < circles:
                gap = 2.0 * math.sin(min(gap, math.pi) / 2.0)
            terms[g, k] = gap * gap * shrink
        lengths[g] = count


@njit(cache=True, error_model="numpy")
def _gather(key, grid, points, r2, lists, terms, lengths, counter, candidates, nearby):
    """The nodes of query cell ``key``'s block, in sorted order: their positions into
    ``candidates`` and centres into ``nearby[:, :count]``; returns the count."""
    _block_cells(key, grid, lists, terms, lengths)
    strides, starts = grid[6], grid[7]
    last = lengths.shape[0] - 1
    # the last dimension's cells as runs of consecutive cells (at most two)
    runs, split = 1, lengths[last]
    for c in range(1, lengths[last]):
        if lists[last, c] != lists[last, c - 1] + 1:
            runs, split = 2, c
    counter[:] = 0
    count = 0
    while True:
        base = 0
        least = 0.0
        for g in range(last):
            base += lists[g, counter[g]] * strides[g]
            least += terms[g, counter[g]]
        for run in range(runs):
            first, stop = (0, split) if run == 0 else (split, lengths[last])
            nearest = terms[last, first]
            for c in range(first + 1, stop):
                nearest = min(nearest, terms[last, c])
            if least + nearest > r2:
                continue
            begin = starts[base + lists[last, first]]
            for p in range(begin, starts[base + lists[last, stop - 1] + 1]):
                candidates[count] = p
                for f in range(points.shape[0]):
                    nearby[f, count] = points[f, p]
                count += 1
        g = last - 1  # the odometer over the other dimensions: the last of them fastest
        while g >= 0:
            counter[g] += 1
            if counter[g] < lengths[g]:
                break
            counter[g] = 0
            g -= 1
        if g < 0:
            return count


@njit(cache=True, error_model="numpy")
def _cells_block(first, stop, group_starts, group_keys, queries, x, grid, points, r2, order,
                 counts, indptr, indices, square, shift, values, bias, out, kept, best,
                 best_index):  # fmt: skip
    """Query cells ``first:stop``: their queries' neighbour counts into ``counts``; with
    ``indptr`` not empty their neighbours' node indices into ``indices``; with ``best`` not
    empty the largest logit ``−d² / square + shift`` among them and its node's index (ties
    to the lowest; ``−inf`` and −1 where there is none) into ``best``, ``best_index``; with
    ``values`` not empty :func:`_softmax_row`'s sum over them into ``out``, ``kept`` (node
    tables in the grid's sorted order)."""
    m, features = points.shape[1], points.shape[0]
    dims = grid[3].shape[0]
    lists = np.empty((dims, grid[5].max()), dtype=np.int64)
    terms = np.empty((dims, grid[5].max()))
    lengths = np.empty(dims, dtype=np.int64)
    counter = np.empty(dims, dtype=np.int64)
    candidates = np.empty(m, dtype=np.int64)
    # distances in the centres' dtype (a query of another dtype is converted exactly)
    nearby = np.empty((features, m), dtype=points.dtype)
    scratch = np.empty(m, dtype=points.dtype)
    found = np.empty(m + 1, dtype=np.int64)  # + 1: the branchless store writes one past
    logits = np.empty(m + 1)
    outputs = values.shape[1]
    for q in range(first, stop):
        size = _gather(group_keys[q], grid, points, r2, lists, terms, lengths, counter,
                       candidates, nearby)  # fmt: skip
        for t in range(group_starts[q], group_starts[q + 1]):
            i = queries[t]
            for k in range(size):
                scratch[k] = 0.0
            for f in range(features):  # each node's squares added in feature order (_logit)
                xf = x[i, f]
                column = nearby[f]
                for k in range(size):
                    d = xf - column[k]
                    scratch[k] += d * d
            count = 0
            for k in range(size):
                found[count] = candidates[k]
                logits[count] = scratch[k]
                count += scratch[k] <= r2
            counts[i] = count
            if indptr.shape[0]:
                for j in range(count):
                    indices[indptr[i] + j] = order[found[j]]
            if best.shape[0]:  # the most activated neighbour, ties to the lowest index
                top, winner = -math.inf, -1
                for j in range(count):
                    p = found[j]
                    logit = -logits[j] / square[p] + shift[p]
                    if logit > top or (logit == top and order[p] < winner):
                        top, winner = logit, order[p]
                best[i], best_index[i] = top, winner
            if values.shape[0] == 0:
                continue
            top = -math.inf
            for j in range(count):  # the logits of _logit, the node tables in sorted order
                p = found[j]
                logits[j] = -logits[j] / square[p] + shift[p]
                top = max(top, logits[j])
            if not math.isfinite(top):
                top = 0.0
            total = 0.0
            for o in range(outputs):
                out[i, o] = 0.0
            for j in range(count):
                g = math.exp(logits[j] - top)
                total += g
                for o in range(outputs):
                    out[i, o] += g * values[found[j], o]
            _finish_row(i, total, top, bias, out, kept)


@njit(cache=True, error_model="numpy")
def grid_rows_serial(bounds, group_starts, group_keys, queries, x, grid, points, r2, order,
                     counts, indptr, indices, square, shift, values, bias, out, kept, best,
                     best_index):  # fmt: skip
    for b in range(bounds.shape[0] - 1):
        _cells_block(bounds[b], bounds[b + 1], group_starts, group_keys, queries, x, grid,
                     points, r2, order, counts, indptr, indices, square, shift, values, bias,
                     out, kept, best, best_index)  # fmt: skip


@njit(cache=True, parallel=True, error_model="numpy")
def grid_rows_parallel(bounds, group_starts, group_keys, queries, x, grid, points, r2, order,
                       counts, indptr, indices, square, shift, values, bias, out, kept, best,
                       best_index):  # fmt: skip
    for b in prange(bounds.shape[0] - 1):
        _cells_block(bounds[b], bounds[b + 1], group_starts, group_keys, queries, x, grid,
                     points, r2, order, counts, indptr, indices, square, shift, values, bias,
                     out, kept, best, best_index)  # fmt: skip


GRID_KEYS = {False: grid_keys_serial, True: grid_keys_parallel}
GRID_ROWS = {False: grid_rows_serial, True: grid_rows_parallel}
