"""The one interface every block of the system shares (thesis §5.3.2, Table 5.1)."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from torchfuzzy._validation import check_input, check_size


class Function(nn.Module):
    r"""A block mapping one input vector to one output vector: :math:`y = f(x)`.

    Controllers, evaluators, approximators and the simulator's step are all ``Function``\ s
    (thesis §5.3.2), so any of them can stand in for another.  Subclasses implement
    :meth:`forward_flat` on a ``(N, in_features)`` matrix; :meth:`forward` validates the input
    and restores any leading batch dimensions.

    Args:
        in_features: size of each input vector.
        out_features: size of each output vector.

    Shape:
        - Input: ``(*, in_features)``; a 1-D input is one sample.
        - Output: ``(*, out_features)``.
    """

    def __init__(self, in_features: int, out_features: int) -> None:
        super().__init__()
        self.in_features = check_size(in_features, "in_features")
        self.out_features = check_size(out_features, "out_features")

    @property
    def dtype(self) -> torch.dtype:
        """The floating dtype of the module's parameters and buffers."""
        for t in self._tensors():
            if t.is_floating_point():
                return t.dtype
        return torch.get_default_dtype()

    @property
    def device(self) -> torch.device:
        for t in self._tensors():
            return t.device
        return torch.device("cpu")

    def _tensors(self):
        yield from self.parameters()
        yield from self.buffers()

    def check_input(self, x: Tensor, name: str = "x") -> Tensor:
        if (
            isinstance(x, Tensor)
            and x.is_floating_point()
            and x.dtype != self.dtype
            and torch.is_autocast_enabled(x.device.type)
        ):
            # under torch.autocast a layer receives whatever precision the previous op chose
            # (as nn.Linear does); fuzzy memberships and normalisations are computed in the
            # module's own dtype, which autocast's float32 list allows
            x = x.to(self.dtype)
        return check_input(x, self.in_features, name, self.dtype, self.device)

    def forward(self, x: Tensor) -> Tensor:
        x = self.check_input(x)
        batch_shape = x.shape[:-1]
        y = self.forward_flat(x.reshape(-1, self.in_features))
        return y.reshape(*batch_shape, self.out_features)

    def forward_flat(self, x: Tensor) -> Tensor:
        """Map a validated ``(N, in_features)`` matrix to ``(N, out_features)``."""
        raise NotImplementedError

    def extra_repr(self) -> str:
        return f"in_features={self.in_features}, out_features={self.out_features}"
