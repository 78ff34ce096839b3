"""The oracle on nearly decomposable and slowly mixing chains (issue 20, item 4).

On RiverSwim chains of 16 or more states the optimum splits its time between the two ends; the states
in between have stationary masses near 7^-S and the optimal policy leaves the left end with a
probability of that size. ``solve_cmdp`` raised "the policy built from the LP's solution does not reach
its figures" there. Every figure here is checked against an independent computation in 50-digit
arithmetic (mpmath): the returned policy's long-run averages, and the constrained optimum itself by
the Lagrangian dual ``min_lambda [gain(r - lambda c) + lambda tau]``, each gain by policy iteration
with exact evaluation (no LP).
"""

from __future__ import annotations

import warnings

import mpmath as mp
import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from sb3_tripleqa import solve_cmdp, solve_team_cmdp
from sb3_tripleqa.cmdp import TabularCMDP
from sb3_tripleqa.lab.suite import riverswim_model
from sb3_tripleqa.oracle import policy_long_run_average

#: Digits of the independent computations: the chains' rare transitions (7^-40 ~ 1e-34) need more than
#: the 34 that a solve relative to them can lose.
DIGITS = 50
#: How close the oracle's figures must be to the independent ones.
ATOL = 1e-9


def riverswim(
    n_states: int,
    down: float = 0.05,
    up: float = 0.35,
    left_reward: float = 0.05,
    right_reward: float = 1.0,
    cost_layout: str = "swim",
) -> TabularCMDP:
    """The suite's RiverSwim chain (:func:`sb3_tripleqa.lab.suite.riverswim_model`) in this module's argument order."""
    return riverswim_model(n_states, cost_layout, down, up, left_reward, right_reward)


def two_blocks(rng: np.random.Generator, sizes: tuple[int, int], link: float = 1e-6) -> TabularCMDP:
    """Two ergodic blocks of random transitions, joined by ``link``-probability transitions.

    Block A (cheap, little reward) is left for block B only by action 1 in state 0; block B (rewarding,
    costly) leaks back to A from its first state under every action. Every policy has one recurrent
    class (A alone, or both blocks).
    """
    n_a, n_b = sizes
    S, A = n_a + n_b, 2
    P = np.zeros((S, A, S))
    for s in range(S):
        lo, hi = (0, n_a) if s < n_a else (n_a, S)
        P[s, :, lo:hi] = rng.dirichlet(np.ones(hi - lo), size=A)
    P[0, 1] *= 1.0 - link
    P[0, 1, n_a] += link
    P[n_a] *= 1.0 - link
    P[n_a, :, 0] += link
    R = np.concatenate([rng.uniform(0.0, 0.4, (n_a, A)), rng.uniform(0.5, 1.0, (n_b, A))])
    C = np.concatenate([rng.uniform(0.0, 0.3, (n_a, A)), rng.uniform(0.5, 1.0, (n_b, A))])[None]
    return TabularCMDP(P, R, C)


# ---- the independent computations, in 50-digit arithmetic ----


def _mp_transitions(model: TabularCMDP) -> list:
    """``P[s][a][j]`` from the model's floats, each row scaled to sum to one exactly (a float row sums to
    one only up to rounding, an error that a chain with hitting times of 1e30 steps would magnify)."""
    P = model.transition_matrix().toarray().reshape(model.n_states, model.n_actions, model.n_states)
    rows = [[[mp.mpf(float(p)) for p in P[s, a]] for a in range(model.n_actions)] for s in range(model.n_states)]
    return [[[p / mp.fsum(row) for p in row] for row in state] for state in rows]


def _mp_chain(model: TabularCMDP, policy: np.ndarray, P: list) -> list[list]:
    """The policy's transition matrix from ``P`` of :func:`_mp_transitions`."""
    pi = policy if policy.ndim == 2 else np.eye(model.n_actions)[policy]
    return [
        [mp.fsum(mp.mpf(float(pi[s, a])) * P[s][a][j] for a in range(model.n_actions)) for j in range(model.n_states)]
        for s in range(model.n_states)
    ]


def _mp_solve(a: list[list], b: list) -> list:
    """``x`` with ``a x = b``, by Gaussian elimination with partial pivoting on lists of mpf."""
    n = len(b)
    rows = [list(row) + [rhs] for row, rhs in zip(a, b, strict=True)]
    for k in range(n):
        pivot = max(range(k, n), key=lambda i: abs(rows[i][k]))
        rows[k], rows[pivot] = rows[pivot], rows[k]
        head = rows[k]
        for i in range(k + 1, n):
            factor = rows[i][k] / head[k]
            if factor:
                row = rows[i]
                for j in range(k, n + 1):
                    if head[j]:
                        row[j] -= factor * head[j]
    x = [mp.mpf(0)] * n
    for k in range(n - 1, -1, -1):
        x[k] = (rows[k][n] - mp.fsum(rows[k][j] * x[j] for j in range(k + 1, n))) / rows[k][k]
    return x


def _mp_stationary(chain: list[list]) -> list:
    """The stationary distribution of a chain with one recurrent class: ``x (I - P) = 0``, ``sum x = 1``."""
    n = len(chain)
    a = [[-chain[i][j] for i in range(n)] for j in range(n)]
    for j in range(n):
        a[j][j] = mp.fsum(chain[j][k] for k in range(n) if k != j)
    a[n - 1] = [mp.mpf(1)] * n
    return _mp_solve(a, [mp.mpf(0)] * (n - 1) + [mp.mpf(1)])


def mp_figures(model: TabularCMDP, policy: np.ndarray) -> tuple:
    """Long-run average reward and cost (first constraint) of a unichain policy, in 50 digits."""
    with mp.workdps(DIGITS):
        x = _mp_stationary(_mp_chain(model, policy, _mp_transitions(model)))
        pi = policy if policy.ndim == 2 else np.eye(model.n_actions)[policy]
        weight = [[x[s] * mp.mpf(float(pi[s, a])) for a in range(model.n_actions)] for s in range(model.n_states)]
        signals = (model.R, model.C[0])
        return tuple(
            mp.fsum(
                weight[s][a] * mp.mpf(float(sig[s, a])) for s in range(model.n_states) for a in range(model.n_actions)
            )
            for sig in signals
        )


def _mp_gain_optimal(model: TabularCMDP, lam, P: list, start: np.ndarray) -> np.ndarray:
    """A gain-optimal deterministic policy for ``r - lambda c`` by policy iteration from ``start``
    (unichain model): it stops when no action improves on the exactly evaluated bias."""
    S, A = model.n_states, model.n_actions
    signal = [
        [mp.mpf(float(model.R[s, a])) - lam * mp.mpf(float(model.C[0, s, a])) for a in range(A)] for s in range(S)
    ]
    support = [[[j for j in range(S) if P[s][a][j] != 0] for a in range(A)] for s in range(S)]
    policy = start.copy()
    for _ in range(10 * S + 10):
        # g + h(s) - sum_j P(s, j) h(j) = r(s) with h(0) = 0: the unknowns (g, h(1), ..., h(S-1))
        a = [[mp.mpf(0)] * S for _ in range(S)]
        b = [mp.mpf(0)] * S
        for s in range(S):
            row = P[s][policy[s]]
            a[s][0] = mp.mpf(1)
            for j in support[s][policy[s]]:
                if j != 0:
                    a[s][j] -= row[j]
            if s != 0:
                a[s][s] += mp.mpf(1)
            b[s] = signal[s][policy[s]]
        solution = _mp_solve(a, b)
        h = [mp.mpf(0)] + solution[1:]
        improved = policy.copy()
        for s in range(S):
            values = [signal[s][k] + mp.fsum(P[s][k][j] * h[j] for j in support[s][k]) for k in range(A)]
            best = max(range(A), key=lambda k: values[k])
            if values[best] > values[policy[s]] + mp.mpf(10) ** (-DIGITS // 2):
                improved[s] = best
        if np.array_equal(improved, policy):
            return policy
        policy = improved
    raise AssertionError("policy iteration did not converge")


def _greedy_start(model: TabularCMDP, lam: float, sweeps: int = 500) -> np.ndarray:
    """A first guess for the policy iteration: greedy after a few sweeps of value iteration in floats."""
    S, A = model.n_states, model.n_actions
    P = model.transition_matrix()
    signal = model.R - lam * model.C[0]
    h = np.zeros(S)
    for _ in range(sweeps):
        h = (signal + (P @ h).reshape(S, A)).max(axis=1)
        h -= h[0]
    return np.argmax(signal + (P @ h).reshape(S, A), axis=1)


def mp_constrained_optimum(model: TabularCMDP, tau: float) -> tuple:
    """The constrained optimum ``min_lambda max_pi [J_r - lambda (J_c - tau)]`` by a cutting-plane search
    over ``lambda``, each inner maximum by policy iteration: ``(optimum, multiplier)``."""
    with mp.workdps(DIGITS):
        tau = mp.mpf(tau)
        P = _mp_transitions(model)
        lines = {}
        start = [_greedy_start(model, 0.0)]

        def line(lam):
            policy = _mp_gain_optimal(model, lam, P, start[0])
            start[0] = policy
            lines.setdefault(policy.tobytes(), mp_figures(model, policy))
            return lines[policy.tobytes()]

        free = line(mp.mpf(0))
        if free[1] <= tau:
            return free[0], mp.mpf(0)
        start[0] = _greedy_start(model, 1000.0)
        under = line(mp.mpf(1000))
        assert under[1] <= tau, "the limit is infeasible"
        over = free
        for _ in range(100):
            lam = (over[0] - under[0]) / (over[1] - under[1])
            value = under[0] + lam * (tau - under[1])  # the two lines' crossing: their mixture at cost tau
            new = line(lam)
            if new[0] - lam * (new[1] - tau) <= value + mp.mpf(10) ** (-DIGITS // 2):
                return value, lam
            if new[1] > tau:
                over = new
            else:
                under = new
        raise AssertionError("the dual search did not converge")


def dual_lp_optimum(model: TabularCMDP, tau: float) -> float:
    """The constrained optimum by a second LP formulation, the dual of the occupation-measure LP: over the
    gain ``g``, the bias ``h`` (``h(0) = 0``) and the multiplier ``lambda >= 0``,

    ``min g + lambda tau`` s.t. ``g + h(s) - sum_j P(j | s, a) h(j) + lambda c(s, a) >= r(s, a)`` for all ``(s, a)``

    (Puterman 1994, section 8.8; the model communicating, so one gain for every state). Solved by HiGHS on
    its own, without the oracle's refinement: its rows hold the biases and not the rare flows, so HiGHS's
    tolerances leave its optimum a few 1e-12 from the exact one on RiverSwim and on two blocks joined by
    links of 1e-7 (the biases grow as the inverse of the link: a few 1e-9 at 1e-8).
    """
    S, A = model.n_states, model.n_actions
    repeat = sp.kron(sp.identity(S, format="csr"), np.ones((A, 1)), format="csr")
    rows = sp.hstack([np.ones((S * A, 1)), repeat - model.transition_matrix(), model.C[0].reshape(-1, 1)]).tocsr()
    bounds = [(None, None), (0.0, 0.0)] + [(None, None)] * (S - 1) + [(0.0, None)]
    res = linprog(
        np.r_[1.0, np.zeros(S), tau],
        A_ub=-rows,
        b_ub=-model.R.ravel(),
        bounds=bounds,
        method="highs",
        # HiGHS's presolve ends some RiverSwim chains (33 states) with the status "Unknown"
        options={"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10, "presolve": False},
    )
    assert res.status == 0, res.message
    return float(res.fun)


# ---- the tests ----


def _check_solution(model: TabularCMDP, tau: float, atol: float = ATOL):
    """Solve; the returned policy's exact figures (by the package and in 50 digits) are the reported
    optimum, which is the independent dual optimum, all to ``atol``; returns (solution, dual optimum)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ill-conditioned evaluation, no two-phase fallback
        solution = solve_cmdp(model, tau)
        reward, costs = policy_long_run_average(model, solution.policy)
    assert solution.stationary
    # the package's exact evaluation and the 50-digit one agree to rounding
    assert reward == pytest.approx(float(mp_figures(model, solution.policy)[0]), abs=1e-12)
    assert reward == pytest.approx(solution.reward, abs=atol)
    assert costs[0] == pytest.approx(solution.cost, abs=atol)
    independent_reward, independent_cost = mp_figures(model, solution.policy)
    assert float(independent_reward) == pytest.approx(solution.reward, abs=atol)
    assert float(independent_cost) == pytest.approx(solution.cost, abs=atol)
    assert float(independent_cost) <= tau + atol
    optimum, _ = mp_constrained_optimum(model, tau)
    assert solution.reward == pytest.approx(float(optimum), abs=atol)
    assert solution.reward == pytest.approx(dual_lp_optimum(model, tau), abs=atol)
    return solution, optimum


def test_riverswim_of_16_states_solves_and_its_policy_reaches_the_optimum():
    """The issue's repro: RuntimeError "the policy built from the LP's solution does not reach its figures"."""
    S = 16
    P = np.zeros((S, 2, S))
    R = np.zeros((S, 2))
    C = np.zeros((1, S, 2))
    for s in range(S):
        P[s, 0, max(s - 1, 0)] = 1
        if s == 0:
            P[s, 1, 0], P[s, 1, 1] = 0.4, 0.6
        elif s == S - 1:
            P[s, 1, s], P[s, 1, s - 1] = 0.6, 0.4
        else:
            P[s, 1, s - 1], P[s, 1, s], P[s, 1, s + 1] = 0.05, 0.6, 0.35
    R[0, 0], R[S - 1, 1] = 0.05, 1.0
    C[0, :, 1] = 1.0
    model = TabularCMDP(P, R, C)
    solution, optimum = _check_solution(model, 0.5)
    # half the time at each end: 0.05 / 2 + (the right end's share under swimming, about 3/7) / 2
    assert solution.reward == pytest.approx(0.2392857142857, abs=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize("n_states", [16, 24, 32, 40])
def test_riverswim_chains_reach_the_independent_optimum(n_states):
    """16 to 40 states: the policy leaves the left end with probability about 7^-S (2e-33 at 40)."""
    model = riverswim(n_states)
    solution, optimum = _check_solution(model, 0.5)
    assert 0.0 < solution.policy[0, 1] < 1e-12
    # unconstrained: swim everywhere (the policy q(s, a) / q(s), uniform where q(s) < 1e-12, was 4e-9 off at 24)
    free = solve_cmdp(model, None)
    assert policy_long_run_average(model, free.policy)[0] == pytest.approx(free.reward, abs=ATOL)
    assert free.reward == pytest.approx(float(mp_figures(model, np.ones(n_states, dtype=np.int64))[0]), abs=ATOL)


def test_exact_evaluation_of_a_nearly_decomposable_chain():
    """A chain whose two ends are joined by transitions of 1e-30: the sparse solve relative to one state
    split the mass between them wrongly (its residual, of the size of the rare flows, passed)."""
    model = riverswim(40)
    policy = np.zeros((40, 2))
    policy[:, 1] = 1.0
    policy[0] = [1.0 - 1e-30, 1e-30]
    reward, costs = policy_long_run_average(model, policy)
    independent_reward, independent_cost = mp_figures(model, policy)
    assert reward == pytest.approx(float(independent_reward), rel=1e-12)
    assert costs[0] == pytest.approx(float(independent_cost), rel=1e-12)


@pytest.mark.slow
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
@given(
    n_states=st.integers(16, 40),
    down=st.floats(0.02, 0.08),
    up=st.floats(0.25, 0.4),
    left_reward=st.floats(0.01, 0.2),
    right_reward=st.floats(0.5, 1.0),
    cost_layout=st.sampled_from(["swim", "far", "ramp"]),
    fraction=st.floats(0.1, 0.9),
)
def test_random_riverswim_chains_reach_the_independent_optimum(
    n_states, down, up, left_reward, right_reward, cost_layout, fraction
):
    """RiverSwim with random currents, rewards and cost layouts, the limit between the least cost (0)
    and the unconstrained optimum's."""
    model = riverswim(n_states, down, up, left_reward, right_reward, cost_layout)
    free = solve_cmdp(model, None)
    _check_solution(model, fraction * free.cost)


@pytest.mark.slow
@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
@given(
    seed=st.integers(0, 2**32 - 1),
    sizes=st.tuples(st.integers(2, 6), st.integers(2, 6)),
    link=st.sampled_from([1e-6, 1e-7]),
    fraction=st.floats(0.05, 0.95),
)
def test_two_blocks_joined_by_rare_transitions_reach_the_independent_optimum(seed, sizes, link, fraction):
    """Two ergodic blocks joined by transitions of 1e-6 or 1e-7; the limit between the least cost and
    the unconstrained optimum's. The LP's tolerances (1e-10 on flows of about 1e-8 at 1e-7) left its
    optimum and the policy built from it up to 1e-6 from the exact figures before its solution was
    refined (:func:`sb3_tripleqa.oracle._refine_lp`); after, the policy q(s, a) / q(s) and the dual LP can
    still be 1e-9 off at 1e-7 (seed 5, sizes (4, 3), fraction 0.75: 1.4e-9; (3, 6), 0.5: the dual LP 1.5e-9)."""
    model = two_blocks(np.random.default_rng(seed), sizes, link)
    _check_solution(model, _two_blocks_limit(model, fraction), atol=ATOL if link >= 1e-6 else 1e-8)


def _two_blocks_limit(model: TabularCMDP, fraction: float) -> float:
    """The limit ``fraction`` of the way from the least achievable cost (in 50 digits) to the unconstrained
    optimum's."""
    with mp.workdps(DIGITS):
        cheapest = _mp_gain_optimal(model, mp.mpf(1000), _mp_transitions(model), _greedy_start(model, 1000.0))
        least = float(mp_figures(model, cheapest)[1])
    return least + fraction * (solve_cmdp(model, None).cost - least)


@pytest.mark.parametrize(
    ("seed", "sizes", "fraction"),
    [
        (11947, (3, 3), 0.738),  # RuntimeError "no transient flow reaches the LP's occupation measure"
        (131, (6, 4), 0.1),  # RuntimeError "the policy built from the LP's solution does not reach its figures"
        (60, (5, 6), 0.738),  # the policy's exact figures 1e-8 from the reported ones
    ],
)
def test_two_blocks_whose_cut_flows_are_below_the_lp_tolerances_reach_the_optimum(seed, sizes, fraction):
    """Two blocks joined by a link of 1e-7 (benchmarks/oracle_scan.py's failures): the flows across the
    link, about 1e-8, are sums of flow rows each balanced only to HiGHS's 1e-10, so the LP's split of the
    time between the blocks, its optimum and its multiplier were off by up to 1% (the optimum of seed
    11947 by 1e-6, its multiplier 0.8693 against 0.8676); the refined solution is exact."""
    model = two_blocks(np.random.default_rng(seed), sizes, 1e-7)
    _check_solution(model, _two_blocks_limit(model, fraction), atol=1e-9)


@pytest.mark.parametrize(("seed", "sizes", "fraction"), [(100055, (2, 4), 0.05), (100033, (2, 3), 0.05)])
def test_two_blocks_joined_by_a_link_of_1e_8_reach_the_optimum(seed, sizes, fraction):
    """A link of 1e-8: the biases (the duals of the flow rows) reach 1e8, so rounding alone leaves the reduced
    costs some 1e-8 off and the refined LP's ``q`` (cut flows of 1e-11) a few 1e-9; the actions within that
    rounding count as optimal, and the policy rebuilt from them reports its exact figures (the policy
    q(s, a) / q(s) was 6.5e-8 over the limit before)."""
    model = two_blocks(np.random.default_rng(seed), sizes, 1e-8)
    _check_solution(model, _two_blocks_limit(model, fraction), atol=1e-9)


def test_team_of_riverswim_agents_reach_their_figures():
    """The team LP's policies are built the same way, each agent's from its own reduced costs: under the
    team limit 1.5 the 16-state agent splits its time between the ends (RuntimeError before)."""
    models = [riverswim(16), riverswim(24)]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        team = solve_team_cmdp(models, 1.5)
        for model, policy, reward, costs in zip(
            models, team.policies, team.agent_rewards, team.agent_costs, strict=True
        ):
            achieved = policy_long_run_average(model, policy)
            assert achieved[0] == pytest.approx(reward, abs=ATOL)
            assert achieved[1][0] == pytest.approx(costs[0], abs=ATOL)
    assert team.stationary and team.costs[0] <= 1.5 + ATOL
    # one agent mixes (cost 0.5), the other swims for ever (cost 1): the two agents' swims are priced alike, so
    # which of them mixes is the LP's choice between two optimal vertices
    assert sorted(team.agent_costs[:, 0]) == pytest.approx([0.5, 1.0], abs=ATOL)
