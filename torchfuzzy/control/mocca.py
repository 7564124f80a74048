"""Mocca, the modular controller architecture (thesis chapter 6, Fig 6.1, §6.3): one
assembly of blocks that runs every data-flow mode on a batch of plants.

=============  ==============================================================
mode           data flow
=============  ==============================================================
exploitation   policy → plant (the actor's reflex, online)
exploration    search → plant (the actor experiments, online)
planning       search → model (actions tried on the model before acting)
validation     policy → model, the evaluator judging the predicted result
perception     model → rewarder → evaluator update
dreaming       the model preset to random states (and goals), the controller (the
               search, or the policy where there is none) acting on it as if online
=============  ==============================================================

The thesis calls the search block the *optimiser*; it is ``search`` here, so that it is
not mistaken for a torch optimizer (which the perception mode takes).

Online modes learn the adaptive model, when there is one, from every plant transition.
Every controller of the project is a configuration of :class:`Mocca`; :func:`rollout` is the
one batched loop they all run.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from torchfuzzy._validation import check_size, choose
from torchfuzzy.control.blocks import (
    AdaptiveModel,
    BoxSearch,
    Evaluator,
    Plant,
    PlantStep,
    Policy,
    Rewarder,
    StateSearch,
)
from torchfuzzy.control.targets import td_target
from torchfuzzy.records import TensorRecord

MODES: dict[str, str] = {
    "exploitation": "policy → plant",
    "exploration": "search → plant",
    "planning": "search → model",
    "validation": "policy → model, judged by the evaluator",
    "perception": "model → rewarder → evaluator update",
    "dreaming": "model preset to random states and goals, search or policy acting on it",
}


@dataclass
class Transitions(TensorRecord):
    """Time-major transitions ``(T, B, ...)`` of a rollout (or any batch of them).

    Attributes:
        state, action, next_state: ``(T, B, size)``.
        reward: ``(T, B)`` (NaN without a rewarder).
        terminated: ``(T, B)`` the next state is terminal.
        truncated: ``(T, B)`` the rollout's time limit ended the episode there.
        alive: ``(T, B)`` the transition happened (False after an episode ended).
    """

    state: Tensor
    action: Tensor
    reward: Tensor
    next_state: Tensor
    terminated: Tensor
    truncated: Tensor
    alive: Tensor

    def flat(self) -> Transitions:
        """The real transitions only, as one batch ``(N, ...)``."""
        keep = self.alive
        return Transitions(
            **{name: getattr(self, name)[keep] for name in self.__dataclass_fields__}
        )


def rollout(
    actor: Callable[[Tensor], Tensor],
    system: Plant,
    state: Tensor,
    steps: int,
    rewarder: Rewarder | None = None,
    on_step: Callable[[Tensor, Tensor, Tensor, PlantStep], None] | None = None,
) -> Transitions:
    """The batched control loop: ``steps`` times, ``action = actor(state)`` for the live
    episodes and one ``system.transition`` for all of them; an episode ends when its next
    state is terminal (it then stays where it is, out of the batch) or at ``steps``
    (truncated).  Rows of ended episodes repeat their last state with a zero action and a
    NaN reward, ``alive`` False.

    ``on_step(index, state, action, step)`` sees each step's live episodes (their indices
    into the batch, states, actions and the system's :class:`PlantStep`, whose
    ``info["reward"]`` holds the rewarder's reward when there is a rewarder): the adaptive
    model and online learners (ADHDP) learn there, the harness counts contacts there."""
    check_size(steps, "steps", minimum=1)
    b = state.shape[0]
    alive = torch.ones(b, dtype=torch.bool, device=state.device)
    rows = []
    for t in range(steps):
        index = alive.nonzero().squeeze(-1)
        action = state.new_zeros(b, system.action_size)
        reward = state.new_full((b,), float("nan"))
        terminated = torch.zeros_like(alive)
        nxt = state
        if index.numel():
            live = state[index]
            act = actor(live)
            if not isinstance(act, Tensor) or act.shape != (index.numel(), system.action_size):
                shape = tuple(act.shape) if isinstance(act, Tensor) else type(act).__name__
                raise ValueError(
                    f"the actor must return shape ({index.numel()}, {system.action_size}) for "
                    f"the live episodes, got {shape}"
                )
            step = system.transition(live, act)
            if rewarder is not None:
                step.info["reward"] = rewarder(live, act, step)
                reward = reward.index_copy(0, index, step.info["reward"].to(reward.dtype))
            if on_step is not None:
                on_step(index, live, act, step)
            action = action.index_copy(0, index, act.to(action.dtype))
            nxt = state.index_copy(0, index, step.next_state.to(state.dtype))
            terminated = terminated.index_copy(0, index, step.terminated)
        truncated = alive & ~terminated & (t == steps - 1)
        rows.append((state, action, reward, nxt, terminated, truncated, alive))
        alive = alive & ~terminated
        state = nxt
    columns = [torch.stack(c) for c in zip(*rows)]
    return Transitions(*columns)


class Mocca(nn.Module):
    """The assembly (Fig 6.1).  Every block is optional; a mode that needs a missing one
    says which.

    Args:
        plant: the real plant (or, in simulation, its working model).
        model: a fixed model of the plant (for example a copy of the simulator).
        adaptive_model: an :class:`AdaptiveModel`, learnt online; where both models are
            given, the offline modes use the adaptive one.
        policy: the actor's reflex, ``state → action``.
        search: the action search (the thesis's optimiser), ``(state, model, evaluator) →
            action``: a :class:`BoxSearch` or :class:`StateSearch`.
        evaluator: the critic, ``state → value``.
        rewarder: ``(state, action, step) → reward``.
        learner: an online learner with ``observe(index, state, action, step)`` (ADHDP, say),
            shown every real plant transition with its reward.
        gamma: the discount of the evaluator's TD update (perception).
        goal_value: the value of a terminal state.
    """

    def __init__(
        self,
        plant: Plant | None = None,
        model: Plant | None = None,
        adaptive_model: AdaptiveModel | None = None,
        policy: Policy | None = None,
        search: BoxSearch | StateSearch | None = None,
        evaluator: Evaluator | None = None,
        rewarder: Rewarder | None = None,
        learner: nn.Module | None = None,
        gamma: float = 0.97,
        goal_value: float = 100.0,
    ) -> None:
        super().__init__()
        if learner is not None and not callable(getattr(learner, "observe", None)):
            raise ValueError("a learner needs an observe(index, state, action, step) method")
        self.learner = learner
        self.plant, self.fixed_model, self.adaptive_model = plant, model, adaptive_model
        self.policy, self.search, self.evaluator = policy, search, evaluator
        self.rewarder = rewarder
        self.gamma, self.goal_value = float(gamma), float(goal_value)

    # ------------------------------------------------------------------ blocks
    def _need(self, name: str, mode: str):
        block = getattr(self, name)
        if block is None:
            raise ValueError(f"mode {mode!r} needs a {name.replace('_', ' ')}; this Mocca has none")
        return block

    @property
    def model(self) -> Plant | None:
        return self.adaptive_model if self.adaptive_model is not None else self.fixed_model

    def _model(self, mode: str) -> Plant:
        if self.model is None:
            raise ValueError(
                f"mode {mode!r} needs a model (fixed or adaptive); this Mocca has none"
            )
        return self.model

    def actor(self, source: str = "policy") -> Callable[[Tensor], Tensor]:
        """``state → action`` from the policy or from the search (on the model, valued
        by the evaluator) — what the harness evaluates."""
        if source == "policy":
            return self._need("policy", "exploitation")
        if source == "search":
            search = self._need("search", "exploration")
            evaluator = self._need("evaluator", "exploration")
            # a search by action deduction (StateSearch) needs no model
            needs = getattr(search, "needs_model", True)
            model = self._model("exploration") if needs else self.model
            return lambda state: search(state, model, evaluator)
        raise ValueError(f"unknown actor source {source!r}; valid: 'policy', 'search'")

    def observe(self, index: Tensor, state: Tensor, action: Tensor, step: PlantStep) -> None:
        """Learn from real plant transitions (an ``on_step`` hook of :func:`rollout`): the
        adaptive model, when there is one, takes a gradient step on them, and the learner,
        when there is one, sees them."""
        if self.adaptive_model is not None:
            with torch.enable_grad():
                self.adaptive_model.learn(state, action, step.next_state)
        if self.learner is not None:
            self.learner.observe(index, state, action, step)

    # ------------------------------------------------------------------ modes
    def run(
        self,
        mode: str,
        state: Tensor | None = None,
        steps: int = 1,
        sample_state: Callable[[int], Tensor] | None = None,
        batch: int | None = None,
        transitions: Transitions | None = None,
        optimizer: torch.optim.Optimizer | None = None,
        actor: Callable[[Tensor], Tensor] | None = None,
    ):
        """Run one data-flow mode (see :data:`MODES`).

        - ``exploitation``, ``exploration``, ``planning``: ``steps`` control steps from
          ``state``; returns :class:`Transitions`.
        - ``validation``: the policy's ``steps`` on the model from ``state``; returns the
          transitions and the evaluator's value of each predicted final state.  The plant
          is not touched.
        - ``perception``: ``transitions`` (from the model) get the rewarder's rewards and
          the evaluator one TD(0) step with ``optimizer``; returns the mean squared TD
          error.
        - ``dreaming``: ``batch`` states from ``sample_state`` (states the model is preset
          to, goals included), the controller acting on the model for ``steps`` — the
          search where there is one, else the policy, or ``actor`` (the controller with
          exploration noise, say); returns the transitions.
        """
        choose(mode, MODES, "Mocca mode")
        if mode == "exploitation":
            policy, plant = self._need("policy", mode), self._need("plant", mode)
            return rollout(policy, plant, state, steps, self.rewarder, self.observe)
        if mode == "exploration":
            plant = self._need("plant", mode)
            return rollout(self.actor("search"), plant, state, steps, self.rewarder, self.observe)
        if mode == "planning":
            return rollout(self.actor("search"), self._model(mode), state, steps, self.rewarder)
        if mode == "validation":
            policy, evaluator = self._need("policy", mode), self._need("evaluator", mode)
            done = rollout(policy, self._model(mode), state, steps, self.rewarder)
            with torch.no_grad():
                final = done.next_state[-1]
                ended = done.terminated.any(0)
                value = torch.where(ended, self.goal_value, evaluator(final))
            return done, value
        if mode == "perception":
            return self._perceive(transitions, optimizer)
        # dreaming
        if sample_state is None or batch is None:
            raise ValueError("mode 'dreaming' needs sample_state and batch")
        if actor is None:
            if self.search is None and self.policy is None:
                raise ValueError("mode 'dreaming' needs a search or a policy; this Mocca has none")
            actor = self.actor("search" if self.search is not None else "policy")
        model = self._model(mode)
        start = sample_state(batch)
        return rollout(actor, model, start, steps, self.rewarder)

    def _perceive(self, transitions: Transitions | None, optimizer) -> float:
        evaluator = self._need("evaluator", "perception")
        rewarder = self._need("rewarder", "perception")
        if transitions is None or optimizer is None:
            raise ValueError("mode 'perception' needs transitions and an optimizer")
        flat = transitions.flat()
        model = self._model("perception")
        with torch.no_grad():
            step = model.transition(flat.state, flat.action)  # what the model perceives
            reward = rewarder(flat.state, flat.action, step)
            target = td_target(
                reward, evaluator(step.next_state), step.terminated, self.gamma, self.goal_value
            )
        error = (evaluator(flat.state) - target).square().mean()
        optimizer.zero_grad()
        error.backward()
        optimizer.step()
        return float(error.detach())
