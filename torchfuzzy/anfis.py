"""ANFIS: the adaptive-network-based fuzzy inference system (thesis §2.4.1.2, Fig 2.25;
Jang 1993) as five composable layers, the assembled model, and Jang's hybrid learning.

The layers, each an ``nn.Module`` a user can put into another model:

1. :class:`MembershipLayer`  ``(N, D)`` → ``(N, D, T)`` term memberships μ
2. :class:`RuleLayer`        ``(N, D, T)`` → ``(N, R)`` firing strengths ``w`` (T-norm)
3. :class:`NormalisationLayer` ``(N, R)`` → ``(N, R)`` ``w̄ = w / Σ w``
4. :class:`TSKConsequent`    ``x, w̄`` → ``(N, R, O)`` ``w̄_r f_r(x)`` (order 0 or 1)
5. :class:`SumLayer`         ``(N, R, O)`` → ``(N, O)``

Each of the first three layers also has a log-domain method (``log_membership``,
``log_firing``, ``from_log``).  :class:`ANFIS` runs on those: a product of many small
memberships underflows to 0 in floating point and ``0 / 0`` would poison the output, while
the log firing strengths stay finite and the normalisation becomes a softmax.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence

import torch
from torch import Tensor, nn

from torchfuzzy._validation import (
    check_sample_weight,
    check_samples,
    check_size,
    check_tensor,
    choose,
)
from torchfuzzy.clustering import place_rules
from torchfuzzy.function import Function
from torchfuzzy.membership import T_NORMS, get_membership
from torchfuzzy.rbf import least_squares
from torchfuzzy.rules import (
    Antecedent,
    ParsedRules,
    Rule,
    RuleText,
    io_names,
    linguistic_labels,
    mean_firing,
    prune,
    register_rule_model,
)

# log of a T-norm over the inputs: product → sum of logs, min → min of logs
LOG_T_NORMS: dict[str, Callable[[Tensor], Tensor]] = {
    "product": lambda log_mu: log_mu.sum(-1),
    "min": lambda log_mu: log_mu.amin(-1),
}
HALF_WIDTH = math.sqrt(2.0 * math.log(2.0))  # a Gaussian falls to 1/2 at c ± HALF_WIDTH·σ
# The largest grid partition built by default.  A grid has prod(n_terms) rules and a forward
# pass holds (batch, rules, inputs) log memberships: 4096 rules on 12 inputs is about 100 MB
# for 512 samples in float32, while 4 terms on 10 inputs (1,048,576 rules) would need about
# 14 GB for their rule table and first-order consequents alone.
MAX_GRID_RULES = 4096
# fit undoes an epoch whose error is not finite or exceeds this multiple of the best so far
EXPLODED = 100.0
# ... and stops (with a warning) after this many undone epochs in a row
MAX_UNDONE = 10


def _terms_per_input(n_terms: int | Sequence[int], in_features: int) -> list[int]:
    if isinstance(n_terms, int) and not isinstance(n_terms, bool):
        return [check_size(n_terms, "n_terms")] * in_features
    counts = list(n_terms)
    if len(counts) != in_features:
        raise ValueError(
            f"n_terms must be an int or {in_features} (in_features) counts, got {counts}"
        )
    return [check_size(t, "n_terms entries") for t in counts]


def _check_grid_size(counts: list[int], out_features: int, order: int, limit: int) -> None:
    """Refuse a grid partition of more than ``limit`` rules before anything is allocated."""
    n_rules = math.prod(counts)
    if n_rules <= limit:
        return
    d = len(counts)
    # the rule table (int64 term indices) and the consequents, in float32
    gigabytes = n_rules * (8 * d + 4 * out_features * (d + 1 if order == 1 else 1)) / 1e9
    same = len(set(counts)) == 1
    terms = (
        f"{counts[0]} terms on each of {d} inputs ({counts[0]}^{d})"
        if same
        else (f"terms {counts} on {d} inputs")
    )
    raise ValueError(
        f"a grid partition with {terms} makes {n_rules:,} rules, more than max_grid_rules="
        f"{limit:,}: its rule table and consequents alone would take {gigabytes:.3g} GB, and "
        f"every forward pass a (batch, {n_rules:,}, {d}) tensor. Use clustered rules instead, "
        f"rules='scatter' with n_rules=… (a few dozen, placed by k-means in initialize), or "
        f"torchfuzzy.sklearn.ANFISRegressor / TSKRegressor; raise max_grid_rules to build the "
        f"grid anyway"
    )


class MembershipLayer(nn.Module):
    r"""Layer 1: the membership :math:`\mu_{d,t}(x_d)` of every input in each of its terms.

    Args:
        in_features: inputs ``D``.
        n_terms: terms per input, one count for all or one per input (they may differ; the
            parameter tensors are padded to the largest count and padded terms are unused).
        kind: ``"bell"`` (Jang's default), ``"gaussian"``, ``"triangular"``, ``"trapezoidal"``
            or ``"sigmoid"``.

    Shape:
        ``(N, D)`` → ``(N, D, T)`` with ``T = max(n_terms)``.

    Attributes:
        params: one ``(D, T)`` parameter per membership parameter (bell: ``a, b, c``), spread
            evenly over ``[-1, 1]`` by ``reset_parameters`` (see :meth:`spread`).
        valid: ``(D, T)`` bool buffer, False on padding.

    The width parameters (bell ``a``, Gaussian ``sigma``) enter only through ``|·|`` and are
    trained unconstrained, as in Jang (1993); triangular and trapezoidal parameters are sorted
    before use so the feet and peaks never cross.
    """

    def __init__(
        self,
        in_features: int,
        n_terms: int | Sequence[int] = 2,
        kind: str = "bell",
        device=None,
        dtype=None,
    ) -> None:
        super().__init__()
        self.in_features = check_size(in_features, "in_features")
        self.n_terms = _terms_per_input(n_terms, in_features)
        self.kind_name = kind
        self.kind = get_membership(kind)
        shape = (in_features, max(self.n_terms))
        kw = {"device": device, "dtype": dtype}
        self.params = nn.ParameterDict(
            {name: nn.Parameter(torch.empty(shape, **kw)) for name in self.kind.params}
        )
        valid = torch.arange(shape[1])[None, :] < torch.tensor(self.n_terms)[:, None]
        self.register_buffer("valid", valid.to(device))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        ref = self.params[self.kind.params[0]]
        self.spread(ref.new_full((self.in_features,), -1.0), ref.new_ones(self.in_features))

    @torch.no_grad()
    def spread(self, low: Tensor, high: Tensor) -> None:
        """Jang's initial grid: each input's terms evenly spaced from ``low`` to ``high``
        (``(D,)``), neighbours crossing at membership 1/2 (bell: ``a`` = half the spacing,
        ``b = 2``)."""
        ref = self.params[self.kind.params[0]]
        low, high = low.to(ref), high.to(ref)
        for d, count in enumerate(self.n_terms):  # D iterations, at initialisation only
            span = (high[d] - low[d]).clamp_min(torch.finfo(ref.dtype).eps)
            centers = torch.linspace(0.0, 1.0, count, dtype=ref.dtype, device=ref.device)
            centers = low[d] + span * centers if count > 1 else (low[d] + high[d])[None] / 2
            half = span / (2 * (count - 1)) if count > 1 else span / 2
            self._set_terms(d, centers, half.expand(count))

    @torch.no_grad()
    def place(self, centers: Tensor, half_widths: Tensor) -> None:
        """Scatter terms: term ``t`` of input ``d`` at ``centers[t, d]`` with membership 1/2 at
        ``± half_widths[t, d]`` (``(T, D)`` each, as clustering gives them)."""
        ref = self.params[self.kind.params[0]]
        for d in range(self.in_features):
            self._set_terms(d, centers[:, d].to(ref), half_widths[:, d].to(ref))

    def _set_terms(self, d: int, centers: Tensor, half: Tensor) -> None:
        count = self.n_terms[d]
        values = {
            "bell": {"a": half, "b": torch.full_like(half, 2.0), "c": centers},
            "gaussian": {"c": centers, "sigma": half / HALF_WIDTH},
            "triangular": {"a": centers - 2 * half, "b": centers, "c": centers + 2 * half},
            "trapezoidal": {
                "a": centers - 1.5 * half,
                "b": centers - 0.5 * half,
                "c": centers + 0.5 * half,
                "d": centers + 1.5 * half,
            },
            # falling for the lower half of the terms, rising for the upper half
            "sigmoid": {
                "a": (2.0 / half)
                * torch.where(torch.arange(count, device=half.device) < count // 2, -1.0, 1.0).to(
                    half
                ),
                "c": centers,
            },
        }[self.kind_name]
        for name, value in values.items():
            param = self.params[name]
            param[d, :count] = value
            param[d, count:] = value[0]  # padding: harmless copies, never used by a rule

    def stacked(self) -> list[Tensor]:
        """The parameters in call order, each ``(D, T)`` (sorted for ordered kinds)."""
        values = [self.params[name] for name in self.kind.params]
        if self.kind.ordered:
            values = list(torch.stack(values, -1).sort(-1).values.unbind(-1))
        return values

    def centers(self) -> Tensor:
        """``(D, T)`` location of every term (for labels)."""
        return self.stacked()[self.kind.params.index(self.kind.center)]

    def forward(self, x: Tensor) -> Tensor:
        return self.kind.fn(x[:, :, None], *self.stacked())  # (N, D, T)

    def log_membership(self, x: Tensor) -> Tensor:
        """``log μ`` ``(N, D, T)``, finite for every kind and every input."""
        return self.kind.log_fn(x[:, :, None], *self.stacked())

    def extra_repr(self) -> str:
        return f"in_features={self.in_features}, n_terms={self.n_terms}, kind={self.kind_name!r}"


class RuleLayer(nn.Module):
    r"""Layer 2: rule firing strengths :math:`w_r = T_d\, \mu_{d, k_{rd}}(x_d)`.

    Args:
        term_index: ``(R, D)`` integer tensor, the term of each input that rule ``r`` uses
            (see :meth:`grid` and :meth:`scatter`).
        t_norm: ``"product"`` or ``"min"``.

    Shape:
        ``(N, D, T)`` memberships → ``(N, R)``.
    """

    def __init__(self, term_index: Tensor, t_norm: str = "product") -> None:
        super().__init__()
        term_index = check_tensor(term_index, "term_index")
        if term_index.dim() != 2 or term_index.dtype in (torch.float32, torch.float64):
            raise ValueError(
                f"term_index must be an (n_rules, in_features) integer tensor, got shape "
                f"{tuple(term_index.shape)} and dtype {term_index.dtype}"
            )
        if term_index.numel() and not term_index.is_meta and int(term_index.min()) < 0:
            raise ValueError("term_index must be >= 0")
        self.t_norm_name = t_norm
        # the log-domain forms exist for these two only (a product of many small memberships
        # underflows otherwise)
        choose(t_norm, LOG_T_NORMS, "T-norm")
        self.register_buffer("term_index", term_index.long())

    @staticmethod
    def grid(n_terms: Sequence[int], device=None) -> Tensor:
        """Every combination of one term per input, the first input varying slowest (Jang's
        ordering): ``(prod(n_terms), D)``."""
        axes = [torch.arange(t, device=device) for t in n_terms]
        return torch.cartesian_prod(*axes).reshape(-1, len(n_terms))

    @staticmethod
    def scatter(n_rules: int, in_features: int, device=None) -> Tensor:
        """Each rule has its own term on every input (clustered rules): ``(R, D)``."""
        return torch.arange(n_rules, device=device)[:, None].repeat(1, in_features)

    @property
    def n_rules(self) -> int:
        return self.term_index.shape[0]

    def _gather(self, mu: Tensor) -> Tensor:
        index = self.term_index.T[None].expand(mu.shape[0], -1, -1)  # (N, D, R)
        return mu.gather(2, index).transpose(1, 2)  # (N, R, D)

    def forward(self, mu: Tensor) -> Tensor:
        return T_NORMS[self.t_norm_name](self._gather(mu))  # (N, R)

    def log_firing(self, log_mu: Tensor) -> Tensor:
        return LOG_T_NORMS[self.t_norm_name](self._gather(log_mu))  # (N, R)

    def extra_repr(self) -> str:
        return f"n_rules={self.n_rules}, t_norm={self.t_norm_name!r}"


class NormalisationLayer(nn.Module):
    r"""Layer 3: :math:`\bar w_r = w_r / \sum_s w_s`.

    ``forward`` takes firing strengths; if every one of a sample's is 0 it returns equal
    weights rather than ``0/0``.  :meth:`from_log` takes log firing strengths (a softmax) and
    never meets that case.
    """

    def forward(self, w: Tensor) -> Tensor:
        total = w.sum(-1, keepdim=True)
        uniform = torch.full_like(w, 1.0 / w.shape[-1])
        return torch.where(total > 0, w / torch.where(total > 0, total, 1.0), uniform)

    def from_log(self, log_w: Tensor) -> Tensor:
        # a sample that fires no rule at all (every log strength -inf: spike-like terms far
        # away) gets equal weights, as forward gives them, instead of the softmax's 0 / 0
        silent = torch.isneginf(log_w).all(-1, keepdim=True)
        return torch.where(silent, 0.0, log_w).softmax(-1)


class TSKConsequent(nn.Module):
    r"""Layer 4: :math:`\bar w_r f_r(x)` with :math:`f_r(x) = C_r x + c_r` (order 1) or
    :math:`f_r = c_r` (order 0), for every output.

    Shape:
        ``x (N, D)``, ``w̄ (N, R)`` → ``(N, R, O)``.

    Attributes:
        coefficients: ``(R, O, D)`` (order 1 only), zeros.
        constants: ``(R, O)``, zeros.
    """

    def __init__(
        self,
        in_features: int,
        n_rules: int,
        out_features: int,
        order: int = 1,
        device=None,
        dtype=None,
    ) -> None:
        super().__init__()
        if order not in (0, 1):
            raise ValueError(f"order must be 0 or 1, got {order!r}")
        self.in_features, self.n_rules, self.out_features, self.order = (
            in_features,
            n_rules,
            out_features,
            order,
        )
        kw = {"device": device, "dtype": dtype}
        self.constants = nn.Parameter(torch.zeros(n_rules, out_features, **kw))
        self.coefficients = (
            nn.Parameter(torch.zeros(n_rules, out_features, in_features, **kw))
            if order == 1
            else None
        )

    @torch.no_grad()
    def reset_parameters(self) -> None:
        """Every consequent 0 (the least-squares step of hybrid learning sets them)."""
        self.constants.zero_()
        if self.coefficients is not None:
            self.coefficients.zero_()

    def rule_outputs(self, x: Tensor) -> Tensor:
        """``f_r(x)`` for every rule: ``(N, R, O)``."""
        out = self.constants.expand(x.shape[0], -1, -1)
        if self.coefficients is not None:
            out = out + torch.einsum("nd,rod->nro", x, self.coefficients)
        return out

    def forward(self, x: Tensor, normalised: Tensor) -> Tensor:
        return normalised[:, :, None] * self.rule_outputs(x)  # (N, R, O)

    def design_matrix(self, x: Tensor, normalised: Tensor) -> Tensor:
        """The output is linear in the consequents: ``y = Φ θ`` with ``Φ`` ``(N, R·(D+1))``
        (order 1: columns ``w̄_r x_1 … w̄_r x_D, w̄_r`` per rule) and ``θ`` from
        :meth:`get_theta`."""
        if self.coefficients is None:
            return normalised
        augmented = torch.cat([x, torch.ones_like(x[:, :1])], 1)  # (N, D+1)
        return (normalised[:, :, None] * augmented[:, None, :]).flatten(1)

    def get_theta(self) -> Tensor:
        if self.coefficients is None:
            return self.constants
        theta = torch.cat([self.coefficients, self.constants[:, :, None]], 2)  # (R, O, D+1)
        return theta.permute(0, 2, 1).reshape(-1, self.out_features)

    @torch.no_grad()
    def set_theta(self, theta: Tensor) -> None:
        if self.coefficients is None:
            self.constants.copy_(theta)
            return
        theta = theta.reshape(self.n_rules, self.in_features + 1, self.out_features)
        self.coefficients.copy_(theta[:, :-1].permute(0, 2, 1))
        self.constants.copy_(theta[:, -1])

    def extra_repr(self) -> str:
        return f"n_rules={self.n_rules}, out_features={self.out_features}, order={self.order}"


class SumLayer(nn.Module):
    """Layer 5: the sum over rules, ``(N, R, O)`` → ``(N, O)``."""

    def forward(self, weighted: Tensor) -> Tensor:
        return weighted.sum(1)


@register_rule_model("ANFIS")
class ANFIS(RuleText, Function):
    r"""First- or zero-order Sugeno fuzzy model in Jang's five-layer network (Fig 2.25):

    .. math::
        f(x) = \sum_r \bar w_r (C_r x + c_r), \quad
        \bar w_r = \frac{\prod_d \mu_{d,k_{rd}}(x_d)}{\sum_s \prod_d \mu_{d,k_{sd}}(x_d)}

    Args:
        in_features: inputs ``D``.
        n_terms: terms per input (grid partition), an int or one count per input.
        out_features: outputs ``O``.
        membership: ``"bell"``, ``"gaussian"``, ``"triangular"``, ``"trapezoidal"`` or
            ``"sigmoid"``.
        rules: ``"grid"`` (every combination of terms, ``prod(n_terms)`` rules),
            ``"scatter"`` (``n_rules`` rules with a term each on every input, placed by
            clustering in :meth:`initialize`) or an explicit ``(R, D)`` term-index tensor.
        n_rules: rule count for ``rules="scatter"``.
        max_grid_rules: a grid of more rules is refused up front (its size, the memory it would
            take and the clustered alternative in the message), default ``MAX_GRID_RULES``.
        t_norm: ``"product"`` or ``"min"``.
        order: consequent order, 0 or 1.

    Shape:
        ``(*, in_features)`` → ``(*, out_features)``

    Example:
        >>> x = torch.rand(200, 2) * 2 - 1; y = (3 * x).sin().prod(1, keepdim=True)
        >>> model = ANFIS(2, 3, 1).initialize(x, y).fit(x, y, epochs=20)
        >>> model(x).shape
        torch.Size([200, 1])
    """

    define_terms = True  # grid rules share their terms: each is written once, on a TERM line

    def __init__(
        self,
        in_features: int,
        n_terms: int | Sequence[int] = 2,
        out_features: int = 1,
        membership: str = "bell",
        rules: str | Tensor = "grid",
        n_rules: int | None = None,
        t_norm: str = "product",
        order: int = 1,
        max_grid_rules: int = MAX_GRID_RULES,
        device=None,
        dtype=None,
    ) -> None:
        super().__init__(in_features, out_features)
        get_membership(membership)
        check_size(max_grid_rules, "max_grid_rules")
        choose(t_norm, LOG_T_NORMS, "T-norm")
        if isinstance(rules, Tensor):
            term_index = rules
            counts = _terms_per_input(n_terms, in_features)
            if term_index.dim() != 2 or term_index.shape[1] != in_features:
                raise ValueError(
                    f"rules must have shape (n_rules, {in_features}), got {tuple(term_index.shape)}"
                )
            too_big = term_index >= torch.tensor(counts, device=term_index.device)
            if bool(too_big.any()):
                raise ValueError(f"rules refers to a term beyond n_terms={counts}")
            self.partition = "explicit"
        elif rules == "grid":
            if n_rules is not None:
                raise ValueError("n_rules is set by n_terms for grid rules; leave it None")
            counts = _terms_per_input(n_terms, in_features)
            _check_grid_size(counts, out_features, order, max_grid_rules)
            term_index = RuleLayer.grid(counts, device)
            self.partition = "grid"
        elif rules == "scatter":
            if n_rules is None:
                raise ValueError("rules='scatter' needs n_rules")
            check_size(n_rules, "n_rules")
            counts = [n_rules] * in_features
            term_index = RuleLayer.scatter(n_rules, in_features, device)
            self.partition = "scatter"
        else:
            raise ValueError(
                f"rules must be 'grid', 'scatter' or a term-index tensor, got {rules!r}"
            )
        self.n_rules = term_index.shape[0]
        self.order = order
        self.membership = MembershipLayer(in_features, counts, membership, device, dtype)
        self.rule_layer = RuleLayer(term_index.to(device), t_norm)
        self.normalisation = NormalisationLayer()
        self.consequent = TSKConsequent(
            in_features, self.n_rules, out_features, order, device, dtype
        )
        self.summation = SumLayer()
        self.term_names: list[list[str]] | None = None  # linguistic labels from rule text

    def reset_parameters(self) -> None:
        """Back to the state after construction: terms spread evenly over ``[-1, 1]`` on each
        input, every consequent 0 (then :meth:`initialize` places them on data)."""
        self.membership.reset_parameters()
        self.consequent.reset_parameters()

    # ----------------------------------------------------------------- the network
    def normalised_firing(self, x: Tensor) -> Tensor:
        """``w̄`` ``(*, in_features)`` → ``(*, n_rules)``."""
        x = self.check_input(x)
        flat = self._normalised(x.reshape(-1, self.in_features))
        return flat.reshape(*x.shape[:-1], self.n_rules)

    def _normalised(self, x: Tensor) -> Tensor:
        log_w = self.rule_layer.log_firing(self.membership.log_membership(x))  # (N, R)
        return self.normalisation.from_log(log_w)

    def forward_flat(self, x: Tensor) -> Tensor:
        return self.combine(x, self._normalised(x))

    def combine(self, x: Tensor, normalised: Tensor) -> Tensor:
        """Layers 4 and 5: the output from the inputs ``(N, D)`` and the normalised firing
        ``(N, R)``."""
        return self.summation(self.consequent(x, normalised))

    def premise_parameters(self) -> list[nn.Parameter]:
        return list(self.membership.parameters())

    def consequent_parameters(self) -> list[nn.Parameter]:
        return list(self.consequent.parameters())

    # ----------------------------------------------------------------- learning
    @torch.no_grad()
    def initialize(
        self,
        x: Tensor,
        y: Tensor | None = None,
        method: str | None = None,
        generator: torch.Generator | None = None,
    ) -> ANFIS:
        """Place the premises on the data, then (with ``y``) solve the consequents.

        Grid rules: each input's terms spread evenly over its data range (Jang's initial
        membership functions, so inputs of any scale start well covered).  Scatter rules:
        ``method`` ``"kmeans"`` (default), ``"fcm"``, ``"subtractive"`` or ``"samples"``
        places one term per rule and input at a cluster centre, half-width from the spread of
        the cluster's samples (at least a tenth of the input's spread).
        """
        targets = y if y is not None else x.new_zeros(x.shape[:-1] + (self.out_features,))
        x, targets = check_samples(x, targets, self.in_features, self.out_features, self.dtype)
        if self.partition != "scatter":
            if method not in (None, "grid"):
                raise ValueError(
                    f"{self.partition} rules are initialised on a grid, not {method!r}"
                )
            self.membership.spread(x.amin(0), x.amax(0))
        else:
            centers, spreads = place_rules(x, self.n_rules, method or "kmeans", generator)
            half = spreads * HALF_WIDTH
            self.membership.place(centers, half)
        if y is not None:
            self.fit_consequents(x, targets)
        return self

    @torch.no_grad()
    def fit_consequents(
        self, x: Tensor, y: Tensor, ridge: float = 0.0, sample_weight: Tensor | None = None
    ) -> ANFIS:
        """Jang's forward pass: premises fixed, consequents by least squares on the whole
        batch (float64, on the data's device, optional ridge and per-sample weights)."""
        x, y = check_samples(x, y, self.in_features, self.out_features, self.dtype, self.device)
        design = self.consequent.design_matrix(x, self._normalised(x))
        self.consequent.set_theta(least_squares(design, y, ridge, sample_weight))
        return self

    @torch.no_grad()
    def set_linear(self, coefficients: Tensor, constants: Tensor) -> ANFIS:
        """Give every rule the same linear consequent ``coefficients`` ``(O, D)``,
        ``constants`` ``(O,)``: the normalised firing sums to 1, so the model then computes
        exactly that linear function, whatever its premises (a warm start from a linear fit;
        for a TSK, without layer normalisation)."""
        if self.order != 1:
            raise ValueError("set_linear needs a first-order model (order=1)")
        shape = (self.out_features, self.in_features)
        if tuple(coefficients.shape) != shape or tuple(constants.shape) != shape[:1]:
            raise ValueError(
                f"coefficients must have shape {shape} and constants ({shape[0]},), got "
                f"{tuple(coefficients.shape)} and {tuple(constants.shape)}"
            )
        self.consequent.coefficients.copy_(coefficients.to(self.consequent.coefficients))
        self.consequent.constants.copy_(constants.to(self.consequent.constants))
        return self

    def _term_params(self) -> list[Tensor]:
        """The membership parameters ``(D, T)`` each, in call order, as a product-T-norm rule
        base reads them (what :meth:`rules` and :meth:`to_fis` write)."""
        return self.membership.stacked()

    def fit(
        self,
        x: Tensor,
        y: Tensor,
        epochs: int = 100,
        method: str = "hybrid",
        optimizer: torch.optim.Optimizer | None = None,
        step_size: float = 0.01,
        ridge: float = 0.0,
        x_check: Tensor | None = None,
        y_check: Tensor | None = None,
        callback: Callable[[int, dict[str, float]], None] | None = None,
        sample_weight: Tensor | None = None,
        restore_best: bool = False,
        patience: int | None = None,
    ) -> ANFIS:
        """Train for ``epochs`` passes over the full batch.

        ``method="hybrid"`` (Jang): each epoch the consequents are solved by least squares,
        the error is measured, then the premises take one gradient step; after the last
        epoch the consequents are solved once more.  ``method="backprop"``: every parameter
        by gradient.  The step is ``optimizer``'s (any torch optimiser over the parameters
        being trained) or, by default, :class:`JangStepRule` with initial ``step_size``.

        Guarded: an epoch whose error is not finite, or above ``EXPLODED`` times the best
        error so far, is undone — the parameters return to the last good epoch's and every
        step size is halved — and after ``MAX_UNDONE`` undone epochs in a row the fit stops
        there with a warning (``history_["undone"]`` counts them).  ``restore_best`` ends on
        the epoch with the lowest check error (the training error without check data), as
        Jang chose his final models; ``patience`` stops the fit after that many epochs
        without a lower one (early stopping).  Least squares with more consequents than
        samples and no ``ridge`` interpolates the data, and says so in a warning.

        Per-epoch figures (``train_rmse``, ``check_rmse`` with check data, ``step_size``)
        go to ``callback(epoch, figures)`` and to ``self.history_``; ``sample_weight``
        ``(N,)`` weighs each sample's squared error (in the least squares too).
        """
        choose(method, {"hybrid": 0, "backprop": 0}, "training method")
        check_size(epochs, "epochs", minimum=0)
        if patience is not None:
            check_size(patience, "patience")
        x, y = check_samples(x, y, self.in_features, self.out_features, self.dtype, self.device)
        weight = check_sample_weight(sample_weight, x)
        if (x_check is None) != (y_check is None):
            raise ValueError("give both x_check and y_check, or neither")
        if x_check is not None:
            x_check, y_check = check_samples(
                x_check, y_check, self.in_features, self.out_features, self.dtype, self.device
            )
        unknowns = self.n_rules * (self.in_features + 1 if self.order == 1 else 1)
        if method == "hybrid" and ridge == 0 and unknowns > x.shape[0]:
            warnings.warn(
                f"ANFIS has {unknowns} consequents per output for {x.shape[0]} samples: least "
                f"squares interpolates the training data and will not generalise; use fewer "
                f"rules (rules='scatter', n_rules=…), ridge > 0, or "
                f"torchfuzzy.sklearn.ANFISRegressor",
                stacklevel=2,
            )
        trained = self.premise_parameters() if method == "hybrid" else list(self.parameters())
        optimizer = optimizer or JangStepRule(trained, step_size=step_size)
        self.history_: dict[str, list[float]] = {"train_rmse": [], "step_size": [], "undone": []}
        if x_check is not None:
            self.history_["check_rmse"] = []

        def weighted_mse(prediction: Tensor, target: Tensor) -> Tensor:
            w = weight.to(prediction.dtype)
            return ((prediction - target).square().mean(-1) * w).sum() / w.sum()

        def record(epoch: int) -> dict[str, float]:
            train_mse = weighted_mse(self.forward_flat(x).double(), y.double())
            figures = {"train_rmse": float(train_mse.sqrt())}
            if x_check is not None:
                figures["check_rmse"] = rmse(self.forward_flat(x_check), y_check)
            figures["step_size"] = float(optimizer.param_groups[0]["lr"])
            for key, value in figures.items():
                self.history_[key].append(value)
            self.history_["undone"].append(undone)
            if callback is not None:
                callback(epoch, figures)
            return figures

        undone, in_a_row, lowest = 0, 0, math.inf
        good = state_copy(self)  # the last state whose error was finite
        best = (math.inf, good, 0)  # (selection error, state, epoch): restore_best, patience
        for epoch in range(epochs):
            finite = all(bool(torch.isfinite(p).all()) for p in self.parameters())
            if finite and method == "hybrid":
                self.fit_consequents(x, y, ridge, weight)
            optimizer.zero_grad()
            loss = weighted_mse(self.forward_flat(x), y)
            error = float(loss.detach()) if finite else math.nan
            if not math.isfinite(error) or error > EXPLODED * lowest:
                self.load_state_dict(good)  # undo the step that led here
                for group in optimizer.param_groups:
                    group["lr"] *= 0.5
                undone, in_a_row = undone + 1, in_a_row + 1
                if in_a_row >= MAX_UNDONE:
                    warnings.warn(
                        f"ANFIS.fit stopped at epoch {epoch}: {in_a_row} steps in a row made the "
                        f"error non-finite or exploding and were undone",
                        stacklevel=2,
                    )
                    break
                continue
            in_a_row, lowest = 0, min(lowest, error)
            loss.backward()
            with torch.no_grad():
                figures = record(epoch)
            good = state_copy(self)
            chosen = figures.get("check_rmse", figures["train_rmse"])
            if chosen < best[0]:
                best = (chosen, good if restore_best else None, epoch)
            elif patience is not None and epoch - best[2] >= patience:
                break
            if isinstance(optimizer, JangStepRule):
                optimizer.observe(error)
            optimizer.step()
        if method == "hybrid":
            self.fit_consequents(x, y, ridge, weight)
        with torch.no_grad():
            figures = record(epochs)
            chosen = figures.get("check_rmse", figures["train_rmse"])
            if not math.isfinite(chosen):
                self.load_state_dict(good)
            elif restore_best and best[0] < chosen:
                self.load_state_dict(best[1])
        return self

    # ----------------------------------------------------------------- rules
    def _term_labels(self, labels: int | Sequence[str] | None) -> list[list[str]] | None:
        """``[d][t]`` label of every term: computed from the centres when ``labels`` is given,
        else the ones read from rule text, else none."""
        if labels is None:
            return self.term_names
        centers = self.membership.centers().detach()  # (D, T)
        rows = []
        for d, count in enumerate(self.membership.n_terms):
            column = centers[d, :count, None]  # (T, 1)
            rows.append([row[0] for row in linguistic_labels(column, labels)])
        return rows

    def rules(
        self,
        input_names: Sequence[str] | None = None,
        output_names: Sequence[str] | None = None,
        labels: int | Sequence[str] | None = None,
        x: Tensor | None = None,
        min_firing: float = 0.0,
    ) -> list[Rule]:
        """One :class:`Rule` per rule: its membership function on each input (with the
        term's label) and its consequent equation; with data ``x``, each rule's mean
        normalised firing strength, and pruning below ``min_firing``.

        Printed as ``R1: IF x1 is low bell(a=0.44, b=2, c=0.43) AND … THEN
        y = 0.21*x1 + … + 0.03``.
        """
        inputs, outputs = io_names(self, input_names, output_names)
        names = self._term_labels(labels)
        params = [p.detach().double().cpu() for p in self._term_params()]
        theta_c = self.consequent.constants.detach().double().cpu()
        theta_k = (
            self.consequent.coefficients.detach().double().cpu()
            if self.consequent.coefficients is not None
            else None
        )
        firing = (
            mean_firing(self.normalised_firing(x).reshape(-1, self.n_rules))
            if x is not None
            else None
        )
        result = []
        for r, row in enumerate(self.rule_layer.term_index.tolist()):
            antecedents = [
                Antecedent(
                    inputs[d],
                    self.membership.kind_name,
                    {n: float(p[d, t]) for n, p in zip(self.membership.kind.params, params)},
                    names[d][t] if names else None,
                )
                for d, t in enumerate(row)
            ]
            consequents = dict(zip(outputs, theta_c[r].tolist()))
            coefficients = (
                {o: dict(zip(inputs, theta_k[r, j].tolist())) for j, o in enumerate(outputs)}
                if theta_k is not None
                else {}
            )
            rule = Rule(f"R{r + 1}", antecedents, consequents, coefficients)
            rule.firing = firing[r] if firing is not None else None
            result.append(rule)
        return prune(result, min_firing)

    def rule_settings(self) -> dict[str, object]:
        return {
            "membership": self.membership.kind_name,
            "t_norm": self.rule_layer.t_norm_name,
            "order": self.order,
        }

    def to_fis(
        self, input_names: Sequence[str] | None = None, output_names: Sequence[str] | None = None
    ):
        """The network as a Sugeno :class:`~torchfuzzy.FIS` (its T-norm, weighted average, its
        linear or constant consequents) that gives the same outputs; terms keep the
        linguistic labels the model was read with, or are named ``t1 …`` per input."""
        from torchfuzzy.fis import sugeno_fis

        inputs, outputs = io_names(self, input_names, output_names)
        layer = self.membership
        values = [p.detach().double().cpu() for p in self._term_params()]
        input_terms = []
        for d, count in enumerate(layer.n_terms):
            names = self.term_names[d] if self.term_names else [f"t{k + 1}" for k in range(count)]
            input_terms.append(
                [
                    (
                        names[k],
                        layer.kind_name,
                        {p: float(v[d, k]) for p, v in zip(layer.kind.params, values)},
                    )
                    for k in range(count)
                ]
            )
        return sugeno_fis(
            inputs,
            outputs,
            input_terms,
            self.rule_layer.term_index.cpu(),
            self.consequent.constants,
            self.consequent.coefficients,
            conjunction=self.rule_layer.t_norm_name,
            dtype=self.dtype,
        )

    @classmethod
    def from_parsed_rules(cls, parsed: ParsedRules) -> ANFIS:
        settings = parsed.settings
        for key in ("inputs", "outputs"):
            if key not in settings:
                raise ValueError(f"ANFIS rule text header must give {key}=…")
        inputs, outputs = settings["inputs"].split(","), settings["outputs"].split(",")
        kind_name = settings.get("membership", "bell")
        kind = get_membership(kind_name)
        order = int(settings.get("order", 1))
        if not parsed.rules:
            raise ValueError("ANFIS rule text holds no rules")
        terms: list[list[tuple[float, ...]]] = [[] for _ in inputs]
        labels: list[list[str | None]] = [[] for _ in inputs]
        index, consts, coefs = [], [], []
        for rule in parsed.rules:
            by_input = {a.input: a for a in rule.antecedents}
            if sorted(by_input) != sorted(inputs) or len(rule.antecedents) != len(inputs):
                raise ValueError(
                    f"rule {rule.name} must have one term for each input {inputs}, "
                    f"got {[a.input for a in rule.antecedents]}"
                )
            row = []
            for d, name in enumerate(inputs):
                a = by_input[name]
                if a.mf != kind_name or sorted(a.params) != sorted(kind.params):
                    raise ValueError(
                        f"rule {rule.name}: term of {name} must be {kind_name}("
                        f"{', '.join(p + '=…' for p in kind.params)}), got {a.mf}{a.params}"
                    )
                key = tuple(a.params[p] for p in kind.params)
                if key not in terms[d]:
                    terms[d].append(key)
                    labels[d].append(a.label)
                row.append(terms[d].index(key))
            index.append(row)
            if sorted(rule.consequents) != sorted(outputs):
                raise ValueError(f"rule {rule.name} must give every output {outputs}")
            unknown = {i for c in rule.coefficients.values() for i in c} - set(inputs)
            if unknown or (order == 0 and rule.coefficients):
                raise ValueError(
                    f"rule {rule.name}: consequent refers to {sorted(unknown) or 'inputs'}, "
                    f"but the inputs are {inputs} and order={order}"
                )
            consts.append([rule.consequents[o] for o in outputs])
            coefs.append(
                [[rule.coefficients.get(o, {}).get(i, 0.0) for i in inputs] for o in outputs]
            )
        counts = [len(t) for t in terms]
        term_index = torch.tensor(index)
        grid = RuleLayer.grid(counts)
        rules = "grid" if torch.equal(term_index, grid) else term_index
        model = cls(
            len(inputs),
            counts,
            len(outputs),
            kind_name,
            rules,
            t_norm=settings.get("t_norm", "product"),
            order=order,
            dtype=torch.float64,
        )
        with torch.no_grad():
            for j, p in enumerate(kind.params):
                for d, values in enumerate(terms):
                    model.membership.params[p][d, : len(values)] = torch.tensor(
                        [v[j] for v in values], dtype=torch.float64
                    )
            model.consequent.constants.copy_(torch.tensor(consts, dtype=torch.float64))
            if order == 1:
                model.consequent.coefficients.copy_(torch.tensor(coefs, dtype=torch.float64))
        if all(lab is not None for row in labels for lab in row):
            model.term_names = [list(row) for row in labels]
        return model

    def extra_repr(self) -> str:
        return (
            f"in_features={self.in_features}, n_rules={self.n_rules}, "
            f"out_features={self.out_features}, partition={self.partition!r}, order={self.order}"
        )


def state_copy(module: nn.Module) -> dict[str, Tensor]:
    """A copy of ``module``'s state dict to restore later (``copy.deepcopy`` of the state
    dict costs a tenth of a small fit)."""
    return {key: value.detach().clone() for key, value in module.state_dict().items()}


def rmse(prediction: Tensor, target: Tensor) -> float:
    return float((prediction - target).detach().double().square().mean().sqrt())


class JangStepRule(torch.optim.Optimizer):
    r"""Jang's (1993) premise update: a step of fixed length ``k`` along the negative
    gradient, :math:`\Delta\alpha = -k\, g / \lVert g \rVert` (over all parameters), with
    ``k`` adapted from the error history: ×``increase`` after the error fell in 4 epochs
    running, ×``decrease`` after it rose and fell twice in a row (oscillation).

    Call :meth:`observe` with each epoch's error before :meth:`step`.
    """

    def __init__(
        self, params, step_size: float = 0.01, increase: float = 1.1, decrease: float = 0.9
    ):
        if not step_size > 0:
            raise ValueError(f"step_size must be > 0, got {step_size}")
        super().__init__(params, {"lr": step_size})
        self.increase, self.decrease = increase, decrease
        self.errors: list[float] = []
        self._last_change = 0  # errors seen when k last changed, so one trend adapts k once

    def observe(self, error: float) -> None:
        self.errors.append(error)
        recent = self.errors[max(self._last_change, len(self.errors) - 5) :]
        moves = [b - a for a, b in zip(recent, recent[1:])]
        factor = 1.0
        if len(moves) >= 4 and all(m < 0 for m in moves[-4:]):
            factor = self.increase
        elif len(moves) >= 4 and [m > 0 for m in moves[-4:]] == [True, False, True, False]:
            factor = self.decrease
        if factor != 1.0:
            self._last_change = len(self.errors) - 1
            for group in self.param_groups:
                group["lr"] *= factor

    @torch.no_grad()
    def step(self, closure=None):
        loss = closure() if closure is not None else None
        for group in self.param_groups:
            grads = [p.grad for p in group["params"] if p.grad is not None]
            if not grads:
                continue
            norm = torch.sqrt(sum(g.double().square().sum() for g in grads))
            if norm == 0:
                continue
            for p in group["params"]:
                if p.grad is not None:
                    p.add_(p.grad, alpha=-(group["lr"] / float(norm)))
        return loss
