"""
A fixed set of runs whose final state is recorded in ``tests/data/golden_record.npz``: every table, the
virtual queue, the counters and statistics, and both generators' states (the learner's and the environment's),
for both loops. The record was written by 0.2.0.dev0's main (commit 6e1ce18, before the
records redesign) and must be reproduced bit for bit by every later version: same algorithm, same stream.

One change of the schedule since: the robust schedule's frame floor (the tables' entries / 8) is capped at K / 100
(``MIN_FRAMES``), which shortens joint-2's frames (160,000 entries) from 20,000 steps to 3,000 (compiled, K = 300,000)
and 600 (per-step, K = 60,000). joint-2's entries were written again by this file; they are those of 6e1ce18's code
given ``frame_length=3000`` and ``600``, and the code with the cap given ``frame_length=20000`` learns the old ones.
Every other run's frames were not capped: their entries are unchanged.

The runs use the public API only (the constructor's settings, the policy's buffers by name, the generators),
so that this file serves the old code and the new alike. Write a new record (only when the algorithm is meant
to change, and say so in the changelog) with::

    python tests/golden_runs.py tests/data/golden_record.npz
"""

from __future__ import annotations

import json
import sys
import warnings
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_tripleqa import TripleQA
from sb3_tripleqa.envs import GRID_WORLD_ID, MULTI_GRID_CTDE_ID, MULTI_GRID_JOINT_ID
from sb3_tripleqa.lab.suite import case_by_name

#: Steps of each run, per loop (the per-step loop is about 20 times slower).
STEPS = {"compiled": 300_000, "per-step": 60_000}
#: The policy's buffers that hold the learner's state (the record's tables).
TABLES = (
    "q_reward",
    "q_reward_hat",
    "v_reward_hat",
    "q_utility",
    "q_utility_hat",
    "v_utility_hat",
    "visit_counts",
    "action_counts",
    "virtual_queue",
    "frame_utility_sum",
    "counters",
    "stats",
)
#: A tight limit and some tightness keep Z away from 0, so that the Z-weighted parts of the rule run.
_GRID = dict(cost_limit=0.1, exploration=0.02)
#: The exploration bonus of the code that wrote the record (the bonus in every target, κ = 0 unless given), for a
#: version that has the settings (``bonus_target``, and ``bonus_scale=None`` for a default per policy): its
#: single-agent runs are pinned to it, so that the record keeps checking the same algorithm.
_RECORDED_BONUS = (
    {"bonus_target": "both"} if any(h.name == "bonus_target" for h in getattr(TripleQA, "hyperparameters", ())) else {}
)


def _recorded(settings: dict[str, Any]) -> dict[str, Any]:
    """A single-agent run's settings with the recorded exploration bonus (see :data:`_RECORDED_BONUS`)."""
    if not _RECORDED_BONUS:
        return settings
    return {"bonus_scale": 0.0, **_RECORDED_BONUS, **settings}


def _runs() -> dict[str, tuple[Callable[[], gym.Env], str, dict[str, Any]]]:
    """Name -> (env factory, policy, settings)."""
    runs: dict[str, tuple[Callable[[], gym.Env], str, dict[str, Any]]] = {}
    for frame_end in ("reset", "bonus", "none", "sync"):
        for acceptance in ("combined", "both"):
            settings = dict(_GRID, frame_end=frame_end, acceptance=acceptance)
            if frame_end in ("reset", "bonus"):  # the paper's algorithms, with their schedule and queue signal
                settings.update(schedule="paper", queue_signal="estimate", tightness=0.02, bonus_scale=0.0125)
            runs[f"grid-{frame_end}-{acceptance}"] = (
                lambda: gym.make(GRID_WORLD_ID),
                "TabularPolicy",
                _recorded(settings),
            )
    case = case_by_name("garnet-2c-a")
    runs["garnet-2c"] = (case.make_env, "TabularPolicy", _recorded(dict(cost_limit=case.cost_limit().tolist())))
    for n in (1, 2, 3):
        for credit in ("local", "team"):
            runs[f"ctde-{n}-{credit}"] = (
                lambda n=n: gym.make(MULTI_GRID_CTDE_ID, n_agents=n),
                "MultiAgentTabularPolicy",
                dict(cost_limit=0.15 * n, credit=credit),
            )
    runs["joint-2"] = (
        lambda: gym.make(MULTI_GRID_JOINT_ID, n_agents=2),
        "TabularPolicy",
        _recorded(dict(cost_limit=0.3, reward_bounds=(0, 2), cost_bounds=(0, 2))),
    )
    return runs


RUNS = _runs()


def _env_generator(model: TripleQA) -> np.random.Generator:
    return model.get_env().envs[0].unwrapped.np_random


def run(name: str, loop: str) -> dict[str, np.ndarray]:
    """One run of the set: learns in two halves (a resumed run) and returns its final state."""
    make_env, policy, settings = RUNS[name]
    steps = STEPS[loop]
    model = TripleQA(policy, make_env(), seed=3, loop=loop, total_steps=steps, **settings)
    with warnings.catch_warnings():  # some runs break the limit: they record the rule, not a learning claim
        warnings.simplefilter("ignore")
        model.learn(steps // 2)
        model.learn(steps - steps // 2, reset_num_timesteps=False)
    assert model.last_loop == loop, (name, loop, model.last_loop_reason)
    state = model.policy.state_dict()
    out = {f"{name}/{loop}/{table}": state[table].numpy().copy() for table in TABLES}
    rngs = {"learner": model._rng.bit_generator.state, "env": _env_generator(model).bit_generator.state}  # noqa: SLF001
    out[f"{name}/{loop}/rng"] = np.array(json.dumps(rngs, sort_keys=True))
    return out


def record() -> dict[str, np.ndarray]:
    """Every run of the set, both loops."""
    out: dict[str, np.ndarray] = {}
    for name in RUNS:
        for loop in STEPS:
            out.update(run(name, loop))
    return out


#: Files saved by 0.2.0.dev0's main (commit 6e1ce18): a grid-world model and a CTDE model of two agents, each
#: after 20,000 steps of a 100,000-step schedule. The record holds their state after loading and learning
#: 20,000 more steps.
SAVED = {
    "saved-grid": ("grid_saved_by_6e1ce18.zip", lambda: gym.make(GRID_WORLD_ID), "TabularPolicy", {}),
    "saved-ctde-2": (
        "ctde2_saved_by_6e1ce18.zip",
        lambda: gym.make(MULTI_GRID_CTDE_ID, n_agents=2),
        "MultiAgentTabularPolicy",
        dict(cost_limit=0.3),
    ),
}


def write_saved(directory: str) -> None:
    """Write the files of :data:`SAVED` (with the code of the release that names them)."""
    for file_name, make_env, policy, settings in SAVED.values():
        model = TripleQA(policy, make_env(), seed=5, total_steps=100_000, **settings)
        model.learn(20_000)
        model.save(f"{directory}/{file_name}")


def continue_saved(name: str, directory: str) -> dict[str, np.ndarray]:
    """Load one file of :data:`SAVED`, learn 20,000 more steps, and return the final state."""
    file_name, make_env, _policy, _settings = SAVED[name]
    model = TripleQA.load(f"{directory}/{file_name}", env=make_env())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.learn(20_000, reset_num_timesteps=False)
    state = model.policy.state_dict()
    out = {f"{name}/{table}": state[table].numpy().copy() for table in TABLES}
    out[f"{name}/rng"] = np.array(json.dumps({"learner": model._rng.bit_generator.state}, sort_keys=True))  # noqa: SLF001
    return out


if __name__ == "__main__":
    # python tests/golden_runs.py RECORD.npz [DATA_DIR --write-saved]
    data = sys.argv[2] if len(sys.argv) > 2 else "tests/data"
    if "--write-saved" in sys.argv:
        write_saved(data)
    full = record()
    for saved in SAVED:
        full.update(continue_saved(saved, data))
    np.savez_compressed(sys.argv[1], **full)
