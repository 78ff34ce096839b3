"""Optimistic Q-learning (Wei et al., ICML 2020): the Triple-QA paper's unconstrained baseline."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from sb3_tripleqa.common.hyperparameters import by_name, replaced
from sb3_tripleqa.tripleqa.tripleqa import TripleQA

if TYPE_CHECKING:
    from collections.abc import Sequence

    from stable_baselines3.common.type_aliases import GymEnv

    from sb3_tripleqa.common.policies import TabularPolicy


class OptimisticQ(TripleQA):
    """
    Optimistic Q-learning: model-free Q-learning for infinite-horizon average-reward MDPs, through a discounted
    problem with an optimistic update. It maximizes the long-run average reward and ignores any cost: the
    unconstrained baseline of the Triple-QA paper (Fig. 2: 0.154 reward at cost 0.328 on its grid world).

    Paper: Wei, Jahromi, Luo, Sharma and Jain, "Model-free Reinforcement Learning in Infinite-horizon Average-reward
    Markov Decision Processes", ICML 2020 (Algorithm 1), https://arxiv.org/abs/1910.07072

    It is Triple-QA's rule (:mod:`sb3_tripleqa.common.core`) with the virtual queue off (Z = 0): the greedy choice
    reads Q̂ alone, ``V̂(s) = max_a Q̂(s, a)``, and a new estimate is accepted when it is lower,
    ``Q̂(s, a) ← min(Q̂(s, a), Q(s, a))``; the tables are never reset. As in the paper, the update is
    ``Q(s, a) ← (1 − α_τ) Q(s, a) + α_τ [r + γ V̂(s') + b_τ]`` with ``γ = 1 − 1/H``. It shares Triple-QA's schedule and
    its departures from the paper, chosen by experiment (see :class:`sb3_tripleqa.TripleQA`): H = K^(1/4),
    ``α_τ = (χ+1)/(χ+τ)`` with χ = K^(1/3), a small bonus (κ = 0.006 for the single-agent policy, none per agent)
    and a small exploration probability. ``chi=horizon`` and a ``bonus_scale`` of 4 sp(v*) (the paper's
    ``b_τ = 4 sp(v*) √(H ι / τ)``) give the paper's Algorithm 1.

    A cost in ``info[cost_key]`` is not needed; when present, it is measured (``constraint_figures()``,
    ``rollout/avg_cost``) but not learned from, and its cost limit is never reached: the model's ``cost_limit`` is
    the highest cost. Either every step carries the cost or none does (then the measured cost is 0): the first step
    learned decides, and a later step that differs is refused with a ``ValueError`` (nothing is learned from it),
    because the measured average would count the steps without a cost as costing 0. A boolean cost is refused as it
    is by :class:`sb3_tripleqa.TripleQA`.

    :param policy: The policy model (``"TabularPolicy"`` or ``"MultiAgentTabularPolicy"``, independent learners)
    :param env: The environment (Discrete spaces), or its registered id
    """

    if TYPE_CHECKING:  # the constructor as type checkers read it, generated from the declarations (tests check it)

        def __init__(
            self,
            policy: str | type[TabularPolicy],
            env: GymEnv | str | None,
            total_steps: int | None = None,
            horizon: float | None = None,
            chi: float | None = None,
            iota: float | None = None,
            initial_value: float | None = None,
            bonus_scale: float | None = None,
            exploration: float = 0.01,
            schedule: str = "robust",
            credit: str = "local",
            reward_bounds: Sequence[float] = (0.0, 1.0),
            cost_bounds: Sequence[float] | Sequence[Sequence[float]] = (0.0, 1.0),
            cost_key: str = "cost",
            loop: str = "auto",
            policy_kwargs: dict[str, Any] | None = None,
            stats_window_size: int = 100,
            tensorboard_log: str | None = None,
            verbose: int = 0,
            seed: int | None = None,
            device: str = "cpu",
            monitor_wrapper: bool = False,
            _init_setup_model: bool = True,
        ) -> None: ...

    requires_cost = False
    #: Triple-QA's hyperparameters less those that make the rule constrained, which Optimistic Q-learning fixes.
    hyperparameters = replaced(
        TripleQA.hyperparameters,
        drop=(
            "cost_limit",
            "eta",
            "frame_length",
            "tightness",
            "queue_signal",
            "frame_end",
            "frame_bonus",
            "acceptance",
            "safety_margin",
            "agent_cost_limit",
            "bonus_target",
        ),
        cost_bounds={"doc": "(low, high) of the per-step cost, for measuring it"},
        cost_key={"doc": "the ``info`` key of the per-step cost, when the environment has one"},
    )
    fixed_settings = {
        "cost_limit": None,  # the highest cost (_env_cost_limit): never binding
        "eta": None,
        "frame_length": None,
        "tightness": 0.0,
        "queue_signal": "off",
        "frame_end": "none",
        "frame_bonus": by_name(TripleQA.hyperparameters)["frame_bonus"].default,
        "acceptance": "combined",
        "safety_margin": 0.0,
        "agent_cost_limit": None,
        "bonus_target": "reward",  # no utility is learned from: where the bonus goes makes no difference
    }

    def _env_cost_limit(self) -> Any:
        """
        The highest (team) cost of each constraint: a limit that never binds (the algorithm ignores the cost). The
        constraints are the env's (as many as the limits it states) or, where it states none, ``cost_bounds``' pairs.
        """
        highs = np.asarray(self.cost_bounds, dtype=np.float64).reshape(-1, 2)[:, 1]
        try:
            stated = np.atleast_1d(np.asarray(super()._env_cost_limit(), dtype=np.float64))
        except (ValueError, TypeError):
            stated = highs
        if len(highs) == 1:
            highs = np.full(len(stated), highs[0])
        return self.team_size * highs

    def _check_loaded(self, source: str) -> None:
        """As :meth:`TripleQA._check_loaded`, and refuse a file whose rule is not Optimistic Q-learning's."""
        super()._check_loaded(source)
        fixed = {"queue_signal": "off", "frame_end": "none", "acceptance": "combined"}
        wrong = {name: getattr(self, name, None) for name, value in fixed.items() if getattr(self, name, None) != value}
        if wrong:
            raise ValueError(
                f"{source} is not an OptimisticQ file (its rule has {wrong}, OptimisticQ's {fixed}): it was saved by "
                "another algorithm (TripleQA?); load it with that class, e.g. TripleQA.load"
            )

    def limit_breaches(self) -> list[str]:
        """Empty: an unconstrained learner has no limit to break (``constraint_figures()`` has its cost)."""
        return []
