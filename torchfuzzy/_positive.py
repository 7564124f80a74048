"""Positive parameters stored raw and mapped through softplus (the gpytorch pattern)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor


def softplus_inverse(value: Tensor) -> Tensor:
    """``raw`` such that ``softplus(raw) == value`` (for ``value > 0``), stable for small values."""
    return value + torch.log(-torch.expm1(-value))


def check_positive_tensor(value: Tensor, name: str, shape: tuple[int, ...]) -> Tensor:
    if not isinstance(value, Tensor):
        value = torch.as_tensor(value, dtype=torch.get_default_dtype())
    if tuple(value.shape) != shape:
        value = value.expand(shape) if value.dim() <= len(shape) else value
        if tuple(value.shape) != shape:
            raise ValueError(f"{name} must have shape {shape}, got {tuple(value.shape)}")
    if value.device.type == "meta":  # no values to check (construction on the meta device)
        return value
    if not bool((value > 0).all()) or not bool(torch.isfinite(value).all()):
        raise ValueError(f"{name} must be finite and > 0 everywhere")
    return value


def positive(raw: Tensor) -> Tensor:
    return F.softplus(raw)
