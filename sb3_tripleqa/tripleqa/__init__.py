from sb3_tripleqa.common.policies import MultiAgentTabularPolicy, TabularPolicy
from sb3_tripleqa.tripleqa.tripleqa import (
    DEFAULTS_0_1,
    LEGACY_SETTINGS,
    LOOPS,
    SCHEDULES,
    ConstraintViolationWarning,
    TripleQA,
)

__all__ = [
    "DEFAULTS_0_1",
    "LEGACY_SETTINGS",
    "LOOPS",
    "SCHEDULES",
    "ConstraintViolationWarning",
    "MultiAgentTabularPolicy",
    "TabularPolicy",
    "TripleQA",
]
