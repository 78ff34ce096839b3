"""Defects a review of the records redesign found: each fails on the code before its fix."""

from __future__ import annotations

import dataclasses
import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from conftest import tiny_env

from sb3_tripleqa import TripleQA
from sb3_tripleqa.envs import GridWorldEnv, MultiGridWorldEnv, TabularCMDPEnv
from sb3_tripleqa.wrappers import CostFunctionWrapper, JointSpaceWrapper, PerAgentWrapper

DATA = Path(__file__).parent / "data"


@pytest.mark.parametrize("name", ["grid_saved_by_6e1ce18.zip", "ctde2_saved_by_6e1ce18.zip"])
def test_the_safe_load_reads_files_saved_before_the_records(name):
    plain, safe = TripleQA.load(DATA / name), TripleQA.load(DATA / name, safe=True)
    assert safe.cost_limit.tolist() == plain.cost_limit.tolist()
    for field, value in plain.rule()._asdict().items():
        np.testing.assert_array_equal(getattr(safe.rule(), field), value, err_msg=field)
    for a, b in zip(safe.policy.arrays(), plain.policy.arrays(), strict=True):
        np.testing.assert_array_equal(a, b)


class _ZeroCostAgents(PerAgentWrapper):
    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        info = dict(info, cost=0.0, agent_costs=np.zeros_like(info["agent_costs"]))
        return obs, reward, terminated, truncated, info


class _ZeroCostJoint(JointSpaceWrapper):
    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, reward, terminated, truncated, dict(info, cost=0.0)


@pytest.mark.parametrize(
    "wrapper, policy", [(_ZeroCostAgents, "MultiAgentTabularPolicy"), (_ZeroCostJoint, "TabularPolicy")]
)
def test_a_wrapper_subclass_that_changes_step_takes_the_per_step_loop(wrapper, policy):
    bounds = {} if policy == "MultiAgentTabularPolicy" else dict(reward_bounds=(0, 2), cost_bounds=(0, 2))
    model = TripleQA(policy, wrapper(MultiGridWorldEnv(n_agents=2)), cost_limit=0.3, seed=0, **bounds)
    model.learn(2_000)
    assert model.last_loop == "per-step"
    assert model.constraint_figures()["avg_cost"].tolist() == [0.0]  # the subclass's costs were learned


def test_a_cost_function_wrapper_states_its_own_limit_not_the_wrapped_envs():
    def cost(obs, action, next_obs, reward, info):
        return float(action == 0)

    with pytest.raises(ValueError, match="the environment states none"):
        TripleQA("TabularPolicy", CostFunctionWrapper(GridWorldEnv(), cost))
    model = TripleQA("TabularPolicy", CostFunctionWrapper(GridWorldEnv(), cost, cost_limit=0.3))
    assert model.cost_limit.tolist() == [0.3]


def test_a_limit_of_another_length_is_refused_before_anything_changes_and_the_model_still_saves(tmp_path):
    model = TripleQA("TabularPolicy", tiny_env(), seed=0)
    model.learn(500)
    model.cost_limit = [0.1, 0.2]
    with pytest.raises(ValueError, match="has 2 entries, but the model's tables have 1 constraint"):
        model.learn(100, reset_num_timesteps=False)
    model.cost_limit = 0.15
    model.save(tmp_path / "m.zip")
    assert TripleQA.load(tmp_path / "m.zip").cost_limit.tolist() == [0.15]


class _Liar(TabularCMDPEnv):
    """Offers the compiled world of another env (one with fewer actions)."""

    def tripleqa_compiled_world(self):
        P, R, C = np.ones((3, 2, 3)) / 3, np.zeros((3, 2)), np.zeros((3, 2))
        other = TabularCMDPEnv(P, R, C)
        other.reset(seed=0)
        world = TabularCMDPEnv.tripleqa_compiled_world(other)
        return dataclasses.replace(world, rng=self.np_random)


def test_a_compiled_world_of_other_sizes_is_refused():
    P = np.ones((3, 4, 3)) / 3
    env = _Liar(P, np.zeros((3, 4)), np.zeros((3, 4)), cost_limit=0.5)
    with pytest.raises(ValueError, match="are not the learner's tables'"):
        TripleQA("TabularPolicy", env, seed=0, loop="compiled").learn(100)


def test_a_file_without_its_cost_limit_is_refused(tmp_path):
    model = TripleQA("TabularPolicy", tiny_env(), seed=0)
    model.learn(300)
    buffer = io.BytesIO()
    model.save(buffer)
    source = zipfile.ZipFile(io.BytesIO(buffer.getvalue()))
    bad = tmp_path / "no_limit.zip"
    with zipfile.ZipFile(bad, "w") as out:
        for item in source.infolist():
            content = source.read(item.filename)
            if item.filename == "data":
                data = json.loads(content)
                data.pop("cost_limit")
                content = json.dumps(data).encode()
            out.writestr(item, content)
    for safe in (False, True):
        with pytest.raises(ValueError, match="it has no cost_limit"):
            TripleQA.load(bad, safe=safe)


def test_rule_names_a_bad_setting():
    model = TripleQA("TabularPolicy", tiny_env(), seed=0)
    model.learn(100)
    model.frame_end = "bogus"
    with pytest.raises(ValueError, match="frame_end must be one of"):
        model.rule()
