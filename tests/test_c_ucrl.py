"""
C-UCRL (Zheng and Ratliff 2020), :class:`sb3_tripleqa.CUCRL`: known transitions, Hoeffding intervals of the rewards and
costs, one LP of the known model per epoch with optimistic rewards and pessimistic costs, an exploration phase per
epoch. Ground truth is the LP oracle's exact optimum and exact evaluation; the statistical checks use many sampled
datasets and several seeds, fixed.
"""

from __future__ import annotations

import math
import re
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from conftest import binding_cmdp, tiny_cmdp
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback

from sb3_tripleqa import CUCRL, TabularCMDP, solve_cmdp
from sb3_tripleqa.c_ucrl.c_ucrl import hoeffding_radius, mixed_policy, signal_confidence_level
from sb3_tripleqa.common.evaluation import exact_policy_figures
from sb3_tripleqa.envs import TabularCMDPEnv
from sb3_tripleqa.oracle import policy_long_run_average


def _noisy() -> tuple[TabularCMDPEnv, TabularCMDP, float]:
    """
    The binding CMDP's transitions and rewards with a cost that depends on the next state too (C(s, a, s') in [0, 1]):
    each pair's per-step cost is random, so its estimate has noise and only an interval bounds it. Limit: halfway
    between the least cost and the unconstrained optimum's (it binds).
    """
    P, R, _, _ = binding_cmdp()
    rng = np.random.default_rng(1)
    C = rng.random((4, 2, 4))
    C[:, 0] *= 0.2  # action 0: cheap
    env = TabularCMDPEnv(P, R, C)
    exact = env.transition_model()
    least = solve_cmdp(TabularCMDP(exact.P, -exact.C[0], exact.C), None).costs[0]
    free = solve_cmdp(exact, None).costs[0]
    return env, exact, float(least + 0.5 * (free - least))


def _binding() -> tuple[TabularCMDPEnv, TabularCMDP, float]:
    P, R, C, limit = binding_cmdp()
    env = TabularCMDPEnv(P, R, C)
    return env, env.transition_model(), limit


# --------------------------------------------------------------------------- the intervals


def test_the_hoeffding_intervals_contain_the_true_means_at_the_stated_level():
    """
    3000 datasets of n = 40 Bernoulli signals for each of two means: the interval of half-width
    ``hoeffding_radius(n, 1, level)`` misses the mean in at most ``level`` of them (measured 0.0-0.3% at level 0.1:
    Hoeffding is conservative), while half that width misses it in more than ``level`` (measured 18-26%): the check
    tells a radius that is too small.
    """
    rng = np.random.default_rng(0)
    level, n, datasets = 0.1, 40, 3000
    radius = float(hoeffding_radius(np.array(n), 1.0, level))
    assert radius == pytest.approx(math.sqrt(math.log(2 / level) / (2 * n)))
    for p in (0.5, 0.3):
        means = rng.binomial(n, p, size=datasets) / n
        assert np.mean(np.abs(means - p) > radius) <= level
        assert np.mean(np.abs(means - p) > radius / 2) > level
    # the width scales it, 4 times the samples halve it, a pair never tried has the whole range, and it is capped there
    assert float(hoeffding_radius(np.array(n), 3.0, level)) == pytest.approx(3 * radius)
    assert float(hoeffding_radius(np.array(4 * n), 1.0, level)) == pytest.approx(radius / 2)
    assert hoeffding_radius(np.array([0, 1]), 2.0, 1e-12).tolist() == [2.0, 2.0]
    # epoch k's level: 6 δ / (π² (1 + m) S A t³), so that Σ over the start steps of the epoch's 6 δ / (π² t²) is δ
    assert signal_confidence_level(0.05, 4, 2, 2, 3001) == pytest.approx(6 * 0.05 / (math.pi**2 * 2 * 8 * 3001**3))


def test_after_runs_every_interval_of_the_learner_holds_the_true_rewards_and_costs():
    """Four seeds on the noisy-cost CMDP: every pair's interval, as the next epoch would plan with, holds the truth."""
    env, exact, limit = _noisy()
    for seed in range(4):
        model = CUCRL("TabularPolicy", env, cost_limit=limit, seed=seed)
        model.learn(2000)
        rewards, costs = model.empirical_signals()
        reward_radius, cost_radius = model.confidence_radius()
        counts = model.transition_counts.sum(axis=2)
        level = signal_confidence_level(0.05, 4, 2, 2, int(counts.sum()) + 1)  # the intervals are the stated ones
        np.testing.assert_array_equal(reward_radius, hoeffding_radius(counts, 1.0, level))
        np.testing.assert_array_equal(cost_radius[0], hoeffding_radius(counts, 1.0, level))
        seen = counts > 0
        assert np.all(np.abs(costs - exact.C)[:, seen] <= cost_radius[:, seen]), seed
        assert np.all(np.abs(rewards - exact.R)[seen] <= reward_radius[seen]), seed
        assert np.all(cost_radius[:, counts >= 200] < 0.5)  # intervals that exclude something where it was tried
        optimistic, pessimistic = model.confident_signals()
        assert np.all(optimistic >= exact.R - 1e-12) and np.all(pessimistic >= exact.C - 1e-12)


# --------------------------------------------------------------------------- the plans


def test_the_pessimistic_plan_keeps_the_limit_on_the_true_model():
    """
    Five seeds, 3000 steps on the noisy-cost CMDP: the deployed plan's exact cost on the true model is within the
    limit, and at most the planned (pessimistic) cost. Measured: 0.113-0.115 for a limit of 0.266 (7 epochs, 6 of
    them falling back: the intervals are still wide); planning with the estimated costs instead puts it at the
    limit ± the estimates' noise.
    """
    env, exact, limit = _noisy()
    for seed in range(5):
        model = CUCRL("TabularPolicy", env, cost_limit=limit, seed=seed)
        model.learn(3000)
        figures = model.constraint_figures()
        deployed = exact_policy_figures(model, exact)
        assert figures["lp_fallbacks"] < model.epochs  # the last plans are the LP's, not the safe policy
        assert deployed["costs"][0] <= limit, seed
        assert deployed["costs"][0] <= figures["planned_costs"][0] + 1e-9, seed
        assert deployed["reward"] <= figures["planned_reward"] + 1e-9, seed  # optimistic in the reward


def test_with_exact_signals_and_no_radius_the_plan_is_the_lp_of_the_true_model(monkeypatch):
    env, exact, limit = _binding()
    model = CUCRL("TabularPolicy", env, cost_limit=limit, seed=0)
    model.transition_counts[:] = 0
    model.transition_counts[:, :, 0] = 3
    model.reward_sums[:] = 3 * exact.R
    model.cost_sums[:] = 3 * exact.C
    monkeypatch.setattr(
        CUCRL, "confidence_radius", lambda self: (np.zeros_like(self.reward_sums), np.zeros_like(self.cost_sums))
    )
    plan = model._plan()
    lp = solve_cmdp(exact, limit)
    assert not plan.fallback
    np.testing.assert_allclose(plan.policy, lp.policy, atol=1e-7)
    assert plan.reward == pytest.approx(lp.reward, abs=1e-9) and plan.costs[0] == pytest.approx(limit, abs=1e-9)
    assert plan.multipliers[0] == pytest.approx(lp.duals[0], rel=1e-6)


def test_the_plan_reaches_most_of_the_lp_on_a_tiny_cmdp_within_the_limit():
    """
    The binding CMDP (deterministic costs), 15,000 steps, seed 0. Measured (seeds 0-2): the deployed plan 78.6-83.6%
    of the LP at cost 0.224-0.248 (limit 0.3: pessimism's price), the run 73% at 0.19; 16 epochs, 3 of them falling
    back.
    """
    env, exact, limit = _binding()
    lp = solve_cmdp(exact, limit)
    for seed in range(1):
        model = CUCRL("TabularPolicy", env, cost_limit=limit, seed=seed)
        model.learn(15_000)
        deployed, figures = exact_policy_figures(model, exact), model.constraint_figures()
        assert 0.8 * lp.reward <= deployed["reward"] <= lp.reward + 1e-9
        assert deployed["costs"][0] <= limit and figures["avg_cost"][0] <= limit
        assert figures["avg_reward"] >= 0.65 * lp.reward


def test_the_deployable_policy_is_the_plan_and_its_figures_are_exact():
    env, exact, limit = _binding()
    model = CUCRL("TabularPolicy", env, cost_limit=limit, seed=0)
    model.learn(1500)
    np.testing.assert_array_equal(model.policy.action_probabilities(), model.plan)
    reward, costs = policy_long_run_average(exact, model.plan)
    deployed = exact_policy_figures(model, exact)
    assert deployed["reward"] == pytest.approx(reward) and deployed["costs"][0] == pytest.approx(costs[0])
    assert not np.allclose(model.plan, model.exploration_policy)  # it deploys the plan, not what it explored with
    actions, _ = model.predict(np.ones(4000, dtype=np.int64), deterministic=False)  # predict samples the plan
    np.testing.assert_allclose(np.bincount(actions, minlength=2) / 4000, model.plan[1], atol=0.03)  # (stochastic)


def test_an_infeasible_pessimistic_lp_plays_the_given_safe_policy():
    """Before any cost is certified the pessimistic LP is infeasible: the first epoch plans the safe policy."""
    env, exact, limit = _binding()
    safe = np.tile([0.9, 0.1], (4, 1))  # mostly action 0 (costs at most 0.1); stochastic, as no LP vertex is
    model = CUCRL("TabularPolicy", env, cost_limit=limit, safe_policy=safe, seed=0)
    model.learn(50)
    figures = model.constraint_figures()
    assert model.epochs == 1 and figures["lp_fallbacks"] == 1
    np.testing.assert_array_equal(model.plan, safe)
    assert figures["lagrange_multiplier"][0] == 0.0


def test_the_exploration_policy_mixes_the_safe_and_the_uniform_occupation_measures():
    """
    On the ergodic binding CMDP the exploration policy's long-run cost is exactly ``(1 − ε) c_safe + ε c_uniform``; a
    safe policy κ below the limit with ``ε = κ / (c_high − limit + κ)`` keeps the limit while exploring.
    """
    _, exact, limit = _binding()
    P = exact.dense_transitions()
    safe = np.tile([1.0, 0.0], (4, 1))
    uniform = np.full((4, 2), 0.5)
    c_safe = policy_long_run_average(exact, safe)[1][0]
    c_uniform = policy_long_run_average(exact, uniform)[1][0]
    for weight in (0.1, 0.5, 1.0):
        mixed = mixed_policy(P, safe, weight)
        cost = policy_long_run_average(exact, mixed)[1][0]
        assert cost == pytest.approx((1 - weight) * c_safe + weight * c_uniform, abs=1e-10)
        assert np.all(mixed > 0) or weight == 0  # every pair is explored
    kappa = limit - c_safe
    assert policy_long_run_average(exact, mixed_policy(P, safe, kappa / (1.0 - limit + kappa)))[1][0] <= limit + 1e-12


def test_each_epoch_explores_for_h_steps_then_plays_its_plan_for_k_h():
    class Record(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.rows: list[tuple[int, int, bool]] = []

        def _on_step(self) -> bool:
            m = self.model
            self.rows.append((m.num_timesteps, m.epochs, m._acting_policy() is m.exploration_policy))
            return True

    env, _, limit = _binding()
    h = 20
    model = CUCRL("TabularPolicy", env, cost_limit=limit, exploration_steps=h, seed=0)
    callback = Record()
    model.learn(20 * (2 + 3 + 4 + 5), callback=callback)
    starts = [0, 2 * h, 5 * h, 9 * h]  # epoch k (1, 2, ...) is H + k·H steps long
    assert model.epochs == 4
    for steps, epoch, exploring in callback.rows:
        k = sum(1 for start in starts if start < steps)  # the epoch that acted the step (steps is after it)
        assert epoch == k, steps
        within = steps - 1 - starts[k - 1]  # the step's index within its epoch
        if within + 1 < h:  # the next step is still in the exploration phase
            assert exploring, steps


# --------------------------------------------------------------------------- the API


def test_save_and_load_keep_the_model_the_known_transitions_and_the_plans(tmp_path):
    env, exact, limit = _binding()
    model = CUCRL("TabularPolicy", env, cost_limit=limit, seed=0)
    model.learn(1500)
    model.save(tmp_path / "model")
    for safe in (False, True):
        loaded = CUCRL.load(tmp_path / "model.zip", safe=safe)  # no env: P comes from the file
        np.testing.assert_array_equal(loaded.transitions, exact.dense_transitions())
        for name in ("transition_counts", "reward_sums", "cost_sums", "plan", "exploration_policy", "epoch_visits"):
            np.testing.assert_array_equal(getattr(loaded, name), getattr(model, name), err_msg=name)
        assert (loaded.epochs, loaded.exploration_steps) == (model.epochs, model.exploration_steps)
        np.testing.assert_array_equal(loaded.policy.action_probabilities(), model.plan)
        loaded.set_env(_binding()[0])
        loaded.learn(500, reset_num_timesteps=False)
        assert int(loaded.transition_counts.sum()) == 2000 == loaded.num_timesteps
    model.exploration_policy[0] = [0.7, 0.7]
    model.save(tmp_path / "edited")
    with pytest.raises(ValueError, match="exploration_policy"):
        CUCRL.load(tmp_path / "edited.zip", safe=True)


class _NoModel(gym.Env):
    """A Discrete env with a cost but no transition_model()."""

    observation_space = spaces.Discrete(3)
    action_space = spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return 0, {}

    def step(self, action):
        return int(self.np_random.integers(3)), 0.5, False, False, {"cost": 0.0}


def test_bad_input_is_refused_with_a_clear_error_before_any_work():
    P, R, C = tiny_cmdp()
    with pytest.raises(ValueError, match=r"needs the known transitions: pass CUCRL\(\.\.\., transitions=P\)"):
        CUCRL("TabularPolicy", _NoModel(), cost_limit=0.1)
    with pytest.raises(ValueError, match="transitions has shape"):
        CUCRL("TabularPolicy", _NoModel(), cost_limit=0.1, transitions=np.full((4, 2, 4), 0.25))
    with pytest.raises(ValueError, match=r"transitions must have shape \(S, A, S\)"):
        CUCRL("TabularPolicy", _NoModel(), cost_limit=0.1, transitions=np.full((3, 2), 0.5))
    nan = P.copy()
    nan[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="transitions"):
        CUCRL("TabularPolicy", TabularCMDPEnv(P, R, C), cost_limit=0.1, transitions=nan)
    with pytest.raises(ValueError, match="transitions"):
        CUCRL("TabularPolicy", TabularCMDPEnv(P, R, C), cost_limit=0.1, transitions=P * 0.5)  # rows sum to 0.5
    with pytest.raises(TypeError, match="transitions"):
        CUCRL("TabularPolicy", TabularCMDPEnv(P, R, C), cost_limit=0.1, transitions="P")
    with pytest.raises(ValueError, match="safe_policy has shape"):
        CUCRL("TabularPolicy", TabularCMDPEnv(P, R, C), cost_limit=0.1, safe_policy=np.full((4, 2), 0.5))
    with pytest.raises(ValueError, match="safe_policy"):
        CUCRL("TabularPolicy", TabularCMDPEnv(P, R, C), cost_limit=0.1, safe_policy=np.full((3, 2), np.nan))
    for name, value in (("confidence", 0.0), ("exploration_weight", 0.0), ("exploration_steps", 0)):
        with pytest.raises(ValueError, match=name):
            CUCRL("TabularPolicy", TabularCMDPEnv(P, R, C), cost_limit=0.1, **{name: value})
    # given, the transitions make an env without a model learnable; a TabularCMDP's P is taken
    model = CUCRL("TabularPolicy", _NoModel(), cost_limit=0.1, transitions=TabularCMDP(P, R, C), seed=0)
    np.testing.assert_array_equal(model.transitions, P)
    model.learn(50)
    assert int(model.transition_counts.sum()) == 50


def test_the_docstring_states_c_ucrls_guarantee_and_the_typed_block_comes_from_the_declarations():
    # the signature and the :param: entries are test_model_based's declarations test, parametrized over CUCRL
    import inspect

    from sb3_tripleqa.common.hyperparameters import typed_constructor

    doc = " ".join(inspect.getdoc(CUCRL).split())
    for words in ("Slater", "T^{3/4}", "known transitions", "UCRLCMDP"):
        assert words in doc, words
    source = (Path(__file__).resolve().parent.parent / "sb3_tripleqa" / "c_ucrl" / "c_ucrl.py").read_text()
    block = re.search(r"    if TYPE_CHECKING:  # the constructor[^\n]*\n\n(.*?\) -> None: \.\.\.\n)", source, re.S)
    assert block is not None
    assert block.group(1) == typed_constructor(inspect.signature(CUCRL).parameters.values()) + "\n"


def test_it_is_in_the_registry_and_in_compare_when_named():
    import sb3_tripleqa
    from sb3_tripleqa.lab import compare
    from sb3_tripleqa.lab.zoo import hyperparams_file

    assert sb3_tripleqa.ALGORITHMS["c_ucrl"] == "CUCRL" and "CUCRL" in sb3_tripleqa.__all__
    assert "c-ucrl" in compare.METHODS and "c-ucrl" in compare.OPT_IN_METHODS
    assert hyperparams_file("c_ucrl").exists()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # 500 steps: maybe over the limit, and said so
        records = compare.run_compare(
            "garnet-ergodic-h", methods=["c-ucrl"], steps=500, seeds=1, log_points=2, eval_steps=100, workers=1
        )
    assert [r["method"] for r in records] == ["c-ucrl"]
    assert records[0]["deployed_policy"] == "stochastic" and records[0]["steps_run"] == 500


def test_without_a_safe_policy_it_learns_the_least_cost_policy_instead_of_locking_in():
    """
    Every cost at least 0.2 and a limit of 0.1: no epoch's pessimistic LP is feasible, and every epoch plays the safe
    policy, here the learned one. After 6,000 steps its exact cost on the true model is the least cost (measured:
    exactly, seeds 0-2). The least pessimistic-cost policy instead kept a policy of its first epochs (every
    pessimistic cost 1, a tie): the pairs it plays get the narrow intervals (measured: 0.048 above the least cost,
    seeds 0-2).
    """
    P, R, C, _ = binding_cmdp()
    env = TabularCMDPEnv(P, R, 0.2 + 0.8 * C)
    exact = env.transition_model()
    least = solve_cmdp(TabularCMDP(exact.P, -exact.C[0], exact.C), None).costs[0]
    for seed in range(2):
        model = CUCRL("TabularPolicy", env, cost_limit=0.1, seed=seed)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the run is over its (infeasible) limit, and says so
            model.learn(6000)
        assert model.constraint_figures()["lp_fallbacks"] == model.epochs
        assert exact_policy_figures(model, exact)["costs"][0] <= least + 0.01, seed


def test_a_safe_policy_that_breaks_the_limit_is_warned_about_once_certified():
    """
    A ``safe_policy`` that always takes the costly action (cost about 0.94 against a limit of 0.3): once the costs'
    lower confidence bounds put its long-run cost over the limit, one UnsafeBaselineWarning names safe_policy; the
    truly safe policy (always the cheap action) and the learned one give none.
    """
    from sb3_tripleqa.c_ucrl.c_ucrl import UnsafeBaselineWarning

    limit = _binding()[2]
    runs = {"costly": np.tile([0.0, 1.0], (4, 1)), "cheap": np.tile([1.0, 0.0], (4, 1)), "learned": None}
    for name, safe in runs.items():
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            CUCRL("TabularPolicy", _binding()[0], cost_limit=limit, safe_policy=safe, seed=0).learn(3000)
        unsafe = [str(w.message) for w in caught if issubclass(w.category, UnsafeBaselineWarning)]
        if name == "costly":
            assert len(unsafe) == 1 and "safe_policy is not safe" in unsafe[0], unsafe
        else:
            assert unsafe == [], (name, unsafe)


def test_limits_that_no_policy_keeps_are_warned_about_once_certified():
    """
    Two costs C and 1 − C (every policy's costs add up to 1) with limits 0.3 and 0.1: no policy keeps both; once the
    costs' lower confidence bounds make the LP of the known model infeasible, one UnsafeBaselineWarning says so.
    Limits 0.5 and 0.8 (feasible) give none.
    """
    from sb3_tripleqa.c_ucrl.c_ucrl import UnsafeBaselineWarning

    P, R, C, _ = binding_cmdp()
    for limits, expected in (([0.3, 0.1], 1), ([0.5, 0.8], 0)):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            env = TabularCMDPEnv(P, R, np.stack([C, 1.0 - C]))
            CUCRL("TabularPolicy", env, cost_limit=limits, seed=0).learn(3000)
        infeasible = [str(w.message) for w in caught if issubclass(w.category, UnsafeBaselineWarning)]
        assert len(infeasible) == expected, (limits, infeasible)
        assert all("no policy keeps cost_limit" in text for text in infeasible)


def test_the_environments_own_model_is_checked_against_the_limits_and_the_given_transitions():
    """
    An environment with one cost and two limits: the error names the count at construction, not at the first step.
    Transitions of the right shape that are not the environment's (another Dirichlet draw): a warning says they
    differ and are planned with; the environment's own P gives none.
    """
    P, R, C, limit = binding_cmdp()
    with pytest.raises(ValueError, match=r"transition_model\(\) has 1 cost\(s\), but cost_limit gives 2 limit"):
        CUCRL("TabularPolicy", TabularCMDPEnv(P, R, C), cost_limit=[0.3, 0.4])
    other = np.random.default_rng(5).dirichlet(np.ones(4), size=(4, 2))
    with pytest.warns(UserWarning, match=r"differ from the environment's transition_model\(\)"):
        model = CUCRL("TabularPolicy", TabularCMDPEnv(P, R, C), cost_limit=limit, transitions=other)
    np.testing.assert_array_equal(model.transitions, other)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        CUCRL("TabularPolicy", TabularCMDPEnv(P, R, C), cost_limit=limit, transitions=P)
