"""
Triple-QA's hyperparameters, each declared once (:class:`sb3_tripleqa.common.hyperparameters.Hyperparameter`): the
constructor of :class:`sb3_tripleqa.TripleQA` takes them in this order, checks them with these checks and documents
them with these texts; ``load(path, name=value)`` may change the ``changeable`` ones; the command line's ``train``
has an option for each with a ``cli`` text.

To add one: declare it here (the check of its range, its default, its text, ``record=`` if the first ``learn()``
fixes it), then read it where the algorithm uses it (a field of :class:`sb3_tripleqa.common.core.Rule` when the
compiled rule reads it: add its name to :data:`RULE_SETTINGS`).

Plain Python: the command line reads this module without importing torch.
"""

from __future__ import annotations

from typing import Any

from sb3_tripleqa.common import options
from sb3_tripleqa.common.hyperparameters import (
    AGENT_COST_LIMIT,
    COST_BOUNDS,
    COST_KEY,
    COST_LIMIT,
    LOOP,
    REWARD_BOUNDS,
    Hyperparameter,
    defaults,
    integer,
    one_of,
    real,
)

#: The settings that are fields of :class:`sb3_tripleqa.common.core.Rule` under their own names (the rule also reads
#: ρ, and the tightness and its payback from ``tightness``).
RULE_SETTINGS = (
    "horizon",
    "chi",
    "iota",
    "eta",
    "frame_length",
    "bonus_scale",
    "bonus_target",
    "exploration",
    "frame_bonus",
    "initial_value",
    "acceptance",
    "frame_end",
    "credit",
    "queue_signal",
    "reward_bounds",
    "cost_bounds",
)

_SCHEDULE = "``None``: from the schedule"

#: The ``safety_margin`` for strict safety, as a share of the cost range (``cost_bounds``; times the number of agents
#: for a team limit): with ``safety_margin=STRICT_SAFETY_MARGIN * (high - low)`` every seed of the benchmark suite's
#: 21 tune and 20 held-out cases (the grid world among them) ended with its running cost at or under the limit
#: itself, and so did the policy handed back except on the RiverSwim chains (up to +0.032: that policy's stationary
#: figures hang on the rare middle states' action frequencies), at 0.9-1% of the reward on average and up to 3-4%
#: (Taxi, CliffWalking; 10% on RiverSwim b) (5 seeds × 5M steps; chosen on the tune part, ``benchmarks/strict_safety.py``).
#: Not the default: the default aims at the limit itself and ends within the package's tolerance (+0.005).
STRICT_SAFETY_MARGIN = 0.002

#: κ of the single-agent policy when ``bonus_scale`` is not given, with the bonus in the reward target alone
#: (``bonus_target="reward"``): chosen on the tune part of the benchmark suite with its hard-exploration families
#: (RiverSwim chains, a larger FrozenLake, a deterministic maze), ``benchmarks/tune_exploration.py``. Without it the
#: learner never finds a reward tens of steps away (RiverSwim: 21% of the optimum at 5M steps and at 20M). The
#: per-agent policy keeps κ = 0: the fleet studies chose their exploration without a bonus.
DEFAULT_BONUS_SCALE = 0.006

HYPERPARAMETERS: tuple[Hyperparameter, ...] = (
    COST_LIMIT,
    Hyperparameter(
        "total_steps",
        None,
        "int | None",
        "K of the schedule; ``None``: ``total_timesteps`` of the first ``learn()``. Give the whole run's steps when "
        "learning in chunks (``learn(k, reset_num_timesteps=False)`` repeated) or after a short first ``learn()``: "
        "the schedule (frame length, η, H) is made for K",
        check=integer(),
        record="payback_steps",
    ),
    Hyperparameter(
        "horizon", None, "float | None", f"H; {_SCHEDULE}", check=real("> 1 (γ = 1 - 1/H)", lambda x: x > 1)
    ),
    Hyperparameter(
        "eta",
        None,
        "float | None",
        f"η; {_SCHEDULE} (Z/η estimates the Lagrange multiplier)",
        check=real("> 0", lambda x: x > 0),
    ),
    Hyperparameter("chi", None, "float | None", "χ; ``None``: ``K^(1/3)``", check=real("> -1", lambda x: x > -1)),
    Hyperparameter("iota", None, "float | None", "ι; ``None``: ``8 log(√2 K)``", check=real(">= 0", lambda x: x >= 0)),
    Hyperparameter(
        "frame_length",
        None,
        "int | None",
        f"K^β, steps between two virtual-queue updates; {_SCHEDULE}",
        check=integer(),
        record="frame_length",
    ),
    Hyperparameter(
        "initial_value",
        None,
        "float | None",
        "the optimistic initial value of every table, and the value frame resets restore; ``None``: from the "
        "schedule (the paper's H: an upper bound of every value when the signals are on [0, 1]; a large one is slow "
        "to unlearn on large tables, e.g. Taxi's 3,000 pairs)",
        check=real(),
        record="initial_value",
    ),
    Hyperparameter(
        "bonus_scale",
        None,
        "float | None",
        "κ, the scale of the exploration bonus b_τ (the paper's span bound); ``None``: ``DEFAULT_BONUS_SCALE`` "
        "(0.006) for the single-agent policy, times ``K / (χ S A)`` when the run is too short to give each pair χ "
        "visits, and 0 for the per-agent one (:func:`~sb3_tripleqa.tripleqa.tripleqa.default_bonus_scale`)",
        check=real(">= 0", lambda x: x >= 0),
        cli="κ, the scale of the exploration bonus (default: 0.006 with one agent, cut on tables too large for the run, e.g. --method joint; 0 with --method ctde)",
    ),
    Hyperparameter(
        "bonus_target",
        "reward",
        "str",
        'where the bonus goes: ``"reward"``, into the reward target alone, so that the utility estimates stay '
        'unbiased and exploring does not look cheap (not in the paper), or ``"both"``, into the reward and every '
        "utility target (Algorithm 1)",
        **one_of(options.BONUS_TARGETS, cli="where the exploration bonus goes: reward or both (the paper's)"),
    ),
    Hyperparameter(
        "tightness",
        "auto",
        "float | str",
        "ε of the virtual-queue update ``Z ← max(0, Z + ρ + ε − C̄/K^β)``, in units of the normalized cost; "
        '``"auto"``: ``ε = Z · K^β / K`` over the first K steps, 0 after (see above and '
        ':func:`sb3_tripleqa.common.core.update_virtual_queue`); ``"theory"``: the paper\'s ``9κ√(SAι)/K^(1/6)`` '
        "(far too large at practical K; 0 with κ = 0)",
        cli="ε: a number, 'auto' (adaptive) or 'theory' (the paper's)",
    ),
    Hyperparameter(
        "exploration",
        0.01,
        "float",
        "probability of a uniformly random action at each step (not in the paper). With ``bonus_scale=0`` (the "
        "per-agent policy's default) it is the only way actions abandoned early are tried again: ``exploration=0`` then breaks "
        "the limit on most CMDPs. Near the least achievable cost (a limit a few thousandths above it) do not lower it: "
        "the estimates go stale and the cost ends further over the limit (worst of 5 seeds +0.0165 at 0.002 against "
        "+0.0059 at 0.01 on garnet-ergodic-a 0.005 above its least cost, 5M steps); a smaller η (``eta=1``) helps: 6 of "
        "8 such cases end within the tolerance, against 4 with the defaults and 3 at 0.002 "
        "(``benchmarks/near_least_cost.py``)",
        check=real("in [0, 1] (a probability)", lambda x: 0 <= x <= 1),
        cli="probability of a uniformly random action at each step",
    ),
    Hyperparameter(
        "queue_signal",
        "observed",
        "str",
        'what the virtual queue reads at a frame end: ``"observed"``, the frame\'s observed utilities, or '
        '``"estimate"``, the accepted estimates (1 - γ) Ĉ(s_k, a_k) (Algorithm 1, line 13)',
        **one_of(options.QUEUE_SIGNALS, cli="what the virtual queue reads (the paper's: estimate)"),
    ),
    Hyperparameter(
        "schedule",
        "robust",
        "str",
        '``"robust"`` or ``"paper"``, the rules deriving H, η, χ, the frame length and the initial value from K '
        "(:data:`~sb3_tripleqa.common.options.SCHEDULES`); a value given explicitly wins",
        **one_of(options.SCHEDULES, record="schedule", cli="how H, η, the frame length and the initial value follow K"),
    ),
    Hyperparameter(
        "frame_end",
        "sync",
        "str",
        'what happens to the tables at a frame end: ``"reset"`` (Algorithm 1: back to H), ``"bonus"`` '
        '(Algorithm 2: add ``frame_bonus·H/η`` to Q̂ and Q, reset only entries above H) or ``"none"`` (keep '
        'learning; only Z is updated; not in the paper) or ``"sync"`` (keep learning, and the accepted tables take '
        "the current estimates, Q̂ ← Q and Ĉ ← C; not in the paper). Without any refresh the accepted Ĉ can only "
        'decrease, and on long runs it locks onto stale values that keep Z wrong; ``"sync"`` learns best and is '
        "the default (``sb3-tripleqa reproduce options`` compares them all)",
        **one_of(options.FRAME_END_MODES, cli="what a frame's end does"),
    ),
    Hyperparameter(
        "frame_bonus",
        0.25,
        "float",
        'the multiple of H/η added at a frame end with ``frame_end="bonus"`` (4 in the paper)',
        check=real(">= 0", lambda x: x >= 0),
        cli="the multiple of H/η added at a frame end with --frame-end bonus",
    ),
    Hyperparameter(
        "acceptance",
        "combined",
        "str",
        '``"combined"``: accept a new estimate when Q + (Z/η)C ≤ Q̂ + (Z/η)Ĉ (the rule of the proof, Lemma 4); '
        '``"both"``: only when Q ≤ Q̂ and C ≤ Ĉ (the rule printed in Algorithm 1, which locks Ĉ onto low samples '
        "and barely learns on the grid world)",
        **one_of(
            options.ACCEPTANCE_RULES,
            cli="when a new estimate is accepted: combined (the proof's rule) or both (Algorithm 1's)",
        ),
    ),
    Hyperparameter(
        "credit",
        "local",
        "str",
        'per-agent policy only: ``"local"`` (each agent learns from its own reward and cost) or ``"team"`` (each '
        "agent learns from the team's mean reward and cost)",
        **one_of(options.CREDIT_MODES),
    ),
    REWARD_BOUNDS,
    COST_BOUNDS,
    COST_KEY,
    LOOP,
    Hyperparameter(
        "safety_margin",
        0.0,
        "float",
        "how far under ``cost_limit`` the learner aims the long-run average cost, in the cost's units (per team with "
        "several agents): the virtual queue prices the cost against ``cost_limit - safety_margin``, so that a run "
        "whose cost ends near its aim ends under the limit itself (strict safety, at some reward). The limit kept, "
        "warned about and reported stays ``cost_limit``. 0: aim at the limit (about half of the seeds then end a hair "
        "over it, within the package's tolerance); ``STRICT_SAFETY_MARGIN`` × the costs' range (0.002 on [0, 1]) ended every "
        "seed of the benchmark suite at or under the limit",
        check=real(">= 0 (at most cost_limit's distance from the least cost)", lambda x: x >= 0),
        cli="aim the long-run average cost this far under the limit (strict safety; with --agents, in the team's units)",
    ),
    AGENT_COST_LIMIT,
)


def learner_default(name: str) -> Any:
    """
    The default of one of :class:`sb3_tripleqa.TripleQA`'s hyperparameters, from its declaration (the command line's
    help texts read it without importing torch).

    :param name: the hyperparameter's name
    :return: its default
    :raises KeyError: for an unknown name
    """
    return defaults(HYPERPARAMETERS)[name]
