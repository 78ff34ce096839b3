"""
sb3-tripleqa: Triple-QA for long-run average reward and cost, as a Stable-Baselines3 plugin.

Importing the package registers the grid world ``"sb3_tripleqa/GridWorld-v0"`` with gymnasium.
"""

from sb3_tripleqa import envs  # noqa: F401  (registers the environments)
from sb3_tripleqa.callbacks import ConstraintLoggerCallback
from sb3_tripleqa.cmdp import TabularCMDP
from sb3_tripleqa.envs import GridWorldEnv, MultiGridWorldEnv, TabularCMDPEnv
from sb3_tripleqa.evaluation import evaluate_constrained_policy, exact_policy_figures
from sb3_tripleqa.oracle import CMDPSolution, InfeasibleCostLimitError, solve_cmdp, solve_team_cmdp
from sb3_tripleqa.policies import MultiAgentTabularPolicy, TablesTooLargeError, TabularPolicy
from sb3_tripleqa.tripleqa import ConstraintViolationWarning, TripleQA
from sb3_tripleqa.version import __version__
from sb3_tripleqa.wrappers import (
    CostFunctionWrapper,
    JointSpaceTooLargeError,
    JointSpaceWrapper,
    PerAgentWrapper,
    SafetyGymnasiumAdapter,
)

__all__ = [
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
