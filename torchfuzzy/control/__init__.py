"""Control: the blocks of the modular controller architecture, their assembly, the one
batched rollout loop (thesis chapter 6), and the critics and evaluator-based control built
on them (§8.3).  Nothing here imports ``arm_env``: any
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
from torchfuzzy.control.critics import (
    VARIANTS,
    Dream,
    EvaluatorControl,
    SinglePassConfig,
    SinglePassCritic,
    TDConfig,
    dream,
    exploring,
    learn_by_dreaming,
    train_td,
)
from torchfuzzy.control.goal_critic import GoalCritic, learn_roadmap_by_dreaming
from torchfuzzy.control.mocca import MODES, Mocca, Transitions, rollout
from torchfuzzy.control.paths import Paths
from torchfuzzy.control.replay import ReplayBuffer
from torchfuzzy.control.targets import polyak_update, td_target
from torchfuzzy.control.td import TDCritic, lambda_returns
from torchfuzzy.control.values import (
    ant_q_values,
    graph_continuation,
    path_values,
    value_samples,
)

__all__ = [
    "ADHDP",
    "FORMS",
    "MODES",
    "VARIANTS",
    "AdaptiveModel",
    "BoxSearch",
    "Dream",
    "Evaluator",
    "EvaluatorControl",
    "GoalCritic",
    "Mocca",
    "Paths",
    "Plant",
    "PlantStep",
    "Policy",
    "ReplayBuffer",
    "Rewarder",
    "SinglePassConfig",
    "SinglePassCritic",
    "SquashedActor",
    "StateSearch",
    "TDConfig",
    "TDCritic",
    "Transitions",
    "ant_q_values",
    "dream",
    "exploring",
    "graph_continuation",
    "lambda_returns",
    "learn_by_dreaming",
    "learn_roadmap_by_dreaming",
    "path_values",
    "polyak_update",
    "rollout",
    "td_target",
    "train_td",
    "value_samples",
]
