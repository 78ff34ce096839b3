"""
Robot-steps per second of the bare lifelong world (:func:`sb3_tripleqa.envs.lifelong.lifelong_step`): a compiled
loop that draws random actions (from the world's own PCG64 state) and steps N robots, no learner, no env around it,
and the PettingZoo env's ``step()`` for comparison.

    python benchmarks/lifelong_speed.py                  # N = 16 on the 32x32 warehouse, 64 on the 64x64 one
    python benchmarks/lifelong_speed.py --steps 100000   # fewer steps (about half a minute by default)
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from sb3_tripleqa.common import _pcg64
from sb3_tripleqa.common._jit import jit
from sb3_tripleqa.envs.lifelong import lifelong_step, make_lifelong


@jit
def _bare_loop(n_steps, world, positions, goals, actions, rng_state, rewards, costs) -> float:
    total = 0.0
    for _ in range(n_steps):
        for i in range(actions.shape[0]):
            actions[i] = _pcg64.next_uint64(rng_state) % np.uint64(5)
        lifelong_step(world, positions, goals, actions, rng_state, rewards, costs)
        for i in range(actions.shape[0]):
            total += rewards[i] + costs[i, 0] + costs[i, 1]
    return total


def bare_rate(preset: str, n_robots: int, n_steps: int, congestion_radius: int) -> tuple[float, float]:
    """Robot-steps per second of the compiled loop, and the tasks completed per step (throughput)."""
    env = make_lifelong(preset, n_robots=n_robots, observation="own-cell", congestion_radius=congestion_radius)
    env.reset(seed=0)
    actions = np.zeros(n_robots, dtype=np.int64)
    rewards, costs = np.zeros(n_robots), np.zeros((n_robots, 2))
    args = (env.world, env.positions, env.goals, actions, env.rng_state, rewards, costs)
    _bare_loop(10, *args)  # compile
    start = time.perf_counter()
    _bare_loop(n_steps, *args)
    elapsed = time.perf_counter() - start
    return n_steps * n_robots / elapsed, elapsed


def env_rate(preset: str, n_robots: int, n_steps: int, observation: str) -> float:
    """Robot-steps per second of the PettingZoo env's ``step()`` with random actions."""
    env = make_lifelong(preset, n_robots=n_robots, observation=observation)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    all_actions = rng.integers(5, size=(n_steps, n_robots))
    env.step(dict(zip(env.possible_agents, all_actions[0].tolist(), strict=True)))  # compile
    start = time.perf_counter()
    for row in all_actions:
        env.step(dict(zip(env.possible_agents, row.tolist(), strict=True)))
    return n_steps * n_robots / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument("--steps", type=int, default=1_000_000, help="world steps of the bare loop")
    parser.add_argument("--env-steps", type=int, default=2_000, help="steps of the PettingZoo env")
    args = parser.parse_args()
    for preset, n_robots in (("32x32", 16), ("64x64", 64)):
        for radius in (0, 2):
            rate, elapsed = bare_rate(preset, n_robots, args.steps, radius)
            print(
                f"bare lifelong_step   {preset:>5} N={n_robots:<3} congestion_radius={radius}: "
                f"{rate:>12,.0f} robot-steps/s ({args.steps} steps in {elapsed:.2f} s)"
            )
        for observation in ("own-cell-goal", "next-move-local"):
            rate = env_rate(preset, n_robots, args.env_steps, observation)
            print(f"ParallelEnv.step()   {preset:>5} N={n_robots:<3} {observation:>15}: {rate:>12,.0f} robot-steps/s")


if __name__ == "__main__":
    main()
