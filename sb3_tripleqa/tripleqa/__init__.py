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


def __getattr__(name: str):
    # the public names of the module sb3_tripleqa.tripleqa before it became this package (release 0.1's import paths)
    from sb3_tripleqa.tripleqa import tripleqa as module

    if name.startswith("__") or not hasattr(module, name):
        raise AttributeError(f"module 'sb3_tripleqa.tripleqa' has no attribute {name!r}")
    return getattr(module, name)
