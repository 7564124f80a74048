"""Tensor records: dataclasses of tensors that share a leading batch dimension, joined,
moved, indexed and saved by their fields (the job of tensordict's ``@tensorclass``, in a
few lines with no dependency beyond torch).

Example:
    >>> from dataclasses import dataclass
    >>> @dataclass
    ... class Pair(TensorRecord):
    ...     x: Tensor
    ...     y: Tensor
    >>> a = Pair(x=torch.zeros(2, 3), y=torch.ones(2))
    >>> both = Pair.cat([a, a[:1]])
    >>> both.batch_size, Pair.from_dict(both.as_dict()).x.shape
    (3, torch.Size([3, 3]))
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Sequence
from typing import Any, TypeVar

import torch
from torch import Tensor

R = TypeVar("R", bound="TensorRecord")


class TensorRecord:
    """Mixin for ``@dataclass`` records whose fields are tensors (or nested records, or
    ``None``) with one leading batch dimension; other fields (dicts, numbers) ride along
    unchanged where indexing has no meaning for them."""

    def _items(self):
        for f in dataclasses.fields(self):
            yield f.name, getattr(self, f.name)

    @property
    def batch_size(self) -> int:
        for _, value in self._items():
            if isinstance(value, (Tensor, TensorRecord)):
                return value.batch_size if isinstance(value, TensorRecord) else value.shape[0]
        raise ValueError(f"{type(self).__name__} holds no tensor")

    def _map(self: R, fn) -> R:
        out = {}
        for name, value in self._items():
            if isinstance(value, TensorRecord):
                out[name] = value._map(fn)
            elif isinstance(value, Tensor):
                out[name] = fn(value)
            else:
                out[name] = value
        return type(self)(**out)

    def __getitem__(self: R, index) -> R:
        """The records at ``index`` (an int keeps a batch dimension of one)."""
        if isinstance(index, int):
            index = slice(index, index + 1 if index != -1 else None)
        return self._map(lambda t: t[index])

    def to(self: R, *args, **kwargs) -> R:
        return self._map(lambda t: t.to(*args, **kwargs))

    def replace(self: R, **changes) -> R:
        return dataclasses.replace(self, **changes)

    @classmethod
    def cat(cls: type[R], records: Sequence[R]) -> R:
        """Join records of this type along the batch dimension, field by field."""
        if not records:
            raise ValueError(f"cat needs at least one {cls.__name__}")
        out = {}
        for f in dataclasses.fields(cls):
            values = [getattr(r, f.name) for r in records]
            first = values[0]
            if isinstance(first, TensorRecord):
                out[f.name] = type(first).cat(values)
            elif isinstance(first, Tensor):
                out[f.name] = torch.cat(values)
            elif first is None:
                if any(v is not None for v in values):
                    raise ValueError(f"field {f.name!r} is None in some records only")
                out[f.name] = None
            else:
                out[f.name] = first
        return cls(**out)

    def as_dict(self) -> dict[str, Any]:
        """Plain ``{name: tensor}`` (nested records as nested dicts), for ``torch.save``."""
        return {
            name: value.as_dict() if isinstance(value, TensorRecord) else value
            for name, value in self._items()
        }

    @classmethod
    def from_dict(cls: type[R], data: dict[str, Any]) -> R:
        """Rebuild from :meth:`as_dict`; an unknown or missing field is a ``ValueError``."""
        names = {f.name: f for f in dataclasses.fields(cls)}
        unknown = set(data) - set(names)
        if unknown:
            raise ValueError(f"{cls.__name__} has no field(s) {sorted(unknown)}")
        out = {}
        hints = _record_types(cls)
        for name, f in names.items():
            if name not in data:
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                    raise ValueError(f"{cls.__name__} needs field {name!r}")
                continue
            value = data[name]
            kind = hints.get(name)
            out[name] = (
                kind.from_dict(value) if kind is not None and isinstance(value, dict) else value
            )
        return cls(**out)


def _record_types(cls) -> dict[str, type]:
    """Fields annotated with a TensorRecord type (for nested :meth:`from_dict`)."""
    try:
        hints = typing.get_type_hints(cls)
    except Exception:  # unresolvable annotations: nested records stay dicts
        return {}
    out = {}
    for name, hint in hints.items():
        for candidate in (hint, *typing.get_args(hint)):
            if isinstance(candidate, type) and issubclass(candidate, TensorRecord):
                out[name] = candidate
    return out
