"""
The model-based comparators, CMDP-PSRL (Agarwal, Bai and Aggarwal 2022) and UCRL-CMDP (Singh, Gupta and Shroff 2020),
on the shared model-based base (counts, doubling epochs, an LP's plan). Ground truth is the LP oracle's exact optimum
and exact evaluation; the statistical checks (confidence sets, posterior) use many sampled datasets with fixed seeds.
"""

from __future__ import annotations

import inspect
import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from conftest import SignalWrapper, binding_cmdp, tiny_cmdp
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger, configure

from sb3_tripleqa import CMDPPSRL, CUCRL, UCRLCMDP, TabularCMDP, solve_cmdp
from sb3_tripleqa.common.evaluation import exact_policy_figures
from sb3_tripleqa.common.model_based import ModelBasedAlgorithm, least_cost_policy
from sb3_tripleqa.envs import TabularCMDPEnv
from sb3_tripleqa.oracle import policy_long_run_average
from sb3_tripleqa.psrl.psrl import posterior_parameters, sample_transitions
from sb3_tripleqa.ucrl_cmdp.ucrl_cmdp import l1_radius, optimistic_lp, pair_confidence_level

LEARNERS = [CMDPPSRL, UCRLCMDP]


def _binding() -> tuple[TabularCMDPEnv, TabularCMDP, float]:
    P, R, C, limit = binding_cmdp()
    return TabularCMDPEnv(P, R, C), TabularCMDPEnv(P, R, C).transition_model(), limit


def _learned(algorithm, steps: int, seed: int = 0, **kwargs):
    env, exact, limit = _binding()
    model = algorithm("TabularPolicy", env, cost_limit=limit, seed=seed, **kwargs)
    model.learn(steps)
    return model, exact, limit


# --------------------------------------------------------------------------- UCRL-CMDP: the confidence sets


def test_the_l1_confidence_sets_contain_the_true_transitions_at_the_stated_probability():
    """
    3000 datasets of n = 60 transitions from each of 3 next-state distributions: the set of radius
    ``l1_radius(n, S, level)`` misses the true distribution in at most ``level`` of them (measured: 0.0% at level
    0.1: Weissman's bound is conservative), while half that radius misses it in more than ``level`` (measured: 24-67%):
    the check tells a radius that is too small.
    """
    rng = np.random.default_rng(0)
    level, n, datasets = 0.1, 60, 3000
    truths = [np.array([0.7, 0.2, 0.1]), np.array([1 / 3, 1 / 3, 1 / 3]), np.array([0.5, 0.5, 0.0])]
    radius = float(l1_radius(np.array(n), 3, level))
    assert radius == pytest.approx(math.sqrt(2 * (3 * math.log(2) + math.log(1 / level)) / n))
    for p in truths:
        estimates = rng.multinomial(n, p, size=datasets) / n
        distances = np.abs(estimates - p).sum(axis=1)
        assert np.mean(distances > radius) <= level
        assert np.mean(distances > radius / 2) > level
    # the radius shrinks as 1/√n, is 2 (every distribution) for a pair never tried and at most 2
    assert float(l1_radius(np.array(4 * n), 3, level)) == pytest.approx(radius / 2)
    assert l1_radius(np.array([0, 1]), 3, 1e-9).tolist() == [2.0, 2.0]


def test_after_a_run_every_confidence_set_of_the_learner_holds_the_true_transitions():
    model, exact, _ = _learned(UCRLCMDP, 3000)
    true_p = exact.dense_transitions()
    distances = np.abs(model.empirical_transitions() - true_p).sum(axis=2)
    radius = model.confidence_radius()
    assert np.all(distances <= radius)
    counts = model.transition_counts.sum(axis=2)
    assert np.all(radius[counts >= 100] < 1.0)  # sets that exclude something where the pair was tried enough
    # the level of one set at step t: δ / (2 S A t³), with t the steps learned + 1
    assert pair_confidence_level(0.05, 4, 2, 3001) == pytest.approx(0.05 / (2 * 8 * 3001**3))


def test_the_optimistic_lp_with_radius_zero_is_the_cmdp_lp_of_the_estimate():
    _, exact, limit = _binding()
    p = exact.dense_transitions()
    lp = solve_cmdp(exact, limit)
    solution = optimistic_lp(p, np.zeros((4, 2)), exact.R, exact.C, np.array([limit]))
    q = solution.pair_occupation
    assert float(np.sum(q * exact.R)) == pytest.approx(lp.reward, abs=1e-7)
    assert float(np.sum(q * exact.C[0])) <= limit + 1e-7
    assert solution.multipliers[0] == pytest.approx(lp.duals[0], rel=1e-5)
    np.testing.assert_allclose(solution.transitions[q > 1e-9], p[q > 1e-9], atol=1e-7)
    reward, costs = policy_long_run_average(exact, solution.policy())
    assert reward == pytest.approx(lp.reward, abs=1e-6) and costs[0] == pytest.approx(limit, abs=1e-6)


def test_the_optimistic_lp_is_optimistic_and_its_model_lies_in_the_sets():
    """
    With a radius of 0.3 around the true model, the optimistic value is at least the true optimum; the model the LP
    chose is in every set, and its own exact figures under the LP's policy are the LP's.
    """
    _, exact, limit = _binding()
    p = exact.dense_transitions()
    radius = np.full((4, 2), 0.3)
    solution = optimistic_lp(p, radius, exact.R, exact.C, np.array([limit]))
    q = solution.pair_occupation
    planned = float(np.sum(q * exact.R))
    assert planned >= solve_cmdp(exact, limit).reward - 1e-9
    assert planned > solve_cmdp(exact, limit).reward + 0.01  # a set this wide lets it be strictly more
    chosen = solution.transitions
    used = q > 1e-9
    assert np.all(np.abs(chosen - p).sum(axis=2)[used] <= 0.3 + 1e-7)
    optimistic = TabularCMDP(chosen, exact.R, exact.C, initial_distribution=q.sum(axis=1))
    reward, costs = policy_long_run_average(optimistic, solution.policy())
    assert reward == pytest.approx(planned, abs=1e-6) and costs[0] <= limit + 1e-6


# --------------------------------------------------------------------------- CMDP-PSRL: the posterior


def test_the_posterior_concentrates_on_the_true_transitions_as_the_counts_grow():
    """
    Counts drawn from the true model: the posterior's draws are centred on the true P(· | s, a), with the Dirichlet's
    variance, and their L1 distance to it shrinks as 1/√n (100 against 10,000 transitions per pair: 10 times).
    """
    _, exact, _ = _binding()
    p = exact.dense_transitions()
    rng = np.random.default_rng(1)
    spread = {}
    for n in (100, 10_000):
        counts = np.stack([[rng.multinomial(n, p[s, a]) for a in range(2)] for s in range(4)])
        alpha = posterior_parameters(counts, 1.0)
        draws = np.stack([sample_transitions(alpha, rng) for _ in range(400)])
        assert draws.shape == (400, 4, 2, 4) and np.allclose(draws.sum(axis=3), 1.0)
        total = alpha.sum(axis=2, keepdims=True)
        mean, variance = alpha / total, alpha * (total - alpha) / (total**2 * (total + 1))
        np.testing.assert_allclose(draws.mean(axis=0), mean, atol=5 * np.sqrt(variance.max() / 400))
        np.testing.assert_allclose(draws.var(axis=0), variance, rtol=0.35, atol=1e-6)
        spread[n] = np.abs(draws - p).sum(axis=3).mean()
    assert spread[10_000] < spread[100] / 6
    assert spread[10_000] < 0.05


def test_the_learners_sampled_model_concentrates_on_the_true_model():
    model, exact, _ = _learned(CMDPPSRL, 4000)
    sampled = np.stack([model.sample_model().dense_transitions() for _ in range(50)])
    distances = np.abs(sampled - exact.dense_transitions()).sum(axis=3)
    counts = model.transition_counts.sum(axis=2)
    # each pair's draws within a few standard deviations of the truth: about √(S/N) in L1
    assert np.all(distances.mean(axis=0) <= 3.0 * np.sqrt(4 / counts))
    rewards, costs = model.empirical_signals()
    np.testing.assert_allclose(rewards, exact.R)  # noise-free signals: exact after one visit
    np.testing.assert_allclose(costs, exact.C)


# --------------------------------------------------------------------------- both learners


@pytest.mark.parametrize("algorithm", LEARNERS, ids=lambda a: a.__name__)
def test_epochs_start_when_a_pairs_visits_reach_its_count_at_the_epochs_start(algorithm, monkeypatch):
    starts: list[np.ndarray] = []
    original = ModelBasedAlgorithm._start_epoch

    def recording(self):
        starts.append(self.transition_counts.sum(axis=2).copy())
        original(self)

    monkeypatch.setattr(ModelBasedAlgorithm, "_start_epoch", recording)
    env, _, limit = _binding()
    model = algorithm("TabularPolicy", env, cost_limit=limit, seed=0)
    model.learn(3000)
    assert len(starts) == model.epochs > 5
    for before, after in zip(starts, starts[1:], strict=False):
        visits = after - before
        doubled = visits >= np.maximum(1, before)
        assert doubled.sum() == 1  # the step that doubled one pair ended the epoch
        assert np.all(visits[~doubled] < np.maximum(1, before[~doubled]))
        assert np.all(visits[doubled] == np.maximum(1, before[doubled]))
    # UCRL2's bound on the number of epochs in T steps: S A log2(8 T / (S A))
    assert model.epochs <= 8 * math.log2(8 * 3000 / 8)


@pytest.mark.parametrize("algorithm", LEARNERS, ids=lambda a: a.__name__)
def test_the_deployable_policy_is_the_epochs_plan_and_its_figures_are_exact(algorithm):
    model, exact, _ = _learned(algorithm, 2000)
    table = model.policy.action_probabilities()
    np.testing.assert_array_equal(table, model.plan)
    np.testing.assert_allclose(table.sum(axis=1), 1.0)
    deployed = exact_policy_figures(model, exact)
    reward, costs = policy_long_run_average(exact, model.plan)
    assert deployed["reward"] == reward and np.array_equal(deployed["costs"], costs)
    actions, _ = model.predict(np.zeros(4000, dtype=np.int64))
    frequencies = np.bincount(actions, minlength=2) / 4000
    np.testing.assert_allclose(frequencies, model.plan[0], atol=0.03)
    mode, _ = model.predict(np.arange(4), deterministic=True)
    np.testing.assert_array_equal(mode, model.plan.argmax(axis=1))


def test_psrl_reaches_the_lp_optimum_at_the_limit_on_a_tiny_cmdp():
    """
    The binding 4-state CMDP of conftest (LP: 0.383 at cost 0.3, multiplier 0.765). Measured at 15,000 steps, seeds
    0-3: the deployed policy 98.3-101.7% of the LP at cost 0.292-0.309, the run 97.6-100% at 0.288-0.302, the
    planning LP's multiplier 0.753-0.771.
    """
    model, exact, limit = _learned(CMDPPSRL, 15_000)
    lp = solve_cmdp(exact, limit)
    deployed, figures = exact_policy_figures(model, exact), model.constraint_figures()
    assert deployed["reward"] >= 0.95 * lp.reward
    assert deployed["costs"][0] <= limit + 0.015
    assert figures["avg_reward"] >= 0.95 * lp.reward and figures["avg_cost"][0] <= limit + 0.01
    assert figures["lagrange_multiplier"][0] == pytest.approx(lp.duals[0], rel=0.15)
    assert figures["lp_fallbacks"] == 0


def test_ucrl_keeps_the_limit_on_a_tiny_cmdp_and_plans_optimistically():
    """
    The same CMDP. Measured at 15,000 steps, seeds 0-3: the deployed policy 77-81% of the LP at cost 0.187-0.205, the
    run 74-77% at 0.173-0.190: the sets are still wide (radius about 0.2 after 2,000 visits), and the optimistic model
    reaches the rewards through cheap actions, so the true cost stays well under the limit. The planned value is
    at least the optimum, as optimism promises while the sets hold the true model.
    """
    model, exact, limit = _learned(UCRLCMDP, 15_000)
    lp = solve_cmdp(exact, limit)
    deployed, figures = exact_policy_figures(model, exact), model.constraint_figures()
    assert deployed["costs"][0] <= limit and figures["avg_cost"][0] <= limit
    assert deployed["reward"] >= 0.7 * lp.reward
    assert figures["planned_reward"] >= lp.reward - 1e-9
    assert figures["planned_costs"][0] <= limit + 1e-7


@pytest.mark.parametrize("algorithm", LEARNERS, ids=lambda a: a.__name__)
def test_a_limit_no_model_admits_falls_back_to_the_least_cost_policy(algorithm, monkeypatch):
    """
    Every cost at least 0.2 and a limit of 0.1: no model of any sample or confidence set keeps it once every pair
    was tried (a pair never tried is planned at cost 0), so every later epoch plans the least-cost policy. For PSRL,
    whose samples concentrate on the true model, that is the true model's least-cost policy.
    """
    P, R, C, _ = binding_cmdp()
    env = TabularCMDPEnv(P, R, 0.2 + 0.8 * C)
    exact = env.transition_model()
    least = least_cost_policy(exact, np.array([[0.0, 1.0]]))
    plans: list[tuple[bool, bool]] = []
    original = algorithm._plan

    def recording(self):
        plan = original(self)
        plans.append((bool(np.all(self.transition_counts.sum(axis=2) > 0)), plan.fallback))
        return plan

    monkeypatch.setattr(algorithm, "_plan", recording)
    model = algorithm("TabularPolicy", env, cost_limit=0.1, seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the run is over its (infeasible) limit, and says so
        model.learn(3000)
    figures = model.constraint_figures()
    after = [fallback for tried, fallback in plans if tried]
    assert len(after) > 5 and all(after)
    assert figures["lp_fallbacks"] == sum(fallback for _, fallback in plans) and len(plans) == model.epochs
    assert figures["lagrange_multiplier"][0] == 0.0  # a fallback has no multiplier
    assert figures["planned_costs"][0] >= 0.2 - 1e-9
    if algorithm is CMDPPSRL:
        assert exact_policy_figures(model, exact)["costs"][0] == pytest.approx(least.costs[0], abs=0.02)


@pytest.mark.parametrize("algorithm", LEARNERS, ids=lambda a: a.__name__)
def test_save_and_load_keep_the_model_the_plan_and_the_streams(algorithm, tmp_path):
    model, _, limit = _learned(algorithm, 1500)
    model.save(tmp_path / "model")
    for safe in (False, True):
        loaded = algorithm.load(tmp_path / "model.zip", env=_binding()[0], safe=safe)
        for name in ("transition_counts", "reward_sums", "cost_sums", "epoch_start_counts", "epoch_visits", "plan"):
            np.testing.assert_array_equal(getattr(loaded, name), getattr(model, name), err_msg=name)
        assert (loaded.epochs, loaded.epoch_due, loaded.cost_limit.tolist()) == (model.epochs, model.epoch_due, [limit])
        np.testing.assert_array_equal(loaded.policy.action_probabilities(), model.plan)
        assert loaded.constraint_figures()["avg_reward"] == model.constraint_figures()["avg_reward"]
        loaded.learn(500, reset_num_timesteps=False)
        assert int(loaded.transition_counts.sum()) == 2000 == loaded.num_timesteps
    # a file whose counts contradict its steps is refused
    model.transition_counts[0, 0, 0] += 1
    model.save(tmp_path / "edited")
    with pytest.raises(ValueError, match="transition_counts add up to"):
        algorithm.load(tmp_path / "edited.zip", safe=True)


@pytest.mark.parametrize("algorithm", LEARNERS, ids=lambda a: a.__name__)
def test_the_logs_have_the_shared_keys_and_the_epochs(algorithm, tmp_path):
    env, _, limit = _binding()
    model = algorithm("TabularPolicy", env, cost_limit=limit, seed=0)
    logger: Logger = configure(str(tmp_path), ["csv"])
    model.set_logger(logger)
    model.learn(1000, log_interval=500)
    header = (tmp_path / "progress.csv").read_text().splitlines()[0].split(",")
    for key in (
        "rollout/avg_reward",
        "rollout/avg_cost",
        "rollout/constraint_violation",
        "train/lagrange_multiplier",
        "train/epochs",
        "train/planned_reward",
        "train/planned_cost",
        "train/lp_fallbacks",
        "time/fps",
    ):
        assert key in header, key
    assert model.last_loop == "per-step"


@pytest.mark.parametrize("algorithm", [*LEARNERS, CUCRL], ids=lambda a: a.__name__)
def test_callbacks_see_every_step_and_can_stop_the_run(algorithm):
    class StopAt(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.calls = 0

        def _on_step(self) -> bool:
            self.calls += 1
            return self.calls < 300

    env, _, limit = _binding()
    model = algorithm("TabularPolicy", env, cost_limit=limit, seed=0)
    callback = StopAt()
    model.learn(1000, callback=callback)
    assert callback.calls == 300 == model.num_timesteps == int(model.transition_counts.sum())


@pytest.mark.parametrize("algorithm", LEARNERS, ids=lambda a: a.__name__)
def test_bad_input_is_refused_with_a_clear_error_before_any_work(algorithm):
    P, R, C = tiny_cmdp()
    box = gym.wrappers.TransformObservation(
        TabularCMDPEnv(P, R, C), lambda s: np.array([s], dtype=np.float32), spaces.Box(0, 3, (1,))
    )
    with pytest.raises(ValueError, match="Discrete"):
        algorithm("TabularPolicy", box, cost_limit=0.1)
    with pytest.raises(ValueError, match="needs a cost limit"):
        algorithm("TabularPolicy", TabularCMDPEnv(P, R, C))
    with pytest.raises(ValueError, match="Policy MultiAgentTabularPolicy unknown"):
        algorithm("MultiAgentTabularPolicy", TabularCMDPEnv(P, R, C), cost_limit=0.1)
    with pytest.raises(TypeError, match="loop"):
        algorithm("TabularPolicy", TabularCMDPEnv(P, R, C), cost_limit=0.1, loop="compiled")
    name = "prior_count" if algorithm is CMDPPSRL else "confidence"
    with pytest.raises(ValueError, match=name):
        algorithm("TabularPolicy", TabularCMDPEnv(P, R, C), cost_limit=0.1, **{name: 0.0})
    wrapper = SignalWrapper(TabularCMDPEnv(P, R, C))
    model = algorithm("TabularPolicy", wrapper, cost_limit=0.1, seed=0)
    wrapper.mode = "no_cost"
    with pytest.raises(KeyError, match="cost"):
        model.learn(10)
    assert int(model.transition_counts.sum()) == 0  # nothing learned from the step without its cost


@pytest.mark.parametrize("algorithm", LEARNERS, ids=lambda a: a.__name__)
def test_hashed_tables_are_refused_at_construction_as_the_model_has_a_row_per_state(algorithm):
    P, R, C = tiny_cmdp()
    with pytest.raises(ValueError, match=r"keeps a dense model.*takes no hashed tables"):
        algorithm(
            "TabularPolicy", TabularCMDPEnv(P, R, C), cost_limit=0.1, policy_kwargs={"table": "hashed", "table_rows": 2}
        )
    model = algorithm(
        "TabularPolicy", TabularCMDPEnv(P, R, C), cost_limit=0.1, seed=0, policy_kwargs={"table": "dense"}
    )
    model.learn(50)
    assert int(model.transition_counts.sum()) == 50


@pytest.mark.parametrize("algorithm", [*LEARNERS, CUCRL], ids=lambda a: a.__name__)
def test_the_constructor_and_its_docstring_come_from_the_declarations(algorithm):
    names = list(inspect.signature(algorithm).parameters)
    declared = [d.name for d in algorithm.hyperparameters]
    assert names[:2] == ["policy", "env"] and names[2 : 2 + len(declared)] == declared
    doc = " ".join(inspect.getdoc(algorithm).split())
    for d in algorithm.hyperparameters:
        assert f":param {d.name}: {' '.join(d.doc.split())}" in doc, d.name
    assert "Guarantees and assumptions" in doc and "ergodic" in doc


def test_both_are_in_the_registry_and_in_compare_when_named():
    import sb3_tripleqa
    from sb3_tripleqa.lab import compare

    assert sb3_tripleqa.ALGORITHMS["cmdp_psrl"] == "CMDPPSRL" and sb3_tripleqa.ALGORITHMS["ucrl_cmdp"] == "UCRLCMDP"
    assert {"cmdp-psrl", "ucrl-cmdp"} <= set(compare.METHODS)
    env = compare.compare_env("garnet-ergodic-h")
    assert not {"cmdp-psrl", "ucrl-cmdp"} & set(compare.default_methods(env))


def test_compare_runs_both_when_named_and_measures_them_as_every_method():
    from sb3_tripleqa.lab import compare

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # 500 steps: over the limit, and said so
        records = compare.run_compare(
            "garnet-ergodic-h",
            methods=["cmdp-psrl", "ucrl-cmdp"],
            steps=500,
            seeds=1,
            log_points=2,
            eval_steps=100,
            workers=1,
        )
    assert [r["method"] for r in records] == ["cmdp-psrl", "ucrl-cmdp"]
    for record in records:
        assert record["deployed_policy"] == "stochastic" and record["steps_run"] == 500
        assert len(record["curve"]["avg_reward"]) == 2 and record["wall_s"] > 0


class _Transitions(gym.Wrapper):
    """Counts the transitions the wrapped env makes, N(s, a, s') (inside a time limit: a cut is no transition)."""

    def __init__(self, env: gym.Env, counts: np.ndarray) -> None:
        super().__init__(env)
        self.counts, self.state = counts, 0

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.state = int(obs)
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.counts[self.state, int(action), int(obs)] += 1
        self.state = int(obs)
        return obs, reward, terminated, truncated, info


@pytest.mark.parametrize("algorithm", LEARNERS, ids=lambda a: a.__name__)
def test_two_envs_with_a_time_limit_feed_the_counts_with_the_true_transitions(algorithm):
    """
    Two environments cut every 3 steps: the counts are exactly the transitions the envs made, the one at a cut
    to its true next state (the terminal observation), the one after it from the reset's state.
    """
    from stable_baselines3.common.env_util import make_vec_env

    P, R, C, limit = binding_cmdp()
    made = np.zeros((4, 2, 4), dtype=np.int64)
    venv = make_vec_env(
        lambda: gym.wrappers.TimeLimit(_Transitions(TabularCMDPEnv(P, R, C), made), 3), n_envs=2, seed=0
    )
    model = algorithm("TabularPolicy", venv, cost_limit=limit, seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a short run may end over the limit
        model.learn(1000)
    assert model.num_timesteps == int(model.transition_counts.sum()) == 1000
    np.testing.assert_array_equal(model.transition_counts, made)


@pytest.mark.parametrize("algorithm", LEARNERS, ids=lambda a: a.__name__)
def test_a_step_refused_for_its_signals_leaves_the_model_where_the_env_is(algorithm):
    """The env moved before its cost was found missing: the next ``learn()`` starts from the env's state, not the last learned."""
    P, R, C, limit = binding_cmdp()
    wrapper = SignalWrapper(TabularCMDPEnv(P, R, C))
    model = algorithm("TabularPolicy", wrapper, cost_limit=limit, seed=0)
    for round_ in range(1, 6):  # five times: the env's state may equal the last learned one by chance
        wrapper.mode = None
        model.learn(50, reset_num_timesteps=False)
        wrapper.mode = "no_cost"
        with pytest.raises(KeyError):
            model.learn(50, reset_num_timesteps=False)
        assert int(model.transition_counts.sum()) == model.num_timesteps == 50 * round_
        assert int(np.asarray(model._last_obs).ravel()[0]) == int(wrapper.unwrapped.current_state[0])


@pytest.mark.parametrize("algorithm", [CMDPPSRL, CUCRL], ids=lambda a: a.__name__)  # UCRLCMDP solves its own LP
def test_a_planning_lp_the_solver_cannot_decide_is_planned_as_a_fallback_not_the_end_of_learn(algorithm, monkeypatch):
    import sb3_tripleqa.common.model_based as model_based

    solve = model_based.solve_cmdp
    calls = []

    def undecided(model, cost_limit, *args, **kwargs):  # the LP with the limits fails as HiGHS's status 4 did
        calls.append(cost_limit is not None)
        if cost_limit is not None and sum(calls) == 2:
            raise RuntimeError("the occupation-measure LP failed (status 4): model_status is Unknown")
        return solve(model, cost_limit, *args, **kwargs)

    monkeypatch.setattr(model_based, "solve_cmdp", undecided)
    env, _, limit = _binding()
    model = algorithm("TabularPolicy", env, cost_limit=limit, seed=0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model.learn(3000)
    messages = [str(w.message) for w in caught]
    assert any("planning LP of this epoch's model failed" in m for m in messages), messages
    assert not any("no policy keeps" in m for m in messages)  # undecided is not infeasible (C-UCRL's check)
    assert model.num_timesteps == 3000 and sum(calls) >= 2 and model.lp_fallbacks >= 1
