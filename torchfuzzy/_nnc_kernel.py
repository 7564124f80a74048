"""The local sum of :class:`~torchfuzzy.NNC` inference (eq 2.11 over each query's nearby
nodes) as one numba kernel, queries in parallel: the softmax of every query over the nodes
scikit-learn's ball tree found near it, read from the neighbour graph's CSR arrays, with
no ``(neighbours, features)`` tensors in between.  It computes in float64 the expressions
of :meth:`NNC._forward_local <torchfuzzy.NNC._forward_local>`'s torch path (kept as the
reference and for other devices), which it matches to float32 rounding (tested).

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
    denominator = total + bias * math.exp(-top)
    denominator = denominator if denominator > 0.0 else 1.0
    for o in range(outputs):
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
