"""A Stable-Baselines3 ``VecEnv`` (the ``[rl]`` extra): ``num_envs`` arms stepping together
in one batched simulator call, with SB3's conventions — what SB3's ``PPO``, ``SAC`` or
``TD3`` take directly, without one Python environment per arm.

SB3's autoreset: an arm whose episode ends in a step is reset in that same step; the
observation returned for it is the new episode's first, the last one of the ended episode is
in ``infos[i]["terminal_observation"]``, and ``infos[i]["TimeLimit.truncated"]`` tells a
time limit from the goal (SB3 bootstraps from the terminal observation only then).
Observation, action and reward are those of :class:`arm_env.adapters.gym_env.ArmEnv`.

Example:
    >>> from stable_baselines3 import PPO
    >>> env = ArmSB3VecEnv(64, "wall")
    >>> PPO("MlpPolicy", env, n_steps=256).learn(1_000_000)  # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

try:
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices
except ImportError as err:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "arm_env.adapters.sb3 needs stable-baselines3: pip install 'torchfuzzy-control[rl]'"
    ) from err

from arm_env.adapters.gym_env import arm_spaces, plain_data
from arm_env.control.episode import ArmEpisodes
from arm_env.world.maps import GridMap
from arm_env.world.sim import ArmSim
from torchfuzzy._validation import check_size


class ArmSB3VecEnv(VecEnv):
    """``num_envs`` arms on one map behind SB3's ``VecEnv`` interface.

    Args:
        num_envs: arms.
        map: map name, path or :class:`~arm_env.world.maps.GridMap` (ignored when ``sim`` is given).
        max_episode_steps: the time limit (truncation).
        sim: an existing simulator to use.
        device: torch device of the simulation.
        seed: the start states' random stream (``seed()`` reseeds it at the next reset).
    """

    def __init__(
        self,
        num_envs: int,
        map: str | GridMap = "wall",
        max_episode_steps: int = 50,
        sim: ArmSim | None = None,
        device=None,
        seed: int = 0,
    ) -> None:
        check_size(num_envs, "num_envs", minimum=1)
        self.sim = sim if sim is not None else ArmSim(map, device=device)
        if self.sim.goal is None:
            raise ValueError(f"map {self.sim.map.name!r} has no goal cell; the env needs one")
        self.episodes = ArmEpisodes(self.sim, max_episode_steps)
        self.max_episode_steps = max_episode_steps
        observation_space, action_space = arm_spaces(self.sim)
        self.render_mode = "rgb_array"  # get_images() draws every arm
        super().__init__(num_envs, observation_space, action_space)
        self._generator = torch.Generator().manual_seed(seed)
        self._state = None
        self._actions = None

    # ------------------------------------------------------------------ the steps
    def _observe(self, state) -> np.ndarray:
        return self.episodes.observe(state).cpu().numpy().astype(np.float32)

    def reset(self) -> np.ndarray:
        if self._seeds[0] is not None:
            self._generator.manual_seed(int(self._seeds[0]))
        self._reset_seeds()
        self._state = self.episodes.reset(self.num_envs, self._generator)
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self._observe(self._state)

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(plain_data(actions), dtype=np.float32).reshape(self.num_envs, -1)
        if actions.shape != (self.num_envs, self.sim.n_joints):
            raise ValueError(
                f"actions must have shape ({self.num_envs}, {self.sim.n_joints}), got "
                f"{actions.shape}"
            )
        if not np.isfinite(actions).all():
            raise ValueError("actions contain NaN or Inf")
        self._actions = actions

    def step_wait(self):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        dq = torch.from_numpy(self._actions).to(self.sim.device, self.sim.dtype)
        state, out = self.episodes.step(self._state, dq)
        observation = out.observation.cpu().numpy().astype(np.float32)
        terminated = out.terminated.cpu().numpy()
        truncated = out.truncated.cpu().numpy()
        done = terminated | truncated
        infos: list[dict[str, Any]] = [
            {"blocked": bool(b), "TimeLimit.truncated": bool(t)}
            for b, t in zip(out.blocked.cpu().numpy(), truncated)
        ]
        if done.any():  # SB3 autoreset: the ended arms start again in this same step
            for i in np.flatnonzero(done):
                infos[i]["terminal_observation"] = observation[i].copy()
            mask = torch.from_numpy(done).to(self.sim.device)
            state = self.episodes.restart(state, mask, self._generator)
            observation = self._observe(state)
        self._state = state
        return observation, out.reward.cpu().numpy().astype(np.float32), done, infos

    def close(self) -> None:
        self._state = None

    # ------------------------------------------------------------------ one env's view
    # every arm is the same environment, so attributes are the vector env's own
    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self, attr_name, value)

    def env_method(
        self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs
    ) -> list[Any]:
        method = getattr(self, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        from arm_env.pictures.render import render

        if self._state is None:
            return [render(self.sim) for _ in range(self.num_envs)]
        return [render(self.sim, self._state.q[i : i + 1]) for i in range(self.num_envs)]
