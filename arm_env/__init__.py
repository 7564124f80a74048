"""arm_env: a torch-native, batched simulator of an n-segment planar arm in a grid-world
(thesis chapter 4): maps, obstacle-aware distance fields, collision, stepping,
rendering, an exact joint-space planner, the episode API and the control plant, the
evaluation harness and Gymnasium environments (the ``[gym]`` extra): ``arm_env.adapters.gym_env``
(one arm, registered as ``arm_env/Wall-v0`` and ``arm_env/Arm-v0`` when gymnasium is
installed), ``arm_env.adapters.vector_env`` (a Gymnasium vector env) and ``arm_env.adapters.sb3`` (a
Stable-Baselines3 ``VecEnv``)."""

from arm_env.control.episode import ArmEpisodes, ArmState, EpisodeStep
from arm_env.control.plant import ArmPlant, arm_reward, plant_state
from arm_env.harness.evaluate import Evaluation, evaluate, planner_controller, replay_trajectories
from arm_env.planning.planner import Plan, plan
from arm_env.world.collision import ObstacleIndex, obstacle_rectangles
from arm_env.world.distance import UNREACHABLE, bfs_distance, corner_table, smooth_distance
from arm_env.world.maps import (
    GridMap,
    MapFormatError,
    from_text,
    load_map,
    random_map,
    shipped_maps,
)
from arm_env.world.motion import execute, move
from arm_env.world.sim import ArmParams, ArmSim, StepResult, wrap_angle

try:  # register the Gymnasium environments when the [gym] extra is there
    import gymnasium as _gymnasium  # noqa: F401
except ImportError:  # pragma: no cover - exercised only without the extra
    pass
else:
    from arm_env.adapters.gym_env import register_environments

    register_environments()

__all__ = [
    "UNREACHABLE",
    "ArmEpisodes",
    "ArmParams",
    "ArmPlant",
    "ArmSim",
    "ArmState",
    "EpisodeStep",
    "Evaluation",
    "Plan",
    "GridMap",
    "MapFormatError",
    "ObstacleIndex",
    "StepResult",
    "arm_reward",
    "bfs_distance",
    "corner_table",
    "evaluate",
    "execute",
    "from_text",
    "load_map",
    "move",
    "plan",
    "plant_state",
    "planner_controller",
    "random_map",
    "replay_trajectories",
    "obstacle_rectangles",
    "shipped_maps",
    "smooth_distance",
    "wrap_angle",
]
