"""Gaussian fuzzy feed-forward network (thesis eq 2.10, §2.4.1.1, Table 8.5; Wang 1994)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn

from torchfuzzy._distances import squared_distances_to
from torchfuzzy._positive import check_positive_tensor, positive, softplus_inverse
from torchfuzzy._validation import check_samples, check_size
from torchfuzzy.clustering import PLACEMENTS, place_rules
from torchfuzzy.function import Function
from torchfuzzy.rules import (
    ParsedRules,
    RuleText,
    about_rules,
    about_tensors,
    io_names,
    mean_firing,
    prune,
    register_rule_model,
)

INIT_METHODS = PLACEMENTS


@register_rule_model("GaussianFFN")
class GaussianFFN(RuleText, Function):
    r"""Fuzzy system with centre-average defuzzification, product inference, singleton
    fuzzifier and Gaussian membership (eq 2.10):

    .. math::
        f(x) = \frac{\sum_l \bar y^l \prod_i \exp(-((x_i - \bar x_i^l)/\sigma_i^l)^2)}
                    {\sum_l \prod_i \exp(-((x_i - \bar x_i^l)/\sigma_i^l)^2)}

    Computed as a softmax over the rules' log firing strengths, so it never divides 0 by 0
    however far an input lies from every rule.

    Args:
        in_features: inputs ``n``.
        n_rules: rules ``M``.
        out_features: outputs (one ``ȳ`` per rule and output).

    Shape:
        ``(*, in_features)`` → ``(*, out_features)``

    Attributes:
        centers: ``(n_rules, in_features)`` rule centres ``x̄``, uniform in ``[-1, 1]``.
        sigmas: ``(n_rules, in_features)`` widths ``σ > 0`` (softplus of ``raw_sigmas``), 1.
        consequents: ``(n_rules, out_features)`` rule outputs ``ȳ``, normal with std 0.1.

    Example:
        >>> ffn = GaussianFFN(2, 16, 1)
        >>> x = torch.rand(100, 2); y = (x[:, :1] * 3).sin()
        >>> ffn = ffn.initialize(x, y)
        >>> ffn(x).shape
        torch.Size([100, 1])
    """

    def __init__(
        self, in_features: int, n_rules: int, out_features: int, device=None, dtype=None
    ) -> None:
        super().__init__(in_features, out_features)
        self.n_rules = check_size(n_rules, "n_rules")
        kw = {"device": device, "dtype": dtype}
        self.centers = nn.Parameter(torch.empty(n_rules, in_features, **kw))
        self.raw_sigmas = nn.Parameter(torch.empty(n_rules, in_features, **kw))
        self.consequents = nn.Parameter(torch.empty(n_rules, out_features, **kw))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        with torch.no_grad():
            self.centers.uniform_(-1.0, 1.0)
            self.sigmas = torch.ones_like(self.raw_sigmas)
            self.consequents.normal_(0.0, 0.1)

    @property
    def sigmas(self) -> Tensor:
        return positive(self.raw_sigmas)

    @sigmas.setter
    def sigmas(self, value: Tensor) -> None:
        value = check_positive_tensor(value, "sigmas", tuple(self.raw_sigmas.shape))
        with torch.no_grad():
            self.raw_sigmas.copy_(softplus_inverse(value.to(self.raw_sigmas)))

    def firing_logits(self, x: Tensor) -> Tensor:
        """Log firing strength of every rule: ``(N, in_features)`` → ``(N, n_rules)``."""
        d2 = squared_distances_to(x, self.centers, self.sigmas)  # (N, R)
        return d2.neg_() if not torch.is_grad_enabled() else -d2

    def normalised_firing(self, x: Tensor) -> Tensor:
        """Firing strengths normalised to sum 1 over the rules, ``(*, in)`` → ``(*, n_rules)``."""
        x = self.check_input(x)
        flat = self.firing_logits(x.reshape(-1, self.in_features)).softmax(-1)
        return flat.reshape(*x.shape[:-1], self.n_rules)

    def forward_flat(self, x: Tensor) -> Tensor:
        logits = self.firing_logits(x)
        if not torch.is_grad_enabled():  # in place: the same numbers, no backward to keep
            return torch.softmax(logits, -1, out=logits) @ self.consequents
        return logits.softmax(-1) @ self.consequents  # (N, O)

    @torch.no_grad()
    def initialize(
        self,
        x: Tensor,
        y: Tensor | None = None,
        method: str = "kmeans",
        generator: torch.Generator | None = None,
    ) -> GaussianFFN:
        """Place the rules on the data, then fit the consequents by least squares.

        Args:
            x: ``(N, in_features)`` inputs.
            y: ``(N, out_features)`` targets; without them the consequents keep their values.
            method: ``"kmeans"``, ``"fcm"`` (fuzzy c-means), ``"subtractive"`` or ``"samples"``
                (random distinct samples).
            generator: seeds k-means, FCM and sample selection.

        Widths are each rule's per-input spread of its nearest samples (at least 1/10 of
        the input's overall spread, so no rule starts as a spike).
        """
        targets = y if y is not None else x.new_zeros(x.shape[:-1] + (self.out_features,))
        x, targets = check_samples(x, targets, self.in_features, self.out_features, self.dtype)
        centers, spreads = place_rules(x, self.n_rules, method, generator)
        self.centers.copy_(centers)
        self.sigmas = spreads
        if y is not None:
            phi = self.firing_logits(x).softmax(-1).double()  # (N, R)
            solution = torch.linalg.lstsq(phi.cpu(), targets.double().cpu(), driver="gelsd")
            self.consequents.copy_(solution.solution.to(self.consequents))
        return self

    def rules(
        self,
        input_names: Sequence[str] | None = None,
        output_names: Sequence[str] | None = None,
        labels: int | Sequence[str] | None = None,
        x: Tensor | None = None,
        min_firing: float = 0.0,
    ):
        """One rule per row of the parameters; with data ``x`` each rule's mean normalised
        firing strength is measured and rules below ``min_firing`` are pruned.

        A term ``x1 is about c (±w)`` means ``exp(-((x1 - c) / w)^2)``.
        """
        firing = (
            mean_firing(self.normalised_firing(x).reshape(-1, self.n_rules))
            if x is not None
            else None
        )
        rules = about_rules(
            self.centers,
            self.sigmas,
            self.consequents,
            *io_names(self, input_names, output_names),
            labels,
            firing=firing,
        )
        return prune(rules, min_firing)

    def to_fis(
        self, input_names: Sequence[str] | None = None, output_names: Sequence[str] | None = None
    ):
        """The network as a Sugeno :class:`~torchfuzzy.FIS` (product AND, weighted average,
        constant consequents) that gives the same outputs: :meth:`~torchfuzzy.FIS.to_text`
        and :meth:`~torchfuzzy.FIS.to_fll` then write it for other tools.  Rule ``r``'s term on
        each input is named ``r<r>``; its ``exp(-((x - c) / σ)²)`` is ``gaussian(c, σ/√2)``."""
        from torchfuzzy.fis import sugeno_fis

        inputs, outputs = io_names(self, input_names, output_names)
        centers = self.centers.detach().double().cpu()
        widths = self.sigmas.detach().double().cpu() / math.sqrt(2.0)
        input_terms = [
            [
                (f"r{r + 1}", "gaussian", {"c": float(centers[r, d]), "sigma": float(widths[r, d])})
                for r in range(self.n_rules)
            ]
            for d in range(self.in_features)
        ]
        rule_terms = torch.arange(self.n_rules)[:, None].expand(-1, self.in_features)
        return sugeno_fis(
            inputs, outputs, input_terms, rule_terms, self.consequents, dtype=self.dtype
        )

    @classmethod
    def from_parsed_rules(cls, parsed: ParsedRules) -> GaussianFFN:
        centers, widths, values, _, _ = about_tensors(parsed)
        module = cls(centers.shape[1], centers.shape[0], values.shape[1], dtype=torch.float64)
        with torch.no_grad():
            module.centers.copy_(centers)
            module.sigmas = widths
            module.consequents.copy_(values)
        return module

    def extra_repr(self) -> str:
        return (
            f"in_features={self.in_features}, n_rules={self.n_rules}, "
            f"out_features={self.out_features}"
        )
