"""arm_env: a torch-native, batched simulator of an n-segment planar arm in a grid-world
(SPEC §5, thesis chapter 4): maps, obstacle-aware distance fields, collision, stepping,
rendering, an exact joint-space planner and a Gymnasium adapter."""

from arm_env.collision import ObstacleIndex, obstacle_rectangles
from arm_env.distance import UNREACHABLE, bfs_distance, corner_table, smooth_distance
from arm_env.maps import GridMap, MapFormatError, from_text, load_map, random_map, shipped_maps
from arm_env.sim import ArmParams, ArmSim, StepResult, wrap_angle

__all__ = [
    "UNREACHABLE",
    "ArmParams",
    "ArmSim",
    "GridMap",
    "MapFormatError",
    "ObstacleIndex",
    "StepResult",
    "bfs_distance",
    "corner_table",
    "from_text",
    "load_map",
    "random_map",
    "obstacle_rectangles",
    "shipped_maps",
    "smooth_distance",
    "wrap_angle",
]
