"""The gymnasium and PettingZoo envs: conformance, agreement with the model and with each other."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test
from pettingzoo.utils import parallel_to_aec
from stable_baselines3 import A2C, DQN
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from sb3_tripleqa.envs import (
    GRID_WORLD_ID,
    MULTI_GRID_CTDE_ID,
    MULTI_GRID_JOINT_ID,
    UP,
    GridWorldEnv,
    MultiGridWorldEnv,
    TabularCMDPEnv,
    default_grid_map,
    encode_joint_action,
    encode_joint_state,
    parallel_env,
    sample_next_state,
    single_agent_model,
    world_step,
)
from sb3_tripleqa.oracle import solve_cmdp

GM = default_grid_map()


def _conformance(env: gym.Env) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gym_check_env(env, skip_render_check=True)
        sb3_check_env(env, warn=False)


def test_grid_world_checkers():
    _conformance(GridWorldEnv())
    _conformance(GridWorldEnv(render_mode="ansi", home_index=3))
    env = gym.make(GRID_WORLD_ID)
    assert env.spec.max_episode_steps is None
    _conformance(env.unwrapped)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gym_check_env(gym.make(GRID_WORLD_ID, render_mode="ansi").unwrapped)


def test_grid_world_spaces_and_attributes():
    env = GridWorldEnv()
    obs, info = env.reset(seed=0)
    assert obs == GM.state_of((10, 6)) and info == {}
    assert env.observation_space == gym.spaces.Discrete(100)
    assert env.action_space == gym.spaces.Discrete(4)
    assert env.positions.dtype == np.int64 and env.positions.shape == (1,)
    assert env.homes.tolist() == [95] and env.no_overlap is False and env.grid_map is GM
    obs, reward, terminated, truncated, info = env.step(UP)
    assert isinstance(obs, int) and isinstance(reward, float) and isinstance(info["cost"], float)
    assert terminated is False and truncated is False
    assert obs == int(env.positions[0])
    with pytest.raises(ValueError):
        env.step(4)


def test_grid_world_never_terminates_and_max_episode_steps_truncates():
    env = gym.make(GRID_WORLD_ID, max_episode_steps=50)
    env.reset(seed=3)
    for t in range(50):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        assert not terminated
        assert truncated == (t == 49)


def test_grid_world_render():
    env = GridWorldEnv(render_mode="ansi")
    env.reset(seed=0)
    picture = env.render()
    lines = picture.splitlines()
    assert len(lines) == 12 and lines[1] == "#.X.X.GX...#" and lines[10] == "#SSSSSASSSS#"


def _cell_pixels(frame: np.ndarray, cell: tuple[int, int], cell_size: int = 24) -> np.ndarray:
    row, col = cell
    return frame[row * cell_size : (row + 1) * cell_size, col * cell_size : (col + 1) * cell_size]


@pytest.mark.parametrize("make", [GridWorldEnv, lambda **kw: MultiGridWorldEnv(n_agents=2, **kw)])
def test_rgb_array_frames_show_the_map_and_follow_the_agents(make):
    env = make(render_mode="rgb_array")
    assert "rgb_array" in env.metadata["render_modes"] and "ansi" in env.metadata["render_modes"]
    env.reset(seed=0)
    frame = env.render()
    assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8 and frame.shape == (288, 288, 3)
    # walls, an obstacle, the goal and a free cell have different colors; the home cell shows an agent
    wall, obstacle = _cell_pixels(frame, (0, 0)), _cell_pixels(frame, (1, 2))
    goal, free = _cell_pixels(frame, GM.goal), _cell_pixels(frame, (5, 5))
    centre = (12, 12)
    colors = {tuple(block[centre]) for block in (wall, obstacle, goal, free, _cell_pixels(frame, (10, 6)))}
    assert len(colors) == 5
    agent_color = tuple(_cell_pixels(frame, (10, 6))[centre])
    actions = {"robot_0": UP, "robot_1": UP} if isinstance(env, MultiGridWorldEnv) else UP
    while int(env.positions[0]) == GM.state_of((10, 6)):  # up, unless it slips
        env.step(actions)
    moved = env.render()
    assert moved.shape == frame.shape and not np.array_equal(moved, frame)
    assert tuple(_cell_pixels(moved, GM.cell_of(int(env.positions[0])))[centre]) == agent_color
    assert tuple(_cell_pixels(moved, (10, 6))[centre]) != agent_color
    np.testing.assert_array_equal(_cell_pixels(moved, GM.goal), goal)  # the map itself is unchanged
    # the text picture is as before
    text_env = make(render_mode="ansi")
    text_env.reset(seed=0)
    assert isinstance(text_env.render(), str)


@pytest.mark.parametrize("env_id", [GRID_WORLD_ID, MULTI_GRID_CTDE_ID, MULTI_GRID_JOINT_ID])
def test_sb3_one_liner_builds_every_registered_id_and_learns(env_id):
    """SB3 makes an env given by id with ``render_mode="rgb_array"`` (for video recording)."""
    env = gym.make(env_id, render_mode="rgb_array")
    algorithm = DQN if isinstance(env.action_space, gym.spaces.Discrete) else A2C  # DQN: Discrete actions only
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = algorithm("MlpPolicy", env_id, seed=0)
        model.learn(300)
    assert model.num_timesteps >= 300
    frames = model.get_env().get_images()
    assert len(frames) == 1 and frames[0].dtype == np.uint8 and frames[0].shape == (288, 288, 3)


def test_grid_world_randomness_contract():
    """A loop drawing rng.random(1) per step from the same generator reproduces the env."""
    env = GridWorldEnv()
    env.reset(seed=123)
    rng = np.random.default_rng(123)
    positions = env.homes.copy()
    rewards, costs = np.empty(1), np.empty(1)
    world = GM.arrays(env.homes, False)
    action_rng = np.random.default_rng(0)
    for _ in range(3000):
        a = int(action_rng.integers(4))
        obs, reward, _, _, info = env.step(a)
        world.uniforms[:] = rng.random(1)
        world_step(world, positions, np.array([a]), rewards, costs)
        assert obs == positions[0] and reward == rewards[0] and info["cost"] == costs[0]


@pytest.mark.parametrize("cell, action", [((5, 5), 0), ((2, 6), 0), ((10, 1), 1), ((2, 4), 0)])
def test_grid_world_empirical_frequencies_match_model(cell, action):
    model = single_agent_model()
    env = GridWorldEnv()
    env.reset(seed=7)
    s = GM.state_of(cell)
    n = 4000
    counts = np.zeros(100)
    reward_sum = cost_sum = 0.0
    for _ in range(n):
        env.positions[0] = s
        s_next, reward, _, _, info = env.step(action)
        counts[s_next] += 1
        reward_sum += reward
        cost_sum += info["cost"]
    p = model.P[s, action]
    assert np.all(counts[p == 0] == 0)
    std = np.sqrt(p * (1 - p) / n)
    assert np.all(np.abs(counts / n - p) <= 5 * std + 1e-3)
    assert reward_sum / n == pytest.approx(model.R[s, action], abs=0.01)
    assert cost_sum / n == pytest.approx(model.C[0, s, action], abs=0.01)


def test_grid_world_equals_multi_grid_with_one_agent():
    single = GridWorldEnv()
    multi = MultiGridWorldEnv(n_agents=1, interaction="none")
    obs_s, _ = single.reset(seed=42)
    obs_m, _ = multi.reset(seed=42)
    assert obs_s == obs_m["robot_0"]
    action_rng = np.random.default_rng(1)
    goal_arrivals = 0
    model_policy = solve_cmdp(single_agent_model(), 0.15).policy.argmax(axis=1)
    for t in range(3000):
        a = int(model_policy[obs_s]) if t % 3 else int(action_rng.integers(4))
        obs_s, r_s, _, _, info_s = single.step(a)
        obs_m, r_m, term_m, trunc_m, info_m = multi.step({"robot_0": a})
        assert obs_s == obs_m["robot_0"] and r_s == r_m["robot_0"] and info_s["cost"] == info_m["robot_0"]["cost"]
        assert not term_m["robot_0"] and not trunc_m["robot_0"]
        goal_arrivals += r_s == 1.0
    assert goal_arrivals > 10


def test_multi_grid_spaces_cached_and_attributes():
    env = MultiGridWorldEnv(n_agents=3, interaction="no-overlap")
    obs, infos = env.reset(seed=0)
    assert env.agents == ["robot_0", "robot_1", "robot_2"]
    assert obs == {"robot_0": 95, "robot_1": 94, "robot_2": 96}
    assert infos == {agent: {} for agent in env.agents}
    for agent in env.possible_agents:
        assert env.observation_space(agent) is env.observation_space(agent)
        assert env.action_space(agent) is env.action_space(agent)
        assert env.observation_space(agent).n == 100 and env.action_space(agent).n == 4
    assert env.no_overlap and env.homes.tolist() == [95, 94, 96] and env.positions.dtype == np.int64
    assert env.cost_limit == pytest.approx(0.45)
    assert env.state().tolist() == [95, 94, 96]
    assert env.joint_state() == encode_joint_state([95, 94, 96], 100)
    assert MultiGridWorldEnv(2, "no_overlap").no_overlap


def test_multi_grid_validation():
    with pytest.raises(ValueError, match="start cells"):
        MultiGridWorldEnv(n_agents=11)
    with pytest.raises(ValueError, match="interaction"):
        MultiGridWorldEnv(n_agents=2, interaction="bump")
    env = MultiGridWorldEnv(n_agents=2)
    with pytest.raises(RuntimeError, match="reset"):
        env.step({"robot_0": 0, "robot_1": 0})
    env.reset(seed=0)
    with pytest.raises(KeyError, match="robot_1"):
        env.step({"robot_0": 0})
    with pytest.raises(ValueError, match="max_entries"):
        MultiGridWorldEnv(n_agents=3).transition_model()
    with pytest.raises(ValueError, match="no-overlap"):
        MultiGridWorldEnv(n_agents=2, interaction="no-overlap").team_models()


@pytest.mark.parametrize("n_agents", [1, 2, 3])
@pytest.mark.parametrize("interaction", ["none", "no-overlap"])
def test_pettingzoo_conformance(n_agents, interaction):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the API test reports problems as warnings
        parallel_api_test(MultiGridWorldEnv(n_agents=n_agents, interaction=interaction), num_cycles=300)
        parallel_seed_test(lambda: parallel_env(n_agents=n_agents, interaction=interaction), num_cycles=300)


@pytest.mark.parametrize("n_agents", [1, 3])
@pytest.mark.parametrize("interaction", ["none", "no-overlap"])
def test_pettingzoo_aec_conformance_after_parallel_to_aec(n_agents, interaction):
    env = MultiGridWorldEnv(n_agents=n_agents, interaction=interaction)
    observations, _ = env.reset(seed=0)
    space = env.observation_space("robot_0")
    assert all(type(obs) is np.int64 and space.contains(obs) for obs in observations.values())
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        api_test(parallel_to_aec(MultiGridWorldEnv(n_agents=n_agents, interaction=interaction)), num_cycles=300)


def test_multi_grid_max_cycles_truncates():
    env = MultiGridWorldEnv(n_agents=2, max_cycles=5)
    env.reset(seed=0)
    for t in range(5):
        _, _, terminations, truncations, _ = env.step({a: 0 for a in env.agents})
        assert not any(terminations.values())
        assert all(truncations.values()) == (t == 4)
    assert env.agents == []


def test_no_overlap_never_shares_a_cell():
    env = MultiGridWorldEnv(n_agents=3, interaction="no-overlap")
    obs, _ = env.reset(seed=5)
    policy = solve_cmdp(single_agent_model(), 0.15).policy.argmax(axis=1)
    rng = np.random.default_rng(0)
    goal_arrivals = 0
    for _ in range(5000):
        actions = {
            agent: int(policy[obs[agent]]) if rng.random() < 0.8 else int(rng.integers(4)) for agent in env.agents
        }
        obs, rewards, _, _, _ = env.step(actions)
        assert len(set(env.positions.tolist())) == 3
        assert GM.goal_state not in env.positions
        goal_arrivals += sum(r == 1.0 for r in rewards.values())
    assert goal_arrivals > 20


def test_multi_grid_empirical_frequencies_match_joint_model():
    env = MultiGridWorldEnv(n_agents=2, interaction="no-overlap")
    model = env.transition_model()
    env.reset(seed=11)
    start = np.array([GM.state_of((7, 5)), GM.state_of((7, 6))])
    actions = {"robot_0": 3, "robot_1": 2}  # towards each other
    row = encode_joint_state(start, 100) * 16 + encode_joint_action([3, 2])
    p = model.transition_matrix()[row].toarray().ravel()
    n = 4000
    counts = np.zeros(10_000)
    team_reward = team_cost = 0.0
    for _ in range(n):
        env.positions[:] = start
        _, rewards, _, _, infos = env.step(actions)
        counts[env.joint_state()] += 1
        team_reward += sum(rewards.values())
        team_cost += sum(info["cost"] for info in infos.values())
    assert np.all(counts[p == 0] == 0)
    assert np.all(np.abs(counts / n - p) <= 5 * np.sqrt(p * (1 - p) / n) + 1e-3)
    s_joint, a_joint = divmod(row, 16)
    assert team_reward / n == pytest.approx(model.R[s_joint, a_joint], abs=0.01)
    assert team_cost / n == pytest.approx(model.C[0, s_joint, a_joint], abs=0.01)


def test_multi_grid_team_models():
    env = MultiGridWorldEnv(n_agents=2)
    models = env.team_models()
    assert len(models) == 2
    assert models[1].initial_distribution[GM.state_of((10, 5))] == 1.0


# ----------------------------------------------------------------------------------------------
# TabularCMDPEnv
# ----------------------------------------------------------------------------------------------


def _small_arrays():
    rng = np.random.default_rng(0)
    P = rng.random((5, 3, 5))
    P[P < 0.4] = 0.0
    P[:, :, 0] += 0.1
    P /= P.sum(axis=2, keepdims=True)
    R = rng.random((5, 3))
    C = (rng.random((5, 3, 5)) < 0.3).astype(float)
    return P, R, C


def test_tabular_env_checkers_and_model():
    P, R, C = _small_arrays()
    env = TabularCMDPEnv(P, R, C, initial_distribution=np.full(5, 0.2))
    _conformance(env)
    _conformance(TabularCMDPEnv.from_model(single_agent_model()))
    model = env.transition_model()
    np.testing.assert_allclose(model.R, R)
    np.testing.assert_allclose(model.C[0], (P * C).sum(axis=2))
    assert env.cum_p.shape == (5, 3, 5) and env.cost_table.shape == (1, 5, 3, 5)


def test_tabular_env_from_model_round_trip():
    single = single_agent_model()
    env = TabularCMDPEnv.from_model(single)
    model = env.transition_model()
    np.testing.assert_allclose(model.P, single.P)
    np.testing.assert_allclose(model.R, single.R)
    np.testing.assert_allclose(model.C, single.C)
    obs, _ = env.reset(seed=0)
    assert obs == GM.state_of((10, 6))


def test_tabular_env_validation():
    P, R, C = _small_arrays()
    bad = P.copy()
    bad[2, 1, 0] += 0.1
    with pytest.raises(ValueError, match=r"P\[2, 1, :\]"):
        TabularCMDPEnv(bad, R, C)
    with pytest.raises(ValueError, match="shape"):
        TabularCMDPEnv(P[:, :, :4], R, C)
    with pytest.raises(ValueError, match="R must have shape"):
        TabularCMDPEnv(P, R[:, :2], C)
    with pytest.raises(ValueError, match="C must have shape"):
        TabularCMDPEnv(P, R, C[:, :2])
    with pytest.raises(ValueError, match="nonnegative"):
        TabularCMDPEnv(-P, R, C)


def test_tabular_env_sampling_matches_p():
    P, R, C = _small_arrays()
    env = TabularCMDPEnv(P, R, C)
    env.reset(seed=2)
    n = 4000
    counts = np.zeros(5)
    for _ in range(n):
        env.current_state[0] = 3
        s_next, reward, _, _, info = env.step(1)
        counts[s_next] += 1
        assert reward == R[3, 1] and info["cost"] == C[3, 1, s_next]
    p = P[3, 1]
    assert np.all(counts[p == 0] == 0)
    assert np.all(np.abs(counts / n - p) <= 5 * np.sqrt(p * (1 - p) / n) + 1e-3)


def test_tabular_env_several_constraints():
    P, R, C = _small_arrays()
    costs = np.stack([C, 1 - C])
    env = TabularCMDPEnv(P, R, costs)
    env.reset(seed=0)
    _, _, _, _, info = env.step(0)
    assert isinstance(info["cost"], np.ndarray) and info["cost"].shape == (2,)
    assert info["cost"].sum() == 1.0
    assert env.transition_model().n_constraints == 2
    env_sa = TabularCMDPEnv(P, R, np.stack([R, R]))
    assert env_sa.cost_table.shape == (2, 5, 3, 5)


def test_sample_next_state_never_picks_zero_probability():
    from sb3_tripleqa.envs.tabular import _cumulative

    P = np.array([[[0.0, 0.5, 0.0, 0.5, 0.0, 0.0]]])
    cum = _cumulative(P)[0, 0]
    assert cum.tolist() == [0.0, 0.5, 0.5, 1.0, 1.0, 1.0]
    assert sample_next_state(cum, 0.0) == 1
    assert sample_next_state(cum, 0.4999) == 1
    assert sample_next_state(cum, 0.5) == 3
    assert sample_next_state(cum, np.nextafter(1.0, 0.0)) == 3
    P = np.array([[[1 / 3, 1 / 3, 1 / 3, 0.0]]])
    assert sample_next_state(_cumulative(P)[0, 0], np.nextafter(1.0, 0.0)) == 2


def test_from_toy_text_frozen_lake():
    base = gym.make("FrozenLake-v1")
    holes = {5, 7, 11, 12}
    env = TabularCMDPEnv.from_toy_text(base, lambda s, a, s_next: float(s_next in holes))
    _conformance(env)
    model = env.transition_model()
    np.testing.assert_allclose(model.P.sum(axis=2), 1.0)
    # terminal transitions restart from the initial state 0: holes and the goal are never entered
    assert model.P[:, :, sorted(holes | {15})].max() == 0.0
    # reaching the goal from 14 by RIGHT (prob 1/3 when slippery) pays 1
    assert model.R[14, 2] == pytest.approx(1 / 3)
    assert model.C[0, 14, 2] == pytest.approx(0.0)
    assert model.C[0, 6, 2] == pytest.approx(1 / 3)  # (1, 2) RIGHT -> hole (1, 3) with prob 1/3
    unconstrained = solve_cmdp(model, None)
    constrained = solve_cmdp(model, 0.5 * unconstrained.cost)
    assert 0 < constrained.reward < unconstrained.reward
    assert constrained.cost == pytest.approx(0.5 * unconstrained.cost, abs=1e-7)


def test_from_toy_text_cliff_walking():
    base = gym.make("CliffWalking-v1")
    start, goal, up, right, down = 36, 47, 0, 1, 2

    def fell(s, a, s_next):
        """CliffWalking sends a fall back to the start without terminating."""
        legit = (s == 24 and a == down) or (s == start and a != right)
        return float(s_next == start and not legit)

    env = TabularCMDPEnv.from_toy_text(base, fell)
    _conformance(env)
    model = env.transition_model()
    np.testing.assert_allclose(model.P.sum(axis=2), 1.0)
    assert model.P[35, down, start] == 1.0  # the goal is terminal: restart at the start
    assert model.P[:, :, goal].max() == 0.0
    assert model.R[start, right] == -100.0 and model.C[0, start, right] == 1.0
    assert model.R[30, down] == -100.0 and model.C[0, 30, down] == 1.0
    assert model.R[start, up] == -1.0 and model.C[0, start, up] == 0.0
    solution = solve_cmdp(model, 0.0)  # every step pays -1 unless it falls
    assert solution.reward == pytest.approx(-1.0, abs=1e-9) and solution.cost == pytest.approx(0.0, abs=1e-9)
