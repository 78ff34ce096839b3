"""
Robot-steps per second of TripleQA's compiled loop on the lifelong warehouse world, beside the bare compiled world,
as ratios (as ``benchmarks/speed.py`` does for the grid worlds):

- ``bare world``: a compiled loop that only steps the world the learner sees, with random actions: the registered
  step :func:`sb3_tripleqa.envs.lifelong.lifelong_compiled_step` (:func:`lifelong_step` then the robots'
  observations), the floor of the learner's compiled loop;
- ``compiled``: ``TripleQA("MultiAgentTabularPolicy", make_lifelong_ctde(...)).learn`` on the compiled loop (one
  table pair per robot; with ``share_tables``, one pair for the team, when the policy has it);
- ``per-step``: the same learner on the per-step loop (the PettingZoo env's ``step()`` through the wrapper);

then the issue's long run: 10^8 robot-steps with N = 16 on the 32x32 warehouse.

Each learner's schedule is fixed for the timed run's K: the model is built with ``total_steps=`` the timed
``learn()``'s steps, so the short first ``learn(100)`` that compiles does not fix K = 100 (the robust schedule's
frames would then be K^0.45 = 8 steps long, the frame floor capped at K / 100, for the whole timed run). A real run of
that length derives its schedule from its own K.

    python benchmarks/fleet_speed.py            # about two minutes on an idle core
    python benchmarks/fleet_speed.py --quick    # fewer steps, no long run
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

from sb3_tripleqa import TripleQA
from sb3_tripleqa.common import _pcg64
from sb3_tripleqa.common._jit import jit
from sb3_tripleqa.common.compiled import find_compiled_world
from sb3_tripleqa.envs.lifelong import lifelong_compiled_step, make_lifelong_ctde

N_ROBOTS, PRESET = 16, "32x32"


@jit
def _bare_loop(n_steps, rng_state, arrays, state, actions, rewards, costs) -> float:
    total = 0.0
    for _ in range(n_steps):
        for i in range(actions.shape[0]):
            actions[i] = min(int(_pcg64.next_double(rng_state) * 5), 4)
        lifelong_compiled_step(arrays, state, actions, rng_state, rewards, costs)
        for i in range(actions.shape[0]):
            total += rewards[i] + state[i]
    return total


def _make(observation: str, congestion_radius: int):  # noqa: ANN202
    return make_lifelong_ctde(PRESET, N_ROBOTS, observation=observation, congestion_radius=congestion_radius)


def _model(
    observation: str,
    congestion_radius: int,
    loop: str,
    policy_kwargs: dict | None = None,
    total_steps: int | None = None,
) -> TripleQA:
    """
    The learner of these runs.

    :param total_steps: K of its schedule: the timed ``learn()``'s steps (else the first ``learn()`` fixes it)
    """
    env = _make(observation, congestion_radius)
    return TripleQA(
        "MultiAgentTabularPolicy",
        env,
        cost_limit=[0.1 * N_ROBOTS, 0.1 * N_ROBOTS],
        total_steps=total_steps,
        seed=0,
        loop=loop,
        policy_kwargs=policy_kwargs,
    )


def bare_rate(observation: str, congestion_radius: int, n_steps: int) -> float:
    """Robot-steps per second of the world the learner sees, alone, compiled, with random actions."""
    model = _model(observation, congestion_radius, "compiled")
    model.env.reset()  # the VecEnv reset as the learner's
    world, reason = find_compiled_world(model.env)
    assert world is not None, reason
    rng_state = np.zeros(_pcg64.STATE_SIZE, dtype=np.uint64)
    _pcg64.read_state(np.random.default_rng(0), rng_state)
    n = world.n_agents
    args = (rng_state, world.arrays, world.state, np.zeros(n, np.int64), np.zeros(n), np.zeros(2 * n))
    _bare_loop(10, *args)  # compile
    start = time.perf_counter()
    _bare_loop(n_steps, *args)
    return n_steps * n / (time.perf_counter() - start)


def learn_rate(
    observation: str, congestion_radius: int, n_steps: int, loop: str, policy_kwargs: dict | None = None
) -> float:
    """
    Robot-steps per second of ``TripleQA.learn`` (after a first short call that compiles), with the schedule of
    ``n_steps`` steps (``total_steps=n_steps``), not of the short call's.
    """
    model = _model(observation, congestion_radius, loop, policy_kwargs, total_steps=n_steps)
    model.learn(100, log_interval=10**9)
    start = time.perf_counter()
    model.learn(n_steps, log_interval=max(1, n_steps // 10), reset_num_timesteps=False)
    assert model.last_loop == loop, model.last_loop_reason
    return n_steps * N_ROBOTS / (time.perf_counter() - start)


def _share_tables_supported() -> bool:
    import inspect

    from sb3_tripleqa.common.policies import MultiAgentTabularPolicy

    return "share_tables" in inspect.signature(MultiAgentTabularPolicy.__init__).parameters


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="fewer steps, no long run")
    args = parser.parse_args()
    warnings.filterwarnings("ignore", message=".*over its limit")  # the limits here are only for the rule's work
    scale = 0.2 if args.quick else 1.0
    n_bare, n_c, n_py = int(2_000_000 * scale), int(1_000_000 * scale), int(2_000 * scale)
    variants: list[tuple[str, dict | None]] = [("per-robot tables", None)]
    if _share_tables_supported():
        variants.append(("shared tables", {"share_tables": True}))
    print(
        f"robot-steps per second, N = {N_ROBOTS} on the {PRESET} warehouse (bare world {n_bare:,} steps, compiled "
        f"learner {n_c:,}, per-step learner {n_py:,}); ratio: compiled learner / bare world"
    )
    header = (
        f"{'observation':<16} {'congestion':>10} {'tables':<17} {'bare world':>12} {'compiled':>12} {'per-step':>10} "
        f"{'compiled/bare':>14}"
    )
    print(header)
    for observation in ("next-move-local", "own-cell"):
        for radius in (0, 2):
            bare = bare_rate(observation, radius, n_bare)
            for label, policy_kwargs in variants:
                compiled = learn_rate(observation, radius, n_c, "compiled", policy_kwargs)
                per_step = learn_rate(observation, radius, n_py, "per-step", policy_kwargs)
                print(
                    f"{observation:<16} {'r=' + str(radius):>10} {label:<17} {bare:>12,.0f} {compiled:>12,.0f} "
                    f"{per_step:>10,.0f} {compiled / bare:>14.3f}",
                    flush=True,
                )
    if not args.quick:
        robot_steps = 100_000_000
        steps = robot_steps // N_ROBOTS
        model = _model("next-move-local", 0, "compiled", total_steps=steps)  # the schedule of the timed run's K
        model.learn(100, log_interval=10**9)  # compile
        start = time.perf_counter()
        model.learn(steps, log_interval=steps // 100, reset_num_timesteps=False)
        seconds = time.perf_counter() - start
        print(
            f"\n10^8 robot-steps (N = {N_ROBOTS}, {PRESET}, next-move-local, no congestion cost; compiled, after "
            f"compilation, 100 log points): {seconds:.1f} s"
        )


if __name__ == "__main__":
    main()
