"""First-order TSK fuzzy systems for tables of many inputs, and their mini-batch training.

:class:`TSK` is an :class:`~torchfuzzy.ANFIS` with clustered Gaussian rules (each rule its
own term on every input) and three additions from the TSK literature:

- **HTSK firing** (Cui, Wu & Xu, "Curse of dimensionality for TSK fuzzy neural networks",
  IJCNN 2021): a rule's log firing strength is the *mean* of its inputs' log memberships, not
  their sum.  The log-domain softmax of ANFIS already keeps the normalised firing from
  underflowing to ``0 / 0``; the mean keeps it from *saturating*: with the sum, the log
  strengths of 1000 inputs differ between rules by hundreds and the softmax sends every
  sample to one rule, whose gradient is then zero for the others.  For Gaussian terms the
  mean is exactly the product of memberships with widths ``σ√D``, so an HTSK model is an
  ordinary product-T-norm rule base: its rules print, export and read back as one.
- **Layer normalisation** of the normalised firing levels followed by a ReLU (Cui, Wu & Xu,
  "Layer normalization for TSK fuzzy system optimization in regression problems", IEEE TFS
  2022), optional; the result is no longer a rule base, so such a model prints no rules.
- **DropRule** (Wu, Yuan, Huang & Tan, "Optimize TSK fuzzy systems for regression problems:
  MBGD-RDA", IEEE TFS 2020): while training, each rule is left out of each sample's
  normalisation with probability ``drop_rule`` (at least one rule is always kept).

:func:`fit_minibatch` trains any ANFIS-shaped model (:class:`TSK`, :class:`ANFIS`) by
mini-batch AdamW on squared error or cross-entropy, with the uniform regularisation of rule
usage (Cui, Wu & Huang, IEEE TFS 2020), early stopping on validation data and the guard of
:meth:`ANFIS.fit`: a non-finite loss is undone, never returned.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from torchfuzzy._positive import check_positive_tensor
from torchfuzzy._validation import (
    check_interval,
    check_positive,
    check_sample_weight,
    check_samples,
    check_size,
    choose,
)
from torchfuzzy.anfis import ANFIS, MAX_UNDONE, state_copy
from torchfuzzy.clustering import place_rules
from torchfuzzy.rules import ParsedRules, register_rule_model

FIRINGS = dict.fromkeys(("htsk", "product"))
LOSSES = dict.fromkeys(("mse", "cross_entropy"))
STOP_ON = dict.fromkeys(("loss", "error"))
# below this many elements in a training step (batch × inputs × rules) fit_minibatch trains on
# one thread (see its num_threads)
SMALL_STEP = 2**20


@register_rule_model("TSK")
class TSK(ANFIS):
    r"""First- or zero-order TSK system with clustered Gaussian rules:

    .. math::
        f(x) = \sum_r \bar w_r(x)\,(C_r x + c_r), \quad
        \bar w = \operatorname{softmax}_r \Big(\tfrac{1}{D} \sum_d
        -\frac{(x_d - m_{rd})^2}{2 \sigma_{rd}^2}\Big)

    (``firing="htsk"``; ``"product"`` drops the ``1/D``: Jang's product T-norm).

    Args:
        in_features: inputs ``D``.
        n_rules: rules ``R``.
        out_features: outputs ``O`` (regression targets, or one logit per class).
        order: consequent order, 1 (linear, the default) or 0 (constant).
        firing: ``"htsk"`` (mean of log memberships) or ``"product"``.
        layer_norm: layer-normalise the ``R`` normalised firing levels, then ReLU.
        drop_rule: probability of leaving a rule out of a sample's normalisation while
            training (``model.train()``); 0 turns DropRule off.

    Shape:
        ``(*, in_features)`` → ``(*, out_features)``

    Attributes:
        membership: the :class:`~torchfuzzy.anfis.MembershipLayer`, ``c`` and ``sigma`` each
            ``(D, R)`` (rule ``r``'s term on input ``d`` in column ``r``); spread evenly
            over ``[-1, 1]`` until :meth:`initialize` places them on data.
        consequent: the :class:`~torchfuzzy.anfis.TSKConsequent`, zeros.
        norm: the ``nn.LayerNorm(R)`` with ``layer_norm=True``, else None.

    Example:
        >>> x = torch.randn(256, 100); y = x[:, :1].sin() + 0.1 * x[:, 1:2]
        >>> model = TSK(100, 8).initialize(x)
        >>> history = fit_minibatch(model, x, y, max_epochs=5)
        >>> model(x).shape
        torch.Size([256, 1])
    """

    define_terms = False  # each rule owns its terms: they are written in place

    def __init__(
        self,
        in_features: int,
        n_rules: int,
        out_features: int = 1,
        order: int = 1,
        firing: str = "htsk",
        layer_norm: bool = False,
        drop_rule: float = 0.0,
        device=None,
        dtype=None,
    ) -> None:
        check_size(n_rules, "n_rules")
        choose(firing, FIRINGS, "firing")
        super().__init__(
            in_features,
            out_features=out_features,
            membership="gaussian",
            rules="scatter",
            n_rules=n_rules,
            order=order,
            device=device,
            dtype=dtype,
        )
        self.firing = firing
        self.drop_rule = check_interval(float(drop_rule), "[0, 1)", "drop_rule")
        self.norm = nn.LayerNorm(n_rules, device=device, dtype=dtype) if layer_norm else None
        if layer_norm:
            # layer-normalised firing levels do not sum to 1, so no consequent can shift the
            # output by a constant: an offset added to it (0 unless set, e.g. by the
            # estimators, which fold their target scaling into it)
            self.register_buffer(
                "output_offset", torch.zeros(out_features, device=device, dtype=dtype)
            )
        #: the random stream DropRule draws from (None: torch's global one); set while training
        self.drop_generator: torch.Generator | None = None

    def _normalised(self, x: Tensor) -> Tensor:
        # rule r holds term r of every input (scatter rules), so the rule layer's gather is
        # the identity: the product T-norm is a sum over the inputs
        scale = 1.0 / self.in_features if self.firing == "htsk" else 1.0
        # torch.func transforms (vmap, grad) need the plain path: see _SumLogGaussian
        if torch.is_grad_enabled() and not torch._C._are_functorch_transforms_active():
            log_w = _SumLogGaussian.apply(x, *self.membership.stacked(), scale)  # (N, R)
        else:
            log_w = self.membership.log_membership(x).sum(1) * scale  # (N, D, R) -> (N, R)
        if self.training and self.drop_rule > 0:
            draw = torch.rand(
                log_w.shape, generator=self.drop_generator, device=x.device, dtype=log_w.dtype
            )
            kept = draw >= self.drop_rule
            kept = kept | ~kept.any(-1, keepdim=True)  # a sample keeps at least one rule
            log_w = log_w.masked_fill(~kept, -math.inf)
        normalised = self.normalisation.from_log(log_w)  # (N, R)
        if self.norm is not None:
            normalised = F.relu(self.norm(normalised))
        return normalised

    def combine(self, x: Tensor, normalised: Tensor) -> Tensor:
        # Σ_r w̄_r (C_r x + c_r) in one contraction (the same sum as layers 4 and 5)
        # (a batched product: torch's einsum of three operands took twice as long)
        consequent = self.consequent
        out = normalised @ consequent.constants  # (N, O)
        if consequent.coefficients is not None:
            n, (r, o, d) = x.shape[0], consequent.coefficients.shape
            each = (x @ consequent.coefficients.reshape(r * o, d).T).view(n, r, o)  # C_r x
            out = out + torch.bmm(normalised[:, None, :], each).squeeze(1)
        if self.norm is not None:
            out = out + self.output_offset
        return out

    def _term_params(self) -> list[Tensor]:
        """The terms as a product-T-norm rule base reads them (for HTSK firing, widths
        ``σ√D``); :meth:`rules`, :meth:`rules_text` and :meth:`to_fis` all go through here, so
        a layer-normalised model, which is no rule base, is refused here once."""
        if self.norm is not None:
            raise ValueError(
                "a TSK with layer_norm=True is not a rule base (its firing levels are "
                "layer-normalised and rectified), so it has no rules to print or export; "
                "build it with layer_norm=False to read its rules"
            )
        center, sigma = self.membership.stacked()  # (D, R) each
        if self.firing == "htsk":  # mean of D log-Gaussians = product with widths σ√D
            sigma = sigma * math.sqrt(self.in_features)
        return [center, sigma.abs()]

    @torch.no_grad()
    def initialize(
        self,
        x: Tensor,
        y: Tensor | None = None,
        method: str | None = None,
        generator: torch.Generator | None = None,
        sigma: float | Tensor | None = None,
    ) -> TSK:
        """Place rule centres on the data by clustering (``method``: ``"kmeans"``, the
        default, ``"fcm"``, ``"subtractive"`` or ``"samples"``) and give every term width
        ``sigma`` — by default each input's standard deviation (1 on standardised inputs,
        PyTSK's choice for HTSK); with ``y``, solve the consequents by least squares."""
        targets = y if y is not None else x.new_zeros(x.shape[:-1] + (self.out_features,))
        x, targets = check_samples(x, targets, self.in_features, self.out_features, self.dtype)
        centers, _ = place_rules(x, self.n_rules, method or "kmeans", generator)  # (R, D)
        if sigma is None:
            width = x.std(0, unbiased=False).clamp_min(torch.finfo(x.dtype).eps)  # (D,)
        else:
            width = torch.as_tensor(sigma, dtype=x.dtype, device=x.device)
        widths = check_positive_tensor(width, "sigma", (self.n_rules, self.in_features))  # (R, D)
        params = self.membership.params
        params["c"].copy_(centers.T.to(params["c"]))
        params["sigma"].copy_(widths.T.to(params["sigma"]))
        if y is not None:
            self.fit_consequents(x, targets)
        return self

    @classmethod
    def from_parsed_rules(cls, parsed: ParsedRules) -> TSK:
        anfis = ANFIS.from_parsed_rules(parsed)  # checks the text, one term per input and rule
        index = anfis.rule_layer.term_index.T  # (D, R)
        center, sigma = (p.gather(1, index) for p in anfis.membership.stacked())  # (D, R)
        model = cls(
            anfis.in_features,
            anfis.n_rules,
            anfis.out_features,
            order=anfis.order,
            firing="product",
            dtype=torch.float64,
        )
        with torch.no_grad():
            model.membership.params["c"].copy_(center)
            model.membership.params["sigma"].copy_(sigma)
            model.consequent.load_state_dict(anfis.consequent.state_dict())
        return model

    def extra_repr(self) -> str:
        return (
            f"in_features={self.in_features}, n_rules={self.n_rules}, "
            f"out_features={self.out_features}, order={self.order}, firing={self.firing!r}, "
            f"layer_norm={self.norm is not None}, drop_rule={self.drop_rule}"
        )


class _SumLogGaussian(torch.autograd.Function):
    r"""``scale · Σ_d -(x_d - c_dr)² / (2 σ_dr²)`` for every sample and rule, ``(N, D)`` →
    ``(N, R)``, with :func:`~torchfuzzy.membership.log_gaussian`'s floor on ``|σ|``.

    The same values and gradients as autograd through ``log_gaussian`` and a sum (tested to
    rounding), with a backward written out: a small table's training step costs what its
    kernel launches cost, and this one launches a third fewer (wine: 0.71 → 0.55 ms a step).
    Where autograd through the square gives NaN (a width at the floor: ``inf · 0``), this
    gives the rule's gradient, 0.  (No ``setup_context``: with one, ``apply`` binds its
    arguments through ``inspect.signature``, 85 µs a call; so torch.func transforms take
    the plain path in :meth:`TSK._normalised`.)
    """

    @staticmethod
    def forward(ctx, x: Tensor, center: Tensor, sigma: Tensor, scale: float) -> Tensor:
        width = sigma.abs().clamp_min(torch.finfo(sigma.dtype).tiny)
        z = (x[:, :, None] - center) / width  # (N, D, R)
        ctx.save_for_backward(x, center, sigma)
        ctx.scale = scale
        return z.square().sum(1) * (-0.5 * scale)

    @staticmethod
    def backward(ctx, grad: Tensor):
        x, center, sigma = ctx.saved_tensors
        tiny = torch.finfo(sigma.dtype).tiny
        width = sigma.abs().clamp_min(tiny)
        z = (x[:, :, None] - center) / width  # (N, D, R), recomputed rather than kept
        # d out / d z = -scale z; then dz/dx = 1/w, dz/dc = -1/w, dz/dw = -z/w
        per_x = z * (grad * -ctx.scale)[:, None, :] / width  # (N, D, R)
        grad_x = per_x.sum(2) if ctx.needs_input_grad[0] else None
        grad_center = -per_x.sum(0) if ctx.needs_input_grad[1] else None
        grad_sigma = None
        if ctx.needs_input_grad[2]:  # through |σ| (sign) and the floor (no gradient below it)
            grad_sigma = -(per_x * z).sum(0) * torch.sign(sigma) * (sigma.abs() > tiny)
        return grad_x, grad_center, grad_sigma, None


def fit_minibatch(
    model: ANFIS,
    x: Tensor,
    y: Tensor,
    loss: str = "mse",
    x_val: Tensor | None = None,
    y_val: Tensor | None = None,
    sample_weight: Tensor | None = None,
    val_weight: Tensor | None = None,
    learning_rate: float = 0.01,
    batch_size: int = 64,
    max_epochs: int = 300,
    patience: int = 40,
    weight_decay: float = 0.0,
    uniform_reg: float = 0.0,
    generator: torch.Generator | None = None,
    callback: Callable[[int, dict[str, float]], None] | None = None,
    num_threads: int | None = None,
    stop_on: str = "loss",
) -> dict[str, list[float]]:
    """Train an ANFIS-shaped model by mini-batch AdamW and keep its best epoch.

    Args:
        model: a :class:`TSK` or :class:`~torchfuzzy.ANFIS` (every parameter is trained;
            weight decay applies to the consequents and the layer norm only).
        x, y: ``(N, D)`` inputs; ``(N, O)`` targets for ``loss="mse"``, ``(N,)`` integer
            class indices for ``loss="cross_entropy"`` (the outputs are the logits).
        x_val, y_val: data for early stopping; without them the training loss decides.
        sample_weight, val_weight: ``(N,)`` weights of each sample's loss.
        learning_rate, batch_size, weight_decay: AdamW's step on shuffled mini-batches.
        max_epochs, patience: stop after ``patience`` epochs without a better validation
            score (or after ``max_epochs``); the best epoch's parameters are restored, the
            state before any step (epoch 0) included.
        stop_on: the validation score, ``"loss"`` or (for ``cross_entropy``) ``"error"``:
            the weighted error rate, ties broken by the loss.  A classifier's cross-entropy
            on held-out samples can rise while its accuracy still climbs (over-confident
            logits), so stopping on the loss stopped hastie's fits at epoch 15 of 100.
        uniform_reg: weight of ``Σ_r (mean_n w̄_nr - 1/R)²``, which keeps every rule in use.
        generator: the random stream of the shuffles and of DropRule.
        num_threads: torch's intra-op threads while training (restored after).  By default
            one thread for a step of fewer than ``SMALL_STEP`` elements (batch × inputs ×
            rules), torch's setting otherwise: a step that small is a few hundred
            microseconds of kernel launches, and waking a second thread for each of them
            made fits on this project's 2-core machine both slower and erratic (friedman3
            1.3–1.8 s on one thread, 1.4–6.7 s on two; wine 0.35–0.6 s against 0.6–3.0 s).

    Returns:
        the history: ``train_loss`` (mean over the epoch's batches), ``val_loss`` per epoch
        (epoch 0 before any step), ``val_error`` likewise with ``stop_on="error"``,
        ``best_epoch`` and ``undone`` (batches whose loss was not
        finite: their step was undone and the learning rate halved).
    """
    choose(loss, LOSSES, "loss")
    for value, name in ((batch_size, "batch_size"), (max_epochs, "max_epochs")):
        check_size(value, name)
    check_size(patience, "patience", minimum=0)
    check_positive(learning_rate, "learning_rate")
    check_positive(weight_decay, "weight_decay", allow_zero=True)
    check_positive(uniform_reg, "uniform_reg", allow_zero=True)
    x, y = _check_targets(model, x, y, loss, "")
    weight = check_sample_weight(sample_weight, x)
    has_val = x_val is not None
    if has_val != (y_val is not None):
        raise ValueError("give both x_val and y_val, or neither")
    if has_val:
        x_val, y_val = _check_targets(model, x_val, y_val, loss, "_val")
        val_w = check_sample_weight(val_weight, x_val)
    else:
        x_val, y_val, val_w = x, y, weight

    def objective(prediction: Tensor, target: Tensor, w: Tensor) -> Tensor:
        if loss == "mse":
            each = (prediction - target).square().mean(-1)
        else:
            each = F.cross_entropy(prediction, target, reduction="none")
        return (each * w).sum() / w.sum()

    premises = set(map(id, model.premise_parameters()))
    groups = [
        {"params": [p for p in model.parameters() if id(p) in premises], "weight_decay": 0.0},
        {"params": [p for p in model.parameters() if id(p) not in premises]},
    ]
    # fused: one kernel per step for all parameters (on the CPU torch defaults to a loop of
    # kernels per parameter; fused AdamW takes 0.10 ms a step where foreach takes 0.26)
    fused = all(p.device.type in ("cpu", "cuda") for p in model.parameters())
    optimizer = torch.optim.AdamW(
        groups, lr=learning_rate, weight_decay=weight_decay, fused=fused, foreach=not fused
    )
    n = x.shape[0]
    size = min(batch_size, n)
    history: dict[str, list[float]] = {"train_loss": [], "val_loss": []}
    choose(stop_on, STOP_ON, "stop_on")
    by_error = stop_on == "error"
    if by_error:
        if loss != "cross_entropy":
            raise ValueError('stop_on="error" needs loss="cross_entropy" (a class error rate)')
        history["val_error"] = []

    # train() and eval() walk the module tree each call (a tenth of a small fit); only
    # DropRule makes the two modes differ, so the mode is set once and only the modules
    # that drop rules are flipped around each validation
    model.train()
    droppers = [m for m in model.modules() if getattr(m, "drop_rule", 0.0) > 0]

    def validate() -> tuple[float, float]:
        """The early-stopping score: ``(error rate, loss)`` compared in that order for
        ``stop_on="error"``, ``(0, loss)`` otherwise."""
        for m in droppers:
            m.training = False
        with torch.no_grad():
            out = model.forward_flat(x_val)
            value = float(objective(out, y_val, val_w))
            error = 0.0
            if by_error:
                error = float((val_w * (out.argmax(-1) != y_val)).sum() / val_w.sum())
                history["val_error"].append(error)
        for m in droppers:
            m.training = True
        history["val_loss"].append(value)
        return error, value

    if num_threads is None:
        step = size * model.in_features * model.n_rules
        num_threads = 1 if step < SMALL_STEP else torch.get_num_threads()
    check_size(num_threads, "num_threads")
    threads_before = torch.get_num_threads()
    torch.set_num_threads(num_threads)
    if isinstance(model, TSK):
        model.drop_generator = generator
    try:
        best, best_epoch, undone, in_a_row = validate(), 0, 0, 0
        if not math.isfinite(best[1]):
            raise ValueError("the model's loss is not finite before training (check its init)")
        best_state = state_copy(model)
        for epoch in range(1, max_epochs + 1):
            # one batch of every sample needs no shuffle (nor an index copy of the data)
            order = None if size == n else torch.randperm(n, generator=generator).to(x.device)
            total, batches = 0.0, 0
            # full batches only, like a DataLoader with drop_last: a last batch of a few
            # samples would give the step a noisy direction at full length
            for start in range(0, n - size + 1, size):
                if order is None:
                    x_b, y_b, w_b = x, y, weight
                else:
                    batch = order[start : start + size]
                    x_b, y_b, w_b = x[batch], y[batch], weight[batch]
                normalised = model.normalised_firing(x_b)  # (B, R)
                out = model.combine(x_b, normalised)  # (B, O)
                value = objective(out, y_b, w_b)
                if uniform_reg > 0:
                    usage = normalised.mean(0) - 1.0 / model.n_rules  # (R,)
                    value = value + uniform_reg * usage.square().sum()
                if not math.isfinite(float(value.detach())):
                    model.load_state_dict(best_state)
                    for group in optimizer.param_groups:
                        group["lr"] *= 0.5
                    undone, in_a_row = undone + 1, in_a_row + 1
                    if in_a_row >= MAX_UNDONE:
                        break
                    continue
                in_a_row = 0
                optimizer.zero_grad()
                value.backward()
                optimizer.step()
                total, batches = total + float(value.detach()), batches + 1
            history["train_loss"].append(total / max(batches, 1))
            if in_a_row >= MAX_UNDONE:
                warnings.warn(
                    f"fit_minibatch stopped at epoch {epoch}: {in_a_row} batches in a row had "
                    f"a non-finite loss; the best epoch ({best_epoch}) is kept",
                    stacklevel=2,
                )
                break
            current = validate()
            if callback is not None:
                callback(epoch, {"train_loss": history["train_loss"][-1], "val_loss": current[1]})
            if current < best:
                best, best_epoch = current, epoch
                best_state = state_copy(model)
            elif epoch - best_epoch >= patience:
                break
    finally:
        torch.set_num_threads(threads_before)
        if isinstance(model, TSK):
            model.drop_generator = None  # a generator does not pickle
    model.load_state_dict(best_state)
    model.eval()
    history["best_epoch"] = [best_epoch]
    history["undone"] = [undone]
    return history


def _check_targets(model: ANFIS, x: Tensor, y: Tensor, loss: str, suffix: str):
    if loss == "mse":
        return check_samples(x, y, model.in_features, model.out_features, model.dtype)
    labels = y
    if not isinstance(labels, Tensor) or labels.dtype != torch.long:
        raise TypeError(f"y{suffix} must be a torch.long tensor of class indices for cross_entropy")
    x, _ = check_samples(
        x,
        x.new_zeros(labels.shape + (model.out_features,)),
        model.in_features,
        model.out_features,
        model.dtype,
    )
    labels = labels.reshape(-1)
    if labels.shape[0] != x.shape[0]:
        raise ValueError(f"y{suffix} must hold {x.shape[0]} labels, got {labels.shape[0]}")
    if bool((labels < 0).any()) or bool((labels >= model.out_features).any()):
        raise ValueError(f"y{suffix} must hold class indices in [0, {model.out_features})")
    return x, labels.to(x.device)
