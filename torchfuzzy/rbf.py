"""Radial basis function network (thesis eq 2.7–2.9, §2.3.1.3, Table 8.7)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from torchfuzzy._distances import squared_distances_to
from torchfuzzy._positive import check_positive_tensor, positive, softplus_inverse
from torchfuzzy._validation import check_positive, check_samples, check_size
from torchfuzzy.clustering import kmeans
from torchfuzzy.function import Function
from torchfuzzy.rules import (
    ParsedRules,
    RuleText,
    about_rules,
    about_tensors,
    io_names,
    prune,
    register_rule_model,
)


def least_squares(
    features: Tensor, targets: Tensor, ridge: float = 0.0, sample_weight: Tensor | None = None
) -> Tensor:
    """Solve ``min Σ_n w_n ||features_n @ W - targets_n||^2 + ridge ||W||^2`` in float64 on
    the data's device; returns ``W`` with ``features``' dtype.

    Columns are scaled to unit norm before the solve (and the solution scaled back), so
    features of very different magnitudes (inputs in metres next to inputs in millimetres)
    do not ruin the conditioning.  A design holding NaN or Inf (premises trained into
    nonsense) is refused by name: LAPACK would only fail an internal assertion on it.
    """
    a, b = features.double(), targets.double()
    if not bool(torch.isfinite(a).all()):
        raise ValueError(
            "the least-squares design matrix contains NaN or Inf (the premises that build it "
            "are no longer finite)"
        )
    if sample_weight is not None:
        root = sample_weight.double().clamp_min(0.0).sqrt()[:, None]  # (N, 1)
        a, b = a * root, b * root
    scale = a.norm(dim=0).clamp_min(torch.finfo(a.dtype).tiny)  # (K,)
    if ridge > 0:
        # the penalty is on W itself: ridge ||W||^2 = ridge ||diag(1/scale) (scale W)||^2
        penalty = torch.diag(ridge**0.5 / scale)
        a_scaled = torch.cat([a / scale, penalty])
        b = torch.cat([b, b.new_zeros(a.shape[1], b.shape[1])])
    else:
        a_scaled = a / scale
    # gelsd (SVD) handles rank-deficient designs but exists on the CPU only; its SVD can
    # fail to converge on a nearly degenerate design, where the QR with pivoting of gelsy
    # still solves it
    driver = "gelsd" if a.device.type == "cpu" else None
    try:
        solution = torch.linalg.lstsq(a_scaled, b, driver=driver).solution
    except torch.linalg.LinAlgError:
        if driver != "gelsd":
            raise
        solution = torch.linalg.lstsq(a_scaled, b, driver="gelsy").solution
    return (solution / scale[:, None]).to(features.dtype)


@register_rule_model("RBF")
class RBF(RuleText, Function):
    r"""Gaussian RBF network :math:`y_k = \sum_j w_{kj} g_j(x) + w_{k0}` with
    :math:`g_j(x) = \exp(-|x - w_j|^2 / (2\sigma_j^2))` (eq 2.7, 2.9).

    :meth:`fit` places the centres by k-means, sets each width by eq 2.8 (the mean squared
    distance of the cluster's samples to its centre) and solves the output layer by least
    squares; all parameters are also trainable end to end by gradient.

    Args:
        in_features: inputs.
        n_centers: hidden units.
        out_features: outputs.

    Shape:
        ``(*, in_features)`` → ``(*, out_features)``

    Attributes:
        centers: ``(n_centers, in_features)`` basis centres, uniform in ``[-1, 1]``.
        widths: ``(n_centers,)`` ``σ_j > 0`` (softplus of ``raw_widths``), 1.
        weight: ``(out_features, n_centers)`` output weights, normal with std 0.1.
        bias: ``(out_features,)`` output bias ``w_k0``, 0.

    Example:
        >>> x = torch.rand(200, 2); y = x.sum(1, keepdim=True).sin()
        >>> rbf = RBF(2, 20, 1).fit(x, y, width_scale=3.0)
        >>> float((rbf(x) - y).abs().max()) < 0.1
        True
    """

    def __init__(
        self, in_features: int, n_centers: int, out_features: int, device=None, dtype=None
    ) -> None:
        super().__init__(in_features, out_features)
        self.n_centers = check_size(n_centers, "n_centers")
        kw = {"device": device, "dtype": dtype}
        self.centers = nn.Parameter(torch.empty(n_centers, in_features, **kw))
        self.raw_widths = nn.Parameter(torch.empty(n_centers, **kw))
        self.weight = nn.Parameter(torch.empty(out_features, n_centers, **kw))
        self.bias = nn.Parameter(torch.empty(out_features, **kw))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        with torch.no_grad():
            self.centers.uniform_(-1.0, 1.0)
            self.widths = torch.ones_like(self.raw_widths)
            self.weight.normal_(0.0, 0.1)
            self.bias.zero_()

    @property
    def widths(self) -> Tensor:
        return positive(self.raw_widths)

    @widths.setter
    def widths(self, value: Tensor) -> None:
        value = check_positive_tensor(value, "widths", tuple(self.raw_widths.shape))
        with torch.no_grad():
            self.raw_widths.copy_(softplus_inverse(value.to(self.raw_widths)))

    def hidden(self, x: Tensor) -> Tensor:
        """Hidden activations ``(N, in_features)`` → ``(N, n_centers)`` (eq 2.7)."""
        d2 = squared_distances_to(x, self.centers)  # (N, K)
        scale = -0.5 / self.widths.square()
        if not torch.is_grad_enabled():  # the same numbers, in place: no backward to keep
            return d2.mul_(scale).exp_()
        return torch.exp(d2 * scale)

    def forward_flat(self, x: Tensor) -> Tensor:
        return self.hidden(x) @ self.weight.T + self.bias  # (N, O)

    @torch.no_grad()
    def fit(
        self,
        x: Tensor,
        y: Tensor,
        width_scale: float = 1.0,
        ridge: float = 0.0,
        generator: torch.Generator | None = None,
    ) -> RBF:
        """k-means centres, eq 2.8 widths, least-squares output layer; returns ``self``.

        Eq 2.8 makes each width the RMS distance of the cluster's samples to its centre, which
        leaves dips between neighbouring units; ``width_scale`` (default 1: eq 2.8 as printed)
        widens every unit by that factor before the output layer is solved.

        A cluster holding a single sample has no spread; its width is set to the median width
        of the other clusters (1.0 when no cluster has any spread).
        """
        x, y = check_samples(x, y, self.in_features, self.out_features, self.dtype, self.device)
        ridge = check_positive(ridge, "ridge", allow_zero=True)
        width_scale = check_positive(width_scale, "width_scale")
        if x.shape[0] < self.n_centers:
            raise ValueError(
                f"fit needs at least n_centers={self.n_centers} samples, got {x.shape[0]}"
            )
        centers, labels = kmeans(x, self.n_centers, generator)
        d2 = (x - centers[labels]).square().sum(1)  # (N,)
        sums = x.new_zeros(self.n_centers).index_add_(0, labels, d2)
        counts = x.new_zeros(self.n_centers).index_add_(0, labels, torch.ones_like(d2))
        widths = (sums / counts.clamp_min(1)).sqrt()  # eq 2.8
        spread = widths > 0
        fallback = widths[spread].median() if bool(spread.any()) else x.new_tensor(1.0)
        self.centers.copy_(centers)
        self.widths = width_scale * torch.where(spread, widths, fallback)
        design = torch.cat([self.hidden(x), x.new_ones(x.shape[0], 1)], 1)  # (N, K + 1)
        solution = least_squares(design, y, ridge)  # (K + 1, O)
        self.weight.copy_(solution[:-1].T)
        self.bias.copy_(solution[-1])
        return self

    def rules(
        self,
        input_names: Sequence[str] | None = None,
        output_names: Sequence[str] | None = None,
        labels: int | Sequence[str] | None = None,
        x: Tensor | None = None,
        min_firing: float = 0.0,
    ):
        """One rule per hidden unit (its centre, width and output weights); with data ``x``
        the mean activation of each unit is measured and units below ``min_firing`` pruned.

        A term ``x1 is about c (±w)`` is ``exp(-(x1 - c)^2 / (2 w^2))`` (one ``w`` per
        unit); the output is the weighted *sum* of the rules plus the ``BIAS`` line.
        """
        firing = None
        if x is not None:
            x = self.check_input(x)
            firing = self.hidden(x.reshape(-1, self.in_features)).double().mean(0).tolist()
        rules = about_rules(
            self.centers,
            self.widths[:, None].expand(-1, self.in_features),
            self.weight.T,
            *io_names(self, input_names, output_names),
            labels,
            firing=firing,
        )
        return prune(rules, min_firing)

    def rule_extra(self, outputs: list[str]) -> dict[str, dict[str, float]]:
        return {"BIAS": dict(zip(outputs, self.bias.detach().double().tolist()))}

    @classmethod
    def from_parsed_rules(cls, parsed: ParsedRules) -> RBF:
        centers, widths, values, _, outputs = about_tensors(parsed)
        if not torch.allclose(widths, widths[:, :1].expand_as(widths)):
            raise ValueError("RBF rules must use one width for every input of a rule")
        bias = parsed.extra.get("BIAS", {})
        if sorted(bias) != sorted(outputs):
            raise ValueError(f"RBF rule text needs a 'BIAS: …' line for the outputs {outputs}")
        module = cls(centers.shape[1], centers.shape[0], values.shape[1], dtype=torch.float64)
        with torch.no_grad():
            module.centers.copy_(centers)
            module.widths = widths[:, 0]
            module.weight.copy_(values.T)
            module.bias.copy_(torch.tensor([bias[o] for o in outputs], dtype=torch.float64))
        return module

    def extra_repr(self) -> str:
        return (
            f"in_features={self.in_features}, n_centers={self.n_centers}, "
            f"out_features={self.out_features}"
        )
