"""
The compiled loop's hot path, made faster for the lifelong fleet (issue 19), computes the same numbers as before:
the combined-greedy choice with selects instead of branches, no square root for a zero bonus scale, the frame end's
constant m, and the prefetches of the compiled loop. The fleet's runs are checked against fingerprints of the tables
and generators that the code before the change (commit f683762) learned.
"""

from __future__ import annotations

import hashlib
import json
import math
import warnings

import numpy as np
import pytest

from sb3_tripleqa import TripleQA
from sb3_tripleqa.common import core
from sb3_tripleqa.envs.lifelong import make_lifelong_ctde


def _branching_greedy(q_hat, g_hat, agent, state, queue, inv_eta, n_actions, u_tie):  # noqa: ANN001, ANN202
    """:func:`core.greedy_action` as it was written before (branches), in plain Python."""
    best, best_action, count = -math.inf, 0, 0
    for a in range(n_actions):
        score = q_hat[agent, state, a]
        for k in range(len(queue)):
            score += queue[k] * inv_eta * g_hat[agent, k, state, a]
        if score > best:
            best, best_action, count = score, a, 1
        elif score == best:
            count += 1
    if count <= 1 or u_tie < 0.0:
        return best_action
    pick, seen = min(int(u_tie * count), count - 1), 0
    for a in range(best_action, n_actions):
        score = q_hat[agent, state, a]
        for k in range(len(queue)):
            score += queue[k] * inv_eta * g_hat[agent, k, state, a]
        if score == best:
            if seen == pick:
                return a
            seen += 1
    return 0


def test_greedy_action_chooses_as_the_branching_argmax_and_tie_break_did():
    rng = np.random.default_rng(7)
    values = np.array([0.0, 0.5, 1.0, 2.0, np.nan, np.inf, -np.inf])  # few values: many ties, and the odd ones
    for _ in range(3000):
        n_agents, m, n_states, width = 2, int(rng.integers(1, 3)), 3, 6
        q_hat = rng.choice(values, size=(n_agents, n_states, width), p=[0.3, 0.2, 0.2, 0.2, 0.04, 0.03, 0.03])
        g_hat = rng.choice(values[:4], size=(n_agents, m, n_states, width))
        queue = rng.choice([0.0, 0.5, 1.0], size=m)
        agent, state, n_actions = int(rng.integers(n_agents)), int(rng.integers(n_states)), int(rng.integers(1, 7))
        u_tie = float(rng.choice([-1.0, 0.0, 0.999, rng.random()]))
        expected = _branching_greedy(q_hat, g_hat, agent, state, queue, 0.5, n_actions, u_tie)
        assert core.greedy_action(q_hat, g_hat, agent, state, queue, 0.5, n_actions, u_tie) == expected
        assert core.greedy_action(q_hat, g_hat, agent, state, queue, 0.5, n_actions, u_tie, m) == expected


@pytest.mark.parametrize("iota", [4.0, 0.0, math.inf, math.nan])
@pytest.mark.parametrize("bonus_scale", [0.0, -0.0, 0.1])
def test_the_update_adds_the_bonus_of_the_square_root_formula_also_for_a_zero_scale(bonus_scale, iota):
    horizon, chi, eta = 2.0, 3.0, 2.0
    rule = core.make_rule(
        horizon=horizon, chi=chi, iota=iota, eta=eta, frame_length=10, rho=[0.5], bonus_scale=bonus_scale
    )
    n_states, n_actions = 2, 2
    t = core.Tables(
        q_reward=np.full((1, n_states, n_actions), horizon),
        q_reward_hat=np.full((1, n_states, n_actions), horizon),
        v_reward_hat=np.full((1, n_states), 1.2),
        q_utility=np.full((1, 1, n_states, n_actions), horizon),
        q_utility_hat=np.full((1, 1, n_states, n_actions), horizon),
        v_utility_hat=np.full((1, 1, n_states), 1.6),
        visit_counts=np.zeros((1, n_states, n_actions), dtype=np.int64),
        action_counts=np.zeros((1, n_states, n_actions), dtype=np.int64),
        virtual_queue=np.zeros(1),
        frame_utility_sum=np.zeros(1),
        counters=np.zeros(core.CNT_SIZE, dtype=np.int64),
        stats=np.zeros((core.STATS_AGENT0 + 1, 2)),
        gain_estimates=np.zeros((1, 2)),
        n_states=np.array([n_states], dtype=np.int64),
        n_actions=np.array([n_actions], dtype=np.int64),
    )
    core.update_transition(t, rule, 0, 1, 0, 0.9, np.array([0.1]), 0, 1.0)
    alpha = (chi + 1.0) / (chi + 1)
    bonus = bonus_scale * math.sqrt(alpha * iota)  # (0 · ∞ is NaN: the shortcut must not hide it)
    gamma = 1.0 - 1.0 / horizon
    q_new = (1.0 - alpha) * horizon + alpha * (0.9 + gamma * 1.2 + bonus)
    g_new = (1.0 - alpha) * horizon + alpha * (0.1 + gamma * 1.6 + bonus)
    np.testing.assert_array_equal(t.q_reward[0, 1, 0], q_new)
    np.testing.assert_array_equal(t.q_utility[0, 0, 1, 0], g_new)


#: Fingerprints (tables, counters, statistics and the learner's generator) of short fleet runs on the compiled loop,
#: as the code before the speed work learned them (commit f683762). Their schedule's frames are 42 steps (K^0.45 of
#: the first learn()'s K = 4,000): f683762's own floor (the tables' entries / 8: 5,040 or 800 steps) is capped at
#: K / 100 since, so these were learned by f683762 given ``frame_length=42``. The last run keeps f683762's own frame
#: length of 5,040 steps (a frame that the second learn() ends).
FLEET_RUNS = {
    "own-cell per-robot": (("own-cell", 0, False, {}), "8cc890a9b3d7cc05"),
    "own-cell r=2 shared": (("own-cell", 2, True, {}), "cf5987185c00f700"),
    # the bonus in every target, as the code that wrote the fingerprint had it (bonus_target="reward" is the default)
    "next-move-local bonus": (
        ("next-move-local", 0, False, {"bonus_scale": 0.05, "bonus_target": "both"}),
        "7a1aa59381d7fb0d",
    ),
    "own-cell r=2 explore, frame end none": (
        ("own-cell", 2, False, {"frame_end": "none", "exploration": 0.1}),
        "de4a5051f68b5f73",
    ),
    "own-cell per-robot, frames of 5040": (("own-cell", 0, False, {"frame_length": 5040}), "b17b3cb3002eb456"),
}


@pytest.mark.parametrize("name", list(FLEET_RUNS))
def test_the_compiled_fleet_learns_the_tables_it_learned_before_the_speed_work(name):
    (observation, radius, share, settings), expected = FLEET_RUNS[name]
    env = make_lifelong_ctde("32x32", 16, observation=observation, congestion_radius=radius)
    model = TripleQA(
        "MultiAgentTabularPolicy",
        env,
        cost_limit=[1.6, 1.6],
        seed=0,
        loop="compiled",
        policy_kwargs={"share_tables": True} if share else None,
        **settings,
    )
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*over its limit")
        model.learn(4000)
        model.learn(2000, reset_num_timesteps=False)
    tables = model.policy.tables()
    digest = hashlib.sha256()
    for field in tables._fields:
        digest.update(np.ascontiguousarray(getattr(tables, field)).tobytes())
    digest.update(json.dumps(model._rng.bit_generator.state, sort_keys=True).encode())  # noqa: SLF001
    assert digest.hexdigest()[:16] == expected
