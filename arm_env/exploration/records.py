"""The exploration's records: what the GA found for a batch of starts (:class:`Solutions`).

A module of its own so that the exploration (:mod:`arm_env.exploration.explore`), which
makes them, and the datasets (:mod:`arm_env.exploration.dataset`), which store them, both
import it and not each other.
"""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor

from torchfuzzy.records import TensorRecord


@dataclass
class Solutions(TensorRecord):
    """GA solutions for a batch of start states.

    Attributes:
        starts: ``(P, n)`` start states.
        actions: ``(P, A, n)`` the best action sequence of each start.
        fitness: ``(P,)`` its fitness (eq 7.2).
        states: ``(P, A, n)`` the state after each action.
        distance: ``(P,)`` distance to the goal after the sequence.
        reached: ``(P,)`` the tip ends in the goal cell.
        generations: ``(P,)`` GA generations spent (all trials).
        targets: ``(P, 2)`` target points (local exploration) or None.
        goals: ``(P, 2)`` each start's own goal cell (exploration for every goal) or None
            (the map's goal).
        trial_actions: ``(P, trials, A, n)`` the best of every GA trial.

    A :class:`~torchfuzzy.records.TensorRecord`: batches of solutions join with
    ``Solutions.cat`` and index like one tensor.  (The GA's per-generation fitness history
    goes to the ``callback`` of :func:`explore_global`.)
    """

    starts: Tensor
    actions: Tensor
    fitness: Tensor
    states: Tensor
    distance: Tensor
    reached: Tensor
    generations: Tensor
    targets: Tensor | None = None
    goals: Tensor | None = None
    trial_actions: Tensor | None = None  # (P, trials, A, n): each trial's best, for §7.5
