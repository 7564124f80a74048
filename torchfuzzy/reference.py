"""Slow, obviously-correct reference implementations (loops over samples or rules).

The tests compare every vectorised module with these, and the benchmarks time against them.
They favour plainness over speed; never use them in real work.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor


def nnc_fit_reference(
    x: Tensor,
    y: Tensor,
    radius: float,
    mode: str = "mean",
    centers: list[Tensor] | None = None,
    sums: list[Tensor] | None = None,
    counts: list[float] | None = None,
    learning: list[bool] | None = None,
) -> tuple[Tensor, Tensor, Tensor]:
    """Train NNC one sample at a time, exactly as the thesis describes (§2.4.2.5, §8.2.3).

    For each sample in order: find the nearest node that takes samples; if there is none
    within ``radius``, create a node at the sample; otherwise assign the sample to it.
    ``mean``/``wta`` accumulate ``A`` (target sum) and ``B`` (count); ``first`` keeps the first
    target; ``max`` keeps the element-wise highest.  The optional lists continue from existing
    nodes (``learning[l]`` False marks a fixed node, which takes no samples).

    Returns centres ``(M, D)``, values ``(M, O)`` (``A/B`` for mean/wta) and counts ``(M,)``.
    """
    centers = list(centers or [])
    sums = list(sums or [])  # A^l (mean/wta) or the node value (first/max)
    counts = list(counts or [])  # B^l
    learning = list(learning or [True] * len(centers))
    for xi, yi in zip(x, y):
        best, best_d2 = None, math.inf
        for node, center in enumerate(centers):
            if not learning[node]:
                continue
            d2 = float((xi - center).square().sum())
            if d2 < best_d2:
                best, best_d2 = node, d2
        if best is None or best_d2 > radius**2:
            centers.append(xi.clone())
            sums.append(yi.clone())
            counts.append(1.0)
            learning.append(True)
            continue
        counts[best] += 1.0
        if mode in ("mean", "wta"):
            sums[best] = sums[best] + yi
        elif mode == "max":
            sums[best] = torch.maximum(sums[best], yi)
    values = [s / c if mode in ("mean", "wta") else s for s, c in zip(sums, counts)]
    return torch.stack(centers), torch.stack(values), torch.tensor(counts, dtype=x.dtype)


def nnc_predict_reference(
    x: Tensor,
    centers: Tensor,
    values: Tensor,
    counts: Tensor,
    sigmas: Tensor,
    mode: str = "mean",
    bias: float = 0.0,
) -> Tensor:
    """Eq 2.11 evaluated sample by sample and node by node (plain sums of exponentials)."""
    out = []
    for xi in x:
        num = torch.zeros(values.shape[1], dtype=x.dtype)
        den = 0.0
        activations = [
            math.exp(-float((xi - c).square().sum()) / float(s) ** 2)
            for c, s in zip(centers, sigmas)
        ]
        nodes = range(len(centers))
        if mode == "wta":
            nodes = [max(nodes, key=lambda node: activations[node])]
        for node in nodes:
            weight = float(counts[node]) if mode in ("mean", "wta") else 1.0
            num = num + weight * activations[node] * values[node]
            den += weight * activations[node]
        out.append(num / (den + bias))
    return torch.stack(out)


def ffn_reference(x: Tensor, centers: Tensor, sigmas: Tensor, consequents: Tensor) -> Tensor:
    """Eq 2.10 with a loop over the rules: Σ ȳ Π exp(-((x - x̄)/σ)²) / Σ Π exp(...)."""
    num = x.new_zeros(x.shape[0], consequents.shape[1])
    den = x.new_zeros(x.shape[0], 1)
    for c, s, y_bar in zip(centers, sigmas, consequents):
        firing = torch.ones(x.shape[0], 1, dtype=x.dtype, device=x.device)
        for i in range(x.shape[1]):
            firing = firing * torch.exp(-(((x[:, i : i + 1] - c[i]) / s[i]) ** 2))
        num = num + firing * y_bar
        den = den + firing
    return num / den


def rbf_reference(
    x: Tensor, centers: Tensor, widths: Tensor, weight: Tensor, bias: Tensor
) -> Tensor:
    """Eq 2.7 and 2.9 with a loop over the hidden units."""
    out = bias.expand(x.shape[0], -1).clone()
    for j in range(centers.shape[0]):
        g = torch.exp(-(x - centers[j]).square().sum(1, keepdim=True) / (2 * widths[j] ** 2))
        out = out + g * weight[:, j]
    return out


def nnc_fit_per_sample(
    x: Tensor, y: Tensor, radius: float, mode: str = "mean"
) -> tuple[Tensor, Tensor, Tensor]:
    """The straightforward implementation of NNC training: one sample at a time, the nearest
    node found with one vectorised distance computation per sample.  Same results as
    :func:`nnc_fit_reference`; this is the baseline ``benchmarks/nnc.py`` times against."""
    n, d = x.shape
    centers = x.new_empty(n, d)
    sums = y.new_empty(n, y.shape[1])
    counts = x.new_zeros(n)
    m = 0
    r2 = radius**2
    for i in range(n):
        xi, yi = x[i], y[i]
        if m:
            d2 = (centers[:m] - xi).square().sum(1)
            j = int(d2.argmin())
            if float(d2[j]) <= r2:
                counts[j] += 1
                if mode in ("mean", "wta"):
                    sums[j] += yi
                elif mode == "max":
                    sums[j] = torch.maximum(sums[j], yi)
                continue
        centers[m], sums[m], counts[m] = xi, yi, 1
        m += 1
    values = sums[:m] / counts[:m, None] if mode in ("mean", "wta") else sums[:m]
    return centers[:m].clone(), values.clone(), counts[:m].clone()
