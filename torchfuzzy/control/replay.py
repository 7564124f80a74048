"""A replay buffer of tensor transitions: preallocated on first use, circular, sampled
uniformly (the stable form of ADHDP)."""

from __future__ import annotations

import torch
from torch import Tensor

from torchfuzzy._validation import check_size


class ReplayBuffer:
    """The last ``capacity`` transitions, each a dict of tensors with one leading batch
    dimension (``state``, ``action``, ``reward``, ...).

    Args:
        capacity: how many transitions it keeps; older ones are overwritten.
    """

    def __init__(self, capacity: int) -> None:
        self.capacity = check_size(capacity, "capacity")
        self.fields: dict[str, Tensor] = {}
        self.size = 0  # transitions held
        self.position = 0  # where the next one goes

    def __len__(self) -> int:
        return self.size

    def add(self, batch: dict[str, Tensor]) -> None:
        """Append a batch of transitions (all fields of one length)."""
        lengths = {name: value.shape[0] for name, value in batch.items()}
        if len(set(lengths.values())) != 1:
            raise ValueError(f"every field needs one batch length, got {lengths}")
        if self.fields and set(batch) != set(self.fields):
            raise ValueError(
                f"fields {sorted(batch)} differ from the buffer's {sorted(self.fields)}"
            )
        n = next(iter(lengths.values()))
        if n > self.capacity:  # only the last `capacity` of them survive anyway
            batch = {name: value[-self.capacity :] for name, value in batch.items()}
            n = self.capacity
        if not self.fields:
            self.fields = {
                name: value.new_empty((self.capacity, *value.shape[1:]))
                for name, value in batch.items()
            }
        rows = (self.position + torch.arange(n)) % self.capacity
        for name, value in batch.items():
            store = self.fields[name]
            if value.shape[1:] != store.shape[1:]:
                raise ValueError(
                    f"field {name!r} has shape {tuple(value.shape[1:])} per transition, the "
                    f"buffer {tuple(store.shape[1:])}"
                )
            store[rows.to(store.device)] = value.to(store.dtype)
        self.position = (self.position + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, n: int, generator: torch.Generator | None = None) -> dict[str, Tensor]:
        """``n`` transitions drawn uniformly, with replacement."""
        if self.size == 0:
            raise ValueError("the replay buffer is empty")
        rows = torch.randint(self.size, (check_size(n, "n"),), generator=generator)
        return {name: store[rows.to(store.device)] for name, store in self.fields.items()}

    def state_dict(self) -> dict:
        return {
            "capacity": self.capacity,
            "size": self.size,
            "position": self.position,
            "fields": {name: store[: self.size].clone() for name, store in self.fields.items()},
        }

    def load_state_dict(self, state: dict) -> None:
        if state["capacity"] != self.capacity:
            raise ValueError(
                f"a buffer of capacity {state['capacity']} cannot load into one of {self.capacity}"
            )
        self.fields, self.size, self.position = {}, 0, 0
        if state["size"]:
            fields = state["fields"]
            self.fields = {
                name: value.new_empty((self.capacity, *value.shape[1:]))
                for name, value in fields.items()
            }
            for name, value in fields.items():
                self.fields[name][: state["size"]] = value
        self.size, self.position = int(state["size"]), int(state["position"])
