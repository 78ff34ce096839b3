"""
sb3-tripleqa: Triple-QA for long-run average reward and cost, as a Stable-Baselines3 plugin.

Importing the package registers the grid world ``"sb3_tripleqa/GridWorld-v0"`` with gymnasium.
"""

import importlib
import sys

from sb3_tripleqa import envs  # noqa: F401  (registers the environments)
from sb3_tripleqa.cmdp import TabularCMDP
from sb3_tripleqa.common.callbacks import ConstraintLoggerCallback
from sb3_tripleqa.common.evaluation import evaluate_constrained_policy, exact_policy_figures
from sb3_tripleqa.common.policies import MultiAgentTabularPolicy, TablesTooLargeError, TabularPolicy
from sb3_tripleqa.envs import GridWorldEnv, MultiGridWorldEnv, TabularCMDPEnv
from sb3_tripleqa.optimistic_q import OptimisticQ
from sb3_tripleqa.oracle import CMDPSolution, InfeasibleCostLimitError, solve_cmdp, solve_team_cmdp
from sb3_tripleqa.tripleqa.tripleqa import ConstraintViolationWarning, TripleQA
from sb3_tripleqa.version import __version__
from sb3_tripleqa.wrappers import (
    CostFunctionWrapper,
    JointSpaceTooLargeError,
    JointSpaceWrapper,
    PerAgentWrapper,
    SafetyGymnasiumAdapter,
)

#: The package's algorithms by name (``reproduce``'s settings, ``compare``, rl-zoo3's ``--algo``): the names of their
#: classes in this package. An algorithm added here appears in each.
ALGORITHMS: dict[str, str] = {"tripleqa": "TripleQA", "optimistic_q": "OptimisticQ"}

#: Modules that moved to :mod:`sb3_tripleqa.common` in 0.2 (SB3's one-package-per-algorithm layout), by their old
#: names: the old import paths stay the same module objects, so user code and the files saved by earlier releases
#: (which name ``sb3_tripleqa.policies.TabularPolicy``) keep working.
MOVED_MODULES: dict[str, str] = {
    name: f"sb3_tripleqa.common.{name}"
    for name in ("_jit", "_pcg64", "callbacks", "compiled", "contract", "core", "evaluation", "policies", "saving")
}
for _old, _new in MOVED_MODULES.items():
    sys.modules.setdefault(f"{__name__}.{_old}", importlib.import_module(_new))
    globals().setdefault(_old, sys.modules[f"{__name__}.{_old}"])
del _old, _new

__all__ = [
    "ALGORITHMS",
    "CMDPSolution",
    "ConstraintLoggerCallback",
    "ConstraintViolationWarning",
    "CostFunctionWrapper",
    "GridWorldEnv",
    "InfeasibleCostLimitError",
    "JointSpaceTooLargeError",
    "JointSpaceWrapper",
    "MultiAgentTabularPolicy",
    "MultiGridWorldEnv",
    "OptimisticQ",
    "PerAgentWrapper",
    "SafetyGymnasiumAdapter",
    "TabularCMDP",
    "TabularCMDPEnv",
    "TabularPolicy",
    "TablesTooLargeError",
    "TripleQA",
    "__version__",
    "evaluate_constrained_policy",
    "exact_policy_figures",
    "solve_cmdp",
    "solve_team_cmdp",
]
