"""Squared distances between every input and every centre, by matrix products.

Broadcasting ``x[:, None, :] - centers`` materialises an ``(N, K, D)`` tensor — for a
critic queried with 100 k search candidates against 200 units that is close to a gigabyte
per call.  Expanding the square instead (``|x|² − 2 x·c + |c|²``) costs two ``(N, D) @ (D,
K)`` products and no third dimension, forwards and backwards.  Both sides are first
shifted by the centres' mean, so that the expansion loses only about ``ε · |x − c̄|²/s²`` to
cancellation (``ε`` the dtype's precision) however far the data lie from the origin — far
below what a fuzzy membership or a radial unit resolves; the result is clamped at 0 so
that rounding never gives a negative distance.  Under ``torch.no_grad`` the element-wise
steps after the product work in place (the same numbers, fewer ``(N, K)`` tensors: at a
search's sizes their allocation, not their arithmetic, was most of the time).
"""

from __future__ import annotations

import torch
from torch import Tensor


def squared_distances_to(x: Tensor, centers: Tensor, scale: Tensor | None = None) -> Tensor:
    """``Σ_d ((x_nd − c_kd) / s_kd)²`` as ``(N, K)``.

    Args:
        x: ``(N, D)`` inputs.
        centers: ``(K, D)`` centres.
        scale: ``None`` (plain distances), ``(K,)`` one scale per centre or ``(K, D)`` one
            per centre and dimension.
    """
    origin = centers.detach().mean(0)
    x, centers = x - origin, centers - origin
    if scale is None:
        inv2 = None
    elif scale.dim() == 1:
        inv2 = scale.square().reciprocal()[:, None].expand_as(centers)
    else:
        inv2 = scale.square().reciprocal()
    ones_x = x.new_ones(x.shape[0], 1)
    if inv2 is None:
        # one product of augmented matrices: [x, |x|², 1] · [−2c, 1, |c|²]
        left = torch.cat([x, x.square().sum(1, keepdim=True), ones_x], 1)
        right = torch.cat([-2 * centers, centers.new_ones(len(centers), 1),
                           centers.square().sum(1, keepdim=True)], 1)  # fmt: skip
    else:
        # [x², x, 1] · [1/s², −2c/s², Σ c²/s²]
        left = torch.cat([x.square(), x, ones_x], 1)
        right = torch.cat([inv2, -2 * centers * inv2,
                           (centers.square() * inv2).sum(1, keepdim=True)], 1)  # fmt: skip
    d2 = left @ right.T
    # in place where nothing is kept for a backward pass (inference, searches): the same
    # numbers without a second (N, K) tensor
    return d2.clamp_min_(0) if not torch.is_grad_enabled() else d2.clamp_min(0)
