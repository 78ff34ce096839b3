"""Train Triple-QA on the paper's grid world, deploy the policy it hands back, and compare with the exact optimum.

python examples/quickstart.py [--steps 2500000] [--eval-steps 200000]
"""

import argparse

import gymnasium as gym

import sb3_tripleqa  # noqa: F401  (registers "sb3_tripleqa/GridWorld-v0")
from sb3_tripleqa import ConstraintLoggerCallback, TripleQA, evaluate_constrained_policy, exact_policy_figures
from sb3_tripleqa.envs.world import single_agent_model
from sb3_tripleqa.oracle import solve_cmdp

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--steps", type=int, default=2_500_000, help="training steps (default: %(default)s, the paper's)")
parser.add_argument(
    "--eval-steps", type=int, default=200_000, help="steps of the continuing run (default: %(default)s)"
)
args = parser.parse_args()

env = gym.make("sb3_tripleqa/GridWorld-v0")
model = TripleQA("TabularPolicy", env, cost_limit=0.15, seed=0, tensorboard_log="runs/tensorboard")
model.learn(
    total_timesteps=args.steps, callback=ConstraintLoggerCallback(log_interval=max(args.steps // 10, 1), verbose=1)
)

figures = model.constraint_figures()
optimum = solve_cmdp(single_agent_model(), cost_limit=0.15)
print(f"learned (running averages): reward {figures['avg_reward']:.4f} at cost {figures['avg_cost'][0]:.4f}")
print(f"optimum: reward {optimum.reward:.4f} at cost {optimum.costs[0]:.4f}")
print(f"Z/eta {figures['lagrange_multiplier'][0]:.4f} vs the LP's multiplier {optimum.duals[0]:.4f}")
print("limit kept" if not model.limit_breaches() else f"limit broken: {model.limit_breaches()}")

model.save("runs/tripleqa_grid")
model = TripleQA.load("runs/tripleqa_grid")
# The policy to deploy: the actions' frequencies (predict(deterministic=False) draws from it). Its mode, the
# deterministic greedy policy (deterministic=True, SB3's evaluate_policy default), breaks the limit here.
exact = exact_policy_figures(model, single_agent_model())
mode = exact_policy_figures(model, single_agent_model(), deterministic=True)
print(f"policy handed back, exact: reward {exact['reward']:.4f} at cost {exact['costs'][0]:.4f}")
print(f"its mode, exact:           reward {mode['reward']:.4f} at cost {mode['costs'][0]:.4f}")
run = evaluate_constrained_policy(model, gym.make("sb3_tripleqa/GridWorld-v0"), n_steps=args.eval_steps, seed=1)
print(
    f"one continuing run of {args.eval_steps:,} steps: reward {run['avg_reward']:.4f} at cost {run['avg_cost'][0]:.4f}"
)
