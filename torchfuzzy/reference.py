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


#: parameter names of each membership function, in call order
MEMBERSHIP_PARAMS = {
    "gaussian": ("c", "sigma"),
    "bell": ("a", "b", "c"),
    "triangular": ("a", "b", "c"),
    "trapezoidal": ("a", "b", "c", "d"),
    "sigmoid": ("a", "c"),
}


def membership_reference(kind: str, x: Tensor, *params: Tensor) -> Tensor:
    """The membership functions from their textbook definitions, piece by piece (written
    apart from :mod:`torchfuzzy.membership`, which the tests compare with this).  Vertical
    sides of triangles and trapezoids are closed: the edge point belongs to the term."""
    if kind == "gaussian":
        c, sigma = params
        return torch.exp(-((x - c) ** 2) / (2 * sigma**2))
    if kind == "bell":
        a, b, c = params
        return 1 / (1 + torch.abs((x - c) / a) ** (2 * b))
    if kind == "sigmoid":
        a, c = params
        return 1 / (1 + torch.exp(-a * (x - c)))
    if kind == "triangular":
        a, b, c = params
        return membership_reference("trapezoidal", x, a, b, b, c)
    if kind != "trapezoidal":
        raise ValueError(f"unknown membership function {kind!r}")
    a, b, c, d = params
    plateau = (x >= b) & (x <= c)
    rising = (x > a) & (x < b)
    falling = (x > c) & (x < d)
    up = (x - a) / torch.where(b > a, b - a, torch.ones_like(b - a))
    down = (d - x) / torch.where(d > c, d - c, torch.ones_like(d - c))
    one, zero = torch.ones_like(x), torch.zeros_like(x)
    return torch.where(plateau, one, torch.where(rising, up, torch.where(falling, down, zero)))


def anfis_reference(
    x: Tensor,
    kind: str,
    params: dict[str, Tensor],
    term_index: Tensor,
    constants: Tensor,
    coefficients: Tensor | None = None,
    t_norm: str = "product",
) -> tuple[Tensor, Tensor]:
    """ANFIS forward pass one rule at a time (Jang 1993, Fig 2.25 read literally).

    ``params`` maps each membership parameter name to a ``(D, T)`` tensor; ``term_index`` is
    ``(R, D)``; ``constants`` ``(R, O)``, ``coefficients`` ``(R, O, D)`` or None (order 0).
    Returns the output ``(N, O)`` and the normalised firing strengths ``(N, R)``.
    """
    names = MEMBERSHIP_PARAMS[kind]
    firing = []
    for rule in term_index.tolist():  # layers 1 and 2, rule by rule
        w = torch.ones_like(x[:, 0])
        for d, t in enumerate(rule):
            args = [params[name][d, t] for name in names]
            if kind in ("triangular", "trapezoidal"):  # feet and shoulders in order
                args = sorted(args, key=float)
            mu = membership_reference(kind, x[:, d], *args)
            w = w * mu if t_norm == "product" else torch.minimum(w, mu)
        firing.append(w)
    total = sum(firing)
    normalised = [w / total for w in firing]  # layer 3
    out = torch.zeros(x.shape[0], constants.shape[1], dtype=x.dtype)
    for r, wbar in enumerate(normalised):  # layers 4 and 5
        f = constants[r].expand(x.shape[0], -1)
        if coefficients is not None:
            f = f + x @ coefficients[r].T
        out = out + wbar[:, None] * f
    return out, torch.stack(normalised, 1)


def anfis_hybrid_epoch_reference(
    x: Tensor,
    y: Tensor,
    kind: str,
    params: dict[str, Tensor],
    term_index: Tensor,
    step_size: float,
) -> tuple[dict[str, Tensor], Tensor, Tensor, float]:
    """One epoch of Jang's hybrid learning (first order) written plainly: normalised firing
    strengths rule by rule, the least-squares design matrix column block by column block,
    ``lstsq``, then one normalised gradient step on the premises through the per-rule
    forward pass.  Returns the updated premises, the coefficients ``(R, O, D)``, the
    constants ``(R, O)`` and the epoch's mean squared error (before the premise step)."""
    n, d = x.shape
    r_count, o = term_index.shape[0], y.shape[1]
    with torch.no_grad():
        zeros = torch.zeros(r_count, o, dtype=x.dtype)
        _, normalised = anfis_reference(x, kind, params, term_index, zeros, None)
        blocks = []
        for r in range(r_count):
            for k in range(d):
                blocks.append(normalised[:, r] * x[:, k])
            blocks.append(normalised[:, r])
        design = torch.stack(blocks, 1)  # (N, R·(D+1))
        theta = torch.linalg.lstsq(design, y).solution.reshape(r_count, d + 1, o)
        coefficients = theta[:, :d].permute(0, 2, 1).contiguous()
        constants = theta[:, d].contiguous()
    leaves = {k: v.detach().clone().requires_grad_(True) for k, v in params.items()}
    out, _ = anfis_reference(x, kind, leaves, term_index, constants, coefficients)
    loss = (out - y).square().mean()
    grads = torch.autograd.grad(loss, list(leaves.values()))
    norm = torch.sqrt(sum(g.square().sum() for g in grads))
    updated = {k: (v - step_size * g / norm).detach() for (k, v), g in zip(leaves.items(), grads)}
    return updated, coefficients, constants, float(loss.detach())
