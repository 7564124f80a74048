"""Membership functions, hedges, T-norms, S-norms and the complement (thesis §2.3.2).

Every membership function takes ``x`` and its parameters as tensors that broadcast against each
other, so one call evaluates every term of every input of a whole batch.  They are looked up by
name in :data:`MEMBERSHIPS`, the hedges in :data:`HEDGES`, the T-norms in :data:`T_NORMS` and
the S-norms in :data:`S_NORMS`.  The norms are pyfuzzylite's set, under these names (T-norm
``a AND b`` / S-norm ``a OR b``):

- ``min`` / ``max``: ``min(a, b)`` / ``max(a, b)``;
- ``product`` / ``probor``: ``a b`` / ``a + b - a b`` (algebraic product and sum);
- ``lukasiewicz`` / ``bounded_sum``: ``max(0, a + b - 1)`` / ``min(1, a + b)`` (pyfuzzylite's
  BoundedDifference and BoundedSum);
- ``einstein``: ``a b / (2 - (a + b - a b))`` / ``(a + b) / (1 + a b)``;
- ``hamacher``: ``a b / (a + b - a b)`` / ``(a + b - 2 a b) / (1 - a b)``;
- ``drastic``: ``min(a, b)`` if ``max(a, b) = 1`` else 0 / ``max(a, b)`` if ``min(a, b) = 0``
  else 1;
- ``nilpotent``: ``min(a, b)`` if ``a + b > 1`` else 0 / ``max(a, b)`` if ``a + b < 1`` else 1;
- S only: ``normalized_sum`` ``(a + b) / max(1, a + b)`` and ``unbounded_sum`` ``a + b`` (an
  aggregation rather than an S-norm: it passes 1).

Over more than two operands a norm folds left to right (every one here is associative, so the
order does not matter).
"""

from __future__ import annotations

import functools
import math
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
    and 0 just beyond.  An infinite foot is a side that never falls: 1 for every finite ``x``
    (``trapezoidal(x, 5, 10, inf, inf)`` is a right shoulder); an infinite shoulder with a
    finite foot is a slope of zero (0).  No NaN in value or gradient."""
    width = shoulder - foot
    endless = torch.isinf(foot)  # the side never falls: 1
    flat = torch.isinf(shoulder) & ~endless  # a slope of zero: 0
    steep = width == 0
    safe = torch.where(steep | endless | flat, 1.0, width)
    edge = (x >= foot if rising else x <= foot).to(x.dtype)
    value = torch.where(flat, 0.0, torch.where(steep, edge, (x - foot) / safe))
    return torch.where(endless, 1.0, value)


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
    """``-(x - c)^2 / (2 sigma^2)`` with ``|sigma|`` floored at the dtype's smallest normal: a
    width trained through zero gives a spike (``-inf`` away from ``c``), never ``0 / 0``."""
    return -0.5 * ((x - c) / sigma.abs().clamp_min(_tiny(sigma))) ** 2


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
    nonzero: tuple[str, ...] = ()  # widths: 0 divides by zero

    def __call__(self, x: Tensor, *params: Tensor) -> Tensor:
        return self.fn(x, *params)


MEMBERSHIPS: dict[str, MembershipKind] = {
    "gaussian": MembershipKind(gaussian, ("c", "sigma"), "c", log_gaussian, nonzero=("sigma",)),
    "bell": MembershipKind(bell, ("a", "b", "c"), "c", log_bell, nonzero=("a",)),
    "triangular": MembershipKind(triangular, ("a", "b", "c"), "b", _log_of(triangular), True),
    "trapezoidal": MembershipKind(
        trapezoidal, ("a", "b", "c", "d"), "b", _log_of(trapezoidal), True
    ),
    "sigmoid": MembershipKind(sigmoid, ("a", "c"), "c", log_sigmoid),
}


def get_membership(name: str) -> MembershipKind:
    return choose(name, MEMBERSHIPS, "membership function")


def check_params(kind: str, params: dict[str, float]) -> None:
    """Refuse parameters a membership function of ``kind`` cannot take, naming them: feet and
    peaks out of order (``triangular(5, 0, 0)``), a zero width, a NaN, an infinity anywhere
    but a triangle's or trapezoid's feet and shoulders."""
    membership = get_membership(kind)
    values = [params[name] for name in membership.params]
    names = ", ".join(membership.params)
    if any(math.isnan(v) for v in values):
        raise ValueError(f"{kind} parameters must not be NaN, got {params}")
    if membership.ordered and any(a > b for a, b in zip(values, values[1:])):
        raise ValueError(f"{kind} parameters {names} must be in non-decreasing order, got {params}")
    if not membership.ordered and any(math.isinf(v) for v in values):
        raise ValueError(f"{kind} parameters must be finite, got {params}")
    for name in membership.nonzero:
        if params[name] == 0:
            raise ValueError(f"{kind} parameter {name} must not be 0, got {params}")


def t_product(mu: Tensor, dim: int = -1) -> Tensor:
    return mu.prod(dim)


def t_min(mu: Tensor, dim: int = -1) -> Tensor:
    return mu.amin(dim)


def s_max(mu: Tensor, dim: int = -1) -> Tensor:
    return mu.amax(dim)


def s_probabilistic(mu: Tensor, dim: int = -1) -> Tensor:
    """Probabilistic OR ``1 - prod(1 - mu)``."""
    return 1.0 - (1.0 - mu).prod(dim)


def s_bounded_sum(mu: Tensor, dim: int = -1) -> Tensor:
    """``min(1, Σ mu)`` (Łukasiewicz)."""
    return mu.sum(dim).clamp_max(1.0)


def s_unbounded_sum(mu: Tensor, dim: int = -1) -> Tensor:
    """``Σ mu``: not an S-norm (it passes 1), but a common aggregation."""
    return mu.sum(dim)


def _safe_divide(top: Tensor, bottom: Tensor, where_zero: float) -> Tensor:
    """``top / bottom``, ``where_zero`` where ``bottom == 0``, with no NaN in the gradient."""
    zero = bottom == 0
    return torch.where(zero, where_zero, top / torch.where(zero, 1.0, bottom))


# Binary forms ``(a, b) → a ∘ b`` (pyfuzzylite's definitions); the reductions fold them.
T_PAIRS: dict[str, Callable[[Tensor, Tensor], Tensor]] = {
    "min": torch.minimum,
    "product": torch.mul,
    "lukasiewicz": lambda a, b: (a + b - 1.0).clamp_min(0.0),
    "einstein": lambda a, b: a * b / (2.0 - (a + b - a * b)),
    "hamacher": lambda a, b: _safe_divide(a * b, a + b - a * b, 0.0),
    "drastic": lambda a, b: torch.where(torch.maximum(a, b) == 1.0, torch.minimum(a, b), 0.0),
    "nilpotent": lambda a, b: torch.where(a + b > 1.0, torch.minimum(a, b), 0.0),
}
S_PAIRS: dict[str, Callable[[Tensor, Tensor], Tensor]] = {
    "max": torch.maximum,
    "probor": lambda a, b: a + b - a * b,
    "bounded_sum": lambda a, b: (a + b).clamp_max(1.0),
    "unbounded_sum": torch.add,
    "normalized_sum": lambda a, b: (a + b) / torch.clamp_min(a + b, 1.0),
    "einstein": lambda a, b: (a + b) / (1.0 + a * b),
    "hamacher": lambda a, b: _safe_divide(a + b - 2.0 * a * b, 1.0 - a * b, 1.0),
    "drastic": lambda a, b: torch.where(torch.minimum(a, b) == 0.0, torch.maximum(a, b), 1.0),
    "nilpotent": lambda a, b: torch.where(a + b < 1.0, torch.maximum(a, b), 1.0),
}


def fold(pair: Callable[[Tensor, Tensor], Tensor]) -> Callable[..., Tensor]:
    """A binary norm as a reduction ``(mu, dim)`` that folds it left to right (the order
    pyfuzzylite computes, so results agree to the last bit)."""

    def reduce(mu: Tensor, dim: int = -1) -> Tensor:
        return functools.reduce(pair, mu.unbind(dim))

    return reduce


def complement(mu: Tensor) -> Tensor:
    """Fuzzy NOT: ``1 - mu``."""
    return 1.0 - mu


# Reductions ``(mu, dim)`` over a dimension; the common ones vectorised, the rest folded.
T_NORMS: dict[str, Callable[..., Tensor]] = {
    "product": t_product,
    "min": t_min,
    **{name: fold(pair) for name, pair in T_PAIRS.items() if name not in ("product", "min")},
}
S_NORMS: dict[str, Callable[..., Tensor]] = {
    "max": s_max,
    "probor": s_probabilistic,
    "bounded_sum": s_bounded_sum,
    "unbounded_sum": s_unbounded_sum,
    **{name: fold(pair) for name, pair in S_PAIRS.items() if name not in ("max", "probor")},
}
S_NORMS = {name: S_NORMS[name] for name in S_PAIRS}  # one order for both tables


def _root(mu: Tensor) -> Tensor:
    """``sqrt`` with a finite gradient at 0 (a membership of exactly 0 is common)."""
    return torch.where(mu > 0, mu.clamp_min(torch.finfo(mu.dtype).tiny).sqrt(), 0.0)


# Linguistic hedges, pyfuzzylite's set: ``x IS very low`` is ``very(low(x))``; several
# apply from the term outwards (``very not low`` is ``very(not(low))``).
HEDGES: dict[str, Callable[[Tensor], Tensor]] = {
    "not": complement,
    "very": lambda mu: mu * mu,
    "somewhat": _root,
    "extremely": lambda mu: torch.where(mu <= 0.5, 2.0 * mu * mu, 1.0 - 2.0 * (1.0 - mu) ** 2),
    "seldom": lambda mu: torch.where(mu <= 0.5, _root(0.5 * mu), 1.0 - _root(0.5 * (1.0 - mu))),
}


def get_t_norm(name: str) -> Callable[..., Tensor]:
    return choose(name, T_NORMS, "T-norm")


def get_s_norm(name: str) -> Callable[..., Tensor]:
    return choose(name, S_NORMS, "S-norm")
