"""Multi-layer perceptron with the thesis's sigmoid (eq 2.2–2.5, Tables 8.4/8.6)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from torchfuzzy._validation import check_positive, check_size, choose
from torchfuzzy.function import Function

HIDDEN_ACTIVATIONS = ("sigmoid", "tanh", "relu")
OUTPUT_ACTIVATIONS = ("linear", "sigmoid")


class MLP(Function):
    r"""Feed-forward perceptron network :math:`y = f_L(W_L \cdots f_1(W_1 x + b_1) \cdots + b_L)`.

    Hidden units use eq 2.5 with a slope: :math:`s(z) = 1 / (1 + \exp(\alpha - B z))` (or,
    with ``activation``, ``tanh`` or ``relu``: deep-RL critics learn an action's small effect
    on a large value much faster with them).  The output layer is linear, or the same sigmoid
    scaled to ``output_range`` (e.g. ``±π/100`` for the joint commands of Table 8.6).

    Args:
        in_features: size of each input.
        hidden: sizes of the hidden layers (any layout, may be empty).
        out_features: size of each output.
        slope: sigmoid slope ``B``.
        threshold: sigmoid threshold ``α``.
        activation: the hidden units, ``"sigmoid"`` (eq 2.5, slope and threshold), ``"tanh"``
            or ``"relu"``.
        output: ``"linear"`` or ``"sigmoid"``.
        output_range: ``(low, high)`` the sigmoid output is scaled to (``output="sigmoid"``).

    Shape:
        ``(*, in_features)`` → ``(*, out_features)``

    Attributes:
        layers: the ``nn.Linear`` layers, initialised like ``torch.nn.Linear``.

    Example:
        >>> net = MLP(3, (10,), 3, output="sigmoid", output_range=(-0.0314, 0.0314))
        >>> net(torch.zeros(5, 3)).shape
        torch.Size([5, 3])
    """

    def __init__(
        self,
        in_features: int,
        hidden: Sequence[int],
        out_features: int,
        slope: float = 1.0,
        threshold: float = 0.0,
        activation: str = "sigmoid",
        output: str = "linear",
        output_range: tuple[float, float] = (0.0, 1.0),
        device=None,
        dtype=None,
    ) -> None:
        super().__init__(in_features, out_features)
        hidden = tuple(check_size(h, "hidden layer size") for h in hidden)
        self.slope = check_positive(slope, "slope")
        self.threshold = float(threshold)
        choose(activation, dict.fromkeys(HIDDEN_ACTIVATIONS), "hidden activation")
        self.hidden_activation = activation
        choose(output, dict.fromkeys(OUTPUT_ACTIVATIONS), "output activation")
        self.output = output
        low, high = (float(v) for v in output_range)
        if not low < high:
            raise ValueError(
                f"output_range must be (low, high) with low < high, got {output_range}"
            )
        self.output_range = (low, high)
        sizes = (in_features, *hidden, out_features)
        self.layers = nn.ModuleList(
            nn.Linear(a, b, device=device, dtype=dtype) for a, b in zip(sizes[:-1], sizes[1:])
        )

    def activation(self, z: Tensor) -> Tensor:
        """The hidden units: eq 2.5 with slope ``B`` and threshold ``α``, or tanh or ReLU."""
        if self.hidden_activation == "tanh":
            return torch.tanh(z)
        if self.hidden_activation == "relu":
            return torch.relu(z)
        return torch.sigmoid(self.slope * z - self.threshold)

    def forward_flat(self, x: Tensor) -> Tensor:
        for layer in self.layers[:-1]:
            x = self.activation(layer(x))
        z = self.layers[-1](x)
        if self.output == "linear":
            return z
        low, high = self.output_range
        return low + (high - low) * self.activation(z)

    def extra_repr(self) -> str:
        hidden = tuple(layer.out_features for layer in self.layers[:-1])
        return (
            f"in_features={self.in_features}, hidden={hidden}, out_features={self.out_features}, "
            f"slope={self.slope}, threshold={self.threshold}, output={self.output!r}"
        )
