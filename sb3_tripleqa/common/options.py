"""
The learner's named options, in plain Python (no numpy, numba or torch), so that the command line can build its
parser from them without importing the learner: the registries of the update rule's options and their integer codes
(:mod:`sb3_tripleqa.common.core` compiles the codes in and re-exports every name here), the schedules, the loops,
and the paper's settings (the hyperparameters themselves are declared in
:mod:`sb3_tripleqa.tripleqa.hyperparameters`).

The codes are compiled into the numba code of :mod:`~sb3_tripleqa.common.core` and of the compiled loop; this file is
one of the loop's sources (:data:`sb3_tripleqa.common.compiled._LOOP_SOURCES`), so an edit of it compiles the loop
afresh.
"""

from __future__ import annotations

import sys
import warnings
from typing import Any

#: Step counts (``total_timesteps``, ``total_steps``, ``frame_length``) stay below 2**53, the range in which
#: float64 (the sums of the figures, the frame lengths of files saved with a hyperparameter vector) counts every
#: step exactly.
MAX_STEPS = 2**53

#: Acceptance rules. ``ACCEPT_COMBINED``: accept when Q + (Z/η)·C ≤ Q̂ + (Z/η)·Ĉ (the rule used in the
#: proof, Lemma 4). ``ACCEPT_BOTH``: accept only when Q ≤ Q̂ and C ≤ Ĉ (the rule printed in Algorithm 1).
ACCEPT_COMBINED = 0
ACCEPT_BOTH = 1
ACCEPTANCE_RULES = {"combined": ACCEPT_COMBINED, "both": ACCEPT_BOTH}

#: Frame-end treatments. ``FRAME_RESET``: Algorithm 1, every table back to H. ``FRAME_BONUS``:
#: Algorithm 2 of the supplement, add ``frame_bonus * H / η`` to Q̂ and Q and reset only the entries
#: that exceed H. ``FRAME_NONE``: only the virtual queue is updated (not in the paper). ``FRAME_SYNC``: the
#: accepted tables take the current estimates, Q̂ ← Q and Ĉ ← C, and V̂, Ŵ follow the combined-greedy action
#: at the new Z (not in the paper: it refreshes stale accepted values without discarding what was learned).
FRAME_RESET = 0
FRAME_BONUS = 1
FRAME_NONE = 2
FRAME_SYNC = 3
FRAME_END_MODES = {"reset": FRAME_RESET, "bonus": FRAME_BONUS, "none": FRAME_NONE, "sync": FRAME_SYNC}

#: What the virtual queue reads at a frame end. ``QUEUE_ESTIMATE``: C̄ accumulates the accepted estimate
#: (1 - γ) Ĉ(s_k, a_k) (Algorithm 1, line 13). ``QUEUE_OBSERVED``: C̄ accumulates the observed utilities g_k, so
#: that Z is the frame-by-frame record of the actual cost against the limit (not in the paper: the estimate is
#: optimistic, biased by the bonus and the discount, and a queue that reads it can settle while the actual cost
#: stays above the limit).
#: ``QUEUE_OFF``: the queue reads nothing and Z stays 0, so that the rule ignores the constraint: with the combined
#: acceptance and no frame-end treatment this is Optimistic Q-learning (Wei et al., ICML 2020), the paper's
#: unconstrained baseline (:class:`sb3_tripleqa.OptimisticQ`).
QUEUE_ESTIMATE = 0
QUEUE_OBSERVED = 1
QUEUE_OFF = 2
QUEUE_SIGNALS = {"estimate": QUEUE_ESTIMATE, "observed": QUEUE_OBSERVED, "off": QUEUE_OFF}

#: Update rules: which update :func:`sb3_tripleqa.common.core.process_transitions` applies to each transition (the
#: drivers, the frames, the virtual queue and the action choice are the same for all). ``RULE_TRIPLE_Q``: Triple-QA's
#: optimistic discounted update with its acceptance (Algorithm 1; :func:`~sb3_tripleqa.common.core.update_transition`).
#: ``RULE_DIFFERENTIAL``: differential Q-learning (Wan, Naik and Sutton, ICML 2021), undiscounted, with the estimate
#: R̄ of the average reward updated by the same TD error, ``R̄ ← R̄ + η α δ``. ``RULE_RVI``: RVI Q-learning
#: (Abounadi, Bertsekas and Borkar, 2001) with the reference function ``f(Q) = Q(s_ref, a_ref)``. Both of the latter
#: learn one table for the reward and one per constraint for the utility, each by its own TD error, and bootstrap
#: from the combined-greedy action at the current Z (:func:`~sb3_tripleqa.common.core.update_average_reward`).
RULE_TRIPLE_Q = 0
RULE_DIFFERENTIAL = 1
RULE_RVI = 2
UPDATE_RULES = {"triple-q": RULE_TRIPLE_Q, "differential": RULE_DIFFERENTIAL, "rvi": RULE_RVI}

#: Credit settings of the per-agent learner: each agent learns from its own signals, or from the
#: team's mean.
CREDIT_LOCAL = 0
CREDIT_TEAM = 1
CREDIT_MODES = {"local": CREDIT_LOCAL, "team": CREDIT_TEAM}

#: The paper's virtual queue and schedule (Algorithm 1: the queue reads the accepted estimates, H = η = K^(1/6),
#: K^β = K^(2/3)), with ``frame_end="sync"``, κ = 0.0125, ε = 0.04 and no exploration: release 0.1's defaults (chosen
#: on the grid world alone). ``TripleQA(..., **PAPER_SETTINGS)`` runs as release 0.1 did.
PAPER_SETTINGS = {
    "schedule": "paper",
    "queue_signal": "estimate",
    "exploration": 0.0,
    "bonus_scale": 0.0125,
    "bonus_target": "both",
    "tightness": 0.04,
    "frame_end": "sync",
}

#: Names that were renamed, and their new names: read through the module's ``__getattr__``, with a warning.
RENAMED = {"DEFAULTS_0_1": "PAPER_SETTINGS"}

#: The settings that files saved before they existed ran with (release 0.1: the paper's virtual queue and
#: schedule); ``load`` gives them to such a file, which then learns on as it did.
LEGACY_SETTINGS = {"queue_signal": "estimate", "schedule": "paper", "bonus_target": "both"}

#: Where the exploration bonus b_τ goes. ``BONUS_BOTH``: Algorithm 1, into the reward and every utility target.
#: ``BONUS_REWARD``: into the reward target alone, so the utility estimates (and the costs the greedy choice prices)
#: stay unbiased and exploring does not look cheap (not in the paper).
BONUS_BOTH = 0
BONUS_REWARD = 1
BONUS_TARGETS = {"both": BONUS_BOTH, "reward": BONUS_REWARD}

#: Schedules: the exponents of K in H (horizon), η, χ, the frame length K^β and the initial value of the tables
#: (``None``: H); ι = 8 log(√2 K) in both. ``"paper"``: Algorithm 1's H = η = K^(1/6), χ = K^(1/3),
#: K^β = K^(2/3). ``"robust"`` (not in the paper): more, shorter frames (K^0.45, about 1,000 steps at K = 5M)
#: and a smaller η (K^(1/10)), so that Z/η can reach and follow a Lagrange multiplier of order 1-10 within the
#: run; a longer horizon (K^(1/4)), so that the discounted values see a reward tens of steps away
#: (γ = 1 - 1/K^(1/6) ≈ 0.92 at K = 5M sees about 12 steps); the paper's H as the initial value. Chosen on
#: the tune split of the benchmark suite (``benchmarks/tune_robust.py``).
SCHEDULES: dict[str, dict[str, float | None]] = {
    "paper": {"horizon": 1 / 6, "eta": 1 / 6, "chi": 1 / 3, "frame_length": 2 / 3, "initial_value": None},
    "robust": {"horizon": 1 / 4, "eta": 1 / 10, "chi": 1 / 3, "frame_length": 0.45, "initial_value": 1 / 6},
}

#: Learning loops of ``TripleQA(loop=...)``: ``"auto"`` (the compiled loop where it can run, else the per-step
#: one), ``"compiled"`` (it or an error saying why not), ``"per-step"`` (always the per-step loop).
LOOPS: dict[str, str] = {
    "auto": "the compiled loop where the env and the callbacks allow it, else the per-step one",
    "compiled": "the compiled loop, or an error saying why not",
    "per-step": "the per-step loop over a VecEnv",
}


def renamed_attribute(module: str, name: str, namespace: dict[str, Any]) -> Any:
    """
    A module's ``__getattr__`` for the names of :data:`RENAMED`: the value of the new name, with a
    ``DeprecationWarning`` that names it.

    :param module: the module's name, for the messages
    :param name: the name read
    :param namespace: the module's globals
    :raises AttributeError: for any other name
    """
    if name in RENAMED:
        # ``from module import name`` reads the name twice: importlib's _handle_fromlist (``hasattr``), then the
        # statement; the statement's read warns, so the warning shows once and names the user's line
        if sys._getframe(2).f_code.co_name != "_handle_fromlist":
            warnings.warn(
                f"{module}.{name} is now {RENAMED[name]} (the name says what it is); {name} goes in a later release",
                DeprecationWarning,
                stacklevel=3,
            )
        return namespace[RENAMED[name]] if RENAMED[name] in namespace else globals()[RENAMED[name]]
    raise AttributeError(f"module {module!r} has no attribute {name!r}")


def __getattr__(name: str) -> Any:
    return renamed_attribute(__name__, name, globals())
