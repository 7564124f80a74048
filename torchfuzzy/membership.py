"""Membership functions, T-norms, S-norms and the complement (thesis §2.3.2).

Every membership function takes ``x`` and its parameters as tensors that broadcast against each
other, so one call evaluates every term of every input of a whole batch.  They are looked up by
name in :data:`MEMBERSHIPS`, the T-norms in :data:`T_NORMS` and the S-norms in :data:`S_NORMS`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from torchfuzzy._validation import choose


def _side(x: Tensor, foot: Tensor, shoulder: Tensor, rising: bool) -> Tensor:
    """One side of a triangle or trapezoid: 0 at ``foot``, 1 at ``shoulder``, linear between
    (values beyond are clamped by the caller).  A zero-width side (``foot == shoulder``) is
    a vertical edge that belongs to the term: 1 on the shoulder's side of it, the edge point
    included, and 0 on the far side — so ``trapezoidal(x, 0, 0.5, 1, 1)`` is 1 at ``x = 1``
    and 0 just beyond.  No NaN in value or gradient."""
    width = shoulder - foot
    steep = width == 0
    safe = torch.where(steep, torch.ones_like(width), width)
    edge = x >= foot if rising else x <= foot
    return torch.where(steep, edge.to(x.dtype), (x - foot) / safe)


def gaussian(x: Tensor, c: Tensor, sigma: Tensor) -> Tensor:
    """``exp(-(x - c)^2 / (2 sigma^2))`` (eq 2.6)."""
    return torch.exp(-0.5 * ((x - c) / sigma) ** 2)


def bell(x: Tensor, a: Tensor, b: Tensor, c: Tensor) -> Tensor:
    """Generalised bell ``1 / (1 + |(x - c) / a|^(2b))`` (Jang 1993)."""
    return 1.0 / (1.0 + ((x - c) / a).abs() ** (2.0 * b))


def triangular(x: Tensor, a: Tensor, b: Tensor, c: Tensor) -> Tensor:
    """Triangle with feet ``a``, ``c`` and peak ``b`` (``a <= b <= c``); a vertical side
    (``a == b`` or ``b == c``) is closed: 1 at the peak."""
    rise = _side(x, a, b, rising=True)
    fall = _side(x, c, b, rising=False)
    return torch.clamp(torch.minimum(rise, fall), 0.0, 1.0)


def trapezoidal(x: Tensor, a: Tensor, b: Tensor, c: Tensor, d: Tensor) -> Tensor:
    """Trapezoid with feet ``a``, ``d`` and shoulders ``b``, ``c`` (``a <= b <= c <= d``); a
    vertical side (``a == b`` or ``c == d``) is closed: 1 on the shoulder itself."""
    rise = _side(x, a, b, rising=True)
    fall = _side(x, d, c, rising=False)
    return torch.clamp(torch.minimum(rise, fall), 0.0, 1.0)


def sigmoid(x: Tensor, a: Tensor, c: Tensor) -> Tensor:
    """``1 / (1 + exp(-a (x - c)))``: eq 2.5 with slope ``a`` and threshold ``c``."""
    return torch.sigmoid(a * (x - c))


def _tiny(x: Tensor) -> float:
    return torch.finfo(x.dtype).tiny


def log_gaussian(x: Tensor, c: Tensor, sigma: Tensor) -> Tensor:
    return -0.5 * ((x - c) / sigma) ** 2


def log_bell(x: Tensor, a: Tensor, b: Tensor, c: Tensor) -> Tensor:
    """``-log(1 + |z|^(2b)) = -softplus(2b log|z|)``: finite however far ``x`` lies from ``c``;
    ``|z|`` is floored at the dtype's smallest normal so the gradient at ``x == c`` is 0."""
    z = ((x - c) / a).abs().clamp_min(_tiny(x))
    return -F.softplus(2.0 * b * torch.log(z))


def log_sigmoid(x: Tensor, a: Tensor, c: Tensor) -> Tensor:
    return F.logsigmoid(a * (x - c))


def _log_of(fn: Callable[..., Tensor]) -> Callable[..., Tensor]:
    """Log of a membership function with compact support: exact zeros become the log of the
    dtype's smallest normal (about -708 in float64, -87 in float32), so a rule outside every
    support keeps a finite, ordered log firing strength instead of ``-inf``."""

    def log_fn(x: Tensor, *params: Tensor) -> Tensor:
        return torch.log(fn(x, *params).clamp_min(_tiny(x)))

    return log_fn


@dataclass(frozen=True)
class MembershipKind:
    """A membership function, its log (for firing strengths that would underflow), the names
    of its parameters in call order, and which parameter locates the term."""

    fn: Callable[..., Tensor]
    params: tuple[str, ...]
    center: str  # the parameter that locates the term (for labels and sorting)
    log_fn: Callable[..., Tensor]
    ordered: bool = False  # parameters must be non-decreasing (feet and peaks)

    def __call__(self, x: Tensor, *params: Tensor) -> Tensor:
        return self.fn(x, *params)


MEMBERSHIPS: dict[str, MembershipKind] = {
    "gaussian": MembershipKind(gaussian, ("c", "sigma"), "c", log_gaussian),
    "bell": MembershipKind(bell, ("a", "b", "c"), "c", log_bell),
    "triangular": MembershipKind(triangular, ("a", "b", "c"), "b", _log_of(triangular), True),
    "trapezoidal": MembershipKind(
        trapezoidal, ("a", "b", "c", "d"), "b", _log_of(trapezoidal), True
    ),
    "sigmoid": MembershipKind(sigmoid, ("a", "c"), "c", log_sigmoid),
}


def get_membership(name: str) -> MembershipKind:
    return choose(name, MEMBERSHIPS, "membership function")


def t_product(mu: Tensor, dim: int = -1) -> Tensor:
    return mu.prod(dim)


def t_min(mu: Tensor, dim: int = -1) -> Tensor:
    return mu.amin(dim)


def s_max(mu: Tensor, dim: int = -1) -> Tensor:
    return mu.amax(dim)


def s_probabilistic(mu: Tensor, dim: int = -1) -> Tensor:
    """Probabilistic OR ``1 - prod(1 - mu)``."""
    return 1.0 - (1.0 - mu).prod(dim)


def complement(mu: Tensor) -> Tensor:
    """Fuzzy NOT: ``1 - mu``."""
    return 1.0 - mu


T_NORMS: dict[str, Callable[..., Tensor]] = {"product": t_product, "min": t_min}
S_NORMS: dict[str, Callable[..., Tensor]] = {"max": s_max, "probor": s_probabilistic}


def get_t_norm(name: str) -> Callable[..., Tensor]:
    return choose(name, T_NORMS, "T-norm")


def get_s_norm(name: str) -> Callable[..., Tensor]:
    return choose(name, S_NORMS, "S-norm")
