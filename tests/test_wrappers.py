"""The wrappers: cost signals for single-agent envs, joint-space and per-agent views of PettingZoo envs."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.utils.env_checker import check_env as gym_check_env
from pettingzoo import ParallelEnv
from pettingzoo.test import parallel_api_test
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from sb3_tripleqa import TripleQA
from sb3_tripleqa.common import core
from sb3_tripleqa.common.contract import VIEW_AGENTS, VIEW_JOINT
from sb3_tripleqa.common.policies import MultiAgentTabularPolicy, TabularPolicy
from sb3_tripleqa.envs import (
    GridWorldEnv,
    MultiGridWorldEnv,
    decode_joint_action,
    decode_joint_state,
    encode_joint_action,
    encode_joint_state,
)
from sb3_tripleqa.oracle import TabularCMDP, solve_team_cmdp
from sb3_tripleqa.wrappers import (
    CostFunctionWrapper,
    JointSpaceTooLargeError,
    JointSpaceWrapper,
    PerAgentWrapper,
    SafetyGymnasiumAdapter,
    TablesTooLargeError,
    decode_joint_index,
    encode_joint_index,
    tripleqa_table_bytes,
)

AGENT_KEYS = ("cost", "agent_rewards", "agent_costs", "agent_infos")


def _conformance(env: gym.Env) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gym_check_env(env, skip_render_check=True)
        sb3_check_env(env, warn=False)


# ---------------------------------------------------------------------------------------- test envs
class SixTupleEnv(gym.Env):
    """Safety-Gymnasium's step signature: (obs, reward, cost, terminated, truncated, info)."""

    def __init__(self, n_costs: int | None = None, n_returned: int = 6) -> None:
        self.observation_space = spaces.Discrete(5)
        self.action_space = spaces.Discrete(2)
        self.n_costs = n_costs
        self.n_returned = n_returned
        self.state = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.state = 0
        return self.state, {"native": True}

    def step(self, action):
        self.state = (self.state + 1 + int(action)) % 5
        reward = 0.1 * self.state
        cost = np.float32(0.5 * int(action)) if self.n_costs is None else np.arange(self.n_costs) + float(action)
        result = (self.state, reward, cost, self.state == 4, False, {"native": True, "state": self.state})
        return result if self.n_returned == 6 else result[:2] + result[3:]


class TinyTeamEnv(ParallelEnv):
    """
    Three agents with different Discrete sizes (and space starts), deterministic: agent i moves from s to
    (s + a) mod n_obs_i, earns 0.1 (i + 1) a and pays a cost when a == 0 (an m-vector when ``n_costs``).
    The actions it received are kept in ``last_actions``.
    """

    metadata = {"name": "tiny_team_v0", "render_modes": []}

    def __init__(
        self,
        n_costs: int | None = None,
        drop_cost_of: str | None = None,
        max_cycles: int = 1000,
        terminate_a_at: int | None = None,
        vanish_a_at: int | None = None,
    ):
        self.possible_agents = ["a", "b", "c"]
        self.agents: list[str] = []
        self.obs_sizes, self.act_sizes = (2, 3, 5), (3, 2, 4)
        self.obs_starts, self.act_starts = (0, 1, -2), (0, 0, 3)
        self._obs_spaces = {
            a: spaces.Discrete(n, start=s)
            for a, n, s in zip(self.possible_agents, self.obs_sizes, self.obs_starts, strict=True)
        }
        self._act_spaces = {
            a: spaces.Discrete(n, start=s)
            for a, n, s in zip(self.possible_agents, self.act_sizes, self.act_starts, strict=True)
        }
        self.n_costs = n_costs
        self.drop_cost_of = drop_cost_of
        self.max_cycles = max_cycles
        self.terminate_a_at = terminate_a_at
        self.vanish_a_at = vanish_a_at  # "a" leaves the agents after this step, without being terminated
        self.state = [0, 0, 0]
        self.last_actions: dict[str, int] = {}
        self.cycles = 0

    def observation_space(self, agent):
        return self._obs_spaces[agent]

    def action_space(self, agent):
        return self._act_spaces[agent]

    def _observations(self):
        return {a: self.state[i] + self.obs_starts[i] for i, a in enumerate(self.possible_agents) if a in self.agents}

    def reset(self, seed=None, options=None):
        self.agents = self.possible_agents[:]
        self.state = [0, 1, 2]
        self.cycles = 0
        return self._observations(), {a: {} for a in self.agents}

    def step(self, actions):
        self.last_actions = dict(actions)
        rewards, infos = {}, {}
        for agent in self.agents:
            i = self.possible_agents.index(agent)
            a = int(actions[agent]) - self.act_starts[i]
            self.state[i] = (self.state[i] + a) % self.obs_sizes[i]
            rewards[agent] = 0.1 * (i + 1) * a
            cost = float(a == 0)
            infos[agent] = {"cost": cost if self.n_costs is None else cost * (1.0 + np.arange(self.n_costs))}
            if agent == self.drop_cost_of:
                infos[agent] = {"other": 1.0}
        self.cycles += 1
        done = self.cycles >= self.max_cycles
        observations = self._observations()
        terminations = {a: a == "a" and self.cycles == self.terminate_a_at for a in self.agents}
        truncations = dict.fromkeys(self.agents, done)
        if done:
            self.agents = []
        elif terminations.get("a") or self.cycles == self.vanish_a_at:
            self.agents = ["b", "c"]
        return observations, rewards, terminations, truncations, infos


def _model(P, R, C) -> TabularCMDP:
    return TabularCMDP(P=np.array(P, dtype=float), R=np.array(R, dtype=float), C=np.array(C, dtype=float))


#: Two agents, two states, two actions each: action 1 is fast and costly. Agent 0 profits more from it,
#: so the team optimum of a tight team limit gives agent 0 the cost budget and keeps agent 1 safe.
TEAM_MODELS = (
    _model(P=[[[0.8, 0.2], [0.3, 0.7]], [[0.6, 0.4], [0.2, 0.8]]], R=[[0.1, 0.6], [0.3, 1.0]], C=[[0, 1], [0, 1]]),
    _model(P=[[[0.9, 0.1], [0.5, 0.5]], [[0.7, 0.3], [0.4, 0.6]]], R=[[0.2, 0.5], [0.2, 0.8]], C=[[0, 0.5], [0, 1]]),
)


class TeamCMDPEnv(ParallelEnv):
    """Independent agents, each sampling its own TabularCMDP (one uniform per agent and step); cost in infos."""

    metadata = {"name": "team_cmdp_v0", "render_modes": []}

    def __init__(self, models=TEAM_MODELS):
        self.possible_agents = [f"agent_{i}" for i in range(len(models))]
        self.agents: list[str] = []
        self._obs = {a: spaces.Discrete(m.n_states) for a, m in zip(self.possible_agents, models, strict=True)}
        self._act = {a: spaces.Discrete(m.n_actions) for a, m in zip(self.possible_agents, models, strict=True)}
        self._cum = [np.cumsum(m.P, axis=2).tolist() for m in models]
        self._reward = [m.R.tolist() for m in models]
        self._cost = [m.C[0].tolist() for m in models]
        self.state = [0] * len(models)
        self.np_random = None

    def observation_space(self, agent):
        return self._obs[agent]

    def action_space(self, agent):
        return self._act[agent]

    def reset(self, seed=None, options=None):
        if seed is not None or self.np_random is None:
            self.np_random, _ = seeding.np_random(seed)
        self.agents = self.possible_agents[:]
        self.state = [0] * len(self.possible_agents)
        return dict.fromkeys(self.agents, 0), {a: {} for a in self.agents}

    def step(self, actions):
        uniforms = self.np_random.random(len(self.possible_agents)).tolist()
        observations, rewards, infos = {}, {}, {}
        for i, agent in enumerate(self.agents):
            s, a = self.state[i], int(actions[agent])
            rewards[agent] = self._reward[i][s][a]
            infos[agent] = {"cost": self._cost[i][s][a]}
            cum = self._cum[i][s][a]
            s_next = 0
            while s_next < len(cum) - 1 and cum[s_next] <= uniforms[i]:
                s_next += 1
            self.state[i] = observations[agent] = s_next
        never = dict.fromkeys(self.agents, False)
        return observations, rewards, never, dict(never), infos


def test_test_envs_are_parallel_envs():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        parallel_api_test(TinyTeamEnv(), num_cycles=50)
        parallel_api_test(TeamCMDPEnv(), num_cycles=50)


# ---------------------------------------------------------------------------------------- single agent
def test_safety_gymnasium_adapter_scalar_cost():
    env = SafetyGymnasiumAdapter(SixTupleEnv())
    obs, info = env.reset(seed=0)
    assert obs == 0 and info == {"native": True}
    obs, reward, terminated, truncated, info = env.step(1)
    assert (obs, reward, terminated, truncated) == (2, pytest.approx(0.2), False, False)
    assert info["cost"] == 0.5 and type(info["cost"]) is float
    assert "costs" not in info and info["native"] is True and info["state"] == 2
    obs, reward, terminated, truncated, info = env.step(0)
    assert (obs, terminated, info["cost"]) == (3, False, 0.0)
    _conformance(SafetyGymnasiumAdapter(SixTupleEnv()))


def test_safety_gymnasium_adapter_vector_cost():
    env = SafetyGymnasiumAdapter(SixTupleEnv(n_costs=3))
    env.reset(seed=0)
    *_, info = env.step(1)
    assert info["cost"].dtype == np.float64 and info["cost"].tolist() == [1.0, 2.0, 3.0]
    assert info["costs"].tolist() == [1.0, 2.0, 3.0] and info["costs"] is not info["cost"]


def test_safety_gymnasium_adapter_beneath_gymnasium_make():
    gym.register(id="sb3_tripleqa_test/SixTuple-v0", entry_point=SixTupleEnv, max_episode_steps=None)
    made = gym.make("sb3_tripleqa_test/SixTuple-v0")
    with pytest.raises(gym.error.Error, match="five element tuple"):  # the checker rejects a 6-tuple...
        made.reset(seed=0)
        made.step(0)
    env = SafetyGymnasiumAdapter(gym.make("sb3_tripleqa_test/SixTuple-v0"))  # ...which the adapter removes
    env.reset(seed=0)
    assert env.step(1)[-1]["cost"] == 0.5
    with pytest.raises(ValueError, match="Wrap the raw environment"):
        env = SafetyGymnasiumAdapter(gym.wrappers.TimeLimit(SixTupleEnv(), 10))
        env.reset(seed=0)
        env.step(0)
    timed = gym.wrappers.TimeLimit(SafetyGymnasiumAdapter(SixTupleEnv()), 2)
    timed.reset(seed=0)
    assert timed.step(0)[3] is False and timed.step(0)[3] is True


def test_safety_gymnasium_adapter_rejects_other_step_results():
    env = SafetyGymnasiumAdapter(SixTupleEnv(n_returned=5))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="6-tuple.*5-tuple.*needs no adapter"):
        env.step(0)


def _frozen_lake():
    return gym.make("FrozenLake-v1", is_slippery=False)


def _hole_cost(env: gym.Env):
    desc = env.unwrapped.desc.ravel()
    return lambda obs, action, next_obs, reward, info: float(desc[next_obs] == b"H")


def test_cost_function_wrapper_frozen_lake():
    calls = []
    base = _frozen_lake()
    hole = _hole_cost(base)

    def cost_fn(obs, action, next_obs, reward, info):
        calls.append((obs, action, next_obs, reward))
        return hole(obs, action, next_obs, reward, info)

    env = CostFunctionWrapper(base, cost_fn)
    assert env.reset(seed=0)[0] == 0
    obs, reward, terminated, _, info = env.step(1)  # down: frozen
    assert (obs, terminated, info["cost"]) == (4, False, 0.0)
    obs, reward, terminated, _, info = env.step(0)  # left into the edge: stays
    assert (obs, terminated, info["cost"]) == (4, False, 0.0)
    obs, reward, terminated, _, info = env.step(2)  # right: the hole
    assert (obs, terminated, info["cost"]) == (5, True, 1.0)
    assert calls == [(0, 1, 4, 0.0), (4, 0, 4, 0.0), (4, 2, 5, 0.0)]
    assert env.reset(seed=0)[0] == 0 and env.step(2)[-1]["cost"] == 0.0

    vector = CostFunctionWrapper(_frozen_lake(), lambda o, a, n, r, i: np.array([n, 2 * n]))
    vector.reset(seed=0)
    info = vector.step(1)[-1]
    assert info["cost"].tolist() == [4.0, 8.0] and info["costs"].tolist() == [4.0, 8.0]
    with pytest.raises(RuntimeError, match="reset"):
        CostFunctionWrapper(_frozen_lake(), hole).step(0)


def test_tripleqa_learns_with_cost_function_and_refuses_without_cost():
    env = _frozen_lake()
    model = TripleQA("TabularPolicy", CostFunctionWrapper(env, _hole_cost(env)), cost_limit=0.15, seed=0)
    model.learn(200)
    assert model.num_timesteps == 200 and model.last_loop == "per-step"
    figures = model.constraint_figures()
    assert figures["timesteps"] == 200 and 0.0 <= figures["avg_cost"][0] <= 1.0
    with pytest.raises(KeyError, match="SafetyGymnasiumAdapter"):
        TripleQA("TabularPolicy", _frozen_lake(), cost_limit=0.15, seed=0).learn(10)


class _Interrupting:
    """A hole cost that raises ``error`` at its ``at``-th call (1-based), once."""

    def __init__(self, env: gym.Env, at: int, error: BaseException) -> None:
        self.hole, self.at, self.error, self.calls = _hole_cost(env), at, error, []

    def __call__(self, obs, action, next_obs, reward, info):
        self.calls.append((obs, action, next_obs))
        if len(self.calls) == self.at:
            raise self.error
        return self.hole(obs, action, next_obs, reward, info)


def test_cost_function_wrapper_completes_an_interrupted_step_and_interrupts_the_next():
    base = _frozen_lake()
    cost_fn = _Interrupting(base, at=2, error=KeyboardInterrupt())
    env = CostFunctionWrapper(base, cost_fn)
    env.reset(seed=0)
    assert env.step(1)[0] == 4  # down
    try:  # right: the cost function is interrupted, called again, and the step returns
        obs, _, _, _, info = env.step(2)
    except KeyboardInterrupt:
        pytest.fail("the interrupt inside the cost function was raised with the environment moved")
    assert obs == 5 and info["cost"] == 1.0 and base.unwrapped.s == 5
    assert cost_fn.calls[1:] == [(4, 2, 5), (4, 2, 5)]
    with pytest.raises(KeyboardInterrupt):  # ...and the interrupt comes before the environment moves again
        env.step(1)
    assert base.unwrapped.s == 5 and len(cost_fn.calls) == 3
    assert env.reset(seed=0)[0] == 0 and env.step(1)[0] == 4  # then all is as before
    # an interrupt held back at the last step surfaces at the next reset
    cost_fn = _Interrupting(base, at=1, error=KeyboardInterrupt())
    env = CostFunctionWrapper(_frozen_lake(), cost_fn)
    env.reset(seed=0)
    try:
        env.step(1)
    except KeyboardInterrupt:
        pytest.fail("the interrupt inside the cost function was raised with the environment moved")
    with pytest.raises(KeyboardInterrupt):
        env.reset(seed=0)


def test_cost_function_wrapper_keeps_up_with_the_environment_after_a_failed_cost():
    base = _frozen_lake()
    cost_fn = _Interrupting(base, at=1, error=ZeroDivisionError("bug in the cost"))
    env = CostFunctionWrapper(base, cost_fn)
    env.reset(seed=0)
    with pytest.raises(ZeroDivisionError):
        env.step(1)
    assert base.unwrapped.s == 4
    env.step(2)
    assert cost_fn.calls == [(0, 1, 4), (4, 2, 5)]  # the next cost starts where the environment is


def test_tripleqa_interrupted_in_a_cost_function_stays_with_the_environment():
    base = gym.make("FrozenLake-v1", is_slippery=True)
    cost_fn = _Interrupting(base, at=37, error=KeyboardInterrupt())
    model = TripleQA("TabularPolicy", CostFunctionWrapper(base, cost_fn), cost_limit=0.15, seed=0)
    with pytest.raises(KeyboardInterrupt):
        model.learn(200)
    # every step the environment made was learned, and the model's state is the environment's
    assert model.num_timesteps == 37 == model.policy.counters.numpy()[core.CNT_STEPS]
    assert int(model._last_obs[0]) == base.unwrapped.s
    model.learn(100, reset_num_timesteps=False)
    assert model.num_timesteps == 137 == model.policy.counters.numpy()[core.CNT_STEPS]


# ---------------------------------------------------------------------------------------- joint space
def test_joint_indices_follow_the_world_convention():
    sizes = (100, 100)
    for index in range(100**2):
        digits = decode_joint_index(index, sizes)
        assert digits.tolist() == decode_joint_state(index, 2, 100).tolist()
        assert encode_joint_index(digits, sizes) == index == encode_joint_state(digits, 100)
    for index in range(16):
        digits = decode_joint_index(index, (4, 4))
        assert digits.tolist() == decode_joint_action(index, 2).tolist()
        assert encode_joint_index(digits, (4, 4)) == index == encode_joint_action(digits)
    with pytest.raises(ValueError):
        encode_joint_index([0, 4], (4, 4))
    with pytest.raises(ValueError):
        decode_joint_index(16, (4, 4))


def test_joint_wrapper_round_trips_grid_and_unequal_sizes():
    grid = JointSpaceWrapper(MultiGridWorldEnv(n_agents=2))
    assert grid.observation_space == spaces.Discrete(10_000) and grid.action_space == spaces.Discrete(16)
    for index in range(10_000):
        assert grid.encode_state(grid.decode_state(index)) == index
    for index in range(16):
        assert grid.decode_action(index).tolist() == decode_joint_action(index, 2).tolist()
    env = TinyTeamEnv()
    tiny = JointSpaceWrapper(env)
    assert tiny.observation_space == spaces.Discrete(30) and tiny.action_space == spaces.Discrete(24)
    for sizes, decode, encode in (
        (env.obs_sizes, tiny.decode_state, tiny.encode_state),
        (env.act_sizes, tiny.decode_action, tiny.encode_action),
    ):
        for index in range(int(np.prod(sizes))):
            digits = decode(index)
            # agent 0 the least significant digit: C order over the reversed agents
            assert np.ravel_multi_index(tuple(digits[::-1]), sizes[::-1]) == index
            assert encode(digits) == index


def test_joint_wrapper_steps_decoded_actions():
    env = TinyTeamEnv()
    wrapper = JointSpaceWrapper(env)
    obs, info = wrapper.reset(seed=0)
    assert obs == encode_joint_index([0, 1, 2], (2, 3, 5)) and "agent_infos" in info
    rng = np.random.default_rng(0)
    state = np.array([0, 1, 2])
    for _ in range(50):
        joint = int(rng.integers(24))
        actions = decode_joint_index(joint, (3, 2, 4))
        obs, reward, terminated, truncated, info = wrapper.step(joint)
        assert env.last_actions == {"a": actions[0], "b": actions[1], "c": actions[2] + 3}  # with the starts
        state = (state + actions) % np.array([2, 3, 5])
        assert obs == encode_joint_index(state, (2, 3, 5)) and wrapper.observation_space.contains(obs)
        agent_rewards = 0.1 * np.arange(1, 4) * actions
        assert info["agent_rewards"].tolist() == pytest.approx(agent_rewards.tolist())
        assert reward == pytest.approx(agent_rewards.sum()) and info["cost"] == float(np.sum(actions == 0))
        assert info["agent_costs"].tolist() == (actions == 0).astype(float).tolist()
        assert not terminated and not truncated


@pytest.mark.parametrize("interaction", ["none", "no-overlap"])
def test_joint_wrapper_reproduces_the_grid_trajectory(interaction):
    wrapper = JointSpaceWrapper(MultiGridWorldEnv(n_agents=2, interaction=interaction))
    raw = MultiGridWorldEnv(n_agents=2, interaction=interaction)
    obs, _ = wrapper.reset(seed=7)
    raw_obs, _ = raw.reset(seed=7)
    assert obs == encode_joint_state([raw_obs["robot_0"], raw_obs["robot_1"]], 100)
    rng = np.random.default_rng(1)
    for _ in range(500):
        joint = int(rng.integers(16))
        a = decode_joint_action(joint, 2)
        obs, reward, terminated, truncated, info = wrapper.step(joint)
        raw_obs, raw_rewards, _, _, raw_infos = raw.step({"robot_0": a[0], "robot_1": a[1]})
        assert obs == encode_joint_state([raw_obs["robot_0"], raw_obs["robot_1"]], 100) == raw.joint_state()
        assert reward == raw_rewards["robot_0"] + raw_rewards["robot_1"]
        assert info["cost"] == raw_infos["robot_0"]["cost"] + raw_infos["robot_1"]["cost"]
        assert info["agent_rewards"].tolist() == [raw_rewards["robot_0"], raw_rewards["robot_1"]]
        assert info["agent_infos"] == raw_infos and not terminated and not truncated


def _buffer_bytes(policy) -> int:
    return sum(b.numel() * b.element_size() for b in policy.buffers())


def test_table_bytes_formula_matches_the_policies():
    for n_states, n_actions, m in ((6, 4, 1), (10, 3, 2), (100, 16, 3)):
        policy = TabularPolicy(spaces.Discrete(n_states), spaces.Discrete(n_actions), n_constraints=m)
        assert tripleqa_table_bytes(n_states, n_actions, m) == _buffer_bytes(policy)
    # per-agent tables are padded to the largest agent
    policy = MultiAgentTabularPolicy(spaces.MultiDiscrete([7, 3, 5]), spaces.MultiDiscrete([2, 4, 3]), n_constraints=2)
    assert tripleqa_table_bytes(7, 4, 2, n_agents=3) == _buffer_bytes(policy)
    # the dominant terms: 8 bytes × (S·A·(4 + 2m) + S·(1 + m)), plus a part that depends on neither S nor A
    for m in (1, 2):
        assert tripleqa_table_bytes(50, 8, m) - tripleqa_table_bytes(20, 5, m) == 8 * (
            (50 * 8 - 20 * 5) * (4 + 2 * m) + (50 - 20) * (1 + m)
        )


def test_joint_wrapper_refuses_joint_spaces_beyond_memory(capsys):
    with pytest.raises(JointSpaceTooLargeError, match="PerAgentWrapper") as excinfo:
        JointSpaceWrapper(MultiGridWorldEnv(n_agents=4))
    error = excinfo.value
    assert isinstance(error, ValueError)
    assert error.table_bytes == tripleqa_table_bytes(100**4, 4**4) > 2 * 1024**3
    assert "MultiAgentTabularPolicy" in str(error) and "100,000,000 joint states" in str(error)

    wrapper = JointSpaceWrapper(MultiGridWorldEnv(n_agents=2), verbose=1)
    assert "10,000 joint states" in capsys.readouterr().out
    bookkeeping = tripleqa_table_bytes(0, 0)  # Z, C̄, counters, statistics, η: 11 entries today
    assert 0 < bookkeeping < 1000
    assert wrapper.table_bytes == tripleqa_table_bytes(10_000, 16) == 8 * (160_000 * 6 + 10_000 * 2) + bookkeeping
    policy = TabularPolicy(wrapper.observation_space, wrapper.action_space)
    assert wrapper.table_bytes == _buffer_bytes(policy)
    with pytest.raises(JointSpaceTooLargeError):
        JointSpaceWrapper(MultiGridWorldEnv(n_agents=2), memory_budget=wrapper.table_bytes - 1)
    assert JointSpaceWrapper(MultiGridWorldEnv(n_agents=2), memory_budget=wrapper.table_bytes).table_bytes > 0
    two = JointSpaceWrapper(MultiGridWorldEnv(n_agents=2), n_constraints=2)
    assert two.table_bytes == tripleqa_table_bytes(10_000, 16, 2)


@pytest.mark.parametrize("budget", [float("nan"), float("inf"), 0, -1.0, "2GiB", None])
def test_memory_budgets_must_be_finite_and_positive(budget):
    """A NaN budget compared False with every size and switched the guard off."""
    for wrapper_class in (JointSpaceWrapper, PerAgentWrapper):
        with pytest.raises(ValueError, match="memory_budget must be a finite positive number of bytes"):
            wrapper_class(MultiGridWorldEnv(n_agents=4), memory_budget=budget)


class _SizedTeam(ParallelEnv):
    """Only the spaces of a ParallelEnv: agent i observes Discrete(n_states[i]) and acts in Discrete(n_actions[i])."""

    metadata = {"name": "sized_team_v0", "render_modes": []}

    def __init__(self, n_states, n_actions):
        self.possible_agents = [f"agent_{i}" for i in range(len(n_states))]
        self.agents = []
        self._obs = {a: spaces.Discrete(n) for a, n in zip(self.possible_agents, n_states, strict=True)}
        self._act = {a: spaces.Discrete(n) for a, n in zip(self.possible_agents, n_actions, strict=True)}

    def observation_space(self, agent):
        return self._obs[agent]

    def action_space(self, agent):
        return self._act[agent]


def test_per_agent_wrapper_refuses_padded_tables_beyond_memory():
    # one agent with 2M states and 30 with two: every table is padded to 2M states × 4 actions
    sizes, actions = [2_000_000] + [2] * 30, [4] * 31
    padded = tripleqa_table_bytes(sizes, actions)
    assert padded == tripleqa_table_bytes(2_000_000, 4, n_agents=31) > 10 * 1024**3
    with pytest.raises(
        TablesTooLargeError, match=r"padded .* 2,000,000 states × 4 actions.*12 GiB.*unpadded .*397 MiB"
    ):
        PerAgentWrapper(_SizedTeam(sizes, actions))
    wrapper = PerAgentWrapper(_SizedTeam(sizes, actions), memory_budget=padded)
    assert wrapper.table_bytes == padded and not issubclass(TablesTooLargeError, JointSpaceTooLargeError)
    assert issubclass(JointSpaceTooLargeError, TablesTooLargeError)
    # the padded size is the per-agent policy's, and is what the wrapper reports
    grid = PerAgentWrapper(MultiGridWorldEnv(n_agents=3), n_constraints=2)
    policy = MultiAgentTabularPolicy(grid.observation_space, grid.action_space, n_constraints=2)
    assert grid.table_bytes == tripleqa_table_bytes([100] * 3, [4] * 3, 2) == _buffer_bytes(policy)
    with pytest.raises(ValueError, match="one number of states and of actions per agent"):
        tripleqa_table_bytes([3, 4], [2])


# ---------------------------------------------------------------------------------------- per agent
@pytest.mark.parametrize("wrapper_class", [PerAgentWrapper, JointSpaceWrapper])
@pytest.mark.parametrize("interaction", ["none", "no-overlap"])
def test_multi_agent_wrappers_pass_the_env_checkers(wrapper_class, interaction):
    _conformance(wrapper_class(MultiGridWorldEnv(n_agents=2, interaction=interaction)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gym_check_env(wrapper_class(MultiGridWorldEnv(n_agents=2, render_mode="ansi")))


def test_per_agent_wrapper_spaces_infos_and_team_sums():
    wrapper = PerAgentWrapper(MultiGridWorldEnv(n_agents=2))
    raw = MultiGridWorldEnv(n_agents=2)
    assert wrapper.observation_space == spaces.MultiDiscrete([100, 100])
    assert wrapper.action_space == spaces.MultiDiscrete([4, 4])
    assert wrapper.n_agents == 2 and wrapper.agents == ["robot_0", "robot_1"] and wrapper.par_env is not raw
    obs, info = wrapper.reset(seed=3)
    raw.reset(seed=3)
    assert obs.dtype == np.int64 and obs.tolist() == raw.positions.tolist() and "agent_infos" in info
    assert wrapper.np_random is wrapper.par_env.np_random
    rng = np.random.default_rng(2)
    for _ in range(300):
        action = rng.integers(4, size=2)
        obs, reward, terminated, truncated, info = wrapper.step(action)
        raw_obs, raw_rewards, _, _, raw_infos = raw.step({"robot_0": action[0], "robot_1": action[1]})
        assert obs.shape == (2,) and obs.dtype == np.int64
        assert obs.tolist() == [raw_obs["robot_0"], raw_obs["robot_1"]]
        assert set(AGENT_KEYS) <= set(info)
        assert info["agent_rewards"].dtype == np.float64 and info["agent_rewards"].shape == (2,)
        assert info["agent_costs"].dtype == np.float64 and info["agent_costs"].shape == (2,)
        assert info["agent_rewards"].tolist() == [raw_rewards["robot_0"], raw_rewards["robot_1"]]
        assert info["agent_costs"].tolist() == [raw_infos["robot_0"]["cost"], raw_infos["robot_1"]["cost"]]
        assert type(reward) is float and reward == raw_rewards["robot_0"] + raw_rewards["robot_1"]
        assert type(info["cost"]) is float and info["cost"] == info["agent_costs"].sum()
        assert not terminated and not truncated


def test_per_agent_wrapper_unequal_sizes_vector_costs_and_episode_end():
    env = TinyTeamEnv(n_costs=2, max_cycles=3)
    wrapper = PerAgentWrapper(env)
    assert wrapper.observation_space == spaces.MultiDiscrete([2, 3, 5])
    assert wrapper.action_space == spaces.MultiDiscrete([3, 2, 4])
    obs, _ = wrapper.reset()
    assert obs.tolist() == [0, 1, 2]  # the spaces' starts are removed
    obs, reward, terminated, truncated, info = wrapper.step(np.array([0, 1, 3]))
    assert env.last_actions == {"a": 0, "b": 1, "c": 6}
    assert obs.tolist() == [0, 2, 0] and wrapper.observation_space.contains(obs)
    assert reward == pytest.approx(0.2 + 0.9)
    assert info["agent_costs"].shape == (3, 2) and info["agent_costs"].tolist() == [[1, 2], [0, 0], [0, 0]]
    assert info["cost"].tolist() == [1.0, 2.0] and info["costs"].tolist() == [1.0, 2.0]
    wrapper.step(np.zeros(3, dtype=np.int64))
    *_, terminated, truncated, info = wrapper.step(np.zeros(3, dtype=np.int64))
    assert truncated and not terminated
    with pytest.raises(RuntimeError, match="reset"):
        wrapper.step(np.zeros(3, dtype=np.int64))
    with pytest.raises(ValueError, match="one action per agent"):
        wrapper.reset()
        wrapper.step(np.zeros(2, dtype=np.int64))
    model = TripleQA(
        "MultiAgentTabularPolicy",
        PerAgentWrapper(TinyTeamEnv(n_costs=2)),
        cost_limit=[1.5, 3.0],
        cost_bounds=[(0, 1), (0, 2)],
        seed=0,
    )
    model.learn(300)
    assert model.last_loop == "per-step" and model.constraint_figures()["agent_avg_cost"].shape == (3, 2)


def test_per_agent_wrapper_ends_when_any_agent_terminates():
    wrapper = PerAgentWrapper(TinyTeamEnv(terminate_a_at=2))
    wrapper.reset()
    assert wrapper.step(np.array([1, 1, 0]))[2] is False
    obs, reward, terminated, truncated, info = wrapper.step(np.array([1, 1, 0]))
    assert terminated is True and truncated is False and obs.tolist() == [0, 0, 2]
    # stepping on would have the learner learn made-up transitions of the terminated agent: refused
    with pytest.raises(RuntimeError, match=r"agent\(s\) \['a'\] .*no longer live.*reset"):
        wrapper.step(np.array([1, 0, 0]))
    assert wrapper.par_env.cycles == 2  # the ParallelEnv was not stepped
    wrapper.reset()
    assert wrapper.step(np.array([1, 0, 0]))[2] is False


@pytest.mark.parametrize("wrapper_class", [PerAgentWrapper, JointSpaceWrapper])
def test_agents_that_leave_are_refused_instead_of_learned(wrapper_class):
    """An agent that leaves the ParallelEnv's agents without terminating: its table must not keep learning."""
    policy = "MultiAgentTabularPolicy" if wrapper_class is PerAgentWrapper else "TabularPolicy"
    bounds = {} if wrapper_class is PerAgentWrapper else dict(reward_bounds=(0, 6), cost_bounds=(0, 3))
    model = TripleQA(policy, wrapper_class(TinyTeamEnv(vanish_a_at=5)), cost_limit=1.5, seed=0, **bounds)
    with pytest.raises(RuntimeError, match=r"\['a'\].*no longer live"):
        model.learn(300)
    assert model.num_timesteps == 5 and model.policy.counters.numpy()[core.CNT_STEPS] == 5

    class PartialReset(TinyTeamEnv):
        def reset(self, seed=None, options=None):
            observations, infos = super().reset(seed, options)
            self.agents = ["a", "b"]
            return {a: o for a, o in observations.items() if a != "c"}, {"a": {}, "b": {}}

    with pytest.raises(RuntimeError, match=r"agent\(s\) \['c'\] .*no observation after reset"):
        wrapper_class(PartialReset()).reset()

    class SilentAgent(TinyTeamEnv):
        def step(self, actions):
            observations, rewards, terminations, truncations, infos = super().step(actions)
            del rewards["b"]
            return observations, rewards, terminations, truncations, infos

    wrapper = wrapper_class(SilentAgent())
    wrapper.reset()
    with pytest.raises(RuntimeError, match=r"agent\(s\) \['b'\] .*missing from the rewards"):
        wrapper.step(np.zeros(3, dtype=np.int64) if wrapper_class is PerAgentWrapper else 0)


def test_per_agent_wrapper_refuses_actions_outside_the_action_space():
    env = TinyTeamEnv()
    wrapper = PerAgentWrapper(env)  # action sizes (3, 2, 4)
    wrapper.reset()
    for bad in ([3, 0, 0], [0, 2, 0], [0, 0, 4], [-1, 0, 0], [0.5, 0, 0], [0, 0, np.nan]):
        with pytest.raises(ValueError, match=r"integer in \[0, n_actions\).*MultiDiscrete\(\[3 2 4\]\)"):
            wrapper.step(np.array(bad))
    assert env.last_actions == {} and env.cycles == 0  # nothing reached the ParallelEnv
    wrapper.step(np.array([2.0, 1.0, 3.0]))  # integral floats are actions too
    assert env.last_actions == {"a": 2, "b": 1, "c": 6}


def test_per_agent_wrapper_errors():
    with pytest.raises(KeyError, match=r"agent 'b'.*'cost'"):
        wrapper = PerAgentWrapper(TinyTeamEnv(drop_cost_of="b"))
        wrapper.reset()
        wrapper.step(np.zeros(3, dtype=np.int64))
    wrapper = PerAgentWrapper(TinyTeamEnv(drop_cost_of="b"), cost_key="other")
    with pytest.raises(KeyError, match=r"agent 'a'.*'other'"):
        wrapper.reset()
        wrapper.step(np.zeros(3, dtype=np.int64))

    class BoxEnv(TinyTeamEnv):
        def observation_space(self, agent):
            return spaces.Box(0, 1, (2,)) if agent == "b" else super().observation_space(agent)

    for wrapper_class in (PerAgentWrapper, JointSpaceWrapper):
        with pytest.raises(ValueError, match=r"agent 'b' has the observation space Box.*Discrete"):
            wrapper_class(BoxEnv())
        with pytest.raises(TypeError, match="gymnasium Env"):
            wrapper_class(GridWorldEnv())


@pytest.mark.slow
def test_ctde_with_one_agent_matches_the_single_agent_algorithm():
    """
    With one agent, TripleQA reads the reward from the VecEnv in both cases (float32, as DummyVecEnv stores
    it; the float64 ``info["agent_rewards"]`` is only read for two or more agents), the cost from
    ``info["cost"]``, and the env draws ``np_random.random(1)`` per step from the same seed: every table is
    bit for bit the same. The exploration bonus is given (its default differs: 0.006 for the single-agent
    policy, 0 per agent), so that the bonus's path is compared too.
    """
    kwargs = dict(cost_limit=0.15, seed=0, loop="per-step", bonus_scale=0.006)
    ctde = TripleQA("MultiAgentTabularPolicy", PerAgentWrapper(MultiGridWorldEnv(n_agents=1)), **kwargs)
    ctde.learn(20_000)
    single = TripleQA("TabularPolicy", GridWorldEnv(), **kwargs)
    single.learn(20_000)
    from sb3_tripleqa.common.policies import TABLE_NAMES

    for name, ours, theirs in zip(TABLE_NAMES, ctde.policy.arrays(), single.policy.arrays(), strict=True):
        assert np.array_equal(ours, theirs), name
    assert ctde.constraint_figures()["avg_reward"] > 0


@pytest.mark.slow
@pytest.mark.parametrize(
    "wrapper_class, policy, kwargs",
    [
        (PerAgentWrapper, "MultiAgentTabularPolicy", {}),
        (JointSpaceWrapper, "TabularPolicy", dict(reward_bounds=(0, 2), cost_bounds=(0, 2))),
    ],
)
def test_grid_wrappers_run_compiled_with_the_per_step_trajectory(wrapper_class, policy, kwargs):
    models = {}
    for loop in ("compiled", "per-step"):
        model = TripleQA(
            policy, wrapper_class(MultiGridWorldEnv(n_agents=2)), cost_limit=0.3, seed=5, loop=loop, **kwargs
        )
        model.learn(6_000)
        assert model.last_loop == loop
        models[loop] = model
    for compiled, per_step in zip(models["compiled"].policy.arrays(), models["per-step"].policy.arrays(), strict=True):
        assert np.array_equal(compiled, per_step)
    assert np.array_equal(models["compiled"]._last_obs, models["per-step"]._last_obs)
    wrapper = models["compiled"].env.envs[0]
    world = wrapper.tripleqa_compiled_world()
    assert world.view == (VIEW_AGENTS if wrapper_class is PerAgentWrapper else VIEW_JOINT)
    # the compiled loop steps the env's own live state with the env's own generator
    grid = wrapper.par_env
    assert world.state is grid.positions and world.rng is grid.np_random
    assert isinstance(grid.np_random, np.random.Generator) and world.arrays.homes.tolist() == grid.homes.tolist()
    assert (
        world.n_states.tolist() == [grid.grid_map.n_states] * 2 and world.arrays.no_overlap is grid.no_overlap is False
    )
    assert np.array_equal(world.observe(), models["compiled"]._last_obs)


def test_other_parallel_envs_offer_no_compiled_dynamics():
    for wrapper in (PerAgentWrapper(TinyTeamEnv()), JointSpaceWrapper(TinyTeamEnv())):
        wrapper.reset()
        assert wrapper.tripleqa_compiled_world() is None
    truncating = PerAgentWrapper(MultiGridWorldEnv(n_agents=2, max_cycles=100))
    truncating.reset(seed=0)
    assert truncating.tripleqa_compiled_world() is None  # the compiled loop would not truncate
    assert PerAgentWrapper(MultiGridWorldEnv(n_agents=2)).tripleqa_compiled_world() is None  # not reset yet
    model = TripleQA("MultiAgentTabularPolicy", PerAgentWrapper(TinyTeamEnv()), cost_limit=1.5, seed=0)
    model.learn(100)
    assert model.last_loop == "per-step"
    with pytest.raises(ValueError, match="compiled"):
        TripleQA("MultiAgentTabularPolicy", PerAgentWrapper(TinyTeamEnv()), cost_limit=1.5, loop="compiled").learn(10)


@pytest.mark.slow
def test_ctde_local_credit_reaches_the_team_optimum_of_a_small_cmdp():
    """
    Two independent 2-state agents sharing one team limit 0.8; the team LP gives agent 0 the whole budget
    (reward 0.967 = 0.767 + 0.2, multiplier 0.722). With the defaults, 150k steps: measured 99.4% of the optimum
    at cost 0.7997, Z/η 0.684; the deployed per-agent policies, evaluated exactly, the same.
    """
    from sb3_tripleqa.common.evaluation import exact_policy_figures

    limit = 0.8
    optimum = solve_team_cmdp(TEAM_MODELS, limit)
    assert optimum.reward == pytest.approx(0.96667, abs=1e-4) and optimum.dual == pytest.approx(0.72222, abs=1e-4)
    assert optimum.agent_costs[1, 0] == pytest.approx(0.0, abs=1e-9)
    model = TripleQA(
        "MultiAgentTabularPolicy",
        PerAgentWrapper(TeamCMDPEnv()),
        cost_limit=limit,
        credit="local",
        loop="per-step",
        seed=0,
    )
    model.learn(150_000, log_interval=10**9)
    figures = model.constraint_figures()
    assert figures["avg_reward"] >= 0.95 * optimum.reward
    assert figures["avg_cost"][0] <= limit + 0.005
    # the shared virtual queue finds the team's Lagrange multiplier
    assert figures["lagrange_multiplier"][0] == pytest.approx(optimum.dual, rel=0.15)
    # the per-agent policies handed back keep the team limit, exactly
    deployed = exact_policy_figures(model, TEAM_MODELS)
    assert deployed["costs"][0] <= limit + 0.005 and deployed["reward"] >= 0.95 * optimum.reward
    np.testing.assert_allclose(deployed["agent_costs"].sum(axis=0), deployed["costs"])


def test_multi_agent_grid_worlds_are_constructible_by_name():
    import gymnasium

    from sb3_tripleqa import TripleQA
    from sb3_tripleqa.envs import MULTI_GRID_CTDE_ID, MULTI_GRID_JOINT_ID

    ctde = gymnasium.make(MULTI_GRID_CTDE_ID, n_agents=3, interaction="no-overlap")
    assert ctde.observation_space.nvec.tolist() == [100, 100, 100]
    assert ctde.unwrapped.par_env.no_overlap
    joint = gymnasium.make(MULTI_GRID_JOINT_ID, n_agents=2)
    assert joint.observation_space.n == 100**2 and joint.action_space.n == 4**2
    with pytest.raises(JointSpaceTooLargeError):
        gymnasium.make(MULTI_GRID_JOINT_ID, n_agents=3, memory_budget=2**20)
    model = TripleQA("MultiAgentTabularPolicy", MULTI_GRID_CTDE_ID, cost_limit=0.45, seed=0)
    model.learn(2_000)
    assert model.last_loop == "compiled" and model.num_timesteps == 2_000
