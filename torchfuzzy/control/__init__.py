"""Control: the blocks of the modular controller architecture, their assembly and the one
batched rollout loop (thesis chapter 6).  Nothing here imports ``arm_env``: any
batched plant fits."""

from torchfuzzy.control.adhdp import ADHDP, FORMS, SquashedActor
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
from torchfuzzy.control.mocca import MODES, Mocca, Transitions, rollout
from torchfuzzy.control.replay import ReplayBuffer
from torchfuzzy.control.targets import polyak_update, td_target
from torchfuzzy.control.td import TDCritic, join_paths, lambda_returns, path_major
from torchfuzzy.control.values import ant_q_values, path_values, value_samples

__all__ = [
    "ADHDP",
    "FORMS",
    "MODES",
    "AdaptiveModel",
    "BoxSearch",
    "Evaluator",
    "Mocca",
    "Plant",
    "PlantStep",
    "Policy",
    "ReplayBuffer",
    "Rewarder",
    "SquashedActor",
    "StateSearch",
    "TDCritic",
    "Transitions",
    "ant_q_values",
    "join_paths",
    "lambda_returns",
    "path_major",
    "path_values",
    "polyak_update",
    "rollout",
    "td_target",
    "value_samples",
]
