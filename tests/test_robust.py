"""
The limit on CMDPs the defaults were not chosen on, the policy handed back, and the word when the limit breaks.

Small, fast cases that fail when the mechanism is wrong; the suite's figures are in benchmarks/ and the README.
"""

from __future__ import annotations

import csv
import warnings

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.logger import configure

from sb3_tripleqa import TripleQA, solve_cmdp
from sb3_tripleqa.common.evaluation import evaluate_constrained_policy, exact_policy_figures
from sb3_tripleqa.common.options import PAPER_SETTINGS as PAPER
from sb3_tripleqa.envs import GridWorldEnv, TabularCMDPEnv
from sb3_tripleqa.lab.suite import garnet_model
from sb3_tripleqa.tripleqa.tripleqa import ConstraintViolationWarning


def bandit(high_reward: float = 1.0, low_reward: float = 0.0) -> TabularCMDPEnv:
    """One state, two actions: (reward 1, cost 0.2) and (reward 0, cost 0.1); with the limit 0.15 the optimum
    mixes them half and half, at the Lagrange multiplier λ* = 1 / 0.1 = 10."""
    return TabularCMDPEnv(np.ones((1, 2, 1)), np.array([[high_reward, low_reward]]), np.array([[0.2, 0.1]]))


def test_the_paper_schedule_cannot_reach_a_large_multiplier_and_the_default_keeps_the_limit():
    limit, K = 0.15, 2_000_000
    exact = bandit().transition_model()
    lp = solve_cmdp(exact, limit)
    assert lp.reward == pytest.approx(0.5) and lp.dual == pytest.approx(10.0)

    paper = TripleQA("TabularPolicy", bandit(), cost_limit=limit, seed=0, **PAPER)
    with pytest.warns(ConstraintViolationWarning, match="running average cost 0.2000 is above its limit 0.15"):
        paper.learn(K)
    # Provably short of λ*: the paper's queue reads C̄ = Σ (1 - γ) Ĉ >= 0 (the estimates are >= 0), so each of the
    # K / K^(2/3) frames raises Z by at most ρ + ε, and Z/η stays below (frames) (ρ + ε) / η = 9.9 < 10.
    frames = K // paper.frame_length
    bound = frames * (paper.rho[0] + paper.tightness) / paper.eta
    assert bound < lp.dual
    figures = paper.constraint_figures()
    assert figures["lagrange_multiplier"][0] <= bound
    assert figures["avg_cost"][0] == pytest.approx(0.2)  # the greedy choice never leaves the costly action

    with warnings.catch_warnings():
        warnings.simplefilter("error", ConstraintViolationWarning)
        robust = TripleQA("TabularPolicy", bandit(), cost_limit=limit, seed=0)
        robust.learn(K)
    figures = robust.constraint_figures()
    assert figures["avg_cost"][0] <= limit + 0.005
    assert figures["lagrange_multiplier"][0] == pytest.approx(lp.dual, rel=0.05)
    deployed = exact_policy_figures(robust, exact)
    assert deployed["costs"][0] <= limit + 0.005 and deployed["reward"] >= 0.9 * lp.reward
    assert robust.limit_breaches() == []


def stochastic_cmdp() -> tuple:
    """A 3-state Garnet CMDP whose optimum randomizes in one state, at a limit halfway between the least
    achievable cost and the unconstrained optimum's."""
    model = garnet_model(4, n_states=3, n_actions=2, branch=2)
    unconstrained = solve_cmdp(model, None)
    least = -solve_cmdp(type(model)(model.P, -model.C[0], model.C), None).reward
    limit = least + 0.5 * (unconstrained.costs[0] - least)
    return model, limit


def test_the_policy_handed_back_keeps_the_limit_where_the_optimum_is_stochastic():
    model, limit = stochastic_cmdp()
    lp = solve_cmdp(model, limit)
    assert np.sum(lp.policy.max(axis=1) < 1 - 1e-6) == 1  # the optimum randomizes in one state
    for seed in range(3):
        learner = TripleQA("TabularPolicy", TabularCMDPEnv.from_model(model), cost_limit=limit, seed=seed)
        learner.learn(300_000)
        deployed = exact_policy_figures(learner, model)
        assert deployed["costs"][0] <= limit + 0.005
        assert deployed["reward"] >= 0.95 * lp.reward
        # the deterministic greedy policy, a corner of the learner's mixture, does not keep it
        mode = exact_policy_figures(learner, model, deterministic=True)
        assert mode["costs"][0] > limit + 0.02
        probabilities = learner.policy.action_probabilities()
        assert probabilities.shape == (3, 2)
        np.testing.assert_allclose(probabilities.sum(axis=1), 1.0)


@pytest.mark.slow
def test_predict_draws_from_the_action_frequencies_and_deterministic_is_their_mode():
    learner = TripleQA("TabularPolicy", bandit(), cost_limit=0.15, seed=0)
    learner.learn(200_000)
    probabilities = learner.policy.action_probabilities()
    assert 0.2 < probabilities[0, 0] < 0.8  # a genuine mixture
    draws = np.array([learner.predict(0, deterministic=False)[0] for _ in range(20_000)])
    share = np.mean(draws == 0)
    assert abs(share - probabilities[0, 0]) < 4 * np.sqrt(probabilities[0, 0] * (1 - probabilities[0, 0]) / 20_000)
    assert int(learner.predict(0, deterministic=True)[0]) == int(probabilities[0].argmax())
    batch, _ = learner.predict(np.zeros(7, dtype=np.int64), deterministic=True)
    assert batch.shape == (7,)


def test_states_never_visited_get_the_greedy_actions_ties_shared():
    fresh = TripleQA("TabularPolicy", GridWorldEnv(), seed=0)
    np.testing.assert_allclose(fresh.policy.action_probabilities(), 0.25)  # before learning: every action alike
    learner = TripleQA("TabularPolicy", GridWorldEnv(), seed=0)
    learner.learn(2_000)
    probabilities = learner.policy.action_probabilities()
    visited = learner.policy.action_counts.numpy()[0].sum(axis=1) > 0
    assert visited.any() and not visited.all()
    policy = learner.policy
    scores = policy.q_reward_hat.numpy()[0] + policy.lagrange_multiplier[0] * policy.q_utility_hat.numpy()[0, 0]
    best = scores == scores.max(axis=1, keepdims=True)
    np.testing.assert_allclose(probabilities[~visited], (best / best.sum(axis=1, keepdims=True))[~visited])
    np.testing.assert_allclose(probabilities.sum(axis=1), 1.0)


@pytest.mark.slow
def test_a_continuing_evaluation_agrees_with_the_exact_figures():
    model, limit = stochastic_cmdp()
    learner = TripleQA("TabularPolicy", TabularCMDPEnv.from_model(model), cost_limit=limit, seed=0)
    learner.learn(200_000)
    exact = exact_policy_figures(learner, model)
    run = evaluate_constrained_policy(learner, TabularCMDPEnv.from_model(model), n_steps=100_000, seed=1)
    assert run["steps"] == 100_000 and run["episodes"] == 0
    assert run["avg_reward"] == pytest.approx(exact["reward"], abs=0.01)
    assert run["avg_cost"][0] == pytest.approx(exact["costs"][0], abs=0.01)
    with pytest.raises(KeyError, match=r"info\['missing'\]"):
        evaluate_constrained_policy(learner, TabularCMDPEnv.from_model(model), n_steps=10, cost_key="missing")
    with pytest.raises(ValueError, match="the policy's table has shape"):
        exact_policy_figures(learner, bandit().transition_model())


def test_a_run_over_its_limit_says_so_and_one_within_it_does_not(tmp_path):
    over = TripleQA("TabularPolicy", bandit(), cost_limit=0.15, seed=0, **PAPER)
    over.set_logger(configure(str(tmp_path), ["csv"]))
    with pytest.warns(ConstraintViolationWarning) as record:
        over.learn(100_000, log_interval=10_000)
    message = str(record[0].message)
    assert "ended over its limit after 100,000 steps" in message and "0.2000" in message and "solve_cmdp" in message
    assert over.limit_breaches() == [
        "the running average cost 0.2000 is above its limit 0.15",
        "the last tenth's average cost 0.2000 is above its limit 0.15",
    ]
    assert over.constraint_figures()["constraint_violation"] == pytest.approx([0.05], abs=1e-4)
    with open(tmp_path / "progress.csv") as f:
        rows = list(csv.DictReader(f))
    assert float(rows[-1]["rollout/constraint_violation"]) == pytest.approx(0.05, abs=1e-4)

    within = TripleQA("TabularPolicy", bandit(low_reward=0.5), cost_limit=0.15, seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConstraintViolationWarning)
        within.learn(500_000)
    assert within.limit_breaches() == []


def test_a_run_continued_past_its_schedule_keeps_a_finite_queue_and_the_limit():
    """A short first learn() fixes K = 1,000; the adaptive tightness stops paying back after K steps, else Z grew by
    itself frame after frame (to infinity on this case: the file could then not even be loaded)."""
    from sb3_tripleqa.lab.suite import case_by_name

    case = case_by_name("garnet-2c-c")
    learner = TripleQA("TabularPolicy", case.make_env(), cost_limit=case.cost_limit(), seed=0)
    learner.learn(1_000)
    learner.learn(300_000)
    figures = learner.constraint_figures()
    assert np.all(np.isfinite(figures["virtual_queue"]))
    assert np.all(figures["lagrange_multiplier"] < 3 * case.ground_truth().multipliers)
    assert np.all(figures["avg_cost"] <= case.cost_limit() + 0.005)


def test_the_per_step_loop_learns_an_interrupted_step_once_whatever_the_utility(monkeypatch):
    """A Ctrl-C just after the update rule: the step is learned once (the check read the frame's utility sum,
    which counts the steps only when every utility is 1)."""
    from sb3_tripleqa.common import core

    env = TabularCMDPEnv(np.ones((1, 2, 1)), np.array([[1.0, 0.0]]), np.array([[0.5, 0.5]]))  # utility 0.5
    learner = TripleQA("TabularPolicy", env, cost_limit=0.6, seed=0, loop="per-step", total_steps=10_000)
    real, calls = core.process_transitions, [0]

    def interrupted(*args):
        status = real(*args)
        calls[0] += 1
        if calls[0] == 151:
            raise KeyboardInterrupt
        return status

    monkeypatch.setattr(core, "process_transitions", interrupted)
    with pytest.raises(KeyboardInterrupt):
        learner.learn(1_000)
    steps = int(learner.policy.counters[core.CNT_STEPS])
    assert steps == learner.num_timesteps == 151 == int(learner.policy.action_counts.sum())


def test_the_warning_holds_the_cost_to_its_own_units_whatever_the_bounds():
    """With wide cost bounds a 33% excess was hidden (the tolerance was a share of the bounds' span)."""
    learner = TripleQA("TabularPolicy", bandit(), cost_limit=0.15, cost_bounds=(0.0, 20.0), seed=0, **PAPER)
    with pytest.warns(ConstraintViolationWarning, match="0.2000 is above its limit 0.15"):
        learner.learn(100_000)


def test_a_small_limit_is_held_to_a_margin_of_its_own_size():
    """A limit of 0.0015 ended at 0.002 (33% over) and counted as kept: the margin was 0.005 in the cost's units."""
    tiny = TabularCMDPEnv(np.ones((1, 2, 1)), np.array([[1.0, 0.0]]), np.array([[0.002, 0.001]]))
    learner = TripleQA("TabularPolicy", tiny, cost_limit=0.0015, seed=0, **PAPER)
    assert learner.limit_tolerances() == pytest.approx([0.05 * 0.0015])
    with pytest.warns(ConstraintViolationWarning, match="0.0020 is above its limit 0.0015"):
        learner.learn(100_000)
    assert learner.limit_breaches()
    wide = TripleQA("TabularPolicy", bandit(), cost_limit=0.15, cost_bounds=(0.1, 20.0), seed=0)
    assert wide.limit_tolerances() == pytest.approx([0.05 * 0.05])  # 5% of the way from the bound 0.1


def test_a_file_with_impossible_action_counts_is_refused(tmp_path):
    learner = TripleQA("TabularPolicy", bandit(), cost_limit=0.15, seed=0)
    learner.learn(1_000)
    learner.policy.action_counts[0, 0, 1] = -5
    learner.save(tmp_path / "edited.zip")
    with pytest.raises(ValueError, match="action_counts has negative entries"):
        TripleQA.load(tmp_path / "edited.zip")
    learner.policy.action_counts[0, 0, 1] = 10**6
    learner.save(tmp_path / "edited.zip")
    with pytest.raises(ValueError, match="action_counts add up to more than the 1000 transitions"):
        TripleQA.load(tmp_path / "edited.zip", safe=True)


def test_an_outcome_function_of_the_wrong_shape_is_named():
    from gymnasium.envs.toy_text import FrozenLakeEnv

    with pytest.raises(ValueError, match=r"outcome_fn must return \(reward, cost\)"):
        TabularCMDPEnv.from_toy_text(FrozenLakeEnv(), outcome_fn=lambda s, a, s_next, reward, terminated: reward)
    with pytest.raises(TypeError, match="exactly one of cost_fn"):
        TabularCMDPEnv.from_toy_text(FrozenLakeEnv())


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (
            {"cost_fn": lambda s, a, s_next: None},
            r"cost_fn must return a number; for \(s=0, a=0, s_next=0\) it returned None",
        ),
        ({"cost_fn": lambda s, a, s_next: float("inf")}, "cost_fn must give finite values"),
        ({"outcome_fn": lambda s, a, s_next, r, t: (r, float("nan"))}, "outcome_fn must give finite values"),
        ({"cost_fn": lambda s, a, s_next: 0.0, "initial_distribution": -np.ones(16)}, "nonnegative weights"),
        ({"cost_fn": lambda s, a, s_next: 0.0, "initial_distribution": np.zeros(16)}, "positive sum"),
        ({"cost_fn": lambda s, a, s_next: 0.0, "initial_distribution": np.ones(5)}, r"shape \(16,\), got \(5,\)"),
    ],
)
def test_bad_toy_text_functions_and_initial_distributions_are_named(kwargs, match):
    """A negative initial distribution was taken as uniform, a zero one blamed P, None had no context."""
    from gymnasium.envs.toy_text import FrozenLakeEnv

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no flood of numpy RuntimeWarnings before the error
        with pytest.raises(ValueError, match=match):
            TabularCMDPEnv.from_toy_text(FrozenLakeEnv(), **kwargs)


def test_a_continuing_evaluation_runs_on_gymnasiums_own_toy_text_envs():
    """FrozenLake indexes a dict with the action: the 0-d array from predict raised "unhashable type"."""
    from sb3_tripleqa.common.evaluation import evaluate_constrained_policy
    from sb3_tripleqa.wrappers import CostFunctionWrapper

    def hole(obs, action, next_obs, reward, info):
        return float(next_obs in (5, 7, 11, 12))  # the holes of the 4x4 map

    env = CostFunctionWrapper(gym.make("FrozenLake-v1"), hole)
    learner = TripleQA("TabularPolicy", env, cost_limit=0.5, seed=0)
    learner.learn(2_000)
    figures = evaluate_constrained_policy(learner, env, n_steps=500, seed=0)
    assert figures["steps"] == 500 and figures["episodes"] >= 1
    assert 0.0 <= figures["avg_cost"][0] <= 1.0
    with pytest.raises(ValueError, match="positive integer number of steps, got 1.5"):
        evaluate_constrained_policy(learner, env, n_steps=1.5)


def test_the_frame_floor_leaves_a_large_table_at_least_min_frames_frames_so_the_queue_can_price_the_cost():
    import gymnasium as gym

    from sb3_tripleqa.tripleqa.tripleqa import MIN_FRAMES, SYNC_COST_PER_STEP

    class Large(gym.Env):  # only its spaces matter: the schedule reads the tables' size
        observation_space = gym.spaces.Discrete(20_000)
        action_space = gym.spaces.Discrete(10)

        def reset(self, *, seed=None, options=None):
            return 0, {}

        def step(self, action):
            return 0, 0.0, False, False, {"cost": 0.0}

    steps = 1_000_000  # 200,000 entries: the old floor, entries / 8, is 25,000 steps, 40 frames
    model = TripleQA("TabularPolicy", Large(), cost_limit=0.5, total_steps=steps, seed=0)
    model._fix_schedule(steps)
    assert 20_000 * 10 / SYNC_COST_PER_STEP > steps / MIN_FRAMES
    assert model.frame_length == steps // MIN_FRAMES  # 100 frames
