"""A team of robots under one cost limit: CTDE with a shared virtual queue, the exact team optimum, per-agent deployment.

Two robots share the grid world of the Triple-QA paper and the team limit 0.30 on the sum of their costs. Each learns
its own table over its own cell (centralized training); the shared virtual queue prices the team's cost. Deployed,
each robot acts on its own observation with its own policy (decentralized execution).

    python examples/multi_agent.py --steps 2500000
"""

import argparse

import numpy as np

from sb3_tripleqa import MultiGridWorldEnv, PerAgentWrapper, TripleQA, solve_team_cmdp
from sb3_tripleqa.envs.world import agent_model

N_AGENTS = 2


def deploy(model: TripleQA, n_steps: int, seed: int = 0) -> tuple[float, float]:
    """Each robot acts on its own cell with its own policy, in the PettingZoo env itself."""
    env = MultiGridWorldEnv(n_agents=N_AGENTS)
    observations, _ = env.reset(seed=seed)
    team_reward = team_cost = 0.0
    for _ in range(n_steps):
        actions = model.policy.predict_agents(observations, env.possible_agents)  # {agent: action}, as PettingZoo's
        observations, rewards, _, _, infos = env.step(actions)
        team_reward += sum(rewards.values())
        team_cost += sum(info["cost"] for info in infos.values())
    return team_reward / n_steps, team_cost / n_steps


def main(steps: int, eval_steps: int) -> dict:
    env = PerAgentWrapper(MultiGridWorldEnv(n_agents=N_AGENTS))  # MultiDiscrete spaces, the team's limit 0.15·N
    model = TripleQA("MultiAgentTabularPolicy", env, credit="local", seed=0)  # cost_limit=None: the team's
    model.learn(total_timesteps=steps)
    figures = model.constraint_figures()
    limit = float(model.cost_limit[0])
    optimum = solve_team_cmdp([agent_model(home_index=i) for i in range(N_AGENTS)], cost_limit=limit)
    reward, cost = deploy(model, eval_steps)
    print(f"{N_AGENTS} robots, team limit {limit:.2f}, {steps:,} steps ({model.last_loop} loop)")
    print(f"learned (running):  team reward {figures['avg_reward']:.4f} at team cost {figures['avg_cost'][0]:.4f}")
    print(
        f"per agent:          reward {np.round(figures['agent_avg_reward'], 4)} cost {np.round(figures['agent_avg_cost'][:, 0], 4)}"
    )
    print(f"deployed per agent: team reward {reward:.4f} at team cost {cost:.4f} ({eval_steps:,} steps)")
    print(f"exact team optimum: {optimum.reward:.4f}; Z/eta {figures['lagrange_multiplier'][0]:.3f}")
    return {"figures": figures, "optimum": optimum, "deployed": (reward, cost)}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2_500_000, help="training steps (default: %(default)s)")
    parser.add_argument(
        "--eval-steps", type=int, default=20_000, help="steps of the deployed run (default: %(default)s)"
    )
    args = parser.parse_args()
    main(args.steps, args.eval_steps)
