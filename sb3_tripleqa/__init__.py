"""sb3-tripleqa: Triple-QA for long-run average reward and cost, as a Stable-Baselines3 plugin."""

from sb3_tripleqa.policies import MultiAgentTabularPolicy, TabularPolicy
from sb3_tripleqa.tripleqa import TripleQA
from sb3_tripleqa.version import __version__

__all__ = ["MultiAgentTabularPolicy", "TabularPolicy", "TripleQA", "__version__"]
