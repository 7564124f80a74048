"""Paths: path-major transitions with their path ids — the one form in which critics learn
from walked paths (GA solutions cut into control steps, rollouts, dreams).

Every path's steps lie in order, one path after another; ``path`` numbers the paths
``0 … P − 1`` in that order.  A rollout's time-major :class:`~torchfuzzy.control.Transitions`
become paths with :meth:`Paths.from_rollout`; several sets join with :meth:`Paths.cat`
(their ids renumbered so that they stay apart); :meth:`Paths.select` keeps some paths.

Example:
    >>> import torch
    >>> from torchfuzzy.control import Transitions
    >>> t = torch.zeros(3, 1)
    >>> steps = Transitions(t, t, t[:, 0], t, torch.tensor([False, True, True]),
    ...                     torch.zeros(3, dtype=torch.bool), torch.ones(3, dtype=torch.bool))
    >>> paths = Paths(steps, torch.tensor([0, 0, 1]))
    >>> paths.n_paths, paths.reached.tolist(), Paths.cat([paths, paths]).path.tolist()
    (2, [True, True], [0, 0, 1, 2, 2, 3])
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from torchfuzzy.control.mocca import Transitions
from torchfuzzy.records import TensorRecord


@dataclass
class Paths(TensorRecord):
    """Path-major transitions ``(N, ...)`` and the path each belongs to.

    Attributes:
        transitions: the steps, each path's in order, one path after another.
        path: ``(N,)`` long, the path ids ``0 … P − 1``, non-decreasing, no gaps.
    """

    transitions: Transitions
    path: Tensor

    def __post_init__(self) -> None:
        n = self.transitions.state.shape[0]
        if self.path.shape != (n,):
            raise ValueError(f"path must have shape ({n},), got {tuple(self.path.shape)}")
        if n and (self.path.dtype.is_floating_point or self.path.dtype == torch.bool):
            raise ValueError(f"path ids must be integers, got {self.path.dtype}")
        if n > 1 and bool((self.path[1:] < self.path[:-1]).any()):
            raise ValueError("transitions must be path-major: path ids non-decreasing")

    @classmethod
    def from_rollout(cls, transitions: Transitions) -> Paths:
        """The live steps of a time-major rollout ``(T, B, ...)``, one path per episode
        (episode ``b`` is path ``b``; an episode without a live step has no path)."""
        episode, step = transitions.alive.T.nonzero(as_tuple=True)  # episode-major, in time
        flat = Transitions(
            **{name: getattr(transitions, name)[step, episode] for name, _ in transitions._items()}
        )
        return cls(flat, episode).renumbered()

    @classmethod
    def cat(cls, parts: Sequence[Paths]) -> Paths:
        """Several sets of paths as one, in order, their ids renumbered to stay apart."""
        if not parts:
            raise ValueError("Paths.cat needs at least one Paths")
        flats, ids, offset = [], [], 0
        for part in parts:
            part = part.renumbered()
            flats.append(part.transitions)
            ids.append(part.path + offset)
            offset += part.n_paths
        return cls(Transitions.cat(flats), torch.cat(ids))

    def renumbered(self) -> Paths:
        """The same paths with ids ``0 … P − 1`` (gaps closed)."""
        if not self.path.numel():
            return self
        _, path = torch.unique_consecutive(self.path, return_inverse=True)
        return Paths(self.transitions, path)

    @property
    def n_paths(self) -> int:
        return int(self.path.max()) + 1 if self.path.numel() else 0

    @property
    def lengths(self) -> Tensor:
        """``(P,)`` steps per path."""
        return torch.bincount(self.path, minlength=self.n_paths)

    def sequences(self) -> list[Tensor]:
        """Each path's states in order, ``(steps + 1, S)``: its first state, then every
        next state."""
        bounds = torch.cumsum(self.lengths, 0).tolist()
        t, out, begin = self.transitions, [], 0
        for end in bounds:
            out.append(torch.cat([t.state[begin : begin + 1], t.next_state[begin:end]]))
            begin = end
        return out

    @property
    def ends(self) -> Tensor:
        """``(N,)`` bool: the step ends its path."""
        last = torch.ones_like(self.path, dtype=torch.bool)
        last[:-1] = self.path[1:] != self.path[:-1]
        return last

    @property
    def begins(self) -> Tensor:
        """``(N,)`` bool: the step begins its path."""
        first = torch.ones_like(self.path, dtype=torch.bool)
        first[1:] = self.path[1:] != self.path[:-1]
        return first

    @property
    def starts(self) -> Tensor:
        """``(P, S)`` each path's first state."""
        return self.transitions.state[self.begins]

    @property
    def final_states(self) -> Tensor:
        """``(P, S)`` each path's last next state."""
        return self.transitions.next_state[self.ends]

    @property
    def reached(self) -> Tensor:
        """``(P,)`` bool: the path reached a terminal state (at any of its steps)."""
        hits = torch.zeros(self.n_paths, dtype=torch.long, device=self.path.device)
        return hits.index_add_(0, self.path, self.transitions.terminated.long()) > 0

    def select(self, keep: Tensor) -> Paths:
        """The paths where ``keep`` ``(P,)`` bool is True, renumbered."""
        if keep.shape != (self.n_paths,) or keep.dtype != torch.bool:
            raise ValueError(
                f"keep must be a ({self.n_paths},) bool tensor, got "
                f"{tuple(keep.shape)} {keep.dtype}"
            )
        rows = keep[self.path]
        return Paths(self.transitions[rows], self.path[rows]).renumbered()

    def map_states(self, fn: Callable[[Tensor], Tensor]) -> Paths:
        """The same steps with ``fn`` applied to every state and next state (a change of
        state form, say)."""
        t = self.transitions
        return Paths(t.replace(state=fn(t.state), next_state=fn(t.next_state)), self.path)
