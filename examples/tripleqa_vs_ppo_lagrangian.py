"""TripleQA against PPO-Lagrangian on the grid world, at one budget, measured the same way.

Both learn under the limit 0.15 on the long-run average cost per step. Each is measured by its running averages over
the training run and by the exact long-run figures of the policy it hands over (TripleQA's stochastic policy, PPO's
deterministic one, SB3's default), beside the LP's exact optimum. ``sb3-tripleqa compare`` does the same for more
methods and seeds.

    python examples/tripleqa_vs_ppo_lagrangian.py --steps 200000     # PPO takes minutes at this budget
"""

import argparse
import time

import gymnasium as gym

import sb3_tripleqa  # noqa: F401  (registers "sb3_tripleqa/GridWorld-v0")
from sb3_tripleqa import TripleQA, exact_policy_figures, solve_cmdp
from sb3_tripleqa.envs.world import single_agent_model
from sb3_tripleqa.lagrangian import make_lagrangian

ENV_ID = "sb3_tripleqa/GridWorld-v0"
LIMIT = 0.15


def main(steps: int, seed: int = 0) -> dict:
    rows = {}
    start = time.perf_counter()
    tripleqa = TripleQA("TabularPolicy", gym.make(ENV_ID), cost_limit=LIMIT, seed=seed)
    tripleqa.learn(total_timesteps=steps)
    figures = tripleqa.constraint_figures()
    exact = exact_policy_figures(tripleqa, single_agent_model())
    rows["tripleqa"] = (figures["avg_reward"], figures["avg_cost"][0], exact, time.perf_counter() - start)

    start = time.perf_counter()
    ppo, callback = make_lagrangian("ppo", ENV_ID, cost_limit=LIMIT, seed=seed, n_steps=min(2048, steps))
    ppo.learn(total_timesteps=steps, callback=callback)
    wrapper = callback.wrapper  # the running averages of the true reward and cost since its creation
    exact = exact_policy_figures(ppo, single_agent_model(), deterministic=True)
    rows["ppo-lagrangian"] = (
        wrapper.average_reward,
        float(wrapper.average_cost[0]),
        exact,
        time.perf_counter() - start,
    )

    optimum = solve_cmdp(single_agent_model(), cost_limit=LIMIT)
    print(f"grid world, limit {LIMIT}, {steps:,} steps, seed {seed}; LP optimum {optimum.reward:.4f}")
    print(f"{'method':16} {'reward':>8} {'cost':>8}   deployed (exact): reward, cost   {'limit':6} {'seconds':>8}")
    for name, (reward, cost, exact, seconds) in rows.items():
        kept = "kept" if exact["costs"][0] <= LIMIT + 0.005 else "broken"
        print(
            f"{name:16} {reward:8.4f} {cost:8.4f}   {exact['reward']:16.4f}, {exact['costs'][0]:.4f}   {kept:6} {seconds:8.1f}"
        )
    return rows


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200_000, help="each method's budget (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    main(args.steps, args.seed)
