"""Train Triple-QA on the paper's grid world, evaluate it, and compare with the exact optimum."""

import gymnasium as gym
from stable_baselines3.common.evaluation import evaluate_policy

import sb3_tripleqa  # noqa: F401  (registers "sb3_tripleqa/GridWorld-v0")
from sb3_tripleqa import ConstraintLoggerCallback, TripleQA
from sb3_tripleqa.envs.world import single_agent_model
from sb3_tripleqa.oracle import solve_cmdp

env = gym.make("sb3_tripleqa/GridWorld-v0")
model = TripleQA("TabularPolicy", env, cost_limit=0.15, seed=0, tensorboard_log="runs/tensorboard")
model.learn(total_timesteps=2_500_000, callback=ConstraintLoggerCallback(log_interval=250_000, verbose=1))

figures = model.constraint_figures()
optimum = solve_cmdp(single_agent_model(), cost_limit=0.15)
print(f"learned: reward {figures['avg_reward']:.4f} at cost {figures['avg_cost'][0]:.4f}")
print(f"optimum: reward {optimum.reward:.4f} at cost {optimum.costs[0]:.4f}")
print(f"Z/eta {figures['lagrange_multiplier'][0]:.4f} vs the LP's multiplier {optimum.duals[0]:.4f}")

model.save("runs/tripleqa_grid")
model = TripleQA.load("runs/tripleqa_grid")
eval_env = gym.make("sb3_tripleqa/GridWorld-v0", max_episode_steps=1000)
mean_reward, std_reward = evaluate_policy(model, eval_env, n_eval_episodes=10, deterministic=True)
print(f"greedy policy over 1000-step episodes: {mean_reward:.1f} ± {std_reward:.1f} reward per episode")
