"""torchfuzzy: differentiable neuro-fuzzy modules for PyTorch.

Every model is a :class:`Function` (an ``nn.Module`` mapping ``(*, in_features)`` to
``(*, out_features)``); interpretable ones print their rules with ``rules_text()`` and
:func:`from_rules_text` rebuilds them.  ``torchfuzzy.sklearn`` wraps TSK and ANFIS as
scikit-learn estimators (imported on its own, so that the layers do not load scikit-learn's
estimator machinery).
"""

from torchfuzzy import clustering, datasets, membership
from torchfuzzy._validation import NotFittedError
from torchfuzzy.anfis import ANFIS
from torchfuzzy.ffn import GaussianFFN
from torchfuzzy.fis import FIS
from torchfuzzy.function import Function
from torchfuzzy.ga import GAResult, GeneticAlgorithm
from torchfuzzy.mlp import MLP
from torchfuzzy.nnc import NNC, NNC_MODES
from torchfuzzy.rbf import RBF
from torchfuzzy.rules import Antecedent, Rule, RuleSyntaxError, from_rules_text
from torchfuzzy.tsk import TSK, fit_minibatch

__version__ = "0.1.0"

__all__ = [
    "ANFIS",
    "FIS",
    "GAResult",
    "GeneticAlgorithm",
    "Antecedent",
    "Function",
    "GaussianFFN",
    "MLP",
    "NNC",
    "NNC_MODES",
    "NotFittedError",
    "RBF",
    "Rule",
    "RuleSyntaxError",
    "TSK",
    "__version__",
    "clustering",
    "datasets",
    "fit_minibatch",
    "from_rules_text",
    "membership",
]
