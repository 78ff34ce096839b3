from sb3_tripleqa.common.policies import MultiAgentTabularPolicy, TabularPolicy
from sb3_tripleqa.optimistic_q.optimistic_q import OptimisticQ

__all__ = ["MultiAgentTabularPolicy", "OptimisticQ", "TabularPolicy"]
