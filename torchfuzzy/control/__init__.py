"""Control: the blocks of the modular controller architecture, their assembly and the one
batched rollout loop (thesis chapter 6; SPEC §7).  Nothing here imports ``arm_env``: any
batched plant fits."""

from torchfuzzy.control.blocks import (
    AdaptiveModel,
    BoxSearch,
    Evaluator,
    Plant,
    PlantStep,
    Policy,
    Rewarder,
)
from torchfuzzy.control.mocca import MODES, Mocca, Transitions, rollout
from torchfuzzy.control.targets import polyak_update, td_target

__all__ = [
    "MODES",
    "AdaptiveModel",
    "BoxSearch",
    "Evaluator",
    "Mocca",
    "Plant",
    "PlantStep",
    "Policy",
    "Rewarder",
    "Transitions",
    "polyak_update",
    "rollout",
    "td_target",
]
