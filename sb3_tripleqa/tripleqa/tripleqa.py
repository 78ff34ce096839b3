"""
Triple-QA as a Stable-Baselines3 algorithm: the paper's schedule and rule (Algorithm 1) and where this departs from
it. The machinery every tabular learner here shares (settings, setup, signals, both loops, save and the safe load,
the figures and the logging) is :class:`sb3_tripleqa.common.tabular.TabularAlgorithm`; the hyperparameters are
declared in :mod:`sb3_tripleqa.tripleqa.hyperparameters`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from sb3_tripleqa.common import core, options
from sb3_tripleqa.common.hyperparameters import by_name
from sb3_tripleqa.common.options import LEGACY_SETTINGS, LOOPS, PAPER_SETTINGS, SCHEDULES
from sb3_tripleqa.common.tabular import (
    LIMIT_RELATIVE_TOLERANCE,
    LIMIT_TOLERANCE,
    ConstraintViolationWarning,
    TabularAlgorithm,
)
from sb3_tripleqa.common.validators import check_integer, check_real
from sb3_tripleqa.tripleqa.hyperparameters import DEFAULT_BONUS_SCALE, HYPERPARAMETERS, RULE_SETTINGS

if TYPE_CHECKING:
    from collections.abc import Sequence

    from stable_baselines3.common.type_aliases import GymEnv

    from sb3_tripleqa.common.policies import TabularPolicy

__all__ = [
    "LEGACY_SETTINGS",
    "LIMIT_RELATIVE_TOLERANCE",
    "LIMIT_TOLERANCE",
    "LOOPS",
    "PAPER_SETTINGS",
    "SCHEDULES",
    "ConstraintViolationWarning",
    "TripleQA",
]

#: With ``schedule="robust"`` the derived frame length is at least the tables' size over this: a frame end
#: touches every entry, so this bounds its cost per step (the joint extension's tables have S^N A^N entries).
SYNC_COST_PER_STEP = 8

#: The fewest frames that floor may leave in a run of K steps: the virtual queue moves only at frame ends, and a run of
#: 3 frames (the joint extension with 3 agents: 64M entries, frames of 8M steps in 25M) never prices its cost.
MIN_FRAMES = 100


def default_bonus_scale(total_steps: int, chi: float, entries: int, multi_agent: bool) -> float:
    """
    κ when ``bonus_scale`` is not given: :data:`~sb3_tripleqa.tripleqa.hyperparameters.DEFAULT_BONUS_SCALE` for the
    single-agent policy, cut in proportion when the run cannot give each (state, action) pair χ visits on average
    (``K < χ S A``): the bonus stays at its height for a pair's first χ visits (``b_τ`` falls only once τ passes χ),
    so on a table that large for K it would be optimism that never decays, spent on exploring to the end of the run
    (the joint extension's 10^4 × 16 pairs at K = 25M); 0 for the per-agent policy, whose fleets chose their
    exploration without a bonus.

    :param total_steps: K
    :param chi: χ of the schedule
    :param entries: S A, the table's entries (a hashed table's rows × A)
    :param multi_agent: whether the policy is the per-agent one
    :return: κ
    """
    if multi_agent:
        return 0.0
    return DEFAULT_BONUS_SCALE * min(1.0, total_steps / (chi * max(entries, 1)))


class TripleQA(TabularAlgorithm):
    """
    Triple-QA: model-free primal-dual Q-learning for infinite-horizon average-reward constrained MDPs.

    Paper: Wei, Liu and Ying, "A Provably-Efficient Model-Free Algorithm for Infinite-Horizon
    Average-Reward Constrained Markov Decision Processes", AAAI 2022 (Algorithm 1; Algorithm 2 of the
    supplement for ``frame_end="bonus"``). Code of the authors: https://github.com/honghaow/Triple-Q

    The task is continuing: the goal is the best long-run average reward whose long-run average cost
    per step stays at most ``cost_limit`` (an episodic budget B over a horizon T is ``B / T`` per step).
    The per-step cost is read from ``info[cost_key]`` (a float, or an array with one entry per
    constraint; a boolean is refused, not read as 0 or 1). Internally costs become utilities ``g = 1 - c`` in [0, 1], as in the paper.

    **Where this departs from the paper, and why** (defaults chosen on the ``"tune"`` part of the benchmark suite,
    :mod:`sb3_tripleqa.lab.suite`, with ``benchmarks/tune_robust.py``; the figures are on its held-out part):

    * the virtual queue reads the observed utilities (``queue_signal="observed"``) instead of the accepted
      estimates (1 - γ) Ĉ: the estimates are optimistic, and a queue that reads them settles while the actual
      cost stays above the limit (random CMDPs: 0.03-0.18 over the limit with the paper's signal);
    * the tightness adapts (``tightness="auto"``): each frame the queue also grows by ``Z · K^β / K``, which
      pays back over the run the charge η λ* that the queue must hold, so the running average cost ends at the
      limit whatever the Lagrange multiplier λ* is (a fixed ε does that for one λ* only);
    * the schedule (``schedule="robust"``) has more, shorter frames and a smaller η, so that Z/η can reach
      and follow a multiplier of order 1-10 within the run (with the paper's, Z/η moves by at most about
      K^(1/6) · (violation + ε) over the run), and a longer discount horizon;
    * a small exploration probability, so that actions abandoned early are tried again when Z changes what
      they are worth;
    * a small exploration bonus (κ = ``DEFAULT_BONUS_SCALE`` = 0.006 for the single-agent policy) in the reward
      target alone (``bonus_target="reward"``): the utility estimates stay unbiased, so exploring does not look
      cheap to the greedy choice or the queue. Without a bonus the learner never finds a reward tens of steps
      away (RiverSwim chains: 21% of the optimum at 5M and at 20M steps); the paper's bonus in both targets at
      κ = 0.0125 finds it but slows CliffWalking to 74% (``benchmarks/tune_exploration.py``). The per-agent
      policy has no bonus by default;
    * the tables are kept from frame to frame, and the accepted ones take the current estimates at a frame end
      (``frame_end="sync"``), instead of Algorithm 1's reset;
    * the policy handed back (:meth:`~sb3_tripleqa.common.policies.TabularPolicy.action_probabilities`,
      ``predict(deterministic=False)``) is the frequency of the actions taken, whose long-run figures are the
      running averages the queue keeps; the paper's greedy policy at the final Z is its mode.

    ``schedule="paper"``, ``queue_signal="estimate"``, a float ``tightness``, ``exploration=0``, a
    ``bonus_scale`` > 0 with ``bonus_target="both"`` and ``frame_end="reset"`` (or ``"bonus"``) give back Algorithm 1 (or 2);
    ``**PAPER_SETTINGS`` gives the paper's virtual queue and schedule with ``frame_end="sync"`` (release 0.1's defaults).

    The schedule is derived from K, the number of steps of the first ``learn()``, unless given
    (:data:`SCHEDULES`): ``"robust"``: H = K^(1/4) (discount ``γ = 1 - 1/H``), η = K^(1/10), χ = K^(1/3),
    frame length K^0.45 (at least ``S·A / 8`` for the tables' size, so that the frame ends cost at most 8
    updates per step, but that floor is at most K / 100, so that it leaves the virtual queue at least 100 frames:
    ``SYNC_COST_PER_STEP``, ``MIN_FRAMES``), initial value K^(1/6); ``"paper"``: H = η = K^(1/6), χ = K^(1/3),
    frame length K^(2/3), initial value H; ι = 8 log(√2 K) in both. Learning rate ``α_τ = (χ+1)/(χ+τ)``, bonus
    ``b_τ = κ √((χ+1) ι / (χ+τ))`` after the τ-th visit of (s, a) (in a frame, for the frame ends that
    reset the counts).

    :param policy: The policy model (``"TabularPolicy"`` or ``"MultiAgentTabularPolicy"``)
    :param env: The environment (Discrete spaces; MultiDiscrete with one entry per agent for the
        per-agent policy), or its registered id
    """

    if TYPE_CHECKING:  # the constructor as type checkers read it, generated from the declarations (tests check it)

        def __init__(
            self,
            policy: str | type[TabularPolicy],
            env: GymEnv | str | None,
            cost_limit: float | Sequence[float] | np.ndarray | None = None,
            total_steps: int | None = None,
            horizon: float | None = None,
            eta: float | None = None,
            chi: float | None = None,
            iota: float | None = None,
            frame_length: int | None = None,
            initial_value: float | None = None,
            bonus_scale: float | None = None,
            bonus_target: str = "reward",
            tightness: float | str = "auto",
            exploration: float = 0.01,
            queue_signal: str = "observed",
            schedule: str = "robust",
            frame_end: str = "sync",
            frame_bonus: float = 0.25,
            acceptance: str = "combined",
            credit: str = "local",
            reward_bounds: Sequence[float] = (0.0, 1.0),
            cost_bounds: Sequence[float] | Sequence[Sequence[float]] = (0.0, 1.0),
            cost_key: str = "cost",
            loop: str = "auto",
            safety_margin: float = 0.0,
            agent_cost_limit: float | Sequence[float] | Sequence[Sequence[float]] | np.ndarray | None = None,
            policy_kwargs: dict[str, Any] | None = None,
            stats_window_size: int = 100,
            tensorboard_log: str | None = None,
            verbose: int = 0,
            seed: int | None = None,
            device: str = "cpu",
            monitor_wrapper: bool = False,
            _init_setup_model: bool = True,
        ) -> None: ...

    hyperparameters = HYPERPARAMETERS
    # Its settings as the checks leave them (the declarations give their values, ``None``: from the schedule).
    total_steps: int | None
    horizon: float | None
    chi: float | None
    iota: float | None
    frame_length: int | None
    initial_value: float | None
    bonus_scale: float | None
    bonus_target: str
    tightness: float | str
    exploration: float
    queue_signal: str
    frame_end: str
    frame_bonus: float
    acceptance: str
    credit: str
    legacy_settings = LEGACY_SETTINGS
    #: Fields of files of earlier versions that this one reads into others (``_schedule_used``: ``_fixed_schedule``).
    legacy_fields = ("_schedule_used",)

    #: The schedule's real-valued parameters (``None``: derived from K by the first ``learn()``); their ranges are their
    #: declarations' checks.
    _SCHEDULE_NAMES: ClassVar[tuple[str, ...]] = ("horizon", "eta", "chi", "iota")

    def _check_own_settings(self, values: dict[str, Any]) -> dict[str, Any]:
        """
        The tightness (a number, ``"auto"`` or ``"theory"``), ``bonus_scale=None`` only before the first ``learn()``
        (which derives it), and a fixed schedule's completeness.
        """
        if isinstance(self.tightness, str):
            if self.tightness not in ("auto", "theory"):
                raise ValueError(f"tightness must be a finite float, 'auto' or 'theory', got {self.tightness!r}")
            if self.tightness == "theory" and self.schedule_fixed:
                raise ValueError(
                    "tightness='theory' is derived from K by the first learn(), which has run: give a number "
                    "(or 'auto' on a model whose first learn() used it)"
                )
            tightness: float | str = self.tightness
        else:
            tightness = check_real(
                self.tightness,
                "tightness",
                ">= 0 (a negative ε loosens the limit: raise cost_limit instead)",
                lambda x: x >= 0,
            )
        if self.bonus_scale is None and self.schedule_fixed:
            raise ValueError(
                "bonus_scale=None is derived from K by the first learn(), which has run: give a number (κ >= 0; "
                f"the default for this model's K and table is {self._default_bonus_scale():g})"
            )
        if self.schedule_fixed:
            names = ("total_steps", "frame_length", *self._SCHEDULE_NAMES)
            missing = [name for name in names if values[name] is None]
            if missing:
                raise ValueError(f"the schedule is marked as fixed, but {', '.join(missing)} is not set")
        return {"tightness": tightness}

    def _default_bonus_scale(self, k: int | None = None, chi: float | None = None) -> float:
        """
        κ of :func:`default_bonus_scale` for this model's policy and table (a hashed table's rows × A).

        :param k: K (``None``: the fixed schedule's)
        :param chi: χ (``None``: the fixed schedule's)
        :return: κ
        """
        k = self.total_steps if k is None else k
        chi = self.chi if chi is None else chi
        assert k is not None and chi is not None  # (a fixed schedule has both)
        return default_bonus_scale(k, chi, self._table_entries(), self.policy.multi_agent)

    def _table_entries(self) -> int:
        """The entries of the reward tables, ``Σ_i rows_i × A_i`` (a hashed table's rows), which a frame end touches."""
        return int(np.sum(self.policy.agent_rows * self.policy.n_actions))

    def _fix_schedule(self, total_steps: int) -> None:
        """
        The schedule of K steps (``total_steps``, else the first ``learn()``'s): H, η, χ, ι, the frame length, the
        initial value and the theory's tightness, each unless given; then the tables are reset to the initial value.

        :param total_steps: the steps of the first ``learn()``
        """
        k = self.total_steps if self.total_steps is not None else check_integer(total_steps, "total_steps")
        powers = SCHEDULES[self.schedule]
        derived = {name: k ** float(powers[name] or 0.0) for name in ("horizon", "eta", "chi")}
        derived["iota"] = 8.0 * math.log(math.sqrt(2.0) * k)
        schedule: dict[str, Any] = {}
        declared = by_name(HYPERPARAMETERS)
        for name in self._SCHEDULE_NAMES:
            given = getattr(self, name)
            try:
                schedule[name] = declared[name].checked(derived[name] if given is None else given)
            except ValueError as error:
                hint = "" if given is not None else f" (derived from K = {k} steps): use more steps or set {name}"
                raise ValueError(f"{error}{hint}") from None
        if self.frame_length is not None:
            frame_length = self.frame_length
        else:
            frame_length = max(1, round(k ** float(powers["frame_length"] or 0.0)))
            if self.schedule == "robust":  # a frame end touches every table entry: bound its cost per step
                floor = min(math.ceil(self._table_entries() / SYNC_COST_PER_STEP), max(1, k // MIN_FRAMES))
                frame_length = max(frame_length, floor)
        schedule["frame_length"] = check_integer(frame_length, "frame_length")
        if self.bonus_scale is None:
            self.bonus_scale = self._default_bonus_scale(k, schedule["chi"])
        if self.tightness == "theory":
            size = float(np.sum(self.policy.n_states * self.policy.n_actions))
            schedule["tightness"] = 9.0 * self.bonus_scale * math.sqrt(size * schedule["iota"]) / k ** (1 / 6)
        self.total_steps = k
        for name, value in schedule.items():
            setattr(self, name, value)
        initial_power = powers["initial_value"]
        if self.initial_value is None and initial_power is not None:
            self.initial_value = float(k**initial_power)
        self.schedule_fixed = True
        fixed = self.rule()
        self._fixed_schedule = self._first_learn_record(fixed)
        self._rule = fixed
        self.policy.eta.fill_(fixed.eta)
        self.policy.reset_tables(fixed.initial_value)

    def rule(self) -> core.Rule:
        """
        The rule the next ``learn()`` runs: the schedule and the options of the model's settings, typed
        (:class:`sb3_tripleqa.common.core.Rule`). Only once the first ``learn()`` has fixed the schedule.

        :raises RuntimeError: before the first ``learn()``
        """
        if not self.schedule_fixed:
            raise RuntimeError("the rule is fixed by the first learn(): its schedule is derived from its steps")
        self._check_settings()  # a setting changed on the model gets its clear error here too
        auto = self.tightness == "auto"
        return core.make_rule(
            **{name: getattr(self, name) for name in RULE_SETTINGS},
            rho=self.rho,
            agent_rho=self.agent_rho,
            tightness=0.0 if auto else float(self.tightness),
            payback_steps=(self.total_steps or 0) if auto else 0,
        )

    def _record_allows(self, key: str, fixed: Any, now: Any) -> bool:
        """The payback of the adaptive tightness may start or stop (0: a fixed ε), but not change its length."""
        return now == fixed or (key == "payback_steps" and 0 in (fixed, now))


def __getattr__(name: str) -> Any:
    return options.renamed_attribute(__name__, name, globals())
