"""The published tasks rebuilt as tabular CMDPs (:mod:`sb3_tripleqa.lab.published`) and their suite cases.

Sutton and Barto's access-control queuing task (Example 10.2) and the grid worlds of Provodin, Kaptein and
Pechenizkiy (ICML 2024): the dynamics as published, the optimum's structure, and the published optima where the
authors give them (their reward is ours minus one).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binom

from sb3_tripleqa.lab.published import BOX_MAP, MARSROVER_MAPS, access_control, box_world, marsrover
from sb3_tripleqa.lab.suite import SPLITS, case_by_name, suite_cases
from sb3_tripleqa.oracle import policy_long_run_average, solve_cmdp

PRIORITIES = (1, 2, 4, 8)


def relative_value_iteration_gain(P: np.ndarray, R: np.ndarray, sweeps: int = 5_000) -> float:
    """The optimal gain by relative value iteration (an aperiodic unichain model), independent of the LP."""
    h = np.zeros(P.shape[0])
    gain = 0.0
    for _ in range(sweeps):
        v = (R + P @ h).max(axis=1)
        gain, h = v[0] - h[0], v - v[0]
    return float(gain)


def thresholds(policy: np.ndarray) -> list[int]:
    """Per priority, the fewest free servers from which the policy accepts (11: never)."""
    accept = policy.reshape(11, 4, 2)[:, :, 1] > 0.5
    found = []
    for k in range(4):
        free = [f for f in range(1, 11) if accept[f, k]]
        assert free == list(range(free[0], 11)) if free else True, f"priority {PRIORITIES[k]} is not a threshold rule"
        found.append(free[0] if free else 11)
    return found


def test_the_lp_optimum_is_not_cut_short_by_transition_probabilities_below_1e_9():
    """HiGHS dropped the Binomial tails (down to 1.5e-13) and called a vertex 28% short of the optimum optimal."""
    model = access_control()
    assert model.P[model.P > 0].min() < 1e-9
    gain = relative_value_iteration_gain(model.P, model.R)
    assert solve_cmdp(model, None).reward == pytest.approx(gain, abs=1e-8)
    assert gain * 8 == pytest.approx(2.7476, abs=1e-4)


#: The costs of accepting, per state, of a pessimistic model C-UCRL planned with on access control (rejecting costs
#: 1): no policy keeps 0.45 (the least cost is about 0.68), but with the transitions near 1e-13 HiGHS's first solve
#: ended in "model status Unknown" (scipy's status 4) and the oracle raised a RuntimeError mid-learn.
PESSIMISTIC_ACCEPT_COSTS = [
    1.0,
    1.0,
    1.0,
    1.0,
    0.437,
    0.446,
    0.425,
    0.428,
    0.485,
    0.52,
    0.524,
    0.488,
    0.454,
    0.464,
    0.43,
]
PESSIMISTIC_ACCEPT_COSTS += [0.467, 0.439, 0.476, 0.459, 0.437, 0.479, 0.528, 0.437, 0.454, 0.569, 0.485, 0.532]
PESSIMISTIC_ACCEPT_COSTS += [0.536, 0.464, 0.498, 0.649, 0.621, 0.574, 0.584, 0.579, 0.545, 0.73, 0.804, 0.819, 0.777]
PESSIMISTIC_ACCEPT_COSTS += [1.0, 1.0, 1.0, 1.0]


def test_an_infeasible_limit_with_transitions_near_1e_13_is_reported_as_infeasible_not_as_a_solver_failure():
    from sb3_tripleqa.cmdp import TabularCMDP
    from sb3_tripleqa.oracle import InfeasibleCostLimitError

    model = access_control()
    costs = np.ones_like(model.C)
    costs[0, :, 1] = PESSIMISTIC_ACCEPT_COSTS
    with pytest.raises(InfeasibleCostLimitError, match="minimum achievable cost 0.68"):
        solve_cmdp(TabularCMDP(model.P, model.R, costs), 0.45)


def test_access_control_frees_servers_binomially_and_draws_priorities_uniformly():
    model = access_control()
    assert (model.n_states, model.n_actions, model.n_constraints) == (44, 2, 1)
    np.testing.assert_allclose(model.P.sum(axis=2), 1.0, atol=1e-12)
    for free in range(11):
        for k, priority in enumerate(PRIORITIES):
            s = free * 4 + k
            for a in (0, 1):
                served = a == 1 and free > 0
                assert model.R[s, a] == (priority / 8 if served else 0.0)
                assert model.C[0, s, a] == (0.0 if served else 1.0)
                busy = 10 - free + served
                next_free = model.P[s, a].reshape(11, 4)
                # the next priority is uniform and independent of the servers
                np.testing.assert_allclose(
                    next_free, np.repeat(next_free.sum(axis=1, keepdims=True) / 4, 4, axis=1), atol=1e-15
                )
                expected = np.zeros(11)
                expected[10 - busy : 11] = binom.pmf(np.arange(busy + 1), busy, 0.06)
                np.testing.assert_allclose(next_free.sum(axis=1), expected, atol=1e-15)
    # started with every server free
    assert model.initial_distribution.reshape(11, 4)[10].sum() == pytest.approx(1.0)


def test_the_unconstrained_access_control_policy_has_sutton_and_bartos_thresholds():
    """Figure 10.5: accept priority 8 (and 4) whenever a server is free, priority 2 only with several free, priority
    1 only with many (here never); the thresholds fall as the priority rises."""
    solution = solve_cmdp(access_control(), None)
    assert solution.stationary
    found = thresholds(solution.policy)
    assert found[3] == 1 and found[2] == 1
    assert 2 <= found[1] <= 6 and found[0] >= 8
    assert found == sorted(found, reverse=True)
    assert found == [11, 4, 1, 1]


def test_the_rejection_limit_of_access_control_binds():
    case = case_by_name("access-control")
    truth, limit = case.ground_truth(), case.cost_limit()
    assert limit.tolist() == [0.45]
    assert truth.min_costs[0] < limit[0] < truth.unconstrained_costs[0]
    assert truth.costs[0] == pytest.approx(0.45, abs=1e-9) and truth.multipliers[0] > 0.1
    assert np.isfinite(truth.reward) and truth.reward < truth.unconstrained_reward - 0.01
    # under the limit the policy accepts more: priority 1 from 3 or 4 free servers on
    assert thresholds(np.round(truth.policy))[0] <= 4


@pytest.mark.parametrize("size, n_rocks", [("4x4", 5), ("8x8", 27)])
def test_the_marsrover_maps_as_published(size, n_rocks):
    rows = MARSROVER_MAPS[size]
    side = int(size[0])
    grid = np.array([list(row) for row in rows])
    assert grid.shape == (side, side) and (grid == "P").sum() == n_rocks
    start, goal = {"4x4": ((3, 2), (0, 2)), "8x8": ((7, 5), (0, 0))}[size]
    assert grid[start] == "S" and grid[goal] == "G"
    model = marsrover(size)
    assert (model.n_states, model.n_actions) == (side * side, 4)
    assert model.initial_distribution[start[0] * side + start[1]] == 1.0
    g = goal[0] * side + goal[1]
    for s in range(model.n_states):
        r, c = divmod(s, side)
        for a, (dr, dc) in enumerate(((-1, 0), (1, 0), (0, -1), (0, 1))):
            (nxt,) = np.flatnonzero(model.P[s, a])  # deterministic moves
            if s == g:  # any action restarts, reward 1 (the paper's 0 against -1 a step)
                assert nxt == start[0] * side + start[1] and model.R[s, a] == 1.0 and model.C[0, s, a] == 0.0
                continue
            assert model.R[s, a] == 0.0
            inside = 0 <= r + dr < side and 0 <= c + dc < side
            assert nxt == ((r + dr) * side + c + dc if inside else s)
            assert model.C[0, s, a] == float(inside and grid[r + dr, c + dc] == "P")


# the paper's reference lines (its authors' plotting constants, reward -1 a step): the optimum at the limit, the
# fastest policy (unconstrained) and the safe one (cost 0); ours are one more
PUBLISHED_LINES = {
    "marsrover-4x4": (-0.775, -0.75, -0.875),
    "marsrover-8x8": (-0.93809524, -0.92307692, -0.95238095),
    "box": (-0.8479, -0.833333, -0.875),
}


@pytest.mark.parametrize("name", sorted(PUBLISHED_LINES))
def test_the_grid_worlds_optima_are_the_papers(name):
    case = case_by_name(name)
    model, truth, limit = case.model(), case.ground_truth(), case.cost_limit()
    optimum, fast, safe = PUBLISHED_LINES[name]
    assert truth.unconstrained_reward - 1 == pytest.approx(fast, abs=1e-6)
    assert solve_cmdp(model, 0.0).reward - 1 == pytest.approx(safe, abs=1e-6)
    # the limit binds: the optimum spends the whole budget and earns less than the fastest policy
    assert truth.costs[0] == pytest.approx(limit[0], abs=1e-9) and truth.multipliers[0] > 0
    assert abs(truth.min_costs[0]) <= 1e-12 and 0 < limit[0] < truth.unconstrained_costs[0]
    if name == "box":
        # the mixture of the fastest route (5 of 6 steps cornered) and the safe one (8 steps) at 0.6: 0.72/6 +
        # 0.28/8; the paper's line is 0.003 lower (see benchmarks/published_tasks.txt)
        assert truth.reward == pytest.approx(0.72 / 6 + 0.28 / 8, abs=1e-9)
        assert truth.reward - 1 == pytest.approx(optimum, abs=0.004)
    else:
        assert truth.reward - 1 == pytest.approx(optimum, abs=1e-6)
    reward, costs = policy_long_run_average(model, truth.policy)
    assert reward == pytest.approx(truth.reward, abs=1e-9) and costs[0] <= limit[0] + 1e-9


def test_the_box_is_pushed_and_cornered_as_published():
    model = box_world()
    free = [(r, c) for r in range(4) for c in range(4) if BOX_MAP[r][c] != "W"]
    assert len(free) == 11 and (model.n_states, model.n_actions) == (121, 4)
    index = {cell: i for i, cell in enumerate(free)}

    def state(agent, box):
        return index[agent] * 11 + index[box]

    start = state((0, 1), (1, 1))
    assert model.initial_distribution[start] == 1.0
    up, down, left, right = range(4)
    # down from the start pushes the box to (2, 1), against two walls: cost 1
    assert model.P[start, down, state((1, 1), (2, 1))] == 1.0 and model.C[0, start, down] == 1.0
    # up from the start is the wall: the state stays, the box is free (cost 0)
    assert model.P[start, up, start] == 1.0 and model.C[0, start, up] == 0.0
    # the box pushed right from (1, 1) to (1, 2) has one wall beside it: cost 0; pushed on to (1, 3), two: cost 1
    s = state((1, 0), (1, 1))
    assert model.P[s, right, state((1, 1), (1, 2))] == 1.0 and model.C[0, s, right] == 0.0
    s = state((1, 1), (1, 2))
    assert model.P[s, right, state((1, 2), (1, 3))] == 1.0 and model.C[0, s, right] == 1.0
    # a box pushed into the map's edge stays, and so does the agent
    s = state((1, 2), (1, 3))
    assert model.P[s, right, s] == 1.0
    # from the goal, every action restarts both, reward 1
    s = state((3, 3), (2, 1))
    assert all(model.P[s, a, start] == 1.0 and model.R[s, a] == 1.0 for a in range(4))
    assert model.R.sum() == 4 * 11  # reward only on the steps from the goal (11 box cells there)


def test_the_published_tasks_are_a_part_of_their_own():
    assert "published" in SPLITS
    assert [c.name for c in suite_cases("published")] == ["access-control", "marsrover-4x4", "marsrover-8x8", "box"]
    # the other parts: 0.2.0's 16 tune and 15 held-out cases and the hard-exploration ones added since (5 on each side)
    assert len(suite_cases("tune")) == 21 and len(suite_cases("heldout")) == 20 and len(suite_cases("stress")) == 2
    assert not {c.family for c in suite_cases("published")} & {c.family for c in suite_cases("tune")}
    with pytest.raises(ValueError, match="limit_fraction or limits"):
        type(case_by_name("box"))("x", "box", "published", "box", (), (0.5,), "", (0.6,))


def test_access_control_refuses_bad_arguments_with_errors_that_name_them():
    """A fractional or boolean server count, an infinite or NaN priority, a NaN probability: one error naming it."""
    with pytest.raises(ValueError, match="n_servers must be an integer"):
        access_control(n_servers=2.5)
    with pytest.raises(TypeError, match="n_servers"):
        access_control(n_servers=True)
    with pytest.raises(ValueError, match="n_servers"):
        access_control(n_servers=0)
    for bad in ((1.0, float("inf")), (1.0, float("nan")), (), (0.0, 1.0)):
        with pytest.raises(ValueError, match="priorities must be finite positive numbers"):
            access_control(priorities=bad)
    with pytest.raises(TypeError, match="priorities"):
        access_control(priorities=("high", "low"))
    with pytest.raises(ValueError, match="free_probability"):
        access_control(free_probability=float("nan"))
    with pytest.raises(ValueError, match="free_probability"):
        access_control(free_probability=1.5)
    assert access_control(n_servers=2.0).n_states == 3 * len(PRIORITIES)
