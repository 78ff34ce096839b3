"""
Exploration that finds far rewards (issue 20, item 1): the bonus in the reward target alone
(``bonus_target="reward"``), its default scale per policy, and the suite's hard-exploration families.
"""

from __future__ import annotations

import contextlib
import hashlib
import pathlib
import signal
import warnings
from collections.abc import Iterator

import gymnasium as gym
import numpy as np
import pytest

from sb3_tripleqa import TripleQA
from sb3_tripleqa.cmdp import TabularCMDP
from sb3_tripleqa.envs import MULTI_GRID_CTDE_ID, TabularCMDPEnv
from sb3_tripleqa.lab.cli import build_parser
from sb3_tripleqa.lab.suite import case_by_name, frozenlake_env, maze_model, riverswim_model, suite_cases
from sb3_tripleqa.tripleqa.hyperparameters import DEFAULT_BONUS_SCALE

#: The suite's hard-exploration families.
HARD_FAMILIES = ("riverswim", "maze", "frozenlake6")


def _one_action_env(seed: int = 0) -> TabularCMDPEnv:
    """A random 4-state CMDP with a single action: every run takes the same path, whatever its tables."""
    rng = np.random.default_rng(seed)
    P = rng.dirichlet(np.ones(4), size=(4, 1))
    return TabularCMDPEnv(P, rng.random((4, 1)), rng.random((1, 4, 1)), cost_limit=0.5)


def test_bonus_scale_none_is_the_default_scale_for_one_agent_and_no_bonus_per_agent():
    single = TripleQA("TabularPolicy", _one_action_env(), seed=0)
    assert single.bonus_scale is None and single.bonus_target == "reward"
    single.learn(200)
    assert single.bonus_scale == DEFAULT_BONUS_SCALE
    assert single.rule().bonus_scale == DEFAULT_BONUS_SCALE
    given = TripleQA("TabularPolicy", _one_action_env(), seed=0, bonus_scale=0.01)
    given.learn(200)
    assert given.bonus_scale == 0.01
    fleet = TripleQA("MultiAgentTabularPolicy", gym.make(MULTI_GRID_CTDE_ID, n_agents=2), seed=0)
    fleet.learn(200)
    assert fleet.bonus_scale == 0.0


def test_a_model_saved_before_its_first_learn_resolves_the_bonus_at_its_first_learn(tmp_path):
    model = TripleQA("TabularPolicy", _one_action_env(), seed=0)
    model.save(tmp_path / "m.zip")
    loaded = TripleQA.load(tmp_path / "m.zip", env=_one_action_env())
    assert loaded.bonus_scale is None
    loaded.learn(200)
    assert loaded.bonus_scale == DEFAULT_BONUS_SCALE


@pytest.mark.parametrize("seed", [0, 1])
def test_the_defaults_find_the_far_reward_of_a_riverswim_chain_that_no_bonus_never_finds(seed):
    """RiverSwim of 12 states, 300,000 steps: without a bonus the learner settles for the small reward at the
    left end (21% of the optimum); the defaults reach the far end and most of the optimum, under the limit."""
    case = case_by_name("riverswim-a")
    lp = case.ground_truth().reward
    limit = float(case.cost_limit()[0])
    shares = {}
    for name, settings in (("defaults", {}), ("no bonus", {"bonus_scale": 0.0})):
        model = TripleQA("TabularPolicy", case.make_env(), cost_limit=limit, seed=seed, **settings)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model.learn(300_000)
        figures = model.constraint_figures()
        shares[name] = figures["avg_reward"] / lp
        assert figures["avg_cost"][0] <= limit + 0.005
    assert shares["no bonus"] < 0.3
    assert shares["defaults"] > 0.85


def test_the_suite_has_hard_exploration_cases_on_the_tune_and_the_held_out_side():
    for split in ("tune", "heldout"):
        names = [case.name for case in suite_cases(split)]
        for family in HARD_FAMILIES:
            assert any(name.startswith(family + "-") for name in names), (split, family)


@pytest.mark.parametrize("name", [c.name for c in suite_cases() if c.name.split("-")[0] in HARD_FAMILIES])
def test_each_hard_exploration_case_has_a_binding_limit_between_its_least_and_its_unconstrained_cost(name):
    case = case_by_name(name)
    truth = case.ground_truth()
    limit = case.cost_limit()
    assert np.all(truth.min_costs < limit) and np.all(limit < truth.unconstrained_costs)
    assert truth.reward < truth.unconstrained_reward - 1e-6  # the limit binds: a constrained problem
    assert np.all(truth.costs <= limit + 1e-9)


def test_riverswim_model_is_the_chain_it_describes():
    model = riverswim_model(6, cost_layout="ramp")
    assert isinstance(model, TabularCMDP)
    np.testing.assert_allclose(model.P.sum(axis=2), 1.0)
    assert model.P[0, 0, 0] == 1.0 and model.P[3, 0, 2] == 1.0  # drifting left
    assert model.P[3, 1, 4] == pytest.approx(0.35) and model.P[3, 1, 2] == pytest.approx(0.05)
    assert model.R[0, 0] == 0.05 and model.R[5, 1] == 1.0 and model.R.sum() == pytest.approx(1.05)
    np.testing.assert_allclose(model.C[0, :, 1], np.arange(6) / 5)
    with pytest.raises(ValueError, match="cost_layout"):
        riverswim_model(6, cost_layout="left")


def test_maze_model_is_deterministic_and_its_goal_is_reached_from_the_start():
    model = maze_model(seed=2, rows=8, cols=8, hazards=0.2)
    again = maze_model(seed=2, rows=8, cols=8, hazards=0.2)
    np.testing.assert_array_equal(model.P, again.P)
    assert set(np.unique(model.P)) <= {0.0, 1.0}  # deterministic moves
    assert model.initial_distribution[0] == 1.0
    goal_moves = np.argwhere(model.R == 1.0)
    assert len(goal_moves) > 0
    for s, a in goal_moves:  # entering the goal puts the agent back at the start
        assert model.P[s, a, 0] == 1.0
    assert model.R[0, 0] == 0.02  # the distractor


# --- bad arguments of the hard-exploration builders: a clear error before any work, never a hang

#: A bound on a builder's call that used to loop forever; generous for a busy 2-core machine (a draw takes µs).
HANG_GUARD_S = 120


@contextlib.contextmanager
def _hang_guard(seconds: int = HANG_GUARD_S) -> Iterator[None]:
    """Fail (not hang) a call that does not return within ``seconds``: SIGALRM raises in the main thread."""

    def _raise(signum: int, frame: object) -> None:
        raise TimeoutError(f"no return within {seconds} s: the call loops")

    previous = signal.signal(signal.SIGALRM, _raise)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


@pytest.mark.parametrize("n_states", [0, 1, 2.5, True, -3])
def test_riverswim_model_refuses_a_chain_of_fewer_than_two_states_or_a_fractional_length(n_states):
    with pytest.raises((TypeError, ValueError), match="n_states"):
        riverswim_model(n_states)


@pytest.mark.parametrize("probabilities", [dict(up=0.9, down=0.2), dict(up=-0.1), dict(down=float("nan"))])
def test_riverswim_model_refuses_swim_probabilities_that_are_not_a_distribution(probabilities):
    with pytest.raises(ValueError, match="up|down"):
        riverswim_model(5, **probabilities)


@pytest.mark.parametrize("walls", [1.0, 0.999, float("nan"), -0.1, 1.5])
def test_maze_model_refuses_a_wall_share_that_cannot_be_drawn_instead_of_redrawing_forever(walls):
    with _hang_guard(), pytest.raises(ValueError, match="walls"):
        maze_model(0, rows=8, cols=8, walls=walls)


def test_maze_model_gives_up_with_an_error_when_no_draw_connects_the_goal():
    """A wall share in range but so high that no draw of a 12x12 grid connects the corners: a bounded search."""
    with _hang_guard(), pytest.raises(ValueError, match="walls"):
        maze_model(0, rows=12, cols=12, walls=0.9)


@pytest.mark.parametrize(
    "size", [dict(rows=1, cols=1), dict(rows=0, cols=3), dict(rows=3, cols=-1), dict(rows=2.5, cols=3)]
)
def test_maze_model_refuses_a_grid_without_room_for_a_start_and_a_goal(size):
    with pytest.raises((TypeError, ValueError), match="rows|cols"):
        maze_model(0, **size)


@pytest.mark.parametrize("shares", [dict(hazards=-0.5), dict(hazards=1.5), dict(distractor=float("inf"))])
def test_maze_model_refuses_a_hazard_share_outside_0_1_or_a_distractor_that_is_not_finite(shares):
    with pytest.raises(ValueError, match="hazards|distractor"):
        maze_model(0, rows=4, cols=4, **shares)


@pytest.mark.parametrize(
    ("size", "digest"),
    [(dict(seed=2, rows=8, cols=8), "d4684611178d7df7"), (dict(seed=5, rows=10, cols=10), "aad41d4aa4d29c8a")],
)
def test_maze_model_of_the_suite_s_arguments_is_the_maze_drawn_before_the_checks(size, digest):
    """The suite's mazes (maze-a, maze-b) are unchanged by the checks: their arrays' digest as first recorded."""
    model = maze_model(hazards=0.2, **size)
    assert hashlib.sha256(model.P.tobytes() + model.R.tobytes() + model.C.tobytes()).hexdigest()[:16] == digest


# --- bonus_scale=None once the first learn() has derived κ


def _trained(tmp_path: pathlib.Path) -> pathlib.Path:
    model = TripleQA("TabularPolicy", _one_action_env(), seed=0)
    model.learn(200)
    path = tmp_path / "trained.zip"
    model.save(path)
    return path


def test_load_with_bonus_scale_none_after_the_first_learn_is_refused_with_a_clear_error(tmp_path):
    path = _trained(tmp_path)
    with pytest.raises(ValueError, match=r"bonus_scale=None .*first learn\(\).*0\.006"):
        TripleQA.load(path, env=_one_action_env(), bonus_scale=None)
    loaded = TripleQA.load(path, env=_one_action_env())  # the file lost nothing
    assert loaded.bonus_scale == DEFAULT_BONUS_SCALE


def test_bonus_scale_set_to_none_after_the_first_learn_is_refused_by_the_next_learn_with_a_clear_error(tmp_path):
    model = TripleQA.load(_trained(tmp_path), env=_one_action_env())
    steps = model.num_timesteps
    model.bonus_scale = None
    with pytest.raises(ValueError, match=r"bonus_scale=None"):
        model.learn(100, reset_num_timesteps=False)
    assert model.num_timesteps == steps  # refused before any step


def test_train_help_states_bonus_target_s_default_once():
    text = " ".join(build_parser()._subparsers._group_actions[0].choices["train"].format_help().split())
    entry = text.split("--bonus-target {both,reward}")[-1].split("--tightness")[0]
    assert entry.count("default") == 1, entry


# --- FrozenLake of a map of its own


@pytest.mark.parametrize(
    "desc",
    [
        ("SX", "FG"),  # a cell that is not S, F, H or G
        ("SFF", "FG"),  # ragged rows
        "SFFG",  # a string, not one string per row
        (),  # no rows
        ("FF", "FG"),  # no start
        ("SF", "SG"),  # two starts
        ("SF", "FF"),  # no goal
    ],
)
def test_frozenlake_env_refuses_a_map_that_is_not_rows_of_sfhg_with_one_start_and_a_goal(desc):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # gymnasium's divide by zero of a map without a start is not the message
        with pytest.raises(ValueError, match="desc"):
            frozenlake_env(desc=desc)


def test_frozenlake_env_refuses_an_unknown_map_name_naming_gymnasium_s_maps():
    with pytest.raises(ValueError, match=r"map_name.*4x4.*8x8"):
        frozenlake_env(map_name="5x5")


def test_frozenlake_env_of_a_valid_map_of_its_own_has_one_state_per_cell():
    env = frozenlake_env(desc=["SF", "HG"])
    assert env.observation_space.n == 4
