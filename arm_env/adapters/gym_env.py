"""A single-arm Gymnasium environment (the ``[gym]`` extra), on the episode API that the
harness, the control plant and the vector adapter share.

Registered when ``arm_env`` is imported with gymnasium installed:

- ``gymnasium.make("arm_env/Wall-v0")``: the shipped ``wall`` map (one id per shipped map
  with a goal);
- ``gymnasium.make("arm_env/Arm-v0", map="path/to/map.txt")``: any map file or shipped name;
- each id's time limit is its spec's ``max_episode_steps`` (50), kept by Gymnasium's
  ``TimeLimit`` wrapper, so ``gymnasium.make(id, max_episode_steps=100)`` sets it;
- ``gymnasium.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")`` gives the
  batched :class:`~arm_env.adapters.vector_env.ArmVectorEnv` (N arms in one simulator call) instead
  of N copies of this env.

Observation (Table 1.1): the ``n`` joint angles, the x-y of every joint after the base and
of the tip (``2n``), and the smoothed obstacle-aware distance to the goal — ``3n + 1``
float32.  Action: ``n`` joint-angle increments in ``[-max_step, max_step]``.  Reward:
:func:`arm_env.control.episode.progress_reward`, the one every learner of the project uses.
``terminated`` when the tip reaches the goal cell, ``truncated`` at ``max_episode_steps``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

try:
    import gymnasium
    from gymnasium import spaces
except ImportError as err:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "arm_env.adapters.gym_env needs gymnasium: pip install 'torchfuzzy-control[gym]'"
    ) from err

from arm_env.control.episode import ArmEpisodes
from arm_env.world.maps import GridMap
from arm_env.world.sim import ArmSim


def plain_data(value):
    """A tensor as plain data (no autograd graph, on the CPU): an action or start from a
    torch policy may carry its graph, which numpy cannot read."""
    return value.detach().cpu() if isinstance(value, torch.Tensor) else value


def arm_spaces(sim: ArmSim) -> tuple[spaces.Box, spaces.Box]:
    """One arm's observation and action spaces (float32 ``Box``es, Table 1.1)."""
    n = sim.n_joints
    reach = float(sum(sim.params.lengths))
    low = np.concatenate([np.full(n, -np.pi), np.full(2 * n, -reach), [0.0]]).astype(np.float32)
    high = np.concatenate([np.full(n, np.pi), np.full(2 * n, reach), [sim.unreachable]]).astype(
        np.float32
    )
    step = np.float32(sim.max_step)
    return (
        spaces.Box(low, high, dtype=np.float32),
        spaces.Box(-step, step, shape=(n,), dtype=np.float32),
    )


class ArmEnv(gymnasium.Env):
    """One arm on a map: the episode API behind Gymnasium's ``Env`` interface.

    Args:
        map: map name, path or :class:`~arm_env.world.maps.GridMap` (ignored when ``sim`` is given).
        max_episode_steps: a time limit kept by the env itself (truncation); ``None`` (the
            default, Gymnasium's convention) leaves it to a ``TimeLimit`` wrapper, which
            ``gymnasium.make`` adds from the spec or its own ``max_episode_steps=``.
        render_mode: ``None`` or ``"rgb_array"``.
        sim: an existing simulator to use.
        device: torch device of the simulation.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        map: str | GridMap = "wall",
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        sim: ArmSim | None = None,
        device=None,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.sim = sim if sim is not None else ArmSim(map, device=device)
        if self.sim.goal is None:
            raise ValueError(f"map {self.sim.map.name!r} has no goal cell; ArmEnv needs one")
        self.episodes = ArmEpisodes(self.sim, max_episode_steps)
        self.max_episode_steps = max_episode_steps
        self.render_mode = render_mode
        self.observation_space, self.action_space = arm_spaces(self.sim)
        self._state = None
        self._ended: str | None = None  # "terminated" or "truncated" once the episode ends
        self._generator = torch.Generator()

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """A random collision-free start with the tip outside the goal (from the env's
        seeded stream), or ``options={"q": joint angles}``."""
        super().reset(seed=seed)
        self._generator.manual_seed(int(self.np_random.integers(2**62)))
        q = None
        if options and "q" in options:
            q = torch.as_tensor(
                plain_data(options["q"]), dtype=self.sim.dtype, device=self.sim.device
            )
            if q.shape != (self.sim.n_joints,):
                raise ValueError(f"options['q'] must have shape ({self.sim.n_joints},)")
        self._state = self.episodes.reset(1, self._generator, q=q)
        self._ended = None
        observation = self.episodes.observe(self._state)[0]
        return observation.cpu().numpy().astype(np.float32), {}

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        if self._ended is not None:  # Gymnasium leaves this undefined; paying again is wrong
            raise RuntimeError(f"the episode is {self._ended}: call reset() before step()")
        action = np.asarray(plain_data(action), dtype=np.float32)
        if action.shape != self.action_space.shape:
            raise ValueError(
                f"action must have shape {self.action_space.shape}, got {action.shape}"
            )
        if not np.isfinite(action).all():
            raise ValueError("action contains NaN or Inf")
        dq = torch.from_numpy(action).to(self.sim.device, self.sim.dtype)[None]
        self._state, out = self.episodes.step(self._state, dq)
        info = {"blocked": bool(out.blocked[0]), "distance": float(out.distance[0])}
        terminated, truncated = bool(out.terminated[0]), bool(out.truncated[0])
        if terminated or truncated:
            self._ended = "terminated" if terminated else "truncated"
        observation = out.observation[0].cpu().numpy().astype(np.float32)
        return observation, float(out.reward[0]), terminated, truncated, info

    def render(self):
        if self.render_mode is None:
            gymnasium.logger.warn("render() without a render_mode: pass render_mode='rgb_array'")
            return None
        from arm_env.pictures.render import render

        return render(self.sim, self._state.q if self._state is not None else None)


def register_environments() -> None:
    """``arm_env/<Name>-v0`` for every shipped map with a goal, and ``arm_env/Arm-v0``
    taking ``map=`` (idempotent)."""
    from arm_env.world.maps import load_map, shipped_maps

    registry = gymnasium.envs.registry
    common = {
        "entry_point": "arm_env.adapters.gym_env:ArmEnv",
        "vector_entry_point": "arm_env.adapters.vector_env:ArmVectorEnv",
        "max_episode_steps": 50,
    }
    if "arm_env/Arm-v0" not in registry:
        gymnasium.register("arm_env/Arm-v0", **common)
    for name in shipped_maps():
        env_id = f"arm_env/{name.title()}-v0"
        if env_id not in registry and load_map(name).goal is not None:
            gymnasium.register(env_id, kwargs={"map": name}, **common)
