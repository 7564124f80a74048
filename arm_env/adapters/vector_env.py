"""A Gymnasium vector environment (the ``[gym]`` extra): a thin layer over the episode API
(:class:`~arm_env.control.episode.ArmEpisodes`) that the harness and the control plant also use.

Observation (Table 1.1), per arm: the ``n`` joint angles, the x-y of every joint after the
base and of the tip (``2n``), and the smoothed distance to the goal — ``3n + 1`` floats.
Action: ``n`` joint-angle increments in ``[-max_step, max_step]``.  Reward:
:func:`arm_env.control.episode.progress_reward`.  ``terminated`` when the tip reaches the goal
cell, ``truncated`` after ``max_episode_steps`` control steps.

Autoreset mode ``NEXT_STEP``: the step after an arm's episode ended resets that arm (its
action is ignored, reward 0, neither terminated nor truncated).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

try:
    import gymnasium
    from gymnasium.vector import AutoresetMode, VectorEnv
except ImportError as err:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "arm_env.adapters.vector_env needs gymnasium: pip install 'torchfuzzy-control[gym]'"
    ) from err

from arm_env.adapters.gym_env import arm_spaces, plain_data
from arm_env.control.episode import ArmEpisodes
from arm_env.world.maps import GridMap
from arm_env.world.sim import ArmSim
from torchfuzzy._validation import check_size


class ArmVectorEnv(VectorEnv):
    """``num_envs`` arms stepping together in one :class:`ArmSim` call.

    Args:
        num_envs: arms.
        map: map name, path or :class:`GridMap` (ignored when ``sim`` is given).
        max_episode_steps: the time limit (truncation).
        sim: an existing simulator to use.
        device: torch device of the simulation.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": ["rgb_array"]}

    def __init__(
        self,
        num_envs: int,
        map: str | GridMap = "wall",
        max_episode_steps: int = 50,
        sim: ArmSim | None = None,
        device=None,
        render_mode: str | None = None,
    ) -> None:
        check_size(num_envs, "num_envs", minimum=1)
        if max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {max_episode_steps}")
        self.sim = sim if sim is not None else ArmSim(map, device=device)
        if self.sim.goal is None:
            raise ValueError("the map has no goal cell; ArmVectorEnv needs one")
        self.num_envs = num_envs
        self.max_episode_steps = max_episode_steps
        self.render_mode = render_mode
        self.single_observation_space, self.single_action_space = arm_spaces(self.sim)
        self.observation_space = gymnasium.vector.utils.batch_space(
            self.single_observation_space, num_envs
        )
        self.action_space = gymnasium.vector.utils.batch_space(self.single_action_space, num_envs)
        self.episodes = ArmEpisodes(self.sim, max_episode_steps)
        self._state = None
        self._needs_reset = np.zeros(num_envs, dtype=bool)
        self._generator = torch.Generator()
        self._generator.seed()  # fresh entropy until reset(seed=…), as Gymnasium's np_random

    @property
    def _q(self) -> torch.Tensor:
        return self._state.q

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """New random collision-free start states (tip outside the goal) for every arm;
        ``options={"q": states}`` sets them instead."""
        super().reset(seed=seed)
        if seed is not None:
            self._generator.manual_seed(seed)
        q = None
        if options and "q" in options:
            q = torch.as_tensor(
                plain_data(options["q"]), dtype=self.sim.dtype, device=self.sim.device
            )
        self._state = self.episodes.reset(self.num_envs, self._generator, q=q)
        self._needs_reset[:] = False
        return self._numpy(self.episodes.observe(self._state)), {}

    @staticmethod
    def _numpy(observation: torch.Tensor) -> np.ndarray:
        return observation.cpu().numpy().astype(np.float32)

    def step(self, actions):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        actions = np.asarray(plain_data(actions), dtype=np.float32)
        if actions.shape != self.action_space.shape:
            raise ValueError(
                f"actions must have shape {self.action_space.shape}, got {actions.shape}"
            )
        if not np.isfinite(actions).all():
            raise ValueError("actions contain NaN or Inf")
        dq = torch.from_numpy(actions).to(self.sim.device, self.sim.dtype)
        state, out = self.episodes.step(self._state, dq)
        reward = out.reward.cpu().numpy().astype(np.float64)
        terminated = out.terminated.cpu().numpy()
        truncated = out.truncated.cpu().numpy()
        blocked = out.blocked.cpu().numpy()
        observation = out.observation
        restart = self._needs_reset
        if restart.any():  # NEXT_STEP autoreset: these arms start a new episode now
            mask = torch.from_numpy(restart).to(self.sim.device)
            state = self.episodes.restart(state, mask, self._generator)
            observation = self.episodes.observe(state)
            reward[restart], terminated[restart], truncated[restart] = 0.0, False, False
            blocked = blocked & ~restart
        self._state = state
        self._needs_reset = terminated | truncated
        info = {"blocked": blocked, "distance": observation[:, -1].cpu().numpy()}
        return self._numpy(observation), reward, terminated, truncated, info

    def render(self):
        from arm_env.pictures.render import render

        return render(self.sim, self._state.q if self._state is not None else None)
