"""Your own environment: the whole contract, checked against the exact optimum.

A machine wears out when run fast; a broken machine earns nothing and costs a repair. The cost limit says it may be
broken at most 10% of the time, on average over the long run. The env states its ``cost_limit``, puts each step's cost
in ``info["cost"]``, and offers ``transition_model()`` so that the learned figures can be set beside the exact optimum.

    python examples/custom_env.py --steps 300000
"""

import argparse

import gymnasium as gym
import numpy as np

from sb3_tripleqa import TabularCMDP, TripleQA, exact_policy_figures, solve_cmdp

WEAR = np.array([[0.1, 0.4], [0.1, 0.4], [0.1, 0.4], [0.5, 0.5]])  # P(next wear level) by state and action
REWARD = np.array([[0.5, 1.0], [0.5, 1.0], [0.5, 1.0], [0.0, 0.0]])  # run normally (0) or fast (1); 3 is broken
COST = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [1.0, 1.0]])  # a repair, per step spent broken


class MachineEnv(gym.Env):
    """A continuing task: it never terminates; ``gymnasium.make(..., max_episode_steps=T)`` cuts it if you like."""

    observation_space = gym.spaces.Discrete(4)
    action_space = gym.spaces.Discrete(2)
    cost_limit = 0.1  # the long-run average cost per step may not exceed it: TripleQA(cost_limit=None) reads it

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.state = 0
        return self.state, {}

    def step(self, action):
        s, a = self.state, int(action)
        reward, cost = REWARD[s, a], COST[s, a]
        if self.np_random.random() < WEAR[s, a]:
            self.state = 0 if s == 3 else s + 1  # wear one level more, or repaired
        return self.state, float(reward), False, False, {"cost": float(cost)}

    def transition_model(self) -> TabularCMDP:
        """The exact model (expected reward and cost of each state-action pair), for the LP's optimum."""
        P = np.zeros((4, 2, 4))
        for s in range(4):
            P[s, :, 0 if s == 3 else s + 1] = WEAR[s]
            P[s, :, s] += 1 - WEAR[s]
        return TabularCMDP(P, REWARD, COST)


def main(steps: int) -> dict:
    env = MachineEnv()
    model = TripleQA("TabularPolicy", env, seed=0)  # cost_limit=None: the env's own, 0.1
    model.learn(total_timesteps=steps)
    figures = model.constraint_figures()
    optimum = solve_cmdp(env.transition_model(), cost_limit=env.cost_limit)
    deployed = exact_policy_figures(model, env.transition_model())  # the policy handed back, exactly
    print(
        f"learned:   reward {figures['avg_reward']:.4f} at cost {figures['avg_cost'][0]:.4f} (limit {env.cost_limit})"
    )
    print(f"deployed:  reward {deployed['reward']:.4f} at cost {deployed['costs'][0]:.4f} (exact)")
    print(f"optimum:   reward {optimum.reward:.4f} at cost {optimum.costs[0]:.4f}  (λ* {optimum.duals[0]:.3f})")
    return {"figures": figures, "optimum": optimum, "deployed": deployed}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300_000, help="training steps (default: %(default)s)")
    main(parser.parse_args().steps)
