"""
The Triple-QA update rule over plain arrays: the single source of truth.

Wei, Liu and Ying, "A Provably-Efficient Model-Free Algorithm for Infinite-Horizon Average-Reward
Constrained Markov Decision Processes", AAAI 2022: Algorithm 1 and the supplement's Algorithm 2
(paper and supplement: https://github.com/honghaow/Triple-Q, ``average_cmdp.pdf``).

Every driver (the per-step SB3 ``learn()`` loop and the compiled loop) calls the functions below;
nothing else in the package updates the tables.

Three records cross the file boundary, each field named once, with the paper's symbol beside it:

* :class:`Tables`, the learner's state (Q, Q̂, V̂, C, Ĉ, Ŵ, the counts, Z, C̄, counters and statistics): padded
  arrays with a leading table axis, so that one rule serves the single agent (``N = 1``), the per-agent
  (CTDE) learner and the shared tables of homogeneous agents alike (:func:`table_of`); the policy holds them as
  buffers of the same names;
* :class:`Rule`, the schedule and the options of one ``learn()`` (H, γ, χ, ι, κ, η, K^β, ε, ..., ρ and the
  signals' bounds), typed: the options are the small integers of the registries below;
* :class:`Step`, one step of E environments: states, uniforms, actions, signals, next states.

The paper states the constraint as a utility lower bound ``J_g >= rho`` with ``g`` in [0, 1]. Users
state a cost limit; the drivers pass the normalized utility ``g = 1 - (c - c_low) / (c_high - c_low)``
and ``rho = 1 - (limit - c_low) / (c_high - c_low)`` (see :func:`normalize`), so the rule below is
the paper's, signs included.

The same drivers run the package's average-reward comparators: ``Rule.update`` (:data:`UPDATE_RULES`) chooses, per
transition, Triple-QA's update (:func:`update_transition`) or differential / RVI Q-learning's
(:func:`update_average_reward`); the action choice, the frames and the virtual queue are shared.

Randomness is passed in as uniforms drawn by the caller (one per agent and step, which decides both the
exploration and the tie-break), so that every driver consumes the same stream of a ``numpy.random.Generator``.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numba
import numpy as np

from sb3_tripleqa.common._jit import jit, njit_cached

# The options' registries and their codes (documented there): plain Python, so that the command line reads them
# without numba; the codes are compiled into the functions below.
from sb3_tripleqa.common.options import (  # noqa: F401  (every name re-exported)
    ACCEPT_BOTH,
    ACCEPT_COMBINED,
    ACCEPTANCE_RULES,
    BONUS_BOTH,
    BONUS_REWARD,
    BONUS_TARGETS,
    CREDIT_LOCAL,
    CREDIT_MODES,
    CREDIT_TEAM,
    FRAME_BONUS,
    FRAME_END_MODES,
    FRAME_NONE,
    FRAME_RESET,
    FRAME_SYNC,
    QUEUE_ESTIMATE,
    QUEUE_OBSERVED,
    QUEUE_OFF,
    QUEUE_SIGNALS,
    RULE_DIFFERENTIAL,
    RULE_RVI,
    RULE_TRIPLE_Q,
    UPDATE_RULES,
)

# Layout of the integer counters.
CNT_STEPS = 0  # transitions processed since the first learn()
CNT_FRAME_STEP = 1  # transitions into the current frame
CNT_FRAME_INDEX = 2  # completed frames
CNT_SIZE = 3

# Rows of the statistics array ``stats`` of shape (STATS_AGENT0 + N, 1 + m); column 0 is reward, then
# one column per constraint's cost, all in the user's units (team sums for several agents).
STATS_TOTAL = 0  # sums since the first learn()
STATS_FRAME = 1  # sums in the current frame
STATS_LAST_FRAME = 2  # averages over the last complete frame
STATS_AGENT0 = 3  # per-agent sums since the first learn(), one row per agent

#: Error codes returned by :func:`process_transitions` (0 or more means success).
ERR_REWARD = -1
ERR_COST = -2
ERR_STATE = -3

#: Slack of the signal checks, relative to the bounds' scale: float32's machine epsilon. SB3's VecEnv delivers
#: rewards as float32, whose rounding can put a reward on a bound (0.1 of ``reward_bounds=(0, 0.1)``) just
#: outside it; the value is then clipped into the bounds (:func:`normalize`).
BOUND_SLACK = float(np.finfo(np.float32).eps)


#: The per-agent queues of a record without them (never written: :func:`agent_queues_on` is then False).
NO_AGENT_QUEUES = np.zeros((0, 0))


class Tables(NamedTuple):
    """
    The learner's state: numpy views of the policy's buffers (:class:`sb3_tripleqa.common.policies.TabularPolicy`, same
    names), padded to the largest agent, with a leading table axis and m constraints. The table axis has one entry
    per agent (N), or a single entry that every agent learns into and acts from (parameter sharing, for agents with
    the same spaces): :func:`table_of`. The statistics keep one row per agent either way.

    The team's queue Z prices the team constraint (the agents' mean cost against ρ). With per-agent limits
    (:func:`agent_queues_on`), each agent i also has a queue Z_i per constraint, updated at each frame end from agent
    i's own utilities by the same rule (:func:`update_queue`); agent i's choices and its transitions' acceptance price
    its utility table with ``Z + Z_i`` (:func:`agent_price`): its cost enters the team constraint and its own, so its
    Lagrange multiplier is the sum of the two (the thesis's "agent-specific virtual queue").
    """

    q_reward: np.ndarray  # Q, the optimistic reward Q-function, (N, S, A); N = 1 for shared tables
    q_reward_hat: np.ndarray  # Q̂, the accepted reward Q-function (the greedy choice reads it), (N, S, A)
    v_reward_hat: np.ndarray  # V̂, (N, S)
    q_utility: np.ndarray  # C, the utility Q-function of each constraint, (N, m, S, A)
    q_utility_hat: np.ndarray  # Ĉ, the accepted utility Q-function, (N, m, S, A)
    v_utility_hat: np.ndarray  # Ŵ, (N, m, S)
    visit_counts: np.ndarray  # n(s, a), visits in the current frame (int64), (N, S, A)
    action_counts: np.ndarray  # actions taken since the first learn(), never reset (int64), (N, S, A)
    virtual_queue: np.ndarray  # Z, one queue per constraint, (m,)
    frame_utility_sum: np.ndarray  # C̄, the frame's accumulated utility (see QUEUE_SIGNALS), (m,)
    counters: np.ndarray  # CNT_* (int64), (CNT_SIZE,)
    stats: np.ndarray  # STATS_* rows: reward, then each cost, in the user's units, (STATS_AGENT0 + N, 1 + m)
    gain_estimates: np.ndarray  # R̄ then Ū_k, the average-reward rules' gains (normalized; 0 for Triple-QA), (N, 1 + m)
    n_states: np.ndarray  # S_i, states of each agent (int64), (N,)
    n_actions: np.ndarray  # A_i, actions of each agent (int64), (N,)
    # The per-agent virtual queues (agent_cost_limit): Z_i, one queue per agent and constraint, (N, m); (0, m) (or the
    # default (0, 0)) when the policy has none. Last, with defaults, so that a record without them is built as before.
    agent_virtual_queue: np.ndarray = NO_AGENT_QUEUES
    agent_frame_utility_sum: np.ndarray = NO_AGENT_QUEUES  # C̄_i, each agent's frame utility, (N, m)


class Rule(NamedTuple):
    """
    The schedule and the options of the rule, fixed for one ``learn()`` (:meth:`sb3_tripleqa.TripleQA.rule` builds
    it from the algorithm's settings; :func:`make_rule` gives each field its type).
    """

    horizon: float  # H, the optimistic bound of every value
    gamma: float  # γ = 1 - 1/H
    chi: float  # χ, learning-rate offset: α_τ = (χ+1)/(χ+τ)
    iota: float  # ι, log factor of the bonus
    bonus_scale: float  # κ, scale of the bonus b_τ = κ √((χ+1) ι / (χ+τ))
    eta: float  # η, Z/η estimates the Lagrange multiplier
    frame_length: int  # K^β, steps between two virtual-queue updates
    tightness: float  # ε of the virtual-queue update
    payback_steps: int  # adaptive tightness: K, the steps over which the queue's charge is paid back (0: none)
    exploration: float  # probability of a uniformly random action
    frame_bonus: float  # Algorithm 2: multiple of H/η added at a frame end
    initial_value: float  # initial (and frame-reset) value of every table
    acceptance: int  # ACCEPT_*
    frame_end: int  # FRAME_*
    credit: int  # CREDIT_*
    queue_signal: int  # QUEUE_*
    rho: np.ndarray  # ρ, the utility threshold of each constraint, (m,)
    reward_bounds: np.ndarray  # (low, high) of an agent's reward, mapped to [0, 1], (2,)
    cost_bounds: np.ndarray  # (low, high) of an agent's cost per constraint, (m, 2)
    update: int  # RULE_*: Triple-QA's update, or differential / RVI Q-learning's (update_average_reward)
    average_step: float  # η of differential Q-learning, R̄ ← R̄ + η α δ
    reference_state: int  # RVI Q-learning's f(Q) = Q(s_ref, a_ref): s_ref
    reference_action: int  # a_ref
    agent_rho: np.ndarray  # ρ_i, each agent's own utility threshold per constraint, (N, m); (0, m): no agent limits
    bonus_target: int  # BONUS_*: the bonus in the reward and utility targets, or in the reward's alone


def make_rule(
    *,
    horizon: float,
    chi: float,
    iota: float,
    eta: float,
    frame_length: int,
    rho: Any,
    reward_bounds: Any = (0.0, 1.0),
    cost_bounds: Any = ((0.0, 1.0),),
    bonus_scale: float = 0.0,
    tightness: float = 0.0,
    payback_steps: int = 0,
    exploration: float = 0.0,
    frame_bonus: float = 0.0,
    initial_value: float | None = None,
    acceptance: str = "combined",
    frame_end: str = "reset",
    credit: str = "local",
    queue_signal: str = "estimate",
    update: str = "triple-q",
    average_step: float = 0.0,
    reference_state: int = 0,
    reference_action: int = 0,
    agent_rho: Any = None,
    bonus_target: str = "both",
) -> Rule:
    """
    A :class:`Rule`, each field of its type (so that the compiled code is specialized once), the options by their
    names in :data:`ACCEPTANCE_RULES`, :data:`FRAME_END_MODES`, :data:`CREDIT_MODES`, :data:`QUEUE_SIGNALS` and
    :data:`UPDATE_RULES`.

    :param initial_value: ``None``: H
    :param agent_rho: each agent's own utility threshold, (N, m) (:func:`agent_queues_on`); ``None``: no per-agent
        limits
    :return: the rule; γ is ``1 - 1/H``
    """
    rho = np.ascontiguousarray(rho, dtype=np.float64).reshape(-1)
    if agent_rho is None:
        agent_rho = np.zeros((0, len(rho)))
    return Rule(
        horizon=float(horizon),
        gamma=1.0 - 1.0 / float(horizon),
        chi=float(chi),
        iota=float(iota),
        bonus_scale=float(bonus_scale),
        eta=float(eta),
        frame_length=int(frame_length),
        tightness=float(tightness),
        payback_steps=int(payback_steps),
        exploration=float(exploration),
        frame_bonus=float(frame_bonus),
        initial_value=float(horizon if initial_value is None else initial_value),
        acceptance=ACCEPTANCE_RULES[acceptance],
        frame_end=FRAME_END_MODES[frame_end],
        credit=CREDIT_MODES[credit],
        queue_signal=QUEUE_SIGNALS[queue_signal],
        rho=rho,
        reward_bounds=np.ascontiguousarray(reward_bounds, dtype=np.float64).reshape(2),
        cost_bounds=np.ascontiguousarray(cost_bounds, dtype=np.float64).reshape(-1, 2),
        update=UPDATE_RULES[update],
        average_step=float(average_step),
        reference_state=int(reference_state),
        reference_action=int(reference_action),
        agent_rho=np.ascontiguousarray(agent_rho, dtype=np.float64).reshape(-1, len(rho)),
        bonus_target=BONUS_TARGETS[bonus_target],
    )


class Step(NamedTuple):
    """One step of E environments with N agents each: what the drivers pass in, and scratch space."""

    states: np.ndarray  # s_k of each environment and agent (int64), (E, N)
    uniforms: np.ndarray  # one uniform in [0, 1) per agent (see select_action; negative: deterministic), (E, N)
    actions: np.ndarray  # a_k, written by select_actions (int64), (E, N)
    rewards: np.ndarray  # each agent's raw reward, (E, N)
    costs: np.ndarray  # each agent's raw costs, (E, N, m)
    next_states: np.ndarray  # s_{k+1} (int64), (E, N)
    work: np.ndarray  # scratch space of 3m floats (no allocation on the hot path; 2m without per-agent queues)


def make_step(n_envs: int, n_agents: int, m: int) -> Step:
    """A zeroed :class:`Step` for E environments, N agents and m constraints."""
    return Step(
        states=np.zeros((n_envs, n_agents), dtype=np.int64),
        uniforms=np.zeros((n_envs, n_agents)),
        actions=np.zeros((n_envs, n_agents), dtype=np.int64),
        rewards=np.zeros((n_envs, n_agents)),
        costs=np.zeros((n_envs, n_agents, m)),
        next_states=np.zeros((n_envs, n_agents), dtype=np.int64),
        work=np.zeros(3 * m),
    )


def entry_point(function: Any, *args: Any) -> Any:
    """
    The compiled code of a jitted function for the types of ``args`` (compiled, or read from the disk cache, now):
    a call of it skips numba's type dispatch, which inspects each field of a record in Python (about 7 µs a call
    for :class:`Tables`, :class:`Rule` and :class:`Step`, against 0.6 µs). Every argument must then be given.
    A function that is not jitted (a test's stand-in) is returned as it is.

    :param function: a jitted function of this module
    :param args: arguments of the types it will be called with
    """
    compile_for = getattr(function, "compile", None)
    if compile_for is None:
        return function
    return compile_for(tuple(numba.typeof(arg) for arg in args))


@jit
def table_of(t: Tables, agent: int) -> int:
    """
    The table an agent learns into and acts from: its own (entry ``agent`` of the table axis), or the one table
    that every agent shares when the tables have a single entry for several agents (``t.n_states`` has one
    entry per agent).

    :param t: the tables
    :param agent: the agent's index
    """
    return agent if t.q_reward.shape[0] > 1 else 0


@jit
def bound_slack(low: float, high: float) -> float:
    """How far outside ``[low, high]`` :func:`check_signals` accepts a value: float32's rounding at the bounds."""
    return BOUND_SLACK * max(high - low, abs(low), abs(high))


@jit
def normalize(value: float, low: float, high: float) -> float:
    """Map ``value`` from ``[low, high]`` to ``[0, 1]``, clipping first (a value within :func:`bound_slack`)."""
    return (min(max(value, low), high) - low) / (high - low)


@jit
def greedy_action(
    q_hat, g_hat, agent: int, state: int, virtual_queue, inv_eta: float, n_actions: int, u_tie: float, m: int = -1
) -> int:
    """
    ``argmax_a Q̂(s, a) + Σ_k (Z_k / η) Ĉ_k(s, a)`` over the first ``n_actions`` actions of one agent.

    (Full arrays and indices rather than slices: a slice costs a reference count on the hot path.)

    :param q_hat: Q̂, shape (N, S, A)
    :param g_hat: Ĉ, shape (N, m, S, A)
    :param agent: the agent's table (:func:`table_of`)
    :param state: the agent's state
    :param virtual_queue: Z, shape (m,)
    :param inv_eta: 1 / η
    :param n_actions: number of valid actions of the agent
    :param u_tie: a uniform in [0, 1) to break ties uniformly at random; negative: the first index
    :param m: the number of constraints, ``len(virtual_queue)``; -1: read it from the shape (a
        compiled driver passes a constant, which lets the compiler unroll the loops over constraints)
    :return: the action
    """
    if m < 0:
        m = virtual_queue.shape[0]
    best = -np.inf
    best_action = 0
    count = 0
    for a in range(n_actions):
        score = q_hat[agent, state, a]
        for k in range(m):
            score += virtual_queue[k] * inv_eta * g_hat[agent, k, state, a]
        # Selects, not branches: which action leads is data, which a branch predictor guesses wrong about half the
        # time, and each wrong guess waits for the table's load (the same comparisons, so the same action and count).
        better = score > best
        count = 1 if better else count + (score == best)
        best_action = a if better else best_action
        best = score if better else best
    if count <= 1 or u_tie < 0.0:
        return best_action
    pick = min(int(u_tie * count), count - 1)
    seen = 0
    chosen = 0  # (kept only when every score is NaN, which process_transitions rules out)
    for a in range(best_action, n_actions):
        score = q_hat[agent, state, a]
        for k in range(m):
            score += virtual_queue[k] * inv_eta * g_hat[agent, k, state, a]
        tie = score == best
        chosen = a if tie and seen == pick else chosen  # the pick-th tie (seen only grows: one action matches)
        seen += tie
    return chosen


@jit
def select_action(
    q_hat,
    g_hat,
    agent: int,
    state: int,
    virtual_queue,
    inv_eta: float,
    n_actions: int,
    explore: float,
    u: float,
    m: int = -1,
) -> int:
    """
    The behaviour action of one agent (Algorithm 1, line 8, with an optional exploration probability):
    with probability ``explore`` a uniformly random action, otherwise the combined-greedy action with a
    uniformly random tie-break. One uniform ``u`` decides both: ``u < explore`` picks the random action
    ``int(u / explore · A)``, otherwise ``(u - explore) / (1 - explore)``, again uniform on [0, 1), breaks
    the tie. A negative ``u`` asks for the deterministic action (no exploration, the first maximizer).
    ``m``: as in :func:`greedy_action`.
    """
    if u < 0.0:
        return greedy_action(q_hat, g_hat, agent, state, virtual_queue, inv_eta, n_actions, -1.0, m)
    if u < explore:
        return min(int(u / explore * n_actions), n_actions - 1)
    u_tie = (u - explore) / (1.0 - explore)
    return greedy_action(q_hat, g_hat, agent, state, virtual_queue, inv_eta, n_actions, u_tie, m)


@jit
def agent_queues_on(t: Tables, rule: Rule, n_agents: int, work_size: int = -1, m: int = -1) -> bool:
    """
    Whether the agents have queues of their own (per-agent limits): the rule has a threshold ρ_i per agent and the
    tables a queue Z_i per agent (and the scratch space, ``work_size``, has room for a price: 3m floats). The
    algorithm checks that the three agree before a run; a record that lacks one of them runs the team queue alone.

    :param n_agents: N
    :param work_size: the length of :attr:`Step.work`; -1: not checked (no price is written)
    :param m: the number of constraints; -1: read it from the rule
    """
    if m < 0:
        m = rule.rho.shape[0]
    return (
        rule.agent_rho.shape[0] > 0
        and rule.agent_rho.shape[0] == n_agents
        and t.agent_virtual_queue.shape[0] == n_agents
        and t.agent_virtual_queue.shape[1] == m
        and t.agent_frame_utility_sum.shape[0] == n_agents
        and t.agent_frame_utility_sum.shape[1] == m
        and (work_size < 0 or work_size >= 3 * m)
    )


@jit
def agent_price(t: Tables, agent: int, price, m: int) -> None:
    """
    ``price ← Z + Z_i``: the multiplier (times η) of agent i's cost, which enters the team constraint and its own.

    :param agent: the agent i (not its table)
    :param price: shape (m,), written
    """
    for k in range(m):
        price[k] = t.virtual_queue[k] + t.agent_virtual_queue[agent, k]


@jit
def queue_signal_value(rule: Rule, g_hat, table: int, state: int, action: int, utility, k: int, weight: float) -> float:
    """
    What a transition adds to a queue's frame accumulator for constraint k (``rule.queue_signal``), times
    ``weight``: the observed utility g_k, or the accepted estimate (1 - γ) Ĉ_k(s, a) as it was before this step's
    acceptance (Algorithm 1, line 13).
    """
    if rule.queue_signal == QUEUE_OBSERVED:
        return weight * utility[k]
    return weight * (1.0 - rule.gamma) * g_hat[table, k, state, action]


@jit
def update_transition(
    t: Tables,
    rule: Rule,
    agent: int,
    state: int,
    action: int,
    reward: float,
    utility,
    next_state: int,
    acc_weight: float,
    m: int = -1,
) -> None:
    """
    One Triple-QA update for one agent's transition (Algorithm 1, lines 9-20), priced by the team's queue Z
    (:func:`update_priced` with ``t.virtual_queue``).

    :param t: the tables
    :param rule: the rule
    :param agent: the table the transition updates (the agent's, or the shared one: :func:`table_of`)
    :param reward: the normalized reward r_k in [0, 1]
    :param utility: the normalized utilities g_k = 1 - cost, shape (m,)
    :param acc_weight: weight of this agent's utility in the frame accumulator C̄ (1 for a single agent,
        1/N for the team mean of N agents)
    :param m: the number of constraints, ``len(utility)``; -1: read it from the shape
    """
    update_priced(t, rule, agent, state, action, reward, utility, next_state, acc_weight, t.virtual_queue, m)


@jit
def update_priced(
    t: Tables,
    rule: Rule,
    agent: int,
    state: int,
    action: int,
    reward: float,
    utility,
    next_state: int,
    acc_weight: float,
    price,
    m: int = -1,
) -> None:
    """
    :func:`update_transition` with the utilities priced by ``price`` (Z, or an agent's ``Z + Z_i``:
    :func:`agent_price`) in the acceptance and in the combined-greedy choice that V̂ and Ŵ follow. The team's
    accumulator C̄ is added to either way.

    :param price: the queues that price the utilities, shape (m,)
    """
    if m < 0:
        m = utility.shape[0]
    q, q_hat, v_hat = t.q_reward, t.q_reward_hat, t.v_reward_hat
    g, g_hat, w_hat = t.q_utility, t.q_utility_hat, t.v_utility_hat
    frame_acc = t.frame_utility_sum
    inv_eta = 1.0 / rule.eta
    gamma = rule.gamma
    chi = rule.chi
    t.visit_counts[agent, state, action] += 1
    tau = t.visit_counts[agent, state, action]
    alpha = (chi + 1.0) / (chi + tau)  # α_τ = (χ+1)/(χ+τ)
    bonus_square = alpha * rule.iota
    if rule.bonus_scale == 0.0 and 0.0 < bonus_square < math.inf:
        # κ = 0 (the per-agent policy's default): κ √x is a zero of κ's sign for any finite x > 0, so the square root
        # (on the path of every value below) is left out; the same number
        bonus = rule.bonus_scale * 0.0
    else:
        bonus = rule.bonus_scale * math.sqrt(bonus_square)  # b_τ = κ √((χ+1) ι / (χ+τ))

    q_new = (1.0 - alpha) * q[agent, state, action] + alpha * (reward + gamma * v_hat[agent, next_state] + bonus)
    q[agent, state, action] = q_new
    lhs = q_new
    rhs = q_hat[agent, state, action]
    accept_both = q_new <= rhs
    utility_bonus = bonus if rule.bonus_target == BONUS_BOTH else 0.0
    for k in range(m):
        g_new = (1.0 - alpha) * g[agent, k, state, action] + alpha * (
            utility[k] + gamma * w_hat[agent, k, next_state] + utility_bonus
        )
        g[agent, k, state, action] = g_new
        g_old = g_hat[agent, k, state, action]
        frame_acc[k] += queue_signal_value(rule, g_hat, agent, state, action, utility, k, acc_weight)
        lhs += price[k] * inv_eta * g_new
        rhs += price[k] * inv_eta * g_old
        accept_both = accept_both and g_new <= g_old

    if rule.acceptance == ACCEPT_BOTH:
        accept = accept_both
    else:
        accept = lhs <= rhs
    if accept:
        q_hat[agent, state, action] = q_new
        for k in range(m):
            g_hat[agent, k, state, action] = g[agent, k, state, action]

    # V̂ and Ŵ follow the combined-greedy action, not max_a Q̂ (for a CMDP V* != max Q*).
    best = greedy_action(q_hat, g_hat, agent, state, price, inv_eta, t.n_actions[agent], -1.0, m)
    v_hat[agent, state] = q_hat[agent, state, best]
    for k in range(m):
        w_hat[agent, k, state] = g_hat[agent, k, state, best]


@jit
def update_average_reward(
    t: Tables,
    rule: Rule,
    agent: int,
    state: int,
    action: int,
    reward: float,
    utility,
    next_state: int,
    acc_weight: float,
    m: int = -1,
) -> None:
    """
    One undiscounted average-reward Q-learning update for one agent's transition: differential Q-learning
    (``rule.update == RULE_DIFFERENTIAL``; Wan, Naik and Sutton, ICML 2021, Eq. 6-7) or RVI Q-learning
    (``RULE_RVI``; Abounadi, Bertsekas and Borkar, SIAM J. Control Optim. 2001, with ``f(Q) = Q(s_ref, a_ref)``).

    With a* the combined-greedy action at s' (:func:`greedy_action` at the current Z, the first maximizer), the
    reward table and each utility table learn from their own TD error, with ``α = (χ+1)/(χ+τ)`` after the τ-th visit
    of (s, a)::

        δ = r − R̄ + Q(s', a*) − Q(s, a),    Q(s, a) ← Q(s, a) + α δ,    R̄ ← R̄ + η α δ      (differential)
        δ = r − Q(s_ref, a_ref) + Q(s', a*) − Q(s, a),    Q(s, a) ← Q(s, a) + α δ               (RVI)

    and likewise C_k, Ū_k with the utility g_k = 1 − c_k (normalized). For a fixed Z this is, by linearity, the
    method run on the Lagrangian reward ``r + Σ_k (Z_k/η) g_k`` (= ``r − λ·c`` plus a constant, λ = Z/η): the sum
    ``Q + Σ_k (Z_k/η) C_k`` follows exactly that method's update. Every estimate is accepted (Q̂ = Q, Ĉ = C: the
    greedy choice reads them); V̂ and Ŵ are not used. ``t.gain_estimates[agent]`` holds R̄ and Ū_k (RVI: the
    reference values f(Q), its estimates of the gains). The frame accumulator C̄ sums the observed utilities, so that
    the virtual queue at a frame end is the projected dual step ``Z ← max(0, Z + ρ − C̄/K^β)``, i.e.
    ``λ ← max(0, λ + (1/η)(c̄ − limit))`` in normalized units.

    :param t: the tables
    :param rule: the rule
    :param agent: the table the transition updates (:func:`table_of`)
    :param reward: the normalized reward in [0, 1]
    :param utility: the normalized utilities g = 1 − cost, shape (m,)
    :param acc_weight: weight of this agent's utility in C̄ (1 for a single agent, 1/N for the team mean)
    :param m: the number of constraints, ``len(utility)``; -1: read it from the shape
    """
    if m < 0:
        m = utility.shape[0]
    q, q_hat, g, g_hat = t.q_reward, t.q_reward_hat, t.q_utility, t.q_utility_hat
    gain = t.gain_estimates
    for k in range(m):
        t.frame_utility_sum[k] += acc_weight * utility[k]
    t.visit_counts[agent, state, action] += 1
    alpha = (rule.chi + 1.0) / (rule.chi + t.visit_counts[agent, state, action])
    best = greedy_action(q_hat, g_hat, agent, next_state, t.virtual_queue, 1.0 / rule.eta, t.n_actions[agent], -1.0, m)
    rvi = rule.update == RULE_RVI
    s0, a0 = rule.reference_state, rule.reference_action
    offset = q[agent, s0, a0] if rvi else gain[agent, 0]
    delta = reward - offset + q[agent, next_state, best] - q[agent, state, action]
    q[agent, state, action] += alpha * delta
    q_hat[agent, state, action] = q[agent, state, action]
    if rvi:
        gain[agent, 0] = q[agent, s0, a0]
    else:
        gain[agent, 0] += rule.average_step * alpha * delta
    for k in range(m):
        offset = g[agent, k, s0, a0] if rvi else gain[agent, 1 + k]
        delta = utility[k] - offset + g[agent, k, next_state, best] - g[agent, k, state, action]
        g[agent, k, state, action] += alpha * delta
        g_hat[agent, k, state, action] = g[agent, k, state, action]
        if rvi:
            gain[agent, 1 + k] = g[agent, k, s0, a0]
        else:
            gain[agent, 1 + k] += rule.average_step * alpha * delta


@jit
def update_virtual_queue(virtual_queue, frame_acc, rule: Rule, steps: int = 0) -> None:
    """
    ``Z ← max(0, Z + ρ + ε − C̄ / K^β)`` (Eq. 14; the pseudocode drops the max) and ``C̄ ← 0``, with the
    tightness ``ε = rule.tightness + Z · K^β / K`` while ``steps <= K = rule.payback_steps`` (> 0), and
    ``rule.tightness`` alone after.

    The adaptive part (not in the paper): to price the cost at the Lagrange multiplier λ* the queue must hold
    Z ≈ η λ*, and a queue that reads the observed utilities holds exactly the cumulative excess of the cost
    over the limit (plus ε per frame). A constant ε pays that charge back only when ε · (number of frames)
    exceeds η λ*, which no single ε does for every CMDP. With ``Z · K^β / K``, one over the number of frames
    times Z, the frames pay back together what the queue holds, so the running average cost ends at the limit
    whatever λ* is; once the queue has settled, the cost runs about ``Z · K^β / K`` under the limit. Past K
    (a run continued beyond the steps its schedule was made for) the charge has been paid back and the
    payback stops: a growth of Z by itself, frame after frame, would otherwise drive the cost ever further
    under the limit (or, where the limit cannot be reached, Z to infinity).

    :param virtual_queue: Z, shape (m,), updated
    :param frame_acc: C̄, shape (m,), read and set to 0
    :param rule: the rule (ρ, ε, K^β, K)
    :param steps: the transitions learned so far (for the adaptive tightness past K)
    """
    update_queue(virtual_queue, frame_acc, rule.rho, rule, steps)


@jit
def update_queue(virtual_queue, frame_acc, rho, rule: Rule, steps: int = 0) -> None:
    """
    :func:`update_virtual_queue` against the thresholds ``rho``: the one update of every queue, the team's (ρ) and
    each agent's (ρ_i, its accumulator C̄_i).

    :param virtual_queue: the queue, shape (m,), updated
    :param frame_acc: its accumulator, shape (m,), read and set to 0
    :param rho: its thresholds, shape (m,)
    """
    if rule.queue_signal == QUEUE_OFF:  # unconstrained: Z stays where it is (0)
        frame_acc[:] = 0.0
        return
    frame_length = rule.frame_length
    payback_steps = rule.payback_steps
    payback = frame_length / payback_steps if 0 < payback_steps and steps <= payback_steps else 0.0
    for k in range(virtual_queue.shape[0]):
        tightness = rule.tightness + payback * virtual_queue[k]
        virtual_queue[k] = max(0.0, virtual_queue[k] + rho[k] + tightness - frame_acc[k] / frame_length)
        frame_acc[k] = 0.0


@jit
def end_frame(t: Tables, rule: Rule, steps: int = 0, m: int = -1) -> None:
    """
    The end of a frame: the virtual-queue update, then the frame-end treatment of the tables
    (``rule.frame_end``, :data:`FRAME_END_MODES`). Z is kept.

    With per-agent queues (:func:`agent_queues_on`), each agent's queue Z_i is updated from its own accumulator
    against its own ρ_i by the same rule, and ``"sync"``'s choice that V̂ and Ŵ follow prices agent i's table with
    ``Z + Z_i`` (a shared table with Z plus the agents' mean Z_i).

    :param steps: the transitions learned so far (see :func:`update_virtual_queue`)
    :param m: the number of constraints; -1: read it from the shapes (a compiled driver passes a constant, which lets
        the compiler unroll the loops over constraints of ``"sync"``'s choice, run for every state)
    """
    update_virtual_queue(t.virtual_queue, t.frame_utility_sum, rule, steps)
    n_agents = t.n_states.shape[0]
    per_agent = agent_queues_on(t, rule, n_agents)
    if per_agent:
        for i in range(n_agents):
            update_queue(t.agent_virtual_queue[i], t.agent_frame_utility_sum[i], rule.agent_rho[i], rule, steps)
    q, q_hat, v_hat = t.q_reward, t.q_reward_hat, t.v_reward_hat
    g, g_hat, w_hat = t.q_utility, t.q_utility_hat, t.v_utility_hat
    n_states, n_actions = t.n_states, t.n_actions
    mode = rule.frame_end
    horizon = rule.horizon
    initial = rule.initial_value
    if mode == FRAME_RESET:
        t.visit_counts[:] = 0
        q[:] = initial
        q_hat[:] = initial
        v_hat[:] = initial
        g[:] = initial
        g_hat[:] = initial
        w_hat[:] = initial
    elif mode == FRAME_SYNC:
        inv_eta = 1.0 / rule.eta
        if m < 0:
            m = g.shape[1]
        price = t.virtual_queue
        if per_agent:  # the team's accumulator, 0 after the queue update, holds the price meanwhile (no allocation)
            price = t.frame_utility_sum
        for i in range(q.shape[0]):
            if per_agent:
                if q.shape[0] == n_agents:
                    agent_price(t, i, price, m)
                else:  # the shared table: the agents' mean price
                    for k in range(m):
                        total = 0.0
                        for a in range(n_agents):
                            total += t.agent_virtual_queue[a, k]
                        price[k] = t.virtual_queue[k] + total / n_agents
            for s in range(n_states[i]):
                for a in range(n_actions[i]):
                    q_hat[i, s, a] = q[i, s, a]
                    for k in range(m):
                        g_hat[i, k, s, a] = g[i, k, s, a]
                best = greedy_action(q_hat, g_hat, i, s, price, inv_eta, n_actions[i], -1.0, m)
                v_hat[i, s] = q_hat[i, s, best]
                for k in range(m):
                    w_hat[i, k, s] = g_hat[i, k, s, best]
        if per_agent:
            t.frame_utility_sum[:] = 0.0
    elif mode == FRAME_BONUS:
        t.visit_counts[:] = 0
        extra = rule.frame_bonus * horizon / rule.eta
        m = g.shape[1]
        for i in range(q.shape[0]):
            for s in range(n_states[i]):
                for a in range(n_actions[i]):
                    q_hat[i, s, a] += extra
                    q[i, s, a] += extra
                    over = q_hat[i, s, a] > horizon
                    for k in range(m):
                        over = over or g_hat[i, k, s, a] > horizon
                    if over:
                        q_hat[i, s, a] = initial
                        q[i, s, a] = initial
                        v_hat[i, s] = initial
                        for k in range(m):
                            g_hat[i, k, s, a] = initial
                            g[i, k, s, a] = initial
                            w_hat[i, k, s] = initial


@jit
def check_states(states, n_states, n_envs: int = -1, n_agents: int = -1) -> int:
    """
    0 when every agent's state is a valid table index, else ``ERR_STATE``.

    :param states: (E, N) int64
    :param n_envs: E, and ``n_agents``: N; -1: read them from the shape
    """
    if n_envs < 0:
        n_envs = states.shape[0]
    if n_agents < 0:
        n_agents = states.shape[1]
    for e in range(n_envs):
        for i in range(n_agents):
            if states[e, i] < 0 or states[e, i] >= n_states[i]:
                return ERR_STATE
    return 0


@jit
def select_actions(t: Tables, rule: Rule, step: Step, n_envs: int = -1, n_agents: int = -1, m: int = -1) -> int:
    """
    Behaviour actions for a batch of environments and agents: ``step.actions`` from ``step.states`` and
    ``step.uniforms`` (see :func:`select_action`).

    :param n_envs: E, ``n_agents``: N and ``m``: the number of constraints; -1: read them from the
        shapes (a compiled driver passes constants, which lets the compiler unroll the loops)
    :return: 0, or ``ERR_STATE`` (and nothing written) when a state is outside its table
    """
    states = step.states
    if n_envs < 0:
        n_envs = states.shape[0]
    if n_agents < 0:
        n_agents = states.shape[1]
    if m < 0:
        m = t.virtual_queue.shape[0]
    if check_states(states, t.n_states, n_envs, n_agents) < 0:
        return ERR_STATE
    inv_eta = 1.0 / rule.eta
    explore = rule.exploration
    if agent_queues_on(t, rule, n_agents, step.work.shape[0], m):  # each agent priced by Z + Z_i
        price = step.work[2 * m : 3 * m]
        for e in range(n_envs):
            for i in range(n_agents):
                agent_price(t, i, price, m)
                step.actions[e, i] = select_action(
                    t.q_reward_hat,
                    t.q_utility_hat,
                    table_of(t, i),
                    states[e, i],
                    price,
                    inv_eta,
                    t.n_actions[i],
                    explore,
                    step.uniforms[e, i],
                    m,
                )
        return 0
    for e in range(n_envs):
        for i in range(n_agents):
            step.actions[e, i] = select_action(
                t.q_reward_hat,
                t.q_utility_hat,
                table_of(t, i),
                states[e, i],
                t.virtual_queue,
                inv_eta,
                t.n_actions[i],
                explore,
                step.uniforms[e, i],
                m,
            )
    return 0


@jit
def check_signals(agent_rewards, agent_costs, reward_bounds, cost_bounds) -> int:
    """
    0 when every reward and cost is finite and inside its bounds, else ``ERR_REWARD``/``ERR_COST``.

    A value may lie outside its bounds by :func:`bound_slack` (float32's rounding of a value on a bound, as a
    VecEnv's float32 rewards carry it); :func:`normalize` clips it. The compiled loop, which checks the world's
    float64 tables once, learns from the same float32 rewards, so both loops learn the same values.
    """
    n_envs, n_agents, m = agent_costs.shape
    r_low, r_high = reward_bounds[0], reward_bounds[1]
    r_slack = bound_slack(r_low, r_high)
    for e in range(n_envs):
        for i in range(n_agents):
            r = agent_rewards[e, i]
            if not (r >= r_low - r_slack and r <= r_high + r_slack):
                return ERR_REWARD
            for k in range(m):
                c = agent_costs[e, i, k]
                c_slack = bound_slack(cost_bounds[k, 0], cost_bounds[k, 1])
                if not (c >= cost_bounds[k, 0] - c_slack and c <= cost_bounds[k, 1] + c_slack):
                    return ERR_COST
    return 0


@jit
def process_transitions(
    t: Tables, rule: Rule, step: Step, validate: bool = True, n_envs: int = -1, n_agents: int = -1, m: int = -1
) -> int:
    """
    Learn from one step of E environments with N agents each (``step``'s states, actions, rewards, costs and
    next states), in environment order; a frame may end between two environments' transitions.

    Bounds are per agent: ``rule.reward_bounds`` (2,) and ``rule.cost_bounds`` (m, 2). Team figures (stats) are
    sums over agents; the learning signals are the agent's own (``CREDIT_LOCAL``) or the team mean
    (``CREDIT_TEAM``), normalized to [0, 1], so H stays an upper bound of every value. With per-agent queues
    (:func:`agent_queues_on`; the algorithm allows them with local credit only) agent i's transition also adds to
    its own accumulator C̄_i and is priced by ``Z + Z_i`` (:func:`update_priced`).

    :param validate: check the signals and states first (the compiled loop skips this for a world whose
        arrays it has checked once: every signal of such a world is valid)
    :param n_envs: E, ``n_agents``: N and ``m``: the number of constraints; -1: read them from the
        shapes (a compiled driver passes constants, which lets the compiler unroll the loops)
    :return: the number of frames that ended (>= 0), or ``ERR_REWARD``/``ERR_COST`` when a signal is
        not finite or outside its bounds, ``ERR_STATE`` when a state is outside its table; then nothing
        is changed.
    """
    agent_rewards, agent_costs = step.rewards, step.costs
    states, actions, next_states = step.states, step.actions, step.next_states
    reward_bounds, cost_bounds = rule.reward_bounds, rule.cost_bounds
    counters, stats = t.counters, t.stats
    if n_envs < 0:
        n_envs = agent_costs.shape[0]
    if n_agents < 0:
        n_agents = agent_costs.shape[1]
    if m < 0:
        m = agent_costs.shape[2]
    if validate:
        status = check_signals(agent_rewards, agent_costs, reward_bounds, cost_bounds)
        if status < 0:
            return status
        if (
            check_states(states, t.n_states, n_envs, n_agents) < 0
            or check_states(next_states, t.n_states, n_envs, n_agents) < 0
        ):
            return ERR_STATE
    team_credit = rule.credit == CREDIT_TEAM
    acc_weight = 1.0 / n_agents
    frame_length = rule.frame_length
    utility = step.work[:m]
    team_cost = step.work[m : 2 * m]
    per_agent = agent_queues_on(t, rule, n_agents, step.work.shape[0], m)
    price = step.work[2 * m : 3 * m]  # (empty, and unused, without per-agent queues)
    frames_ended = 0
    for e in range(n_envs):
        team_reward = 0.0
        for k in range(m):
            team_cost[k] = 0.0
        for i in range(n_agents):
            team_reward += agent_rewards[e, i]
            stats[STATS_AGENT0 + i, 0] += agent_rewards[e, i]
            for k in range(m):
                team_cost[k] += agent_costs[e, i, k]
                stats[STATS_AGENT0 + i, 1 + k] += agent_costs[e, i, k]
        stats[STATS_TOTAL, 0] += team_reward
        stats[STATS_FRAME, 0] += team_reward
        for k in range(m):
            stats[STATS_TOTAL, 1 + k] += team_cost[k]
            stats[STATS_FRAME, 1 + k] += team_cost[k]

        for i in range(n_agents):
            if team_credit:
                r = team_reward / n_agents
            else:
                r = agent_rewards[e, i]
            r = normalize(r, reward_bounds[0], reward_bounds[1])
            for k in range(m):
                c = team_cost[k] / n_agents if team_credit else agent_costs[e, i, k]
                utility[k] = 1.0 - normalize(c, cost_bounds[k, 0], cost_bounds[k, 1])
            j = table_of(t, i)  # the agent's own table, or the shared one: the same update either way
            if per_agent:  # agent i's own queue reads its own utilities (local credit), priced by Z + Z_i
                for k in range(m):
                    t.agent_frame_utility_sum[i, k] += queue_signal_value(
                        rule, t.q_utility_hat, j, states[e, i], actions[e, i], utility, k, 1.0
                    )
                agent_price(t, i, price, m)
                update_priced(
                    t, rule, j, states[e, i], actions[e, i], r, utility, next_states[e, i], acc_weight, price, m
                )
            elif rule.update == RULE_TRIPLE_Q:
                update_transition(t, rule, j, states[e, i], actions[e, i], r, utility, next_states[e, i], acc_weight, m)
            else:
                update_average_reward(
                    t, rule, j, states[e, i], actions[e, i], r, utility, next_states[e, i], acc_weight, m
                )
            t.action_counts[j, states[e, i], actions[e, i]] += 1

        counters[CNT_STEPS] += 1
        counters[CNT_FRAME_STEP] += 1
        if counters[CNT_FRAME_STEP] >= frame_length:
            end_frame(t, rule, counters[CNT_STEPS], m)
            counters[CNT_FRAME_STEP] = 0
            counters[CNT_FRAME_INDEX] += 1
            for col in range(1 + m):
                stats[STATS_LAST_FRAME, col] = stats[STATS_FRAME, col] / frame_length
                stats[STATS_FRAME, col] = 0.0
            frames_ended += 1
    return frames_ended


# ------------------------------------------------------------------ hashed tables: the row map
#: :data:`jit` without numba's IR inlining, for :func:`lookup_rows`: inlined into the compiled loop behind a constant of
#: the closure (numba 0.68), its body was dropped (every row map stayed empty); called, it runs.
_jit_called = njit_cached(error_model="numpy", _nrt=False)

# A hashed table (``TabularPolicy(table="hashed", table_rows=R)``) has R rows per table instead of one per
# observation. The row map, in front of the rule, gives each observation a row on its first visit (an open-addressing
# key array); the rule then runs on rows exactly as on a dense table's states: one update rule, on every path.

ROW_USED = 0  # rows given to an observation of their own
ROW_SHARED = 1  # observations that came after every row was taken, each sharing a row with others (a collision)
ROW_SHARED_LOOKUPS = 2  # look-ups of such observations (each step looks up every agent's state and next state)
ROW_SIZE = 3
#: The largest share of the key array's slots that holds keys (own rows and shared ones): the probing stays short
#: and an empty slot ends every search. Beyond it, further shared observations are not stored (ROW_SHARED then
#: counts those stored; ROW_SHARED_LOOKUPS counts every look-up).
ROW_MAX_LOAD = 0.75
_EMPTY_KEY = -1


class RowMap(NamedTuple):
    """
    The row map of hashed tables: one key array per table (the policy's buffers ``row_keys``, ``row_slots``,
    ``row_counts``) and the sizes it maps between. Dense tables have none (:data:`NO_ROW_MAP`, never read).
    """

    keys: np.ndarray  # the observation held by each slot, -1 for an empty slot (int64), (T, K)
    slots: np.ndarray  # the row of the slot's observation: r >= 0 its own, -(r + 1) a shared row r (int64), (T, K)
    counts: np.ndarray  # ROW_* counters per table (int64), (T, ROW_SIZE)
    observation_sizes: np.ndarray  # each agent's number of observations (int64), (N,)
    capacity: np.ndarray  # rows of each agent's table (int64), (N,)


#: The row map of dense tables (empty; the drivers skip the look-up).
NO_ROW_MAP = RowMap(
    keys=np.zeros((0, 0), dtype=np.int64),
    slots=np.zeros((0, 0), dtype=np.int64),
    counts=np.zeros((0, ROW_SIZE), dtype=np.int64),
    observation_sizes=np.zeros(0, dtype=np.int64),
    capacity=np.zeros(0, dtype=np.int64),
)


def row_map_slots(rows: int) -> int:
    """
    Slots of the key array of a hashed table of ``rows`` rows: the power of two of at least ``2 * rows`` (own rows fill
    at most half of it; shared observations are stored up to :data:`ROW_MAX_LOAD`).

    :param rows: R, the table's rows
    """
    return 1 << max(1, (2 * int(rows) - 1).bit_length())


@jit
def _mix(key: int) -> np.uint64:
    """splitmix64's finalizer of an observation: the hash of the key array and of the shared rows."""
    x = np.uint64(key)
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


@jit
def find_slot(keys, table: int, key: int) -> int:
    """
    The slot of ``key`` in the table's key array, or of the empty slot where it would go (linear probing).

    :param keys: the key arrays, (T, K), K a power of two, at least one slot empty
    :param table: the table
    :param key: the observation
    """
    n_slots = keys.shape[1]
    slot = np.int64(_mix(key) & np.uint64(n_slots - 1))
    while keys[table, slot] != key and keys[table, slot] != _EMPTY_KEY:
        slot = (slot + 1) & (n_slots - 1)
    return int(slot)


@jit
def find_row(rows: RowMap, table: int, key: int) -> int:
    """
    The row of an observation, without giving it one: its own or its shared row, or -1 for an observation the map
    does not hold (never visited). A shared observation not stored (the key array full) gets its shared row.

    :param rows: the row map
    :param table: the table (:func:`table_of`)
    :param key: the observation
    """
    slot = find_slot(rows.keys, table, key)
    if rows.keys[table, slot] == key:
        row = rows.slots[table, slot]
        return row if row >= 0 else -row - 1
    capacity = rows.capacity[table]  # (a shared table: every agent's capacity is the same, entry 0)
    if rows.counts[table, ROW_USED] >= capacity:
        stored = rows.counts[table, ROW_USED] + rows.counts[table, ROW_SHARED]
        if stored >= ROW_MAX_LOAD * rows.keys.shape[1]:
            return shared_row(key, capacity)
    return -1


@jit
def shared_row(key: int, capacity: int) -> int:
    """The row an observation shares once every row is taken: its hash modulo the rows."""
    return int(np.int64((_mix(key) >> np.uint64(16)) % np.uint64(capacity)))


@_jit_called
def lookup_rows(rows: RowMap, states, n_envs: int = -1, n_agents: int = -1) -> int:
    """
    Map every agent's observation in ``states`` to its table's row, in place, giving a row on first visit: the
    next free one while there is one, else a shared row (:func:`shared_row`, counted in ``ROW_SHARED`` and
    ``ROW_SHARED_LOOKUPS``). Observations come in the order of the environments, then of the agents, so that both
    loops give the rows in the same order.

    :param rows: the row map
    :param states: observations (E, N) int64, replaced by rows
    :param n_envs: E, ``n_agents``: N; -1: read them from the shape
    :return: 0, or ``ERR_STATE`` (and nothing changed) for an observation outside its agent's space
    """
    if n_envs < 0:
        n_envs = states.shape[0]
    if n_agents < 0:
        n_agents = states.shape[1]
    if check_states(states, rows.observation_sizes, n_envs, n_agents) < 0:
        return ERR_STATE
    shared_tables = rows.keys.shape[0] == 1
    max_stored = ROW_MAX_LOAD * rows.keys.shape[1]
    for e in range(n_envs):
        for i in range(n_agents):
            table = 0 if shared_tables else i
            key = states[e, i]
            counts = rows.counts
            slot = find_slot(rows.keys, table, key)
            if rows.keys[table, slot] == key:
                row = rows.slots[table, slot]
                if row < 0:
                    counts[table, ROW_SHARED_LOOKUPS] += 1
                    row = -row - 1
            elif counts[table, ROW_USED] < rows.capacity[i]:
                row = counts[table, ROW_USED]
                counts[table, ROW_USED] += 1
                rows.keys[table, slot] = key
                rows.slots[table, slot] = row
            else:
                row = shared_row(key, rows.capacity[i])
                counts[table, ROW_SHARED_LOOKUPS] += 1
                if counts[table, ROW_USED] + counts[table, ROW_SHARED] < max_stored:
                    counts[table, ROW_SHARED] += 1
                    rows.keys[table, slot] = key
                    rows.slots[table, slot] = -row - 1
            states[e, i] = row
    return 0


@jit
def find_rows(rows: RowMap, table: int, keys, out) -> None:
    """:func:`find_row` of each observation of ``keys`` (int64 (n,)) into ``out`` (int64 (n,)): -1 where never visited."""
    for k in range(keys.shape[0]):
        out[k] = find_row(rows, table, keys[k])
