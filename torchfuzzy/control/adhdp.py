"""ADHDP, action-dependent heuristic dynamic programming (Si & Wang 2001; thesis §2.5.2.1,
§6.2.2.1, Appendix II): an actor-critic that needs no model of the plant.

- The critic ``Q(s, a) = value_scale · q([features(s), a / bound])`` judges a state *and*
  an action; ``q`` is any differentiable Function with one output.
- The actor ``π(s) = bound · tanh(f(features(s)))`` is any differentiable Function ``f`` (an
  MLP, a GaussianFFN or an ANFIS, whose rules then read as the controller); the ``tanh``
  keeps the action inside the plant's bound while leaving it differentiable.
- The critic learns by temporal differences on ``Q``: ``(Q(s, a) − y)²`` with ``y = r +
  γ Q(s', π(s'))`` where the episode goes on and ``y = r`` where ``s'`` is terminal (the
  reward of that step carries the goal bonus).  A truncated episode (the time limit) is
  not terminal: it bootstraps like any other step.
- The actor learns by back-propagating ``∂Q/∂a`` through the critic: its loss is
  ``−Q(s, π(s))``, so the gradient reaching its parameters is ``∂Q/∂a · ∂π/∂θ``; only the
  actor's optimiser steps on it (the critic's parameters are left alone).

Two forms (``form``):

- ``"paper"`` (Si & Wang 2001): online — each control step's transitions of all arms are
  one batch, one critic step and one actor step on it, then discarded; no replay, no
  target networks (the TD target uses the critic and actor being learnt, gradients
  stopped).
- ``"stable"``, what practice uses (TD3, Fujimoto et al. 2018, without the twin critic):
  transitions go into a replay buffer; each control step takes ``updates`` minibatch
  critic steps from it; the actor and the Polyak-averaged target networks are updated
  every ``policy_delay`` critic steps; the target action is smoothed with clipped noise.

:class:`ADHDP` is a learner block of the controller architecture: ``Mocca(plant=...,
policy=adhdp.behaviour, rewarder=..., learner=adhdp).run("exploitation", ...)`` trains it
online on a batch of plants, and ``adhdp.actor`` is what the harness evaluates.
"""

from __future__ import annotations

import copy
from collections.abc import Callable

import torch
from torch import Tensor, nn

from torchfuzzy._validation import check_finite, check_size, choose
from torchfuzzy.control.blocks import PlantStep
from torchfuzzy.control.replay import ReplayBuffer
from torchfuzzy.control.targets import polyak_update, td_target
from torchfuzzy.distributed import World, data_parallel
from torchfuzzy.function import Function

FORMS = {
    "paper": "online, no replay, no target networks (Si & Wang 2001)",
    "stable": "replay buffer, target networks, policy delay, target smoothing (TD3)",
}


class SquashedActor(nn.Module):
    """``action = bound · tanh(f(features(state)))``: the ADHDP actor, differentiable
    everywhere inside its bound.  Call it like a policy: ``state (B, S) → action (B, n)``.

    Args:
        function: ``f``, ``out_features`` = the action size.
        bound: the largest action per coordinate (scalar or ``(n,)``).
        features: ``state → input`` (default: the state itself).
    """

    def __init__(
        self,
        function: Function,
        bound: float | Tensor,
        features: Callable[[Tensor], Tensor] | None = None,
    ) -> None:
        super().__init__()
        bound = torch.as_tensor(bound, dtype=torch.float64).expand(function.out_features)
        if not bool((bound > 0).all()):
            raise ValueError(f"bound must be positive, got {bound.tolist()}")
        self.function, self.features = function, features
        self.register_buffer("bound", bound.clone())

    def forward(self, state: Tensor) -> Tensor:
        x = state if self.features is None else self.features(state)
        raw = self.function(x.to(self.function.dtype))
        return (self.bound.to(raw) * torch.tanh(raw)).to(state.dtype)


class ADHDP(nn.Module):
    """The ADHDP learner (see the module docstring).

    Args:
        actor: the actor's Function ``f`` (``features`` size in, action size out).
        critic: the critic's Function ``q`` (``features`` size + action size in, 1 out).
        bound: the action bound (scalar or ``(n,)``).
        features: ``state → input`` for both (default: the state itself).
        form: ``"paper"`` or ``"stable"`` (:data:`FORMS`).
        gamma: discount per control step.
        value_scale: ``Q = value_scale · q``: ``q`` learns in units of it, so that a
            Function's natural output range fits returns of tens or hundreds.
        actor_lr, critic_lr: Adam learning rates.
        exploration: the behaviour policy's Gaussian noise, a share of ``bound``.
        buffer_size, batch_size, updates: the stable form's replay buffer, minibatch and
            critic steps per control step.
        tau, policy_delay, target_noise, noise_clip: the stable form's Polyak rate, critic
            steps per actor step, and target smoothing noise (shares of ``bound``).
        warmup: control steps at the start in which the behaviour acts uniformly at random
            in the bound and only the critic learns (TD3's ``learning_starts``): without it a
            critic that has seen only the untrained actor's actions tells the actor nothing
            about the others, and a ``tanh`` actor pushed to its bound early stays there.
        generator: the random stream of exploration, replay and smoothing noise.
        world: a :class:`~torchfuzzy.distributed.World` of several ranks (under
            ``torchrun``) learns data-parallel: the actor and the critic are wrapped in
            DistributedDataParallel (rank 0's initial parameters on every rank), each rank
            drives its own plants into its own replay buffer with its own ``generator``,
            and every critic and actor step averages the ranks' gradients, so the ranks'
            copies stay equal and each step learns from ``world.size`` minibatches.  Every
            rank must call :meth:`learn` equally often.  In a world of one nothing changes.
    """

    def __init__(
        self,
        actor: Function,
        critic: Function,
        bound: float | Tensor,
        features: Callable[[Tensor], Tensor] | None = None,
        form: str = "stable",
        gamma: float = 0.97,
        value_scale: float = 100.0,
        actor_lr: float = 1e-3,
        critic_lr: float = 1e-3,
        exploration: float = 0.3,
        buffer_size: int = 1_000_000,
        batch_size: int = 256,
        updates: int = 1,
        tau: float = 0.005,
        policy_delay: int = 2,
        target_noise: float = 0.2,
        noise_clip: float = 0.5,
        warmup: int = 0,
        generator: torch.Generator | None = None,
        world: World | None = None,
    ) -> None:
        super().__init__()
        choose(form, FORMS, "ADHDP form")
        self.form = form
        if critic.out_features != 1:
            raise ValueError(f"the critic's function has one output, got {critic.out_features}")
        n = actor.out_features
        if critic.in_features != actor.in_features + n:
            raise ValueError(
                f"the critic takes the actor's {actor.in_features} inputs and the {n} action "
                f"coordinates ({actor.in_features + n} in all), got {critic.in_features}"
            )
        if not 0 < gamma <= 1:
            raise ValueError(f"gamma must lie in (0, 1], got {gamma}")
        for name, value in (("value_scale", value_scale), ("exploration", exploration + 1)):
            if not value > 0:
                raise ValueError(f"{name} must be positive, got {value}")
        if not 0 < tau <= 1:
            raise ValueError(f"tau must lie in (0, 1], got {tau}")
        self.actor = SquashedActor(actor, bound, features)
        self.critic, self.features = critic, features
        self.world = world or World()
        # the training paths (out of the module tree: the state dict holds each net once);
        # wrapping broadcasts rank 0's parameters, so it comes before the targets are copied
        self._trained = (
            data_parallel(self.actor, self.world),
            data_parallel(self.critic, self.world),
        )
        self.action_size = n
        self.gamma, self.value_scale = float(gamma), float(value_scale)
        self.exploration = float(exploration)
        self.batch_size = check_size(batch_size, "batch_size")
        self.updates = check_size(updates, "updates")
        self.tau, self.policy_delay = float(tau), check_size(policy_delay, "policy_delay")
        self.target_noise, self.noise_clip = float(target_noise), float(noise_clip)
        check_size(warmup, "warmup", minimum=0)
        self.warmup, self.control_steps = warmup, 0
        self.generator = generator
        self.actor_optimizer = torch.optim.Adam(actor.parameters(), lr=actor_lr)
        self.critic_optimizer = torch.optim.Adam(critic.parameters(), lr=critic_lr)
        if self.form == "stable":
            self.target_actor = copy.deepcopy(self.actor).requires_grad_(False)
            self.target_critic = copy.deepcopy(critic).requires_grad_(False)
            self.buffer = ReplayBuffer(buffer_size)
        self.critic_steps = 0
        self._last = None  # the last learn()'s batch (the paper form's pad)
        self.last = {"td_error": float("nan"), "actor_objective": float("nan")}

    # ----------------------------------------------------------------- the two networks
    @property
    def bound(self) -> Tensor:
        return self.actor.bound

    def q(self, state: Tensor, action: Tensor, critic: Function | None = None) -> Tensor:
        """``Q(s, a)``, ``(B,)``."""
        critic = self.critic if critic is None else critic
        x = state if self.features is None else self.features(state)
        a = action / self.bound.to(action)
        dtype = self.critic.dtype
        inputs = torch.cat([x.to(dtype), a.to(dtype)], -1)
        return self.value_scale * critic(inputs)[..., 0]

    def behaviour(self, state: Tensor) -> Tensor:
        """The actor with Gaussian exploration noise (``exploration · bound``), clipped to
        the bound — or, during the warm-up, uniform random actions in the bound: the policy
        ADHDP acts with while it learns."""
        with torch.no_grad():
            action = self.actor(state)
            bound = self.bound.to(action)
            if self.control_steps < self.warmup:
                u = torch.rand(action.shape, generator=self.generator, dtype=torch.float64)
                return (u.to(action) * 2 - 1) * bound
            noise = torch.randn(action.shape, generator=self.generator, dtype=torch.float64)
            noisy = action + (noise.to(action) * self.exploration * bound)
            return torch.maximum(torch.minimum(noisy, bound), -bound)

    # ----------------------------------------------------------------- learning
    def critic_loss(
        self, state: Tensor, action: Tensor, reward: Tensor, next_state: Tensor, terminated: Tensor
    ) -> Tensor:
        """The mean squared TD error on ``Q`` in units of ``value_scale`` (see the module
        docstring; terminated and truncated kept apart by ``terminated``)."""
        with torch.no_grad():
            if self.form == "stable":
                next_action = self.target_actor(next_state)
                bound = self.bound.to(next_action)
                noise = torch.randn(
                    next_action.shape, generator=self.generator, dtype=torch.float64
                ).to(next_action)
                noise = (noise * self.target_noise).clamp(-self.noise_clip, self.noise_clip)
                next_action = (next_action + noise * bound).clamp(-bound, bound)
                next_q = self.q(next_state, next_action, self.target_critic)
            else:
                next_q = self.q(next_state, self.actor(next_state))
            target = td_target(reward.to(next_q), next_q, terminated, self.gamma)
        error = (self.q(state, action, self._trained[1]) - target) / self.value_scale
        return error.square().mean()

    def actor_loss(self, state: Tensor) -> Tensor:
        """``−Q(s, π(s)) / value_scale`` averaged: its gradient in the actor's parameters is
        ``∂Q/∂a · ∂π/∂θ``."""
        # the critic outside its DDP wrapper: its gradient here is discarded, not averaged
        return -self.q(state, self._trained[0](state)).mean() / self.value_scale

    def _step_critic(self, batch: dict[str, Tensor]) -> None:
        loss = self.critic_loss(
            batch["state"], batch["action"], batch["reward"], batch["next_state"],
            batch["terminated"],
        )  # fmt: skip
        self.critic_optimizer.zero_grad()
        loss.backward()
        self.critic_optimizer.step()
        self.critic_steps += 1
        self.last["td_error"] = float(loss.detach()) ** 0.5 * self.value_scale

    def _step_actor(self, state: Tensor) -> None:
        loss = self.actor_loss(state)
        self.actor_optimizer.zero_grad()
        loss.backward()  # reaches the critic's parameters too; only the actor steps
        self.actor_optimizer.step()
        self.critic_optimizer.zero_grad()
        self.last["actor_objective"] = -float(loss.detach()) * self.value_scale

    def learn(
        self, state: Tensor, action: Tensor, reward: Tensor, next_state: Tensor, terminated: Tensor
    ) -> dict[str, float]:
        """Learn from one control step's transitions of a batch of plants; returns the last
        critic step's RMS TD error and the actor's objective (``Q`` of its own actions).
        States ``(B, S)``, actions ``(B, n)``, rewards and ``terminated`` ``(B,)``; a shape
        that would broadcast, or a non-finite entry, is a ``ValueError``."""
        b = state.shape[0] if state.dim() == 2 else -1
        for name, value, shape in (
            ("state", state, (b, state.shape[-1])), ("action", action, (b, self.action_size)),
            ("reward", reward, (b,)), ("next_state", next_state, (b, state.shape[-1])),
            ("terminated", terminated, (b,)),
        ):  # fmt: skip
            if b < 0 or tuple(value.shape) != shape:
                raise ValueError(
                    f"{name} must have shape {shape} (B = {b} plants), got {tuple(value.shape)}"
                )
            if value.is_floating_point():
                check_finite(value, name)
        batch = {
            "state": state.detach(), "action": action.detach(), "reward": reward.detach(),
            "next_state": next_state.detach(), "terminated": terminated.detach(),
        }  # fmt: skip
        self._last = batch
        return self._control_step(batch)

    def _control_step(self, batch: dict[str, Tensor] | None) -> dict[str, float]:
        """One control step's learning; ``batch`` ``None``: no new transitions (the stable
        form's replay updates alone)."""
        warm = self.control_steps >= self.warmup
        self.control_steps += 1
        with torch.enable_grad():
            if self.form == "paper":
                self._step_critic(batch)
                if warm:
                    self._step_actor(batch["state"])
            else:
                if batch is not None:
                    self.buffer.add(batch)
                self._replay_updates(warm)
        return dict(self.last)

    def pad(self, steps: int) -> None:
        """``steps`` learning steps without new transitions (the stable form's replay
        updates; the paper form's step on its last transitions again).  Under
        ``torchrun`` every rank must take the same number of steps, in the same order: a
        rank whose plants all finished before the others' pads its rollout with these."""
        if steps < 0:
            raise ValueError(f"steps must be non-negative, got {steps}")
        if steps and self.form == "paper" and self._last is None:
            raise ValueError("the paper form pads with its last transitions: learn first")
        for _ in range(steps):
            self._control_step(self._last if self.form == "paper" else None)

    def _replay_updates(self, warm: bool) -> None:
        for _ in range(self.updates):
            sample = self.buffer.sample(self.batch_size, self.generator)
            self._step_critic(sample)
            if warm and self.critic_steps % self.policy_delay == 0:
                self._step_actor(sample["state"])
                polyak_update(self.target_actor, self.actor, self.tau)
                polyak_update(self.target_critic, self.critic, self.tau)

    def training_state(self) -> dict:
        """Everything learning depends on, for a checkpoint: the networks (with targets),
        both optimisers, the replay buffer, the step counters and the random stream; what
        :meth:`load_training_state` continues from exactly."""
        return {
            "modules": self.state_dict(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
            "buffer": self.buffer.state_dict() if self.form == "stable" else None,
            "control_steps": self.control_steps,
            "critic_steps": self.critic_steps,
            "last": dict(self.last),
            "last_batch": self._last,
            "generator": None if self.generator is None else self.generator.get_state(),
        }

    def load_training_state(self, state: dict) -> None:
        """Continue from :meth:`training_state` (an ADHDP of the same form and networks)."""
        if (state["buffer"] is None) != (self.form == "paper"):
            raise ValueError(f"a checkpoint of the other form cannot load into form {self.form!r}")
        self.load_state_dict(state["modules"])
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        if self.form == "stable":
            self.buffer.load_state_dict(state["buffer"])
        self.control_steps, self.critic_steps = state["control_steps"], state["critic_steps"]
        self.last, self._last = dict(state["last"]), state["last_batch"]
        if state["generator"] is not None:
            if self.generator is None:
                raise ValueError("the checkpoint has a random stream; give the ADHDP a generator")
            self.generator.set_state(state["generator"])

    def observe(self, index: Tensor, state: Tensor, action: Tensor, step: PlantStep) -> None:
        """The learner hook of :class:`~torchfuzzy.control.Mocca` (an ``on_step`` of
        :func:`~torchfuzzy.control.rollout`): learn from the live plants' step, its reward
        in ``step.info["reward"]`` (the rollout's rewarder puts it there)."""
        reward = step.info.get("reward")
        if reward is None:
            raise ValueError("ADHDP learns from rewards: give the Mocca (or rollout) a rewarder")
        self.learn(state, action, reward, step.next_state, step.terminated)
