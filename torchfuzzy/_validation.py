"""Shared input checks: every public entry point validates through these helpers so that
bad input gets one consistent, actionable error (argument, expected, actual)."""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Mapping
from typing import Any

import torch
from torch import Tensor


class NotFittedError(ValueError):
    """Raised when a module that learns its structure in ``fit`` is used before ``fit``."""


def check_size(value: Any, name: str, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"{name} must be an int, got {type(value).__name__}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return value


def check_positive(value: Any, name: str, allow_zero: bool = False) -> float:
    if isinstance(value, Tensor) and value.numel() == 1:
        value = value.item()
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"{name} must be a number, got {type(value).__name__}")
    value = float(value)
    ok = value >= 0 if allow_zero else value > 0
    if not ok or not math.isfinite(value):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be finite and {bound}, got {value}")
    return value


def parse_interval(text: str) -> tuple[float, float, bool, bool]:
    """``"(0, 1]"``, ``"[1, inf)"`` → ``(low, high, low closed, high closed)``: brackets
    closed, parentheses open."""
    match = re.fullmatch(r"\s*([\[(])\s*([^,\s]+)\s*,\s*([^\])\s]+)\s*([\])])\s*", text)
    if match is None:
        raise ValueError(f"an interval looks like '(0, 1]' or '[1, inf)', got {text!r}")
    low_bracket, low, high, high_bracket = match.groups()
    return float(low), float(high), low_bracket == "[", high_bracket == "]"


def check_interval(value: Any, interval: str, name: str) -> Any:
    """``value`` if it lies in ``interval`` (:func:`parse_interval`; NaN lies in none),
    else a ``ValueError`` naming it and the interval."""
    low, high, low_closed, high_closed = parse_interval(interval)
    above = value >= low if low_closed else value > low
    below = value <= high if high_closed else value < high
    if not (above and below) or value != value:
        raise ValueError(f"{name} must lie in {interval.strip()}, got {value}")
    return value


def option(default, help: str, choices=None, interval: str | None = None):
    """A field of a settings dataclass: its default, a one-line help, and what
    :func:`check_options` (and a script's command line) checks — ``choices`` (a collection
    of allowed values) or ``interval`` (:func:`parse_interval`).  One definition serves the
    library's configs and the scripts' options built from them."""
    metadata: dict[str, Any] = {"help": help}
    if choices is not None:
        metadata["choices"] = tuple(choices)
    if interval is not None:
        parse_interval(interval)  # a malformed interval is a bug in the code: fail at import
        metadata["interval"] = interval
    return dataclasses.field(default=default, metadata=metadata)


# the annotations a settings field may have (as written: configs use postponed annotations)
_KINDS = {"bool": bool, "int": int, "float": (int, float), "str": str}


def _annotation(kind: Any) -> str:
    """A field's annotation as written (``"int"``, ``"tuple[int, ...]"``), postponed or not."""
    if isinstance(kind, str):
        return kind
    return kind.__name__ if isinstance(kind, type) else str(kind)


def check_options(settings: Any) -> None:
    """Check every :func:`option` field of a dataclass instance against its annotation
    (``bool``, ``int``, ``float``, ``str`` or ``tuple[int, ...]``), its ``choices`` and its
    ``interval``; the first bad field raises, naming it."""
    for f in dataclasses.fields(settings):
        if "help" not in f.metadata:
            continue
        value, kind = getattr(settings, f.name), _annotation(f.type)
        if kind == "tuple[int, ...]":
            if not isinstance(value, tuple) or not value:
                raise TypeError(f"{f.name} must be a non-empty tuple of ints, got {value!r}")
            for item in value:
                check_size(item, f"{f.name} (each size)")
            continue
        if kind in _KINDS:
            expected = _KINDS[kind]
            if (isinstance(value, bool) and kind != "bool") or not isinstance(value, expected):
                raise TypeError(f"{f.name} must be {kind}, got {type(value).__name__}")
        if "choices" in f.metadata and value not in f.metadata["choices"]:
            valid = ", ".join(repr(c) for c in f.metadata["choices"])
            raise ValueError(f"unknown {f.name} {value!r}; valid: {valid}")
        if "interval" in f.metadata:
            check_interval(value, f.metadata["interval"], f.name)


def choose(value: str, registry: Mapping[str, Any], name: str) -> Any:
    """Look a string option up in its registry, listing the valid names when it is unknown."""
    if not isinstance(value, str) or value not in registry:
        valid = ", ".join(repr(k) for k in registry)
        raise ValueError(f"unknown {name} {value!r}; valid: {valid}")
    return registry[value]


def check_tensor(x: Any, name: str) -> Tensor:
    if not isinstance(x, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    return x


def check_input(
    x: Any,
    features: int,
    name: str = "x",
    dtype: torch.dtype | None = None,
    device: torch.device | None = None,
    feature_name: str = "in_features",
) -> Tensor:
    """Check a ``(*, features)`` floating-point tensor against the module it is fed to."""
    x = check_tensor(x, name)
    if not x.is_floating_point():
        raise TypeError(f"{name} must be a floating-point tensor, got dtype {x.dtype}")
    if dtype is not None and x.dtype != dtype:
        raise TypeError(
            f"{name} has dtype {x.dtype} but the module is {dtype}; "
            f"convert one of them with .to({dtype}) or .to({x.dtype})"
        )
    if x.dim() == 0 or x.shape[-1] != features:
        raise ValueError(
            f"{name} must have last dimension {features} ({feature_name}), "
            f"got shape {tuple(x.shape)}"
        )
    if device is not None and x.device != device:
        raise ValueError(f"{name} is on {x.device} but the module is on {device}")
    return x


class InputError(ValueError):
    """Bad input a user gave (a file, a dataset, settings): a script reports its message
    and exits non-zero, without a traceback (:func:`experiment_tools.experiment.run_main`)."""


def is_traced(x: Tensor) -> bool:
    """``x`` is inside ``torch.func`` (vmap, grad) or ``torch.compile`` tracing, where a
    check cannot branch on its values (the eager call makes the check)."""
    return torch.compiler.is_compiling() or torch._C._functorch.is_functorch_wrapped_tensor(x)


def check_finite(x: Tensor, name: str) -> Tensor:
    """Reject NaN/Inf (used by ``fit``-style methods, where they would poison training)."""
    bad = ~torch.isfinite(x)
    if bool(bad.any()):
        first = tuple(int(i) for i in bad.nonzero()[0])
        raise ValueError(
            f"{name} contains NaN or Inf ({int(bad.sum())} values, first at index {first})"
        )
    return x


def check_samples(
    x: Any,
    y: Any,
    in_features: int,
    out_features: int,
    dtype: torch.dtype | None = None,
    device: torch.device | None = None,
) -> tuple[Tensor, Tensor]:
    """Validate a training set and flatten it to ``(N, in_features)``, ``(N, out_features)``.

    ``y`` may drop its last dimension when ``out_features == 1``.
    """
    x = check_input(x, in_features, "x", dtype, device)
    y = check_tensor(y, "y")
    if out_features == 1 and y.shape == x.shape[:-1]:
        y = y.unsqueeze(-1)
    y = check_input(y, out_features, "y", dtype, device, feature_name="out_features")
    if y.shape[:-1] != x.shape[:-1]:
        raise ValueError(
            f"y must have leading shape {tuple(x.shape[:-1])} to match x, "
            f"got shape {tuple(y.shape)}"
        )
    x = x.reshape(-1, in_features)
    y = y.reshape(-1, out_features)
    if x.shape[0] == 0:
        raise ValueError("x must hold at least one sample, got 0")
    return check_finite(x, "x"), check_finite(y, "y")


def check_sample_weight(sample_weight: Tensor | None, x: Tensor) -> Tensor:
    """Per-sample weights ``(N,)`` (ones when none are given), finite and not negative."""
    if sample_weight is None:
        return x.new_ones(x.shape[0])
    weight = check_tensor(sample_weight, "sample_weight").to(x)
    if weight.shape != (x.shape[0],):
        raise ValueError(
            f"sample_weight must have shape ({x.shape[0]},), got {tuple(weight.shape)}"
        )
    if not bool(torch.isfinite(weight).all()) or bool((weight < 0).any()):
        raise ValueError("sample_weight must be finite and >= 0")
    if not bool(weight.sum() > 0):
        raise ValueError("sample_weight must not all be 0")
    return weight
